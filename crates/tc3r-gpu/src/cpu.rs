//! Naive CPU reference of every op: plain loops, f64 accumulation, no tiling. It is the
//! yardstick the GPU kernels are tested against and a slow but exact fallback backend.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;

use crate::backend::{
    check_activation_out, check_storable, f16_slice_ok, widen, Act, Backend, Binary, DType, TensorLike, Unary,
};
use crate::error::{shape_err, Error, Result};

#[derive(Debug, Default)]
struct Counter {
    current: AtomicU64,
    peak: AtomicU64,
}

impl Counter {
    fn alloc(&self, bytes: u64) {
        let now = self.current.fetch_add(bytes, Ordering::Relaxed) + bytes;
        self.peak.fetch_max(now, Ordering::Relaxed);
    }
}

#[derive(Debug)]
struct Storage {
    data: Vec<f32>,
    counter: Arc<Counter>,
}

impl Drop for Storage {
    fn drop(&mut self) {
        self.counter
            .current
            .fetch_sub(self.data.len() as u64 * 4, Ordering::Relaxed);
    }
}

/// A host tensor: f32 values (f16/bf16 uploads are widened; `dtype` remembers the original).
#[derive(Clone, Debug)]
pub struct CpuTensor {
    storage: Arc<Storage>,
    shape: Vec<usize>,
    dtype: DType,
}

impl CpuTensor {
    /// The values, row-major.
    pub fn data(&self) -> &[f32] {
        &self.storage.data
    }
}

impl TensorLike for CpuTensor {
    fn shape(&self) -> &[usize] {
        &self.shape
    }
    fn dtype(&self) -> DType {
        self.dtype
    }
    fn reshape(&self, shape: &[usize]) -> Result<Self> {
        if shape.iter().product::<usize>() != self.numel() {
            return shape_err(
                "reshape",
                format!("{:?} -> {:?}: element counts differ", self.shape, shape),
            );
        }
        Ok(CpuTensor {
            storage: self.storage.clone(),
            shape: shape.to_vec(),
            dtype: self.dtype,
        })
    }
}

/// The CPU reference backend.
#[derive(Debug, Default)]
pub struct CpuBackend {
    counter: Arc<Counter>,
}

impl CpuBackend {
    pub fn new() -> Self {
        Self::default()
    }

    /// A result stored as `dtype`: f32 as computed, f16 rounded once to nearest even (through
    /// the workspace's one conversion, as the GPU kernels round).
    fn make_as(&self, op: &'static str, shape: &[usize], data: Vec<f32>, dtype: DType) -> Result<CpuTensor> {
        check_activation_out(op, dtype, shape)?;
        if dtype == DType::F32 {
            return Ok(self.make(shape, data));
        }
        let bytes = tc3r_dtype::from_f32(dtype, &data).map_err(|e| Error::Invalid {
            op,
            detail: e.to_string(),
        })?;
        let mut t = self.make(shape, widen(op, dtype, &bytes)?);
        t.dtype = dtype;
        Ok(t)
    }

    fn make(&self, shape: &[usize], data: Vec<f32>) -> CpuTensor {
        debug_assert_eq!(shape.iter().product::<usize>(), data.len());
        self.counter.alloc(data.len() as u64 * 4);
        CpuTensor {
            storage: Arc::new(Storage {
                data,
                counter: self.counter.clone(),
            }),
            shape: shape.to_vec(),
            dtype: DType::F32,
        }
    }
}

fn need_f32(op: &'static str, t: &CpuTensor) -> Result<()> {
    if t.dtype != DType::F32 {
        return Err(Error::DType {
            op,
            dtype: t.dtype,
            detail: format!("operand of shape {:?} must be f32", t.shape),
        });
    }
    Ok(())
}

/// An activation operand: f32, or f16 (values already f16, held widened).
fn need_act(op: &'static str, t: &CpuTensor) -> Result<()> {
    if !matches!(t.dtype, DType::F32 | DType::F16) {
        return Err(Error::DType {
            op,
            dtype: t.dtype,
            detail: format!("operand of shape {:?} must be f32 or f16 (an activation)", t.shape),
        });
    }
    Ok(())
}

fn need_rank(op: &'static str, name: &str, t: &CpuTensor, rank: usize) -> Result<()> {
    if t.shape.len() != rank {
        return shape_err(op, format!("{name} must have {rank} axes, got {:?}", t.shape));
    }
    Ok(())
}

