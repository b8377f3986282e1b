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


def test_released_layout_and_bf16(tmp_path):
    """--released reads the released file names (here golden/tiny's files under them, with its
    config) on the synthetic clip, in float32 and in bfloat16; bf16 stays near f32."""
    import json

    for src, dst in (("base_dit.safetensors", "diffusion_pytorch_model.safetensors"),
                     ("trackcraft3r.safetensors", "model.safetensors"),
                     ("null_context.safetensors", "null_context.safetensors")):
        (tmp_path / dst).symlink_to(CASE / src)
    cfg = json.loads((CASE / "config.json").read_text())
    runs = {}
    for dt in (torch.float32, torch.bfloat16):
        torch_ref.DT = dt
        try:
            _, runs[dt] = torch_ref.track(None, torch.device("cpu"), released=(tmp_path, 5, 64, 96), config=cfg)
        finally:
            torch_ref.DT = torch.float32
    f32, bf16 = runs[torch.float32], runs[torch.bfloat16]
    assert f32["track_map"].shape == (5, 64, 96, 3)
    assert f32["visibility"].shape == (5, 64, 96)
    assert bool(torch.isfinite(f32["track_map"]).all()) and bool(torch.isfinite(bf16["track_map"]).all())
    assert bf16["dit_output"].dtype == torch.bfloat16
    err = (bf16["track_map"] - f32["track_map"]).abs().max() / f32["track_map"].abs().max()
    assert float(err) < 0.05, f"bf16 track map off f32 by {float(err)}"
