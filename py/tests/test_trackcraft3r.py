"""The installed wheel as a Python user runs it: golden reproduction, metrics, NPZ reading,
input conversions and clean Python exceptions on bad input.

Run by py/tests/run.sh in a fresh virtual environment where only the built wheel (plus numpy
and pytest) is installed; the golden files are read from the repository (TC3R_GOLDEN).
"""

import json
import os
import shutil
import struct
from pathlib import Path

import numpy as np
import pytest

import trackcraft3r

REPO = Path(__file__).resolve().parents[2]
GOLDEN = Path(os.environ.get("TC3R_GOLDEN", REPO / "tests" / "golden"))

_DTYPES = {"F32": np.float32, "F64": np.float64, "U8": np.uint8, "F16": np.float16, "I64": np.int64}


def read_safetensors(path):
    """A tiny safetensors reader: 8-byte little-endian header length, JSON header, raw data."""
    raw = Path(path).read_bytes()
    (n,) = struct.unpack("<Q", raw[:8])
    header = json.loads(raw[8 : 8 + n])
    data = raw[8 + n :]
    out = {}
    for name, info in header.items():
        if name == "__metadata__":
            continue
        a, b = info["data_offsets"]
        out[name] = np.frombuffer(data[a:b], dtype=_DTYPES[info["dtype"]]).reshape(info["shape"])
    return out


def case_files(case):
    d = GOLDEN / case
    return dict(
        base=d / "base_dit.safetensors",
        checkpoint=d / "trackcraft3r.safetensors",
        null_context=d / "null_context.safetensors",
        config=d / "config.json",
    )


def rel_err(got, want):
    assert got.shape == want.shape, (got.shape, want.shape)
    return float(np.max(np.abs(got.astype(np.float64) - want)) / np.max(np.abs(want)))


def abs_err(got, want):
    assert got.shape == want.shape, (got.shape, want.shape)
    return float(np.max(np.abs(got.astype(np.float64) - want)))


def track_npz(tracker, case, **kw):
    clip = trackcraft3r.read_npz(GOLDEN / case / "input.npz")
    return tracker.track(clip["rgb"], clip["depth_map"], clip["fx_fy_cx_cy"], clip["extrinsics_w2c"], **kw)


@pytest.fixture(scope="module")
def tiny_inputs():
    return dict(np.load(GOLDEN / "tiny" / "input.npz"))


@pytest.fixture(scope="module")
def cpu_tracker():
    return trackcraft3r.load(**case_files("tiny"), device="cpu")


@pytest.fixture(scope="module")
def cpu_baseline(cpu_tracker, tiny_inputs):
    i = tiny_inputs
    return cpu_tracker.track(i["rgb"], i["depth_map"], i["fx_fy_cx_cy"], i["extrinsics_w2c"])


def test_imported_from_the_installed_wheel():
    here = Path(trackcraft3r.__file__).resolve()
    assert REPO / "py" / "python" not in here.parents, f"imported the source tree, not the wheel: {here}"
    assert "site-packages" in here.parts, here
    assert trackcraft3r.__version__
    assert issubclass(trackcraft3r.TrackCraft3RError, RuntimeError)
    pkg = here.parent
    assert (pkg / "py.typed").exists() and (pkg / "_trackcraft3r.pyi").exists()
    assert "Track every frame-0 pixel" in trackcraft3r.Tracker.track.__doc__
    assert "null_context" in trackcraft3r.load.__doc__


# --- golden reproduction -------------------------------------------------------------------


def test_golden_tiny_bf16():
    """The released dtype: golden/tiny with every model tensor stored in bfloat16."""
    tracker = trackcraft3r.load(**case_files("tiny_bf16"), device="gpu")
    out = track_npz(tracker, "tiny_bf16")
    want = read_safetensors(GOLDEN / "tiny_bf16" / "expected.safetensors")
    assert rel_err(out["track_map"], want["track_map"]) <= 1e-5
    assert abs_err(out["visibility"], want["visibility"]) <= 1e-5


