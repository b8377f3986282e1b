//! NPY arrays: read and write (format versions 1, 2 and 3).
//!
//! Supported dtypes: `u1 i1 u2 i2 u4 i4 u8 i8 b1 f2 f4 f8` in little- or
//! big-endian order (big-endian is byte-swapped on read; writes are always
//! little-endian), and object arrays (`|O`) whose elements are `bytes`, parsed
//! with the restricted unpickler ([`crate::pickle`]) allowing only what numpy
//! needs to rebuild such an array. Fortran-order arrays are transposed to C
//! order on read. Structured dtypes, strings (`<U`, `|S`), complex numbers and
//! datetimes are refused with [`NpyError::UnsupportedDtype`].

use std::path::Path;

use half::f16;

use crate::pickle::{self, Value};
use crate::{atomic_write, IoError};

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

// ---------------------------------------------------------------- header

/// Parsed NPY header.
#[derive(Debug, Clone, PartialEq)]
struct Header {
    descr: String,
    fortran_order: bool,
    shape: Vec<usize>,
}

/// A tiny parser for the Python dict literal of an NPY header.
struct Lit<'a> {
    s: &'a [u8],
    i: usize,
}

#[derive(Debug)]
enum LitVal {
    Str(String),
    Bool(bool),
    Tuple(Vec<usize>),
    Other,
}

impl<'a> Lit<'a> {
    fn ws(&mut self) {
        while self.i < self.s.len() && self.s[self.i].is_ascii_whitespace() {
            self.i += 1;
        }
    }
    fn eat(&mut self, c: u8) -> bool {
        self.ws();
        if self.s.get(self.i) == Some(&c) {
            self.i += 1;
            true
        } else {
            false
        }
    }
    fn err(&self, what: &str) -> IoError {
        IoError::BadHeader(format!(
            "{what} at character {} of header {:?}",
            self.i,
            String::from_utf8_lossy(self.s)
        ))
    }
    fn string(&mut self) -> Result<String, IoError> {
        self.ws();
        let q = *self.s.get(self.i).ok_or_else(|| self.err("expected a string"))?;
        if q != b'\'' && q != b'"' {
            return Err(self.err("expected a string"));
        }
        self.i += 1;
        let start = self.i;
        while self.i < self.s.len() && self.s[self.i] != q {
            self.i += 1;
        }
        if self.i >= self.s.len() {
            return Err(self.err("unterminated string"));
        }
        let v = String::from_utf8_lossy(&self.s[start..self.i]).into_owned();
        self.i += 1;
        Ok(v)
    }
    fn value(&mut self) -> Result<LitVal, IoError> {
        self.ws();
        match self.s.get(self.i) {
            Some(b'\'') | Some(b'"') => Ok(LitVal::Str(self.string()?)),
            Some(b'(') => {
                self.i += 1;
                let mut dims = Vec::new();
                loop {
                    if self.eat(b')') {
                        break;
                    }
                    self.ws();
                    let start = self.i;
                    while self.i < self.s.len() && self.s[self.i].is_ascii_digit() {
                        self.i += 1;
                    }
                    // numpy may write `5L` in Python 2 files.
                    let digits = std::str::from_utf8(&self.s[start..self.i]).unwrap_or("");
                    let d: usize = digits
                        .parse()
                        .map_err(|_| self.err("expected a non-negative integer in the shape"))?;
                    dims.push(d);
                    self.eat(b'L');
                    if !self.eat(b',') {
                        if self.eat(b')') {
                            break;
                        }
                        return Err(self.err("expected ',' or ')' in the shape"));
                    }
                }
                Ok(LitVal::Tuple(dims))
            }
            Some(b'T') if self.s[self.i..].starts_with(b"True") => {
                self.i += 4;
                Ok(LitVal::Bool(true))
            }
            Some(b'F') if self.s[self.i..].starts_with(b"False") => {
                self.i += 5;
                Ok(LitVal::Bool(false))
            }
            Some(b'[') => {
                // structured dtype descr: skip to the matching bracket
                let mut depth = 0i32;
                while self.i < self.s.len() {
                    match self.s[self.i] {
                        b'[' | b'(' => depth += 1,
                        b']' | b')' => depth -= 1,
                        _ => {}
                    }
                    self.i += 1;
                    if depth == 0 {
                        break;
                    }
                }
                Ok(LitVal::Other)
            }
            _ => Err(self.err("unexpected value")),
        }
    }
}

