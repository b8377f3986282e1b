//! NPY arrays: read and write (format versions 1, 2 and 3).
//!
//! Supported dtypes: `u1 i1 u2 i2 u4 i4 u8 i8 b1 f2 f4 f8` in little- or
//! big-endian order (big-endian is byte-swapped on read; writes are always
//! little-endian), and object arrays (`|O`) whose elements are `bytes`, parsed
//! with the restricted unpickler ([`tc3r_pickle`]) allowing only what numpy
//! needs to rebuild such an array. Fortran-order arrays are transposed to C
//! order on read. Structured dtypes, strings (`<U`, `|S`), complex numbers and
//! datetimes are refused with [`NpyError::UnsupportedDtype`].
//!
//! The pieces: [`header`] (the header dictionary, parsed and written), [`elements`] (raw
//! elements to typed data, byte order and Fortran order), [`object`] (object arrays of bytes
//! through the restricted unpickler, and their pickled form).

mod elements;
mod header;
mod object;

use elements::{decode_elems, for_each_variant_map};
use header::{header_bytes, parse_descr, parse_header};
pub use object::OBJECT_ARRAY_GLOBALS;
use object::{parse_object_array, pickle_object_array};

use std::path::Path;

use half::f16;

use crate::{atomic_write, IoError};
use tc3r_pickle::{self as pickle, Value};

/// Element storage of an [`Array`], C (row-major) order.
#[derive(Debug, Clone, PartialEq)]
pub enum ArrayData {
    U8(Vec<u8>),
    I8(Vec<i8>),
    U16(Vec<u16>),
    I16(Vec<i16>),
    U32(Vec<u32>),
    I32(Vec<i32>),
    U64(Vec<u64>),
    I64(Vec<i64>),
    Bool(Vec<bool>),
    F16(Vec<f16>),
    F32(Vec<f32>),
    F64(Vec<f64>),
    /// A numpy object array whose elements are all `bytes`.
    Bytes(Vec<Vec<u8>>),
}

/// Element type of an [`Array`]: the workspace's one dtype (object arrays have none).
pub use tc3r_dtype::DType;

/// An n-dimensional array in C order.
#[derive(Debug, Clone, PartialEq)]
pub struct Array {
    pub shape: Vec<usize>,
    pub data: ArrayData,
}

macro_rules! for_each_variant {
    ($data:expr, $v:ident => $body:expr) => {
        match $data {
            ArrayData::U8($v) => $body,
            ArrayData::I8($v) => $body,
            ArrayData::U16($v) => $body,
            ArrayData::I16($v) => $body,
            ArrayData::U32($v) => $body,
            ArrayData::I32($v) => $body,
            ArrayData::U64($v) => $body,
            ArrayData::I64($v) => $body,
            ArrayData::Bool($v) => $body,
            ArrayData::F16($v) => $body,
            ArrayData::F32($v) => $body,
            ArrayData::F64($v) => $body,
            ArrayData::Bytes($v) => $body,
        }
    };
}

macro_rules! accessor {
    ($name:ident, $variant:ident, $t:ty) => {
        /// The elements if the array has this dtype.
        pub fn $name(&self) -> Option<&[$t]> {
            match &self.data {
                ArrayData::$variant(v) => Some(v),
                _ => None,
            }
        }
    };
}

impl ArrayData {
    pub fn len(&self) -> usize {
        for_each_variant!(self, v => v.len())
    }
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
    /// The element type; `None` for an object array of `bytes`.
    pub fn dtype(&self) -> Option<DType> {
        Some(match self {
            ArrayData::U8(_) => DType::U8,
            ArrayData::I8(_) => DType::I8,
            ArrayData::U16(_) => DType::U16,
            ArrayData::I16(_) => DType::I16,
            ArrayData::U32(_) => DType::U32,
            ArrayData::I32(_) => DType::I32,
            ArrayData::U64(_) => DType::U64,
            ArrayData::I64(_) => DType::I64,
            ArrayData::Bool(_) => DType::Bool,
            ArrayData::F16(_) => DType::F16,
            ArrayData::F32(_) => DType::F32,
            ArrayData::F64(_) => DType::F64,
            ArrayData::Bytes(_) => return None,
        })
    }