@pytest.mark.parametrize("device", ["gpu", "cpu"])
def test_golden_tiny(device):
    tracker = trackcraft3r.load(**case_files("tiny"), device=device)
    out = track_npz(tracker, "tiny")
    want = read_safetensors(GOLDEN / "tiny" / "expected.safetensors")
    assert out["track_map"].dtype == np.float32 and out["visibility"].dtype == np.float32
    assert out["track_map"].shape == (5, 64, 96, 3) and out["visibility"].shape == (5, 64, 96)
    assert rel_err(out["track_map"], want["track_map"]) <= 1e-5
    assert abs_err(out["visibility"], want["visibility"]) <= 1e-5
    assert rel_err(out["recon_map"], want["recon_map"]) <= 1e-5
    assert out["rgb"].dtype == np.uint8 and out["rgb"].shape == (5, 64, 96, 3)
    assert out["intrinsics"].shape == (4,) and out["extrinsics_w2c"].shape == (5, 4, 4)
    assert out["runs"] == [[0, 1, 2, 3, 4]]
    info = tracker.info()
    assert info["device"] == device
    assert info["config"]["dit"]["dim"] == 48 and info["settings"]["height"] == 64
    assert info["memory_peak"] >= info["memory_current"] > 0
    assert isinstance(info["adapter"], str) and info["adapter"]


def test_streamed_weights_give_the_resident_tracks():
    resident = track_npz(trackcraft3r.load(**case_files("tiny_bf16"), weights="resident"), "tiny_bf16")
    tracker = trackcraft3r.load(**case_files("tiny_bf16"), weights="streamed")
    assert tracker.info()["weights"] == "streamed"
    streamed = track_npz(tracker, "tiny_bf16")
    assert np.array_equal(resident["track_map"], streamed["track_map"])
    assert np.array_equal(resident["visibility"], streamed["visibility"])
    with pytest.raises(ValueError, match="weights"):
        trackcraft3r.load(**case_files("tiny"), weights="sometimes")
    with pytest.raises(trackcraft3r.TrackCraft3RError, match="over the budget"):
        trackcraft3r.load(**case_files("tiny"), max_memory=1024)


def test_precision_option():
    """precision="auto" on lavapipe (a CPU device) is f32; "f16" (with the GPU kernel family,
    forced by TRACKCRAFT3R_KERNELS) stays within the stated f16 bound of 1e-3 on the tracks;
    f16 with the CPU family, or a made-up precision, is refused."""
    want = read_safetensors(GOLDEN / "tiny" / "expected.safetensors")
    info = trackcraft3r.load(**case_files("tiny")).info()
    assert info["precision"] == "f32" and info["kernels"] == "cpu"
    with pytest.raises(trackcraft3r.TrackCraft3RError, match="f16 precision"):
        trackcraft3r.load(**case_files("tiny"), precision="f16")
    with pytest.raises(ValueError, match="precision"):
        trackcraft3r.load(**case_files("tiny"), precision="f8")
    os.environ["TRACKCRAFT3R_KERNELS"] = "gpu"
    try:
        tracker = trackcraft3r.load(**case_files("tiny"), precision="f16")
    except trackcraft3r.TrackCraft3RError as e:
        if "SHADER_F16" not in str(e):
            raise
        pytest.skip("this device has no f16 shaders: f16 precision is refused (as it must be)")
    finally:
        del os.environ["TRACKCRAFT3R_KERNELS"]
    assert tracker.info()["precision"] == "f16" and tracker.info()["kernels"] == "gpu"
    out = track_npz(tracker, "tiny")
    assert rel_err(out["track_map"], want["track_map"]) <= 1e-3
    assert abs_err(out["visibility"], want["visibility"]) <= 1e-3


