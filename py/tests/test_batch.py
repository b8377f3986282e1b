"""The batch job from Python (trackcraft3r.batch / run_job: the code `trackcraft3r batch`
and the Ray workers run), the GPU id -> adapter mapping on made-up adapter lists, and the
Ray module's behaviour where Ray is not installed."""

import importlib.util
import json

import numpy as np
import pytest

import trackcraft3r
import trackcraft3r.ray as tray

from batch_clips import CORRUPT, GOOD, GT, MODEL, NO_GT, assert_complete, make_clips, make_gt_clips, mean_metrics


@pytest.fixture(scope="module")
def tracker():
    return trackcraft3r.load(**MODEL, device="gpu")


def test_batch_tracks_resumes_and_records_failures(tmp_path, tracker):
    data = make_clips(tmp_path / "clips")
    out = tmp_path / "out"
    s = trackcraft3r.batch(data, out, tracker)
    assert (s["done"], s["skipped"], s["failed"]) == (7, 0, 1)
    assert assert_complete(out) == GOOD
    fail = [json.loads(line) for line in (out / "failures.jsonl").read_text().splitlines()]
    assert [f["clip"] for f in fail] == [CORRUPT] and fail[0]["error"]
    assert json.loads((out / "summary.json").read_text())["done"] == 7
    rec = {r["clip"]: r for r in s["records"]}
    assert rec["f_first5"]["frames"] == 5 and rec["f_first5"]["status"] == "done"
    # The tracks are what Tracker.track gives for the same clip.
    clip = trackcraft3r.read_npz(data / "b_first6.npz")
    want = tracker.track(clip["rgb"], clip["depth_map"], clip["fx_fy_cx_cy"], clip["extrinsics_w2c"])
    got = trackcraft3r.read_npz(out / "b_first6" / "tracks.npz")
    assert (got["track_map"] == want["track_map"]).all()
    assert (got["visibility"] == want["visibility"]).all()

    before = (out / "a_full" / "done.json").read_bytes()
    s = trackcraft3r.batch(data, out, tracker)
    assert (s["done"], s["skipped"], s["failed"]) == (0, 7, 1)
    assert (out / "a_full" / "done.json").read_bytes() == before
    r = trackcraft3r.run_job(tracker, {"input": str(data / "a_full.npz"), "frames": 3}, out, force=True)
    assert r["status"] == "done" and r["frames"] == 3
    r = trackcraft3r.run_job(tracker, {"input": str(data / "missing.npz")}, out)
    assert r["status"] == "failed" and "does not exist" in r["error"]
    with pytest.raises(ValueError, match="unknown key"):
        trackcraft3r.run_job(tracker, {"input": "a.npz", "frame": 3}, out)


FAKE = [
    dict(name="llvmpipe", vendor=0x10005, device_type="Cpu", backend="Vulkan", pci_bus_id=""),
    dict(name="NVIDIA H100", vendor=0x10DE, device_type="DiscreteGpu", backend="Vulkan", pci_bus_id="0000:bb:00.0"),
    dict(name="NVIDIA H100", vendor=0x10DE, device_type="DiscreteGpu", backend="Vulkan", pci_bus_id="0000:1b:00.0"),
]
SMI = "0, GPU-aaaa, 00000000:1B:00.0\n1, GPU-bbbb, 00000000:BB:00.0\n"


def test_gpu_ids_map_to_adapters_on_fake_lists():
    assert trackcraft3r.adapter_for_gpu("0", SMI, FAKE) == 2
    assert trackcraft3r.adapter_for_gpu("GPU-bbbb", SMI, FAKE) == 1
    assert trackcraft3r.adapter_for_gpu("1", None, FAKE) == 1  # bus order without nvidia-smi
    assert tray.assigned_adapter(gpu_ids=[1], nvidia_smi=SMI, adapters=FAKE) == 1
    assert tray.assigned_adapter(gpu_ids=[], nvidia_smi=SMI, adapters=FAKE) is None
    assert trackcraft3r.visible_device(1, "3,1") == "1"
    with pytest.raises(ValueError, match="only 2 GPU adapter"):
        trackcraft3r.adapter_for_gpu("2", None, FAKE)
    with pytest.raises(ValueError, match="not among nvidia-smi"):
        trackcraft3r.adapter_for_gpu("5", SMI, FAKE)


