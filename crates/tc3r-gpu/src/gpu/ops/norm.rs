//! `norm.wgsl`: LayerNorm, RMSNorm and fused LayerNorm + modulate, one workgroup per row (the
//! GPU kernel family) or one invocation per row (the CPU family: no barriers, see the shader).
//! The input and the output are each f32 or an activation stored as f16.

use super::{grid1d, grid_rows, is_f16, rows_of, u, uniform, want_act, want_out, want_vec};
use crate::gpu::codes::NormMode;
use crate::gpu::pipeline::Bind;
use crate::gpu::split::{self, Win};
use crate::gpu::{GpuBackend, GpuTensor, KernelFamily};
use crate::{DType, Result};
use tc3r_shaders::NORM;

const BINDS: &[Bind] = &[Bind::Ro, Bind::Ro, Bind::Ro, Bind::Rw, Bind::Uniform];

uniform!(
    /// `Params` of `norm.wgsl`.
    NormParams {
        rows: u32,
        d: u32,
        has_w: u32,
        has_b: u32,
        eps: f32,
        _p0: u32,
        _p1: u32,
        _p2: u32,
    }
);

/// One call of a norm entry point: `x` [rows, d] normalized per row, with the optional
/// vectors [d] `in1` and `in2` (weight and bias, or shift and scale: see `norm.wgsl`).
struct Norm<'a> {
    op: &'static str,
    entry: &'static str,
    mode: NormMode,
    x: &'a GpuTensor,
    in1: Option<&'a GpuTensor>,
    in2: Option<&'a GpuTensor>,
    eps: f32,
    out: DType,
}

impl Norm<'_> {
    /// Invocations per row: more for wider rows.
    fn wg(d: usize) -> u32 {
        if d >= 1024 {
            256
        } else if d >= 256 {
            128
        } else {
            64
        }
    }

    /// Record into a new tensor of `x`'s shape, over row pieces when `x` or the output
    /// exceeds a binding window.
    fn record(&self, be: &GpuBackend) -> Result<GpuTensor> {
        let (op, x, a, b) = (self.op, self.x, self.in1, self.in2);
        let (rows, d) = rows_of(op, x)?;
        want_out(op, self.out, &x.shape)?;
        let out = be.alloc(op, &x.shape, self.out)?;
        // The CPU family: a row per invocation (`*_rows`), 64 invocations per workgroup.
        let by_rows = be.kernel_family() == KernelFamily::Cpu;
        let (entry, wg) = match (by_rows, self.entry) {
            (true, "layer_norm") => ("layer_norm_rows", 64),
            (true, "rms_norm") => ("rms_norm_rows", 64),
            _ => (self.entry, Self::wg(d)),
        };
        let grid = |rows: usize| {
            if entry == self.entry {
                grid_rows(rows)
            } else {
                grid1d(rows, wg)
            }
        };
        let k = be.kernel(
            NORM,
            entry,
            BINDS,
            &[
                ("WG", wg as f64),
                ("MODE", self.mode.value()),
                ("X_F16", is_f16(x.dtype)),
                ("OUT_F16", is_f16(self.out)),
            ],
        )?;
        let params = |rows: usize| NormParams {
            rows: u(rows),
            d: u(d),
            has_w: a.is_some().into(),
            has_b: b.is_some().into(),
            eps: self.eps,
            ..bytemuck::Zeroable::zeroed()
        };
        let (xb, ob) = ((d * x.dtype.size()) as u64, (d * self.out.size()) as u64);
        match split::row_chunks(be, op, &x.shape, rows, &[xb, ob])? {
            None => be.dispatch(op, &k, &[Some(x), a, b, Some(&out)], &params(rows), grid(rows))?,
            Some(pieces) => {
                for (s, e) in pieces {
                    let bufs = [
                        Some(Win::rows(x, s, e, xb)),
                        a.map(Win::whole),
                        b.map(Win::whole),
                        Some(Win::rows(&out, s, e, ob)),
                    ];
                    be.dispatch_win(op, &k, &bufs, &params(e - s), grid(e - s))?;
                }
            }
        }
        Ok(out)
    }
}

pub(crate) fn layer_norm(
    be: &GpuBackend,
    x: &GpuTensor,
    w: Option<&GpuTensor>,
    b: Option<&GpuTensor>,
    eps: f32,
    out: DType,
) -> Result<GpuTensor> {
    const OP: &str = "layer_norm";
    want_act(OP, "x", x)?;
    let (_, d) = rows_of(OP, x)?;
    if let Some(w) = w {
        want_vec(OP, "weight", w, d, x)?;
    }
    if let Some(b) = b {
        want_vec(OP, "bias", b, d, x)?;
    }
    let mode = if w.is_some() || b.is_some() {
        NormMode::Affine
    } else {
        NormMode::Plain
    };
    Norm {
        op: OP,
        entry: "layer_norm",
        mode,
        x,
        in1: w,
        in2: b,
        eps,
        out,
    }
    .record(be)
}

/// RMS norm whose output has `x`'s dtype.
pub(crate) fn rms_norm(be: &GpuBackend, x: &GpuTensor, w: &GpuTensor, eps: f32) -> Result<GpuTensor> {
    const OP: &str = "rms_norm";
    want_act(OP, "x", x)?;
    let (_, d) = rows_of(OP, x)?;
    want_vec(OP, "weight", w, d, x)?;
    Norm {
        op: OP,
        entry: "rms_norm",
        mode: NormMode::Plain,
        x,
        in1: Some(w),
        in2: None,
        eps,
        out: x.dtype,
    }
    .record(be)
}

pub(crate) fn layer_norm_modulate(
    be: &GpuBackend,
    x: &GpuTensor,
    shift: &GpuTensor,
    scale: &GpuTensor,
    eps: f32,
    out: DType,
) -> Result<GpuTensor> {
    const OP: &str = "layer_norm_modulate";
    want_act(OP, "x", x)?;
    let (_, d) = rows_of(OP, x)?;
    want_vec(OP, "shift", shift, d, x)?;
    want_vec(OP, "scale", scale, d, x)?;
    Norm {
        op: OP,
        entry: "layer_norm",
        mode: NormMode::Modulate,
        x,
        in1: Some(shift),
        in2: Some(scale),
        eps,
        out,
    }
    .record(be)
}
