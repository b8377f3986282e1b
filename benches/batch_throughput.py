"""Throughput of `trackcraft3r batch` (one process, the model loaded once) against one
`trackcraft3r track` process per clip, on the demo model (crates/trackcraft3r/assets/demo) and clips made from
the demo clip (small perturbations, so that every clip is tracked for real).

    cargo build --release -p trackcraft3r-cli
    python benches/batch_throughput.py --bin target/release/trackcraft3r --clips 16

Prints clips/s for both and writes benches/results/batch_throughput.json (and .md).
Needs numpy only.
"""

import argparse
import json
import platform
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
DEMO = REPO / "crates" / "trackcraft3r" / "assets" / "demo"
MODEL = [
    "--base", str(DEMO / "base_dit.safetensors"),
    "--checkpoint", str(DEMO / "trackcraft3r.safetensors"),
    "--null-context", str(DEMO / "null_context.safetensors"),
    "--config", str(DEMO / "config.json"),
]


def make_clips(folder, n):
    src = np.load(DEMO / "clip.npz")
    rng = np.random.default_rng(0)
    for i in range(n):
        rgb = np.clip(src["rgb"].astype(np.int32) + rng.integers(-3, 4, src["rgb"].shape), 0, 255).astype(np.uint8)
        np.savez(
            folder / f"clip_{i:03d}.npz",
            rgb=rgb,
            depth_map=src["depth_map"].astype(np.float32) * np.float32(1 + 0.01 * i),
            fx_fy_cx_cy=src["fx_fy_cx_cy"].astype(np.float64),
            extrinsics_w2c=src["extrinsics_w2c"].astype(np.float64),
        )


def timed(cmd):
    t = time.monotonic()
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    return time.monotonic() - t


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--bin", default=str(REPO / "target" / "release" / "trackcraft3r"))
    ap.add_argument("--clips", type=int, default=16)
    ap.add_argument("--out", default=str(REPO / "benches" / "results"))
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        data = tmp / "clips"
        data.mkdir()
        make_clips(data, a.clips)
        clips = sorted(data.glob("*.npz"))
        # Warm the driver's shader cache and the page cache once, outside the timings.
        timed([a.bin, "track", *MODEL, "--input", str(clips[0]), "--output", str(tmp / "warm.npz"), "--quiet"])
        batch_s = timed([a.bin, "batch", *MODEL, "--input", str(data), "--output", str(tmp / "batch"), "--quiet"])
        per = tmp / "per"
        per.mkdir()
        single_s = sum(
            timed([a.bin, "track", *MODEL, "--input", str(c), "--output", str(per / c.name), "--quiet"]) for c in clips
        )
        summary = json.loads((tmp / "batch" / "summary.json").read_text())
        assert summary["done"] == a.clips, summary
        same = all((per / c.name).read_bytes() == (tmp / "batch" / c.stem / "tracks.npz").read_bytes() for c in clips)
    res = {
        "clips": a.clips,
        "clip": "demo clip, 8 frames at 64x96, demo model (crates/trackcraft3r/assets/demo)",
        "batch_seconds": round(batch_s, 3),
        "batch_clips_per_s": round(a.clips / batch_s, 3),
        "batch_seconds_per_clip_tracked": round(summary["seconds_per_clip"], 3),
        "one_process_per_clip_seconds": round(single_s, 3),
        "one_process_per_clip_clips_per_s": round(a.clips / single_s, 3),
        "speedup": round(single_s / batch_s, 2),
        "outputs_identical": same,
        "machine": f"{platform.processor() or platform.machine()}, {platform.node()}",
        "command": f"python benches/batch_throughput.py --bin {a.bin} --clips {a.clips}",
    }
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "batch_throughput.json").write_text(json.dumps(res, indent=2) + "\n")
    md = (
        f"Machine: {res['machine']}.\n\n"
        f"| clips | batch (s) | batch clips/s | one process per clip (s) | clips/s | speedup |\n"
        f"| ---: | ---: | ---: | ---: | ---: | ---: |\n"
        f"| {a.clips} | {batch_s:.2f} | {a.clips / batch_s:.2f} | {single_s:.2f} | {a.clips / single_s:.2f} | {single_s / batch_s:.2f}x |\n"
    )
    (out / "batch_throughput.md").write_text(md)
    print(json.dumps(res, indent=2))
    print(md)


if __name__ == "__main__":
    main()