fn need_vec(op: &'static str, name: &str, t: &CpuTensor, len: usize) -> Result<()> {
    if t.numel() != len || t.shape.len() != 1 {
        return shape_err(op, format!("{name} must be [{len}], got {:?}", t.shape));
    }
    Ok(())
}

/// Split `[.., D]` into (rows, D).
fn rows_of(op: &'static str, t: &CpuTensor) -> Result<(usize, usize)> {
    match t.shape.last() {
        Some(&d) if d > 0 => Ok((t.numel() / d, d)),
        _ => shape_err(op, format!("input must have a non-empty last axis, got {:?}", t.shape)),
    }
}

pub(crate) fn gelu_tanh(x: f64) -> f64 {
    0.5 * x * (1.0 + ((2.0 / std::f64::consts::PI).sqrt() * (x + 0.044715 * x * x * x)).tanh())
}

pub(crate) fn silu(x: f64) -> f64 {
    x / (1.0 + (-x).exp())
}

fn strides(shape: &[usize]) -> Vec<usize> {
    let mut s = vec![1; shape.len()];
    for i in (0..shape.len().saturating_sub(1)).rev() {
        s[i] = s[i + 1] * shape[i + 1];
    }
    s
}

impl Backend for CpuBackend {
    type Tensor = CpuTensor;

    fn name(&self) -> String {
        "cpu-reference".into()
    }

    /// Every tensor is held as f32 (f16/bf16 uploads widened), and counted so.
    fn tensor_bytes(numel: usize, _dtype: DType) -> u64 {
        numel as u64 * 4
    }

    fn upload(&self, shape: &[usize], data: &[f32]) -> Result<CpuTensor> {
        if shape.iter().product::<usize>() != data.len() {
            return shape_err(
                "upload",
                format!(
                    "shape {shape:?} needs {} values, got {}",
                    shape.iter().product::<usize>(),
                    data.len()
                ),
            );
        }
        Ok(self.make(shape, data.to_vec()))
    }

    fn upload_raw(&self, shape: &[usize], dtype: DType, bytes: &[u8]) -> Result<CpuTensor> {
        check_storable("upload_raw", dtype)?;
        let n: usize = shape.iter().product();
        if bytes.len() != n * dtype.size() {
            return shape_err(
                "upload_raw",
                format!(
                    "shape {shape:?} of {dtype:?} needs {} bytes, got {}",
                    n * dtype.size(),
                    bytes.len()
                ),
            );
        }
        let mut t = self.make(shape, widen("upload_raw", dtype, bytes)?);
        t.dtype = dtype;
        Ok(t)
    }

    fn download(&self, t: &CpuTensor) -> Result<Vec<f32>> {
        Ok(t.storage.data.clone())
    }

    /// The f32 values narrowed back to the tensor's dtype: exact, as every value of an f16/bf16
    /// tensor here was widened from (or rounded to) that dtype.
    fn download_raw(&self, t: &CpuTensor) -> Result<Vec<u8>> {
        tc3r_dtype::from_f32(t.dtype, &t.storage.data).map_err(|e| Error::Invalid {
            op: "download_raw",
            detail: e.to_string(),
        })
    }

    fn flush(&self) -> Result<()> {
        Ok(())
    }

    fn memory(&self) -> (u64, u64) {
        (
            self.counter.current.load(Ordering::Relaxed),
            self.counter.peak.load(Ordering::Relaxed),
        )
    }

    fn linear_as(
        &self,
        x: &CpuTensor,
        w: &CpuTensor,
        b: Option<&CpuTensor>,
        act: Act,
        out_dtype: DType,
    ) -> Result<CpuTensor> {
        const OP: &str = "linear";
        need_act(OP, x)?;
        need_rank(OP, "w", w, 2)?;
        let (m, k) = rows_of(OP, x)?;
        let (n, kw) = (w.shape[0], w.shape[1]);
        if k != kw {
            return shape_err(
                OP,
                format!("x {:?} and w {:?}: inner dims {k} != {kw}", x.shape, w.shape),
            );
        }
        if let Some(b) = b {
            need_f32(OP, b)?;
            need_vec(OP, "bias", b, n)?;
        }
        let (xd, wd) = (x.data(), w.data());
        let mut out = vec![0f32; m * n];
        for i in 0..m {
            let xr = &xd[i * k..(i + 1) * k];
            for j in 0..n {
                let wr = &wd[j * k..(j + 1) * k];
                let mut acc: f64 = xr.iter().zip(wr).map(|(&a, &b)| a as f64 * b as f64).sum();
                if let Some(b) = b {
                    acc += b.data()[j] as f64;
                }
                out[i * n + j] = match act {
                    Act::None => acc,
                    Act::Gelu => gelu_tanh(acc),
                    Act::Silu => silu(acc),
                } as f32;
            }
        }
        let mut shape = x.shape.clone();
        *shape.last_mut().unwrap() = n;
        self.make_as(OP, &shape, out, out_dtype)
    }

