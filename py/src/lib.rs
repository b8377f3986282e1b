//! Python bindings of the trackcraft3r runtime: numpy arrays in and out, no PyTorch.
//!
//! The extension module is `trackcraft3r._trackcraft3r`; the `trackcraft3r` package
//! (python/trackcraft3r/__init__.py) re-exports it. Errors become Python exceptions with the
//! runtime's message: `FileNotFoundError` for missing files, `ValueError` for bad input and
//! `trackcraft3r.TrackCraft3RError` (a `RuntimeError`) for everything else. The GIL is
//! released while weights are uploaded and while a clip is tracked.

mod batch;

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::Arc;

use numpy::ndarray::{ArrayD, IxDyn};
use numpy::prelude::*;
use numpy::{Element, PyArrayDyn, PyUntypedArray};
use pyo3::exceptions::{PyFileNotFoundError, PyKeyboardInterrupt, PyRuntimeError, PyUserWarning, PyValueError};
use pyo3::prelude::*;
use pyo3::types::{PyBytes, PyDict, PyList};
use trackcraft3r::internals::gpu::gpu::{GpuOptions, Precision};
use trackcraft3r::internals::io;
use trackcraft3r::internals::io::npy::{Array, ArrayData};
use trackcraft3r::internals::model::ModelError;
use trackcraft3r::internals::track::metrics as tm;
use trackcraft3r::internals::track::resize::ResizeMode;
use trackcraft3r::internals::track::TrackError;
use trackcraft3r::viewer::{ViewerInput, ViewerOptions};
use trackcraft3r::{CancelToken, Clip, Device, Error, Extrinsics, TrackOptions, Tracker};

pyo3::create_exception!(
    trackcraft3r,
    TrackCraft3RError,
    PyRuntimeError,
    "A runtime failure: a corrupt or mismatched checkpoint, a GPU/backend error, an unreadable file."
);

/// Whether a missing file is somewhere in the error's source chain.
fn is_not_found(e: &(dyn std::error::Error + 'static)) -> bool {
    let mut cur: Option<&(dyn std::error::Error + 'static)> = Some(e);
    while let Some(err) = cur {
        if let Some(io) = err.downcast_ref::<std::io::Error>() {
            if io.kind() == std::io::ErrorKind::NotFound {
                return true;
            }
        }
        cur = err.source();
    }
    false
}

/// The Python exception for a runtime error, carrying its message.
fn to_py(e: Error) -> PyErr {
    let msg = e.to_string();
    if is_not_found(&e) {
        return PyFileNotFoundError::new_err(msg);
    }
    match e {
        Error::Input(_)
        | Error::Clip(_)
        | Error::Model(ModelError::Input(_))
        | Error::Track(TrackError::Input(_))
        | Error::Track(TrackError::Clip(_))
        | Error::Track(TrackError::Model(ModelError::Input(_))) => PyValueError::new_err(msg),
        Error::Cancelled => PyKeyboardInterrupt::new_err("tracking was interrupted"),
        _ => TrackCraft3RError::new_err(msg),
    }
}

fn io_to_py(e: io::IoError) -> PyErr {
    let msg = e.to_string();
    if is_not_found(&e) {
        PyFileNotFoundError::new_err(msg)
    } else {
        TrackCraft3RError::new_err(msg)
    }
}

fn value_err(msg: impl Into<String>) -> PyErr {
    PyValueError::new_err(msg.into())
}

fn shape_str(s: &[usize]) -> String {
    match s {
        [one] => format!("({one},)"),
        _ => format!("({})", s.iter().map(|d| d.to_string()).collect::<Vec<_>>().join(", ")),
    }
}

/// An input converted to a C-contiguous array of `T`: its values and shape.
struct Input<T> {
    data: Vec<T>,
    shape: Vec<usize>,
}

/// Convert `obj` (a numpy array or anything `numpy.asarray` accepts) to a contiguous array of
/// `T`, refusing dtypes whose numpy kind is not in `kinds` (`b` bool, `u`/`i` integers, `f`
/// floats; `U` alone: uint8 only) with a message built from `expect`.
fn input<'py, T: Element + Copy>(
    py: Python<'py>,
    obj: &Bound<'py, PyAny>,
    name: &str,
    kinds: &[u8],
    expect: &str,
) -> PyResult<Input<T>> {
    let np = py.import("numpy")?;
    let arr: Bound<'py, PyUntypedArray> = match obj.cast::<PyUntypedArray>() {
        Ok(a) => a.clone(),
        Err(_) => np
            .call_method1("asarray", (obj,))
            .and_then(|a| a.cast_into::<PyUntypedArray>().map_err(PyErr::from))
            .map_err(|e| {
                value_err(format!(
                    "{name}: cannot be read as a numpy array ({e}); expected {expect}"
                ))
            })?,
    };
    let dtype = arr.dtype();
    let ok = if kinds == b"U" {
        dtype.kind() == b'u' && dtype.itemsize() == 1
    } else {
        kinds.contains(&dtype.kind())
    };
    if !ok {
        return Err(value_err(format!(
            "{name} has dtype {}, expected {expect}",
            dtype.str()?.to_string_lossy()
        )));
    }
    let shape = arr.shape().to_vec();
    let target = T::get_dtype(py);
    let conv = np.call_method1("ascontiguousarray", (&arr, &target)).map_err(|e| {
        value_err(format!(
            "{name}: cannot convert to {}: {e}",
            target.str().map(|s| s.to_string()).unwrap_or_default()
        ))
    })?;
    let conv = conv.cast_into::<PyArrayDyn<T>>().map_err(PyErr::from)?;
    let ro = conv.readonly();
    let data = ro.as_slice().map_err(|e| value_err(format!("{name}: {e}")))?.to_vec();
    Ok(Input { data, shape })
}

