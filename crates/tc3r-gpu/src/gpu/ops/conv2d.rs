//! `conv2d.wgsl`: 2D convolution (implicit GEMM, any kernel / stride / zero padding), and the
//! blocked layout a 3x3 stride-1 weight is uploaded in. The entry point is
//! `conv2d_subgroup.wgsl` on devices with one fixed subgroup size of at least 8, else
//! `conv2d_entry.wgsl`. The GPU kernel family runs `conv2d_tiled.wgsl` instead: the same
//! implicit GEMM through workgroup-memory tiles.

use super::{check_u32, dtype_code, shape_err, tile_workgroup, u, uniform, want_f32};
use crate::gpu::pipeline::Bind;
use crate::gpu::split::{self, Win};
use crate::gpu::tensor::{conv2d_weight_numel, CONV_BLOCK};
use crate::gpu::{GpuBackend, GpuTensor, KernelFamily, Precision};
use crate::{DType, Error, Result};
use tc3r_shaders::{tiles, CONV2D, CONV2D_SUBGROUP, CONV2D_TILED};

/// x, weight, bias, out, uniform, x again (vec4 view), the blocked weight for ROW3 and S2.
const BINDS: &[Bind] = &[
    Bind::Ro,
    Bind::Ro,
    Bind::Ro,
    Bind::Rw,
    Bind::Uniform,
    Bind::Ro,
    Bind::Ro,
];
/// Output channels x pixels per invocation (the register tile, `TM` x `TN`).
const TM: usize = tiles::tile::TM as usize;
const TN: usize = tiles::tile::TN as usize;
/// Output channels and pixels per workgroup of the GPU family (`CT_BM` x `CT_BN` of
/// `conv2d_tiled.wgsl`, square).
const CT_TILE: usize = tiles::conv2d_tiled::CT_BM as usize;
const _: () = assert!(tiles::conv2d_tiled::CT_BM == tiles::conv2d_tiled::CT_BN);

uniform!(
    /// `Params` of `shaders/conv2d.wgsl`: `batch` images of `c` input channels (of `cw` in the
    /// weight, from `c0`) to `o` output channels (from `o0`).
    Conv2dParams {
        batch: u32,
        c: u32,
        h: u32,
        w: u32,
        o: u32,
        ho: u32,
        wo: u32,
        kh: u32,
        kw: u32,
        stride: u32,
        pad_top: u32,
        pad_left: u32,
        cw: u32,
        c0: u32,
        o0: u32,
        _p0: u32,
    }
);

impl Conv2dParams {
    /// Matrix-product FLOPs of one dispatch ([`crate::gpu::Work`]): 2 per multiply-add of
    /// every output over its `c` input channels and the kernel window.
    pub(crate) fn flops(&self) -> u64 {
        [self.batch, self.o, self.ho, self.wo, self.c, self.kh, self.kw]
            .iter()
            .fold(2u64, |acc, &v| acc.saturating_mul(v as u64))
    }
}

