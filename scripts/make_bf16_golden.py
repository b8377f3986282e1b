"""Make tests/golden/tiny_bf16: golden/tiny with its model files stored in bfloat16.

The released checkpoints store every tensor in bfloat16 (LoRA pairs included), while the
official golden cases are float32. This converts tiny's base DiT, TrackCraft3R checkpoint
and null context to bfloat16 (round to nearest even, torch's conversion) and computes every
stage with the reference forward pass (tests/golden/reference/trackcraft3r_ref.py, the
project's PyTorch forward: docs/model.md as code, float64) on those same bf16 weights. The
reference merges LoRA in float64 and rounds each merged weight once to its base weight's stored
dtype (docs/model.md §8),
as the runtime does.

    python scripts/make_bf16_golden.py            # writes tests/golden/tiny_bf16/
"""
import json
import shutil
import sys
from pathlib import Path

import torch
from safetensors.torch import load_file, save_file

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tests/golden/reference"))
import trackcraft3r_ref as ref  # noqa: E402


def to_bf16(src: Path, dst: Path):
    tensors = {k: v.to(torch.bfloat16).contiguous() for k, v in load_file(src).items()}
    save_file(tensors, dst)


def main():
    src = ROOT / "tests/golden/tiny"
    out = ROOT / "tests/golden/tiny_bf16"
    out.mkdir(exist_ok=True)
    for name in ("base_dit.safetensors", "trackcraft3r.safetensors", "null_context.safetensors"):
        to_bf16(src / name, out / name)
    for name in ("config.json", "input.npz"):
        shutil.copyfile(src / name, out / name)
    stages = ref.track(out, {})
    want = load_file(src / "expected.safetensors")
    # Same sparse queries as tiny: integer pixel (u, v) of frame 0 -> track_map[:, v, u].
    uv = want["query_uv"].long()
    stages["query_uv"] = want["query_uv"].double()
    stages["query_tracks"] = stages["track_map"][:, uv[:, 1], uv[:, 0]]
    save_file({k: v.reshape(want[k].shape).float().contiguous() for k, v in stages.items()},
              out / "expected.safetensors")
    # How far bf16 weights move each stage from the f32 golden (what 1e-5 must tell apart).
    report = {}
    for k, v in stages.items():
        w = want[k].double()
        report[k] = float((v.reshape(w.shape) - w).abs().max() / w.abs().max().clamp_min(1e-12))
    (out / "bf16_vs_f32.json").write_text(json.dumps(report, indent=1) + "\n")
    for k, e in report.items():
        print(f"{k:22s} bf16 vs f32 golden {e:.2e}")


if __name__ == "__main__":
    main()