    fn lora_merge(&self, w: &CpuTensor, bm: &CpuTensor, am: &CpuTensor, scale: f32) -> Result<CpuTensor> {
        const OP: &str = "lora_merge";
        need_rank(OP, "w", w, 2)?;
        need_rank(OP, "B", bm, 2)?;
        need_rank(OP, "A", am, 2)?;
        let (n, k) = (w.shape[0], w.shape[1]);
        let r = bm.shape[1];
        if bm.shape[0] != n || am.shape[0] != r || am.shape[1] != k {
            return shape_err(
                OP,
                format!(
                    "W {:?} + B {:?} x A {:?}: expected B [{n}, r] and A [r, {k}]",
                    w.shape, bm.shape, am.shape
                ),
            );
        }
        let (wd, bd, ad) = (w.data(), bm.data(), am.data());
        let mut out = vec![0f32; n * k];
        if k > 0 {
            // Rows in parallel, each accumulated in f64 along contiguous rows of A (the released
            // rank-1024 merges are ~50 GFLOP per DiT block: too slow for a strided inner loop).
            let threads = std::thread::available_parallelism()
                .map_or(1, |t| t.get())
                .min(n.max(1));
            let rows_per = n.div_ceil(threads.max(1)).max(1);
            std::thread::scope(|sc| {
                for (chunk, rows) in out.chunks_mut(rows_per * k).enumerate() {
                    sc.spawn(move || {
                        let mut acc = vec![0f64; k];
                        for (li, orow) in rows.chunks_mut(k).enumerate() {
                            let i = chunk * rows_per + li;
                            acc.iter_mut().for_each(|a| *a = 0.0);
                            for t in 0..r {
                                let b = bd[i * r + t] as f64;
                                for (a, &x) in acc.iter_mut().zip(&ad[t * k..(t + 1) * k]) {
                                    *a += b * x as f64;
                                }
                            }
                            for (j, o) in orow.iter_mut().enumerate() {
                                *o = (wd[i * k + j] as f64 + scale as f64 * acc[j]) as f32;
                            }
                        }
                    });
                }
            });
        }
        // Stored in w's dtype, like the GPU backend.
        tc3r_dtype::round_to(w.dtype, &mut out).map_err(|e| Error::DType {
            op: "lora_merge",
            dtype: w.dtype,
            detail: e.to_string(),
        })?;
        let mut t = self.make(&w.shape, out);
        t.dtype = w.dtype;
        Ok(t)
    }

    fn layer_norm_as(
        &self,
        x: &CpuTensor,
        weight: Option<&CpuTensor>,
        bias: Option<&CpuTensor>,
        eps: f32,
        out_dtype: DType,
    ) -> Result<CpuTensor> {
        const OP: &str = "layer_norm";
        need_act(OP, x)?;
        let (m, d) = rows_of(OP, x)?;
        for (name, t) in [("weight", weight), ("bias", bias)] {
            if let Some(t) = t {
                need_f32(OP, t)?;
                need_vec(OP, name, t, d)?;
            }
        }
        let mut out = vec![0f32; m * d];
        for i in 0..m {
            let r = &x.data()[i * d..(i + 1) * d];
            let mean = r.iter().map(|&v| v as f64).sum::<f64>() / d as f64;
            let var = r.iter().map(|&v| (v as f64 - mean).powi(2)).sum::<f64>() / d as f64;
            let inv = 1.0 / (var + eps as f64).sqrt();
            for j in 0..d {
                let mut y = (r[j] as f64 - mean) * inv;
                if let Some(w) = weight {
                    y *= w.data()[j] as f64;
                }
                if let Some(b) = bias {
                    y += b.data()[j] as f64;
                }
                out[i * d + j] = y as f32;
            }
        }
        self.make_as(OP, &x.shape, out, out_dtype)
    }

