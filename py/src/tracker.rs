//! The tracker: `load`, `Tracker.track` / `viewer` / `info`, and the built-in `demo`.

use std::path::PathBuf;
use std::sync::Arc;

use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList};
use trackcraft3r::batch::JobOptions;
use trackcraft3r::internals::gpu::gpu::{GpuOptions, Precision};
use trackcraft3r::internals::track::resize::{ParseResizeModeError, ResizeMode};
use trackcraft3r::{
    Activations, CacheOutcome, CancelToken, Clip, Device, Error, Extrinsics, TrackOptions, Tracker, Tracks, WeightsMode,
};

use crate::convert::{self, input, numpy_array, shape_str};
use crate::geometry::{geometry_dict, geometry_err, read_selected, PyGeometry};
use crate::{to_py, value_err, warn, TrackCraft3RError};
use trackcraft3r::geometry::{Geometry, GeometryError};
use trackcraft3r::internals::io::video::VideoOptions;

/// A loaded TrackCraft3R model. Create one with `trackcraft3r.load`.
///
/// Thread-safe: `track` releases the GIL while it runs; concurrent calls on one tracker run
/// one after another.
#[pyclass(frozen, name = "Tracker", module = "trackcraft3r")]
pub(crate) struct PyTracker {
    pub(crate) inner: Arc<Tracker>,
    device: &'static str,
}