pub(crate) fn conv2d(
    be: &GpuBackend,
    x: &GpuTensor,
    w: &GpuTensor,
    b: Option<&GpuTensor>,
    stride: usize,
    pad: [usize; 4],
) -> Result<GpuTensor> {
    const OP: &str = "conv2d";
    want_f32(OP, "x", x)?;
    check_u32(OP, w)?;
    let (&[bn, c, h, wd], &[o, cw, kh, kw]) = (&x.shape[..], &w.shape[..]) else {
        return shape_err(
            OP,
            format!(
                "x {:?} must be [B, C, H, W] and weight {:?} [O, C, kh, kw]",
                x.shape, w.shape
            ),
        );
    };
    if c != cw {
        return shape_err(
            OP,
            format!("x {:?} has {c} channels but weight {:?} expects {cw}", x.shape, w.shape),
        );
    }
    if stride == 0 {
        return Err(Error::Invalid {
            op: OP,
            detail: "stride must be at least 1".into(),
        });
    }
    let [pt, pb, pl, pr] = pad;
    let (hp, wp) = (h + pt + pb, wd + pl + pr);
    if kh == 0 || kw == 0 || hp < kh || wp < kw {
        return shape_err(
            OP,
            format!(
                "kernel {kh}x{kw} of weight {:?} does not fit x {:?} padded by {pad:?}",
                w.shape, x.shape
            ),
        );
    }
    if let Some(b) = b {
        want_f32(OP, "bias", b)?;
        if b.shape != [o] {
            return shape_err(OP, format!("bias {:?} must be [{o}] for weight {:?}", b.shape, w.shape));
        }
    }
    // 3x3 stride 1: tiles of 8 consecutive pixels of one output row (shared input loads).
    let row3 = kh == 3 && kw == 3 && stride == 1;
    // 3x3 stride 2 with the weight blocked at upload: the same row tiles at stride 2.
    let s2 = kh == 3 && kw == 3 && stride == 2 && w.conv3x3_blocked;
    // The kernel reads the blocked layout (`wp`): given blocked, or blocked per call (ROW3).
    let blocked = row3 || s2;
    if w.conv3x3_blocked && !blocked {
        return Err(Error::Invalid {
            op: OP,
            detail: format!(
                "weight {:?} was uploaded blocked for a 3x3 kernel at stride 1 or 2, not stride {stride}",
                w.shape
            ),
        });
    }
    let ho = (hp - kh) / stride + 1;
    let wo = (wp - kw) / stride + 1;
    let out = be.alloc(OP, &[bn, o, ho, wo], DType::F32)?;
    // Aligned vec4 input loads: rows of whole vec4s, output column 0 reads input column -1.
    // S2: output column 0 reads input column 0.
    let x4 = wd.is_multiple_of(4) && ((row3 && pl == 1) || (s2 && pl == 0));
    // 1x1 on whole vec4 pairs: 8 pixels of one image per tile, read as two aligned vec4s.
    let pix8 = kh == 1 && kw == 1 && stride == 1 && pad == [0; 4] && (ho * wo).is_multiple_of(8);
    // Both families' constants; the bias is set per piece.
    let consts = [
        ("W_DTYPE", dtype_code(w.dtype)),
        ("ROW3", row3 as u32 as f64),
        ("S2", s2 as u32 as f64),
        // The blocked weight keeps its dtype; one blocked per call is f32.
        (
            "WP_DTYPE",
            dtype_code(if w.conv3x3_blocked { w.dtype } else { DType::F32 }),
        ),
    ];
    // A piece of `bn` images, input channels c0 .. c0 + cs, output channels o0 .. o0 + os.
    let uni = |bn: usize, cs: usize, c0: usize, os: usize, o0: usize| Conv2dParams {
        batch: u(bn),
        c: u(cs),
        h: u(h),
        w: u(wd),
        o: u(os),
        ho: u(ho),
        wo: u(wo),
        kh: u(kh),
        kw: u(kw),
        stride: u(stride),
        pad_top: u(pt),
        pad_left: u(pl),
        cw: u(c),
        c0: u(c0),
        o0: u(o0),
        _p0: 0,
    };
    let params = uni(bn, c, 0, o, 0);
    // The kernel and grid of a piece of `bn` images and output channels o0 .. o0 + os,
    // with the bias or not, storing or accumulating (ACC).
    let piece = |bn: usize, o0: usize, os: usize, bias: bool, acc: bool| -> Result<_> {
        let mut cv = consts.to_vec();
        cv.push(("HAS_BIAS", bias as u32 as f64));
        if acc {
            cv.push(("ACC", 1.0));
        }
        if be.kernel_family() == KernelFamily::Gpu {
            // 16 x 16 invocations of 4 x 4 outputs through workgroup-memory tiles.
            let shader = if be.precision() == Precision::F16 {
                CONV2D_TILED.f16()
            } else {
                CONV2D_TILED
            };
            let kernel = be.kernel(shader, "conv2d_tiled", BINDS, &cv)?;
            let groups = [(bn * ho * wo).div_ceil(CT_TILE) as u32, os.div_ceil(CT_TILE) as u32, 1];
            return Ok((kernel, groups));
        }
        // 8 x 8 invocations of 8 channels x 8 pixels; see tile_workgroup.
        let (wg_x, wg_y, subgroup) = tile_workgroup(be, os);
        cv.extend([("WG_X", wg_x as f64), ("WG_Y", wg_y as f64), ("X4", x4 as u32 as f64)]);
        if pix8 {
            cv.push(("PIX8", 1.0));
        }
        let shader = if subgroup { CONV2D_SUBGROUP } else { CONV2D };
        let kernel = be.kernel(shader, "conv2d", BINDS, &cv)?;
        let tiles = if blocked {
            bn * ho * wo.div_ceil(TN)
        } else {
            (bn * ho * wo).div_ceil(TN)
        };
        // ROW3 and S2 tiles start on weight blocks of 8: the slab's offset in its first block.
        let rows = if blocked { os + o0 % TM } else { os };
        Ok((
            kernel,
            [tiles.div_ceil(wg_x) as u32, rows.div_ceil(wg_y * TM) as u32, 1],
        ))
    };
    let (kernel, groups) = piece(bn, 0, o, b.is_some(), false)?;
    let window = be.binding_window();
    if x.byte_len() > window || out.byte_len() > window {
        // A weight uploaded as given is blocked once for all pieces (see pack_w3).
        let packed = if row3 && !w.conv3x3_blocked {
            let n = o.div_ceil(TM) * TM * c * 9;
            let packed = be.alloc(OP, &[n], DType::F32)?;
            let pack = be.kernel(CONV2D, "pack_w3", BINDS, &[("W_DTYPE", dtype_code(w.dtype))])?;
            let pack_groups = [1, c as u32, o.div_ceil(TM) as u32];
            be.dispatch(OP, &pack, &[None, Some(w), None, Some(&packed)], &params, pack_groups)?;
            Some(packed)
        } else {
            None
        };
        let wp = if blocked {
            Some(packed.as_ref().unwrap_or(w))
        } else {
            None
        };
        let wg = if blocked { None } else { Some(w) };
        let align = be.window_align();
        let (img_x, img_o) = ((c * h * wd * 4) as u64, (o * ho * wo * 4) as u64);
        if img_x <= window && img_o <= window {
            // Groups of whole images.
            let (kernel, _) = piece(1, 0, o, b.is_some(), false)?;
            for (s, e) in split::chunks_within(OP, &x.shape, bn, &[img_x, img_o], window, align)? {
                let (_, groups) = piece(e - s, 0, o, b.is_some(), false)?;
                let xw = Win::rows(x, s, e, img_x);
                let bufs = [
                    Some(xw),
                    wg.map(Win::whole),
                    b.map(Win::whole),
                    Some(Win::rows(&out, s, e, img_o)),
                    Some(xw),
                    wp.map(Win::whole),
                ];
                let params = uni(e - s, c, 0, o, 0);
                be.dispatch_flops(OP, &kernel, &bufs, &params, groups, params.flops())?;
            }
            return Ok(out);
        }
        // Per image: output-channel slabs, each accumulated over input-channel slabs.
        let (plane_x, plane_o) = ((h * wd * 4) as u64, (ho * wo * 4) as u64);
        let cs = split::chunks_within(OP, &x.shape, c, &[plane_x], window, align)?;
        let os = split::chunks_within(OP, &out.shape, o, &[plane_o], window, align)?;
        if bn > 1 {
            split::check_batch_aligned(OP, &x.shape, c, &[plane_x], align)?;
            split::check_batch_aligned(OP, &out.shape, o, &[plane_o], align)?;
        }
        for bi in 0..bn {
            for &(o0, o1) in &os {
                for (j, &(c0, c1)) in cs.iter().enumerate() {
                    let last = j + 1 == cs.len();
                    let (kernel, groups) = piece(1, o0, o1 - o0, b.is_some() && last, j > 0)?;
                    let xw = Win::rows(x, bi * c + c0, bi * c + c1, plane_x);
                    let bufs = [
                        Some(xw),
                        wg.map(Win::whole),
                        b.map(Win::whole),
                        Some(Win::rows(&out, bi * o + o0, bi * o + o1, plane_o)),
                        Some(xw),
                        wp.map(Win::whole),
                    ];
                    let params = uni(1, c1 - c0, c0, o1 - o0, o0);
                    be.dispatch_flops(OP, &kernel, &bufs, &params, groups, params.flops())?;
                }
            }
        }
        return Ok(out);
    }
    if blocked && w.conv3x3_blocked {
        // Blocked once at upload (`Backend::upload_conv2d_weight`): nothing to prepare.
        let bufs = [Some(x), None, b, Some(&out), Some(x), Some(w)].map(|t| t.map(Win::whole));
        be.dispatch_flops(OP, &kernel, &bufs, &params, groups, params.flops())?;
    } else if row3 {
        // A weight uploaded as given: one pass blocks it into a temporary of f32 (see
        // pack_w3), alive from after `out` to the end of the call.
        let n = o.div_ceil(TM) * TM * c * 9;
        let packed = be.alloc(OP, &[n], DType::F32)?;
        let pack = be.kernel(CONV2D, "pack_w3", BINDS, &[("W_DTYPE", dtype_code(w.dtype))])?;
        let pack_groups = [1, c as u32, o.div_ceil(TM) as u32];
        be.dispatch(OP, &pack, &[None, Some(w), None, Some(&packed)], &params, pack_groups)?;
        let bufs = [Some(x), None, b, Some(&out), Some(x), Some(&packed)].map(|t| t.map(Win::whole));
        be.dispatch_flops(OP, &kernel, &bufs, &params, groups, params.flops())?;
    } else {
        // x again as the vec4 view (PIX8 reads it; the other kernels leave it unread).
        let bufs = [Some(x), Some(w), b, Some(&out), Some(x)].map(|t| t.map(Win::whole));
        be.dispatch_flops(OP, &kernel, &bufs, &params, groups, params.flops())?;
    }
    Ok(out)
}

