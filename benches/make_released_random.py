"""Write random weights in the released files' exact layout: every key, shape and dtype (bf16)
of Wan2.1-T2V-1.3B's diffusion_pytorch_model.safetensors and TrackCraft3R's model.safetensors
as listed in tests/golden/real_checkpoint_manifest.json (about 6.4 GB for the two), plus a
512 x 4096 bf16 null context. Values are seeded and of sane scale (matrices uniform with
1/sqrt(fan_in), LoRA B ten times smaller, norms and gammas 1, biases small), so a forward pass
stays finite. For the bench's released-size case (`tc3r-bench --released DIR`); not for tests.

    python benches/make_released_random.py /tmp/released              # ~6.4 GB, a minute or two
    python benches/make_released_random.py /tmp/released2 --layers 2  # the first 2 DiT blocks only

With `--layers N` only the DiT blocks 0..N-1 are written (both files), at released dimensions:
the loader infers the layer count from the keys, so a load's per-block cost can be measured
without writing (or merging) all 30.
"""
import argparse
import json
import re
import struct
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
MANIFEST = ROOT / "tests/golden/real_checkpoint_manifest.json"


def bf16_bits(x: np.ndarray) -> np.ndarray:
    """float32 -> bfloat16 bit patterns, round to nearest even."""
    b = x.astype(np.float32, copy=False).view(np.uint32)
    r = (b >> 16) & 1
    r += 0x7FFF
    r += b
    r >>= 16
    return r.astype(np.uint16)


def values(key: str, shape, rng) -> np.ndarray:
    n = int(np.prod(shape)) if shape else 1
    last = key.rsplit(".", 1)[-1]
    if last == "gamma" or ("norm" in key and last == "weight" and len(shape) == 1):
        return np.ones(n, np.float32)
    if last == "bias" or len(shape) <= 1:
        a = 0.02
    elif "modulation" in key:
        a = 0.1
    else:
        fan_in = max(n // max(shape[0], 1), 1)
        a = (0.1 if "lora_B" in key else 1.0) / np.sqrt(fan_in)
    v = rng.random(n, dtype=np.float32)  # uniform in [-a, a), in place, float32 throughout
    v *= np.float32(2 * a)
    v -= np.float32(a)
    return v


def write_safetensors(path: Path, tensors: dict, rng):
    """Stream a bf16 safetensors file tensor by tensor (never the whole file in memory)."""
    header, offset = {}, 0
    for k in sorted(tensors):
        nbytes = 2 * int(np.prod(tensors[k])) if tensors[k] else 2
        header[k] = {"dtype": "BF16", "shape": tensors[k], "data_offsets": [offset, offset + nbytes]}
        offset += nbytes
    h = json.dumps(header, separators=(",", ":")).encode()
    h += b" " * (-len(h) % 8)
    tmp = path.with_suffix(".part")
    with open(tmp, "wb") as f:
        f.write(struct.pack("<Q", len(h)))
        f.write(h)
        for k in sorted(tensors):
            f.write(bf16_bits(values(k, tensors[k], rng)).tobytes())
    tmp.rename(path)
    print(f"{path}: {len(tensors)} tensors, {offset / 1e9:.2f} GB")


def keep_layers(tensors: dict, layers) -> dict:
    """The tensors of DiT blocks below `layers` (all of them when None), everything else whole."""
    if layers is None:
        return tensors
    block = re.compile(r"(?:^|\.)blocks\.(\d+)\.")
    out = {}
    for k, v in tensors.items():
        hit = block.search(k)
        if hit is None or int(hit.group(1)) < layers:
            out[k] = v
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("out", nargs="?", default="/tmp/released")
    ap.add_argument("--layers", type=int, default=None, help="write only DiT blocks 0..N-1")
    args = ap.parse_args()
    if args.layers is not None and not 1 <= args.layers <= 30:
        ap.error("--layers must be 1..30 (the released DiT has 30 blocks)")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    m = {name: keep_layers(t, args.layers) if isinstance(t, dict) else t
         for name, t in json.loads(MANIFEST.read_text()).items()}
    rng = np.random.default_rng(2026)
    write_safetensors(out / "diffusion_pytorch_model.safetensors",
                      m["wan2.1_t2v_1.3b/diffusion_pytorch_model.safetensors"], rng)
    write_safetensors(out / "model.safetensors", m["trackcraft3r/model.safetensors"], rng)
    ctx = np.zeros((512, 4096), np.float32)
    ctx[0] = rng.uniform(-1, 1, 4096)
    h = json.dumps({"null_context": {"dtype": "BF16", "shape": [512, 4096],
                                     "data_offsets": [0, 512 * 4096 * 2]}}).encode()
    h += b" " * (-len(h) % 8)
    with open(out / "null_context.safetensors", "wb") as f:
        f.write(struct.pack("<Q", len(h)) + h + bf16_bits(ctx).tobytes())
    print(f"{out / 'null_context.safetensors'}: 512 x 4096 bf16")


if __name__ == "__main__":
    main()