/// fx, fy, cx, cy from (4,), (3, 3) or (T, 3, 3) intrinsics.
fn intrinsics(k: &Input<f64>, frames: usize) -> PyResult<[f64; 4]> {
    let one = |m: &[f64]| [m[0], m[4], m[2], m[5]];
    match k.shape.as_slice() {
        [4] => Ok([k.data[0], k.data[1], k.data[2], k.data[3]]),
        [3, 3] => Ok(one(&k.data)),
        [n, 3, 3] if *n == frames => {
            let first = one(&k.data[..9]);
            for f in 1..frames {
                let kf = one(&k.data[f * 9..f * 9 + 9]);
                if kf
                    .iter()
                    .zip(first)
                    .any(|(a, b)| (a - b).abs() > 1e-6 * b.abs().max(1.0))
                {
                    return Err(value_err(format!(
                        "intrinsics change at frame {f} ({kf:?} vs {first:?}); per-frame intrinsics that vary are not supported"
                    )));
                }
            }
            Ok(first)
        }
        s => Err(value_err(format!(
            "intrinsics have shape {}, expected (4,) fx fy cx cy, (3, 3) or ({frames}, 3, 3)",
            shape_str(s)
        ))),
    }
}

fn numpy_array<'py, T: Element>(py: Python<'py>, shape: &[usize], data: Vec<T>) -> PyResult<Bound<'py, PyAny>> {
    let a = ArrayD::from_shape_vec(IxDyn(shape), data)
        .map_err(|e| TrackCraft3RError::new_err(format!("internal shape error {shape:?}: {e}")))?;
    Ok(a.into_pyarray(py).into_any())
}