def test_activations_option():
    """activations="auto" without a budget is f32; "f16" stores the DiT's activations as f16
    and stays within the stated bound of 3e-4 on the tracks; a made-up storage is refused."""
    want = read_safetensors(GOLDEN / "tiny" / "expected.safetensors")
    assert trackcraft3r.load(**case_files("tiny")).info()["activations"] == "f32"
    with pytest.raises(ValueError, match="activations"):
        trackcraft3r.load(**case_files("tiny"), activations="f8")
    tracker = trackcraft3r.load(**case_files("tiny"), activations="f16")
    assert tracker.info()["activations"] == "f16"
    out = track_npz(tracker, "tiny")
    assert rel_err(out["track_map"], want["track_map"]) <= 3e-4
    assert abs_err(out["visibility"], want["visibility"]) <= 3e-4


def test_golden_tiny_long_interleaved():
    tracker = trackcraft3r.load(**case_files("tiny_long"), device="gpu")
    out = track_npz(tracker, "tiny_long", interleave_stride=2)
    want = read_safetensors(GOLDEN / "tiny_long" / "expected.safetensors")
    assert out["runs"] == json.loads((GOLDEN / "tiny_long" / "config.json").read_text())["runs"]
    assert rel_err(out["track_map"], want["track_map"]) <= 1e-3
    assert abs_err(out["visibility"], want["visibility"]) <= 1e-3


@pytest.mark.parametrize("case", ["tiny", "tiny_long"])
@pytest.mark.parametrize("as_bool", [True, False])
def test_metrics_reproduce_golden(case, as_bool):
    m = dict(np.load(GOLDEN / case / "metric_input.npz"))
    vis = m["gt_visible"] if as_bool else m["gt_visible"].astype(np.float32)
    got = trackcraft3r.metrics(m["gt_tracks"], m["pred_tracks"], vis, m["pred_visibility"])
    want = json.loads((GOLDEN / case / "metric_expected.json").read_text())
    assert set(want) <= set(got), sorted(set(want) - set(got))
    for k, v in want.items():
        assert abs(got[k] - v) <= 1e-6, (k, got[k], v)


def test_metrics_alignments_and_errors():
    m = dict(np.load(GOLDEN / "tiny" / "metric_input.npz"))
    args = (m["gt_tracks"], m["pred_tracks"], m["gt_visible"], m["pred_visibility"])
    a = trackcraft3r.metrics(*args, align="ransac", seed=3)
    assert a == trackcraft3r.metrics(*args, align="ransac", seed=3)
    assert 0.0 <= a["average_jaccard_th05"] <= 1.0
    trackcraft3r.metrics(*args, align="none")
    with pytest.raises(ValueError, match="align"):
        trackcraft3r.metrics(*args, align="icp")
    with pytest.raises(ValueError, match=r"\(T, N, 3\)"):
        trackcraft3r.metrics(m["gt_tracks"][:, :, :2], *args[1:])
    with pytest.raises(ValueError, match="gt_visible"):
        trackcraft3r.metrics(args[0], args[1], m["gt_visible"][:, :5], args[3])


def test_metrics_tapvid3d_variant():
    m = dict(np.load(GOLDEN / "tiny" / "metric_input.npz"))
    args = (m["gt_tracks"], m["pred_tracks"], m["gt_visible"], m["pred_visibility"])
    p = trackcraft3r.metrics(*args, variant="tapvid3d", focal=(100.0, 100.0))
    for px in (1, 2, 4, 8, 16):
        assert 0.0 <= p[f"pts_within_{px}_th05"] <= 1.0
    assert "pts_within_0.1_th05" not in p
    with pytest.raises(ValueError, match="focal"):
        trackcraft3r.metrics(*args, variant="tapvid3d")
    with pytest.raises(ValueError, match="focal"):
        trackcraft3r.metrics(*args, focal=(1.0, 1.0))
    with pytest.raises(ValueError, match="variant"):
        trackcraft3r.metrics(*args, variant="paper", focal=(1.0, 1.0))


