"""Import the `depth-anything-3` 0.1.1 package for golden making, with nothing downloaded.

The package's model code needs torch, einops, addict, omegaconf, numpy, cv2 (and PIL); its
`api` module also imports export, pose-alignment and torchvision helpers that the network does
not use. This module stands in for those before the import:

- `torch.jit.script` becomes the identity (torch 2.16 has none; `utils/geometry.py` decorates
  with it);
- `torchvision.transforms` gets `ToTensor`, `Normalize` and `CenterCrop` written here with
  torchvision's arithmetic: ToTensor = uint8 HWC -> float32 CHW divided by 255 (one f32
  division), Normalize = `(x - mean) / std` in f32 with mean/std as f32 tensors, CenterCrop =
  top `int(round((H - h) / 2))`, left likewise (Python's round: half to even);
- `depth_anything_3.utils.export` and `depth_anything_3.utils.pose_align` are empty stand-ins
  (GLB/COLMAP export and Umeyama pose alignment are not on the inference path without input
  poses).
"""

import sys
import types

import numpy as np
import torch

torch.jit.script = lambda f: f


class _ToTensor:
    def __call__(self, pic):
        a = np.asarray(pic)
        if a.ndim == 2:
            a = a[:, :, None]
        t = torch.from_numpy(np.ascontiguousarray(a)).permute(2, 0, 1).contiguous()
        return t.to(torch.float32).div(255)


class _Normalize:
    def __init__(self, mean, std):
        self.mean = torch.as_tensor(mean, dtype=torch.float32)[:, None, None]
        self.std = torch.as_tensor(std, dtype=torch.float32)[:, None, None]

    def __call__(self, t):
        return t.sub(self.mean).div(self.std)


class _CenterCrop:
    def __init__(self, size):
        self.size = size

    def __call__(self, t):
        h, w = self.size
        H, W = t.shape[-2:]
        top = int(round((H - h) / 2.0))
        left = int(round((W - w) / 2.0))
        return t[..., top : top + h, left : left + w]


def _install():
    tv = types.ModuleType("torchvision")
    tvt = types.ModuleType("torchvision.transforms")
    tvt.ToTensor, tvt.Normalize, tvt.CenterCrop = _ToTensor, _Normalize, _CenterCrop
    tv.transforms = tvt
    sys.modules.setdefault("torchvision", tv)
    sys.modules.setdefault("torchvision.transforms", tvt)
    ex = types.ModuleType("depth_anything_3.utils.export")
    ex.export = None
    sys.modules.setdefault("depth_anything_3.utils.export", ex)
    pa = types.ModuleType("depth_anything_3.utils.pose_align")
    pa.align_poses_umeyama = None
    pa.batch_align_poses_umeyama = None
    sys.modules.setdefault("depth_anything_3.utils.pose_align", pa)


_install()

from depth_anything_3.api import DepthAnything3  # noqa: E402
from depth_anything_3.utils.io.input_processor import InputProcessor  # noqa: E402

__all__ = ["DepthAnything3", "InputProcessor"]
