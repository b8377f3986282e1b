"""Writes the torch.save fixtures of tests/pth.rs (run from this folder; needs torch).

    python make_pth.py

legacy.pth: the legacy (pre-zip) format, `_use_new_zipfile_serialization=False`, of an
OrderedDict with a bf16 vector, a transposed (non-contiguous) f32 matrix and an f16 matrix.
one_entry.pth: the zip format of an OrderedDict holding a single tensor (one SETITEM).
"""
from collections import OrderedDict

import torch

sd = OrderedDict(
    w=torch.tensor([1.0, 2.0], dtype=torch.bfloat16),
    v=torch.arange(6, dtype=torch.float32).reshape(2, 3).t(),
    h=torch.tensor([[0.5, -1.0], [3.0, 4.0]], dtype=torch.float16),
)
torch.save(sd, "legacy.pth", _use_new_zipfile_serialization=False)
torch.save(OrderedDict(w=torch.tensor([1.0, 2.0], dtype=torch.bfloat16)), "one_entry.pth")