# --- NPZ reading ---------------------------------------------------------------------------


def test_read_npz_matches_numpy():
    got = trackcraft3r.read_npz(GOLDEN / "tiny" / "input.npz")
    with np.load(GOLDEN / "tiny" / "input.npz") as want:
        assert set(got) == set(want.files)
        for k in want.files:
            assert got[k].dtype == want[k].dtype and got[k].shape == want[k].shape, k
            np.testing.assert_array_equal(got[k], want[k])


def test_read_npz_decodes_user_jpegs():
    got = trackcraft3r.read_npz(GOLDEN / "tiny" / "user_input.npz")
    want = read_safetensors(GOLDEN / "tiny" / "user_input_decoded.safetensors")["rgb"]
    assert got["rgb"].dtype == np.uint8 and got["rgb"].shape == want.shape
    diff = np.abs(got["rgb"].astype(np.int32) - want.astype(np.int32))
    # Another JPEG decoder than OpenCV's may differ by a few levels.
    assert diff.max() <= 8 and diff.mean() < 1.0, (diff.max(), diff.mean())
    jpegs = got["images_jpeg_bytes"]
    assert jpegs.dtype == object and len(jpegs) == want.shape[0]
    assert all(isinstance(b, bytes) and b[:2] == b"\xff\xd8" for b in jpegs)
    assert got["depth_map"].shape == want.shape[:3]


def test_read_npz_errors(tmp_path):
    with pytest.raises(FileNotFoundError, match="nope.npz"):
        trackcraft3r.read_npz(tmp_path / "nope.npz")
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"this is not a zip archive at all" * 4)
    with pytest.raises(trackcraft3r.TrackCraft3RError):
        trackcraft3r.read_npz(bad)


VIDEOS = REPO / "crates" / "tc3r-io" / "tests" / "data" / "video"


def test_read_video_display_order_and_selection():
    v = trackcraft3r.read_video(VIDEOS / "bframes.mp4")
    assert v.dtype == np.uint8 and v.shape == (16, 48, 64, 3)
    # The fixture's frames brighten with their index: B-frames come out in display order.
    means = v.reshape(16, -1).mean(axis=1)
    assert np.all(np.diff(means) > 5), means
    sel = trackcraft3r.read_video(VIDEOS / "bframes.mp4", start=1, stride=3, max_frames=4)
    np.testing.assert_array_equal(sel, v[1:11:3])
    # 10 fps resampled to 5: every other frame.
    np.testing.assert_array_equal(trackcraft3r.read_video(VIDEOS / "bframes.mp4", fps=5), v[::2])
    assert trackcraft3r.read_video(VIDEOS / "rotated90.mp4").shape == (4, 48, 32, 3)


def test_read_video_errors(tmp_path):
    with pytest.raises(FileNotFoundError, match="nope.mp4"):
        trackcraft3r.read_video(tmp_path / "nope.mp4")
    with pytest.raises(ValueError, match="stride"):
        trackcraft3r.read_video(VIDEOS / "bframes.mp4", stride=0)
    with pytest.raises(trackcraft3r.TrackCraft3RError, match="no video track"):
        trackcraft3r.read_video(VIDEOS / "audio_only.m4a")
    cut = tmp_path / "cut.mp4"
    cut.write_bytes((VIDEOS / "bframes.mp4").read_bytes()[:1500])
    with pytest.raises(trackcraft3r.TrackCraft3RError, match="cut.mp4"):
        trackcraft3r.read_video(cut)


# --- input conversions ---------------------------------------------------------------------


