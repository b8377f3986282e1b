//! `shaders/elementwise.wgsl`: unary, binary, modulate, gated residual, timestep embedding.
//! Binary's `b` and the gated residual's `y` may be activations stored as f16; every output is
//! f32.

use std::sync::Arc;

use super::{grid1d, is_f16, rows_of, shape_err, u, uniform, want_act, want_f32, want_vec, WG1D};
use crate::gpu::codes::{BinaryCode, UnaryCode};
use crate::gpu::pipeline::{Bind, Kernel};
use crate::gpu::split::{self, Win};
use crate::gpu::{GpuBackend, GpuTensor};
use crate::{Binary, DType, Result, TensorLike, Unary};
use tc3r_shaders::ELEMENTWISE;

const BINDS: &[Bind] = &[Bind::Ro, Bind::Ro, Bind::Ro, Bind::Rw, Bind::Uniform];

uniform!(
    /// `Params` of `shaders/elementwise.wgsl`: `n` outputs, broadcast rows of `d` (half the
    /// dimension for the timestep embedding of `t`).
    ElementwiseParams {
        n: u32,
        d: u32,
        _p0: u32,
        _p1: u32,
        t: f32,
        _p2: u32,
        _p3: u32,
        _p4: u32,
    }
);

/// Op struct of the elementwise shader.
pub(crate) struct Elementwise;

impl Elementwise {
    /// The kernel of `entry`, with its `OP` code if it takes one and the f16 flag of the
    /// input it reads as an activation (binary: `IN1_F16`, gated_residual: `IN2_F16`).
    fn kernel(
        be: &GpuBackend,
        entry: &'static str,
        code: Option<f64>,
        inputs: [Option<&GpuTensor>; 3],
    ) -> Result<Arc<Kernel>> {
        let mut c = vec![("WG", WG1D as f64)];
        if let Some(code) = code {
            c.push(("OP", code));
        }
        let dt = |i: usize| inputs[i].map_or(DType::F32, |t| t.dtype);
        match entry {
            "binary" => c.push(("IN1_F16", is_f16(dt(1)))),
            "gated_residual" => c.push(("IN2_F16", is_f16(dt(2)))),
            _ => {}
        }
        be.kernel(ELEMENTWISE, entry, BINDS, &c)
    }

    fn params(n: usize, d: usize, t: f32) -> ElementwiseParams {
        ElementwiseParams {
            n: u(n),
            d: u(d),
            t,
            ..bytemuck::Zeroable::zeroed()
        }
    }

    #[allow(clippy::too_many_arguments)]
    fn launch(
        be: &GpuBackend,
        op: &'static str,
        entry: &'static str,
        code: Option<f64>,
        inputs: [Option<&GpuTensor>; 3],
        out: &GpuTensor,
        params: ElementwiseParams,
        threads: usize,
    ) -> Result<()> {
        let k = Self::kernel(be, entry, code, inputs)?;
        be.dispatch(
            op,
            &k,
            &[inputs[0], inputs[1], inputs[2], Some(out)],
            &params,
            grid1d(threads, WG1D),
        )
    }

    /// [`Self::launch`] of a kernel with one thread per element of `out` [rows, d], over row
    /// pieces when an operand exceeds a binding window: the inputs marked `true` in `rowwise`
    /// are [rows, d] like `out`, the others broadcast vectors bound whole.
    #[allow(clippy::too_many_arguments)]
    fn launch_rows(
        be: &GpuBackend,
        op: &'static str,
        entry: &'static str,
        code: Option<f64>,
        inputs: [Option<&GpuTensor>; 3],
        rowwise: [bool; 3],
        out: &GpuTensor,
        d: usize,
    ) -> Result<()> {
        let n = out.numel();
        let rows = n / d.max(1);
        // Row bytes of each row-wise input (f32 or f16) and of the output.
        let rb = |t: &GpuTensor| (d * t.dtype.size()) as u64;
        let mut row_bytes = vec![rb(out)];
        row_bytes.extend((0..3).filter(|&i| rowwise[i]).filter_map(|i| inputs[i].map(rb)));
        let Some(pieces) = split::row_chunks(be, op, &out.shape, rows, &row_bytes)? else {
            return Self::launch(be, op, entry, code, inputs, out, Self::params(n, d, 0.0), n);
        };
        let k = Self::kernel(be, entry, code, inputs)?;
        for (s, e) in pieces {
            let w = |i: usize| {
                inputs[i].map(|t| {
                    if rowwise[i] {
                        Win::rows(t, s, e, rb(t))
                    } else {
                        Win::whole(t)
                    }
                })
            };
            let m = (e - s) * d;
            let bufs = [w(0), w(1), w(2), Some(Win::rows(out, s, e, rb(out)))];
            be.dispatch_win(op, &k, &bufs, &Self::params(m, d, 0.0), grid1d(m, WG1D))?;
        }
        Ok(())
    }

