"""Train the demo TrackCraft3R on procedural scenes (CPU, PyTorch), in stages:

1. the three autoencoders on random crops (RGB and residual fields, pointmaps, visibility);
2. base: the full DiT on cached latents (its track-latent half against the encoded targets);
3. LoRA (alpha = rank) on q,k,v,o of both attentions and ffn.0/2 with the base frozen, plus the
   patch embedding and head, on latents;
4. end to end on whole clips: LoRA, heads and all three VAEs through the decoders with the
   paper's loss — the released layout (base + `pipe.*` checkpoint with LoRA pairs) is saved.
   `--resume DIR` continues this stage from saved files.

Loss (the paper's): MSE on the residual in normalized pointmap space, target
normalized(gt_track) - normalized_0 with the clip's own mean/scale (SPEC 2), plus
0.1 x BCE on visibility (decoder output averaged over channels, then sigmoid).

The shipped crates/trackcraft3r/assets/demo model (about 70 min single-threaded on 2 shared cores):

    python training/train.py --clips 1500 --latent-clips 600 --vae-min 8 --base-min 12 --lora-min 2 \
        --e2e-min 20 --out /tmp/demo_v2
    python training/train.py --clips 1500 --resume /tmp/demo_v2 --e2e-min 25 --out crates/trackcraft3r/assets/demo
"""
import argparse
import json
import math
import time
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

import model as M
import scene

CONFIG = {
    "dit": {"dim": 96, "num_heads": 4, "ffn_dim": 256, "num_layers": 4, "text_dim": 32, "freq_dim": 32},
    "vae": {"dim": 4, "z_dim": 16, "dim_mult": [1, 2, 4, 4], "num_res_blocks": 2,
            "temperal_downsample": [False, True, True]},
    "timestep": 4.96875,
    "diag_max_depth": 80.0,
    "percentile_lo": 2.0,
    "percentile_hi": 98.0,
    "resize_mode": "stretch",
    "height": scene.H,
    "width": scene.W,
    "interleave_stride": 0,
}
DELTA_GAIN = 10.0  # the residual VAE sees 10 x the residual (it is small next to RGB)
MOVING_N = 0.005  # a residual over this (normalized pointmap units, about 0.05 scene units) is a moving pixel
TRAIN_SEED0 = 1_000_000  # training clips use seeds 1e6.. ; evaluation uses 0..999


def delta_gain(model_dir):
    """The DELTA_GAIN a saved model was trained with (train_summary.json; 10 before it was recorded)."""
    f = Path(model_dir) / "train_summary.json"
    return float(json.loads(f.read_text()).get("delta_gain", 10.0)) if f.exists() else 10.0


def prepare(clip, cfg):
    _, normed, mean, scale = M.pointmap(clip["depth_map"], clip["fx_fy_cx_cy"], clip["extrinsics_w2c"],
                                        cfg["diag_max_depth"], cfg["percentile_lo"], cfg["percentile_hi"])
    target = (clip["gt_track_map"].astype(np.float64) - mean) / (scale + 1e-6) - normed[0]
    return {"rgb": clip["rgb"], "normed": normed.astype(np.float32), "target": target.astype(np.float32),
            "vis": clip["gt_visibility"]}


def dataset(data_dir, n, cfg):
    d = Path(data_dir)
    d.mkdir(parents=True, exist_ok=True)
    items = []
    for i in range(n):
        f = d / f"clip_{TRAIN_SEED0 + i}.npz"
        if not f.exists():
            np.savez(f, **prepare(scene.generate(TRAIN_SEED0 + i), cfg))
        z = np.load(f)
        items.append({k: z[k] for k in z.files})
    return items


def batch(items, idx):
    rgb = torch.from_numpy(np.stack([items[i]["rgb"] for i in idx])).float() * (2 / 255) - 1
    nrm = torch.from_numpy(np.stack([items[i]["normed"] for i in idx]))
    tgt = torch.from_numpy(np.stack([items[i]["target"] for i in idx]))
    vis = torch.from_numpy(np.stack([items[i]["vis"] for i in idx])).float()
    c = lambda x: x.permute(0, 1, 4, 2, 3).contiguous()  # (B,T,H,W,3) -> (B,T,3,H,W)
    if torch.rand(()) < 0.5:  # horizontal flip augmentation (x of the points flips with it)
        flip = torch.tensor([-1.0, 1.0, 1.0])
        rgb, nrm, tgt, vis = rgb.flip(3), nrm.flip(3) * flip, tgt.flip(3) * flip, vis.flip(3)
    return c(rgb), c(nrm), c(tgt), vis