def test_conversions_give_the_same_tracks(cpu_tracker, cpu_baseline, tiny_inputs):
    i = tiny_inputs
    # float64 depth, a non-contiguous rgb view, a (3, 3) K, float32 extrinsics as nested lists
    rgb_nc = np.ascontiguousarray(i["rgb"][:, :, ::-1, :])[:, :, ::-1, :]
    assert not rgb_nc.flags["C_CONTIGUOUS"]
    fx, fy, cx, cy = i["fx_fy_cx_cy"]
    k = np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1]])
    out = cpu_tracker.track(rgb_nc, i["depth_map"].astype(np.float64), k, i["extrinsics_w2c"].tolist())
    np.testing.assert_array_equal(out["track_map"], cpu_baseline["track_map"])
    np.testing.assert_array_equal(out["visibility"], cpu_baseline["visibility"])
    # (T, 3, 3) intrinsics and camera-to-world extrinsics with the c2w convention
    c2w = np.linalg.inv(i["extrinsics_w2c"])
    out = cpu_tracker.track(i["rgb"], i["depth_map"], np.stack([k] * 5), c2w, extrinsics="c2w")
    assert rel_err(out["track_map"], cpu_baseline["track_map"].astype(np.float64)) <= 1e-5
    assert abs_err(out["visibility"], cpu_baseline["visibility"].astype(np.float64)) <= 1e-5


def test_per_frame_intrinsics_and_3x4_extrinsics_are_read_like_clip_files(cpu_tracker, cpu_baseline, tiny_inputs):
    # The wheel reads camera arrays with the crate's readers, so it takes what an NPZ or the
    # CLI's --intrinsics / --extrinsics-file take: (T, 4) intrinsics, (T, 3, 4) [R | t].
    i = tiny_inputs
    t = i["rgb"].shape[0]
    k_t4 = np.tile(i["fx_fy_cx_cy"], (t, 1))
    assert k_t4.shape == (t, 4)
    out = cpu_tracker.track(i["rgb"], i["depth_map"], k_t4, i["extrinsics_w2c"][:, :3, :])
    np.testing.assert_array_equal(out["track_map"], cpu_baseline["track_map"])
    np.testing.assert_array_equal(out["visibility"], cpu_baseline["visibility"])
    varying = k_t4.copy()
    varying[2, 0] *= 1.5
    with pytest.raises(ValueError, match="intrinsics change at frame 2"):
        cpu_tracker.track(i["rgb"], i["depth_map"], varying, i["extrinsics_w2c"])
    with pytest.raises(ValueError, match=r"intrinsics have shape \(4, 4\)"):
        cpu_tracker.track(i["rgb"], i["depth_map"], k_t4[:4], i["extrinsics_w2c"])


# --- bad input: Python exceptions with useful messages --------------------------------------


