"""Dense 3D tracking with TrackCraft3R on any Vulkan GPU: numpy arrays in and out, no PyTorch.

>>> import trackcraft3r
>>> tracker = trackcraft3r.load("base.safetensors", "model.safetensors", "null_context.safetensors")
>>> clip = trackcraft3r.read_npz("clip.npz")
>>> frames = trackcraft3r.read_video("clip.mp4", fps=10)  # (T, H, W, 3) uint8, display order
>>> out = tracker.track_video("clip.mp4")  # depth and cameras from DA3 (trackcraft3r.load_geometry)
>>> out = tracker.track(clip["rgb"], clip["depth_map"], clip["fx_fy_cx_cy"], clip["extrinsics_w2c"])
>>> out["track_map"].shape  # (T, H, W, 3): the frame-0 pixel (u, v) is out["track_map"][:, v, u]
>>> tracker.viewer(out, "tracks.html")  # an interactive 3D viewer: open it in a browser
>>> trackcraft3r.demo("trackcraft3r-demo")["metrics"]  # the built-in model on the built-in clip
>>> trackcraft3r.batch("clips/", "out/", tracker)  # many clips, resumable (trackcraft3r batch)

Many clips across GPUs and machines: :mod:`trackcraft3r.ray` (``pip install 'trackcraft3r[ray]'``).

Errors are Python exceptions with the runtime's message: ``FileNotFoundError`` for missing
files, ``ValueError`` for bad input, :class:`TrackCraft3RError` (a ``RuntimeError``) for the
rest.
"""

import json as _json
import os as _os
import time as _time

from . import _trackcraft3r as _ext
from ._trackcraft3r import (
    Geometry,
    TrackCraft3RError,
    Tracker,
    __version__,
    adapter_for_gpu,
    demo,
    list_adapters,
    list_jobs,
    load,
    load_geometry,
    metrics,
    read_npz,
    read_video,
    viewer,
    visible_device,
)

__all__ = [
    "Geometry",
    "TrackCraft3RError",
    "Tracker",
    "__version__",
    "adapter_for_gpu",
    "batch",
    "demo",
    "list_adapters",
    "list_jobs",
    "load",
    "load_geometry",
    "metrics",
    "read_npz",
    "read_video",
    "run_job",
    "viewer",
    "visible_device",
]


def run_job(tracker, job, output, *, defaults=None, **exports):
    """Track one clip and commit its outputs to ``output/<name>/`` atomically (the work
    ``trackcraft3r batch`` does per clip; ``done.json`` is written last, so a clip folder
    that exists is complete). A clip already done is skipped unless ``force=True``.

    Args:
        tracker: a loaded :class:`Tracker`.
        job: a manifest line (str, e.g. from :func:`list_jobs`) or a dict with its keys
            (``input``, ``name``, ``depth``, ``intrinsics``, ``extrinsics_file``, ``frames``,
            ``stride``, ``resize``, ...; relative paths are relative to the working folder).
        output: the batch's output folder (created if missing).
        defaults: options (the manifest's option keys) for the clips that do not set them.
        **exports: ``force``, ``preview``, ``tapip3d``, ``exr`` (bools), ``ply``
            (``"binary"``/``"ascii"``), ``csv_grid``, ``grid`` (steps), ``viewer`` (bool: ``viewer.html``), ``model`` (a label
            recorded with the outputs); ``score`` (``"official"`` or ``"tapvid3d"``: score a
            clip NPZ that carries ground truth, ``tracks_XYZ`` and ``visibility``, as
            ``trackcraft3r eval`` does), with ``align`` (``"sim3"``, ``"ransac"``, ``"none"``)
            and ``seed``; ``geometry`` (a :func:`load_geometry` model: the depth and cameras
            of a video or frame folder that comes without them).

    Returns:
        the clip's record: ``clip``, ``status`` (``"done"``, ``"skipped"`` or ``"failed"``),
        ``seconds``, ``frames``, ``outputs``, ``warnings``, ``error``, ``metrics`` (the
        metric sweep by key when scored, e.g. ``average_jaccard_th05``; else empty).
        A failed clip is a record, not an exception.
    """
    if isinstance(job, dict):
        job = _json.dumps(job)
    d = None if defaults is None else _json.dumps(defaults)
    return _json.loads(_ext.run_job(tracker, job, _os.fspath(output), defaults=d, **exports))


def write_summary(output, records, wall_seconds):
    """Write ``summary.json`` and ``failures.jsonl`` for the records of a run; returns the
    summary (``clips``, ``done``, ``skipped``, ``failed``, ``seconds_per_clip``,
    ``clips_per_second``, ``failures``, ``mean_metrics``)."""
    texts = [_json.dumps(r) for r in records]
    return _json.loads(_ext.write_summary(_os.fspath(output), texts, float(wall_seconds)))


def batch(input, output, tracker, **settings):
    """``trackcraft3r batch`` in this process: every clip of ``input`` (a folder of clips
    or a JSON Lines manifest) through :func:`run_job` with one tracker, then the summary.
    Returns the summary with the per-clip ``records``."""
    t0 = _time.monotonic()
    records = [run_job(tracker, j, output, **settings) for j in list_jobs(_os.fspath(input))]
    summary = write_summary(output, records, _time.monotonic() - t0)
    summary["records"] = records
    return summary
