//! Depth and cameras with Depth Anything 3 on the same runtime: `load_geometry`,
//! `Geometry.estimate`, and the frames `Tracker.track_video` reads.

use std::path::PathBuf;
use std::sync::Arc;

use pyo3::prelude::*;
use pyo3::types::PyDict;
use trackcraft3r::geometry::{Geometry, GeometryError, GeometryOutput};
use trackcraft3r::internals::io::video::VideoOptions;

use crate::convert::{input, numpy_array, shape_str};
use crate::tracker::{parse_device, AdapterArg};
use crate::{to_py, value_err, TrackCraft3RError};

/// A loaded Depth Anything 3 model. Create one with `trackcraft3r.load_geometry`.
///
/// Thread-safe: `estimate` releases the GIL while it runs; concurrent calls run one after another.
#[pyclass(frozen, name = "Geometry", module = "trackcraft3r")]
pub(crate) struct PyGeometry {
    pub(crate) inner: Arc<Geometry>,
}

/// The Python exception of a geometry error: bad frames or arguments are `ValueError`s, a
/// missing file `FileNotFoundError`, the rest `TrackCraft3RError`.
pub(crate) fn geometry_err(e: GeometryError) -> PyErr {
    match e {
        GeometryError::Model(inner) => to_py(*inner),
        GeometryError::Clip(c) => to_py(c.into()),
        e @ (GeometryError::ProcessRes | GeometryError::Prepare(_) | GeometryError::Chunks(_)) => {
            value_err(e.to_string())
        }
        e @ GeometryError::MissingFile { .. } => pyo3::exceptions::PyFileNotFoundError::new_err(e.to_string()),
        e => TrackCraft3RError::new_err(e.to_string()),
    }
}

/// The arrays of a geometry result, as `geometry --output` names them.
pub(crate) fn geometry_dict<'py>(py: Python<'py>, g: &GeometryOutput) -> PyResult<Bound<'py, PyDict>> {
    let (t, h, w) = (g.frames, g.height, g.width);
    let d = PyDict::new(py);
    d.set_item("depth", numpy_array(py, &[t, h, w], g.depth.clone())?)?;
    let ext: Vec<f32> = g.extrinsics_w2c.iter().flatten().flatten().copied().collect();
    d.set_item("extrinsics_w2c", numpy_array(py, &[t, 4, 4], ext)?)?;
    let k: Vec<f32> = g.intrinsics.iter().flatten().flatten().copied().collect();
    d.set_item("intrinsics", numpy_array(py, &[t, 3, 3], k)?)?;
    match &g.confidence {
        Some(c) => d.set_item("confidence", numpy_array(py, &[t, h, w], c.clone())?)?,
        None => d.set_item("confidence", py.None())?,
    }
    d.set_item("process_size", (g.process_size.0, g.process_size.1))?;
    d.set_item("ref_view", g.ref_view)?;
    d.set_item("elapsed_s", g.elapsed.as_secs_f64())?;
    d.set_item("peak_memory", g.peak_memory)?;
    d.set_item("planned_peak", g.passes.plan.peak())?;
    let chunks: Vec<(usize, usize)> = g.passes.chunks.iter().map(|r| (r.start, r.end)).collect();
    d.set_item("chunks", chunks)?;
    Ok(d)
}

#[pymethods]
impl PyGeometry {
    /// Depth, cameras and confidence of a clip's frames, all as one any-view forward (as the
    /// official ``preprocess_da3.py``), at the frames' resolution.
    ///
    /// Args:
    ///     rgb: (T, H, W, 3) uint8 frames.
    ///
    /// Returns:
    ///     dict with ``depth`` (T, H, W) float32 z-depth, ``extrinsics_w2c`` (T, 4, 4)
    ///     float32 world-to-camera (not normalized to frame 0), ``intrinsics`` (T, 3, 3)
    ///     float32, ``confidence`` (T, H, W) float32 or None, ``process_size`` (H', W'),
    ///     ``ref_view``, ``elapsed_s``, ``peak_memory`` (bytes, measured), ``planned_peak``
    ///     (bytes, the plan of the largest pass), ``chunks`` (the frame windows ``(start,
    ///     end)`` run as passes: one unless the frames did not fit ``max_memory`` or
    ///     ``chunk_views`` asked for chunks).
    ///
    /// Raises:
    ///     ValueError: frames of the wrong dtype or shape, or a model that predicts no cameras
    ///         (DA3MONO / DA3METRIC).
    ///     TrackCraft3RError: the backend failed.
    fn estimate<'py>(&self, py: Python<'py>, rgb: &Bound<'py, PyAny>) -> PyResult<Bound<'py, PyDict>> {
        let (rgb, t, h, w) = frames_of(py, rgb)?;
        let g = self.inner.clone();
        let out = py.detach(move || g.estimate(&rgb, t, h, w)).map_err(geometry_err)?;
        geometry_dict(py, &out)
    }