def test_track_video_gets_da3_geometry_as_build_user_npz(cpu_tracker, tiny_inputs):
    # The golden DA3 model (random weights, the Hub's folder layout) on the tiny clip's frames:
    # track_video equals estimate + the build_user_npz construction + track.
    geo = trackcraft3r.load_geometry(GOLDEN / "da3" / "anyview", device="cpu", process_res=84)
    assert geo.info()["model"] == "da3-small" and "Geometry(" in repr(geo)
    rgb = tiny_inputs["rgb"]
    g = geo.estimate(rgb)
    t, h, w = rgb.shape[:3]
    assert g["depth"].shape == (t, h, w) and g["depth"].dtype == np.float32
    assert g["extrinsics_w2c"].shape == (t, 4, 4) and g["intrinsics"].shape == (t, 3, 3)
    assert g["chunks"] == [(0, t)] and g["planned_peak"] > 0
    # chunks of 2 frames overlapping by 1, aligned into frame 0's world
    chunked = trackcraft3r.load_geometry(GOLDEN / "da3" / "anyview", device="cpu", process_res=84, chunk_views=2)
    c = chunked.estimate(rgb)
    assert c["chunks"] == [(i, i + 2) for i in range(t - 1)]
    assert np.array_equal(c["depth"][:2], chunked.estimate(rgb[:2])["depth"])
    assert np.isfinite(c["extrinsics_w2c"]).all()
    streamed = trackcraft3r.load_geometry(GOLDEN / "da3" / "anyview", device="cpu", process_res=84, weights="streamed")
    assert np.array_equal(streamed.estimate(rgb)["depth"], g["depth"])
    with pytest.raises(ValueError, match="weights"):
        trackcraft3r.load_geometry(GOLDEN / "da3" / "anyview", device="cpu", weights="sometimes")
    with pytest.raises(ValueError, match="chunk_overlap needs chunk_views"):
        trackcraft3r.load_geometry(GOLDEN / "da3" / "anyview", device="cpu", chunk_overlap=1)
    out = cpu_tracker.track_video(GOLDEN / "tiny" / "input.npz", geo)
    assert np.array_equal(out["geometry"]["depth"], g["depth"])
    k = g["intrinsics"][0]
    w2c = g["extrinsics_w2c"].astype(np.float64)
    norm = (w2c @ np.linalg.inv(w2c[0])).astype(np.float32)
    want = cpu_tracker.track(rgb, g["depth"], [k[0, 0], k[1, 1], k[0, 2], k[1, 2]], norm)
    assert out["track_map"].shape == want["track_map"].shape
    assert abs_err(out["track_map"], want["track_map"].astype(np.float64)) < 1e-4
    assert abs_err(out["visibility"], want["visibility"].astype(np.float64)) < 1e-4
    # frames chosen before DA3 sees them
    two = cpu_tracker.track_video(GOLDEN / "tiny" / "input.npz", geo, stride=2, max_frames=2)
    assert two["track_map"].shape[0] == 2 and two["geometry"]["depth"].shape[0] == 2
    with pytest.raises(ValueError, match="frame rate"):
        cpu_tracker.track_video(GOLDEN / "tiny" / "input.npz", geo, fps=5.0)
    with pytest.raises(FileNotFoundError):
        trackcraft3r.load_geometry(GOLDEN / "tiny", device="cpu")


def test_wrong_dtype(cpu_tracker, tiny_inputs):
    i = tiny_inputs
    with pytest.raises(ValueError, match=r"rgb has dtype .*uint8"):
        cpu_tracker.track(i["rgb"].astype(np.float32), i["depth_map"], i["fx_fy_cx_cy"], i["extrinsics_w2c"])
    with pytest.raises(ValueError, match=r"rgb has dtype .*uint8"):
        cpu_tracker.track(i["rgb"].astype(np.uint16), i["depth_map"], i["fx_fy_cx_cy"], i["extrinsics_w2c"])
    with pytest.raises(ValueError, match=r"depth has dtype .*metres"):
        cpu_tracker.track(i["rgb"], (i["depth_map"] * 1000).astype(np.int32), i["fx_fy_cx_cy"], i["extrinsics_w2c"])
    with pytest.raises(ValueError, match="intrinsics"):
        cpu_tracker.track(i["rgb"], i["depth_map"], np.array(["a", "b", "c", "d"]), i["extrinsics_w2c"])


def test_wrong_shape(cpu_tracker, tiny_inputs):
    i = tiny_inputs
    with pytest.raises(ValueError, match=r"rgb has shape \(5, 64, 96\), expected \(T, H, W, 3\)"):
        cpu_tracker.track(i["rgb"][..., 0], i["depth_map"], i["fx_fy_cx_cy"], i["extrinsics_w2c"])
    with pytest.raises(ValueError, match=r"depth has shape \(5, 32, 96\), expected \(5, 64, 96\)"):
        cpu_tracker.track(i["rgb"], i["depth_map"][:, ::2], i["fx_fy_cx_cy"], i["extrinsics_w2c"])
    with pytest.raises(ValueError, match=r"intrinsics have shape \(3,\)"):
        cpu_tracker.track(i["rgb"], i["depth_map"], i["fx_fy_cx_cy"][:3], i["extrinsics_w2c"])
    with pytest.raises(ValueError, match=r"extrinsics_w2c has shape \(4, 4, 4\), expected \(5, 4, 4\)"):
        cpu_tracker.track(i["rgb"], i["depth_map"], i["fx_fy_cx_cy"], i["extrinsics_w2c"][:4])
    with pytest.raises(ValueError, match="multiples of 16"):
        cpu_tracker.track(i["rgb"], i["depth_map"], i["fx_fy_cx_cy"], i["extrinsics_w2c"], height=50)
    with pytest.raises(ValueError, match="resize"):
        cpu_tracker.track(i["rgb"], i["depth_map"], i["fx_fy_cx_cy"], i["extrinsics_w2c"], resize="crop")
    with pytest.raises(ValueError, match="w2c or c2w"):
        cpu_tracker.track(i["rgb"], i["depth_map"], i["fx_fy_cx_cy"], i["extrinsics_w2c"], extrinsics="cam")