fn warn(py: Python<'_>, msg: &str) -> PyResult<()> {
    let cat = py.get_type::<PyUserWarning>();
    let msg = std::ffi::CString::new(msg.replace('\0', " ")).expect("no NUL left");
    PyErr::warn(py, &cat, &msg, 1)
}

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
    ///     intrinsics: fx, fy, cx, cy at the frames' resolution, as (4,), (3, 3) or (T, 3, 3).
    ///     extrinsics_w2c: (T, 4, 4) rigid camera matrices, world-to-camera unless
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
            .map_err(|_| value_err(format!("resize `{resize}`: use \"stretch\" or \"pad\"")))?;
        if interleave_stride == Some(0) {
            return Err(value_err("interleave_stride must be at least 1"));
        }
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
        let Ok::<[usize; 4], _>([t, h, w, c]) = rgb.shape.as_slice().try_into() else {
            return Err(value_err(format!(
                "rgb has shape {}, expected (T, H, W, 3) uint8",
                shape_str(&rgb.shape)
            )));
        };
        if c != 3 {
            return Err(value_err(format!(
                "rgb has shape {}, expected (T, H, W, 3) uint8",
                shape_str(&rgb.shape)
            )));
        }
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
            "(4,), (3, 3) or (T, 3, 3) numbers",
        )?;
        let k = self::intrinsics(&k, t)?;
        let e = input::<f64>(py, extrinsics_w2c, "extrinsics_w2c", b"fiu", "(T, 4, 4) numbers")?;
        if e.shape != [t, 4, 4] {
            return Err(value_err(format!(
                "extrinsics_w2c has shape {}, expected ({t}, 4, 4): one 4x4 matrix per frame",
                shape_str(&e.shape)
            )));
        }
        let mats = e
            .data
            .chunks_exact(16)
            .map(|m| {
                let mut o = [[0.0; 4]; 4];
                for (r, row) in o.iter_mut().enumerate() {
                    row.copy_from_slice(&m[r * 4..r * 4 + 4]);
                }
                o
            })
            .collect();
        let clip = Clip::new(rgb.data, [t, h, w], depth.data, k, mats, convention).map_err(|e| to_py(e.into()))?;
        for msg in &clip.warnings {
            warn(py, msg)?;
        }
        let interrupted = CancelToken::new();
        let flag = interrupted.clone();
        let opts = TrackOptions {
            height,
            width,
            resize: Some(mode),
            interleave_stride,
            clip_frames,
            frame_batch,
            max_memory,
            // Between clips: look for Ctrl-C (the GIL is released meanwhile) and stop if set.
            progress: Some(Arc::new(move |_, _| {
                if Python::attach(|py| py.check_signals()).is_err() {
                    flag.cancel();
                }
            })),
            cancel: Some(interrupted),
            ..Default::default()
        };
        let tracker = self.inner.clone();
        let tracks = py
            .detach(move || tracker.track(&clip, &opts).map(|tr| (tr, clip.warnings)))
            .map_err(to_py)?;
        let (tr, warnings) = tracks;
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
        viewer(py, tracks, path, step, max_point_frames, title)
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

/// `adapter=`: a name (substring) or an index into `list_adapters()`.
#[derive(FromPyObject)]
enum AdapterArg {
    Index(usize),
    Name(String),
}