    fn rms_norm(&self, x: &CpuTensor, weight: &CpuTensor, eps: f32) -> Result<CpuTensor> {
        const OP: &str = "rms_norm";
        need_act(OP, x)?;
        let (m, d) = rows_of(OP, x)?;
        need_f32(OP, weight)?;
        need_vec(OP, "weight", weight, d)?;
        let mut out = vec![0f32; m * d];
        for i in 0..m {
            let r = &x.data()[i * d..(i + 1) * d];
            let ms = r.iter().map(|&v| (v as f64).powi(2)).sum::<f64>() / d as f64;
            let inv = 1.0 / (ms + eps as f64).sqrt();
            for j in 0..d {
                out[i * d + j] = (r[j] as f64 * inv * weight.data()[j] as f64) as f32;
            }
        }
        self.make_as(OP, &x.shape, out, x.dtype)
    }

    fn layer_norm_modulate_as(
        &self,
        x: &CpuTensor,
        shift: &CpuTensor,
        scale: &CpuTensor,
        eps: f32,
        out_dtype: DType,
    ) -> Result<CpuTensor> {
        const OP: &str = "layer_norm_modulate";
        check_activation_out(OP, out_dtype, &x.shape)?;
        let y = self.layer_norm_as(x, None, None, eps, DType::F32)?;
        let m = self.modulate(&y, shift, scale).map_err(|e| match e {
            Error::Shape { detail, .. } => Error::Shape { op: OP, detail },
            e => e,
        })?;
        if out_dtype == DType::F32 {
            return Ok(m);
        }
        self.make_as(OP, &m.shape, m.data().to_vec(), out_dtype)
    }

    fn modulate(&self, x: &CpuTensor, shift: &CpuTensor, scale: &CpuTensor) -> Result<CpuTensor> {
        const OP: &str = "modulate";
        need_f32(OP, x)?;
        let (_, d) = rows_of(OP, x)?;
        need_vec(OP, "shift", shift, d)?;
        need_vec(OP, "scale", scale, d)?;
        let out = x
            .data()
            .iter()
            .enumerate()
            .map(|(i, &v)| (v as f64 * (1.0 + scale.data()[i % d] as f64) + shift.data()[i % d] as f64) as f32)
            .collect();
        Ok(self.make(&x.shape, out))
    }

    fn gated_residual(&self, x: &CpuTensor, gate: &CpuTensor, y: &CpuTensor) -> Result<CpuTensor> {
        const OP: &str = "gated_residual";
        need_f32(OP, x)?;
        need_act(OP, y)?;
        let (_, d) = rows_of(OP, x)?;
        if x.shape != y.shape {
            return shape_err(OP, format!("x {:?} and y {:?} differ", x.shape, y.shape));
        }
        need_vec(OP, "gate", gate, d)?;
        let out = x
            .data()
            .iter()
            .zip(y.data())
            .enumerate()
            .map(|(i, (&a, &b))| (a as f64 + gate.data()[i % d] as f64 * b as f64) as f32)
            .collect();
        Ok(self.make(&x.shape, out))
    }

    fn unary(&self, x: &CpuTensor, op: Unary) -> Result<CpuTensor> {
        need_f32("unary", x)?;
        let f = |v: f32| -> f32 {
            let v = v as f64;
            (match op {
                Unary::Gelu => gelu_tanh(v),
                Unary::Silu => silu(v),
                Unary::Sigmoid => 1.0 / (1.0 + (-v).exp()),
                Unary::GeluErf => 0.5 * v * (1.0 + libm::erf(v / std::f64::consts::SQRT_2)),
                Unary::Relu => v.max(0.0),
                Unary::Exp => v.exp(),
                Unary::ExpPlus1 => v.exp() + 1.0,
            }) as f32
        };
        Ok(self.make(&x.shape, x.data().iter().map(|&v| f(v)).collect()))
    }

    fn binary(&self, a: &CpuTensor, b: &CpuTensor, op: Binary) -> Result<CpuTensor> {
        const OP: &str = "binary";
        need_f32(OP, a)?;
        need_act(OP, b)?;
        if a.shape != b.shape {
            return shape_err(OP, format!("{op:?} of {:?} and {:?}: shapes differ", a.shape, b.shape));
        }
        let out = a
            .data()
            .iter()
            .zip(b.data())
            .map(|(&x, &y)| match op {
                Binary::Add => x + y,
                Binary::Mul => x * y,
            })
            .collect();
        Ok(self.make(&a.shape, out))
    }

