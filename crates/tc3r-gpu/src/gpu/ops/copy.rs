//! `copy.wgsl`: the generic strided copy, and the layout ops that are one: permute, slice and
//! concat (patchify and unpatchify, `super::patch`, are permuted copies too).

use super::{check_u32, grid1d, shape_err, u, uniform, vec4x2, want_f32, Vec4x2, WG1D};
use crate::gpu::pipeline::Bind;
use crate::gpu::split::{self, Win};
use crate::gpu::{GpuBackend, GpuTensor};
use crate::{DType, Error, Result, TensorLike};
use tc3r_shaders::COPY;

const BINDS: &[Bind] = &[Bind::Ro, Bind::Rw, Bind::Uniform];
const MAX_AXES: usize = 8;

/// Row-major strides of `shape`.
pub(crate) fn contiguous_strides(shape: &[usize]) -> Vec<usize> {
    let mut s = vec![1; shape.len()];
    for i in (0..shape.len().saturating_sub(1)).rev() {
        s[i] = s[i + 1] * shape[i + 1];
    }
    s
}

uniform!(
    /// `Params` of `copy.wgsl`: up to 8 axes of shape and strides.
    CopyParams {
        numel: u32,
        ndim: u32,
        in_off: u32,
        out_off: u32,
        shape: Vec4x2,
        in_stride: Vec4x2,
        out_stride: Vec4x2,
    }
);

/// One strided copy of `copy.wgsl`: `shape` elements from `src` at `in_off` with `in_stride`
/// to `dst` at `out_off` with `out_stride`.
pub(crate) struct StridedCopy<'a> {
    pub shape: &'a [usize],
    pub in_stride: &'a [usize],
    pub in_off: usize,
    pub out_stride: &'a [usize],
    pub out_off: usize,
}

impl StridedCopy<'_> {
    fn record(&self, be: &GpuBackend, op: &'static str, src: &GpuTensor, dst: &GpuTensor) -> Result<()> {
        let numel: usize = self.shape.iter().product();
        if numel == 0 {
            return Ok(());
        }
        if self.shape.len() > MAX_AXES {
            return Err(Error::Invalid {
                op,
                detail: format!("{} axes exceed the copy kernel's {MAX_AXES}", self.shape.len()),
            });
        }
        let k = be.kernel(COPY, "strided_copy", BINDS, &[("WG", WG1D as f64)])?;
        let params = |shape: &[usize], in_off: usize, out_off: usize| CopyParams {
            numel: u(shape.iter().product()),
            ndim: u(self.shape.len()),
            in_off: u(in_off),
            out_off: u(out_off),
            shape: vec4x2(shape),
            in_stride: vec4x2(self.in_stride),
            out_stride: vec4x2(self.out_stride),
        };
        let window = be.binding_window();
        if src.byte_len() <= window && dst.byte_len() <= window {
            let whole = params(self.shape, self.in_off, self.out_off);
            return be.dispatch(op, &k, &[Some(src), Some(dst)], &whole, grid1d(numel, WG1D));
        }
        // Boxes whose input and output spans fit a window from an aligned offset before them.
        let align = be.window_align();
        let max_elems = ((window - align + 4) / 4) as usize;
        for b in split::copy_boxes(self.shape, self.in_stride, self.out_stride, max_elems) {
            let n: usize = b.ext.iter().product();
            if n == 0 {
                continue;
            }
            let at = |off: usize, stride: &[usize]| {
                let first = off + b.start.iter().zip(stride).map(|(i, s)| i * s).sum::<usize>();
                let last = first + b.ext.iter().zip(stride).map(|(&e, s)| (e - 1) * s).sum::<usize>();
                let base = (first as u64 * 4) / align * align;
                (base, first - (base / 4) as usize, (last as u64 + 1) * 4)
            };
            let (ib, ioff, iend) = at(self.in_off, self.in_stride);
            let (ob, ooff, oend) = at(self.out_off, self.out_stride);
            let bufs = [Some(Win::bytes(src, ib, iend)), Some(Win::bytes(dst, ob, oend))];
            be.dispatch_win(op, &k, &bufs, &params(&b.ext, ioff, ooff), grid1d(n, WG1D))?;
        }
        Ok(())
    }

    /// Copy `x` viewed with `in_shape` (same element count) permuted by `perm` into a new tensor
    /// of shape `out_shape`.
    pub(crate) fn permuted(
        be: &GpuBackend,
        op: &'static str,
        x: &GpuTensor,
        view: &[usize],
        in_stride: &[usize],
        perm: &[usize],
        out_shape: &[usize],
    ) -> Result<GpuTensor> {
        let shape: Vec<usize> = perm.iter().map(|&p| view[p]).collect();
        let strides: Vec<usize> = perm.iter().map(|&p| in_stride[p]).collect();
        let out = be.alloc(op, out_shape, DType::F32)?;
        let out_stride = contiguous_strides(&shape);
        StridedCopy {
            shape: &shape,
            in_stride: &strides,
            in_off: 0,
            out_stride: &out_stride,
            out_off: 0,
        }
        .record(be, op, x, &out)?;
        Ok(out)
    }
}

pub(crate) fn permute(be: &GpuBackend, x: &GpuTensor, perm: &[usize]) -> Result<GpuTensor> {
    const OP: &str = "permute";
    want_f32(OP, "x", x)?;
    let n = x.shape.len();
    let mut seen = vec![false; n];
    let ok = perm.len() == n && n <= 6 && perm.iter().all(|&p| p < n && !std::mem::replace(&mut seen[p], true));
    if !ok {
        return shape_err(
            OP,
            format!(
                "perm {perm:?} is not a permutation of the {n} axes of x {:?} (at most 6)",
                x.shape
            ),
        );
    }
    let out_shape: Vec<usize> = perm.iter().map(|&p| x.shape[p]).collect();
    StridedCopy::permuted(be, OP, x, &x.shape, &contiguous_strides(&x.shape), perm, &out_shape)
}