    /// numpy's descriptor string of the elements (little-endian), e.g. `"<f4"`, `"|u1"`, `"|O"`.
    pub fn descr(&self) -> &'static str {
        match self {
            ArrayData::U8(_) => "|u1",
            ArrayData::I8(_) => "|i1",
            ArrayData::U16(_) => "<u2",
            ArrayData::I16(_) => "<i2",
            ArrayData::U32(_) => "<u4",
            ArrayData::I32(_) => "<i4",
            ArrayData::U64(_) => "<u8",
            ArrayData::I64(_) => "<i8",
            ArrayData::Bool(_) => "|b1",
            ArrayData::F16(_) => "<f2",
            ArrayData::F32(_) => "<f4",
            ArrayData::F64(_) => "<f8",
            ArrayData::Bytes(_) => "|O",
        }
    }
}

impl Array {
    /// Build an array, checking that the element count matches the shape.
    pub fn new(shape: Vec<usize>, data: ArrayData) -> Result<Array, IoError> {
        let n = checked_numel(&shape)?;
        if n != data.len() {
            return Err(IoError::ShapeMismatch {
                shape,
                expected: n,
                got: data.len(),
            });
        }
        Ok(Array { shape, data })
    }
    /// The element type; `None` for an object array of `bytes`.
    pub fn dtype(&self) -> Option<DType> {
        self.data.dtype()
    }
    /// Number of elements.
    pub fn numel(&self) -> usize {
        self.data.len()
    }
    pub fn ndim(&self) -> usize {
        self.shape.len()
    }
    accessor!(as_u8, U8, u8);
    accessor!(as_i32, I32, i32);
    accessor!(as_i64, I64, i64);
    accessor!(as_bool, Bool, bool);
    accessor!(as_f16, F16, f16);
    accessor!(as_f32, F32, f32);
    accessor!(as_f64, F64, f64);
    accessor!(as_bytes_list, Bytes, Vec<u8>);

    /// All elements converted to f32 (bool -> 0/1). Object arrays are refused.
    pub fn to_f32(&self) -> Result<Vec<f32>, IoError> {
        Ok(match &self.data {
            ArrayData::F32(v) => v.clone(),
            ArrayData::F64(v) => v.iter().map(|&x| x as f32).collect(),
            ArrayData::F16(v) => v.iter().map(|x| x.to_f32()).collect(),
            ArrayData::U8(v) => v.iter().map(|&x| x as f32).collect(),
            ArrayData::I8(v) => v.iter().map(|&x| x as f32).collect(),
            ArrayData::U16(v) => v.iter().map(|&x| x as f32).collect(),
            ArrayData::I16(v) => v.iter().map(|&x| x as f32).collect(),
            ArrayData::U32(v) => v.iter().map(|&x| x as f32).collect(),
            ArrayData::I32(v) => v.iter().map(|&x| x as f32).collect(),
            ArrayData::U64(v) => v.iter().map(|&x| x as f32).collect(),
            ArrayData::I64(v) => v.iter().map(|&x| x as f32).collect(),
            ArrayData::Bool(v) => v.iter().map(|&x| x as u8 as f32).collect(),
            ArrayData::Bytes(_) => {
                return Err(IoError::WrongDtype {
                    expected: "a numeric dtype",
                    found: self.data.descr(),
                })
            }
        })
    }

    /// All elements converted to f64 (bool -> 0/1). Object arrays are refused.
    pub fn to_f64(&self) -> Result<Vec<f64>, IoError> {
        Ok(match &self.data {
            ArrayData::F64(v) => v.clone(),
            ArrayData::F32(v) => v.iter().map(|&x| x as f64).collect(),
            ArrayData::F16(v) => v.iter().map(|x| x.to_f64()).collect(),
            ArrayData::U8(v) => v.iter().map(|&x| x as f64).collect(),
            ArrayData::I8(v) => v.iter().map(|&x| x as f64).collect(),
            ArrayData::U16(v) => v.iter().map(|&x| x as f64).collect(),
            ArrayData::I16(v) => v.iter().map(|&x| x as f64).collect(),
            ArrayData::U32(v) => v.iter().map(|&x| x as f64).collect(),
            ArrayData::I32(v) => v.iter().map(|&x| x as f64).collect(),
            ArrayData::U64(v) => v.iter().map(|&x| x as f64).collect(),
            ArrayData::I64(v) => v.iter().map(|&x| x as f64).collect(),
            ArrayData::Bool(v) => v.iter().map(|&x| x as u8 as f64).collect(),
            ArrayData::Bytes(_) => {
                return Err(IoError::WrongDtype {
                    expected: "a numeric dtype",
                    found: self.data.descr(),
                })
            }
        })
    }

    /// Elements as booleans: bool arrays as they are, integers and floats as `!= 0`.
    pub fn to_bool(&self) -> Result<Vec<bool>, IoError> {
        match &self.data {
            ArrayData::Bool(v) => Ok(v.clone()),
            _ => Ok(self.to_f64()?.into_iter().map(|x| x != 0.0).collect()),
        }
    }

