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

The forward itself is the project's one PyTorch forward, the float64 reading reference
(tests/golden/reference/trackcraft3r_ref.py), imported: this script runs it in float32 (or
bfloat16) on CUDA when available (--device), with sizes from config.json, and times it.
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
from safetensors.torch import load_file

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests/golden/reference"))
import trackcraft3r_ref as ref  # noqa: E402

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


# The released model's sizes and the official constants (what the runtime resolves when the
# released files come without a config.json; LoRA alpha = rank, so scale 1). The VAE sizes
# come from the weights' shapes.
RELEASED_CONFIG = {
    "dit": {"num_heads": 12, "num_layers": 30, "eps": 1e-6, "freq_dim": 256},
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
    sec = {}
    t = 0.0

    def mark(name):
        nonlocal t
        sync(dev)
        now = time.perf_counter()
        sec[name] = now - t
        t = now

    with torch.no_grad():
        t = time.perf_counter()
        dit, vaes = ref.load_weights(base_path, ckpt_path, ref.lora_scale(cfg), DT, dev)
        null_context = load_file(case / "null_context.safetensors")["null_context"].to(dev, DT)
        mark("load_merge")

        inp = np.load(case / "input.npz") if released is None else synthetic_clip(frames, height, width)
        rgb = (torch.from_numpy(inp["rgb"]).to(DT) * (2 / 255) - 1).to(dev)
        recon, normed, mean, scale = ref.pointmap(inp["depth_map"], inp["fx_fy_cx_cy"], inp["extrinsics_w2c"],
                                                  cfg["diag_max_depth"], cfg["percentile_lo"], cfg["percentile_hi"])
        normed32 = normed.to(dev, DT)
        mark("preprocess")

        stages = {}
        delta, vis = ref.forward(dit, vaes, cfg, rgb.permute(0, 3, 1, 2)[None], normed32.permute(0, 3, 1, 2)[None],
                                 null_context, stages, frame_batch, mark)
        track_map = ref.track_map(delta[0], normed[0], mean, scale)
        visibility = ref.visibility(vis[0]).cpu()
        mark("decode")
    sec["total"] = sum(sec.values())
    stages = {k: stages[k] for k in ("rgb_latents", "pj_latents", "dit_output", "delta_decoded", "vis_decoded")}
    stages.update(track_map=track_map, visibility=visibility)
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