pub(crate) fn slice(be: &GpuBackend, x: &GpuTensor, axis: usize, start: usize, end: usize) -> Result<GpuTensor> {
    const OP: &str = "slice";
    if axis >= x.shape.len() || start > end || end > x.shape[axis] {
        return shape_err(
            OP,
            format!("range {start}..{end} on axis {axis} does not fit x {:?}", x.shape),
        );
    }
    if x.dtype == DType::F16 {
        return slice_f16(be, x, axis, start, end);
    }
    want_f32(OP, "x", x)?;
    let mut shape = x.shape.clone();
    shape[axis] = end - start;
    let in_stride = contiguous_strides(&x.shape);
    let out = be.alloc(OP, &shape, DType::F32)?;
    let out_stride = contiguous_strides(&shape);
    StridedCopy {
        shape: &shape,
        in_stride: &in_stride,
        in_off: start * in_stride[axis],
        out_stride: &out_stride,
        out_off: 0,
    }
    .record(be, OP, x, &out)?;
    Ok(out)
}

/// An f16 activation sliced as words: viewed as 32-bit elements (pairs along the last
/// axis), which needs an even last axis and, when slicing along it, an even start and end.
fn slice_f16(be: &GpuBackend, x: &GpuTensor, axis: usize, start: usize, end: usize) -> Result<GpuTensor> {
    const OP: &str = "slice";
    check_u32(OP, x)?;
    let last = x.shape.len() - 1;
    if !crate::backend::f16_slice_ok(&x.shape, axis, start, end) {
        return shape_err(
            OP,
            format!(
                "an f16 tensor {:?} is sliced in pairs: its last axis, and a range {start}..{end} on it, must be even",
                x.shape
            ),
        );
    }
    let (ws, we) = if axis == last {
        (start / 2, end / 2)
    } else {
        (start, end)
    };
    let out = slice(be, &word_view(x), axis, ws, we)?;
    let mut shape = x.shape.clone();
    shape[axis] = end - start;
    Ok(GpuTensor {
        buffer: out.buffer,
        shape,
        dtype: DType::F16,
        conv3x3_blocked: false,
    })
}

/// f16 activations concatenated as words (see [`slice_f16`]): every part f16, with
/// an even last axis and, when concatenating along it, even extents.
fn concat_f16(be: &GpuBackend, parts: &[&GpuTensor], axis: usize) -> Result<GpuTensor> {
    const OP: &str = "concat";
    let shapes: Vec<&[usize]> = parts.iter().map(|p| p.shape()).collect();
    let mut views = Vec::with_capacity(parts.len());
    for p in parts {
        check_u32(OP, p)?;
        if p.dtype != DType::F16 {
            return Err(Error::DType {
                op: OP,
                dtype: p.dtype,
                detail: "parts of one concat share a dtype; the first is F16".into(),
            });
        }
        if axis >= p.shape.len() || !crate::backend::f16_slice_ok(&p.shape, axis, 0, p.shape[axis]) {
            return shape_err(
                OP,
                format!("f16 parts {shapes:?} are copied in pairs: their last axis, and their extents along axis {axis}, must be even"),
            );
        }
        views.push(word_view(p));
    }
    let refs: Vec<&GpuTensor> = views.iter().collect();
    let out = concat(be, &refs, axis)?;
    let mut shape = out.shape.clone();
    let last = shape.len() - 1;
    shape[last] *= 2;
    Ok(GpuTensor {
        buffer: out.buffer,
        shape,
        dtype: DType::F16,
        conv3x3_blocked: false,
    })
}

/// An f16 tensor (even last axis) viewed as 32-bit elements: pairs along the last axis.
fn word_view(x: &GpuTensor) -> GpuTensor {
    let mut words = x.shape.clone();
    if let Some(l) = words.last_mut() {
        *l /= 2;
    }
    GpuTensor {
        buffer: x.buffer.clone(),
        shape: words,
        dtype: DType::F32,
        conv3x3_blocked: false,
    }
}

pub(crate) fn concat(be: &GpuBackend, parts: &[&GpuTensor], axis: usize) -> Result<GpuTensor> {
    const OP: &str = "concat";
    let Some(first) = parts.first() else {
        return shape_err(OP, "no parts given".into());
    };
    let shapes: Vec<&[usize]> = parts.iter().map(|p| p.shape()).collect();
    if axis >= first.shape.len() {
        return shape_err(OP, format!("axis {axis} out of range for parts {shapes:?}"));
    }
    if first.dtype == DType::F16 {
        return concat_f16(be, parts, axis);
    }
    for p in parts {
        want_f32(OP, "part", p)?;
        let agree = p.shape.len() == first.shape.len()
            && p.shape
                .iter()
                .zip(&first.shape)
                .enumerate()
                .all(|(i, (a, b))| i == axis || a == b);
        if !agree {
            return shape_err(OP, format!("parts {shapes:?} disagree off axis {axis}"));
        }
    }
    let mut shape = first.shape.clone();
    shape[axis] = parts.iter().map(|p| p.shape[axis]).sum();
    let out = be.alloc(OP, &shape, DType::F32)?;
    let out_stride = contiguous_strides(&shape);
    let mut at = 0;
    for p in parts {
        let in_stride = contiguous_strides(&p.shape);
        StridedCopy {
            shape: &p.shape,
            in_stride: &in_stride,
            in_off: 0,
            out_stride: &out_stride,
            out_off: at * out_stride[axis],
        }
        .record(be, OP, p, &out)?;
        at += p.shape[axis];
    }
    Ok(out)
}
