"""Type stubs of the trackcraft3r extension module."""

from os import PathLike
from typing import Any, Dict, List, Literal, Optional, Tuple, Union

import numpy as np
import numpy.typing as npt

_Path = Union[str, "PathLike[str]"]

__version__: str

class TrackCraft3RError(RuntimeError):
    """A runtime failure: a corrupt or mismatched checkpoint, a GPU/backend error, an unreadable file."""

class Tracker:
    """A loaded TrackCraft3R model. Create one with :func:`load`.

    Thread-safe: :meth:`track` releases the GIL while it runs; concurrent calls on one
    tracker run one after another.
    """

    def track(
        self,
        rgb: npt.ArrayLike,
        depth: npt.ArrayLike,
        intrinsics: npt.ArrayLike,
        extrinsics_w2c: npt.ArrayLike,
        *,
        interleave_stride: Optional[int] = None,
        resize: Literal["stretch", "pad"] = "stretch",
        height: Optional[int] = None,
        width: Optional[int] = None,
        extrinsics: Literal["w2c", "c2w"] = "w2c",
        clip_frames: int = 12,
        frame_batch: int = 0,
        max_memory: Optional[int] = None,
    ) -> Dict[str, Any]:
        """Track every frame-0 pixel of a clip through all its frames.

        Args:
            rgb: (T, H, W, 3) uint8 frames.
            depth: (T, H, W) z-depth in metres (float32, or float64/float16, converted);
                NaN, inf and non-positive pixels are masked.
            intrinsics: fx, fy, cx, cy at the frames' resolution, as (4,), (T, 4), (3, 3) or (T, 3, 3).
            extrinsics_w2c: (T, 4, 4) (or (T, 3, 4)) rigid camera matrices, world-to-camera unless
                ``extrinsics="c2w"``.
            interleave_stride: long videos: the interleave stride (clip o takes 0, o, o+s, ...);
                default derived from ``clip_frames``.
            resize: ``"stretch"`` or ``"pad"`` (aspect-preserving on a black canvas).
            height, width: model resolution (multiples of 16); default from the config.
            extrinsics: ``"w2c"`` (DA3) or ``"c2w"`` (ViPE) convention of ``extrinsics_w2c``.
            clip_frames: longest clip the model sees, frame 0 included (default 12).
            frame_batch: frames per VAE pass (0: planned from ``max_memory``, else as many as
                the device allows).
            max_memory: peak GPU memory budget in bytes, weights included: the VAE runs in the
                largest frame batch that fits; a clip that cannot fit raises TrackCraft3RError
                before any GPU work.

        Returns:
            ``track_map`` (T, H, W, 3) float32 in frame-0 camera coordinates (the track of the
            frame-0 pixel (u, v) is ``track_map[:, v, u]``), ``visibility`` (T, H, W) float32,
            ``recon_map`` (T, H, W, 3) float32, ``rgb`` (T, H, W, 3) uint8, ``intrinsics`` (4,)
            float64 and ``extrinsics_w2c`` (T, 4, 4) float64, all at model resolution, plus
            ``frame_indices``, ``runs``, ``warnings``, ``elapsed_s`` and ``peak_memory``.

        Raises:
            ValueError: bad dtype, shape or values (e.g. a non-rigid extrinsic).
            TrackCraft3RError: the backend failed.
        """
        ...
    def viewer(
        self,
        tracks: Union[Dict[str, Any], _Path],
        path: Optional[_Path] = None,
        *,
        step: Optional[int] = None,
        max_point_frames: int = 600_000,
        title: Optional[str] = None,
    ) -> str:
        """The 3D viewer page of a ``track`` result: the same as :func:`trackcraft3r.viewer`."""
        ...
    def info(self) -> Dict[str, Any]:
        """``config`` (dict: the model), ``settings`` (dict: resolution, resize mode,
        preprocessing), ``device`` ("gpu"/"cpu"), ``weights`` ("resident"/"streamed"),
        ``adapter`` (backend name), on a GPU ``kernels`` ("cpu"/"gpu": the kernel family)
        and ``precision`` ("f32"/"f16"), ``activations`` ("f32"/"f16": the DiT's activation
        storage), ``memory_current``/``memory_peak`` (bytes) and ``load_time_s``."""
        ...