#[pymethods]
impl PyTracker {
    /// Track every frame-0 pixel of a clip through all its frames.
    ///
    /// Args:
    ///     rgb: (T, H, W, 3) uint8 frames.
    ///     depth: (T, H, W) z-depth in metres (float32, or float64/float16, converted);
    ///         NaN, inf and non-positive pixels are masked.
    ///     intrinsics: fx, fy, cx, cy at the frames' resolution, as (4,), (T, 4), (3, 3) or (T, 3, 3).
    ///     extrinsics_w2c: (T, 4, 4) (or (T, 3, 4)) rigid camera matrices, world-to-camera unless
    ///         ``extrinsics="c2w"``.
    ///     interleave_stride: long videos: the interleave stride (clip o takes 0, o, o+s, ...);
    ///         default derived from ``clip_frames``.
    ///     resize: ``"stretch"`` or ``"pad"`` (aspect-preserving on a black canvas); default
    ///         from the config (stretch).
    ///     height, width: model resolution (multiples of 16); default from the config.
    ///     extrinsics: ``"w2c"`` (DA3) or ``"c2w"`` (ViPE) convention of ``extrinsics_w2c``.
    ///     clip_frames: longest clip the model sees, frame 0 included (default 12).
    ///     frame_batch: frames per VAE pass (0: planned from ``max_memory``, else as many as the
    ///         device allows).
    ///     max_memory: peak GPU memory budget in bytes, weights included: the VAE runs in the
    ///         largest frame batch that fits; a clip that cannot fit raises TrackCraft3RError
    ///         before any GPU work.
    ///
    /// Returns:
    ///     dict with ``track_map`` (T, H, W, 3) float32 (frame-0 camera coordinates; the track
    ///     of the frame-0 pixel (u, v) is ``track_map[:, v, u]``), ``visibility`` (T, H, W)
    ///     float32, ``recon_map`` (T, H, W, 3) float32, ``rgb`` (T, H, W, 3) uint8 (what the
    ///     model saw), ``intrinsics`` (4,) float64 fx fy cx cy and ``extrinsics_w2c``
    ///     (T, 4, 4) float64, all at model resolution, plus ``frame_indices``, ``runs``
    ///     (the clip frame lists), ``warnings``, ``elapsed_s`` and ``peak_memory`` (bytes).
    ///
    /// Raises:
    ///     ValueError: bad dtype, shape or values (e.g. a non-rigid extrinsic).
    ///     TrackCraft3RError: the backend failed.
    ///     KeyboardInterrupt: Ctrl-C between clips of a long video.
    #[pyo3(signature = (rgb, depth, intrinsics, extrinsics_w2c, *, interleave_stride=None, resize="stretch", height=None, width=None, extrinsics="w2c", clip_frames=12, frame_batch=0, max_memory=None))]
    #[allow(clippy::too_many_arguments)]
    fn track<'py>(
        &self,
        py: Python<'py>,
        rgb: &Bound<'py, PyAny>,
        depth: &Bound<'py, PyAny>,
        intrinsics: &Bound<'py, PyAny>,
        extrinsics_w2c: &Bound<'py, PyAny>,
        interleave_stride: Option<usize>,
        resize: &str,
        height: Option<usize>,
        width: Option<usize>,
        extrinsics: &str,
        clip_frames: usize,
        frame_batch: usize,
        max_memory: Option<u64>,
    ) -> PyResult<Bound<'py, PyDict>> {
        if max_memory == Some(0) {
            return Err(value_err("max_memory must be a positive number of bytes (or None)"));
        }
        let convention: Extrinsics = extrinsics.parse().map_err(|e| to_py(Error::from(e)))?;
        let mode: ResizeMode = resize
            .parse()
            .map_err(|e: ParseResizeModeError| value_err(e.to_string()))?;
        if interleave_stride == Some(0) {
            return Err(value_err("interleave_stride must be at least 1"));
        }
        let clip = clip_of(py, rgb, depth, intrinsics, extrinsics_w2c, convention)?;
        let options = job_options(
            mode,
            [height, width, interleave_stride],
            clip_frames,
            frame_batch,
            max_memory,
        );
        self.track_clip(py, clip, options)
    }

    /// Track a video (or a folder of frames, or a clip NPZ's frames) from the file alone: its
    /// depth and cameras come from Depth Anything 3, built into the clip as the official
    /// ``build_user_npz.py`` does (frame 0's intrinsics, extrinsics normalized to frame 0),
    /// as ``trackcraft3r track --input clip.mp4`` does.
    ///
    /// Args:
    ///     path: a video (H.264 MP4 natively, other formats through ffmpeg), a folder of
    ///         PNG/JPEG frames, or an NPZ with ``rgb`` / ``images_jpeg_bytes``.
    ///     geometry: a model from :func:`load_geometry`; default: ``load_geometry()`` (the
    ///         official DA3 model from the Hugging Face cache) on this tracker's device kind.
    ///     start, fps, stride, max_frames: which frames, chosen before DA3 sees them (as
    ///         :func:`read_video`; ``fps`` for videos only).
    ///     interleave_stride, resize, height, width, clip_frames, frame_batch, max_memory: as
    ///         :meth:`track`.
    ///
    /// Returns:
    ///     the dict of :meth:`track`, plus ``geometry``: DA3's arrays (see
    ///     :meth:`Geometry.estimate`) at the frames' resolution.
    ///
    /// Raises:
    ///     FileNotFoundError: the file does not exist.
    ///     ValueError: a bad argument or a selection that selects nothing.
    ///     TrackCraft3RError: an unreadable file, the backend failed.
    #[pyo3(signature = (path, geometry=None, *, start=0, max_frames=None, stride=1, fps=None, interleave_stride=None, resize="stretch", height=None, width=None, clip_frames=12, frame_batch=0, max_memory=None))]
    #[allow(clippy::too_many_arguments)]
    fn track_video<'py>(
        &self,
        py: Python<'py>,
        path: PathBuf,
        geometry: Option<&Bound<'py, PyGeometry>>,
        start: usize,
        max_frames: Option<usize>,
        stride: usize,
        fps: Option<f64>,
        interleave_stride: Option<usize>,
        resize: &str,
        height: Option<usize>,
        width: Option<usize>,
        clip_frames: usize,
        frame_batch: usize,
        max_memory: Option<u64>,
    ) -> PyResult<Bound<'py, PyDict>> {
        let mode: ResizeMode = resize
            .parse()
            .map_err(|e: ParseResizeModeError| value_err(e.to_string()))?;
        if interleave_stride == Some(0) {
            return Err(value_err("interleave_stride must be at least 1"));
        }
        if max_memory == Some(0) {
            return Err(value_err("max_memory must be a positive number of bytes (or None)"));
        }
        let select = VideoOptions {
            start,
            max_frames,
            stride,
            fps,
            ffmpeg: None,
        };
        let (rgb, t, h, w) = read_selected(py, path, select)?;
        let model = match geometry {
            Some(g) => g.get().inner.clone(),
            None => {
                let (dev, _) = parse_device(self.device, None)?;
                let b = Geometry::builder().device(dev);
                Arc::new(py.detach(move || b.build()).map_err(geometry_err)?)
            }
        };
        let (out, clip) = py
            .detach(move || -> Result<_, GeometryError> {
                let out = model.estimate(&rgb, t, h, w)?;
                let clip = out.to_clip(rgb)?;
                Ok((out, clip))
            })
            .map_err(geometry_err)?;
        let options = job_options(
            mode,
            [height, width, interleave_stride],
            clip_frames,
            frame_batch,
            max_memory,
        );
        let d = self.track_clip(py, clip, options)?;
        d.set_item("geometry", geometry_dict(py, &out)?)?;
        Ok(d)
    }

    /// The 3D viewer of a result of ``track``: the same as :func:`trackcraft3r.viewer`.
    ///
    /// >>> out = tracker.track(rgb, depth, intrinsics, extrinsics_w2c)
    /// >>> tracker.viewer(out, "tracks.html")  # open it in a browser
    #[pyo3(signature = (tracks, path=None, *, step=None, max_point_frames=600_000, title=None))]
    fn viewer(
        &self,
        py: Python<'_>,
        tracks: &Bound<'_, PyAny>,
        path: Option<PathBuf>,
        step: Option<usize>,
        max_point_frames: usize,
        title: Option<String>,
    ) -> PyResult<String> {
        crate::viewer::viewer(py, tracks, path, step, max_point_frames, title)
    }

    /// The model and where it runs.
    ///
    /// Returns:
    ///     dict with ``config`` (the resolved model configuration as a dict), ``settings``
    ///     (the tracking settings: resolution, resize mode, preprocessing), ``device``
    ///     (``"gpu"`` or ``"cpu"``), ``adapter`` (the backend / adapter name), on a GPU
    ///     ``kernels`` (``"cpu"`` or ``"gpu"``: the kernel family) and ``precision``
    ///     (``"f32"`` or ``"f16"``), ``weights`` (``"resident"`` or ``"streamed"``),
    ///     ``activations`` (``"f32"`` or ``"f16"``: the DiT's activation storage),
    ///     ``memory_current`` and ``memory_peak`` (tensor bytes on the device) and
    ///     ``load_time_s``.
    fn info<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let to_dict = |v: serde_json::Value| -> PyResult<Bound<'py, PyAny>> {
            py.import("json")?.call_method1("loads", (v.to_string(),))
        };
        let as_value = |r: Result<serde_json::Value, serde_json::Error>| {
            r.map_err(|e| TrackCraft3RError::new_err(format!("serializing the config: {e}")))
        };
        let config = to_dict(as_value(serde_json::to_value(self.inner.config()))?)?;
        let settings = to_dict(as_value(serde_json::to_value(self.inner.settings()))?)?;
        let (name, cur, peak) = self.inner.device_info();
        let d = PyDict::new(py);
        d.set_item("config", config)?;
        d.set_item("settings", settings)?;
        d.set_item("device", self.device)?;
        d.set_item("weights", self.inner.weights_mode().as_str())?;
        d.set_item("activations", self.inner.activations().as_str())?;
        d.set_item("adapter", name)?;
        if let Some((family, precision)) = self.inner.kernels() {
            d.set_item("kernels", format!("{family:?}").to_ascii_lowercase())?;
            d.set_item("precision", format!("{precision:?}").to_ascii_lowercase())?;
        }
        d.set_item("memory_current", cur)?;
        d.set_item("memory_peak", peak)?;
        d.set_item("load_time_s", self.inner.load_time().as_secs_f64())?;
        let cache = match self.inner.merge_cache() {
            CacheOutcome::Disabled => "off",
            CacheOutcome::Hit(_) => "hit",
            CacheOutcome::Written(_) => "written",
            CacheOutcome::Rebuilt { .. } => "rebuilt",
            CacheOutcome::WriteFailed { .. } => "write_failed",
        };
        d.set_item("merge_cache", cache)?;
        Ok(d)
    }

    fn __repr__(&self) -> String {
        let (c, s) = (self.inner.config(), self.inner.settings());
        let (name, _, _) = self.inner.device_info();
        format!(
            "Tracker(dim={}, layers={}, resolution={}x{}, device={:?}, adapter={name:?})",
            c.dit.dim, c.dit.num_layers, s.height, s.width, self.device
        )
    }
}