    /// Refuse the array unless it has exactly `shape` (`None` = any size on that axis).
    pub fn expect_shape(&self, shape: &[Option<usize>]) -> Result<(), IoError> {
        let ok =
            self.shape.len() == shape.len() && self.shape.iter().zip(shape).all(|(&a, b)| b.is_none() || *b == Some(a));
        if ok {
            Ok(())
        } else {
            let want: Vec<String> = shape
                .iter()
                .map(|d| d.map_or("*".to_string(), |d| d.to_string()))
                .collect();
            Err(IoError::UnexpectedShape {
                expected: format!("({})", want.join(", ")),
                found: self.shape.clone(),
            })
        }
    }
}

fn checked_numel(shape: &[usize]) -> Result<usize, IoError> {
    shape
        .iter()
        .try_fold(1usize, |a, &d| a.checked_mul(d))
        .ok_or_else(|| IoError::BadHeader(format!("shape {shape:?} overflows")))
}

// ---------------------------------------------------------------- reading

/// Parse an NPY file held in memory.
pub fn parse_npy(bytes: &[u8]) -> Result<Array, IoError> {
    if bytes.len() < 10 || &bytes[..6] != b"\x93NUMPY" {
        return Err(IoError::BadMagic);
    }
    let major = bytes[6];
    let (hlen, start): (usize, usize) = match major {
        1 => (u16::from_le_bytes([bytes[8], bytes[9]]) as usize, 10),
        2 | 3 => {
            if bytes.len() < 12 {
                return Err(IoError::Truncated("NPY header length".into()));
            }
            (
                u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]) as usize,
                12,
            )
        }
        v => return Err(IoError::BadHeader(format!("unsupported NPY format version {v}"))),
    };
    let end = start
        .checked_add(hlen)
        .filter(|&e| e <= bytes.len())
        .ok_or_else(|| IoError::Truncated(format!("NPY header of {hlen} bytes")))?;
    let header = parse_header(&bytes[start..end])?;
    let (dtype, big) = parse_descr(&header.descr)?;
    let body = &bytes[end..];
    let n = checked_numel(&header.shape)?;

    let Some(dtype) = dtype else {
        let items = parse_object_array(body, &header.shape)?;
        return Ok(Array {
            shape: header.shape,
            data: ArrayData::Bytes(items),
        });
    };

    let need = n
        .checked_mul(dtype.size())
        .ok_or_else(|| IoError::BadHeader("array size overflows".into()))?;
    if body.len() < need {
        return Err(IoError::Truncated(format!(
            "array data: shape {:?} dtype {} needs {need} bytes, file has {}",
            header.shape,
            header.descr,
            body.len()
        )));
    }
    let raw = &body[..need];
    let mut data = decode_elems(dtype, big, raw)?;
    if header.fortran_order && header.shape.len() > 1 {
        data = for_each_variant_map(data, &header.shape);
    }
    Ok(Array {
        shape: header.shape,
        data,
    })
}

/// Read an NPY file.
pub fn read_npy(path: impl AsRef<Path>) -> Result<Array, IoError> {
    let path = path.as_ref();
    let bytes = std::fs::read(path).map_err(|e| IoError::io(path, e))?;
    parse_npy(&bytes).map_err(|e| e.in_file(path))
}

/// Serialize an array as NPY (format 1.0, or 2.0 for very long headers),
/// little-endian, C order.
pub fn to_npy_bytes(a: &Array) -> Result<Vec<u8>, IoError> {
    let n = checked_numel(&a.shape)?;
    if n != a.numel() {
        return Err(IoError::ShapeMismatch {
            shape: a.shape.clone(),
            expected: n,
            got: a.numel(),
        });
    }
    let mut out = header_bytes(a.data.descr(), &a.shape);
    out.reserve(n * a.dtype().map_or(0, DType::size));
    match &a.data {
        ArrayData::U8(v) => out.extend_from_slice(v),
        ArrayData::I8(v) => out.extend(v.iter().map(|&x| x as u8)),
        ArrayData::Bool(v) => out.extend(v.iter().map(|&x| x as u8)),
        ArrayData::U16(v) => v.iter().for_each(|x| out.extend_from_slice(&x.to_le_bytes())),
        ArrayData::I16(v) => v.iter().for_each(|x| out.extend_from_slice(&x.to_le_bytes())),
        ArrayData::F16(v) => v.iter().for_each(|x| out.extend_from_slice(&x.to_le_bytes())),
        ArrayData::U32(v) => v.iter().for_each(|x| out.extend_from_slice(&x.to_le_bytes())),
        ArrayData::I32(v) => v.iter().for_each(|x| out.extend_from_slice(&x.to_le_bytes())),
        ArrayData::F32(v) => v.iter().for_each(|x| out.extend_from_slice(&x.to_le_bytes())),
        ArrayData::U64(v) => v.iter().for_each(|x| out.extend_from_slice(&x.to_le_bytes())),
        ArrayData::I64(v) => v.iter().for_each(|x| out.extend_from_slice(&x.to_le_bytes())),
        ArrayData::F64(v) => v.iter().for_each(|x| out.extend_from_slice(&x.to_le_bytes())),
        ArrayData::Bytes(v) => out.extend_from_slice(&pickle_object_array(&a.shape, v)),
    }
    Ok(out)
}