    pub(crate) fn unary(be: &GpuBackend, x: &GpuTensor, op: Unary) -> Result<GpuTensor> {
        const OP: &str = "unary";
        want_f32(OP, "x", x)?;
        let code = Some(UnaryCode::from(op).value());
        let out = be.alloc(OP, &x.shape, DType::F32)?;
        Self::launch_rows(be, OP, "unary", code, [Some(x), None, None], [true; 3], &out, 1)?;
        Ok(out)
    }

    pub(crate) fn binary(be: &GpuBackend, a: &GpuTensor, b: &GpuTensor, op: Binary) -> Result<GpuTensor> {
        const OP: &str = "binary";
        want_f32(OP, "a", a)?;
        want_act(OP, "b", b)?;
        if a.shape != b.shape {
            return shape_err(
                OP,
                format!("{op:?} needs identical shapes, got a {:?} and b {:?}", a.shape, b.shape),
            );
        }
        let code = Some(BinaryCode::from(op).value());
        let out = be.alloc(OP, &a.shape, DType::F32)?;
        Self::launch_rows(be, OP, "binary", code, [Some(a), Some(b), None], [true; 3], &out, 1)?;
        Ok(out)
    }

    pub(crate) fn modulate(be: &GpuBackend, x: &GpuTensor, shift: &GpuTensor, scale: &GpuTensor) -> Result<GpuTensor> {
        const OP: &str = "modulate";
        want_f32(OP, "x", x)?;
        let (_, d) = rows_of(OP, x)?;
        want_vec(OP, "shift", shift, d, x)?;
        want_vec(OP, "scale", scale, d, x)?;
        let out = be.alloc(OP, &x.shape, DType::F32)?;
        Self::launch_rows(
            be,
            OP,
            "modulate",
            None,
            [Some(x), Some(shift), Some(scale)],
            [true, false, false],
            &out,
            d,
        )?;
        Ok(out)
    }

    pub(crate) fn gated_residual(be: &GpuBackend, x: &GpuTensor, gate: &GpuTensor, y: &GpuTensor) -> Result<GpuTensor> {
        const OP: &str = "gated_residual";
        want_f32(OP, "x", x)?;
        want_act(OP, "y", y)?;
        if x.shape != y.shape {
            return shape_err(
                OP,
                format!("x {:?} and y {:?} must have the same shape", x.shape, y.shape),
            );
        }
        let (_, d) = rows_of(OP, x)?;
        want_vec(OP, "gate", gate, d, x)?;
        let out = be.alloc(OP, &x.shape, DType::F32)?;
        Self::launch_rows(
            be,
            OP,
            "gated_residual",
            None,
            [Some(x), Some(gate), Some(y)],
            [true, false, true],
            &out,
            d,
        )?;
        Ok(out)
    }

    pub(crate) fn timestep_embedding(be: &GpuBackend, t: f32, dim: usize) -> Result<GpuTensor> {
        const OP: &str = "timestep_embedding";
        if dim == 0 || !dim.is_multiple_of(2) {
            return shape_err(OP, format!("dim {dim} must be even and positive"));
        }
        let out = be.alloc(OP, &[dim], DType::F32)?;
        Self::launch(
            be,
            OP,
            "timestep_embedding",
            None,
            [None, None, None],
            &out,
            Self::params(dim, dim / 2, t),
            dim / 2,
        )?;
        Ok(out)
    }
}
