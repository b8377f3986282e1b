"""Held-out evaluation of the shipped demo model against the two trivial baselines.

For each of N held-out generated clips (seeds 0..N-1; training used seeds 1e6..), the clip
is written in the runtime input layout, tracked by the `trackcraft3r` binary with the
shipped files (crates/trackcraft3r/assets/demo), and scored by `trackcraft3r metrics` (the runtime's TAPVid-3D
metrics: Sim(3) alignment, official thresholds 0.1/0.3/0.5/1.0, visibility threshold 0.5)
on the frame-0 pixels of a 4-pixel grid, against:
  * "nothing moves": every point stays at its frame-0 position, visibility 1;
  * "copy recon": recon_map[t, v, u] (frame t's back-projected depth at the same pixel), visibility 1.
Per-clip metrics are averaged over clips.

Motion on the moving points (frame-0 grid points whose true 3D displacement at frame t is over
MOVING scene units, pooled over points and frames t >= 1 of all clips): the median ratio
|predicted displacement| / |true displacement| and the median cosine between them, where a
track's displacement is its position at frame t minus its position at frame 0 (a zero
displacement has cosine 0). "Nothing moves" has ratio 0 and cosine 0 by construction.

    cargo build --release -p trackcraft3r-cli
    python training/evaluate.py --bin target/release/trackcraft3r --clips 50
"""
import argparse
import json
import subprocess
import tempfile
from pathlib import Path

import numpy as np

import scene

ROOT = Path(__file__).resolve().parent.parent
KEYS = ("average_jaccard_th05", "average_pts_within_thresh_th05", "occlusion_accuracy_th05")
MOVING = 0.05  # scene units: a point moves at frame t when its true displacement is over this


def motion_pairs(pred, gt, moving):
    """pred, gt (T,N,3) tracks, moving (T,N) bool -> per moving (t, n): ratio |dp|/|dg|, cosine,
    projected ratio (dp . dg / |dg|^2), with dp = pred[t] - pred[0] and dg = gt[t] - gt[0]."""
    dp = (np.asarray(pred, np.float64) - np.asarray(pred, np.float64)[:1])[moving]
    dg = (np.asarray(gt, np.float64) - np.asarray(gt, np.float64)[:1])[moving]
    np_, ng = np.linalg.norm(dp, axis=-1), np.linalg.norm(dg, axis=-1)
    dot = (dp * dg).sum(-1)
    return np_ / ng, np.where(np_ > 0, dot / np.maximum(np_ * ng, 1e-30), 0.0), dot / ng ** 2


def grid_points(clip, grid):
    """Frame-0 pixels (v, u) on a `grid`-pixel grid that are visible at frame 0."""
    H, W = clip["gt_visibility"].shape[1:]
    v, u = np.meshgrid(np.arange(0, H, grid), np.arange(0, W, grid), indexing="ij")
    v, u = v.reshape(-1), u.reshape(-1)
    keep = clip["gt_visibility"][0, v, u]
    return v[keep], u[keep]


def fit_residual_latent(net, tgt, steps, gain_in, gain_out=1.0, lr=0.05):
    """A latent fitted to the residual tgt (T,3,H,W) by `steps` Adam steps through the residual
    decoder alone, starting from its encoding; returns the decoded fit (T,3,H,W), residual units.
    The residual VAE encodes gain_in x the residual and decodes gain_out x it."""
    import torch
    with torch.no_grad():
        z0 = net.vae.encode(tgt * gain_in)
    z = z0.clone().requires_grad_(True)
    opt = torch.optim.Adam([z], lr=lr)
    with torch.enable_grad():
        for _ in range(steps):
            loss = (net.vae.decode(z) / gain_out - tgt).pow(2).mean()
            z.grad, = torch.autograd.grad(loss, [z])  # the model's own gradients stay untouched
            opt.step()
    with torch.no_grad():
        return net.vae.decode(z.detach()) / gain_out


