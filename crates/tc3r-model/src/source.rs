//! What the networks read their weights from: a key -> host tensor source, scoped by prefix.
//! The checkpoint loader ([`crate::checkpoint`]) implements it for the released files; tests may
//! implement it over anything.

use std::borrow::Cow;

use tc3r_gpu::{Backend, DType};

use crate::error::{ModelError, Result};

/// A weight tensor in host memory (usually borrowed from a memory map).
#[derive(Clone, Debug)]
pub struct HostTensor<'a> {
    pub dtype: DType,
    pub shape: Vec<usize>,
    pub bytes: Cow<'a, [u8]>,
}

impl HostTensor<'_> {
    /// Values widened to f32.
    pub fn to_f32(&self) -> Result<Vec<f32>> {
        tc3r_dtype::to_f32_vec(self.dtype, &self.bytes)
            .map_err(|e| ModelError::Weights(format!("tensor of shape {:?}: {e}", self.shape)))
    }

    /// An owned f32 tensor.
    pub fn from_f32(shape: Vec<usize>, data: &[f32]) -> HostTensor<'static> {
        HostTensor {
            dtype: DType::F32,
            shape,
            bytes: Cow::Owned(bytemuck::cast_slice(data).to_vec()),
        }
    }

    /// Upload as is (keeping f16/bf16 storage).
    pub fn upload<B: Backend>(&self, be: &B) -> Result<B::Tensor> {
        Ok(be.upload_raw(&self.shape, self.dtype, &self.bytes)?)
    }

    /// Upload widened to f32 (for vectors used by elementwise ops).
    pub fn upload_f32<B: Backend>(&self, be: &B) -> Result<B::Tensor> {
        Ok(be.upload(&self.shape, &self.to_f32()?)?)
    }

    /// For a causal 3D kernel `[O, C, kt, kh, kw]`, the last temporal slice `[O, C, kh, kw]`
    /// (what a single frame with zero causal padding sees). 4D kernels pass through.
    pub fn last_temporal_slice(&self) -> HostTensor<'static> {
        if self.shape.len() != 5 {
            return HostTensor {
                dtype: self.dtype,
                shape: self.shape.clone(),
                bytes: Cow::Owned(self.bytes.to_vec()),
            };
        }
        let (o, c, kt, kh, kw) = (
            self.shape[0],
            self.shape[1],
            self.shape[2],
            self.shape[3],
            self.shape[4],
        );
        let es = self.dtype.size();
        let plane = kh * kw * es;
        let mut out = Vec::with_capacity(o * c * plane);
        for oc in 0..o * c {
            let start = (oc * kt + kt - 1) * plane;
            out.extend_from_slice(&self.bytes[start..start + plane]);
        }
        HostTensor {
            dtype: self.dtype,
            shape: vec![o, c, kh, kw],
            bytes: Cow::Owned(out),
        }
    }
}

/// A LoRA pair for one linear weight: `W + scale * B A`.
#[derive(Clone, Debug)]
pub struct LoraPair<'a> {
    pub a: HostTensor<'a>,
    pub b: HostTensor<'a>,
    pub scale: f32,
}

/// Where a network's weights come from, by canonical key (Wan layout for the DiT,
/// `encoder.conv1.weight`-style keys for a VAE).
pub trait WeightSource {
    /// The tensor under `key`; must exist.
    fn tensor(&self, key: &str) -> Result<HostTensor<'_>>;
    /// Whether `key` exists.
    fn contains(&self, key: &str) -> bool;
    /// The LoRA pair to merge into `key`, if any.
    fn lora(&self, key: &str) -> Result<Option<LoraPair<'_>>> {
        let _ = key;
        Ok(None)
    }
    /// Hint that `key` and its LoRA pair have been uploaded, so a memory-mapped source may
    /// drop their pages (host memory then stays near what is being uploaded). Default: nothing.
    fn release(&self, key: &str) {
        let _ = key;
    }
}

/// Fetch `key` and check its shape (ignoring size-1 axes is NOT done: shapes must match).
pub fn expect<'a, S: WeightSource + ?Sized>(src: &'a S, key: &str, shape: &[usize]) -> Result<HostTensor<'a>> {
    let t = src.tensor(key)?;
    if t.shape != shape {
        return Err(ModelError::WeightShape {
            key: key.to_string(),
            expected: shape.to_vec(),
            found: t.shape.clone(),
        });
    }
    Ok(t)
}

/// Fetch `key`, accepting any shape with the expected element count (e.g. `[C,1,1,1]` gammas as `[C]`).
pub fn expect_numel<'a, S: WeightSource + ?Sized>(src: &'a S, key: &str, shape: &[usize]) -> Result<HostTensor<'a>> {
    let mut t = src.tensor(key)?;
    let want: usize = shape.iter().product();
    if t.shape.iter().product::<usize>() != want {
        return Err(ModelError::WeightShape {
            key: key.to_string(),
            expected: shape.to_vec(),
            found: t.shape.clone(),
        });
    }
    t.shape = shape.to_vec();
    Ok(t)
}

/// A source seen through a key prefix.
pub struct Prefixed<'s, S: ?Sized> {
    pub inner: &'s S,
    pub prefix: String,
}

impl<S: WeightSource + ?Sized> WeightSource for Prefixed<'_, S> {
    fn tensor(&self, key: &str) -> Result<HostTensor<'_>> {
        self.inner.tensor(&format!("{}{key}", self.prefix))
    }
    fn contains(&self, key: &str) -> bool {
        self.inner.contains(&format!("{}{key}", self.prefix))
    }
    fn lora(&self, key: &str) -> Result<Option<LoraPair<'_>>> {
        self.inner.lora(&format!("{}{key}", self.prefix))
    }
    fn release(&self, key: &str) {
        self.inner.release(&format!("{}{key}", self.prefix))
    }
}