    fn channel_mean(&self, x: &CpuTensor) -> Result<CpuTensor> {
        const OP: &str = "channel_mean";
        need_f32(OP, x)?;
        need_rank(OP, "x", x, 3)?;
        let (b, c, p) = (x.shape[0], x.shape[1], x.shape[2]);
        let mut out = vec![0f32; b * p];
        for bi in 0..b {
            for pi in 0..p {
                let s: f64 = (0..c).map(|ci| x.data()[(bi * c + ci) * p + pi] as f64).sum();
                out[bi * p + pi] = (s / c as f64) as f32;
            }
        }
        Ok(self.make(&[b, p], out))
    }

    fn rope3d(&self, x: &CpuTensor, pos: &CpuTensor, theta: f32) -> Result<CpuTensor> {
        const OP: &str = "rope3d";
        need_act(OP, x)?;
        need_rank(OP, "x", x, 3)?;
        let (n, h, d) = (x.shape[0], x.shape[1], x.shape[2]);
        if pos.shape != [n, 3] {
            return shape_err(
                OP,
                format!("pos must be [{n}, 3] for x {:?}, got {:?}", x.shape, pos.shape),
            );
        }
        let parts = [d - 2 * (d / 3), d / 3, d / 3];
        if parts.iter().any(|m| m % 2 != 0) {
            return shape_err(
                OP,
                format!("head dim {d} splits into {parts:?}; every part must be even"),
            );
        }
        let mut out = x.data().to_vec();
        for t in 0..n {
            let mut off = 0;
            for (axis, &m) in parts.iter().enumerate() {
                let p = pos.data()[t * 3 + axis] as f64;
                for i in 0..m / 2 {
                    let ang = p * (theta as f64).powf(-((2 * i) as f64) / m as f64);
                    let (s, c) = ang.sin_cos();
                    for hh in 0..h {
                        let base = (t * h + hh) * d + off + 2 * i;
                        let (a, b) = (x.data()[base] as f64, x.data()[base + 1] as f64);
                        out[base] = (a * c - b * s) as f32;
                        out[base + 1] = (a * s + b * c) as f32;
                    }
                }
                off += m;
            }
        }
        self.make_as(OP, &x.shape, out, x.dtype)
    }

    fn rope2d(&self, x: &CpuTensor, pos: &CpuTensor, theta: f32) -> Result<CpuTensor> {
        const OP: &str = "rope2d";
        need_f32(OP, x)?;
        need_f32(OP, pos)?;
        need_rank(OP, "x", x, 3)?;
        let (n, h, d) = (x.shape[0], x.shape[1], x.shape[2]);
        if pos.shape != [n, 2] {
            return shape_err(
                OP,
                format!("pos must be [{n}, 2] for x {:?}, got {:?}", x.shape, pos.shape),
            );
        }
        if d % 4 != 0 {
            return shape_err(
                OP,
                format!(
                    "head dim {d} of x {:?} must be a multiple of 4 (two halves of pairs)",
                    x.shape
                ),
            );
        }
        if theta.is_nan() || theta <= 0.0 {
            return Err(Error::Invalid {
                op: OP,
                detail: format!("theta {theta} must be positive"),
            });
        }
        let m = d / 2;
        let mut out = x.data().to_vec();
        for t in 0..n {
            for part in 0..2 {
                let p = pos.data()[t * 2 + part] as f64;
                for j in 0..m / 2 {
                    let ang = p * (theta as f64).powf(-((2 * j) as f64) / m as f64);
                    let (s, c) = ang.sin_cos();
                    for hh in 0..h {
                        let i0 = (t * h + hh) * d + part * m + j;
                        let i1 = i0 + m / 2;
                        let (a, b) = (x.data()[i0] as f64, x.data()[i1] as f64);
                        out[i0] = (a * c - b * s) as f32;
                        out[i1] = (b * c + a * s) as f32;
                    }
                }
            }
        }
        Ok(self.make(&x.shape, out))
    }

