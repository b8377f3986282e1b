"""The PyTorch reference of the bench: the TrackCraft3R forward pass (SPEC.md) in float32,
timed per stage, on a case folder in the golden layout (config.json, base_dit.safetensors,
trackcraft3r.safetensors, null_context.safetensors, input.npz).

    python3 benches/torch_ref.py --case tests/golden/tiny --json
    python3 benches/torch_ref.py --case tests/golden/tiny --check   # compare with expected.safetensors
    python3 benches/torch_ref.py --released /tmp/released --height 448 --width 448 --dtype bf16 --json

--released runs the released layout (diffusion_pytorch_model.safetensors, model.safetensors,
null_context.safetensors, as benches/make_released_random.py writes them) with the released
sizes and official constants on a synthetic clip (the bench's: tc3r-testkit's `clip`).
--dtype bf16 runs weights and activations in bfloat16, as the official code does on GPUs;
attention is torch's scaled_dot_product_attention, which takes its fastest kernel (flash
attention on recent NVIDIA GPUs) for bf16.

Adapted from the float64 reading reference (shared/reference/trackcraft3r_ref.py): same
math, float32 tensors, on CUDA when available (--device), and sizes from config.json.
Peak memory: torch.cuda.max_memory_allocated on CUDA; on the CPU the process's max RSS
(resource.getrusage) and its growth over the RSS measured after importing torch.
"""
import argparse
import json
import resource
import sys
import time
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from safetensors.torch import load_file

LATENT_MEAN = [-0.7571, -0.7089, -0.9113, 0.1075, -0.1745, 0.9653, -0.1517, 1.5508,
               0.4134, -0.0715, 0.5517, -0.3632, -0.1922, -0.9497, 0.2503, -0.2921]
LATENT_STD = [2.8184, 1.4541, 2.3275, 2.6558, 1.2196, 1.7708, 2.6052, 2.0743,
              3.2687, 2.1526, 2.8652, 1.5579, 1.6382, 1.1253, 2.8251, 1.9160]
DT = torch.float32


def rss_bytes():
    # ru_maxrss is in KiB on Linux
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024


def current_rss_bytes():
    try:
        with open("/proc/self/statm") as f:
            return int(f.read().split()[1]) * resource.getpagesize()
    except OSError:
        return rss_bytes()


# ---------------------------------------------------------------- weights (SPEC 8)
# The released model's sizes and the official constants (what the runtime resolves when the
# released files come without a config.json; LoRA alpha = rank, so scale 1).
RELEASED_CONFIG = {
    "dit": {"num_heads": 12, "num_layers": 30, "eps": 1e-6, "freq_dim": 256},
    "vae": {"z_dim": 16, "dim_mult": [1, 2, 4, 4], "num_res_blocks": 2},
    "lora": None,
    "timestep": 4.96875,
    "diag_max_depth": 80.0,
    "percentile_lo": 2.0,
    "percentile_hi": 98.0,
}


def synthetic_clip(frames, h, w):
    """tc3r-testkit's `clip`: RGB gradients that drift, depth 2..4 m, a camera moving sideways."""
    fx = (np.arange(w, dtype=np.float32) / np.float32(w))[None, None, :]
    fy = (np.arange(h, dtype=np.float32) / np.float32(h))[None, :, None]
    ft = (np.arange(frames, dtype=np.float32) * np.float32(0.05))[:, None, None]
    full = (frames, h, w)
    rgb = np.stack([np.broadcast_to(127.5 * (1 + np.sin(6 * fx + ft)), full),
                    np.broadcast_to(127.5 * (1 + np.cos(5 * fy - ft)), full),
                    127.5 * (1 + np.sin(4 * (fx + fy) + 2 * ft))], -1).astype(np.uint8)
    depth = (3 + np.sin(3 * fx + ft) * np.cos(2 * fy)).astype(np.float32)
    w2c = np.tile(np.eye(4), (frames, 1, 1))
    w2c[:, 0, 3] = -0.02 * np.arange(frames)
    w2c[:, 2, 3] = 0.01 * np.arange(frames)
    return {"rgb": rgb, "depth_map": depth, "extrinsics_w2c": w2c,
            "fx_fy_cx_cy": np.array([0.8 * w, 0.8 * w, w / 2, h / 2], np.float64)}


