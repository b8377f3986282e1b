"""TrackCraft3R as a trainable PyTorch module, in the released tensor layout.

The forward pass is the project's one PyTorch forward, SPEC.md's reference program
(tests/golden/reference/trackcraft3r_ref.py: per-frame Wan VAEs whose causal 3D kernels
contribute through their last temporal slice, dual latents, the Wan DiT with temporally
aligned 3D RoPE, one regression step at t = 4.96875), imported and run on this module's
parameters in float32, batches of clips in front. Parameters are kept under their checkpoint
names with their full released shapes (5D kernels, time_conv tensors), so saving writes files
the runtime's weight plan accepts unchanged; the DiT's LoRA pairs stay unmerged (W + B A is
formed in each forward). Gradients reach only the tensor slices the forward uses; the rest
stay at their (zero) init.

    python training/model.py --check tests/golden/tiny     # stage errors vs the golden tensors
    python training/model.py --write-expected crates/trackcraft3r/assets/demo  # the demo parity test's reference
"""
import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np
import torch
import torch.nn as nn

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests/golden/reference"))
import trackcraft3r_ref as ref  # noqa: E402

VAES = ref.VAE_PREFIXES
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
class VAE(nn.Module):
    """A Wan VAE's parameters under their checkpoint names (dots as "__"); the forward is
    the reference's, on these parameters."""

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

    def w(self, k):
        return self.p[k.replace(".", "__")]

    def weights(self):
        """name -> parameter, the mapping the reference's VAE reads."""
        return {k: self.w(k) for k in self.layout}

    def encode(self, x):
        return ref.VAE(self.weights()).encode(x)

    def decode(self, z):
        return ref.VAE(self.weights()).decode(z)

    def state(self):
        return {k: self.w(k).detach().clone() for k in self.layout}


# ------------------------------------------------------------------ DiT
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

    def weights(self):
        """name -> tensor, the mapping the reference's DiT reads: the parameters, with
        W + B A (alpha = rank) for each LoRA target, formed here so gradients reach A and B."""
        w = {k: self.w(k) for k in self.layout}
        for k, a in self.lora.items():
            if k.endswith("__lora_A"):
                m = k[: -len("__lora_A")].replace("__", ".") + ".weight"
                w[m] = w[m] + self.lora[k[: -len("A")] + "B"] @ a
        return w

    def forward(self, geo, null_context, timestep):
        """geo: (B, 32, T, h, w) geometry latents -> track-latent half (B, 32, T, h, w)."""
        return ref.dit_forward(self.weights(), self.cfg, geo, null_context, timestep)


# ------------------------------------------------------------------ pointmap (SPEC 2)
def pointmap(depth, fx_fy_cx_cy, w2c, max_depth=80.0, lo=2.0, hi=98.0):
    """numpy float64: recon (T,H,W,3), normalized, mean (3,), scale (the reference's pointmap)."""
    recon, normed, mean, scale = ref.pointmap(depth, fx_fy_cx_cy, w2c, max_depth, lo, hi)
    return recon.numpy(), normed.numpy(), mean.numpy(), float(scale)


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
        vaes = {name: getattr(self, name).weights() for name, _ in VAES}
        delta, vis = ref.forward(self.dit.weights(), vaes, self.cfg, rgb, normed, self.null_context)
        return delta, vis.mean(2)

    def track(self, clip, gain=1.0):
        """Full runtime-equivalent pass on one clip dict (numpy) -> track_map, visibility, recon.
        gain: what the residual decoder's output is divided by (1 for released files; a
        training model's decoder still carries the residual gain)."""
        cfg = self.cfg
        dev = self.null_context.device
        recon, normed, mean, scale = ref.pointmap(clip["depth_map"], clip["fx_fy_cx_cy"], clip["extrinsics_w2c"],
                                                  cfg["diag_max_depth"], cfg["percentile_lo"], cfg["percentile_hi"])
        rgb = torch.from_numpy(clip["rgb"]).float() * (2 / 255) - 1
        with torch.no_grad():
            delta, vis = self(rgb.permute(0, 3, 1, 2)[None].to(dev), normed.float().permute(0, 3, 1, 2)[None].to(dev))
        track = ref.track_map(delta[0] / gain, normed[0], mean, scale).numpy()
        return track.astype(np.float32), torch.sigmoid(vis[0]).cpu().numpy(), recon.numpy().astype(np.float32)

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
        if len(d.lora):
            cfg["lora"] = {"rank": lora_rank, "alpha": lora_rank, "targets": ["q", "k", "v", "o", "ffn.0", "ffn.2"]}
        else:  # before the LoRA stage: the checkpoint holds no pairs, and the config asks for none
            cfg.pop("lora", None)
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