def moving_mask(tgt):
    """Residual (..., 3, H, W) -> (..., 1, H, W) 1.0 where the pixel moves (|residual| > MOVING_N)."""
    return (tgt.norm(dim=-3, keepdim=True) > MOVING_N).float()


def weighted_mse(pred, tgt, w):
    """MSE with per-pixel weights w (broadcast over channels), normalized by the mean weight."""
    return ((pred - tgt).pow(2) * w).mean() / w.mean()


def crops(items, rng, n, ch=32, cw=32, moving_frac=0.0):
    """Random crops; a share moving_frac of them centred on a moving pixel of a frame t >= 1
    (a uniform crop of a clip shows a moving object in only some of them)."""
    out = {"rgb": [], "normed": [], "target": [], "vis": []}
    for _ in range(n):
        it = items[rng.integers(len(items))]
        f = rng.integers(it["rgb"].shape[0])
        y, x = rng.integers(0, scene.H - ch + 1), rng.integers(0, scene.W - cw + 1)
        if rng.random() < moving_frac:
            f = rng.integers(1, it["rgb"].shape[0])
            mv = np.argwhere(np.linalg.norm(it["target"][f], axis=-1) > MOVING_N)
            if len(mv):
                cy, cx = mv[rng.integers(len(mv))]
                y = int(np.clip(cy - ch // 2, 0, scene.H - ch))
                x = int(np.clip(cx - cw // 2, 0, scene.W - cw))
        for k in out:
            out[k].append(it[k][f, y:y + ch, x:x + cw])
    rgb = torch.from_numpy(np.stack(out["rgb"])).float().permute(0, 3, 1, 2) * (2 / 255) - 1
    nrm = torch.from_numpy(np.stack(out["normed"])).permute(0, 3, 1, 2)
    tgt = torch.from_numpy(np.stack(out["target"])).permute(0, 3, 1, 2)
    vis = torch.from_numpy(np.stack(out["vis"])).float()
    return rgb.contiguous(), nrm.contiguous(), tgt.contiguous(), vis


def vis_image(vis):
    """Visibility (N,H,W) in {0,1} -> the 3-channel image the visibility VAE encodes."""
    return (vis * 2 - 1).unsqueeze(1).expand(-1, 3, -1, -1).contiguous() * 3.0


def log_line(log, msg):
    print(msg, flush=True)
    log.write(msg + "\n")
    log.flush()


def lr_at(lr, step, frac):
    return lr * min(1.0, (step + 1) / 20) * (0.05 + 0.95 * 0.5 * (1 + math.cos(math.pi * min(frac, 1.0))))


def stage_vae(net, items, minutes, lr, n, log, moving_weight=0.0, moving_frac=0.0):
    """Autoencoders on random crops: `vae` on RGB and on residual fields (it encodes RGB and
    decodes the residual), `vae_pj` on normalized pointmaps, `vae_vis` on visibility. The
    residual loss weighs moving pixels (1 + moving_weight) x, and a share moving_frac of the
    crops is centred on moving pixels: the decoder's job at inference is the moving objects."""
    params = [p for m in (net.vae, net.vae_pj, net.vae_vis) for p in m.parameters()]
    opt = torch.optim.AdamW(params, lr=lr, weight_decay=0)
    rng = np.random.default_rng(1)
    t0, step = time.time(), 0
    while (time.time() - t0) < minutes * 60:
        for g in opt.param_groups:
            g["lr"] = lr_at(lr, step, (time.time() - t0) / (minutes * 60))
        rgb, nrm, tgt, vis = crops(items, rng, n, moving_frac=moving_frac)
        l_rgb = F.mse_loss(net.vae.decode(net.vae.encode(rgb)), rgb)
        l_del = weighted_mse(net.vae.decode(net.vae.encode(tgt * DELTA_GAIN)), tgt * DELTA_GAIN,
                             1 + moving_weight * moving_mask(tgt))
        l_pj = F.mse_loss(net.vae_pj.decode(net.vae_pj.encode(nrm)), nrm)
        l_vis = F.binary_cross_entropy_with_logits(net.vae_vis.decode(net.vae_vis.encode(vis_image(vis))).mean(1), vis)
        loss = l_rgb + l_del + 10 * l_pj + 0.1 * l_vis
        opt.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(params, 1.0)
        opt.step()
        if step % 10 == 0:
            log_line(log, f"vae step {step} t={time.time() - t0:.0f}s rgb={l_rgb.item():.4f} "
                          f"delta={l_del.item():.5f} (zero {tgt.pow(2).mean().item() * DELTA_GAIN ** 2:.5f}) "
                          f"pj={l_pj.item():.5f} vis_bce={l_vis.item():.4f}")
        step += 1
    return step


@torch.no_grad()
def cache_latents(net, items):
    """Per clip: geometry latents (32,T,h,w) and the target track latents (32,T,h,w)."""
    out = []
    for it in items:
        rgb = torch.from_numpy(it["rgb"]).float().permute(0, 3, 1, 2) * (2 / 255) - 1
        nrm = torch.from_numpy(it["normed"]).permute(0, 3, 1, 2).contiguous()
        tgt = torch.from_numpy(it["target"]).permute(0, 3, 1, 2).contiguous()
        vis = torch.from_numpy(it["vis"]).float()
        geo = torch.cat([net.vae.encode(rgb), net.vae_pj.encode(nrm)], 1).permute(1, 0, 2, 3)
        trk = torch.cat([net.vae.encode(tgt * DELTA_GAIN), net.vae_vis.encode(vis_image(vis))], 1).permute(1, 0, 2, 3)
        out.append((geo, trk))
    return out


def latent_std(lat):
    """Per-channel std of the cached target track latents (32,): the residual half varies far
    less than the visibility half, so an unscaled MSE spends the DiT on visibility."""
    trk = torch.stack([t for _, t in lat])  # (N,32,T,h,w)
    return trk.transpose(0, 1).reshape(32, -1).std(1).clamp_min(1e-4).view(1, 32, 1, 1, 1)


def stage_dit(net, lat, params, minutes, lr, bs, log, tag, std=None):
    """The DiT on cached latents: MSE between its track-latent half and the target latents
    (each channel divided by std when given: then 1.0 is the predict-the-mean level)."""
    opt = torch.optim.AdamW(params, lr=lr, weight_decay=1e-4)
    std = torch.ones(1, 32, 1, 1, 1) if std is None else std
    rng = np.random.default_rng(2)
    t0, step = time.time(), 0
    ema = None
    while (time.time() - t0) < minutes * 60:
        for g in opt.param_groups:
            g["lr"] = lr_at(lr, step, (time.time() - t0) / (minutes * 60))
        idx = rng.integers(0, len(lat), bs)
        geo = torch.stack([lat[i][0] for i in idx])
        trk = torch.stack([lat[i][1] for i in idx])
        out = net.dit(geo, net.null_context, net.cfg["timestep"]) / std
        trk = trk / std
        l_d = F.mse_loss(out[:, :16], trk[:, :16])
        l_v = F.mse_loss(out[:, 16:], trk[:, 16:])
        loss = l_d + l_v
        opt.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(params, 1.0)
        opt.step()
        v = [l_d.item(), l_v.item()]
        ema = v if ema is None else [0.9 * e + 0.1 * x for e, x in zip(ema, v)]
        if step % 50 == 0:
            log_line(log, f"{tag} step {step} t={time.time() - t0:.0f}s delta_lat={ema[0]:.4f} vis_lat={ema[1]:.4f}")
        step += 1
    return step


def stage_e2e(net, items, params, minutes, lr, bs, log, moving_weight=0.0, save=None, save_every=0.0):
    """End to end on whole clips with the paper's loss, through the VAEs: MSE on the residual
    (in normalized pointmap space, x DELTA_GAIN as the residual decoder sees it) + 0.1 x BCE on
    visibility. The "zero" column is the same MSE for a zero residual (the nothing-moves answer).
    moving_weight > 0 weighs moving pixels (1 + moving_weight) x in the residual MSE: under
    uncertainty an MSE regresses to the mean, and with ~17% of pixels moving the mean is "still";
    the weighting moves the optimum toward the moving answer. save(step) is called every
    save_every minutes (a checkpoint to evaluate while training goes on)."""
    opt = torch.optim.AdamW(params, lr=lr, weight_decay=0)
    rng = np.random.default_rng(3)
    t0, step, ema = time.time(), 0, None
    t_save = t0
    while (time.time() - t0) < minutes * 60:
        for g in opt.param_groups:
            g["lr"] = lr_at(lr, step, (time.time() - t0) / (minutes * 60))
        rgb, nrm, tgt, vis = batch(items, rng.integers(0, len(items), bs))
        delta, logits = net(rgb, nrm)
        l_d = weighted_mse(delta, tgt * DELTA_GAIN, 1 + moving_weight * moving_mask(tgt))
        l_v = F.binary_cross_entropy_with_logits(logits, vis)
        loss = l_d + 0.1 * l_v
        opt.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(params, 1.0)
        opt.step()
        with torch.no_grad():
            zero = weighted_mse(torch.zeros_like(tgt), tgt * DELTA_GAIN, 1 + moving_weight * moving_mask(tgt))
        v = [l_d.item(), zero.item(), l_v.item()]
        ema = v if ema is None else [0.95 * e + 0.05 * x for e, x in zip(ema, v)]
        if step % 25 == 0:
            log_line(log, f"e2e step {step} t={time.time() - t0:.0f}s delta={ema[0]:.5f} (zero {ema[1]:.5f}) "
                          f"vis_bce={ema[2]:.4f}")
        step += 1
        if save is not None and save_every > 0 and (time.time() - t_save) > save_every * 60:
            save(step)
            t_save = time.time()
    return step


def resume(net, d):
    """Load files this script saved (base + unmerged LoRA + heads + VAEs) to train further."""
    from safetensors.torch import load_file
    d = Path(d)
    rank = json.loads((d / "config.json").read_text())["lora"]["rank"]
    base = load_file(str(d / "base_dit.safetensors"))
    ck = load_file(str(d / "trackcraft3r.safetensors"))
    net.dit.add_lora(rank)
    with torch.no_grad():
        for k in net.dit.layout:
            net.dit.w(k).copy_(ck.get("pipe.dit." + k, base.get(k)))
        for k, p in net.dit.lora.items():
            p.copy_(ck["pipe.dit." + k.replace("__", ".") + ".default.weight"])
        for name, prefix in M.VAES:
            v = getattr(net, name)
            for k in v.layout:
                v.w(k).copy_(ck[prefix + k])
        net.vae.w("decoder.head.2.weight").mul_(DELTA_GAIN)  # undo the fold done at save
        net.vae.w("decoder.head.2.bias").mul_(DELTA_GAIN)
    net.null_context = load_file(str(d / "null_context.safetensors"))["null_context"]
    return rank


def save_model(net, out, rank, summary, log_src):
    """The released layout in out (the residual VAE was trained on DELTA_GAIN x residual: the gain
    is folded out of its decoder head for the files and back in afterwards), summary and log."""
    with torch.no_grad():
        net.vae.w("decoder.head.2.weight").div_(DELTA_GAIN)
        net.vae.w("decoder.head.2.bias").div_(DELTA_GAIN)
    out = Path(out)
    net.save(out, rank)
    with torch.no_grad():
        net.vae.w("decoder.head.2.weight").mul_(DELTA_GAIN)
        net.vae.w("decoder.head.2.bias").mul_(DELTA_GAIN)
    (out / "train_summary.json").write_text(json.dumps(summary))
    if out.resolve() != Path(log_src).parent.resolve():
        (out / "train_log.txt").write_text(Path(log_src).read_text())


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--data", default="/tmp/tc3r_train")
    ap.add_argument("--clips", type=int, default=300, help="clips for the VAE stage")
    ap.add_argument("--latent-clips", type=int, default=100, help="clips whose latents train the DiT")
    ap.add_argument("--vae-min", type=float, default=4)
    ap.add_argument("--base-min", type=float, default=6)
    ap.add_argument("--lora-min", type=float, default=2)
    ap.add_argument("--e2e-min", type=float, default=20, help="LoRA + heads + VAEs end to end on whole clips")
    ap.add_argument("--e2e-batch", type=int, default=2)
    ap.add_argument("--lora-rank", type=int, default=8)
    ap.add_argument("--out", default="crates/trackcraft3r/assets/demo")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--vae-dim", type=int, default=CONFIG["vae"]["dim"], help="VAE base width (all three)")
    ap.add_argument("--moving-weight", type=float, default=0.0,
                    help="moving pixels weigh 1 + this in the residual losses (VAE and end-to-end stages)")
    ap.add_argument("--moving-crops", type=float, default=0.0,
                    help="share of the VAE stage's crops centred on a moving pixel")
    ap.add_argument("--latent-std", action="store_true",
                    help="DiT stages: divide each target latent channel (and the prediction) by its std")
    ap.add_argument("--save-every", type=float, default=0.0, help="minutes: save --out during the end-to-end stage")
    ap.add_argument("--resume", metavar="DIR", help="continue from files this script saved: only the end-to-end "
                                                       "stage runs (for --e2e-min minutes), then DIR's layout is saved to --out")
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    torch.manual_seed(0)
    t = time.time()
    items = dataset(a.data, a.clips, CONFIG)
    print(f"{len(items)} clips in {time.time() - t:.0f}s", flush=True)
    if a.resume:
        a.vae_dim = json.loads((Path(a.resume) / "config.json").read_text())["vae"]["dim"]
    CONFIG["vae"]["dim"] = a.vae_dim
    net = M.TrackCraft3R(CONFIG)
    g = torch.Generator().manual_seed(1)
    net.null_context = torch.cat([torch.randn(1, CONFIG["dit"]["text_dim"], generator=g),
                                  torch.zeros(7, CONFIG["dit"]["text_dim"])])
    log = open(Path(a.data) / "train_log.txt", "a" if a.resume else "w")
    heads = [net.dit.w(k) for k in ("patch_embedding.weight", "patch_embedding.bias", "head.head.weight",
                                     "head.head.bias", "head.modulation")]
    if a.resume:
        a.lora_rank = resume(net, a.resume)
        prev = json.loads((Path(a.resume) / "train_summary.json").read_text()) \
            if (Path(a.resume) / "train_summary.json").exists() else {}
        n0, n1, n2, n_prev, nlat = (prev.get(k, 0) for k in ("vae_steps", "base_steps", "lora_steps", "e2e_steps",
                                                               "latent_clips"))
        net.dit.requires_grad_(False)
        net.dit.lora.requires_grad_(True)  # the base stays frozen, LoRA trains on
    else:
        n_prev = 0
        n0 = stage_vae(net, items, a.vae_min, 3e-3, 8, log, a.moving_weight, a.moving_crops)
        t = time.time()
        lat = cache_latents(net, items[: a.latent_clips])
        nlat = len(lat)
        log_line(log, f"cached latents of {len(lat)} clips in {time.time() - t:.0f}s")
        std = latent_std(lat) if a.latent_std else None
        if std is not None:
            log_line(log, f"target latent std: residual half {std[0, :16].mean():.4f}, visibility half "
                          f"{std[0, 16:].mean():.4f} (mean over channels)")
        n1 = stage_dit(net, lat, list(net.dit.parameters()), a.base_min, 1e-3, 8, log, "base", std)
        net.dit.requires_grad_(False)
        net.dit.add_lora(a.lora_rank)
        for p in heads:
            p.requires_grad_(True)
        n2 = stage_dit(net, lat, list(net.dit.lora.parameters()) + heads, a.lora_min, 5e-4, 8, log, "lora", std)
    for p in heads:
        p.requires_grad_(True)
    vae_params = [p for m in (net.vae, net.vae_pj, net.vae_vis) for p in m.parameters()]
    summary = lambda n3: {"vae_steps": n0, "base_steps": n1, "lora_steps": n2, "e2e_steps": n_prev + n3,
                          "clips": len(items), "latent_clips": nlat, "delta_gain": DELTA_GAIN,
                          "vae_dim": a.vae_dim, "moving_weight": a.moving_weight, "moving_crops": a.moving_crops,
                          "latent_std": a.latent_std}
    log_path = Path(a.data) / "train_log.txt"

    def save(n3):
        save_model(net, a.out, a.lora_rank, summary(n3), log_path)
        log_line(log, f"saved {a.out} after {n3} end-to-end steps")

    n3 = stage_e2e(net, items, list(net.dit.lora.parameters()) + heads + vae_params, a.e2e_min, 3e-4,
                   a.e2e_batch, log, a.moving_weight, save, a.save_every)
    log.close()
    save_model(net, a.out, a.lora_rank, summary(n3), log_path)
    (Path(a.data) / "train_summary.json").write_text(json.dumps(summary(n3)))
    print("saved", a.out, n0, n1, n2, n3)


if __name__ == "__main__":
    main()