def load_weights(base_path: Path, ckpt_path: Path, cfg, dev):
    """Base DiT overlaid with the checkpoint, LoRA merged (scale alpha / rank); VAEs by prefix."""
    base = {k: v.to(dev, DT) for k, v in load_file(base_path).items()}
    ckpt = {k: v.to(dev, DT) for k, v in load_file(ckpt_path).items()}
    lora = cfg.get("lora") or {}
    scale = float(lora.get("alpha", 1)) / float(lora.get("rank", 1)) if lora else 1.0
    dit = dict(base)
    for k, v in ckpt.items():
        if k.startswith("pipe.dit.") and "lora_" not in k:
            dit[k[len("pipe.dit."):]] = v
    for k, a in ckpt.items():
        if k.startswith("pipe.dit.") and ".lora_A." in k:
            module = k[len("pipe.dit."):].split(".lora_A.")[0]
            b = ckpt[k.replace(".lora_A.", ".lora_B.")]
            dit[module + ".weight"] = dit[module + ".weight"] + scale * (b @ a)
    vaes = {name: {k[len(p):]: v for k, v in ckpt.items() if k.startswith(p)}
            for name, p in (("vae", "pipe.vae.model."), ("vae_pj", "pipe.vae_pj.model."),
                            ("vae_vis", "pipe.vae_vis.model."))}
    return dit, vaes


# ---------------------------------------------------------------- pointmap (SPEC 2), float64 like ours
def pointmap(depth, fx_fy_cx_cy, w2c, max_depth, lo, hi):
    depth = torch.as_tensor(depth).double()
    fx, fy, cx, cy = [float(v) for v in fx_fy_cx_cy]
    T, H, W = depth.shape
    v, u = torch.meshgrid(torch.arange(H).double(), torch.arange(W).double(), indexing="ij")
    w2c = torch.as_tensor(w2c).double()
    pts = []
    for j in range(T):
        z = depth[j]
        p = torch.stack([(u - cx) / fx * z, (v - cy) / fy * z, z, torch.ones_like(z)], -1)
        m = w2c[0] @ torch.linalg.inv(w2c[j])
        pts.append((p.reshape(-1, 4) @ m.T)[:, :3].reshape(H, W, 3))
    pts = torch.stack(pts)
    pts[..., 2] = pts[..., 2].clamp(1e-6, max_depth)
    z = pts[..., 2].reshape(-1).numpy()
    zlo, zhi = np.percentile(z, lo), np.percentile(z, hi)
    inl = (pts[..., 2] >= zlo) & (pts[..., 2] <= zhi)
    mean = pts[inl].mean(0)
    scale = (pts[inl] - mean).norm(dim=-1).max()
    return pts, (pts - mean) / (scale + 1e-6), mean, scale


# ---------------------------------------------------------------- per-frame VAE (SPEC 3)
class VAE:
    def __init__(self, w, z_dim, n_down, n_up):
        self.w, self.z, self.n_down, self.n_up = w, z_dim, n_down, n_up
        dev = next(iter(w.values())).device
        self.mean = torch.tensor(LATENT_MEAN[:z_dim], dtype=DT, device=dev).view(1, -1, 1, 1)
        self.std = torch.tensor(LATENT_STD[:z_dim], dtype=DT, device=dev).view(1, -1, 1, 1)

    def conv(self, x, k, stride=1, pad=1):
        wt = self.w[k + ".weight"]
        wt = wt[:, :, -1] if wt.dim() == 5 else wt
        return F.conv2d(x, wt, self.w[k + ".bias"], stride=stride, padding=pad)

    def rms(self, x, k):
        g = self.w[k + ".gamma"].reshape(1, -1, 1, 1)
        return x / x.norm(dim=1, keepdim=True).clamp_min(1e-12) * x.shape[1] ** 0.5 * g

    def res(self, x, k):
        h = self.conv(F.silu(self.rms(x, k + ".residual.0")), k + ".residual.2")
        h = self.conv(F.silu(self.rms(h, k + ".residual.3")), k + ".residual.6")
        return h + (self.conv(x, k + ".shortcut", pad=0) if k + ".shortcut.weight" in self.w else x)

    def attn(self, x, k):
        b, c, h, w = x.shape
        qkv = F.conv2d(self.rms(x, k + ".norm"), self.w[k + ".to_qkv.weight"], self.w[k + ".to_qkv.bias"])
        q, kk, v = [t.reshape(b, 1, c, h * w).transpose(2, 3) for t in qkv.chunk(3, 1)]
        a = F.scaled_dot_product_attention(q, kk, v)
        a = a.transpose(2, 3).reshape(b, c, h, w)
        return F.conv2d(a, self.w[k + ".proj.weight"], self.w[k + ".proj.bias"]) + x

    def blocks(self, x, prefix, n):
        for i in range(n):
            k = f"{prefix}.{i}"
            if k + ".residual.0.gamma" in self.w:
                x = self.res(x, k)
            elif prefix.startswith("encoder"):
                x = self.conv(F.pad(x, (0, 1, 0, 1)), k + ".resample.1", stride=2, pad=0)
            else:
                x = self.conv(F.interpolate(x, scale_factor=2, mode="nearest"), k + ".resample.1")
        return x

    def middle(self, x, k):
        return self.res(self.attn(self.res(x, k + ".0"), k + ".1"), k + ".2")

    def encode(self, x):
        x = self.blocks(self.conv(x, "encoder.conv1"), "encoder.downsamples", self.n_down)
        x = self.middle(x, "encoder.middle")
        x = self.conv(F.silu(self.rms(x, "encoder.head.0")), "encoder.head.2")
        mu = self.conv(x, "conv1", pad=0)[:, : self.z]
        return (mu - self.mean) / self.std

    def decode(self, z):
        x = self.conv(z * self.std + self.mean, "conv2", pad=0)
        x = self.middle(self.conv(x, "decoder.conv1"), "decoder.middle")
        x = self.blocks(x, "decoder.upsamples", self.n_up)
        return self.conv(F.silu(self.rms(x, "decoder.head.0")), "decoder.head.2")