    fn attention_as(
        &self,
        q: &CpuTensor,
        k: &CpuTensor,
        v: &CpuTensor,
        scale: f32,
        out_dtype: DType,
    ) -> Result<CpuTensor> {
        const OP: &str = "attention";
        for (name, t) in [("q", q), ("k", k), ("v", v)] {
            need_act(OP, t)?;
            need_rank(OP, name, t, 4)?;
        }
        let (b, nq, h, d) = (q.shape[0], q.shape[1], q.shape[2], q.shape[3]);
        let nk = k.shape[1];
        let dv = v.shape[3];
        if k.shape != [b, nk, h, d] || v.shape[..3] != [b, nk, h] || nk == 0 {
            return shape_err(
                OP,
                format!(
                    "q {:?}, k {:?}, v {:?}: need k [B, Nk, H, d] and v [B, Nk, H, dv] with Nk > 0",
                    q.shape, k.shape, v.shape
                ),
            );
        }
        let (qd, kd, vd) = (q.data(), k.data(), v.data());
        let mut out = vec![0f32; b * nq * h * dv];
        let mut scores = vec![0f64; nk];
        for bi in 0..b {
            for hh in 0..h {
                for i in 0..nq {
                    let qo = ((bi * nq + i) * h + hh) * d;
                    let mut mx = f64::NEG_INFINITY;
                    for (j, s) in scores.iter_mut().enumerate() {
                        let ko = ((bi * nk + j) * h + hh) * d;
                        let dot: f64 = (0..d).map(|c| qd[qo + c] as f64 * kd[ko + c] as f64).sum();
                        *s = dot * scale as f64;
                        mx = mx.max(*s);
                    }
                    let mut den = 0.0;
                    for s in scores.iter_mut() {
                        *s = (*s - mx).exp();
                        den += *s;
                    }
                    let oo = ((bi * nq + i) * h + hh) * dv;
                    for c in 0..dv {
                        let acc: f64 = (0..nk)
                            .map(|j| scores[j] * vd[((bi * nk + j) * h + hh) * dv + c] as f64)
                            .sum();
                        out[oo + c] = (acc / den) as f32;
                    }
                }
            }
        }
        self.make_as(OP, &[b, nq, h, dv], out, out_dtype)
    }

    fn patchify(&self, x: &CpuTensor, frames: usize, h: usize, w: usize) -> Result<CpuTensor> {
        const OP: &str = "patchify";
        need_f32(OP, x)?;
        if x.shape.len() != 4 || x.shape[1..] != [frames, h, w] || !h.is_multiple_of(2) || !w.is_multiple_of(2) {
            return shape_err(
                OP,
                format!("x must be [C, {frames}, {h}, {w}] with even h, w, got {:?}", x.shape),
            );
        }
        let c = x.shape[0];
        let (hp, wp) = (h / 2, w / 2);
        let mut out = vec![0f32; frames * hp * wp * c * 4];
        for f in 0..frames {
            for r in 0..hp {
                for col in 0..wp {
                    let tok = (f * hp + r) * wp + col;
                    for ci in 0..c {
                        for ph in 0..2 {
                            for pw in 0..2 {
                                let src = ((ci * frames + f) * h + 2 * r + ph) * w + 2 * col + pw;
                                out[tok * c * 4 + ci * 4 + ph * 2 + pw] = x.data()[src];
                            }
                        }
                    }
                }
            }
        }
        Ok(self.make(&[frames * hp * wp, c * 4], out))
    }

    fn unpatchify(&self, x: &CpuTensor, frames: usize, hp: usize, wp: usize) -> Result<CpuTensor> {
        const OP: &str = "unpatchify";
        need_f32(OP, x)?;
        if x.shape.len() != 2 || x.shape[0] != frames * hp * wp || !x.shape[1].is_multiple_of(4) {
            return shape_err(
                OP,
                format!(
                    "x must be [{}, 4*C] for {frames} frames of {hp}x{wp} patches, got {:?}",
                    frames * hp * wp,
                    x.shape
                ),
            );
        }
        let c = x.shape[1] / 4;
        let (h, w) = (2 * hp, 2 * wp);
        let mut out = vec![0f32; c * frames * h * w];
        for f in 0..frames {
            for r in 0..hp {
                for col in 0..wp {
                    let tok = (f * hp + r) * wp + col;
                    for ph in 0..2 {
                        for pw in 0..2 {
                            for ci in 0..c {
                                let dst = ((ci * frames + f) * h + 2 * r + ph) * w + 2 * col + pw;
                                out[dst] = x.data()[tok * 4 * c + (ph * 2 + pw) * c + ci];
                            }
                        }
                    }
                }
            }
        }
        Ok(self.make(&[c, frames, h, w], out))
    }