/// The device a `device="gpu"` / `"cpu"` argument names (and its canonical name).
fn parse_device(device: &str, adapter: Option<AdapterArg>) -> PyResult<(Device, &'static str)> {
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

/// Load a TrackCraft3R model.
///
/// Args:
///     base: the base DiT, ``Wan2.1-T2V-1.3B/diffusion_pytorch_model.safetensors`` (Wan or
///         diffusers key layout).
///     checkpoint: the TrackCraft3R checkpoint (``model.safetensors`` with ``pipe.*`` keys).
///     null_context: the null text context (made once by ``trackcraft3r null-context``).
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
#[pyo3(signature = (base, checkpoint, null_context, config=None, adapter=None, device="gpu", weights="auto", max_memory=None, precision="auto", activations="auto"))]
#[allow(clippy::too_many_arguments)]
fn load(
    py: Python<'_>,
    base: PathBuf,
    checkpoint: PathBuf,
    null_context: PathBuf,
    config: Option<PathBuf>,
    adapter: Option<AdapterArg>,
    device: &str,
    weights: &str,
    max_memory: Option<u64>,
    precision: &str,
    activations: &str,
) -> PyResult<PyTracker> {
    let precision: Precision = precision
        .parse()
        .map_err(|_| value_err(format!("precision `{precision}`: use \"auto\", \"f32\" or \"f16\"")))?;
    let (mut dev, kind) = parse_device(device, adapter)?;
    if let Device::Gpu(o) = &mut dev {
        o.precision = precision;
    }
    let mut b = Tracker::builder()
        .base(base)
        .checkpoint(checkpoint)
        .null_context(null_context)
        .device(dev);
    if let Some(c) = config {
        b = b.config(c);
    }
    if !weights.trim().eq_ignore_ascii_case("auto") {
        let mode: trackcraft3r::WeightsMode = weights.parse().map_err(|_| {
            value_err(format!(
                "weights `{weights}`: use \"auto\", \"resident\" or \"streamed\""
            ))
        })?;
        b = b.weights(mode);
    }
    if !activations.trim().eq_ignore_ascii_case("auto") {
        let a: trackcraft3r::Activations = activations
            .parse()
            .map_err(|_| value_err(format!("activations `{activations}`: use \"auto\", \"f32\" or \"f16\"")))?;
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

fn array_to_py<'py>(py: Python<'py>, a: Array) -> PyResult<Bound<'py, PyAny>> {
    let s = a.shape;
    match a.data {
        ArrayData::U8(v) => numpy_array(py, &s, v),
        ArrayData::I8(v) => numpy_array(py, &s, v),
        ArrayData::U16(v) => numpy_array(py, &s, v),
        ArrayData::I16(v) => numpy_array(py, &s, v),
        ArrayData::U32(v) => numpy_array(py, &s, v),
        ArrayData::I32(v) => numpy_array(py, &s, v),
        ArrayData::U64(v) => numpy_array(py, &s, v),
        ArrayData::I64(v) => numpy_array(py, &s, v),
        ArrayData::Bool(v) => numpy_array(py, &s, v),
        ArrayData::F16(v) => numpy_array(py, &s, v),
        ArrayData::F32(v) => numpy_array(py, &s, v),
        ArrayData::F64(v) => numpy_array(py, &s, v),
        ArrayData::Bytes(items) => {
            // A numpy object array of `bytes`, like numpy itself returns.
            let np = py.import("numpy")?;
            let flat = np.call_method1("empty", (items.len(), "O"))?;
            for (i, b) in items.iter().enumerate() {
                flat.set_item(i, PyBytes::new(py, b))?;
            }
            flat.call_method1("reshape", (s,))
        }
    }
}

/// Decode an object array of JPEG (or PNG) bytes to (T, H, W, 3) uint8.
fn decode_frames(items: &[Vec<u8>]) -> Result<(Vec<u8>, [usize; 4]), String> {
    let mut out = Vec::new();
    let (mut h, mut w) = (0, 0);
    for (i, b) in items.iter().enumerate() {
        let img = io::image::decode_rgb8(b).map_err(|e| format!("images_jpeg_bytes frame {i}: {e}"))?;
        let (ih, iw) = (img.height as usize, img.width as usize);
        if i == 0 {
            (h, w) = (ih, iw);
        } else if (ih, iw) != (h, w) {
            return Err(format!("images_jpeg_bytes frame {i} is {iw}x{ih}, frame 0 is {w}x{h}"));
        }
        out.extend_from_slice(&img.data);
    }
    Ok((out, [items.len(), h, w, 3]))
}

/// Read an NPZ file (the official input layouts, or any NPZ of plain arrays).
///
/// Object arrays are read by a restricted unpickler that only accepts arrays of ``bytes``
/// (nothing is executed). When ``images_jpeg_bytes`` is present (the official user layout)
/// and ``rgb`` is not, its frames are decoded into ``rgb`` (T, H, W, 3) uint8; the bytes are
/// kept as an object array under ``images_jpeg_bytes``.
///
/// Raises:
///     FileNotFoundError: the file does not exist.
///     ValueError: the JPEG frames cannot be decoded or differ in size.
///     TrackCraft3RError: the file is not a valid NPZ.
#[pyfunction]
fn read_npz<'py>(py: Python<'py>, path: PathBuf) -> PyResult<Bound<'py, PyDict>> {
    let arrays = py.detach(|| io::npz::read_npz(&path)).map_err(io_to_py)?;
    let decoded = match (arrays.get("rgb"), arrays.get("images_jpeg_bytes")) {
        (
            None,
            Some(Array {
                data: ArrayData::Bytes(items),
                ..
            }),
        ) => {
            let items = items.clone();
            Some(
                py.detach(move || decode_frames(&items))
                    .map_err(|e| value_err(format!("{}: {e}", path.display())))?,
            )
        }
        _ => None,
    };
    let d = PyDict::new(py);
    for (k, a) in arrays {
        d.set_item(k, array_to_py(py, a)?)?;
    }
    if let Some((rgb, shape)) = decoded {
        d.set_item("rgb", numpy_array(py, &shape, rgb)?)?;
    }
    Ok(d)
}

