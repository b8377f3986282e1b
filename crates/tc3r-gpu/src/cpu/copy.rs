//! Permute, slice and concat.

use super::{need_act, need_f32, strides, CpuBackend, CpuTensor};
use crate::backend::{f16_slice_ok, DType, TensorLike};
use crate::error::{shape_err, Error, Result};

pub(super) fn permute(be: &CpuBackend, x: &CpuTensor, perm: &[usize]) -> Result<CpuTensor> {
    const OP: &str = "permute";
    need_f32(OP, x)?;
    let r = x.shape.len();
    let mut seen = vec![false; r];
    if perm.len() != r || r > 6 || perm.iter().any(|&p| p >= r || std::mem::replace(&mut seen[p], true)) {
        return shape_err(
            OP,
            format!(
                "perm {perm:?} is not a permutation of the {r} axes of {:?} (at most 6)",
                x.shape
            ),
        );
    }
    let shape: Vec<usize> = perm.iter().map(|&p| x.shape[p]).collect();
    let in_st = strides(&x.shape);
    let out_st = strides(&shape);
    let mut out = vec![0f32; x.numel()];
    for (i, o) in out.iter_mut().enumerate() {
        let mut src = 0;
        for ax in 0..r {
            src += (i / out_st[ax]) % shape[ax] * in_st[perm[ax]];
        }
        *o = x.data()[src];
    }
    Ok(be.make(&shape, out))
}

pub(super) fn slice(be: &CpuBackend, x: &CpuTensor, axis: usize, start: usize, end: usize) -> Result<CpuTensor> {
    const OP: &str = "slice";
    need_act(OP, x)?;
    if axis >= x.shape.len() || start > end || end > x.shape[axis] {
        return shape_err(OP, format!("{start}..{end} along axis {axis} of {:?}", x.shape));
    }
    if x.dtype == DType::F16 && !f16_slice_ok(&x.shape, axis, start, end) {
        return shape_err(
            OP,
            format!(
                "an f16 tensor {:?} is sliced in pairs: its last axis, and a range {start}..{end} on it, must be even",
                x.shape
            ),
        );
    }
    let outer: usize = x.shape[..axis].iter().product();
    let inner: usize = x.shape[axis + 1..].iter().product();
    let len = x.shape[axis];
    let mut out = Vec::with_capacity(outer * (end - start) * inner);
    for o in 0..outer {
        out.extend_from_slice(&x.data()[(o * len + start) * inner..(o * len + end) * inner]);
    }
    let mut shape = x.shape.clone();
    shape[axis] = end - start;
    let mut t = be.make(&shape, out);
    t.dtype = x.dtype;
    Ok(t)
}

pub(super) fn concat(be: &CpuBackend, parts: &[&CpuTensor], axis: usize) -> Result<CpuTensor> {
    const OP: &str = "concat";
    let Some(first) = parts.first() else {
        return shape_err(OP, "no tensors to concatenate");
    };
    let r = first.shape.len();
    let shapes: Vec<_> = parts.iter().map(|p| p.shape.clone()).collect();
    if axis >= r
        || parts
            .iter()
            .any(|p| p.shape.len() != r || (0..r).any(|a| a != axis && p.shape[a] != first.shape[a]))
    {
        return shape_err(OP, format!("shapes {shapes:?} do not agree outside axis {axis}"));
    }
    for p in parts {
        need_act(OP, p)?;
        if p.dtype != first.dtype {
            return Err(Error::DType {
                op: OP,
                dtype: p.dtype,
                detail: format!("parts of one concat share a dtype; the first is {:?}", first.dtype),
            });
        }
        if p.dtype == DType::F16 && !f16_slice_ok(&p.shape, axis, 0, p.shape[axis]) {
            return shape_err(OP, format!("f16 parts {shapes:?} are copied in pairs: their last axis, and their extents along axis {axis}, must be even"));
        }
    }
    let outer: usize = first.shape[..axis].iter().product();
    let inner: usize = first.shape[axis + 1..].iter().product();
    let mut out = Vec::new();
    for o in 0..outer {
        for p in parts {
            let len = p.shape[axis] * inner;
            out.extend_from_slice(&p.data()[o * len..(o + 1) * len]);
        }
    }
    let mut shape = first.shape.clone();
    shape[axis] = parts.iter().map(|p| p.shape[axis]).sum();
    let mut t = be.make(&shape, out);
    t.dtype = first.dtype;
    Ok(t)
}
