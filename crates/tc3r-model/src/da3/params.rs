//! The layers' parameters on the backend (linear, convolution, LayerNorm, vectors), read
//! shape-checked through a [`VarBuilder`], and the weight source over a tensor file.
//!
//! Matrices (linear and convolution weights) keep the file's dtype (f32, f16 or bf16: the
//! backend widens them exactly inside the GEMM); vectors (biases, norms, LayerScale) are
//! widened to f32 on upload.

use std::borrow::Cow;

use tc3r_gpu::{Act, Backend};
use tc3r_weights::{RawTensor, TensorSource};

use crate::error::Result;
use crate::source::{storable, LoraPair, Upload, VarBuilder, WeightSource};

/// A [`WeightSource`] over a tensor file (or any [`TensorSource`]), keys as stored.
pub struct FileSource<'a>(pub &'a dyn TensorSource);

impl WeightSource for FileSource<'_> {
    fn tensor(&self, key: &str) -> Result<RawTensor<'_>> {
        storable(self.0.raw(key)?)
    }
    fn contains(&self, key: &str) -> bool {
        self.0.index().get(key).is_some()
    }
    fn lora(&self, _key: &str) -> Result<Option<LoraPair<'_>>> {
        Ok(None)
    }
    fn release(&self, key: &str) {
        self.0.release(key)
    }
}

