//! Binding windows: how ops whose operands exceed the storage-buffer binding limit split
//! their dispatches.
//!
//! A tensor may be as large as the device's largest buffer, but one kernel binding spans at
//! most [`GpuBackend::binding_window`] bytes from an offset aligned to
//! `min_storage_buffer_offset_alignment`. An op whose operands all fit binds them whole, with
//! the dispatch it always had. Otherwise it loops its kernel over pieces, binding each
//! operand's window of the piece:
//! - row-wise ops (linear, the norms, modulate, gated residual, elementwise, RoPE, upsampling)
//!   over row ranges ([`row_chunks`]) whose starts are aligned in every operand;
//! - attention over query ranges and, when the keys do not fit, key ranges whose partial
//!   results are merged through their row maxima and sums ([`attention_scratch_elems`]);
//! - conv2d over image groups, or per image over output-channel slabs and input-channel slabs
//!   accumulated into the output; the channel reductions over image groups, or per image over
//!   channel slabs ([`channel_rms_norm_scratch_elems`]);
//! - the strided copies (permute, slice, concat, patchify, unpatchify) over boxes of the copy
//!   whose input and output footprints fit ([`copy_boxes`]), the window's misalignment passed
//!   as the kernel's element offset.
//!
//! The smallest piece (a row, an image's channel plane) must fit one window; weights and other
//! broadcast operands are bound whole and must fit too ([`crate::Error::TooLarge`] otherwise).

use super::{GpuBackend, GpuTensor};
use crate::{DType, Error, Result};

/// A byte range of a tensor's buffer for one kernel binding.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Win<'a> {
    pub t: &'a GpuTensor,
    /// Byte offset, a multiple of the window alignment; `u64::MAX` for the whole tensor.
    pub offset: u64,
    pub size: u64,
}

impl<'a> Win<'a> {
    /// The whole tensor.
    pub(crate) fn whole(t: &'a GpuTensor) -> Self {
        Self {
            t,
            offset: u64::MAX,
            size: 0,
        }
    }

    /// Rows `start..end` of `t` viewed as rows of `row_bytes` (`start * row_bytes` aligned).
    pub(crate) fn rows(t: &'a GpuTensor, start: usize, end: usize, row_bytes: u64) -> Self {
        Self::bytes(t, start as u64 * row_bytes, end as u64 * row_bytes)
    }

    /// Bytes `start..end` of `t` (`start` aligned); the size is rounded up to 16 bytes (vec4
    /// views) within the buffer.
    pub(crate) fn bytes(t: &'a GpuTensor, start: u64, end: u64) -> Self {
        let end = end.div_ceil(16) * 16;
        let end = end.min(t.buffer.size()).max(start + 4);
        Self {
            t,
            offset: start,
            size: end - start,
        }
    }