def test_adapters_are_listed_and_loadable_by_index():
    found = trackcraft3r.list_adapters()
    assert found and [a["index"] for a in found] == list(range(len(found)))
    assert {"name", "vendor", "device_type", "backend", "pci_bus_id"} <= set(found[0])
    usable = [a for a in found if a["backend"] == "Vulkan"]
    t = trackcraft3r.load(**MODEL, adapter=usable[0]["index"])
    assert t.info()["adapter"] == usable[0]["name"] or usable[0]["name"] in t.info()["adapter"]
    with pytest.raises(trackcraft3r.TrackCraft3RError, match="index"):
        trackcraft3r.load(**MODEL, adapter=len(found) + 5)


@pytest.mark.skipif(importlib.util.find_spec("ray") is not None, reason="Ray is installed here")
def test_ray_module_imports_without_ray_and_says_how_to_install_it(tmp_path):
    with pytest.raises(ImportError, match=r"pip install 'trackcraft3r\[ray\]'"):
        tray.run(tmp_path, tmp_path / "out", **MODEL)


def test_batch_scores_the_clips_with_ground_truth(tmp_path, tracker):
    data = make_gt_clips(tmp_path / "clips")
    s = trackcraft3r.batch(data, tmp_path / "out", tracker, score="official")
    assert (s["done"], s["failed"]) == (4, 0), s
    by = {r["clip"]: r for r in s["records"]}
    for name in GT:
        m = by[name]["metrics"]
        assert 0.0 <= m["average_jaccard_th05"] <= 1.0 and "occlusion_accuracy_th05" in m, by[name]
        done = json.loads((tmp_path / "out" / name / "done.json").read_text())
        assert done["metrics"] == m
    assert by[NO_GT]["metrics"] == {}
    assert any("not scored" in w for w in by[NO_GT]["warnings"]), by[NO_GT]
    want = mean_metrics([by[n] for n in GT])
    assert s["mean_metrics"] == pytest.approx(want, rel=1e-12)
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert summary["mean_metrics"] == pytest.approx(want, rel=1e-12)
    # Another protocol is another setting: the done clips are redone only with force.
    job = trackcraft3r.list_jobs(str(data))[0]
    r = trackcraft3r.run_job(tracker, job, tmp_path / "out", score="tapvid3d")
    assert r["status"] == "skipped" and any("other settings" in w for w in r["warnings"]), r
    r = trackcraft3r.run_job(tracker, job, tmp_path / "out", score="tapvid3d", force=True)
    assert r["status"] == "done" and r["metrics"] != by[r["clip"]]["metrics"], r
    with pytest.raises(ValueError, match="score variant"):
        trackcraft3r.run_job(tracker, job, tmp_path / "out", score="paper")
    with pytest.raises(ValueError, match="alignment"):
        trackcraft3r.run_job(tracker, job, tmp_path / "out", score="official", align="umeyama")


def test_run_job_gives_frame_folders_without_depth_da3_geometry(tmp_path, tracker):
    # The golden DA3 model's frames (a folder of PNGs, no depth or cameras): with a geometry
    # model the clip is done as track_video does it; without one it fails, saying so.
    from pathlib import Path

    golden = Path(__file__).resolve().parents[2] / "tests" / "golden"
    frames = golden / "da3" / "anyview" / "frames"
    geo = trackcraft3r.load_geometry(golden / "da3" / "anyview", device="cpu", process_res=84)
    r = trackcraft3r.run_job(tracker, {"input": str(frames), "name": "views"}, tmp_path / "out", geometry=geo)
    assert r["status"] == "done", r
    got = np.load(tmp_path / "out" / "views" / "tracks.npz")
    want = tracker.track_video(frames, geo)
    assert np.array_equal(got["track_map"], want["track_map"])
    r = trackcraft3r.run_job(tracker, {"input": str(frames), "name": "bare"}, tmp_path / "out")
    assert r["status"] == "failed" and "no DA3 model" in r["error"], r