def proxy_metrics(net, seeds, gain_in, gain_out=1.0, grid=4, fit_steps=0, fit_clips=None):
    """Held-out proxy metrics through the PyTorch forward, no binary (the training log and its
    baseline). net: model.TrackCraft3R whose residual VAE encodes gain_in x and decodes
    gain_out x the residual (a training model: both DELTA_GAIN; released files: gain_out 1).
    Pooled over the clips of `seeds`:
      ratio, cosine: median ratio and cosine of the displacement on the moving points of the
        frame-0 grid (as main() measures: true displacement over MOVING at frame t);
      static_drift: mean |predicted displacement| (scene units) of the grid points that do not
        move, frames t >= 1 where they are visible;
      vis_acc: share of grid (point, frame) pairs whose visibility at 0.5 is right;
      vae_ratio, vae_cosine: the same motion medians over all moving pixels for the TRUE residual
        encoded and decoded by the residual VAE (its ceiling);
      fit_ratio, fit_cosine (fit_steps > 0): for a latent fitted to the true residual through
        the decoder alone (fit_residual_latent), on the first fit_clips clips (all when None):
        the decoder's own ceiling."""
    import torch

    import data
    import model as M
    dev = net.null_context.device
    acc = {k: [] for k in ("model", "vae", "fit")}
    drift, vis_ok = [], []
    for n, s in enumerate(seeds):
        clip = scene.generate(s)
        gt = clip["gt_track_map"].astype(np.float64)
        track, vis, _ = net.track(clip, gain=gain_out)
        v, u = grid_points(clip, grid)
        g, p = gt[:, v, u], track[:, v, u].astype(np.float64)
        disp = np.linalg.norm(g - g[:1], axis=-1)
        moving = disp > MOVING
        acc["model"].append(motion_pairs(p, g, moving))
        static = (~moving) & clip["gt_visibility"][:, v, u]
        static[0] = False
        drift.append(np.linalg.norm(p - p[:1], axis=-1)[static])
        vis_ok.append(((vis[:, v, u] > 0.5) == clip["gt_visibility"][:, v, u]).reshape(-1))
        it = data.prepare(clip, net.cfg)
        _, _, mean, scale = M.pointmap(clip["depth_map"], clip["fx_fy_cx_cy"], clip["extrinsics_w2c"],
                                       net.cfg["diag_max_depth"], net.cfg["percentile_lo"], net.cfg["percentile_hi"])
        tgt = torch.from_numpy(it["target"]).permute(0, 3, 1, 2).contiguous().to(dev)
        moving_px = np.linalg.norm(gt - gt[:1], axis=-1) > MOVING
        flat = lambda x: x.reshape(x.shape[0], -1, 3)
        with torch.no_grad():
            rec = net.vae.decode(net.vae.encode(tgt * gain_in)) / gain_out
        recs = [("vae", rec)]
        if fit_steps > 0 and (fit_clips is None or n < fit_clips):
            recs.append(("fit", fit_residual_latent(net, tgt, fit_steps, gain_in, gain_out)))
        for name, r in recs:
            tr = (r.permute(0, 2, 3, 1).double().cpu().numpy() + it["normed"][0]) * (scale + 1e-6) + mean
            acc[name].append(motion_pairs(flat(tr), flat(gt), moving_px.reshape(moving_px.shape[0], -1)))
    out = {}
    for name, key in (("model", ""), ("vae", "vae_"), ("fit", "fit_")):
        if acc[name]:
            out[key + "ratio"] = float(np.median(np.concatenate([m[0] for m in acc[name]])))
            out[key + "cosine"] = float(np.median(np.concatenate([m[1] for m in acc[name]])))
    out["static_drift"] = float(np.concatenate(drift).mean())
    out["vis_acc"] = float(np.concatenate(vis_ok).mean())
    return out


