"""The bench's PyTorch reference (torch_ref.py) reproduces golden/tiny in float32."""
import sys
from pathlib import Path

import torch
from safetensors.torch import load_file

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
import torch_ref  # noqa: E402

CASE = HERE.parent / "tests" / "golden" / "tiny"


def test_matches_golden_tiny():
    sec, stages = torch_ref.track(CASE, torch.device("cpu"))
    expected = load_file(CASE / "expected.safetensors")
    for name, got in stages.items():
        want = expected[name].double()
        got = got.double().cpu().reshape(want.shape)
        diff = float((got - want).abs().max())
        if name == "visibility":
            assert diff <= 1e-3, f"{name}: max abs error {diff}"
        else:
            rel = diff / float(want.abs().max())
            assert rel <= 1e-3, f"{name}: relative error {rel}"
    assert set(sec) == {"load_merge", "preprocess", "encode", "dit", "decode", "total"}
    assert all(v >= 0 for v in sec.values())


def test_frame_batching_gives_the_same_tracks():
    _, whole = torch_ref.track(CASE, torch.device("cpu"), frame_batch=0)
    _, batched = torch_ref.track(CASE, torch.device("cpu"), frame_batch=2)
    assert torch.allclose(whole["track_map"], batched["track_map"], rtol=1e-5, atol=1e-5)
