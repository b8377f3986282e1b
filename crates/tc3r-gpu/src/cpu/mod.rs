//! Naive CPU reference of every op: plain loops, f64 accumulation, no tiling. It is the
//! yardstick the GPU kernels are tested against and a slow but exact fallback backend. One
//! module per op family, named as the GPU side's (`gpu/ops/<family>.rs`); the trait impl here
//! only delegates to them.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;

use crate::backend::{check_activation_out, check_storable, widen, Act, Backend, Binary, DType, TensorLike, Unary};
use crate::error::{shape_err, Error, Result};

mod attention;
mod channel;
mod conv2d;
mod copy;
mod elementwise;
mod embedding;
mod gemm;
mod norm;
mod patch;
mod resize;
mod rope;
mod upsample;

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

fn gelu_tanh(x: f64) -> f64 {
    0.5 * x * (1.0 + ((2.0 / std::f64::consts::PI).sqrt() * (x + 0.044715 * x * x * x)).tanh())
}

fn silu(x: f64) -> f64 {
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
        gemm::linear(self, x, w, b, act, out_dtype)
    }

    fn lora_merge(&self, w: &CpuTensor, bm: &CpuTensor, am: &CpuTensor, scale: f32) -> Result<CpuTensor> {
        gemm::lora_merge(self, w, bm, am, scale)
    }

    fn layer_norm_as(
        &self,
        x: &CpuTensor,
        weight: Option<&CpuTensor>,
        bias: Option<&CpuTensor>,
        eps: f32,
        out_dtype: DType,
    ) -> Result<CpuTensor> {
        norm::layer_norm(self, x, weight, bias, eps, out_dtype)
    }

    fn rms_norm(&self, x: &CpuTensor, weight: &CpuTensor, eps: f32) -> Result<CpuTensor> {
        norm::rms_norm(self, x, weight, eps)
    }

    fn layer_norm_modulate_as(
        &self,
        x: &CpuTensor,
        shift: &CpuTensor,
        scale: &CpuTensor,
        eps: f32,
        out_dtype: DType,
    ) -> Result<CpuTensor> {
        norm::layer_norm_modulate(self, x, shift, scale, eps, out_dtype)
    }

    fn modulate(&self, x: &CpuTensor, shift: &CpuTensor, scale: &CpuTensor) -> Result<CpuTensor> {
        elementwise::modulate(self, x, shift, scale)
    }

    fn gated_residual(&self, x: &CpuTensor, gate: &CpuTensor, y: &CpuTensor) -> Result<CpuTensor> {
        elementwise::gated_residual(self, x, gate, y)
    }

    fn unary(&self, x: &CpuTensor, op: Unary) -> Result<CpuTensor> {
        elementwise::unary(self, x, op)
    }

    fn binary(&self, a: &CpuTensor, b: &CpuTensor, op: Binary) -> Result<CpuTensor> {
        elementwise::binary(self, a, b, op)
    }

    fn channel_mean(&self, x: &CpuTensor) -> Result<CpuTensor> {
        channel::channel_mean(self, x)
    }

    fn rope3d(&self, x: &CpuTensor, pos: &CpuTensor, theta: f32) -> Result<CpuTensor> {
        rope::rope3d(self, x, pos, theta)
    }

    fn rope2d(&self, x: &CpuTensor, pos: &CpuTensor, theta: f32) -> Result<CpuTensor> {
        rope::rope2d(self, x, pos, theta)
    }

    fn attention_as(
        &self,
        q: &CpuTensor,
        k: &CpuTensor,
        v: &CpuTensor,
        scale: f32,
        out_dtype: DType,
    ) -> Result<CpuTensor> {
        attention::attention(self, q, k, v, scale, out_dtype)
    }

    fn patchify(&self, x: &CpuTensor, frames: usize, h: usize, w: usize) -> Result<CpuTensor> {
        patch::patchify(self, x, frames, h, w)
    }

    fn unpatchify(&self, x: &CpuTensor, frames: usize, hp: usize, wp: usize) -> Result<CpuTensor> {
        patch::unpatchify(self, x, frames, hp, wp)
    }

    fn conv2d(
        &self,
        x: &CpuTensor,
        w: &CpuTensor,
        b: Option<&CpuTensor>,
        stride: usize,
        pad: [usize; 4],
    ) -> Result<CpuTensor> {
        conv2d::conv2d(self, x, w, b, stride, pad)
    }

    fn channel_rms_norm(&self, x: &CpuTensor, gamma: &CpuTensor, silu_after: bool) -> Result<CpuTensor> {
        channel::channel_rms_norm(self, x, gamma, silu_after)
    }

    fn upsample_nearest2(&self, x: &CpuTensor) -> Result<CpuTensor> {
        upsample::upsample_nearest2(self, x)
    }

    fn resize_bilinear(&self, x: &CpuTensor, h: usize, w: usize) -> Result<CpuTensor> {
        resize::resize_bilinear(self, x, h, w)
    }

    fn permute(&self, x: &CpuTensor, perm: &[usize]) -> Result<CpuTensor> {
        copy::permute(self, x, perm)
    }

    fn slice(&self, x: &CpuTensor, axis: usize, start: usize, end: usize) -> Result<CpuTensor> {
        copy::slice(self, x, axis, start, end)
    }

    fn concat(&self, parts: &[&CpuTensor], axis: usize) -> Result<CpuTensor> {
        copy::concat(self, parts, axis)
    }

    fn timestep_embedding(&self, t: f32, dim: usize) -> Result<CpuTensor> {
        embedding::timestep_embedding(self, t, dim)
    }
}