/// TAPVid-3D metrics of predicted tracks against ground truth (the official sweep over
/// visibility thresholds 0.1..0.9), the numbers of ``trackcraft3r metrics``.
///
/// Args:
///     gt_tracks, pred_tracks: (T, N, 3) points.
///     gt_visible: (T, N) ground-truth visibility (bool, or numbers: non-zero is visible).
///     pred_visibility: (T, N) predicted visibility probabilities.
///     align: ``"sim3"`` (closed-form Sim(3) on visible points, official), ``"ransac"``
///         (1000 iterations, 0.05 inlier threshold, refit on inliers) or ``"none"``.
///     seed: seed of the RANSAC alignment.
///     variant: ``"official"`` (the sweep above) or ``"tapvid3d"``: the TAPVid-3D paper's
///         protocol (median scaling instead of ``align``, thresholds of 1..16 pixels at each
///         point's depth; keys ``pts_within_1_th05`` .. ``pts_within_16_th05``).
///     focal: ``(fx, fy)`` for ``"tapvid3d"``, in pixels of the evaluation resolution (the
///         paper scales intrinsics to a 256-pixel short side: ``fx * 256 / min(H, W)``).
///
/// Returns:
///     dict of metric name (``average_jaccard_th05``, ``occlusion_accuracy_th05``, ...) to float.
#[pyfunction]
#[pyo3(signature = (gt_tracks, pred_tracks, gt_visible, pred_visibility, align="sim3", seed=0, variant="official", focal=None))]
#[allow(clippy::too_many_arguments)]
fn metrics<'py>(
    py: Python<'py>,
    gt_tracks: &Bound<'py, PyAny>,
    pred_tracks: &Bound<'py, PyAny>,
    gt_visible: &Bound<'py, PyAny>,
    pred_visibility: &Bound<'py, PyAny>,
    align: &str,
    seed: u64,
    variant: &str,
    focal: Option<(f64, f64)>,
) -> PyResult<BTreeMap<String, f64>> {
    let paper_focal = match (variant.to_ascii_lowercase().as_str(), focal) {
        ("official", None) => None,
        ("official", Some(_)) => return Err(value_err("focal is for variant=\"tapvid3d\"".to_string())),
        ("tapvid3d", Some((fx, fy))) if fx.is_finite() && fy.is_finite() && fx > 0.0 && fy > 0.0 => Some((fx, fy)),
        ("tapvid3d", Some((fx, fy))) => return Err(value_err(format!("focal ({fx}, {fy}): both must be positive"))),
        ("tapvid3d", None) => {
            return Err(value_err(
                "variant=\"tapvid3d\" needs focal=(fx, fy) (pixels at a 256-pixel short side)".to_string(),
            ))
        }
        _ => {
            return Err(value_err(format!(
                "variant `{variant}`: use \"official\" or \"tapvid3d\""
            )))
        }
    };
    let alignment = match align.to_ascii_lowercase().as_str() {
        "sim3" => tm::Alignment::Sim3,
        "none" => tm::Alignment::None,
        "ransac" => match tm::Alignment::ransac() {
            tm::Alignment::Sim3Ransac {
                iterations,
                inlier_threshold,
                ..
            } => tm::Alignment::Sim3Ransac {
                iterations,
                inlier_threshold,
                seed,
            },
            other => other,
        },
        _ => {
            return Err(value_err(format!(
                "align `{align}`: use \"sim3\", \"ransac\" or \"none\""
            )))
        }
    };
    let num = b"fiub";
    let g = input::<f64>(py, gt_tracks, "gt_tracks", num, "(T, N, 3) numbers")?;
    let p = input::<f64>(py, pred_tracks, "pred_tracks", num, "(T, N, 3) numbers")?;
    if g.shape.len() != 3 || g.shape[2] != 3 || p.shape != g.shape {
        return Err(value_err(format!(
            "gt_tracks {} and pred_tracks {} must both be (T, N, 3)",
            shape_str(&g.shape),
            shape_str(&p.shape)
        )));
    }
    let (t, n) = (g.shape[0], g.shape[1]);
    let v = input::<f64>(py, gt_visible, "gt_visible", num, "(T, N) bool")?;
    let q = input::<f64>(py, pred_visibility, "pred_visibility", num, "(T, N) probabilities")?;
    if v.shape != [t, n] || q.shape != [t, n] {
        return Err(value_err(format!(
            "gt_visible {} and pred_visibility {} must be ({t}, {n})",
            shape_str(&v.shape),
            shape_str(&q.shape)
        )));
    }
    let vis: Vec<bool> = v.data.iter().map(|&x| x != 0.0).collect();
    let set = tm::TrackSet {
        num_frames: t,
        num_points: n,
        gt_tracks: &g.data,
        pred_tracks: &p.data,
        gt_visible: &vis,
        pred_visibility: &q.data,
    };
    let opts = match paper_focal {
        Some((fx, fy)) => tm::MetricOptions::tapvid3d_paper(fx, fy),
        None => tm::MetricOptions {
            alignment,
            ..Default::default()
        },
    };
    let report = py
        .detach(|| tm::compute_metrics(&set, &opts))
        .map_err(|e| value_err(e.to_string()))?;
    for w in &report.warnings {
        warn(py, w)?;
    }
    Ok(report.metrics)
}

