//! Borrowed (or owned) tensor bytes with dtype and shape.

use std::borrow::Cow;

use crate::dtype::DType;
use crate::error::{fmt_shape, Result, WeightsError};

/// A tensor as stored: little-endian element bytes in row-major (C) order.
/// `bytes` borrows the memory map whenever possible.
#[derive(Debug, Clone, PartialEq)]
pub struct RawTensor<'a> {
    /// Full key of the tensor (for error messages).
    pub key: String,
    pub dtype: DType,
    pub shape: Vec<usize>,
    pub bytes: Cow<'a, [u8]>,
}

impl<'a> RawTensor<'a> {
    /// Number of elements (1 for a 0-d tensor).
    pub fn numel(&self) -> usize {
        self.shape.iter().product()
    }

    /// Detach from the file's memory map.
    pub fn into_owned(self) -> RawTensor<'static> {
        RawTensor {
            key: self.key,
            dtype: self.dtype,
            shape: self.shape,
            bytes: Cow::Owned(self.bytes.into_owned()),
        }
    }

    /// Build an owned f32 tensor.
    pub fn from_f32(key: impl Into<String>, shape: Vec<usize>, data: &[f32]) -> RawTensor<'static> {
        RawTensor {
            key: key.into(),
            dtype: DType::F32,
            shape,
            bytes: Cow::Owned(bytemuck::cast_slice(data).to_vec()),
        }
    }

    fn check_len(&self) -> Result<()> {
        let want = self.numel() * self.dtype.size();
        if self.bytes.len() != want {
            return Err(WeightsError::BadTensor {
                key: self.key.clone(),
                reason: format!(
                    "{} bytes for {} {} elements of shape {} (expected {want})",
                    self.bytes.len(),
                    self.numel(),
                    self.dtype,
                    fmt_shape(&self.shape)
                ),
            });
        }
        Ok(())
    }

    fn convert_err(&self, e: tc3r_dtype::DTypeError) -> WeightsError {
        WeightsError::BadTensor {
            key: self.key.clone(),
            reason: e.to_string(),
        }
    }

    /// Convert the elements to f32 (from F32, F16, BF16 or F64; F64 is rounded).
    pub fn to_f32_vec(&self) -> Result<Vec<f32>> {
        self.check_len()?;
        tc3r_dtype::to_f32_vec(self.dtype, &self.bytes).map_err(|e| self.convert_err(e))
    }

    /// Convert the elements to f64 (exact for F32/F16/BF16/F64).
    pub fn to_f64_vec(&self) -> Result<Vec<f64>> {
        self.check_len()?;
        tc3r_dtype::to_f64_vec(self.dtype, &self.bytes).map_err(|e| self.convert_err(e))
    }

    /// Re-encode the elements in another float dtype (F32, F16, BF16 or F64), rounding to
    /// nearest even. Returns the little-endian bytes.
    pub fn to_dtype_bytes(&self, dtype: DType) -> Result<Vec<u8>> {
        self.check_len()?;
        tc3r_dtype::convert(self.dtype, &self.bytes, dtype).map_err(|e| self.convert_err(e))
    }

    /// Same bytes, new shape with the same number of elements.
    pub fn reshape(self, shape: Vec<usize>) -> Result<RawTensor<'a>> {
        let n: usize = shape.iter().product();
        if n != self.numel() {
            return Err(WeightsError::BadTensor {
                key: self.key.clone(),
                reason: format!("cannot reshape {} to {}", fmt_shape(&self.shape), fmt_shape(&shape)),
            });
        }
        Ok(RawTensor { shape, ..self })
    }

    /// For a 5-D causal conv kernel `[O, C, kt, kh, kw]`: the last temporal slice
    /// `weight[:, :, kt-1]` as a new `[O, C, kh, kw]` tensor (what a one-frame causal conv uses).
    /// A 4-D tensor is returned unchanged (borrowed).
    pub fn causal_last_slice(&self) -> Result<RawTensor<'a>> {
        self.check_len()?;
        match self.shape.len() {
            4 => Ok(self.clone()),
            5 => {
                let [o, c, kt, kh, kw] = [
                    self.shape[0],
                    self.shape[1],
                    self.shape[2],
                    self.shape[3],
                    self.shape[4],
                ];
                if kt == 0 {
                    return Err(WeightsError::BadTensor {
                        key: self.key.clone(),
                        reason: "temporal kernel size 0".into(),
                    });
                }
                let es = self.dtype.size();
                let plane = kh * kw * es;
                let mut out = Vec::with_capacity(o * c * plane);
                for oc in 0..o * c {
                    let start = (oc * kt + (kt - 1)) * plane;
                    out.extend_from_slice(&self.bytes[start..start + plane]);
                }
                Ok(RawTensor {
                    key: self.key.clone(),
                    dtype: self.dtype,
                    shape: vec![o, c, kh, kw],
                    bytes: Cow::Owned(out),
                })
            }
            _ => Err(WeightsError::BadTensor {
                key: self.key.clone(),
                reason: format!(
                    "causal_last_slice needs a 4-D or 5-D kernel, found shape {}",
                    fmt_shape(&self.shape)
                ),
            }),
        }
    }

    /// Check the shape, naming the key and both shapes on mismatch.
    pub fn expect_shape(&self, expected: &[usize]) -> Result<()> {
        if self.shape != expected {
            return Err(WeightsError::ShapeMismatch {
                key: self.key.clone(),
                expected: expected.to_vec(),
                found: self.shape.clone(),
            });
        }
        Ok(())
    }
}

/// `W + scale * B @ A` in f32 with f64 accumulation, for a 2-D `W` `[out, in]`,
/// `A` `[r, in]`, `B` `[out, r]`. Meant for small models and tests; the runtime merges on the GPU.
pub fn merge_lora_f32(w: &RawTensor<'_>, a: &RawTensor<'_>, b: &RawTensor<'_>, scale: f32) -> Result<Vec<f32>> {
    if w.shape.len() != 2 || a.shape.len() != 2 || b.shape.len() != 2 {
        return Err(WeightsError::BadTensor {
            key: w.key.clone(),
            reason: format!(
                "LoRA merge needs 2-D tensors, found W {} A {} B {}",
                fmt_shape(&w.shape),
                fmt_shape(&a.shape),
                fmt_shape(&b.shape)
            ),
        });
    }
    let (o, i) = (w.shape[0], w.shape[1]);
    let r = a.shape[0];
    a.expect_shape(&[r, i])?;
    b.expect_shape(&[o, r])?;
    let wv = w.to_f32_vec()?;
    let av = a.to_f32_vec()?;
    let bv = b.to_f32_vec()?;
    let mut out = vec![0f32; o * i];
    let mut acc = vec![0f64; i];
    for row in 0..o {
        acc.iter_mut().for_each(|x| *x = 0.0);
        for k in 0..r {
            let bk = f64::from(bv[row * r + k]);
            if bk == 0.0 {
                continue;
            }
            let arow = &av[k * i..(k + 1) * i];
            for (x, &av) in acc.iter_mut().zip(arow) {
                *x += bk * f64::from(av);
            }
        }
        for col in 0..i {
            out[row * i + col] = (f64::from(wv[row * i + col]) + f64::from(scale) * acc[col]) as f32;
        }
    }
    Ok(out)
}
