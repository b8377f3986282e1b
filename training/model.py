"""TrackCraft3R as a trainable PyTorch module, in the released tensor layout.

The forward pass is SPEC.md / shared/reference/trackcraft3r_ref.py (per-frame Wan VAEs whose
causal 3D kernels contribute through their last temporal slice, dual latents, the Wan DiT
with temporally aligned 3D RoPE, one regression step at t = 4.96875). Parameters are kept
under their checkpoint names with their full released shapes (5D kernels, time_conv
tensors), so saving writes files the runtime's weight plan accepts unchanged. Gradients
reach only the tensor slices the forward uses; the rest stay at their (zero) init.

    python training/model.py --check tests/golden/tiny     # stage errors vs the golden tensors
    python training/model.py --write-expected crates/trackcraft3r/assets/demo  # the demo parity test's reference
"""
import argparse
import json
import math
from pathlib import Path

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

LATENT_MEAN = [-0.7571, -0.7089, -0.9113, 0.1075, -0.1745, 0.9653, -0.1517, 1.5508,
               0.4134, -0.0715, 0.5517, -0.3632, -0.1922, -0.9497, 0.2503, -0.2921]
LATENT_STD = [2.8184, 1.4541, 2.3275, 2.6558, 1.2196, 1.7708, 2.6052, 2.0743,
              3.2687, 2.1526, 2.8652, 1.5579, 1.6382, 1.1253, 2.8251, 1.9160]
VAES = (("vae", "pipe.vae.model."), ("vae_pj", "pipe.vae_pj.model."), ("vae_vis", "pipe.vae_vis.model."))
LORA_TARGETS = ("self_attn.q", "self_attn.k", "self_attn.v", "self_attn.o",
                "cross_attn.q", "cross_attn.k", "cross_attn.v", "cross_attn.o", "ffn.0", "ffn.2")