/// The arrays of a result for the viewer: a path to a tracks NPZ (``trackcraft3r track
/// --output``) or a dict like ``Tracker.track`` returns or ``read_npz`` reads.
fn viewer_page(
    py: Python<'_>,
    tracks: &Bound<'_, PyAny>,
    path: Option<PathBuf>,
    opts: ViewerOptions,
) -> PyResult<Option<String>> {
    let dict;
    let tracks = if let Ok(p) = tracks.extract::<PathBuf>() {
        dict = read_npz(py, p)?;
        dict.as_any()
    } else {
        tracks
    };
    let get = |key: &str| -> PyResult<Bound<'_, PyAny>> {
        tracks.get_item(key).map_err(|_| {
            value_err(format!(
                "tracks has no `{key}`: pass what Tracker.track returns, a tracks NPZ path, or read_npz of one"
            ))
        })
    };
    let tm = input::<f32>(py, &get("track_map")?, "track_map", b"f", "(T, H, W, 3) float")?;
    let Ok::<[usize; 4], _>([t, h, w, 3]) = tm.shape.as_slice().try_into() else {
        return Err(value_err(format!(
            "track_map has shape {}, expected (T, H, W, 3)",
            shape_str(&tm.shape)
        )));
    };
    let vis = input::<f32>(py, &get("visibility")?, "visibility", b"f", "(T, H, W) float")?;
    if vis.shape != [t, h, w] {
        return Err(value_err(format!(
            "visibility has shape {}, expected ({t}, {h}, {w}) like track_map",
            shape_str(&vis.shape)
        )));
    }
    let rgb = input::<u8>(py, &get("rgb")?, "rgb", b"U", "(T, H, W, 3) uint8")?;
    if rgb.shape != [t, h, w, 3] {
        return Err(value_err(format!(
            "rgb has shape {}, expected ({t}, {h}, {w}, 3) like track_map",
            shape_str(&rgb.shape)
        )));
    }
    let k = match tracks.get_item("intrinsics") {
        Ok(k) => k,
        Err(_) => get("fx_fy_cx_cy")?,
    };
    let k = input::<f64>(py, &k, "intrinsics", b"fiu", "(4,) fx fy cx cy, (3, 3) or (T, 3, 3)")?;
    let k = intrinsics(&k, t)?;
    let e = input::<f64>(py, &get("extrinsics_w2c")?, "extrinsics_w2c", b"fiu", "(T, 4, 4)")?;
    if e.shape != [t, 4, 4] {
        return Err(value_err(format!(
            "extrinsics_w2c has shape {}, expected ({t}, 4, 4)",
            shape_str(&e.shape)
        )));
    }
    let w2c: Vec<[[f64; 4]; 4]> = e
        .data
        .chunks_exact(16)
        .map(|m| std::array::from_fn(|r| std::array::from_fn(|c| m[r * 4 + c])))
        .collect();
    py.detach(move || {
        let input = ViewerInput {
            frames: t,
            height: h,
            width: w,
            track_map: &tm.data,
            visibility: &vis.data,
            rgb: &rgb.data,
            intrinsics: k,
            w2c: &w2c,
        };
        match path {
            Some(p) => input.write(&p, &opts).map(|_| None),
            None => input.html(&opts).map(Some),
        }
    })
    .map_err(to_py)
}