def score(binary, tmp, gt, gt_vis, pred, pred_vis):
    f = tmp / "metric_input.npz"
    np.savez(f, gt_tracks=gt.astype(np.float64), pred_tracks=pred.astype(np.float64),
             gt_visible=gt_vis.astype(bool), pred_visibility=pred_vis.astype(np.float64))
    out = tmp / "metrics.json"
    subprocess.run([binary, "metrics", "--input", str(f), "--output", str(out)], check=True)
    return json.loads(out.read_text())


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--bin", default=str(ROOT / "target/release/trackcraft3r"))
    ap.add_argument("--model", default=str(ROOT / "crates/trackcraft3r/assets/demo"))
    ap.add_argument("--clips", type=int, default=50)
    ap.add_argument("--seed0", type=int, default=0)
    ap.add_argument("--grid", type=int, default=4)
    ap.add_argument("--device", default="gpu")
    ap.add_argument("--json", help="write the per-clip and mean results here")
    ap.add_argument("--forward", choices=("runtime", "torch"), default="runtime",
                    help="track with the runtime binary (default) or with training/model.py's PyTorch forward "
                         "(the same function: see the parity test); metrics always come from the binary")
    a = ap.parse_args()
    m = Path(a.model)
    rows = {"TrackCraft3R (shipped)": [], "nothing moves": [], "copy recon_map[t, v, u]": []}
    motion = {n: [] for n in rows}
    net = None
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        for s in range(a.seed0, a.seed0 + a.clips):
            clip = scene.generate(s)
            inp = tmp / "clip.npz"
            np.savez(inp, **{k: clip[k] for k in ("rgb", "depth_map", "fx_fy_cx_cy", "extrinsics_w2c")})
            out = tmp / "tracks.npz"
            if a.forward == "torch":
                if net is None:
                    import model as M
                    net = M.load_released(m)
                track, vis, recon = net.track(clip)
                np.savez(out, track_map=track, visibility=vis, recon_map=recon)
            else:
                subprocess.run([a.bin, "track", "--base", str(m / "base_dit.safetensors"),
                                "--checkpoint", str(m / "trackcraft3r.safetensors"),
                                "--null-context", str(m / "null_context.safetensors"),
                                "--config", str(m / "config.json"), "--device", a.device,
                                "--input", str(inp), "--output", str(out), "--quiet"], check=True)
            tr = np.load(out)
            v, u = grid_points(clip, a.grid)
            gt = clip["gt_track_map"][:, v, u]
            gt_vis = clip["gt_visibility"][:, v, u]
            ones = np.ones(gt_vis.shape)
            recon = tr["recon_map"]
            preds = {"TrackCraft3R (shipped)": (tr["track_map"][:, v, u], tr["visibility"][:, v, u]),
                     "nothing moves": (np.broadcast_to(recon[0, v, u], gt.shape), ones),
                     "copy recon_map[t, v, u]": (recon[:, v, u], ones)}
            moving = np.linalg.norm(gt - gt[:1], axis=-1) > MOVING
            for name, (p, pv) in preds.items():
                rows[name].append(score(a.bin, tmp, gt, gt_vis, p, pv))
                motion[name].append(motion_pairs(p, gt, moving))
            print(f"clip {s}: " + "  ".join(f"{n[:12]} AJ {rows[n][-1][KEYS[0]]:.3f} APD {rows[n][-1][KEYS[1]]:.3f}"
                                            for n in rows), flush=True)
    print(f"\n{a.clips} held-out clips (seeds {a.seed0}..{a.seed0 + a.clips - 1}), grid {a.grid}, mean over clips:")
    print("| method | AJ (average_jaccard_th05) | APD3D (average_pts_within_thresh_th05) | OA (occlusion_accuracy_th05) "
          f"| median ratio (moving) | median cosine (moving) |")
    print("| --- | --- | --- | --- | --- | --- |")
    means = {}
    for name, rs in rows.items():
        means[name] = {k: float(np.mean([r[k] for r in rs])) for k in KEYS}
        ratio = np.concatenate([m[0] for m in motion[name]])
        cos = np.concatenate([m[1] for m in motion[name]])
        means[name]["median_ratio_moving"] = float(np.median(ratio))
        means[name]["median_cosine_moving"] = float(np.median(cos))
        print(f"| {name} | " + " | ".join(f"{means[name][k]:.4f}" for k in KEYS)
              + f" | {np.median(ratio):.3f} | {np.median(cos):.3f} |")
    print(f"moving points: {sum(len(m[0]) for m in motion['nothing moves'])} (point, frame) pairs "
          f"with true displacement > {MOVING}")
    if a.json:
        per_clip_motion = {n: [{"median_ratio_moving": float(np.median(m[0])) if len(m[0]) else None,
                                "median_cosine_moving": float(np.median(m[1])) if len(m[1]) else None}
                               for m in ms] for n, ms in motion.items()}
        Path(a.json).write_text(json.dumps({"mean": means, "per_clip": rows, "per_clip_motion": per_clip_motion},
                                           indent=1))


if __name__ == "__main__":
    main()
