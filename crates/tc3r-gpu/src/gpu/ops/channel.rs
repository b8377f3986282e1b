//! `shaders/channel.wgsl`: channel RMS norm (+ SiLU) and channel mean.

use super::{grid1d, shape_err, u, uniform, want_f32, WG1D};
use crate::gpu::pipeline::Bind;
use crate::gpu::split::{self, Win};
use crate::gpu::{GpuBackend, GpuTensor};
use crate::{DType, Result};
use tc3r_shaders::CHANNEL;

const BINDS: &[Bind] = &[Bind::Ro, Bind::Ro, Bind::Rw, Bind::Uniform];
/// channel_apply: x, gamma, out, uniform, the sums of squares.
const APPLY_BINDS: &[Bind] = &[Bind::Ro, Bind::Ro, Bind::Rw, Bind::Uniform, Bind::Ro];

uniform!(
    /// `Params` of `shaders/channel.wgsl`: `b` images of `c` channels (from `c0` of `ctot`) of
    /// `p` pixels.
    ChannelParams {
        b: u32,
        c: u32,
        p: u32,
        _p0: u32,
        ctot: u32,
        c0: u32,
        _p1: u32,
        _p2: u32,
    }
);

impl ChannelParams {
    fn new(b: usize, c: usize, p: usize, ctot: usize, c0: usize) -> Self {
        Self {
            b: u(b),
            c: u(c),
            p: u(p),
            ctot: u(ctot),
            c0: u(c0),
            ..bytemuck::Zeroable::zeroed()
        }
    }
}

pub(crate) fn channel_rms_norm(be: &GpuBackend, x: &GpuTensor, gamma: &GpuTensor, silu: bool) -> Result<GpuTensor> {
    const OP: &str = "channel_rms_norm";
    want_f32(OP, "x", x)?;
    want_f32(OP, "gamma", gamma)?;
    let [b, c, h, w] = x.shape[..] else {
        return shape_err(OP, format!("x {:?} must be [B, C, H, W]", x.shape));
    };
    if gamma.shape != [c] {
        return shape_err(OP, format!("gamma {:?} must be [{c}] for x {:?}", gamma.shape, x.shape));
    }
    let out = be.alloc(OP, &x.shape, DType::F32)?;
    // Four pixels per thread as one vec4 when rows of pixels are whole vec4s.
    let v4 = (h * w).is_multiple_of(4);
    let k = be.kernel(
        CHANNEL,
        "channel_rms_norm",
        BINDS,
        &[
            ("WG", WG1D as f64),
            ("SILU", silu as u32 as f64),
            ("V4", v4 as u32 as f64),
        ],
    )?;
    let p = h * w;
    let params = |b: usize, cs: usize, c0: usize| ChannelParams::new(b, cs, p, c, c0);
    let threads = |b: usize| if v4 { b * p / 4 } else { b * p };
    let window = be.binding_window();
    if x.byte_len() <= window {
        let bufs = [Some(x), Some(gamma), Some(&out)];
        be.dispatch(OP, &k, &bufs, &params(b, c, 0), grid1d(threads(b), WG1D))?;
        return Ok(out);
    }
    let align = be.window_align();
    let img = (c * p * 4) as u64;
    let scratch = split::channel_rms_norm_scratch_elems(&x.shape, window);
    if scratch == 0 {
        // Groups of whole images.
        for (s, e) in split::chunks_within(OP, &x.shape, b, &[img], window, align)? {
            let bufs = [
                Some(Win::rows(x, s, e, img)),
                Some(Win::whole(gamma)),
                Some(Win::rows(&out, s, e, img)),
            ];
            be.dispatch_win(OP, &k, &bufs, &params(e - s, c, 0), grid1d(threads(e - s), WG1D))?;
        }
        return Ok(out);
    }
    // Per image: the sums of squares over channel slabs, then each slab normalized.
    let sums = be.alloc(OP, &[scratch], DType::F32)?;
    let plane = (p * 4) as u64;
    let slabs = split::chunks_within(OP, &x.shape, c, &[plane], window, align)?;
    if b > 1 {
        split::check_batch_aligned(OP, &x.shape, c, &[plane], align)?;
    }
    let v4c = ("V4", v4 as u32 as f64);
    let sq = [
        be.kernel(CHANNEL, "channel_sumsq", BINDS, &[("WG", WG1D as f64), v4c])?,
        be.kernel(
            CHANNEL,
            "channel_sumsq",
            BINDS,
            &[("WG", WG1D as f64), v4c, ("ACC", 1.0)],
        )?,
    ];
    let apply = be.kernel(
        CHANNEL,
        "channel_apply",
        APPLY_BINDS,
        &[("WG", WG1D as f64), ("SILU", silu as u32 as f64), v4c],
    )?;
    for bi in 0..b {
        for (j, &(c0, c1)) in slabs.iter().enumerate() {
            let bufs = [
                Some(Win::rows(x, bi * c + c0, bi * c + c1, plane)),
                None,
                Some(Win::whole(&sums)),
            ];
            let pu = params(1, c1 - c0, c0);
            be.dispatch_win(OP, &sq[(j > 0) as usize], &bufs, &pu, grid1d(threads(1), WG1D))?;
        }
        for &(c0, c1) in &slabs {
            let bufs = [
                Some(Win::rows(x, bi * c + c0, bi * c + c1, plane)),
                Some(Win::whole(gamma)),
                Some(Win::rows(&out, bi * c + c0, bi * c + c1, plane)),
                Some(Win::whole(&sums)),
            ];
            let pu = params(1, c1 - c0, c0);
            be.dispatch_win(OP, &apply, &bufs, &pu, grid1d(threads(1), WG1D))?;
        }
    }
    Ok(out)
}