fn parse_header(text: &[u8]) -> Result<Header, IoError> {
    let mut p = Lit { s: text, i: 0 };
    if !p.eat(b'{') {
        return Err(p.err("expected '{'"));
    }
    let (mut descr, mut fortran, mut shape) = (None, None, None);
    loop {
        if p.eat(b'}') {
            break;
        }
        let key = p.string()?;
        if !p.eat(b':') {
            return Err(p.err("expected ':'"));
        }
        let v = p.value()?;
        match (key.as_str(), v) {
            ("descr", LitVal::Str(s)) => descr = Some(s),
            ("descr", _) => return Err(IoError::UnsupportedDtype("structured dtype (record array)".into())),
            ("fortran_order", LitVal::Bool(b)) => fortran = Some(b),
            ("shape", LitVal::Tuple(t)) => shape = Some(t),
            (k, _) => return Err(p.err(&format!("unexpected key or value for '{k}'"))),
        }
        if !p.eat(b',') {
            if p.eat(b'}') {
                break;
            }
            return Err(p.err("expected ',' or '}'"));
        }
    }
    Ok(Header {
        descr: descr.ok_or_else(|| IoError::BadHeader("header has no 'descr'".into()))?,
        fortran_order: fortran.ok_or_else(|| IoError::BadHeader("header has no 'fortran_order'".into()))?,
        shape: shape.ok_or_else(|| IoError::BadHeader("header has no 'shape'".into()))?,
    })
}

/// (dtype, big_endian); `None` for an object array.
fn parse_descr(descr: &str) -> Result<(Option<DType>, bool), IoError> {
    let (order, code) = match descr.as_bytes().first() {
        Some(b'<' | b'>' | b'|' | b'=') => (descr.as_bytes()[0], &descr[1..]),
        _ => (b'=', descr),
    };
    let big = order == b'>';
    let dt = match code {
        "u1" | "B" => DType::U8,
        "i1" | "b" => DType::I8,
        "u2" => DType::U16,
        "i2" => DType::I16,
        "u4" => DType::U32,
        "i4" => DType::I32,
        "u8" => DType::U64,
        "i8" => DType::I64,
        "b1" | "?" => DType::Bool,
        "f2" | "e" => DType::F16,
        "f4" | "f" => DType::F32,
        "f8" | "d" => DType::F64,
        "O" | "O8" | "O4" => return Ok((None, big)),
        _ => return Err(IoError::UnsupportedDtype(descr.to_string())),
    };
    Ok((Some(dt), big))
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

fn chunks<const N: usize>(raw: &[u8], big: bool) -> impl Iterator<Item = [u8; N]> + '_ {
    raw.chunks_exact(N).map(move |c| {
        let mut a = [0u8; N];
        a.copy_from_slice(c);
        if big {
            a.reverse();
        }
        a
    })
}

fn decode_elems(dtype: DType, big: bool, raw: &[u8]) -> Result<ArrayData, IoError> {
    Ok(match dtype {
        DType::U8 => ArrayData::U8(raw.to_vec()),
        DType::I8 => ArrayData::I8(raw.iter().map(|&b| b as i8).collect()),
        DType::Bool => {
            if let Some(b) = raw.iter().find(|&&b| b > 1) {
                return Err(IoError::BadData(format!("bool array holds byte {b}")));
            }
            ArrayData::Bool(raw.iter().map(|&b| b != 0).collect())
        }
        DType::U16 => ArrayData::U16(chunks::<2>(raw, big).map(u16::from_le_bytes).collect()),
        DType::I16 => ArrayData::I16(chunks::<2>(raw, big).map(i16::from_le_bytes).collect()),
        DType::F16 => ArrayData::F16(chunks::<2>(raw, big).map(f16::from_le_bytes).collect()),
        DType::U32 => ArrayData::U32(chunks::<4>(raw, big).map(u32::from_le_bytes).collect()),
        DType::I32 => ArrayData::I32(chunks::<4>(raw, big).map(i32::from_le_bytes).collect()),
        DType::F32 => ArrayData::F32(chunks::<4>(raw, big).map(f32::from_le_bytes).collect()),
        DType::U64 => ArrayData::U64(chunks::<8>(raw, big).map(u64::from_le_bytes).collect()),
        DType::I64 => ArrayData::I64(chunks::<8>(raw, big).map(i64::from_le_bytes).collect()),
        DType::F64 => ArrayData::F64(chunks::<8>(raw, big).map(f64::from_le_bytes).collect()),
        // parse_descr names no other dtype
        other => return Err(IoError::UnsupportedDtype(other.to_string())),
    })
}