def load(
    base: Optional[_Path] = None,
    checkpoint: Optional[_Path] = None,
    null_context: Optional[_Path] = None,
    config: Optional[_Path] = None,
    adapter: Union[str, int, None] = None,
    device: Literal["gpu", "cpu"] = "gpu",
    weights: Literal["auto", "resident", "streamed"] = "auto",
    max_memory: Optional[int] = None,
    precision: Literal["auto", "f32", "f16"] = "auto",
    activations: Literal["auto", "f32", "f16"] = "auto",
    *,
    t5: Optional[str] = None,
    model_dir: Optional[_Path] = None,
    offline: bool = False,
    merge_cache: Union[bool, _Path] = True,
) -> Tracker:
    """Load a TrackCraft3R model (base DiT, TrackCraft3R checkpoint, null context).

    Each weight argument is a path, a folder, or a Hub reference ``org/name[@rev][:file]``
    found in the Hugging Face cache or downloaded into it (not with ``offline``); left out,
    it comes from ``model_dir`` or the official repositories. Without ``null_context`` it is
    computed once from ``t5`` and cached. ``merge_cache``: keep the LoRA-merged weights
    (default folder, a folder, or ``False``) so later loads skip the merges.

    ``adapter``: a GPU adapter name (substring) or an index into :func:`list_adapters`
    (e.g. from :func:`adapter_for_gpu`). ``weights``: DiT blocks on the device
    (``"resident"``), streamed from host memory one block ahead (``"streamed"``: at most two
    on the device), or ``"auto"``: resident unless ``max_memory`` (bytes, for a 12-frame clip
    at the config's resolution) needs streamed; a model nothing fits raises before loading.
    ``precision``: operands of the GPU kernels' matrix products, convolutions and attention:
    ``"f16"`` (about 1e-3 relative error; needs f16 shaders), ``"f32"``, or ``"auto"`` (f16 on
    GPUs with f16 shaders, f32 on CPU devices). ``activations``: how the DiT blocks store their
    activations (all but the residual stream): ``"f16"`` (computed in f32: about 40% less DiT
    activation memory, tracks within 3e-4, any device), ``"f32"``, or ``"auto"``: f32 unless
    ``max_memory`` needs f16.

    Raises:
        FileNotFoundError: a file does not exist.
        ValueError: a bad argument.
        TrackCraft3RError: a corrupt or mismatched checkpoint, no usable GPU, ...
    """
    ...

def read_npz(path: _Path) -> Dict[str, np.ndarray]:
    """Read an NPZ file; ``images_jpeg_bytes`` frames are decoded into ``rgb`` (T, H, W, 3) uint8."""
    ...

def read_video(
    path: _Path,
    start: int = 0,
    max_frames: Optional[int] = None,
    stride: int = 1,
    fps: Optional[float] = None,
) -> np.ndarray:
    """A video's frames as (T, H, W, 3) uint8, display order, rotation applied: H.264
    MP4/MOV natively, other codecs through ffmpeg on PATH. ``fps`` resamples first (nearest
    presentation time), then ``start``, ``stride`` and ``max_frames`` select.

    Raises:
        FileNotFoundError: the file does not exist.
        ValueError: a selection that selects nothing.
        TrackCraft3RError: a truncated or corrupt file, no video track, or a codec that
            needs ffmpeg when it is not installed.
    """
    ...

def metrics(
    gt_tracks: npt.ArrayLike,
    pred_tracks: npt.ArrayLike,
    gt_visible: npt.ArrayLike,
    pred_visibility: npt.ArrayLike,
    align: Literal["sim3", "ransac", "none"] = "sim3",
    seed: int = 0,
    variant: Literal["official", "tapvid3d"] = "official",
    focal: Optional[Tuple[float, float]] = None,
) -> Dict[str, float]:
    """TAPVid-3D metrics (the official sweep, or ``variant="tapvid3d"``: the paper's
    protocol with ``focal=(fx, fy)`` at a 256-pixel short side), the numbers of
    ``trackcraft3r metrics``."""
    ...