# ------------------------------------------------------------------ layouts
def vae_layout(c, z=16):
    """name -> (shape, kind) of a Wan VAE with base width c, dim_mult (1,2,4,4), 2 res blocks."""
    L = {}

    def causal(p, o, i, k):
        L[p + ".weight"] = ((o, i, k, k, k), "causal")
        L[p + ".bias"] = ((o,), "bias")

    def conv2d(p, o, i, k):
        L[p + ".weight"] = ((o, i, k, k), "conv2d")
        L[p + ".bias"] = ((o,), "bias")

    def gamma(p, ch, images=False):
        L[p + ".gamma"] = ((ch, 1, 1) if images else (ch, 1, 1, 1), "gamma")

    def res(p, a, b):
        gamma(p + ".residual.0", a)
        causal(p + ".residual.2", b, a, 3)
        gamma(p + ".residual.3", b)
        causal(p + ".residual.6", b, b, 3)
        if a != b:
            causal(p + ".shortcut", b, a, 1)

    def attn(p, ch):
        gamma(p + ".norm", ch, True)
        conv2d(p + ".to_qkv", 3 * ch, ch, 1)
        conv2d(p + ".proj", ch, ch, 1)

    def time_conv(p, o, i):
        L[p + ".weight"] = ((o, i, 3, 1, 1), "unused")
        L[p + ".bias"] = ((o,), "unused")

    causal("encoder.conv1", c, 3, 3)
    dims = [c, c, 2 * c, 4 * c, 4 * c]
    i = 0
    for s in range(4):
        for r in range(2):
            res(f"encoder.downsamples.{i}", dims[s] if r == 0 else dims[s + 1], dims[s + 1])
            i += 1
        if s < 3:
            conv2d(f"encoder.downsamples.{i}.resample.1", dims[s + 1], dims[s + 1], 3)
            if s > 0:  # temperal_downsample (False, True, True)
                time_conv(f"encoder.downsamples.{i}.time_conv", dims[s + 1], dims[s + 1])
            i += 1
    top = 4 * c
    for p in ("encoder.middle", "decoder.middle"):
        res(p + ".0", top, top)
        attn(p + ".1", top)
        res(p + ".2", top, top)
    gamma("encoder.head.0", top)
    causal("encoder.head.2", 2 * z, top, 3)
    causal("conv1", 2 * z, 2 * z, 1)
    causal("conv2", z, z, 1)
    causal("decoder.conv1", top, z, 3)
    # RB(4c,4c) x3, up(4c->2c), RB(2c,4c), RB(4c,4c) x2, up(4c->2c), RB(2c,2c) x3, up(2c->c), RB(c,c) x3
    stages = [(4 * c, 4 * c), (2 * c, 4 * c), (2 * c, 2 * c), (c, c)]
    i = 0
    for s, (a, b) in enumerate(stages):
        for r in range(3):
            res(f"decoder.upsamples.{i}", a if r == 0 else b, b)
            i += 1
        if s < 3:
            conv2d(f"decoder.upsamples.{i}.resample.1", b // 2, b, 3)
            if s < 2:  # temporal upsampling on the first two
                time_conv(f"decoder.upsamples.{i}.time_conv", 2 * b, b)
            i += 1
    gamma("decoder.head.0", c)
    causal("decoder.head.2", 3, c, 3)
    return L


def dit_layout(cfg, in_dim, out_dim):
    D, Fd, tdim, fdim = cfg["dim"], cfg["ffn_dim"], cfg["text_dim"], cfg["freq_dim"]
    L = {"patch_embedding.weight": (D, in_dim, 1, 2, 2), "patch_embedding.bias": (D,),
         "text_embedding.0.weight": (D, tdim), "text_embedding.0.bias": (D,),
         "text_embedding.2.weight": (D, D), "text_embedding.2.bias": (D,),
         "time_embedding.0.weight": (D, fdim), "time_embedding.0.bias": (D,),
         "time_embedding.2.weight": (D, D), "time_embedding.2.bias": (D,),
         "time_projection.1.weight": (6 * D, D), "time_projection.1.bias": (6 * D,),
         "head.head.weight": (out_dim * 4, D), "head.head.bias": (out_dim * 4,),
         "head.modulation": (1, 2, D)}
    for b in range(cfg["num_layers"]):
        p = f"blocks.{b}."
        for a in ("self_attn", "cross_attn"):
            for m in "qkvo":
                L[p + f"{a}.{m}.weight"] = (D, D)
                L[p + f"{a}.{m}.bias"] = (D,)
            L[p + f"{a}.norm_q.weight"] = (D,)
            L[p + f"{a}.norm_k.weight"] = (D,)
        L[p + "ffn.0.weight"] = (Fd, D)
        L[p + "ffn.0.bias"] = (Fd,)
        L[p + "ffn.2.weight"] = (D, Fd)
        L[p + "ffn.2.bias"] = (D,)
        L[p + "modulation"] = (1, 6, D)
        L[p + "norm3.weight"] = (D,)
        L[p + "norm3.bias"] = (D,)
    return L


# ------------------------------------------------------------------ VAE
def rms(x, g):
    return F.normalize(x, dim=1, eps=1e-12) * math.sqrt(x.shape[1]) * g.reshape(1, -1, 1, 1)


class VAE(nn.Module):
    def __init__(self, c, z=16):
        super().__init__()
        self.layout = vae_layout(c, z)
        self.p = nn.ParameterDict()
        for k, (shape, kind) in self.layout.items():
            t = torch.zeros(shape)
            if kind == "gamma":
                t.fill_(1.0)
            elif kind in ("causal", "conv2d"):
                w = t[:, :, -1] if kind == "causal" else t
                fan_in = w[0].numel()
                w.normal_(0, 1.0 / math.sqrt(fan_in))
            self.p[k.replace(".", "__")] = nn.Parameter(t)
        self.register_buffer("lmean", torch.tensor(LATENT_MEAN).view(1, -1, 1, 1), persistent=False)
        self.register_buffer("lstd", torch.tensor(LATENT_STD).view(1, -1, 1, 1), persistent=False)

    def w(self, k):
        return self.p[k.replace(".", "__")]

    def has(self, k):
        return k.replace(".", "__") in self.p

    def conv(self, x, k, stride=1, pad=1):
        wt = self.w(k + ".weight")
        wt = wt[:, :, -1] if wt.dim() == 5 else wt
        return F.conv2d(x, wt, self.w(k + ".bias"), stride=stride, padding=pad)

    def res(self, x, k):
        h = self.conv(F.silu(rms(x, self.w(k + ".residual.0.gamma"))), k + ".residual.2")
        h = self.conv(F.silu(rms(h, self.w(k + ".residual.3.gamma"))), k + ".residual.6")
        return h + (self.conv(x, k + ".shortcut", pad=0) if self.has(k + ".shortcut.weight") else x)

    def attn(self, x, k):
        b, c, h, w = x.shape
        qkv = F.conv2d(rms(x, self.w(k + ".norm.gamma")), self.w(k + ".to_qkv.weight"), self.w(k + ".to_qkv.bias"))
        q, kk, v = [t.reshape(b, c, h * w).transpose(1, 2) for t in qkv.chunk(3, 1)]
        a = F.scaled_dot_product_attention(q, kk, v)
        a = a.transpose(1, 2).reshape(b, c, h, w)
        return F.conv2d(a, self.w(k + ".proj.weight"), self.w(k + ".proj.bias")) + x

    def blocks(self, x, prefix, n):
        for i in range(n):
            k = f"{prefix}.{i}"
            if self.has(k + ".residual.0.gamma"):
                x = self.res(x, k)
            elif prefix.startswith("encoder"):
                x = self.conv(F.pad(x, (0, 1, 0, 1)), k + ".resample.1", stride=2, pad=0)
            else:
                x = self.conv(F.interpolate(x, scale_factor=2, mode="nearest"), k + ".resample.1")
        return x

    def middle(self, x, k):
        return self.res(self.attn(self.res(x, k + ".0"), k + ".1"), k + ".2")

    def encode(self, x):
        x = self.blocks(self.conv(x, "encoder.conv1"), "encoder.downsamples", 11)
        x = self.middle(x, "encoder.middle")
        x = self.conv(F.silu(rms(x, self.w("encoder.head.0.gamma"))), "encoder.head.2")
        mu = self.conv(x, "conv1", pad=0)[:, :16]
        return (mu - self.lmean) / self.lstd

    def decode(self, z):
        x = self.conv(z * self.lstd + self.lmean, "conv2", pad=0)
        x = self.middle(self.conv(x, "decoder.conv1"), "decoder.middle")
        x = self.blocks(x, "decoder.upsamples", 15)
        return self.conv(F.silu(rms(x, self.w("decoder.head.0.gamma"))), "decoder.head.2")

    def state(self):
        return {k: self.w(k).detach().clone() for k in self.layout}


# ------------------------------------------------------------------ DiT
def layer_norm(x, w=None, b=None):
    return F.layer_norm(x, x.shape[-1:], w, b, eps=1e-6)


def rms_norm(x, w):
    return x * torch.rsqrt(x.pow(2).mean(-1, keepdim=True) + 1e-6) * w


def gelu(x):
    return F.gelu(x, approximate="tanh")


def rope_angles(frame, row, col, d):
    parts = [(d - 2 * (d // 3), frame), (d // 3, row), (d // 3, col)]
    return torch.cat([torch.outer(pos.double(), 10000.0 ** (-torch.arange(0, m, 2)[: m // 2].double() / m))
                      for m, pos in parts], 1).float()


def rope(x, cos, sin):  # x (B, heads, N, d)
    a, b = x[..., 0::2], x[..., 1::2]
    return torch.stack([a * cos - b * sin, a * sin + b * cos], -1).flatten(-2)


class DiT(nn.Module):
    """The Wan DiT; LoRA (alpha = rank) on the targets when lora_rank > 0."""

    def __init__(self, cfg, in_dim=32, out_dim=32):
        super().__init__()
        self.cfg = cfg
        self.layout = dit_layout(cfg, in_dim, out_dim)
        self.p = nn.ParameterDict()
        for k, shape in self.layout.items():
            t = torch.zeros(shape)
            if k.endswith("norm_q.weight") or k.endswith("norm_k.weight") or k.endswith("norm3.weight"):
                t.fill_(1.0)
            elif k.endswith(".weight"):
                fan_in = int(np.prod(shape[1:]))
                t.normal_(0, 1.0 / math.sqrt(fan_in))
            elif k.endswith("modulation"):
                t.normal_(0, 0.02)
            self.p[k.replace(".", "__")] = nn.Parameter(t)
        self.lora = nn.ParameterDict()

    def w(self, k):
        return self.p[k.replace(".", "__")]

    def add_lora(self, rank, seed=0):
        g = torch.Generator().manual_seed(seed)
        for b in range(self.cfg["num_layers"]):
            for t in LORA_TARGETS:
                m = f"blocks.{b}.{t}"
                o, i = self.layout[m + ".weight"]
                self.lora[(m + ".lora_A").replace(".", "__")] = nn.Parameter(
                    torch.randn(rank, i, generator=g) / math.sqrt(i))
                self.lora[(m + ".lora_B").replace(".", "__")] = nn.Parameter(torch.zeros(o, rank))

    def lin(self, x, p):
        wt = self.w(p + ".weight")
        a = self.lora.get((p + ".lora_A").replace(".", "__")) if len(self.lora) else None
        if a is not None:
            wt = wt + self.lora[(p + ".lora_B").replace(".", "__")] @ a
        return x @ wt.T + self.w(p + ".bias")

    def constants(self, null_context, timestep):
        half = self.cfg["freq_dim"] // 2
        f = 10000.0 ** (-torch.arange(half, dtype=torch.float64) / half)
        s = torch.cat([torch.cos(timestep * f), torch.sin(timestep * f)]).float()
        t_emb = self.lin(F.silu(self.lin(s, "time_embedding.0")), "time_embedding.2")
        t_mod = self.lin(F.silu(t_emb), "time_projection.1").reshape(6, -1)
        ctx = self.lin(gelu(self.lin(null_context, "text_embedding.0")), "text_embedding.2")
        return t_emb, t_mod, ctx

    def block(self, i, x, t_mod, ctx, cos, sin):
        p = f"blocks.{i}."
        B, N, D = x.shape
        H = self.cfg["num_heads"]
        heads = lambda y: y.reshape(y.shape[0], y.shape[1], H, -1).transpose(1, 2)
        s1, c1, g1, s2, c2, g2 = self.w(p + "modulation")[0] + t_mod
        y = layer_norm(x) * (1 + c1) + s1
        q = heads(rms_norm(self.lin(y, p + "self_attn.q"), self.w(p + "self_attn.norm_q.weight")))
        k = heads(rms_norm(self.lin(y, p + "self_attn.k"), self.w(p + "self_attn.norm_k.weight")))
        v = heads(self.lin(y, p + "self_attn.v"))
        a = F.scaled_dot_product_attention(rope(q, cos, sin), rope(k, cos, sin), v)
        x = x + g1 * self.lin(a.transpose(1, 2).reshape(B, N, D), p + "self_attn.o")
        y = layer_norm(x, self.w(p + "norm3.weight"), self.w(p + "norm3.bias"))
        c = ctx.unsqueeze(0).expand(B, -1, -1)
        q = heads(rms_norm(self.lin(y, p + "cross_attn.q"), self.w(p + "cross_attn.norm_q.weight")))
        k = heads(rms_norm(self.lin(c, p + "cross_attn.k"), self.w(p + "cross_attn.norm_k.weight")))
        v = heads(self.lin(c, p + "cross_attn.v"))
        a = F.scaled_dot_product_attention(q, k, v)
        x = x + self.lin(a.transpose(1, 2).reshape(B, N, D), p + "cross_attn.o")
        y = layer_norm(x) * (1 + c2) + s2
        return x + g2 * self.lin(gelu(self.lin(y, p + "ffn.0")), p + "ffn.2")

    def forward(self, geo, null_context, timestep):
        """geo: (B, 32, T, h, w) geometry latents -> track-latent half (B, 32, T, h, w)."""
        B, C2, T, h, wd = geo.shape
        t_emb, t_mod, ctx = self.constants(null_context, timestep)
        x5 = torch.cat([geo, geo[:, :, :1].expand(-1, -1, T, -1, -1)], 2)
        hp, wp = h // 2, wd // 2
        patches = x5.reshape(B, C2, 2 * T, hp, 2, wp, 2).permute(0, 2, 3, 5, 1, 4, 6).reshape(B, 2 * T * hp * wp, -1)
        pe = self.w("patch_embedding.weight")[:, :, 0].reshape(self.layout["patch_embedding.weight"][0], -1)
        x = patches @ pe.T + self.w("patch_embedding.bias")
        per = hp * wp
        frame = torch.arange(2 * T).repeat_interleave(per) % T
        row = torch.arange(hp).repeat_interleave(wp).repeat(2 * T)
        col = torch.arange(wp).repeat(2 * T * hp)
        ang = rope_angles(frame, row, col, self.cfg["dim"] // self.cfg["num_heads"])
        cos, sin = torch.cos(ang), torch.sin(ang)
        for i in range(self.cfg["num_layers"]):
            x = self.block(i, x, t_mod, ctx, cos, sin)
        shift, scale = self.w("head.modulation")[0] + t_emb
        out = self.lin(layer_norm(x) * (1 + scale) + shift, "head.head")
        out = out.reshape(B, 2 * T, hp, wp, 2, 2, -1).permute(0, 6, 1, 2, 4, 3, 5).reshape(B, -1, 2 * T, h, wd)
        return out[:, :, T:]


# ------------------------------------------------------------------ pointmap (SPEC 2)
def pointmap(depth, fx_fy_cx_cy, w2c, max_depth=80.0, lo=2.0, hi=98.0):
    """numpy float64: recon (T,H,W,3), normalized, mean (3,), scale."""
    depth = np.asarray(depth, np.float64)
    fx, fy, cx, cy = [float(v) for v in fx_fy_cx_cy]
    T, H, W = depth.shape
    v, u = np.meshgrid(np.arange(H, dtype=np.float64), np.arange(W, dtype=np.float64), indexing="ij")
    pts = []
    for j in range(T):
        z = depth[j]
        p = np.stack([(u - cx) / fx * z, (v - cy) / fy * z, z, np.ones_like(z)], -1)
        m = np.asarray(w2c[0], np.float64) @ np.linalg.inv(np.asarray(w2c[j], np.float64))
        pts.append((p.reshape(-1, 4) @ m.T)[:, :3].reshape(H, W, 3))
    pts = np.stack(pts)
    pts[..., 2] = pts[..., 2].clip(1e-6, max_depth)
    z = pts[..., 2].reshape(-1)
    zlo, zhi = np.percentile(z, lo), np.percentile(z, hi)
    inl = (pts[..., 2] >= zlo) & (pts[..., 2] <= zhi)
    mean = pts[inl].mean(0)
    scale = np.linalg.norm(pts[inl] - mean, axis=-1).max()
    return pts, (pts - mean) / (scale + 1e-6), mean, scale


# ------------------------------------------------------------------ whole model
class TrackCraft3R(nn.Module):
    def __init__(self, cfg):
        super().__init__()
        self.cfg = cfg
        c = cfg["vae"]["dim"]
        self.vae, self.vae_pj, self.vae_vis = VAE(c), VAE(c), VAE(c)
        self.dit = DiT(cfg["dit"])
        self.register_buffer("null_context", torch.zeros(1, cfg["dit"]["text_dim"]))

    def forward(self, rgb, normed):
        """rgb (B,T,3,H,W) in [-1,1], normed (B,T,3,H,W) -> delta (B,T,3,H,W), vis logits (B,T,H,W)."""
        B, T = rgb.shape[:2]
        flat = lambda x: x.reshape(B * T, *x.shape[2:])
        lat = torch.cat([self.vae.encode(flat(rgb)), self.vae_pj.encode(flat(normed))], 1)  # (BT,32,h,w)
        h, w = lat.shape[-2:]
        geo = lat.reshape(B, T, 32, h, w).permute(0, 2, 1, 3, 4)
        out = self.dit(geo, self.null_context, self.cfg["timestep"]).permute(0, 2, 1, 3, 4).reshape(B * T, 32, h, w)
        delta = self.vae.decode(out[:, :16])
        vis = self.vae_vis.decode(out[:, 16:]).mean(1)
        return delta.reshape(B, T, 3, *delta.shape[-2:]), vis.reshape(B, T, *vis.shape[-2:])

    def track(self, clip):
        """Full runtime-equivalent pass on one clip dict (numpy) -> track_map, visibility, recon."""
        cfg = self.cfg
        recon, normed, mean, scale = pointmap(clip["depth_map"], clip["fx_fy_cx_cy"], clip["extrinsics_w2c"],
                                              cfg["diag_max_depth"], cfg["percentile_lo"], cfg["percentile_hi"])
        rgb = torch.from_numpy(clip["rgb"]).float() * (2 / 255) - 1
        nt = torch.from_numpy(normed).float()
        with torch.no_grad():
            delta, vis = self(rgb.permute(0, 3, 1, 2)[None], nt.permute(0, 3, 1, 2)[None])
        delta = delta[0].permute(0, 2, 3, 1).double().numpy()
        track = (delta + normed[0]) * (scale + 1e-6) + mean
        return track.astype(np.float32), torch.sigmoid(vis[0]).numpy(), recon.astype(np.float32)

    # ---------------------------------------------------------- files in the released layout
    def save(self, out_dir, lora_rank):
        """base_dit.safetensors (Wan keys, 16-channel patch embedding/head) + trackcraft3r.safetensors."""
        from safetensors.torch import save_file
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        d = self.dit
        base = {k: d.w(k).detach().clone().contiguous() for k in d.layout}
        # the checkpoint replaces these: the base keeps the Wan 16-in / 16-out shapes
        base["patch_embedding.weight"] = base["patch_embedding.weight"][:, :16].contiguous()
        out_dim = base["head.head.weight"].shape[0] // 4
        keep = torch.arange(out_dim * 4).reshape(4, out_dim)[:, :16].reshape(-1)
        base["head.head.weight"] = base["head.head.weight"][keep].contiguous()
        base["head.head.bias"] = base["head.head.bias"][keep].contiguous()
        save_file(base, str(out / "base_dit.safetensors"))
        ck = {}
        for k, v in d.lora.items():
            name = k.replace("__", ".")
            ck["pipe.dit." + name + ".default.weight"] = v.detach().clone().contiguous()
        for k in ("patch_embedding.weight", "patch_embedding.bias", "head.head.weight", "head.head.bias",
                  "head.modulation"):
            ck["pipe.dit." + k] = d.w(k).detach().clone().contiguous()
        for name, prefix in VAES:
            for k, v in getattr(self, name).state().items():
                ck[prefix + k] = v.contiguous()
        save_file(ck, str(out / "trackcraft3r.safetensors"))
        save_file({"null_context": self.null_context.detach().clone().contiguous()},
                  str(out / "null_context.safetensors"))
        cfg = dict(self.cfg)
        cfg["dit"] = dict(cfg["dit"], in_dim=16, out_dim=16, patch_size=[1, 2, 2], eps=1e-6)
        cfg["lora"] = {"rank": lora_rank, "alpha": lora_rank, "targets": ["q", "k", "v", "o", "ffn.0", "ffn.2"]}
        (out / "config.json").write_text(json.dumps(cfg, indent=2) + "\n")


def load_released(case):
    """Build a TrackCraft3R from files in the released layout (LoRA merged into the base)."""
    from safetensors.torch import load_file
    case = Path(case)
    cfg = json.loads((case / "config.json").read_text())
    m = TrackCraft3R(cfg)
    base = load_file(str(case / "base_dit.safetensors"))
    ck = load_file(str(case / "trackcraft3r.safetensors"))
    with torch.no_grad():
        for k in m.dit.layout:
            src = ck.get("pipe.dit." + k, base.get(k))
            m.dit.w(k).copy_(src.float())
        for k, a in ck.items():
            if k.startswith("pipe.dit.") and ".lora_A." in k:
                mod = k[len("pipe.dit."):].split(".lora_A.")[0]
                b = ck[k.replace(".lora_A.", ".lora_B.")]
                m.dit.w(mod + ".weight").add_(b.float() @ a.float())
        for name, prefix in VAES:
            v = getattr(m, name)
            for k in v.layout:
                v.w(k).copy_(ck[prefix + k].float())
        m.null_context = load_file(str(case / "null_context.safetensors"))["null_context"].float()
    return m


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--check", help="a case directory with expected.safetensors (golden/tiny)")
    ap.add_argument("--write-expected", metavar="DIR",
                    help="a model directory with clip.npz (crates/trackcraft3r/assets/demo): write this forward's float32 "
                         "track_map and visibility on the clip to DIR/expected.safetensors")
    a = ap.parse_args()
    from safetensors.numpy import load_file, save_file
    if a.write_expected:
        d = Path(a.write_expected)
        track, vis, _ = load_released(d).track(dict(np.load(d / "clip.npz")))
        save_file({"track_map": np.ascontiguousarray(track, np.float32),
                   "visibility": np.ascontiguousarray(vis, np.float32)}, str(d / "expected.safetensors"))
        print("wrote", d / "expected.safetensors")
        return
    if not a.check:
        ap.error("one of --check or --write-expected is required")
    m = load_released(a.check)
    # layouts match the files exactly
    ck = load_file(str(Path(a.check) / "trackcraft3r.safetensors"))
    for name, prefix in VAES:
        got = {prefix + k: tuple(s) for k, (s, _) in getattr(m, name).layout.items()}
        want = {k: tuple(v.shape) for k, v in ck.items() if k.startswith(prefix)}
        assert got == want, (name, set(got) ^ set(want))
    inp = dict(np.load(Path(a.check) / "input.npz"))
    track, vis, recon = m.track(inp)
    exp = load_file(str(Path(a.check) / "expected.safetensors"))
    for k, g in (("track_map", track), ("visibility", vis), ("recon_map", recon)):
        e = exp[k].reshape(g.shape)
        print(f"{k:12s} {np.abs(g - e).max() / max(np.abs(e).max(), 1e-12):.2e}")


if __name__ == "__main__":
    main()
