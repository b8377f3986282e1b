"""trackcraft3r.ray on a local Ray cluster (2 CPUs, 2 actors, the demo model on the default
wgpu adapter: lavapipe on a machine without a GPU): the 8 test clips give outputs identical
to the batch job's, a worker killed mid-run leaves no partial output while a rerun
completes the set, and scoring clips with ground truth on the cluster gives batch's metrics
and their mean.

py/tests/run.sh installs Ray into its virtual environment for this file; where it cannot be
installed, the tests are skipped with that reason (TC3R_RAY_SKIP)."""

import json
import os
import signal
import threading
import time
from pathlib import Path

import pytest

if os.environ.get("TC3R_RAY_SKIP"):
    pytest.skip(f"Ray is not installed: {os.environ['TC3R_RAY_SKIP']}", allow_module_level=True)
ray = pytest.importorskip("ray", reason="Ray is not installed (pip install 'trackcraft3r[ray]')")

import trackcraft3r  # noqa: E402
import trackcraft3r.ray as tray  # noqa: E402

from batch_clips import CORRUPT, GOOD, GT, MODEL, NO_GT, assert_complete, make_clips, make_gt_clips, mean_metrics  # noqa: E402


@pytest.fixture(scope="module")
def cluster():
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield
    ray.shutdown()


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """The clips and what the batch job makes of them (one tracker, one process)."""
    root = tmp_path_factory.mktemp("ray")
    data = make_clips(root / "clips")
    out = root / "batch"
    s = trackcraft3r.batch(data, out, trackcraft3r.load(**MODEL))
    assert (s["done"], s["failed"]) == (7, 1)
    return root, data, out


def run(data, out, **kw):
    return tray.run(data, out, **MODEL, device="gpu", actors=2, gpus_per_actor=0, cpus_per_actor=1, **kw)


def same_outputs(out, ref):
    for name in GOOD:
        a = (Path(out) / name / "tracks.npz").read_bytes()
        assert a == (Path(ref) / name / "tracks.npz").read_bytes(), f"{name} differs from batch"


def test_ray_pipeline_matches_batch(cluster, reference):
    root, data, ref = reference
    out = root / "ray"
    s = run(data, out)
    assert (s["done"], s["skipped"], s["failed"]) == (7, 0, 1), s
    assert [f["clip"] for f in s["failures"]] == [CORRUPT]
    assert [json.loads(x)["clip"] for x in (out / "failures.jsonl").read_text().splitlines()] == [CORRUPT]
    assert assert_complete(out) == GOOD
    same_outputs(out, ref)
    assert {r["clip"] for r in s["records"]} == set(GOOD) | {CORRUPT}
    # A rerun skips everything that is done.
    s = run(data, out)
    assert (s["done"], s["skipped"], s["failed"]) == (0, 7, 1), s


def test_a_killed_worker_leaves_no_partial_output_and_the_rerun_completes(cluster, reference):
    root, data, ref = reference
    out = root / "killed"
    workers = out / tray.WORKERS_DIR
    result = {}

    def first_run():
        try:
            result["summary"] = run(data, out)
        except Exception as e:  # Ray may give up on the killed actor's task; the rerun finishes
            result["error"] = e

    th = threading.Thread(target=first_run)
    th.start()
    killed = None
    deadline = time.monotonic() + 240
    while killed is None and th.is_alive() and time.monotonic() < deadline:
        # Kill the first actor seen working on a clip once at least one clip is done.
        done = [p for p in out.glob("*/done.json")] if out.exists() else []
        for beat in workers.glob("*.json") if workers.exists() else []:
            try:
                b = json.loads(beat.read_text())
            except (OSError, ValueError):
                continue
            if b.get("clip") and done:
                os.kill(b["pid"], signal.SIGKILL)
                killed = b
                break
        time.sleep(0.05)
    th.join(timeout=300)
    assert not th.is_alive(), "the first run did not finish"
    assert killed is not None, f"no worker was seen mid-clip: {result}"
    # Whatever the first run got done is complete; nothing is half-written under a clip name.
    assert set(assert_complete(out, clean=False)) <= set(GOOD)
    s = run(data, out)
    assert s["done"] + s["skipped"] == 7 and s["failed"] == 1, s
    assert assert_complete(out) == GOOD
    same_outputs(out, ref)


def test_an_eval_on_ray_gives_the_metrics_of_batch(cluster, tmp_path):
    data = make_gt_clips(tmp_path / "clips")
    ref = trackcraft3r.batch(data, tmp_path / "batch", trackcraft3r.load(**MODEL), score="official")
    s = run(data, tmp_path / "ray", score="official")
    assert (s["done"], s["failed"]) == (4, 0), s
    by = {r["clip"]: r for r in s["records"]}
    want = {r["clip"]: r for r in ref["records"]}
    for name in GT:
        assert by[name]["metrics"] == want[name]["metrics"], name
        assert "average_jaccard_th05" in by[name]["metrics"]
    assert by[NO_GT]["metrics"] == {}
    assert s["mean_metrics"] == pytest.approx(mean_metrics([by[n] for n in GT]), rel=1e-12)
    assert s["mean_metrics"] == pytest.approx(ref["mean_metrics"], rel=1e-12)