/// Where element `[oi, ci, k]` (tap `k` of 9) of a 3x3 weight with `c` input channels lies in
/// the blocked layout of [`crate::gpu::conv2d_weight_numel`]: `((ob * C + c) * 9 + k) * 8 + r`
/// for output channel `oi = 8 ob + r`.
fn blocked_index(oi: usize, ci: usize, k: usize, c: usize) -> usize {
    let (ob, r) = (oi / CONV_BLOCK, oi % CONV_BLOCK);
    ((ob * c + ci) * 9 + k) * CONV_BLOCK + r
}

/// [`crate::Backend::upload_conv2d_weight`]: a 3x3 weight for stride 1 or 2 stored blocked
/// (its dtype kept, O padded with zeros), any other as given.
pub(crate) fn upload_weight(
    be: &GpuBackend,
    shape: &[usize],
    dtype: DType,
    bytes: &[u8],
    stride: usize,
) -> Result<GpuTensor> {
    const OP: &str = "upload_conv2d_weight";
    let &[o, c, 3, 3] = shape else {
        return be.upload_bytes(OP, shape, dtype, bytes);
    };
    if stride != 1 && stride != 2 {
        return be.upload_bytes(OP, shape, dtype, bytes);
    }
    crate::backend::check_storable(OP, dtype)?;
    let es = dtype.size();
    let want = o * c * 9 * es;
    if bytes.len() != want {
        return Err(Error::Invalid {
            op: OP,
            detail: format!(
                "{} bytes given for shape {shape:?} of {dtype:?} ({want} bytes expected)",
                bytes.len()
            ),
        });
    }
    let n = conv2d_weight_numel(shape, stride);
    let mut packed = vec![0u8; n * es];
    for oi in 0..o {
        for ci in 0..c {
            for k in 0..9 {
                let src = ((oi * c + ci) * 9 + k) * es;
                let dst = blocked_index(oi, ci, k, c) * es;
                packed[dst..dst + es].copy_from_slice(&bytes[src..src + es]);
            }
        }
    }
    let mut t = be.upload_bytes(OP, &[n], dtype, &packed)?;
    t.shape = shape.to_vec();
    t.conv3x3_blocked = true;
    Ok(t)
}

/// The row-major values of a blocked 3x3 weight of `shape` from its `stored` (blocked) ones.
pub(crate) fn unblock_weight(shape: &[usize], stored: &[f32]) -> Vec<f32> {
    let (o, c) = (shape[0], shape[1]);
    let mut out = vec![0f32; o * c * 9];
    for oi in 0..o {
        for ci in 0..c {
            for k in 0..9 {
                out[(oi * c + ci) * 9 + k] = stored[blocked_index(oi, ci, k, c)];
            }
        }
    }
    out
}