/// Reorder Fortran-order (column-major) elements into C order.
fn fortran_to_c<T: Clone>(data: Vec<T>, shape: &[usize]) -> Vec<T> {
    let n = data.len();
    if n == 0 {
        return data;
    }
    let nd = shape.len();
    // Fortran strides
    let mut fstride = vec![1usize; nd];
    for k in 1..nd {
        fstride[k] = fstride[k - 1] * shape[k - 1];
    }
    let mut out = Vec::with_capacity(n);
    let mut idx = vec![0usize; nd];
    for _ in 0..n {
        let off: usize = idx.iter().zip(&fstride).map(|(i, s)| i * s).sum();
        out.push(data[off].clone());
        // increment C-order index (last axis fastest)
        for k in (0..nd).rev() {
            idx[k] += 1;
            if idx[k] < shape[k] {
                break;
            }
            idx[k] = 0;
        }
    }
    out
}

fn for_each_variant_map(data: ArrayData, shape: &[usize]) -> ArrayData {
    match data {
        ArrayData::U8(v) => ArrayData::U8(fortran_to_c(v, shape)),
        ArrayData::I8(v) => ArrayData::I8(fortran_to_c(v, shape)),
        ArrayData::U16(v) => ArrayData::U16(fortran_to_c(v, shape)),
        ArrayData::I16(v) => ArrayData::I16(fortran_to_c(v, shape)),
        ArrayData::U32(v) => ArrayData::U32(fortran_to_c(v, shape)),
        ArrayData::I32(v) => ArrayData::I32(fortran_to_c(v, shape)),
        ArrayData::U64(v) => ArrayData::U64(fortran_to_c(v, shape)),
        ArrayData::I64(v) => ArrayData::I64(fortran_to_c(v, shape)),
        ArrayData::Bool(v) => ArrayData::Bool(fortran_to_c(v, shape)),
        ArrayData::F16(v) => ArrayData::F16(fortran_to_c(v, shape)),
        ArrayData::F32(v) => ArrayData::F32(fortran_to_c(v, shape)),
        ArrayData::F64(v) => ArrayData::F64(fortran_to_c(v, shape)),
        // object arrays are already C order (see parse_object_array)
        ArrayData::Bytes(v) => ArrayData::Bytes(v),
    }
}

/// The globals a pickled numpy object array of `bytes` needs (numpy 1 and 2,
/// protocols 2 to 5). Nothing else is accepted.
pub const OBJECT_ARRAY_GLOBALS: &[(&str, &str)] = &[
    ("numpy.core.multiarray", "_reconstruct"),
    ("numpy._core.multiarray", "_reconstruct"),
    ("numpy", "ndarray"),
    ("numpy", "dtype"),
    ("_codecs", "encode"),
    // `bytes()` for empty elements in protocol 2 files
    ("__builtin__", "bytes"),
    ("builtins", "bytes"),
];

fn obj_err(msg: impl Into<String>) -> IoError {
    IoError::BadObjectArray(msg.into())
}

/// A `bytes` value as pickled by Python 3: raw bytes (protocol >= 3),
/// `_codecs.encode(str, 'latin1')` (protocol 2) or `bytes()` (empty, protocol 2).
fn pickled_bytes(v: &Value) -> Result<Vec<u8>, IoError> {
    match v {
        Value::Bytes(b) => Ok(b.clone()),
        Value::Reduce { func, args } if func.is_global("_codecs", "encode") => {
            let a = args.as_seq().unwrap_or(&[]);
            let (Some(s), enc) = (a.first().and_then(Value::as_str), a.get(1).and_then(Value::as_str)) else {
                return Err(obj_err(format!("unexpected _codecs.encode arguments {args}")));
            };
            match enc {
                Some("latin1") | Some("latin-1") | Some("iso-8859-1") => {}
                other => {
                    return Err(obj_err(format!(
                        "_codecs.encode with encoding {other:?}, expected 'latin1'"
                    )))
                }
            }
            s.chars()
                .map(|c| u8::try_from(c as u32).map_err(|_| obj_err("latin1 string holds a character above U+00FF")))
                .collect()
        }
        Value::Reduce { func, args }
            if (func.is_global("__builtin__", "bytes") || func.is_global("builtins", "bytes"))
                && args.as_seq().is_some_and(|a| a.is_empty()) =>
        {
            Ok(Vec::new())
        }
        other => Err(obj_err(format!(
            "element is a {} ({other}), only bytes are supported",
            other.kind()
        ))),
    }
}

