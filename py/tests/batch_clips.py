"""Test clips for the batch and Ray tests: seven made from the demo clip (crates/trackcraft3r/assets/demo) by
frame subsets and small perturbations, plus one corrupt NPZ."""

from pathlib import Path

import numpy as np

import trackcraft3r

REPO = Path(__file__).resolve().parents[2]
DEMO = REPO / "crates" / "trackcraft3r" / "assets" / "demo"
MODEL = dict(
    base=str(DEMO / "base_dit.safetensors"),
    checkpoint=str(DEMO / "trackcraft3r.safetensors"),
    null_context=str(DEMO / "null_context.safetensors"),
    config=str(DEMO / "config.json"),
)
GT = ["w_full", "w_first5", "w_even_frames"]
NO_GT = "x_no_ground_truth"
GOOD = ["a_full", "b_first6", "c_even_frames", "d_brighter", "e_deeper", "f_first5", "g_noisy"]
CORRUPT = "h_corrupt"


def make_clips(folder):
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    src = trackcraft3r.read_npz(DEMO / "clip.npz")
    t = src["rgb"].shape[0]
    rng = np.random.default_rng(7)
    for name in GOOD:
        frames = {"b_first6": list(range(6)), "c_even_frames": list(range(0, t, 2)), "f_first5": list(range(5))}.get(
            name, list(range(t))
        )
        rgb = src["rgb"][frames].copy()
        depth = src["depth_map"][frames].astype(np.float32)
        if name == "d_brighter":
            rgb = np.minimum(rgb.astype(np.int32) + 20, 255).astype(np.uint8)
        elif name == "e_deeper":
            depth = depth * np.float32(1.1)
        elif name == "g_noisy":
            rgb = np.clip(rgb.astype(np.int32) + rng.integers(-3, 4, rgb.shape), 0, 255).astype(np.uint8)
        np.savez(
            folder / f"{name}.npz",
            rgb=rgb,
            depth_map=depth,
            fx_fy_cx_cy=np.asarray(src["fx_fy_cx_cy"], dtype=np.float64),
            extrinsics_w2c=np.asarray(src["extrinsics_w2c"][frames], dtype=np.float64),
        )
    good = (folder / "a_full.npz").read_bytes()
    (folder / f"{CORRUPT}.npz").write_bytes(good[: len(good) // 2])
    return folder


def assert_complete(out, clean=True):
    """Every clip folder under `out` is complete; with `clean`, no temporary is left."""
    names = []
    for p in sorted(Path(out).iterdir()):
        if p.name.startswith("."):
            if p.name != ".workers":
                assert not clean, f"temporary {p.name} left in {out}"
            continue
        if p.is_dir():
            assert (p / "done.json").is_file(), f"{p.name} has no done.json"
            assert (p / "tracks.npz").is_file(), f"{p.name} has no tracks.npz"
            names.append(p.name)
    return names


def make_gt_clips(folder):
    """Three clips with ground truth (WorldTrack layout: tracks_XYZ, visibility,
    extrinsics_w2c_gt) made from the demo's clip_worldtrack.npz by frame subsets, plus one
    clip without ground truth."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    src = trackcraft3r.read_npz(DEMO / "clip_worldtrack.npz")
    t = src["rgb"].shape[0]
    for name, frames in zip(GT, [list(range(t)), list(range(5)), list(range(0, t, 2))]):
        arrays = {k: (v if k == "fx_fy_cx_cy" else v[frames]) for k, v in src.items()}
        np.savez(folder / f"{name}.npz", **arrays)
    np.savez(
        folder / f"{NO_GT}.npz",
        **{k: v for k, v in src.items() if k not in ("tracks_XYZ", "visibility", "extrinsics_w2c_gt")},
    )
    return folder


def mean_metrics(records):
    keys = records[0]["metrics"].keys()
    return {k: sum(r["metrics"][k] for r in records) / len(records) for k in keys}
