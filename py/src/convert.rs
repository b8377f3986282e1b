//! numpy arrays in and out: the checked conversion of an argument to a contiguous array,
//! the clip arrays read by the crate's readers, and arrays back to numpy.

use numpy::ndarray::{ArrayD, IxDyn};
use numpy::prelude::*;
use numpy::{Element, PyArrayDyn, PyUntypedArray};
use pyo3::prelude::*;
use trackcraft3r::internals::io::npy::{Array, ArrayData};
use trackcraft3r::internals::track::clip::npz;
use trackcraft3r::ClipError;

use crate::{to_py, value_err, TrackCraft3RError};

pub(crate) fn shape_str(s: &[usize]) -> String {
    match s {
        [one] => format!("({one},)"),
        _ => format!("({})", s.iter().map(|d| d.to_string()).collect::<Vec<_>>().join(", ")),
    }
}

/// An input converted to a C-contiguous array of `T`: its values and shape.
pub(crate) struct Input<T> {
    pub(crate) data: Vec<T>,
    pub(crate) shape: Vec<usize>,
}

/// Convert `obj` (a numpy array or anything `numpy.asarray` accepts) to a contiguous array of
/// `T`, refusing dtypes whose numpy kind is not in `kinds` (`b` bool, `u`/`i` integers, `f`
/// floats; `U` alone: uint8 only) with a message built from `expect`.
pub(crate) fn input<'py, T: Element + Copy>(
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

/// fx, fy, cx, cy of a clip of `frames` frames from (4,), (T, 4), (3, 3) or (T, 3, 3)
/// intrinsics: the crate's reading ([`npz::intrinsics_from`]), shapes in numpy's notation.
pub(crate) fn intrinsics(k: Input<f64>, frames: usize) -> PyResult<[f64; 4]> {
    npz::intrinsics_from(&k.into_array(), frames).map_err(|e| shape_error(e, "intrinsics have"))
}

/// One 4x4 matrix per frame of a clip of `frames` frames from (T, 4, 4) or (T, 3, 4)
/// extrinsics named `name`: the crate's reading ([`npz::matrices`]).
pub(crate) fn extrinsics(e: Input<f64>, frames: usize, name: &str) -> PyResult<Vec<[[f64; 4]; 4]>> {
    npz::matrices(&e.into_array(), frames).map_err(|e| shape_error(e, &format!("{name} has")))
}

/// A clip error as a `ValueError`; a shape error in numpy's notation (`what` names the array
/// and its verb: `"intrinsics have"`).
fn shape_error(e: ClipError, what: &str) -> PyErr {
    match e {
        ClipError::Shape { shape, expected, .. } => {
            value_err(format!("{what} shape {}, expected {expected}", shape_str(&shape)))
        }
        e => to_py(e.into()),
    }
}

impl Input<f64> {
    fn into_array(self) -> Array {
        Array {
            shape: self.shape,
            data: ArrayData::F64(self.data),
        }
    }
}

pub(crate) fn numpy_array<'py, T: Element>(
    py: Python<'py>,
    shape: &[usize],
    data: Vec<T>,
) -> PyResult<Bound<'py, PyAny>> {
    let a = ArrayD::from_shape_vec(IxDyn(shape), data)
        .map_err(|e| TrackCraft3RError::new_err(format!("internal shape error {shape:?}: {e}")))?;
    Ok(a.into_pyarray(py).into_any())
}