/// Parse the pickle body of an object array and return its `bytes` elements in C order.
fn parse_object_array(body: &[u8], header_shape: &[usize]) -> Result<Vec<Vec<u8>>, IoError> {
    let v = pickle::parse(body, OBJECT_ARRAY_GLOBALS)?;
    // Build{ obj: Reduce{_reconstruct, (ndarray, (0,), b'b')}, state: (1, shape, dtype, fortran, list) }
    let Value::Build { obj, state } = &v else {
        return Err(obj_err(format!("expected a pickled ndarray, found {}", v.kind())));
    };
    match &**obj {
        Value::Reduce { func, args }
            if func.is_global("numpy.core.multiarray", "_reconstruct")
                || func.is_global("numpy._core.multiarray", "_reconstruct") =>
        {
            let ok = args
                .as_seq()
                .and_then(|a| a.first())
                .is_some_and(|c| c.is_global("numpy", "ndarray"));
            if !ok {
                return Err(obj_err(format!(
                    "_reconstruct of something other than numpy.ndarray: {args}"
                )));
            }
        }
        other => return Err(obj_err(format!("expected numpy _reconstruct, found {other}"))),
    }
    let st = state.as_seq().ok_or_else(|| obj_err("ndarray state is not a tuple"))?;
    // version 1: (1, shape, dtype, fortran, data); version 0: (shape, dtype, fortran, data)
    let st = match st.len() {
        5 => &st[1..],
        4 => st,
        n => return Err(obj_err(format!("ndarray state has {n} fields"))),
    };
    let shape: Vec<usize> = st[0]
        .as_seq()
        .ok_or_else(|| obj_err("ndarray shape is not a tuple"))?
        .iter()
        .map(|d| d.as_int().and_then(|d| usize::try_from(d).ok()))
        .collect::<Option<_>>()
        .ok_or_else(|| obj_err("ndarray shape holds a non-integer"))?;
    if shape != header_shape {
        return Err(obj_err(format!(
            "pickled shape {shape:?} differs from the NPY header shape {header_shape:?}"
        )));
    }
    // dtype: Build{ Reduce{numpy.dtype, ('O8', False, True)}, state }
    let dt = match &st[1] {
        Value::Build { obj, .. } => &**obj,
        other => other,
    };
    let dt_ok = match dt {
        Value::Reduce { func, args } if func.is_global("numpy", "dtype") => args
            .as_seq()
            .and_then(|a| a.first())
            .and_then(Value::as_str)
            .is_some_and(|s| s.starts_with('O')),
        _ => false,
    };
    if !dt_ok {
        return Err(obj_err(format!("pickled dtype is not object: {dt}")));
    }
    // numpy lists object elements in C order whatever the fortran flag says
    // (its pickle support iterates the array in C order both ways).
    st[2].as_bool().ok_or_else(|| obj_err("fortran flag is not a bool"))?;
    let items = st[3]
        .as_seq()
        .ok_or_else(|| obj_err(format!("object array data is a {}, expected a list", st[3].kind())))?;
    let n = checked_numel(&shape)?;
    if items.len() != n {
        return Err(obj_err(format!(
            "object array holds {} elements, shape {shape:?} needs {n}",
            items.len()
        )));
    }
    let out = items
        .iter()
        .enumerate()
        .map(|(i, x)| pickled_bytes(x).map_err(|e| obj_err(format!("element {i}: {e}"))))
        .collect::<Result<Vec<_>, _>>()?;
    Ok(out)
}

/// Read an NPY file.
pub fn read_npy(path: impl AsRef<Path>) -> Result<Array, IoError> {
    let path = path.as_ref();
    let bytes = std::fs::read(path).map_err(|e| IoError::io(path, e))?;
    parse_npy(&bytes).map_err(|e| e.in_file(path))
}

// ---------------------------------------------------------------- writing