def test_non_rigid_extrinsic(cpu_tracker, tiny_inputs):
    i = tiny_inputs
    e = i["extrinsics_w2c"].copy()
    e[2, :3, :3] *= 1.5
    with pytest.raises(ValueError, match="extrinsics of frame 2 are not a rigid transform"):
        cpu_tracker.track(i["rgb"], i["depth_map"], i["fx_fy_cx_cy"], e)
    e = i["extrinsics_w2c"].copy()
    e[1, 0, 0] = np.nan
    with pytest.raises(ValueError, match="frame 1 .*non-finite"):
        cpu_tracker.track(i["rgb"], i["depth_map"], i["fx_fy_cx_cy"], e)


def test_bad_values(cpu_tracker, tiny_inputs):
    i = tiny_inputs
    with pytest.raises(ValueError, match="principal point"):
        cpu_tracker.track(i["rgb"], i["depth_map"], [50.0, 50.0, 500.0, 30.0], i["extrinsics_w2c"])
    with pytest.raises(ValueError, match="no valid depth"):
        cpu_tracker.track(i["rgb"], np.zeros_like(i["depth_map"]), i["fx_fy_cx_cy"], i["extrinsics_w2c"])


def test_memory_budget(cpu_tracker, tiny_inputs):
    args = [tiny_inputs[k] for k in ("rgb", "depth_map", "fx_fy_cx_cy", "extrinsics_w2c")]
    with pytest.raises(trackcraft3r.TrackCraft3RError, match="over the budget"):
        cpu_tracker.track(*args, max_memory=1024)
    with pytest.raises(ValueError, match="max_memory"):
        cpu_tracker.track(*args, max_memory=0)


def test_masked_depth_warns(cpu_tracker, cpu_baseline, tiny_inputs):
    i = tiny_inputs
    d = i["depth_map"].copy()
    d[0, 0, 0] = np.nan
    with pytest.warns(UserWarning, match="NaN or infinite"):
        out = cpu_tracker.track(i["rgb"], d, i["fx_fy_cx_cy"], i["extrinsics_w2c"])
    assert any("NaN" in w for w in out["warnings"])


def test_model_folder_and_merged_weights_cache(tmp_path, cpu_baseline, tiny_inputs):
    """One folder of files under their released names; the second load takes the merged
    weights from the cache and tracks bit for bit as the first."""
    files = case_files("tiny")
    d = tmp_path / "weights"
    d.mkdir()
    shutil.copy(files["base"], d / "diffusion_pytorch_model.safetensors")
    shutil.copy(files["checkpoint"], d / "model.safetensors")
    shutil.copy(files["null_context"], d / "null_context.safetensors")
    i = tiny_inputs
    runs = []
    for want in ["written", "hit"]:
        t = trackcraft3r.load(model_dir=d, config=files["config"], device="cpu", merge_cache=tmp_path / "cache")
        assert t.info()["merge_cache"] == want
        runs.append(t.track(i["rgb"], i["depth_map"], i["fx_fy_cx_cy"], i["extrinsics_w2c"]))
    off = trackcraft3r.load(**files, device="cpu", merge_cache=False)
    assert off.info()["merge_cache"] == "off"
    for out in runs:
        np.testing.assert_array_equal(out["track_map"], cpu_baseline["track_map"])
        np.testing.assert_array_equal(out["visibility"], cpu_baseline["visibility"])
    with pytest.raises(TypeError, match="merge_cache"):
        trackcraft3r.load(**files, device="cpu", merge_cache=3)