impl PyTracker {
    /// Track `clip` with `options` (the GIL released; Ctrl-C checked between clips), the
    /// clip's warnings raised as Python warnings first.
    fn track_clip<'py>(&self, py: Python<'py>, clip: Clip, options: JobOptions) -> PyResult<Bound<'py, PyDict>> {
        for msg in &clip.warnings {
            warn(py, msg)?;
        }
        let interrupted = CancelToken::new();
        let flag = interrupted.clone();
        let opts = TrackOptions {
            // Between clips: look for Ctrl-C (the GIL is released meanwhile) and stop if set.
            progress: Some(Arc::new(move |_, _| {
                if Python::attach(|py| py.check_signals()).is_err() {
                    flag.cancel();
                }
            })),
            cancel: Some(interrupted),
            ..options.track_options()
        };
        let tracker = self.inner.clone();
        let (tr, warnings) = py
            .detach(move || tracker.track(&clip, &opts).map(|tr| (tr, clip.warnings)))
            .map_err(to_py)?;
        tracks_dict(py, tr, warnings)
    }
}

/// The tracking options of `track`'s and `track_video`'s keywords (`sizes`: height, width,
/// interleave stride).
fn job_options(
    mode: ResizeMode,
    sizes: [Option<usize>; 3],
    clip_frames: usize,
    frame_batch: usize,
    max_memory: Option<u64>,
) -> JobOptions {
    let [height, width, interleave_stride] = sizes;
    JobOptions {
        height,
        width,
        resize: Some(mode),
        interleave_stride,
        clip_frames: Some(clip_frames),
        frame_batch: Some(frame_batch),
        max_memory,
        ..Default::default()
    }
}