pub(crate) fn channel_mean(be: &GpuBackend, x: &GpuTensor) -> Result<GpuTensor> {
    const OP: &str = "channel_mean";
    want_f32(OP, "x", x)?;
    let [b, c, p] = x.shape[..] else {
        return shape_err(OP, format!("x {:?} must be [B, C, P]", x.shape));
    };
    if c == 0 {
        return shape_err(OP, format!("x {:?} has no channels", x.shape));
    }
    let out = be.alloc(OP, &[b, p], DType::F32)?;
    let k = be.kernel(CHANNEL, "channel_mean", BINDS, &[("WG", WG1D as f64)])?;
    let params = |b: usize, cs: usize, c0: usize| ChannelParams::new(b, cs, p, c, c0);
    let window = be.binding_window();
    if x.byte_len() <= window && out.byte_len() <= window {
        be.dispatch(
            OP,
            &k,
            &[Some(x), None, Some(&out)],
            &params(b, c, 0),
            grid1d(b * p, WG1D),
        )?;
        return Ok(out);
    }
    let align = be.window_align();
    let (img, row) = ((c * p * 4) as u64, (p * 4) as u64);
    if img <= window {
        for (s, e) in split::chunks_within(OP, &x.shape, b, &[img, row], window, align)? {
            let bufs = [Some(Win::rows(x, s, e, img)), None, Some(Win::rows(&out, s, e, row))];
            be.dispatch_win(OP, &k, &bufs, &params(e - s, c, 0), grid1d((e - s) * p, WG1D))?;
        }
        return Ok(out);
    }
    // Per image: partial sums over channel slabs, divided at the last.
    let slabs = split::chunks_within(OP, &x.shape, c, &[row], window, align)?;
    if b > 1 {
        split::check_batch_aligned(OP, &x.shape, c, &[row], align)?;
    }
    for bi in 0..b {
        for (j, &(c0, c1)) in slabs.iter().enumerate() {
            let last = j + 1 == slabs.len();
            let mut consts = vec![("WG", WG1D as f64)];
            if j > 0 {
                consts.push(("ACC", 1.0));
            }
            if !last {
                consts.push(("PARTIAL", 1.0));
            }
            let k = be.kernel(CHANNEL, "channel_mean", BINDS, &consts)?;
            let bufs = [
                Some(Win::rows(x, bi * c + c0, bi * c + c1, row)),
                None,
                Some(Win::rows(&out, bi, bi + 1, row)),
            ];
            be.dispatch_win(OP, &k, &bufs, &params(1, c1 - c0, c0), grid1d(p, WG1D))?;
        }
    }
    Ok(out)
}
