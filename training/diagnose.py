"""Where does the demo model's motion shrink? Cheap checks on held-out clips (PyTorch forward).

For each held-out clip (seeds 0..N-1, never trained on) it measures, on the moving pixels
(frame-0 pixels whose true 3D displacement at frame t exceeds --moving scene units, pooled
over pixels and frames t >= 1), the median ratio |predicted displacement| / |true
displacement| and the median cosine between them (evaluate.motion_stats), for:

  * vae ceiling:   the TRUE residual target encoded and decoded by the residual VAE (the best
                   any DiT could do through this decoder);
  * decoder ceiling (--fit-latent N): a latent fitted to the true residual by N Adam steps
                   through the residual decoder alone (what the decoder can express at all, with
                   no encoder in the way: if this is low, the decoder's width is the limit);
  * model:         the full forward (what the runtime computes);
  * latent ratio:  the least-squares slope of the DiT's residual latent (minus the latent of a
                   zero residual) onto the true one: < 1 means the DiT regresses to the mean.

and the share of moving pixels per clip (the loss weight the moving objects get).

    python training/diagnose.py --model crates/trackcraft3r/assets/demo --clips 10
"""
import argparse
from pathlib import Path

import numpy as np
import torch

import data
import evaluate
import model as M
import scene
import train


@torch.no_grad()
def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--model", default=str(Path(__file__).resolve().parent.parent / "crates/trackcraft3r/assets/demo"))
    ap.add_argument("--clips", type=int, default=10)
    ap.add_argument("--seed0", type=int, default=0)
    ap.add_argument("--moving", type=float, default=evaluate.MOVING, help="scene units")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--fit-latent", type=int, default=0, metavar="N",
                    help="also fit a latent to the true residual by N Adam steps through the decoder")
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    net = M.load_released(a.model)
    gain = train.delta_gain(a.model)
    acc = {k: [] for k in ("vae ceiling", "decoder ceiling", "model", "copy recon")}
    if not a.fit_latent:
        del acc["decoder ceiling"]
    slopes, shares, corr = [], [], []
    for s in range(a.seed0, a.seed0 + a.clips):
        clip = scene.generate(s)
        it = data.prepare(clip, net.cfg)
        _, _, mean, scale = M.pointmap(clip["depth_map"], clip["fx_fy_cx_cy"], clip["extrinsics_w2c"],
                                       net.cfg["diag_max_depth"], net.cfg["percentile_lo"], net.cfg["percentile_hi"])
        gt = clip["gt_track_map"].astype(np.float64)
        tgt = torch.from_numpy(it["target"]).permute(0, 3, 1, 2).contiguous()  # (T,3,H,W), normalized units
        # the released decoder has the gain folded out: decode(encode(gain * r)) is r
        z_true = net.vae.encode(tgt * gain)
        rec = net.vae.decode(z_true).permute(0, 2, 3, 1).double().numpy()
        track_ceiling = (rec + it["normed"][0]) * (scale + 1e-6) + mean
        fitted = None
        if a.fit_latent:
            fit = evaluate.fit_residual_latent(net, tgt, a.fit_latent, gain).permute(0, 2, 3, 1).double().numpy()
            fitted = (fit + it["normed"][0]) * (scale + 1e-6) + mean
        track, vis, recon = net.track(clip)
        disp = gt - gt[:1]
        moving = np.linalg.norm(disp, axis=-1) > a.moving
        moving[0] = False
        shares.append(moving[1:].mean())
        for name, p in (("vae ceiling", track_ceiling), ("decoder ceiling", fitted), ("model", track),
                        ("copy recon", recon)):
            if name not in acc:
                continue
            acc[name].append(evaluate.motion_pairs(p.reshape(p.shape[0], -1, 3), gt.reshape(gt.shape[0], -1, 3),
                                                   moving.reshape(moving.shape[0], -1)))
        # latent space: the DiT's residual latent against the true one, both minus a zero residual's
        rgb = torch.from_numpy(clip["rgb"]).float().permute(0, 3, 1, 2) * (2 / 255) - 1
        nrm = torch.from_numpy(it["normed"]).permute(0, 3, 1, 2).contiguous()
        geo = torch.cat([net.vae.encode(rgb), net.vae_pj.encode(nrm)], 1).permute(1, 0, 2, 3)[None]
        z_pred = net.dit(geo, net.null_context, net.cfg["timestep"])[0, :16].permute(1, 0, 2, 3)
        z0 = net.vae.encode(torch.zeros_like(tgt))
        dt, dp = (z_true - z0)[1:].reshape(-1), (z_pred - z0)[1:].reshape(-1)
        slopes.append(float(dp @ dt / (dt @ dt + 1e-12)))
        corr.append(float(dp @ dt / (dp.norm() * dt.norm() + 1e-12)))
        print(f"clip {s}: moving {shares[-1]:.3f}  " + "  ".join(
            f"{k} ratio {np.median(v[-1][0]) if len(v[-1][0]) else float('nan'):.3f} "
            f"cos {np.median(v[-1][1]) if len(v[-1][1]) else float('nan'):.3f}" for k, v in acc.items())
            + f"  latent slope {slopes[-1]:.3f} corr {corr[-1]:.3f}", flush=True)
    print(f"\n{a.clips} held-out clips (seeds {a.seed0}..{a.seed0 + a.clips - 1}), all pixels, "
          f"moving = true displacement > {a.moving}:")
    print("| what | median ratio | median cosine | median projected ratio |")
    print("| --- | --- | --- | --- |")
    for k, v in acc.items():
        r = np.concatenate([x[0] for x in v])
        c = np.concatenate([x[1] for x in v])
        pr = np.concatenate([x[2] for x in v])
        print(f"| {k} | {np.median(r):.3f} | {np.median(c):.3f} | {np.median(pr):.3f} |")
    print(f"residual latent (DiT vs true, minus a zero residual's latent): least-squares slope "
          f"{np.median(slopes):.3f}, correlation {np.median(corr):.3f} (medians over clips)")
    print(f"moving pixel-frames per clip: median share {np.median(shares):.3f}")


if __name__ == "__main__":
    main()