fn header_bytes(descr: &str, shape: &[usize]) -> Vec<u8> {
    let shape_s = match shape.len() {
        1 => format!("({},)", shape[0]),
        _ => format!(
            "({})",
            shape.iter().map(|d| d.to_string()).collect::<Vec<_>>().join(", ")
        ),
    };
    let dict = format!("{{'descr': '{descr}', 'fortran_order': False, 'shape': {shape_s}, }}");
    // total = magic(6) + version(2) + len(2 or 4) + dict + padding + '\n', multiple of 64
    let (ver, lenbytes) = if dict.len() + 1 + 10 < 65536 {
        (1u8, 2)
    } else {
        (2u8, 4)
    };
    let pre = 6 + 2 + lenbytes;
    let total = (pre + dict.len() + 1).div_ceil(64) * 64;
    let hlen = total - pre;
    let mut out = Vec::with_capacity(total);
    out.extend_from_slice(b"\x93NUMPY");
    out.push(ver);
    out.push(0);
    if ver == 1 {
        out.extend_from_slice(&(hlen as u16).to_le_bytes());
    } else {
        out.extend_from_slice(&(hlen as u32).to_le_bytes());
    }
    out.extend_from_slice(dict.as_bytes());
    out.resize(total - 1, b' ');
    out.push(b'\n');
    out
}

/// Pickle an object array of bytes the way numpy can load it (protocol 3,
/// `numpy.core.multiarray._reconstruct`, which numpy 1 and 2 both resolve).
fn pickle_object_array(shape: &[usize], items: &[Vec<u8>]) -> Vec<u8> {
    fn int(o: &mut Vec<u8>, v: usize) {
        if v < 256 {
            o.push(b'K');
            o.push(v as u8);
        } else if v < 65536 {
            o.push(b'M');
            o.extend_from_slice(&(v as u16).to_le_bytes());
        } else if v <= i32::MAX as usize {
            o.push(b'J');
            o.extend_from_slice(&(v as i32).to_le_bytes());
        } else {
            o.push(0x8a);
            o.push(8);
            o.extend_from_slice(&(v as u64).to_le_bytes());
        }
    }
    fn bytes(o: &mut Vec<u8>, b: &[u8]) {
        if b.len() < 256 {
            o.push(b'C');
            o.push(b.len() as u8);
        } else if b.len() <= u32::MAX as usize {
            o.push(b'B');
            o.extend_from_slice(&(b.len() as u32).to_le_bytes());
        } else {
            o.push(0x8e);
            o.extend_from_slice(&(b.len() as u64).to_le_bytes());
        }
        o.extend_from_slice(b);
    }
    fn ustr(o: &mut Vec<u8>, s: &str) {
        o.push(b'X');
        o.extend_from_slice(&(s.len() as u32).to_le_bytes());
        o.extend_from_slice(s.as_bytes());
    }
    let mut o = vec![0x80, 3];
    o.extend_from_slice(b"cnumpy.core.multiarray\n_reconstruct\n");
    o.extend_from_slice(b"cnumpy\nndarray\n");
    int(&mut o, 0);
    o.push(0x85); // TUPLE1 (0,)
    bytes(&mut o, b"b");
    o.push(0x87); // TUPLE3
    o.push(b'R');
    // state
    o.push(b'(');
    int(&mut o, 1);
    o.push(b'(');
    for &d in shape {
        int(&mut o, d);
    }
    o.push(b't');
    o.extend_from_slice(b"cnumpy\ndtype\n");
    ustr(&mut o, "O8");
    o.push(0x89);
    o.push(0x88);
    o.push(0x87);
    o.push(b'R');
    o.push(b'(');
    int(&mut o, 3);
    ustr(&mut o, "|");
    o.extend_from_slice(b"NNN");
    o.push(b'J');
    o.extend_from_slice(&(-1i32).to_le_bytes());
    o.push(b'J');
    o.extend_from_slice(&(-1i32).to_le_bytes());
    int(&mut o, 63);
    o.push(b't');
    o.push(b'b'); // dtype BUILD
    o.push(0x89); // fortran False
    o.push(b']');
    if !items.is_empty() {
        o.push(b'(');
        for it in items {
            bytes(&mut o, it);
        }
        o.push(b'e');
    }
    o.push(b't');
    o.push(b'b');
    o.push(b'.');
    o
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