/// Rows `start..end` of a row-major matrix `[R, ...]` (any dtype), e.g. the q, k or v third of
/// a fused qkv weight.
pub fn rows(t: &RawTensor<'_>, start: usize, end: usize) -> RawTensor<'static> {
    let row: usize = t.shape[1..].iter().product::<usize>() * t.dtype.size();
    let mut shape = t.shape.clone();
    shape[0] = end - start;
    RawTensor {
        key: t.key.clone(),
        dtype: t.dtype,
        shape,
        bytes: Cow::Owned(t.bytes[start * row..end * row].to_vec()),
    }
}

/// Rows of several matrices stacked (`[R1 + R2 + .., K]`): CameraDec's three output layers as
/// one linear.
pub fn stack_rows(parts: &[RawTensor<'_>]) -> RawTensor<'static> {
    let mut shape = parts[0].shape.clone();
    shape[0] = parts.iter().map(|p| p.shape[0]).sum();
    RawTensor {
        key: parts[0].key.clone(),
        dtype: parts[0].dtype,
        shape,
        bytes: Cow::Owned(parts.iter().flat_map(|p| p.bytes.iter().copied()).collect()),
    }
}

/// Elements of `t` permuted as `perm` (output axis i = input axis `perm[i]`), any dtype.
pub fn permute_host(t: &RawTensor<'_>, perm: &[usize]) -> RawTensor<'static> {
    let es = t.dtype.size();
    let shape: Vec<usize> = perm.iter().map(|&p| t.shape[p]).collect();
    let mut in_strides = vec![1usize; t.shape.len()];
    for i in (0..t.shape.len().saturating_sub(1)).rev() {
        in_strides[i] = in_strides[i + 1] * t.shape[i + 1];
    }
    let n = t.numel();
    let mut out = Vec::with_capacity(n * es);
    let mut idx = vec![0usize; shape.len()];
    for _ in 0..n {
        let src: usize = idx.iter().zip(perm).map(|(&i, &p)| i * in_strides[p]).sum();
        out.extend_from_slice(&t.bytes[src * es..(src + 1) * es]);
        for ax in (0..shape.len()).rev() {
            idx[ax] += 1;
            if idx[ax] < shape[ax] {
                break;
            }
            idx[ax] = 0;
        }
    }
    RawTensor {
        key: t.key.clone(),
        dtype: t.dtype,
        shape,
        bytes: Cow::Owned(out),
    }
}

/// A vector parameter widened to f32 and uploaded.
pub fn vector<B: Backend>(be: &B, vb: &VarBuilder<'_>, name: &str, n: usize) -> Result<B::Tensor> {
    let t = vb.get(name, &[n])?;
    let out = t.upload_f32(be)?;
    vb.release(name);
    Ok(out)
}

/// A vector parameter as host f32 values.
pub fn host_f32(vb: &VarBuilder<'_>, name: &str, shape: &[usize]) -> Result<Vec<f32>> {
    Ok(vb.get(name, shape)?.to_f32_vec()?)
}

/// `y = x W^T + b`.
pub struct Linear<B: Backend> {
    pub w: B::Tensor,
    pub b: Option<B::Tensor>,
}

impl<B: Backend> Linear<B> {
    /// `name.weight` `[out, inp]` and `name.bias` `[out]`.
    pub fn load(be: &B, vb: &VarBuilder<'_>, name: &str, out: usize, inp: usize) -> Result<Self> {
        let w = vb.get(&format!("{name}.weight"), &[out, inp])?;
        let b = vb.get(&format!("{name}.bias"), &[out])?;
        let l = Self::from_host(be, &w, Some(&b))?;
        vb.release(&format!("{name}.weight"));
        vb.release(&format!("{name}.bias"));
        Ok(l)
    }

    /// A linear from host tensors (weights as stored, the bias widened).
    pub fn from_host(be: &B, w: &RawTensor<'_>, b: Option<&RawTensor<'_>>) -> Result<Self> {
        Ok(Linear {
            w: w.upload(be)?,
            b: b.map(|b| b.upload_f32(be)).transpose()?,
        })
    }

    pub fn run(&self, be: &B, x: &B::Tensor, act: Act) -> Result<B::Tensor> {
        Ok(be.linear(x, &self.w, self.b.as_ref(), act)?)
    }
}

/// A 2D convolution run at one stride.
pub struct Conv<B: Backend> {
    pub w: B::Tensor,
    pub b: Option<B::Tensor>,
    stride: usize,
    pad: usize,
}

impl<B: Backend> Conv<B> {
    /// `name.weight` `[out, inp, k, k]` (+ `name.bias` `[out]`), run with `stride` and a
    /// symmetric zero padding `pad`.
    #[allow(clippy::too_many_arguments)]
    pub fn load(
        be: &B,
        vb: &VarBuilder<'_>,
        name: &str,
        out: usize,
        inp: usize,
        k: usize,
        stride: usize,
        pad: usize,
        bias: bool,
    ) -> Result<Self> {
        let wkey = format!("{name}.weight");
        let w = vb.get(&wkey, &[out, inp, k, k])?;
        let w = be.upload_conv2d_weight(&w.shape, w.dtype, &w.bytes, stride)?;
        vb.release(&wkey);
        let b = if bias {
            Some(vector(be, vb, &format!("{name}.bias"), out)?)
        } else {
            None
        };
        Ok(Conv { w, b, stride, pad })
    }

    pub fn run(&self, be: &B, x: &B::Tensor) -> Result<B::Tensor> {
        let p = self.pad;
        Ok(be.conv2d(x, &self.w, self.b.as_ref(), self.stride, [p, p, p, p])?)
    }
}

/// LayerNorm with affine parameters.
pub struct Norm<B: Backend> {
    pub w: B::Tensor,
    pub b: B::Tensor,
    pub eps: f32,
}

impl<B: Backend> Norm<B> {
    /// `name.weight`, `name.bias` of `[n]`.
    pub fn load(be: &B, vb: &VarBuilder<'_>, name: &str, n: usize, eps: f64) -> Result<Self> {
        Ok(Norm {
            w: vector(be, vb, &format!("{name}.weight"), n)?,
            b: vector(be, vb, &format!("{name}.bias"), n)?,
            eps: eps as f32,
        })
    }

    /// Over the last axis of `x`.
    pub fn run(&self, be: &B, x: &B::Tensor) -> Result<B::Tensor> {
        Ok(be.layer_norm(x, Some(&self.w), Some(&self.b), self.eps)?)
    }
}
