//! Raw NPY element bytes to typed data: byte order, and Fortran order to C order.

use super::*;

pub(super) fn chunks<const N: usize>(raw: &[u8], big: bool) -> impl Iterator<Item = [u8; N]> + '_ {
    raw.chunks_exact(N).map(move |c| {
        let mut a = [0u8; N];
        a.copy_from_slice(c);
        if big {
            a.reverse();
        }
        a
    })
}

pub(super) fn decode_elems(dtype: DType, big: bool, raw: &[u8]) -> Result<ArrayData, IoError> {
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
pub(super) fn fortran_to_c<T: Clone>(data: Vec<T>, shape: &[usize]) -> Vec<T> {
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

pub(super) fn for_each_variant_map(data: ArrayData, shape: &[usize]) -> ArrayData {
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
