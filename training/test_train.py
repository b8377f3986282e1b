"""train.py's run state: stopping and continuing gives the same weights, bit for bit on the CPU,
as a run that never stopped; the model forward reproduces golden/tiny; export writes files in
the released layout. A tiny recipe (VAE width 2, two steps of each stage, 2 clips)."""
import json
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
import model as M  # noqa: E402
import train  # noqa: E402

STEPS = ["--vae-steps", "2", "--base-steps", "2", "--lora-steps", "2", "--e2e-steps", "2"]
TOTAL = 8


def tiny(run, data, *extra):
    return ["--run", str(run), "--data", str(data), "--vae-dim", "2", "--clips", "2", "--latent-clips", "1",
            "--vae-batch", "2", "--dit-batch", "2", "--e2e-batch", "1", "--ae-frames", "1",
            "--log-every", "1", "1", "1", "1", "--save-min", "0", "--no-baseline", *STEPS, *extra]


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("runs")
    data = tmp / "clips"
    straight = tmp / "straight"
    train.main(tiny(straight, data, "--new", "--eval-clips", "0"))
    split = tmp / "split"
    # the split run also evaluates (proxy metrics, the decoder ceiling's latent fit): that must not
    # touch the training state either
    evals = ["--eval-clips", "1", "--fit-steps", "2", "--fit-clips", "1", "--eval-every", "2", "2", "1", "2"]
    train.main(tiny(split, data, "--new", "--stop-after-steps", "3", *evals))  # stops inside the base stage
    mid = train.Run.read_state(split)[0]
    log = (split / "log.jsonl").read_text()
    train.main(["--run", str(split), "--export", str(tmp / "early")])  # before the LoRA stage
    assert (split / "log.jsonl").read_text() == log, "an export leaves the run's log alone"
    train.main(["--run", str(split), "--stop-after-steps", "7"])  # inside the end-to-end stage
    mid2 = train.Run.read_state(split)[0]
    train.main(["--run", str(split)])
    return straight, split, mid, mid2, tmp / "early"


def test_continued_run_equals_unbroken_run(runs):
    straight, split, mid, mid2, _ = runs
    assert (mid["stage"], mid["step"], mid["global_step"]) == ("base", 1, 3)
    assert (mid2["stage"], mid2["step"], mid2["global_step"]) == ("e2e", 1, 7)
    ma, ta = train.Run.read_state(straight)
    mb, tb = train.Run.read_state(split)
    assert ma["stage"] == mb["stage"] == "done"
    assert ma["steps_done"] == mb["steps_done"] == {"vae": 2, "base": 2, "lora": 2, "e2e": 2}
    model = [k for k in ta if k.startswith("model.")]
    assert any(".lora." in k for k in model) and len(model) > 400
    assert set(ta) == set(tb)
    for k in model:
        assert torch.equal(ta[k], tb[k]), k


def test_state_is_compact_and_the_log_has_no_repeated_steps(runs):
    split = runs[1]
    meta, tensors = train.Run.read_state(split)
    assert meta["compact"], "5D kernels with zero temporal slices are stored as their last slice"
    size = (split / "state.safetensors").stat().st_size
    full = sum(v.numel() * v.element_size() for v in tensors.values())
    assert size < full
    recs = [json.loads(ln) for ln in (split / "log.jsonl").read_text().splitlines()]
    steps = [r["global_step"] for r in recs if r["event"] == "train"]
    assert steps == list(range(1, TOTAL + 1))
    assert [r["event"] for r in recs].count("resume") == 2
    evals = [r for r in recs if r["event"] == "eval"]
    assert evals and all(np.isfinite(r["ratio"]) and np.isfinite(r["static_drift"]) for r in evals)
    assert any("fit_ratio" in r for r in evals)
    assert not list(split.glob(".*tmp"))
    st = train.main(["--run", str(split), "--status"])
    assert st["stage"] == "done" and st["last_eval"]["event"] == "eval"


def test_a_run_cannot_be_started_twice(runs):
    straight = runs[0]
    with pytest.raises(SystemExit):
        train.main(tiny(straight, straight.parent / "clips", "--new"))


def test_export_writes_the_released_layout(runs, tmp_path):
    straight = runs[0]
    train.main(["--run", str(straight), "--export", str(tmp_path / "model")])
    net = M.load_released(tmp_path / "model")
    assert json.loads((tmp_path / "model" / "config.json").read_text())["vae"]["dim"] == 2
    clip = dict(np.load(HERE.parent / "crates/trackcraft3r/assets/demo/clip.npz"))
    track, vis, _ = net.track(clip)
    assert track.shape == clip["gt_track_map"].shape and np.isfinite(track).all()
    # the export folds the residual gain out of the decoder: the training model's own tracks
    run = train.Run(straight, train.Run.read_state(straight)[0]["recipe"], torch.device("cpu"), 0)
    run.load(*train.Run.read_state(straight))
    own, _, _ = run.net.track(clip, gain=train.DELTA_GAIN)
    assert np.abs(own - track).max() <= 1e-5 * np.abs(own).max()
    assert summary_steps(tmp_path / "model") == TOTAL


def test_export_before_the_lora_stage_declares_no_lora(runs):
    early = runs[4]
    assert "lora" not in json.loads((early / "config.json").read_text())
    net = M.load_released(early)
    assert not len(net.dit.lora)
    assert summary_steps(early) == 3


def summary_steps(d):
    s = json.loads((Path(d) / "train_summary.json").read_text())
    return sum(s[f"{k}_steps"] for k in train.STAGES)


def test_model_reproduces_golden_tiny():
    case = HERE.parent / "tests/golden/tiny"
    net = M.load_released(case)
    track, vis, _ = net.track(dict(np.load(case / "input.npz")))
    from safetensors.numpy import load_file
    exp = load_file(str(case / "expected.safetensors"))
    assert np.abs(track - exp["track_map"]).max() <= 1e-3 * np.abs(exp["track_map"]).max()
    assert np.abs(vis - exp["visibility"]).max() <= 1e-3