    /// The binding resource, checked against the window limit and alignment.
    pub(crate) fn binding(&self, op: &'static str, window: u64, align: u64) -> Result<wgpu::BindingResource<'a>> {
        let buf = self.t.raw();
        if self.offset == u64::MAX {
            if buf.size() <= window {
                return Ok(buf.as_entire_binding());
            }
            let len = self.t.byte_len().max(4).div_ceil(16) * 16;
            if len <= window {
                return Ok(wgpu::BindingResource::Buffer(wgpu::BufferBinding {
                    buffer: buf,
                    offset: 0,
                    size: wgpu::BufferSize::new(len.min(buf.size())),
                }));
            }
            return Err(Error::TooLarge {
                op,
                shape: self.t.shape.clone(),
                bytes: self.t.byte_len(),
                limit: window,
                what: "the storage-buffer binding limit, which an operand this op binds whole (a weight, a broadcast vector) must fit",
            });
        }
        if !self.offset.is_multiple_of(align) || self.size > window || self.offset + self.size > buf.size() {
            return Err(Error::Invalid {
                op,
                detail: format!(
                    "internal: window {}+{} of {:?} (buffer {} bytes) breaks alignment {align} or limit {window}",
                    self.offset,
                    self.size,
                    self.t.shape,
                    buf.size()
                ),
            });
        }
        Ok(wgpu::BindingResource::Buffer(wgpu::BufferBinding {
            buffer: buf,
            offset: self.offset,
            size: wgpu::BufferSize::new(self.size),
        }))
    }
}

fn gcd(a: u64, b: u64) -> u64 {
    if b == 0 {
        a
    } else {
        gcd(b, a % b)
    }
}

/// Rows per piece that keeps every operand's piece start aligned: the least common multiple
/// over the operands of `align / gcd(row_bytes, align)`.
pub(crate) fn row_granule(row_bytes: &[u64], align: u64) -> u64 {
    row_bytes.iter().fold(1u64, |g, &b| {
        let need = align / gcd(b.max(1), align);
        g / gcd(g, need) * need
    })
}

/// Whether `rows` rows of each of `row_bytes` fit one binding window.
pub(crate) fn rows_fit(window: u64, rows: usize, row_bytes: &[u64]) -> bool {
    row_bytes.iter().all(|&b| b * rows as u64 <= window)
}

/// Batch item `i`'s row offset `i * rows` must start windows aligned in every operand:
/// [`Error::Invalid`] naming the op otherwise (an odd layout no model shape has).
pub(crate) fn check_batch_aligned(
    op: &'static str,
    shape: &[usize],
    rows: usize,
    row_bytes: &[u64],
    align: u64,
) -> Result<()> {
    if row_bytes.iter().all(|&b| (b * rows as u64).is_multiple_of(align)) {
        return Ok(());
    }
    Err(Error::Invalid {
        op,
        detail: format!(
            "{shape:?} exceeds one binding window and its batch items do not start on the device's \
             {align}-byte binding offset alignment, so it cannot be split"
        ),
    })
}

/// Row ranges of a row-split dispatch over `rows` rows whose operands hold `row_bytes` per
/// row: `None` when every operand fits one binding (the unsplit dispatch), else balanced
/// pieces as large as the window allows, each starting on a [`row_granule`] boundary.
/// [`Error::TooLarge`] (naming `op` and `shape`) when not even one granule fits.
pub(crate) fn row_chunks(
    be: &GpuBackend,
    op: &'static str,
    shape: &[usize],
    rows: usize,
    row_bytes: &[u64],
) -> Result<Option<Vec<(usize, usize)>>> {
    let window = be.binding_window();
    if rows_fit(window, rows, row_bytes) {
        return Ok(None);
    }
    Ok(Some(chunks_within(
        op,
        shape,
        rows,
        row_bytes,
        window,
        be.window_align(),
    )?))
}

/// The pieces of [`row_chunks`] for a split dispatch.
pub(crate) fn chunks_within(
    op: &'static str,
    shape: &[usize],
    rows: usize,
    row_bytes: &[u64],
    window: u64,
    align: u64,
) -> Result<Vec<(usize, usize)>> {
    let g = row_granule(row_bytes, align);
    let widest = row_bytes.iter().copied().max().unwrap_or(1).max(1);
    let max_rows = (window / widest) / g * g;
    if max_rows == 0 {
        return Err(Error::TooLarge {
            op,
            shape: shape.to_vec(),
            bytes: g * widest,
            limit: window,
            what: "the storage-buffer binding limit, which the smallest piece this op splits an operand into must fit",
        });
    }
    let n = (rows as u64).div_ceil(max_rows);
    let per = ((rows as u64).div_ceil(n)).div_ceil(g) * g;
    let per = per.min(max_rows) as usize;
    let mut v = Vec::with_capacity(n as usize);
    let mut s = 0;
    while s < rows {
        let e = (s + per).min(rows);
        v.push((s, e));
        s = e;
    }
    Ok(v)
}

/// One box of a strided copy: the start and extent of each copy axis.
#[derive(Clone, Debug, PartialEq, Eq)]
pub(crate) struct CopyBox {
    pub start: Vec<usize>,
    pub ext: Vec<usize>,
}

/// Elements spanned by a box of extents `ext` under `stride` (from its first element).
fn span(ext: &[usize], stride: &[usize]) -> usize {
    if ext.contains(&0) {
        return 0;
    }
    1 + ext.iter().zip(stride).map(|(&e, &s)| (e - 1) * s).sum::<usize>()
}

/// Boxes covering the copy of `shape` (input and output strides in elements) whose input and
/// output footprints each span at most `max_elems` elements. Splits the axis with the largest
/// stride first, into pieces as large as fit.
pub(crate) fn copy_boxes(shape: &[usize], in_stride: &[usize], out_stride: &[usize], max_elems: usize) -> Vec<CopyBox> {
    let mut out = Vec::new();
    let mut todo = vec![CopyBox {
        start: vec![0; shape.len()],
        ext: shape.to_vec(),
    }];
    let fits = |ext: &[usize]| span(ext, in_stride) <= max_elems && span(ext, out_stride) <= max_elems;
    while let Some(b) = todo.pop() {
        if fits(&b.ext) {
            out.push(b);
            continue;
        }
        // the axis (of extent > 1) with the largest stride in either tensor
        let Some(a) = (0..shape.len())
            .filter(|&a| b.ext[a] > 1)
            .max_by_key(|&a| (in_stride[a].max(out_stride[a]), usize::MAX - a))
        else {
            // a single element always fits a window of at least one element
            out.push(b);
            continue;
        };
        let mut one = b.ext.clone();
        one[a] = 1;
        // the largest extent along `a` that fits (spans grow linearly in it)
        let mut k = 0;
        if fits(&one) {
            let (lo_in, lo_out) = (span(&one, in_stride), span(&one, out_stride));
            let room = |lo: usize, s: usize| (max_elems - lo).checked_div(s).map_or(usize::MAX, |k| k + 1);
            k = room(lo_in, in_stride[a]).min(room(lo_out, out_stride[a])).min(b.ext[a]);
        }
        let piece = k.max(1);
        let mut s = 0;
        let mut pieces = Vec::new();
        while s < b.ext[a] {
            let e = (s + piece).min(b.ext[a]);
            let mut nb = b.clone();
            nb.start[a] += s;
            nb.ext[a] = e - s;
            pieces.push(nb);
            s = e;
        }
        // keep the output order (the stack pops the last first)
        todo.extend(pieces.into_iter().rev());
    }
    out
}

/// Elements of the scratch tensor [`crate::Backend::attention`] allocates on the wgpu backend
/// for `q` [B, Nq, H, d], `k` [B, Nk, H, d], `v` [B, Nk, H, dv] under a binding window of
/// `window` bytes, `k` and `v` stored as `kv` (f32, or f16 activations): when one batch's keys
/// or values exceed a window the keys are split and
/// each query row keeps its running maximum and sum twice (two slots that alternate between
/// key pieces), `B * Nq * H * 4` f32, allocated after the output and freed before the op
/// returns; 0 otherwise. The memory planner counts it.
pub fn attention_scratch_elems(q: &[usize], k: &[usize], v: &[usize], kv: [DType; 2], window: u64) -> usize {
    let (&[b, nq, h, _], &[_, nk, _, d], &[_, _, _, dv]) = (q, k, v) else {
        return 0;
    };
    let kb = (nk * h * d * kv[0].size()) as u64;
    let vb = (nk * h * dv * kv[1].size()) as u64;
    if kb <= window && vb <= window {
        0
    } else {
        b * nq * h * 4
    }
}

/// Elements of the scratch tensor [`crate::Backend::channel_rms_norm`] allocates on the wgpu
/// backend for `x` [B, C, H, W] under a binding window of `window` bytes: when one image
/// exceeds a window its channels are reduced in slabs into a sum of squares per pixel,
/// `H * W` f32 (reused image after image), allocated after the output and freed before the op
/// returns; 0 otherwise. The memory planner counts it.
pub fn channel_rms_norm_scratch_elems(x: &[usize], window: u64) -> usize {
    let &[_, c, h, w] = x else {
        return 0;
    };
    if (c * h * w * 4) as u64 <= window {
        0
    } else {
        h * w
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn granules_align_every_operand() {
        assert_eq!(row_granule(&[1536 * 4], 256), 1);
        assert_eq!(row_granule(&[48 * 4], 256), 4);
        assert_eq!(row_granule(&[48 * 4, 12], 256), 64);
        assert_eq!(row_granule(&[4], 256), 64);
        let c = chunks_within("t", &[100, 48], 100, &[192], 1024, 256).unwrap();
        assert_eq!(c.first(), Some(&(0, 4)));
        assert!(c.iter().all(|&(s, e)| s % 4 == 0 && (e - s) * 192 <= 1024));
        assert_eq!(c.last().map(|x| x.1), Some(100));
        assert!(chunks_within("t", &[100, 48], 100, &[192], 512, 256).is_err());
    }

    #[test]
    fn copy_boxes_cover_once_within_the_limit() {
        // patchify-like: view [C, F, hp, 2, wp, 2] -> [F, hp, wp, C, 2, 2]
        let (c, f, hp, wp) = (3, 2, 4, 5);
        let view = [c, f, hp, 2, wp, 2];
        let vs = {
            let mut s = vec![1; 6];
            for i in (0..5).rev() {
                s[i] = s[i + 1] * view[i + 1];
            }
            s
        };
        let perm = [1, 2, 4, 0, 3, 5];
        let shape: Vec<usize> = perm.iter().map(|&p| view[p]).collect();
        let ins: Vec<usize> = perm.iter().map(|&p| vs[p]).collect();
        let mut outs = vec![1; 6];
        for i in (0..5).rev() {
            outs[i] = outs[i + 1] * shape[i + 1];
        }
        let n: usize = shape.iter().product();
        for max in [1, 7, 40, 100, n] {
            let boxes = copy_boxes(&shape, &ins, &outs, max);
            let mut seen = vec![0u8; n];
            for b in &boxes {
                assert!(span(&b.ext, &ins) <= max && span(&b.ext, &outs) <= max);
                let cnt: usize = b.ext.iter().product();
                for i in 0..cnt {
                    let mut r = i;
                    let mut o = 0;
                    for a in (0..6).rev() {
                        o += (b.start[a] + r % b.ext[a]) * outs[a];
                        r /= b.ext[a];
                    }
                    seen[o] += 1;
                }
            }
            assert!(seen.iter().all(|&s| s == 1), "max {max}");
        }
    }
}