def batched(fn, x, batch):
    if batch <= 0 or batch >= x.shape[0]:
        return fn(x)
    return torch.cat([fn(x[i:i + batch]) for i in range(0, x.shape[0], batch)])


# ---------------------------------------------------------------- DiT (SPEC 5, 6)
def lin(w, x, p):
    return F.linear(x, w[p + ".weight"], w[p + ".bias"])


def layer_norm(x, eps, weight=None, bias=None):
    return F.layer_norm(x, x.shape[-1:], weight, bias, eps=eps)


def rms_norm(x, weight, eps):
    return x * torch.rsqrt(x.pow(2).mean(-1, keepdim=True) + eps) * weight


def gelu(x):
    return F.gelu(x, approximate="tanh")


def dit_constants(w, null_context, timestep, freq_dim):
    half = freq_dim // 2
    f = 10000.0 ** (-torch.arange(half, dtype=torch.float64) / half)
    s = torch.cat([torch.cos(timestep * f), torch.sin(timestep * f)]).to(null_context)
    t_emb = lin(w, F.silu(lin(w, s, "time_embedding.0")), "time_embedding.2")
    t_mod = lin(w, F.silu(t_emb), "time_projection.1").reshape(6, -1)
    ctx = lin(w, gelu(lin(w, null_context, "text_embedding.0")), "text_embedding.2")
    return t_emb, t_mod, ctx