    /// The model's preset, folder, device and processing resolution.
    fn info<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let d = PyDict::new(py);
        d.set_item("model", self.inner.model_name())?;
        d.set_item("dir", self.inner.dir().to_string_lossy().into_owned())?;
        d.set_item("device", self.inner.device_name())?;
        d.set_item("process_res", self.inner.process_res())?;
        d.set_item("load_s", self.inner.load_time().as_secs_f64())?;
        Ok(d)
    }

    fn __repr__(&self) -> String {
        format!(
            "Geometry(model={:?}, device={:?}, process_res={})",
            self.inner.model_name(),
            self.inner.device_name(),
            self.inner.process_res()
        )
    }
}

/// (T, H, W, 3) uint8 frames from numpy.
fn frames_of<'py>(py: Python<'py>, rgb: &Bound<'py, PyAny>) -> PyResult<(Vec<u8>, usize, usize, usize)> {
    let rgb = input::<u8>(py, rgb, "rgb", b"u", "(T, H, W, 3) uint8 frames")?;
    match rgb.shape.as_slice() {
        &[t, h, w, 3] if t > 0 && h > 0 && w > 0 => Ok((rgb.data, t, h, w)),
        s => Err(value_err(format!(
            "rgb has shape {}, expected (T, H, W, 3) uint8 with at least one frame",
            shape_str(s)
        ))),
    }
}

/// The frames of a video, frame folder or NPZ, selected as the CLI's `--start`, `--fps`,
/// `--stride` and `--frames` select them.
pub(crate) fn read_selected(
    py: Python<'_>,
    path: PathBuf,
    select: VideoOptions,
) -> PyResult<(Vec<u8>, usize, usize, usize)> {
    if select.stride == 0 || select.max_frames == Some(0) {
        return Err(value_err("stride and max_frames must be at least 1"));
    }
    py.detach(move || trackcraft3r::geometry::read_frames_with(&path, &select))
        .map_err(|e| to_py(e.into()))
}

/// Load a Depth Anything 3 model for depth and cameras from frames.
///
/// Args:
///     da3: a folder holding ``config.json`` + ``model.safetensors`` as the Hub publishes them,
///         or a Hub reference ``org/name[@revision]`` found in the Hugging Face cache (or
///         downloaded into it); default ``depth-anything/DA3NESTED-GIANT-LARGE``, the official
///         preprocessing's.
///     device: ``"gpu"`` or ``"cpu"`` (the slow reference).
///     adapter: a GPU adapter name (substring) or index into ``list_adapters()``.
///     process_res: the longest side DA3 processes (default 504, the official one).
///     offline: find Hub files in the cache only, never download (also ``HF_HUB_OFFLINE=1``).
///     ipp_cubic: enlarge small frames as the x86-64 OpenCV wheels' IPP cubic does.
///     max_memory: a device-memory budget in bytes, weights included: checked before the
///         weights load; frames whose single pass would exceed it run as overlapping chunks of
///         the most that fit, aligned into one world by a Sim(3) on the overlap.
///     chunk_views: run more frames than this as chunks of this many (at least 2).
///     chunk_overlap: frames shared by consecutive chunks (default a quarter, at least 1).
///     weights: ``"resident"`` (the backbone blocks on the device), ``"streamed"`` (in host
///         memory, uploaded one ahead as the backbone runs) or ``"auto"`` (resident unless
///         ``max_memory`` needs them streamed).
///
/// Raises:
///     FileNotFoundError: the model folder lacks a file.
///     ValueError: a bad argument.
///     TrackCraft3RError: no usable GPU, a corrupt model file, ...
#[pyfunction]
#[pyo3(signature = (da3=None, device="gpu", adapter=None, process_res=504, *, offline=false, ipp_cubic=false, max_memory=None, chunk_views=None, chunk_overlap=None, weights="auto"))]
#[allow(clippy::too_many_arguments)] // the Python signature's keyword arguments
pub(crate) fn load_geometry(
    py: Python<'_>,
    da3: Option<PathBuf>,
    device: &str,
    adapter: Option<AdapterArg>,
    process_res: usize,
    offline: bool,
    ipp_cubic: bool,
    max_memory: Option<u64>,
    chunk_views: Option<usize>,
    chunk_overlap: Option<usize>,
    weights: &str,
) -> PyResult<PyGeometry> {
    let (dev, _) = parse_device(device, adapter)?;
    let mut b = Geometry::builder()
        .device(dev)
        .process_res(process_res)
        .offline(offline)
        .ipp_cubic(ipp_cubic);
    if let Some(d) = da3 {
        b = b.da3(d);
    }
    if let Some(m) = max_memory {
        b = b.memory_budget(m);
    }
    if weights != "auto" {
        let m: trackcraft3r::WeightsMode = weights
            .parse()
            .map_err(|e| value_err(format!("weights: {e} (or \"auto\")")))?;
        b = b.weights(m);
    }
    match (chunk_views, chunk_overlap) {
        (Some(v), o) => b = b.chunk_views(v, o),
        (None, Some(_)) => return Err(value_err("chunk_overlap needs chunk_views")),
        (None, None) => {}
    }
    let g = py.detach(move || b.build()).map_err(geometry_err)?;
    Ok(PyGeometry { inner: Arc::new(g) })
}
