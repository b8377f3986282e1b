"""DA3 forward: this runtime (`trackcraft3r geometry`) beside the `depth-anything-3` package's
PyTorch forward, on the same machine, the same random weights and the same frames, one after
the other in one run.

    pip install --no-deps depth-anything-3==0.1.1 && pip install einops addict omegaconf \
        opencv-python-headless
    cargo build -p trackcraft3r-cli
    python3 benches/da3_vs_torch.py --preset da3-large --views 1 4 --height 336 --width 504

The package's model is built with its default (random) initialization and saved with
`save_pretrained` (config.json + model.safetensors, f32) into `--work`; our binary reads that
folder. PyTorch runs the network in f32 without autocast (`model.model(...)`, the goldens'
reference; its own `forward` would autocast) on `--threads` CPU threads, timed from the
normalized input to the outputs. Ours is `geometry`'s `estimate` time: the input processor,
the forward on the Vulkan device (lavapipe on a machine without a GPU) and the official
outputs at the frames' resolution. Prints one markdown row per view count.
"""

import argparse
import os
import re
import subprocess
import sys
import time

import numpy as np
import torch

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.join(HERE, "..", "tests", "golden", "da3"))
import da3_env  # noqa: E402,F401  (import stand-ins: nothing downloaded)
import depth_anything_3.api as api  # noqa: E402
import cv2  # noqa: E402


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--preset", default="da3-large")
    ap.add_argument("--views", type=int, nargs="+", default=[1, 4])
    ap.add_argument("--height", type=int, default=336)
    ap.add_argument("--width", type=int, default=504)
    ap.add_argument("--threads", type=int, default=os.cpu_count())
    ap.add_argument("--work", default="/tmp/tc3r-da3-bench")
    ap.add_argument("--binary", default=os.path.join(HERE, "..", "target", "debug", "trackcraft3r"))
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    model_dir = os.path.join(a.work, a.preset)
    torch.manual_seed(0)
    model = api.DepthAnything3(model_name=a.preset).eval()
    if not os.path.exists(os.path.join(model_dir, "model.safetensors")):
        model.save_pretrained(model_dir)
    h, w = a.height, a.width
    assert h % 14 == 0 and w % 14 == 0 and max(h, w) == 504, "frames DA3 processes as they are"
    rng = np.random.default_rng(0)
    print(f"| {a.preset}, {h}x{w} | views | PyTorch f32 CPU s ({a.threads} threads) | ours s | ours / PyTorch |")
    print("| --- | ---: | ---: | ---: | ---: |")
    for v in a.views:
        frames = rng.integers(0, 256, size=(v, h, w, 3), dtype=np.uint8)
        fdir = os.path.join(a.work, f"frames_{v}")
        os.makedirs(fdir, exist_ok=True)
        for i, f in enumerate(frames):
            cv2.imwrite(os.path.join(fdir, f"{i:04d}.png"), f[:, :, ::-1])
        mean = np.array([0.485, 0.456, 0.406], np.float32)[:, None, None]
        std = np.array([0.229, 0.224, 0.225], np.float32)[:, None, None]
        x = (frames.transpose(0, 3, 1, 2).astype(np.float32) / 255 - mean) / std
        x = torch.from_numpy(x)[None]
        with torch.no_grad():
            t0 = time.perf_counter()
            model.model(x, None, None, [], False, False, "saddle_balanced")
            torch_s = time.perf_counter() - t0
        out = subprocess.run(
            [a.binary, "geometry", "--da3", model_dir, "--input", fdir, "--output", os.path.join(a.work, f"geo_{v}"),
             "--process-res", "504", "--quiet"],
            check=True, capture_output=True, text=True,
        ).stdout
        ours = float(re.search(r"estimate ([0-9.]+)s", out).group(1))
        print(f"| | {v} | {torch_s:.1f} | {ours:.1f} | {ours / torch_s:.2f} |", flush=True)
        print("  " + out.strip().splitlines()[0], file=sys.stderr)


if __name__ == "__main__":
    main()