def viewer(
    tracks: Union[Dict[str, Any], _Path],
    path: Optional[_Path] = None,
    *,
    step: Optional[int] = None,
    max_point_frames: int = 600_000,
    title: Optional[str] = None,
) -> str:
    """The interactive 3D viewer of a result, as ``trackcraft3r track --viewer``: one
    self-contained HTML file (no network access when opened).

    Args:
        tracks: what ``Tracker.track`` returns, the path of a tracks NPZ, or ``read_npz`` of one.
        path: write the page there and return the path; without it, return the page as text.
        step: embed every ``step``-th frame-0 pixel in u and v (1: all); default: the
            smallest step whose points x frames fit ``max_point_frames``.
        title: the page title.

    Raises:
        FileNotFoundError: ``tracks`` is a path that does not exist.
        ValueError: missing arrays, shapes that do not agree, a bad ``step``.
    """
    ...

def demo(
    output: _Path = "trackcraft3r-demo",
    device: Literal["gpu", "cpu"] = "gpu",
    viewer: Optional[_Path] = None,
) -> Dict[str, Any]:
    """Track the built-in demo clip with the built-in trained model, as ``trackcraft3r demo``.

    Writes ``tracks.npz``, ``preview.gif`` and ``viewer.html`` (or ``viewer``) into ``output``
    (created if needed, each file atomically) and scores the tracks on the clip's ground
    truth next to two baselines.

    Returns:
        ``tracks``, ``preview`` and ``viewer`` (paths, str), ``metrics``: ``{"TrackCraft3R (shipped)" |
        "nothing moves" | "copy recon_map[t, v, u]": {"average_jaccard": float,
        "average_pts_within_thresh": float, "occlusion_accuracy": float}}`` and ``device``
        (the backend / adapter name).

    Raises:
        ValueError: a bad argument (e.g. ``output`` is a file).
        TrackCraft3RError: no usable GPU, an unwritable folder, ...
    """
    ...

def list_jobs(input: _Path) -> List[str]:
    """The jobs of a folder of clips or a JSON Lines manifest, as manifest lines (paths resolved)."""
    ...

def run_job(
    tracker: Tracker,
    job: str,
    output: _Path,
    *,
    force: bool = False,
    preview: bool = False,
    tapip3d: bool = False,
    exr: bool = False,
    ply: Optional[Literal["binary", "ascii"]] = None,
    csv_grid: Optional[int] = None,
    grid: Optional[int] = None,
    viewer: bool = False,
    defaults: Optional[str] = None,
    model: str = "",
    score: Optional[Literal["official", "tapvid3d"]] = None,
    align: Literal["sim3", "ransac", "none"] = "sim3",
    seed: int = 0,
) -> str:
    """Track one job and commit its outputs atomically; the record as JSON (see trackcraft3r.run_job)."""
    ...

def write_summary(output: _Path, records: List[str], wall_seconds: float) -> str:
    """Write summary.json and failures.jsonl for JSON records; the summary as JSON."""
    ...

def list_adapters() -> List[Dict[str, Any]]:
    """This machine's GPU adapters: index, name, vendor, device, device_type, backend, driver, pci_bus_id."""
    ...

def adapter_for_gpu(
    gpu: str, nvidia_smi: Optional[str] = None, adapters: Optional[List[Dict[str, Any]]] = None
) -> int:
    """The adapter index a scheduler's GPU id (physical index, UUID or PCI bus id) means."""
    ...

def visible_device(ordinal: int, cuda_visible_devices: Optional[str] = None) -> str:
    """The ordinal-th entry of CUDA_VISIBLE_DEVICES (or the ordinal itself when unset)."""
    ...