/// The clip of `track`'s array arguments, each checked with a message in numpy's terms.
fn clip_of<'py>(
    py: Python<'py>,
    rgb: &Bound<'py, PyAny>,
    depth: &Bound<'py, PyAny>,
    intrinsics: &Bound<'py, PyAny>,
    extrinsics_w2c: &Bound<'py, PyAny>,
    convention: Extrinsics,
) -> PyResult<Clip> {
    let rgb = input::<u8>(
        py,
        rgb,
        "rgb",
        b"U",
        "(T, H, W, 3) uint8 (scale float frames with (x * 255).round().astype(numpy.uint8))",
    )?;
    if rgb.data.is_empty() && rgb.shape.len() == 4 {
        return Err(value_err(format!(
            "rgb has shape {}: the clip is empty",
            shape_str(&rgb.shape)
        )));
    }
    let Ok::<[usize; 4], _>([t, h, w, 3]) = rgb.shape.as_slice().try_into() else {
        return Err(value_err(format!(
            "rgb has shape {}, expected (T, H, W, 3) uint8",
            shape_str(&rgb.shape)
        )));
    };
    let depth = input::<f32>(py, depth, "depth", b"f", "(T, H, W) float z-depth in metres")?;
    if depth.shape != [t, h, w] {
        return Err(value_err(format!(
            "depth has shape {}, expected ({t}, {h}, {w}) like rgb; resize depth to the image resolution first",
            shape_str(&depth.shape)
        )));
    }
    let k = input::<f64>(
        py,
        intrinsics,
        "intrinsics",
        b"fiu",
        "(4,), (T, 4), (3, 3) or (T, 3, 3) numbers",
    )?;
    let k = convert::intrinsics(k, t)?;
    let e = input::<f64>(py, extrinsics_w2c, "extrinsics_w2c", b"fiu", "(T, 4, 4) numbers")?;
    let mats = convert::extrinsics(e, t, "extrinsics_w2c")?;
    Clip::new(rgb.data, [t, h, w], depth.data, k, mats, convention).map_err(|e| to_py(e.into()))
}