def test_missing_files(tmp_path):
    files = case_files("tiny")
    for key in ["base", "checkpoint", "null_context", "config"]:
        args = dict(files, **{key: tmp_path / f"missing_{key}.safetensors"})
        with pytest.raises(FileNotFoundError, match=f"missing_{key}"):
            trackcraft3r.load(**args, device="cpu")


def test_corrupt_checkpoint(tmp_path):
    files = case_files("tiny")
    src = files["checkpoint"].read_bytes()
    cut = tmp_path / "truncated.safetensors"
    cut.write_bytes(src[: len(src) // 2])
    with pytest.raises(trackcraft3r.TrackCraft3RError, match="truncated.safetensors") as e:
        trackcraft3r.load(**dict(files, checkpoint=cut), device="cpu")
    assert isinstance(e.value, RuntimeError)
    garbage = tmp_path / "garbage.safetensors"
    garbage.write_bytes(b"\xff" * 64)
    with pytest.raises(trackcraft3r.TrackCraft3RError, match="garbage.safetensors"):
        trackcraft3r.load(**dict(files, base=garbage), device="cpu")
    # the checkpoint given as the base: keys the plan does not expect
    with pytest.raises(trackcraft3r.TrackCraft3RError):
        trackcraft3r.load(**dict(files, base=files["checkpoint"]), device="cpu")


def test_bad_load_arguments():
    with pytest.raises(ValueError, match="device"):
        trackcraft3r.load(**case_files("tiny"), device="tpu")
    with pytest.raises(ValueError, match="adapter"):
        trackcraft3r.load(**case_files("tiny"), device="cpu", adapter="llvmpipe")


# --- the built-in demo ---------------------------------------------------------------------


def test_demo_tracks_the_built_in_clip(tmp_path):
    out = trackcraft3r.demo(tmp_path / "d")  # device="gpu": lavapipe in CI
    tracks, preview = Path(out["tracks"]), Path(out["preview"])
    assert tracks == tmp_path / "d" / "tracks.npz" and preview == tmp_path / "d" / "preview.gif"
    assert preview.read_bytes()[:6] == b"GIF89a"
    npz = trackcraft3r.read_npz(tracks)
    assert npz["track_map"].shape == (8, 64, 96, 3) and npz["visibility"].shape == (8, 64, 96)
    assert np.isfinite(npz["track_map"]).all()
    assert isinstance(out["device"], str) and out["device"]
    rows = out["metrics"]
    assert set(rows) == {"TrackCraft3R (shipped)", "nothing moves", "copy recon_map[t, v, u]"}
    for m in rows.values():
        assert set(m) == {"average_jaccard", "average_pts_within_thresh", "occlusion_accuracy"}
        assert all(0.0 <= v <= 1.0 for v in m.values()), m
    model, still = rows["TrackCraft3R (shipped)"], rows["nothing moves"]
    assert model["average_pts_within_thresh"] > still["average_pts_within_thresh"]
    assert model["average_jaccard"] > still["average_jaccard"]


def test_demo_errors(tmp_path):
    with pytest.raises(ValueError, match="device"):
        trackcraft3r.demo(tmp_path / "d", device="tpu")
    f = tmp_path / "file"
    f.write_bytes(b"")
    with pytest.raises(ValueError, match="is a file"):
        trackcraft3r.demo(f)
    assert not (tmp_path / "d").exists()
