//! NPZ files to numpy: `read_npz`, with the official layout's JPEG frames decoded by the
//! crate's decoder.

use std::path::PathBuf;

use pyo3::prelude::*;
use pyo3::types::{PyBytes, PyDict};
use trackcraft3r::internals::io;
use trackcraft3r::internals::io::npy::{Array, ArrayData};
use trackcraft3r::internals::track::clip::npz;

use crate::convert::numpy_array;
use crate::{io_to_py, value_err};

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
pub(crate) fn read_npz<'py>(py: Python<'py>, path: PathBuf) -> PyResult<Bound<'py, PyDict>> {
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
                py.detach(move || npz::decode_jpeg_frames(&items))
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

/// Read a video's frames as a (T, H, W, 3) uint8 array, in display order with the file's
/// rotation applied: H.264 in MP4/MOV natively, any other codec or container through
/// ``ffmpeg`` on PATH.
///
/// ``fps`` resamples first (each target time takes the frame nearest in presentation time),
/// then ``start`` frames are skipped, every ``stride``-th kept, at most ``max_frames``.
/// Only the frames kept are held in memory.
///
/// Raises:
///     FileNotFoundError: the file does not exist.
///     ValueError: a selection that selects nothing (``stride`` 0, ``start`` past the end, ...).
///     TrackCraft3RError: a truncated or corrupt file, no video track, or a codec that needs
///         ffmpeg when it is not installed (the message names the file, the codec and the fix).
#[pyfunction]
#[pyo3(signature = (path, start=0, max_frames=None, stride=1, fps=None))]
pub(crate) fn read_video<'py>(
    py: Python<'py>,
    path: PathBuf,
    start: usize,
    max_frames: Option<usize>,
    stride: usize,
    fps: Option<f64>,
) -> PyResult<Bound<'py, PyAny>> {
    use trackcraft3r::internals::io::video::{self, VideoError};
    let opts = video::VideoOptions {
        start,
        max_frames,
        stride,
        fps,
        ffmpeg: None,
    };
    let (rgb, shape) = py.detach(|| video::read_video(&path, &opts)).map_err(|e| match e {
        VideoError::Selection { .. } => value_err(e.to_string()),
        e => io_to_py(io::IoError::from(e)),
    })?;
    numpy_array(py, &shape, rgb)
}
