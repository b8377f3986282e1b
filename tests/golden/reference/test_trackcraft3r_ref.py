"""The reference program reproduces the golden cases within tests/golden/README.md's tolerances:
every stage of tiny/ (and tiny_bf16/, computed by it, within 1e-5), the merged long-video
output of tiny_long/, and the T5 null context of t5/."""
import json
import sys
from pathlib import Path

import torch
from safetensors.torch import load_file

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
import trackcraft3r_ref as ref  # noqa: E402

GOLDEN = HERE.parent


def check(got, case, tol):
    inputs = ("query_uv", "runs")  # what the case gives rather than expects
    expected = {k: v.double() for k, v in load_file(GOLDEN / case / "expected.safetensors").items()
                if k not in inputs}
    assert set(got) <= set(expected), set(got) - set(expected)
    for name, want in expected.items():
        assert name in got, f"{case}: stage {name} not computed"
        g = got[name].double().reshape(want.shape)
        diff = float((g - want).abs().max())
        if name == "visibility":
            assert diff <= tol, f"{case}/{name}: max abs error {diff}"
        else:
            rel = diff / float(want.abs().max().clamp_min(1e-12))
            assert rel <= tol, f"{case}/{name}: relative error {rel}"


def with_queries(stages, case):
    uv = load_file(GOLDEN / case / "expected.safetensors")["query_uv"]
    return dict(stages, query_tracks=ref.query_tracks(stages["track_map"], uv))


def test_every_stage_of_tiny():
    check(with_queries(ref.track(GOLDEN / "tiny", {}), "tiny"), "tiny", 1e-3)


def test_every_stage_of_tiny_bf16():
    check(with_queries(ref.track(GOLDEN / "tiny_bf16", {}), "tiny_bf16"), "tiny_bf16", 1e-5)


def test_tiny_long_interleaved_and_merged():
    runs = json.loads((GOLDEN / "tiny_long" / "config.json").read_text())["runs"]
    check(ref.track_video(GOLDEN / "tiny_long", runs), "tiny_long", 1e-3)


def test_null_context_from_t5():
    cfg = json.loads((GOLDEN / "t5" / "t5_tiny_config.json").read_text())
    got = ref.null_context_from_t5(torch.load(GOLDEN / "t5" / "t5_tiny_bf16.pth"), cfg["text_len"])
    want = load_file(GOLDEN / "t5" / "t5_tiny_null_context.safetensors")["null_context"].double()
    assert float((got - want).abs().max() / want.abs().max()) <= 1e-3


def test_float32_on_the_weights_dtype():
    """Importers run it in other dtypes: nothing falls back to a global default dtype."""
    case = GOLDEN / "tiny"
    cfg = json.loads((case / "config.json").read_text())
    dit, vaes = ref.load_weights(case / "base_dit.safetensors", case / "trackcraft3r.safetensors",
                                 ref.lora_scale(cfg), torch.float32)
    assert all(v.dtype == torch.float32 for v in dit.values())
    x = torch.zeros(1, 2, 3, 32, 32)
    delta, vis = ref.forward(dit, vaes, cfg, x, x, torch.zeros(4, cfg["dit"]["text_dim"]))
    assert delta.dtype == torch.float32 and vis.shape == (1, 2, 3, 32, 32)