def rope_angles(frame, row, col, d):
    parts = [(d - 2 * (d // 3), frame), (d // 3, row), (d // 3, col)]
    return torch.cat([torch.outer(pos.double(), 10000.0 ** (-torch.arange(0, m, 2)[: m // 2].double() / m))
                      for m, pos in parts], 1)


def rope(x, cos, sin):
    a, b = x[..., 0::2], x[..., 1::2]
    out = torch.empty_like(x)
    out[..., 0::2], out[..., 1::2] = a * cos - b * sin, a * sin + b * cos
    return out


def attention(q, k, v):
    return F.scaled_dot_product_attention(q.transpose(0, 1), k.transpose(0, 1), v.transpose(0, 1)).transpose(0, 1)


def dit_block(w, i, x, t_mod, ctx, cos, sin, heads, eps):
    p = f"blocks.{i}."
    N, D = x.shape
    s1, c1, g1, s2, c2, g2 = w[p + "modulation"][0] + t_mod
    y = layer_norm(x, eps) * (1 + c1) + s1
    q = rms_norm(lin(w, y, p + "self_attn.q"), w[p + "self_attn.norm_q.weight"], eps).reshape(N, heads, -1)
    k = rms_norm(lin(w, y, p + "self_attn.k"), w[p + "self_attn.norm_k.weight"], eps).reshape(N, heads, -1)
    v = lin(w, y, p + "self_attn.v").reshape(N, heads, -1)
    x = x + g1 * lin(w, attention(rope(q, cos, sin), rope(k, cos, sin), v).reshape(N, D), p + "self_attn.o")
    y = layer_norm(x, eps, w[p + "norm3.weight"], w[p + "norm3.bias"])
    q = rms_norm(lin(w, y, p + "cross_attn.q"), w[p + "cross_attn.norm_q.weight"], eps).reshape(N, heads, -1)
    k = rms_norm(lin(w, ctx, p + "cross_attn.k"), w[p + "cross_attn.norm_k.weight"], eps).reshape(len(ctx), heads, -1)
    v = lin(w, ctx, p + "cross_attn.v").reshape(len(ctx), heads, -1)
    x = x + lin(w, attention(q, k, v).reshape(N, D), p + "cross_attn.o")
    y = layer_norm(x, eps) * (1 + c2) + s2
    return x + g2 * lin(w, gelu(lin(w, y, p + "ffn.0")), p + "ffn.2")


def dit_forward(w, cfg, rgb_lat, pj_lat, null_context, timestep):
    heads, layers, eps = cfg["num_heads"], cfg["num_layers"], cfg.get("eps", 1e-6)
    t_emb, t_mod, ctx = dit_constants(w, null_context, timestep, cfg["freq_dim"])
    C, T, h, wd = rgb_lat.shape
    geo = torch.cat([rgb_lat, pj_lat], 0)
    x5 = torch.cat([geo, geo[:, :1].expand(-1, T, -1, -1)], 1)
    hp, wp = h // 2, wd // 2
    patches = x5.reshape(2 * C, 2 * T, hp, 2, wp, 2).permute(1, 2, 4, 0, 3, 5).reshape(2 * T * hp * wp, -1)
    pe = w["patch_embedding.weight"][:, :, 0].reshape(w["patch_embedding.weight"].shape[0], -1)
    x = patches @ pe.T + w["patch_embedding.bias"]
    per_frame = hp * wp
    frame = torch.arange(2 * T).repeat_interleave(per_frame) % T
    row = torch.arange(hp).repeat_interleave(wp).repeat(2 * T)
    col = torch.arange(wp).repeat(2 * T * hp)
    ang = rope_angles(frame, row, col, x.shape[1] // heads)
    cos, sin = torch.cos(ang)[:, None].to(x), torch.sin(ang)[:, None].to(x)
    for i in range(layers):
        x = dit_block(w, i, x, t_mod, ctx, cos, sin, heads, eps)
    shift, scale = w["head.modulation"][0] + t_emb
    out = lin(w, layer_norm(x, eps) * (1 + scale) + shift, "head.head")
    out = out.reshape(2 * T, hp, wp, 2, 2, -1).permute(5, 0, 1, 3, 2, 4).reshape(-1, 2 * T, h, wd)
    return out[:, T:]


def sync(dev):
    if dev.type == "cuda":
        torch.cuda.synchronize()


# ---------------------------------------------------------------- whole pass, timed
def track(case: Path, dev, frame_batch=0, released=None, config=None):
    """One timed pass over a golden-layout case folder, or (`released` = (folder, frames, h, w))
    the released layout on a synthetic clip, with the released sizes unless a `config`
    (config.json's dict) says otherwise."""
    if released is None:
        cfg = json.loads((case / "config.json").read_text())
        base_path, ckpt_path = case / "base_dit.safetensors", case / "trackcraft3r.safetensors"
    else:
        case, frames, height, width = released
        cfg = config or RELEASED_CONFIG
        base_path, ckpt_path = case / "diffusion_pytorch_model.safetensors", case / "model.safetensors"
    vc = cfg["vae"]
    n_down = len(vc["dim_mult"]) * vc["num_res_blocks"] + len(vc["dim_mult"]) - 1
    n_up = len(vc["dim_mult"]) * (vc["num_res_blocks"] + 1) + len(vc["dim_mult"]) - 1
    z = vc["z_dim"]
    sec = {}
    with torch.no_grad():
        t = time.perf_counter()
        dit, vaes = load_weights(base_path, ckpt_path, cfg, dev)
        null_context = load_file(case / "null_context.safetensors")["null_context"].to(dev, DT)
        sync(dev)
        sec["load_merge"] = time.perf_counter() - t

        t = time.perf_counter()
        inp = np.load(case / "input.npz") if released is None else synthetic_clip(frames, height, width)
        rgb = (torch.from_numpy(inp["rgb"]).to(DT) * (2 / 255) - 1).to(dev)
        recon, normed, mean, scale = pointmap(inp["depth_map"], inp["fx_fy_cx_cy"], inp["extrinsics_w2c"],
                                              cfg["diag_max_depth"], cfg["percentile_lo"], cfg["percentile_hi"])
        normed32 = normed.to(dev, DT)
        sync(dev)
        sec["preprocess"] = time.perf_counter() - t

        t = time.perf_counter()
        enc_rgb, enc_pj = VAE(vaes["vae"], z, n_down, n_up), VAE(vaes["vae_pj"], z, n_down, n_up)
        rgb_lat = batched(enc_rgb.encode, rgb.permute(0, 3, 1, 2), frame_batch).permute(1, 0, 2, 3)
        pj_lat = batched(enc_pj.encode, normed32.permute(0, 3, 1, 2), frame_batch).permute(1, 0, 2, 3)
        sync(dev)
        sec["encode"] = time.perf_counter() - t

        t = time.perf_counter()
        out = dit_forward(dit, cfg["dit"], rgb_lat, pj_lat, null_context, cfg["timestep"])
        sync(dev)
        sec["dit"] = time.perf_counter() - t

        t = time.perf_counter()
        lat = out.permute(1, 0, 2, 3)
        delta = batched(VAE(vaes["vae"], z, n_down, n_up).decode, lat[:, :z].contiguous(), frame_batch)
        vis = batched(VAE(vaes["vae_vis"], z, n_down, n_up).decode, lat[:, z:].contiguous(), frame_batch)
        track_map = (delta.permute(0, 2, 3, 1).double().cpu() + normed[0]) * (scale + 1e-6) + mean
        visibility = torch.sigmoid(vis.mean(1)).cpu()
        sync(dev)
        sec["decode"] = time.perf_counter() - t
    sec["total"] = sum(sec.values())
    stages = {"rgb_latents": rgb_lat, "pj_latents": pj_lat, "dit_output": out,
              "delta_decoded": delta.permute(1, 0, 2, 3), "vis_decoded": vis.permute(1, 0, 2, 3),
              "track_map": track_map, "visibility": visibility}
    return sec, stages


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    src = ap.add_mutually_exclusive_group(required=True)
    src.add_argument("--case", type=Path, help="a case folder in the golden layout")
    src.add_argument("--released", type=Path, help="a folder of the released files")
    ap.add_argument("--frames", type=int, default=12, help="--released: clip frames")
    ap.add_argument("--height", type=int, default=480, help="--released: clip height")
    ap.add_argument("--width", type=int, default=832, help="--released: clip width")
    ap.add_argument("--dtype", default="f32", choices=["f32", "bf16"], help="weights and activations")
    ap.add_argument("--json", action="store_true", help="print one JSON line with times and peak memory")
    ap.add_argument("--check", action="store_true", help="compare with <case>/expected.safetensors")
    ap.add_argument("--device", default="auto", help="cpu, cuda or auto")
    ap.add_argument("--frame-batch", type=int, default=0)
    a = ap.parse_args()
    global DT
    DT = torch.bfloat16 if a.dtype == "bf16" else torch.float32
    if a.check and a.released:
        ap.error("--check needs --case (a released run has no expected outputs)")
    dev = torch.device("cuda" if a.device == "auto" and torch.cuda.is_available() else
                       ("cpu" if a.device == "auto" else a.device))
    base_rss = current_rss_bytes()
    if dev.type == "cuda":
        torch.cuda.reset_peak_memory_stats()
    released = (a.released, a.frames, a.height, a.width) if a.released else None
    sec, stages = track(a.case, dev, a.frame_batch, released)
    report = {"seconds": sec, "device": str(dev), "threads": torch.get_num_threads(),
              "torch_version": torch.__version__, "dtype": str(DT).replace("torch.", "")}
    if dev.type == "cuda":
        report["gpu"] = torch.cuda.get_device_name(dev)
    if released:
        report["clip"] = {"frames": a.frames, "height": a.height, "width": a.width}
    if dev.type == "cuda":
        report["peak_bytes"] = torch.cuda.max_memory_allocated()
        report["peak_growth_bytes"] = report["peak_bytes"]
    else:
        report["peak_bytes"] = rss_bytes()
        report["baseline_rss_bytes"] = base_rss
        report["peak_growth_bytes"] = max(0, rss_bytes() - base_rss)
    if a.check:
        expected = load_file(a.case / "expected.safetensors")
        errs = {}
        for name, got in stages.items():
            want = expected[name].double()
            got = got.double().cpu().reshape(want.shape)
            errs[name] = float((got - want).abs().max() / want.abs().max().clamp_min(1e-12))
        report["relative_errors"] = errs
    if a.json:
        print(json.dumps(report))
    else:
        for k, v in report.items():
            print(f"{k}: {v}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
