"""Dense 3D tracking with TrackCraft3R on any Vulkan GPU: numpy arrays in and out, no PyTorch.

>>> import trackcraft3r
>>> tracker = trackcraft3r.load("base.safetensors", "model.safetensors", "null_context.safetensors")
>>> clip = trackcraft3r.read_npz("clip.npz")
>>> out = tracker.track(clip["rgb"], clip["depth_map"], clip["fx_fy_cx_cy"], clip["extrinsics_w2c"])
>>> out["track_map"].shape  # (T, H, W, 3): the frame-0 pixel (u, v) is out["track_map"][:, v, u]
>>> tracker.viewer(out, "tracks.html")  # an interactive 3D viewer: open it in a browser
>>> trackcraft3r.demo("trackcraft3r-demo")["metrics"]  # the built-in model on the built-in clip

Errors are Python exceptions with the runtime's message: ``FileNotFoundError`` for missing
files, ``ValueError`` for bad input, :class:`TrackCraft3RError` (a ``RuntimeError``) for the
rest.
"""

from ._trackcraft3r import TrackCraft3RError, Tracker, __version__, demo, load, metrics, read_npz, viewer

__all__ = ["TrackCraft3RError", "Tracker", "__version__", "demo", "load", "metrics", "read_npz", "viewer"]