/// Write an NPY file atomically (temp file in the same folder, then rename).
pub fn write_npy(path: impl AsRef<Path>, a: &Array) -> Result<(), IoError> {
    let path = path.as_ref();
    let bytes = to_npy_bytes(a).map_err(|e| e.in_file(path))?;
    atomic_write(path, |w| {
        use std::io::Write;
        w.write_all(&bytes)
    })
}

#[cfg(test)]
mod tests {
    use super::elements::fortran_to_c;
    use super::*;

    #[test]
    fn header_roundtrip_and_alignment() {
        for shape in [vec![], vec![3], vec![2, 3, 4]] {
            let h = header_bytes("<f4", &shape);
            assert_eq!(h.len() % 64, 0);
            let parsed = parse_header(&h[10..]).unwrap();
            assert_eq!(parsed.shape, shape);
            assert_eq!(parsed.descr, "<f4");
        }
    }

    #[test]
    fn fortran_transpose() {
        // 2x3 array [[0,1,2],[3,4,5]] in Fortran order is 0,3,1,4,2,5
        let c = fortran_to_c(vec![0, 3, 1, 4, 2, 5], &[2, 3]);
        assert_eq!(c, vec![0, 1, 2, 3, 4, 5]);
    }

    #[test]
    fn all_dtypes_roundtrip() {
        let arrays = vec![
            Array::new(vec![2, 2], ArrayData::U8(vec![1, 2, 3, 255])).unwrap(),
            Array::new(vec![3], ArrayData::Bool(vec![true, false, true])).unwrap(),
            Array::new(vec![2], ArrayData::I32(vec![-5, i32::MAX])).unwrap(),
            Array::new(vec![2], ArrayData::I64(vec![-5, i64::MIN])).unwrap(),
            Array::new(vec![2], ArrayData::F16(vec![f16::from_f32(1.5), f16::from_f32(-2.0)])).unwrap(),
            Array::new(vec![1, 2], ArrayData::F32(vec![1.25, f32::NAN])).unwrap(),
            Array::new(vec![0, 4], ArrayData::F64(vec![])).unwrap(),
            Array::new(vec![], ArrayData::F64(vec![3.5])).unwrap(),
            Array::new(vec![3], ArrayData::Bytes(vec![b"ab".to_vec(), vec![], vec![0xff; 300]])).unwrap(),
        ];
        for a in arrays {
            let b = to_npy_bytes(&a).unwrap();
            let r = parse_npy(&b).unwrap();
            assert_eq!(r.shape, a.shape);
            assert_eq!(format!("{:?}", r.data), format!("{:?}", a.data));
        }
    }

    #[test]
    fn bad_inputs_error() {
        assert!(matches!(parse_npy(b"hello world"), Err(IoError::BadMagic)));
        let a = Array::new(vec![4], ArrayData::F32(vec![1.0; 4])).unwrap();
        let b = to_npy_bytes(&a).unwrap();
        let e = parse_npy(&b[..b.len() - 1]).unwrap_err();
        assert!(e.to_string().contains("needs 16 bytes"), "{e}");
        let mut c = b.clone();
        let pos = c.windows(3).position(|w| w == b"<f4").unwrap();
        c[pos..pos + 3].copy_from_slice(b"<c8");
        let e = parse_npy(&c).unwrap_err();
        assert!(e.to_string().contains("<c8"), "{e}");
        assert!(Array::new(vec![2, 2], ArrayData::U8(vec![1])).is_err());
    }

    #[test]
    fn object_array_with_forbidden_global_is_refused() {
        let mut b = header_bytes("|O", &[1]);
        b.extend_from_slice(b"\x80\x02cos\nsystem\nX\x02\x00\x00\x00ls\x85R.");
        let e = parse_npy(&b).unwrap_err();
        assert!(e.to_string().contains("os.system"), "{e}");
    }
}