/// What `track` returns: the tracks as numpy arrays, with the runs and the clip's warnings.
fn tracks_dict(py: Python<'_>, tr: Tracks, warnings: Vec<String>) -> PyResult<Bound<'_, PyDict>> {
    let (n, h, w) = (tr.frames, tr.height, tr.width);
    let d = PyDict::new(py);
    d.set_item("track_map", numpy_array(py, &[n, h, w, 3], tr.track_map)?)?;
    d.set_item("visibility", numpy_array(py, &[n, h, w], tr.visibility)?)?;
    d.set_item("recon_map", numpy_array(py, &[n, h, w, 3], tr.recon_map)?)?;
    d.set_item("rgb", numpy_array(py, &[n, h, w, 3], tr.rgb)?)?;
    d.set_item("intrinsics", numpy_array(py, &[4], tr.intrinsics.to_vec())?)?;
    let ext: Vec<f64> = tr.w2c.iter().flat_map(|m| m.iter().flatten().copied()).collect();
    d.set_item("extrinsics_w2c", numpy_array(py, &[n, 4, 4], ext)?)?;
    d.set_item("frame_indices", numpy_array(py, &[n], (0..n as i64).collect())?)?;
    d.set_item("runs", PyList::new(py, tr.runs)?)?;
    d.set_item("warnings", PyList::new(py, warnings)?)?;
    d.set_item("elapsed_s", tr.elapsed.as_secs_f64())?;
    d.set_item("peak_memory", tr.peak_memory)?;
    Ok(d)
}

/// `adapter=`: a name (substring) or an index into `list_adapters()`.
#[derive(FromPyObject)]
pub(crate) enum AdapterArg {
    Index(usize),
    Name(String),
}

/// The device a `device="gpu"` / `"cpu"` argument names (and its canonical name).
pub(crate) fn parse_device(device: &str, adapter: Option<AdapterArg>) -> PyResult<(Device, &'static str)> {
    match device.to_ascii_lowercase().as_str() {
        "gpu" => Ok((
            Device::Gpu(match adapter {
                Some(AdapterArg::Index(i)) => GpuOptions {
                    adapter_index: Some(i),
                    ..Default::default()
                },
                Some(AdapterArg::Name(n)) => GpuOptions {
                    adapter: Some(n),
                    ..Default::default()
                },
                None => GpuOptions::default(),
            }),
            "gpu",
        )),
        "cpu" => {
            if adapter.is_some() {
                return Err(value_err(
                    "adapter selects a GPU adapter; it has no meaning with device=\"cpu\"",
                ));
            }
            Ok((Device::Cpu, "cpu"))
        }
        _ => Err(value_err(format!("device `{device}`: use \"gpu\" or \"cpu\""))),
    }
}

/// `None` for `"auto"`, else the mode `value` names (`what` and `choices` for the error).
fn auto_or<T: std::str::FromStr>(what: &str, value: &str, choices: &str) -> PyResult<Option<T>> {
    if value.trim().eq_ignore_ascii_case("auto") {
        return Ok(None);
    }
    value
        .parse()
        .map(Some)
        .map_err(|_| value_err(format!("{what} `{value}`: use \"auto\", {choices}")))
}

/// `merge_cache=`: `True` (the default folder), `False` (none) or a folder.
#[derive(FromPyObject)]
pub(crate) enum MergeCacheArg {
    Flag(bool),
    Dir(PathBuf),
}

/// Load a TrackCraft3R model.
///
/// Args:
///     base: the base DiT, ``Wan2.1-T2V-1.3B/diffusion_pytorch_model.safetensors`` (Wan or
///         diffusers key layout). Every weight argument is a path, a folder holding the file
///         under its released name, or a Hugging Face Hub reference ``org/name[@revision][:file]``
///         found in the Hugging Face cache (where ``huggingface_hub`` keeps it) or downloaded
///         into it. Left out: from ``model_dir``, else the official repositories.
///     checkpoint: the TrackCraft3R checkpoint (``model.safetensors`` with ``pipe.*`` keys).
///     null_context: the null text context (``trackcraft3r null-context``); left out, it is
///         computed once from ``t5`` and cached, so later loads need neither.
///     t5: the umT5 encoder the null context is computed from (default: the official
///         ``Wan-AI/Wan2.1-T2V-1.3B:models_t5_umt5-xxl-enc-bf16.pth``).
///     model_dir: one folder holding the released files under their names.
///     offline: find Hub files in the cache only, never download (also ``HF_HUB_OFFLINE=1``).
///     merge_cache: keep the LoRA-merged DiT weights (``True``: in ``TRACKCRAFT3R_CACHE``, else
///         ``~/.cache/trackcraft3r``; a path: there; ``False``: merge on every load), so a
///         second load skips the merges.
///     config: optional ``config.json``; without one, sizes are inferred from the tensors.
///     adapter: the GPU adapter: a name (the first whose name contains it; also
///         ``TRACKCRAFT3R_ADAPTER``) or an index into ``list_adapters()`` (e.g. from
///         ``adapter_for_gpu``, for the GPU a scheduler assigned).
///     device: ``"gpu"`` (wgpu: Vulkan, Metal, DX12) or ``"cpu"`` (the slow reference).
///     weights: ``"resident"`` (every DiT block on the device), ``"streamed"`` (blocks in
///         host memory, uploaded one ahead as the DiT runs: at most two on the device) or
///         ``"auto"`` (resident unless ``max_memory`` needs streamed).
///     max_memory: peak device memory in bytes a 12-frame clip at the config's resolution
///         must fit (decides ``weights="auto"``); a model that cannot fit raises before
///         loading. Pass it to ``track`` too to bound each run.
///     precision: operands of the GPU kernels' matrix products, convolutions and attention:
///         ``"f16"`` (about 1e-3 relative error; needs f16 shaders), ``"f32"``, or ``"auto"``
///         (f16 on GPUs with f16 shaders, f32 on CPU devices; also ``TRACKCRAFT3R_PRECISION``).
///     activations: how the DiT blocks store their activations (all but the residual stream): ``"f32"``,
///         ``"f16"`` (computed in f32 either way: about 40% less DiT activation memory, within 3e-4
///         relative error on the tracks, any device), or ``"auto"`` (f32 unless
///         ``max_memory`` needs f16).
///
/// Raises:
///     FileNotFoundError: a file does not exist.
///     ValueError: a bad argument.
///     TrackCraft3RError: a corrupt or mismatched checkpoint, no usable GPU, a budget nothing fits, ...
#[pyfunction]
#[pyo3(signature = (base=None, checkpoint=None, null_context=None, config=None, adapter=None, device="gpu", weights="auto", max_memory=None, precision="auto", activations="auto", *, t5=None, model_dir=None, offline=false, merge_cache=MergeCacheArg::Flag(true)))]
#[allow(clippy::too_many_arguments)]
pub(crate) fn load(
    py: Python<'_>,
    base: Option<PathBuf>,
    checkpoint: Option<PathBuf>,
    null_context: Option<PathBuf>,
    config: Option<PathBuf>,
    adapter: Option<AdapterArg>,
    device: &str,
    weights: &str,
    max_memory: Option<u64>,
    precision: &str,
    activations: &str,
    t5: Option<String>,
    model_dir: Option<PathBuf>,
    offline: bool,
    merge_cache: MergeCacheArg,
) -> PyResult<PyTracker> {
    let precision: Precision = precision
        .parse()
        .map_err(|_| value_err(format!("precision `{precision}`: use \"auto\", \"f32\" or \"f16\"")))?;
    let (mut dev, kind) = parse_device(device, adapter)?;
    if let Device::Gpu(o) = &mut dev {
        o.precision = precision;
    }
    let mut b = Tracker::builder().device(dev).offline(offline);
    b = match model_dir {
        Some(d) => b.model_dir(d),
        None => b.official(),
    };
    if let Some(p) = base {
        b = b.base(p);
    }
    if let Some(p) = checkpoint {
        b = b.checkpoint(p);
    }
    if let Some(p) = null_context {
        b = b.null_context(p);
    }
    if let Some(t) = t5 {
        b = b.t5(t);
    }
    match merge_cache {
        MergeCacheArg::Flag(true) => {}
        MergeCacheArg::Flag(false) => b = b.merge_cache_dir(None),
        MergeCacheArg::Dir(d) => b = b.merge_cache_dir(Some(d)),
    }
    if let Some(c) = config {
        b = b.config(c);
    }
    if let Some(mode) = auto_or::<WeightsMode>("weights", weights, "\"resident\" or \"streamed\"")? {
        b = b.weights(mode);
    }
    if let Some(a) = auto_or::<Activations>("activations", activations, "\"f32\" or \"f16\"")? {
        b = b.activations(a);
    }
    if let Some(m) = max_memory {
        b = b.memory_budget(m);
    }
    let tracker = py.detach(move || b.build()).map_err(to_py)?;
    Ok(PyTracker {
        inner: Arc::new(tracker),
        device: kind,
    })
}

/// Track the built-in demo clip with the built-in trained model, as ``trackcraft3r demo``.
///
/// A small TrackCraft3R trained on procedural scenes and one held-out clip of such a scene
/// (8 frames, 64 x 96) with exact ground truth are embedded in the module. The tracks are
/// scored on the frame-0 pixels of a 4-pixel grid (Sim(3)-aligned, visibility threshold
/// 0.5) next to two trivial baselines. The GIL is released while the model loads and tracks.
///
/// Args:
///     output: folder for ``tracks.npz`` (the layout of ``trackcraft3r track --output``),
///         ``preview.gif`` and ``viewer.html`` (the 3D viewer, see :func:`viewer`); created
///         if needed, each file written atomically.
///     device: ``"gpu"`` (wgpu: Vulkan, Metal, DX12) or ``"cpu"`` (the slow reference).
///     viewer: where to write the viewer page instead of ``output/viewer.html``.
///
/// Returns:
///     dict with ``tracks``, ``preview`` and ``viewer`` (the paths written, as str), ``metrics``
///     (``"TrackCraft3R (shipped)"``, ``"nothing moves"`` and ``"copy recon_map[t, v, u]"``,
///     each a dict of ``average_jaccard``, ``average_pts_within_thresh`` and
///     ``occlusion_accuracy``) and ``device`` (the backend / adapter name).
///
/// Raises:
///     ValueError: a bad argument (e.g. ``output`` is a file).
///     TrackCraft3RError: no usable GPU, an unwritable folder, ...
#[pyfunction]
#[pyo3(signature = (output=PathBuf::from("trackcraft3r-demo"), device="gpu", viewer=None))]
pub(crate) fn demo<'py>(
    py: Python<'py>,
    output: PathBuf,
    device: &str,
    viewer: Option<PathBuf>,
) -> PyResult<Bound<'py, PyDict>> {
    let (dev, _) = parse_device(device, None)?;
    let (run, files) = py
        .detach(move || trackcraft3r::demo::run_into_with(&output, dev, viewer.as_deref()))
        .map_err(to_py)?;
    let metrics = PyDict::new(py);
    for row in &run.rows {
        let m = PyDict::new(py);
        for key in ["average_jaccard", "average_pts_within_thresh", "occlusion_accuracy"] {
            let v = row.metrics.get(&format!("{key}_th05")).copied().unwrap_or(f64::NAN);
            m.set_item(key, v)?;
        }
        metrics.set_item(row.name, m)?;
    }
    let d = PyDict::new(py);
    d.set_item("tracks", files.tracks.to_string_lossy())?;
    d.set_item("preview", files.preview.to_string_lossy())?;
    d.set_item("viewer", files.viewer.to_string_lossy())?;
    d.set_item("metrics", metrics)?;
    d.set_item("device", run.device)?;
    Ok(d)
}
