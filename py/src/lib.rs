//! Python bindings of the trackcraft3r runtime: numpy arrays in and out, no PyTorch.
//!
//! The extension module is `trackcraft3r._trackcraft3r`; the `trackcraft3r` package
//! (python/trackcraft3r/__init__.py) re-exports it. Errors become Python exceptions with the
//! runtime's message: `FileNotFoundError` for missing files, `ValueError` for bad input and
//! `trackcraft3r.TrackCraft3RError` (a `RuntimeError`) for everything else. The GIL is
//! released while weights are uploaded and while a clip is tracked.

mod arrays;
mod batch;
mod convert;
mod geometry;
mod metrics;
mod tracker;
mod viewer;

use pyo3::exceptions::{PyFileNotFoundError, PyKeyboardInterrupt, PyRuntimeError, PyUserWarning, PyValueError};
use pyo3::prelude::*;
use trackcraft3r::internals::io;
use trackcraft3r::internals::model::ModelError;
use trackcraft3r::internals::track::TrackError;
use trackcraft3r::Error;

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
pub(crate) fn to_py(e: Error) -> PyErr {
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
        | Error::Track(TrackError::Model(ModelError::Input(_)))
        | Error::Manifest(_) => PyValueError::new_err(msg),
        Error::Cancelled => PyKeyboardInterrupt::new_err("tracking was interrupted"),
        _ => TrackCraft3RError::new_err(msg),
    }
}

pub(crate) fn io_to_py(e: io::IoError) -> PyErr {
    let msg = e.to_string();
    if is_not_found(&e) {
        PyFileNotFoundError::new_err(msg)
    } else {
        TrackCraft3RError::new_err(msg)
    }
}

pub(crate) fn value_err(msg: impl Into<String>) -> PyErr {
    PyValueError::new_err(msg.into())
}

pub(crate) fn warn(py: Python<'_>, msg: &str) -> PyResult<()> {
    let cat = py.get_type::<PyUserWarning>();
    let msg = std::ffi::CString::new(msg.replace('\0', " ")).expect("no NUL left");
    PyErr::warn(py, &cat, &msg, 1)
}

/// Dense 3D tracking with TrackCraft3R on any Vulkan GPU (or the CPU reference).
#[pymodule]
fn _trackcraft3r(m: &Bound<'_, PyModule>) -> PyResult<()> {
    // Before the first Vulkan instance: Mesa's drivers complain without a runtime dir.
    trackcraft3r::ensure_runtime_dir();
    m.add_function(wrap_pyfunction!(viewer::viewer, m)?)?;
    m.add_function(wrap_pyfunction!(tracker::load, m)?)?;
    m.add_function(wrap_pyfunction!(geometry::load_geometry, m)?)?;
    m.add_function(wrap_pyfunction!(arrays::read_npz, m)?)?;
    m.add_function(wrap_pyfunction!(arrays::read_video, m)?)?;
    m.add_function(wrap_pyfunction!(metrics::metrics, m)?)?;
    m.add_function(wrap_pyfunction!(tracker::demo, m)?)?;
    m.add_function(wrap_pyfunction!(batch::list_jobs, m)?)?;
    m.add_function(wrap_pyfunction!(batch::run_job, m)?)?;
    m.add_function(wrap_pyfunction!(batch::write_summary, m)?)?;
    m.add_function(wrap_pyfunction!(batch::list_adapters, m)?)?;
    m.add_function(wrap_pyfunction!(batch::adapter_for_gpu, m)?)?;
    m.add_function(wrap_pyfunction!(batch::visible_device, m)?)?;
    m.add_class::<tracker::PyTracker>()?;
    m.add_class::<geometry::PyGeometry>()?;
    m.add("TrackCraft3RError", m.py().get_type::<TrackCraft3RError>())?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    Ok(())
}