fn viewer_options(step: Option<usize>, max_point_frames: usize, title: Option<String>) -> PyResult<ViewerOptions> {
    if step == Some(0) {
        return Err(value_err(
            "step must be at least 1 pixel (or None: chosen for a small file)",
        ));
    }
    let d = ViewerOptions::default();
    Ok(ViewerOptions {
        step,
        max_point_frames,
        title: title.unwrap_or(d.title),
    })
}

/// The interactive 3D viewer of a result, as ``trackcraft3r track --viewer``: one
/// self-contained HTML file (no network access when opened) with the frame-0 point cloud
/// coloured by the video moving along its tracks, fading trails, occluded points dimmed or
/// hidden, the cameras as frusta, play/pause, a frame slider, orbit/zoom, point size and
/// subsampling.
///
/// Args:
///     tracks: what ``Tracker.track`` returns (a dict with ``track_map``, ``visibility``,
///         ``rgb``, ``intrinsics``, ``extrinsics_w2c``), the path of a tracks NPZ
///         (``trackcraft3r track --output``), or ``read_npz`` of one.
///     path: write the page there (atomically) and return the path; without it, return the
///         page as text.
///     step: embed every ``step``-th frame-0 pixel in u and v (1: all); default: the smallest
///         step whose points x frames fit ``max_point_frames``.
///     max_point_frames: the size budget when ``step`` is None (600,000: 50,000 points for
///         12 frames, every 3rd pixel of a 480 x 832 result).
///     title: the page title.
///
/// Returns:
///     str: the HTML page, or ``path`` as str when given.
///
/// Raises:
///     FileNotFoundError: ``tracks`` is a path that does not exist.
///     ValueError: missing arrays, shapes that do not agree, a bad ``step``.
#[pyfunction]
#[pyo3(signature = (tracks, path=None, *, step=None, max_point_frames=600_000, title=None))]
fn viewer(
    py: Python<'_>,
    tracks: &Bound<'_, PyAny>,
    path: Option<PathBuf>,
    step: Option<usize>,
    max_point_frames: usize,
    title: Option<String>,
) -> PyResult<String> {
    let opts = viewer_options(step, max_point_frames, title)?;
    let shown = path.as_ref().map(|p| p.to_string_lossy().into_owned());
    Ok(viewer_page(py, tracks, path, opts)?.or(shown).unwrap_or_default())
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
fn demo<'py>(py: Python<'py>, output: PathBuf, device: &str, viewer: Option<PathBuf>) -> PyResult<Bound<'py, PyDict>> {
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

/// Dense 3D tracking with TrackCraft3R on any Vulkan GPU (or the CPU reference).
#[pymodule]
fn _trackcraft3r(m: &Bound<'_, PyModule>) -> PyResult<()> {
    // Before the first Vulkan instance: Mesa's drivers complain without a runtime dir.
    trackcraft3r::ensure_runtime_dir();
    m.add_function(wrap_pyfunction!(viewer, m)?)?;
    m.add_function(wrap_pyfunction!(load, m)?)?;
    m.add_function(wrap_pyfunction!(read_npz, m)?)?;
    m.add_function(wrap_pyfunction!(metrics, m)?)?;
    m.add_function(wrap_pyfunction!(demo, m)?)?;
    m.add_function(wrap_pyfunction!(batch::list_jobs, m)?)?;
    m.add_function(wrap_pyfunction!(batch::run_job, m)?)?;
    m.add_function(wrap_pyfunction!(batch::write_summary, m)?)?;
    m.add_function(wrap_pyfunction!(batch::list_adapters, m)?)?;
    m.add_function(wrap_pyfunction!(batch::adapter_for_gpu, m)?)?;
    m.add_function(wrap_pyfunction!(batch::visible_device, m)?)?;
    m.add_class::<PyTracker>()?;
    m.add("TrackCraft3RError", m.py().get_type::<TrackCraft3RError>())?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    Ok(())
}