    fn conv2d(
        &self,
        x: &CpuTensor,
        w: &CpuTensor,
        b: Option<&CpuTensor>,
        stride: usize,
        pad: [usize; 4],
    ) -> Result<CpuTensor> {
        const OP: &str = "conv2d";
        need_f32(OP, x)?;
        need_rank(OP, "x", x, 4)?;
        need_rank(OP, "w", w, 4)?;
        let (bn, c, hi, wi) = (x.shape[0], x.shape[1], x.shape[2], x.shape[3]);
        let (o, cw, kh, kw) = (w.shape[0], w.shape[1], w.shape[2], w.shape[3]);
        if c != cw {
            return shape_err(
                OP,
                format!("x {:?} has {c} channels, w {:?} expects {cw}", x.shape, w.shape),
            );
        }
        if stride == 0 || hi + pad[0] + pad[1] < kh || wi + pad[2] + pad[3] < kw {
            return shape_err(
                OP,
                format!(
                    "x {:?}, w {:?}, stride {stride}, pad {pad:?}: kernel larger than padded input or zero stride",
                    x.shape, w.shape
                ),
            );
        }
        if let Some(b) = b {
            need_vec(OP, "bias", b, o)?;
        }
        let ho = (hi + pad[0] + pad[1] - kh) / stride + 1;
        let wo = (wi + pad[2] + pad[3] - kw) / stride + 1;
        let (xd, wd) = (x.data(), w.data());
        let mut out = vec![0f32; bn * o * ho * wo];
        // One output plane (image bi, channel oc) at a time per thread; every value is the
        // same f64 sum in the same order whatever the thread count.
        let plane = ho * wo;
        let threads = std::thread::available_parallelism().map_or(1, |t| t.get());
        let planes_per = (bn * o).div_ceil(threads).max(1);
        if plane > 0 {
            std::thread::scope(|sc| {
                for (chunk, outs) in out.chunks_mut(planes_per * plane).enumerate() {
                    sc.spawn(move || {
                        for (lp, op) in outs.chunks_mut(plane).enumerate() {
                            let (bi, oc) = ((chunk * planes_per + lp) / o, (chunk * planes_per + lp) % o);
                            for y in 0..ho {
                                for xx in 0..wo {
                                    let mut acc = b.map_or(0.0, |b| b.data()[oc] as f64);
                                    for ic in 0..c {
                                        for ky in 0..kh {
                                            let iy = (y * stride + ky) as isize - pad[0] as isize;
                                            if iy < 0 || iy >= hi as isize {
                                                continue;
                                            }
                                            for kx in 0..kw {
                                                let ix = (xx * stride + kx) as isize - pad[2] as isize;
                                                if ix < 0 || ix >= wi as isize {
                                                    continue;
                                                }
                                                acc += xd[((bi * c + ic) * hi + iy as usize) * wi + ix as usize] as f64
                                                    * wd[((oc * c + ic) * kh + ky) * kw + kx] as f64;
                                            }
                                        }
                                    }
                                    op[y * wo + xx] = acc as f32;
                                }
                            }
                        }
                    });
                }
            });
        }
        Ok(self.make(&[bn, o, ho, wo], out))
    }

    fn channel_rms_norm(&self, x: &CpuTensor, gamma: &CpuTensor, silu_after: bool) -> Result<CpuTensor> {
        const OP: &str = "channel_rms_norm";
        need_f32(OP, x)?;
        need_rank(OP, "x", x, 4)?;
        let (b, c, p) = (x.shape[0], x.shape[1], x.shape[2] * x.shape[3]);
        need_vec(OP, "gamma", gamma, c)?;
        let mut out = vec![0f32; x.numel()];
        for bi in 0..b {
            for pi in 0..p {
                let idx = |ci: usize| (bi * c + ci) * p + pi;
                let norm = (0..c)
                    .map(|ci| (x.data()[idx(ci)] as f64).powi(2))
                    .sum::<f64>()
                    .sqrt()
                    .max(1e-12);
                for ci in 0..c {
                    let y = x.data()[idx(ci)] as f64 / norm * (c as f64).sqrt() * gamma.data()[ci] as f64;
                    out[idx(ci)] = if silu_after { silu(y) } else { y } as f32;
                }
            }
        }
        Ok(self.make(&x.shape, out))
    }

