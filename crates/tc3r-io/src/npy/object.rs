//! Object arrays (`|O`) of `bytes`: read through the restricted unpickler, allowing only what
//! numpy needs to rebuild such an array, and written as numpy pickles them.

use super::*;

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

pub(super) fn obj_err(msg: impl Into<String>) -> IoError {
    IoError::BadObjectArray(msg.into())
}

/// A `bytes` value as pickled by Python 3: raw bytes (protocol >= 3),
/// `_codecs.encode(str, 'latin1')` (protocol 2) or `bytes()` (empty, protocol 2).
pub(super) fn pickled_bytes(v: &Value) -> Result<Vec<u8>, IoError> {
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
pub(super) fn parse_object_array(body: &[u8], header_shape: &[usize]) -> Result<Vec<Vec<u8>>, IoError> {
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

/// Pickle an object array of bytes the way numpy can load it (protocol 3,
/// `numpy.core.multiarray._reconstruct`, which numpy 1 and 2 both resolve).
pub(super) fn pickle_object_array(shape: &[usize], items: &[Vec<u8>]) -> Vec<u8> {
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
