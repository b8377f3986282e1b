"""Training data for the demo model: generated clips (training/scene.py) prepared as the
training targets, and the pool of training clips the sampler draws from.

Seeds: training clips are TRAIN_SEED0 + i; model selection (the proxy metrics logged while
training) uses SELECT_SEED0..; the held-out evaluation (docs/demo.md) uses 0..49.
"""
import os
from collections import OrderedDict
from pathlib import Path

import numpy as np

import model as M
import scene

TRAIN_SEED0 = 1_000_000  # training clips use seeds 1e6.. ; evaluation uses 0..999
SELECT_SEED0 = 5000  # model selection (proxy metrics while training): seeds 5000..
MOVING_N = 0.005  # a residual over this (normalized pointmap units, about 0.05 scene units) is a moving pixel


def prepare(clip, cfg):
    """A generated clip -> what training reads: rgb (T,H,W,3) uint8, normed (T,H,W,3)
    normalized pointmap, target (T,H,W,3) residual normalized(gt_track) - normalized_0 in the
    clip's own normalization (SPEC 2), vis (T,H,W) ground-truth visibility."""
    _, normed, mean, scale = M.pointmap(clip["depth_map"], clip["fx_fy_cx_cy"], clip["extrinsics_w2c"],
                                        cfg["diag_max_depth"], cfg["percentile_lo"], cfg["percentile_hi"])
    target = (clip["gt_track_map"].astype(np.float64) - mean) / (scale + 1e-6) - normed[0]
    return {"rgb": clip["rgb"], "normed": normed.astype(np.float32), "target": target.astype(np.float32),
            "vis": clip["gt_visibility"]}


class ClipPool:
    """The n training clips (seeds TRAIN_SEED0 + i), prepared and cached as .npz files in
    `folder`: each is generated on first use (deterministically, so any machine rebuilds the
    same pool) and the `ram` most recently used stay in memory."""

    def __init__(self, folder, n, cfg, ram=256):
        self.folder, self.n, self.cfg, self.ram = Path(folder), n, cfg, ram
        self.folder.mkdir(parents=True, exist_ok=True)
        self.mem = OrderedDict()

    def __len__(self):
        return self.n

    def __getitem__(self, i):
        if not 0 <= i < self.n:
            raise IndexError(f"clip {i} of a pool of {self.n}")
        if i in self.mem:
            self.mem.move_to_end(i)
            return self.mem[i]
        f = self.folder / f"clip_{TRAIN_SEED0 + i}.npz"
        if not f.exists():
            tmp = f.with_name(f".{f.name}.{os.getpid()}.tmp")
            with open(tmp, "wb") as fh:
                np.savez(fh, **prepare(scene.generate(TRAIN_SEED0 + i), self.cfg))
            os.replace(tmp, f)
        with np.load(f) as z:
            item = {k: z[k] for k in z.files}
        if self.ram > 0:
            self.mem[i] = item
            if len(self.mem) > self.ram:
                self.mem.popitem(last=False)
        return item


def moving_mask(tgt):
    """Residual (..., 3, H, W) -> (..., 1, H, W) 1.0 where the pixel moves (|residual| > MOVING_N)."""
    return (tgt.norm(dim=-3, keepdim=True) > MOVING_N).to(tgt.dtype)