    fn upsample_nearest2(&self, x: &CpuTensor) -> Result<CpuTensor> {
        const OP: &str = "upsample_nearest2";
        need_f32(OP, x)?;
        need_rank(OP, "x", x, 4)?;
        let (bc, h, w) = (x.shape[0] * x.shape[1], x.shape[2], x.shape[3]);
        let mut out = vec![0f32; bc * 4 * h * w];
        for i in 0..bc {
            for y in 0..2 * h {
                for xx in 0..2 * w {
                    out[(i * 2 * h + y) * 2 * w + xx] = x.data()[(i * h + y / 2) * w + xx / 2];
                }
            }
        }
        Ok(self.make(&[x.shape[0], x.shape[1], 2 * h, 2 * w], out))
    }

    fn resize_bilinear(&self, x: &CpuTensor, h: usize, w: usize) -> Result<CpuTensor> {
        const OP: &str = "resize_bilinear";
        need_f32(OP, x)?;
        need_rank(OP, "x", x, 4)?;
        let (b, c, hi, wi) = (x.shape[0], x.shape[1], x.shape[2], x.shape[3]);
        if h == 0 || w == 0 || hi == 0 || wi == 0 {
            return shape_err(OP, format!("x {:?} to {h} x {w}: sizes must be positive", x.shape));
        }
        // (lower tap, upper tap, weight of the upper) per output index, corners aligned; the
        // source coordinate in f32 as PyTorch forms it (the blend in f64)
        let taps = |n_in: usize, n_out: usize| -> Vec<(usize, usize, f64)> {
            let step = if n_out > 1 {
                (n_in - 1) as f32 / (n_out - 1) as f32
            } else {
                0.0
            };
            (0..n_out)
                .map(|o| {
                    let src = step * o as f32;
                    let i0 = (src.floor() as usize).min(n_in - 1);
                    (i0, (i0 + 1).min(n_in - 1), (src - i0 as f32).clamp(0.0, 1.0) as f64)
                })
                .collect()
        };
        let (ty, tx) = (taps(hi, h), taps(wi, w));
        let mut out = vec![0f32; b * c * h * w];
        for (plane, o) in out.chunks_mut(h * w).enumerate() {
            let src = &x.data()[plane * hi * wi..(plane + 1) * hi * wi];
            for (y, &(y0, y1, fy)) in ty.iter().enumerate() {
                for (xx, &(x0, x1, fx)) in tx.iter().enumerate() {
                    let at = |r: usize, col: usize| src[r * wi + col] as f64;
                    let top = (1.0 - fx) * at(y0, x0) + fx * at(y0, x1);
                    let bot = (1.0 - fx) * at(y1, x0) + fx * at(y1, x1);
                    o[y * w + xx] = ((1.0 - fy) * top + fy * bot) as f32;
                }
            }
        }
        Ok(self.make(&[b, c, h, w], out))
    }

    fn permute(&self, x: &CpuTensor, perm: &[usize]) -> Result<CpuTensor> {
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
        Ok(self.make(&shape, out))
    }

    fn slice(&self, x: &CpuTensor, axis: usize, start: usize, end: usize) -> Result<CpuTensor> {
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
        let mut t = self.make(&shape, out);
        t.dtype = x.dtype;
        Ok(t)
    }

    fn concat(&self, parts: &[&CpuTensor], axis: usize) -> Result<CpuTensor> {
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
        let mut t = self.make(&shape, out);
        t.dtype = first.dtype;
        Ok(t)
    }

    fn timestep_embedding(&self, t: f32, dim: usize) -> Result<CpuTensor> {
        if dim == 0 || !dim.is_multiple_of(2) {
            return Err(Error::Invalid {
                op: "timestep_embedding",
                detail: format!("dim {dim} must be even and positive"),
            });
        }
        let half = dim / 2;
        let mut out = vec![0f32; dim];
        for i in 0..half {
            let f = 10000f64.powf(-(i as f64) / half as f64);
            out[i] = (t as f64 * f).cos() as f32;
            out[half + i] = (t as f64 * f).sin() as f32;
        }
        Ok(self.make(&[dim], out))
    }
}
