//! `elementwise.wgsl`: unary, binary, modulate, gated residual.
//! Binary's `b` and the gated residual's `y` may be activations stored as f16; every output is
//! f32.

use super::{grid1d, is_f16, rows_of, shape_err, u, uniform, want_act, want_f32, want_vec, WG1D};
use crate::gpu::codes::{BinaryCode, UnaryCode};
use crate::gpu::pipeline::Bind;
use crate::gpu::split::{self, Win};
use crate::gpu::{GpuBackend, GpuTensor};
use crate::{Binary, DType, Result, TensorLike, Unary};
use tc3r_shaders::ELEMENTWISE;

const BINDS: &[Bind] = &[Bind::Ro, Bind::Ro, Bind::Ro, Bind::Rw, Bind::Uniform];

uniform!(
    /// `Params` of `elementwise.wgsl`: `n` outputs, broadcast rows of `d`.
    ElementwiseParams {
        n: u32,
        d: u32,
        _p0: u32,
        _p1: u32,
    }
);

impl ElementwiseParams {
    fn new(n: usize, d: usize) -> Self {
        Self {
            n: u(n),
            d: u(d),
            ..bytemuck::Zeroable::zeroed()
        }
    }
}

/// One call of an elementwise entry point: one thread per element of the output [rows, d].
struct Elementwise<'a> {
    op: &'static str,
    entry: &'static str,
    /// Its `OP` code, if it takes one.
    code: Option<f64>,
    inputs: [Option<&'a GpuTensor>; 3],
    /// The inputs that are [rows, d] like the output; the others are broadcast vectors [d],
    /// bound whole.
    rowwise: [bool; 3],
    /// The broadcast row length (1 where nothing broadcasts).
    d: usize,
}

impl Elementwise<'_> {
    /// Record into `out`, over row pieces when an operand exceeds a binding window.
    fn record(&self, be: &GpuBackend, out: &GpuTensor) -> Result<()> {
        let (op, d) = (self.op, self.d);
        let mut c = vec![("WG", WG1D as f64)];
        if let Some(code) = self.code {
            c.push(("OP", code));
        }
        // The f16 flag of the input the entry point reads as an activation.
        let dt = |i: usize| self.inputs[i].map_or(DType::F32, |t| t.dtype);
        match self.entry {
            "binary" => c.push(("IN1_F16", is_f16(dt(1)))),
            "gated_residual" => c.push(("IN2_F16", is_f16(dt(2)))),
            _ => {}
        }
        let k = be.kernel(ELEMENTWISE, self.entry, BINDS, &c)?;
        let n = out.numel();
        let rows = n / d.max(1);
        // Row bytes of each row-wise input (f32 or f16) and of the output.
        let rb = |t: &GpuTensor| (d * t.dtype.size()) as u64;
        let mut row_bytes = vec![rb(out)];
        row_bytes.extend(
            (0..3)
                .filter(|&i| self.rowwise[i])
                .filter_map(|i| self.inputs[i].map(rb)),
        );
        let Some(pieces) = split::row_chunks(be, op, &out.shape, rows, &row_bytes)? else {
            let [a, b, c] = self.inputs;
            let bufs = [a, b, c, Some(out)];
            return be.dispatch(op, &k, &bufs, &ElementwiseParams::new(n, d), grid1d(n, WG1D));
        };
        for (s, e) in pieces {
            let w = |i: usize| {
                self.inputs[i].map(|t| {
                    if self.rowwise[i] {
                        Win::rows(t, s, e, rb(t))
                    } else {
                        Win::whole(t)
                    }
                })
            };
            let m = (e - s) * d;
            let bufs = [w(0), w(1), w(2), Some(Win::rows(out, s, e, rb(out)))];
            be.dispatch_win(op, &k, &bufs, &ElementwiseParams::new(m, d), grid1d(m, WG1D))?;
        }
        Ok(())
    }
}

pub(crate) fn unary(be: &GpuBackend, x: &GpuTensor, op: Unary) -> Result<GpuTensor> {
    const OP: &str = "unary";
    want_f32(OP, "x", x)?;
    let out = be.alloc(OP, &x.shape, DType::F32)?;
    Elementwise {
        op: OP,
        entry: "unary",
        code: Some(UnaryCode::from(op).value()),
        inputs: [Some(x), None, None],
        rowwise: [true; 3],
        d: 1,
    }
    .record(be, &out)?;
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
    let out = be.alloc(OP, &a.shape, DType::F32)?;
    Elementwise {
        op: OP,
        entry: "binary",
        code: Some(BinaryCode::from(op).value()),
        inputs: [Some(a), Some(b), None],
        rowwise: [true; 3],
        d: 1,
    }
    .record(be, &out)?;
    Ok(out)
}

pub(crate) fn modulate(be: &GpuBackend, x: &GpuTensor, shift: &GpuTensor, scale: &GpuTensor) -> Result<GpuTensor> {
    const OP: &str = "modulate";
    want_f32(OP, "x", x)?;
    let (_, d) = rows_of(OP, x)?;
    want_vec(OP, "shift", shift, d, x)?;
    want_vec(OP, "scale", scale, d, x)?;
    let out = be.alloc(OP, &x.shape, DType::F32)?;
    Elementwise {
        op: OP,
        entry: "modulate",
        code: None,
        inputs: [Some(x), Some(shift), Some(scale)],
        rowwise: [true, false, false],
        d,
    }
    .record(be, &out)?;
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
    Elementwise {
        op: OP,
        entry: "gated_residual",
        code: None,
        inputs: [Some(x), Some(gate), Some(y)],
        rowwise: [true, false, true],
        d,
    }
    .record(be, &out)?;
    Ok(out)
}
