//! The null text context: the umT5 encoder run on the empty prompt (docs/model.md §8).
//!
//! The empty prompt is the single EOS token (id 1) followed by padding. The official
//! pipeline keeps only the first row of the encoder output and zeroes the rest, so only
//! one token goes through the encoder: a single token attends to itself alone (softmax
//! of one logit is 1, relative position bias irrelevant), so attention reduces to
//! `o(v(x))`. Per block: `x += o(v(rms(x, norm1)))`, `x += fc2(fc1(y) * gelu_tanh(gate(y)))`
//! with `y = rms(x, norm2)`; then the final `rms(x, norm)`. T5 RMSNorm: no mean
//! subtraction, eps 1e-6.
//!
//! This is matrix-vector work, done on the CPU in f64 straight from the stored (bf16) bytes,
//! without widening whole matrices: seconds even for umT5-XXL.

use std::collections::HashMap;
use std::path::Path;

use tc3r_weights::{write_safetensors_f32, MemorySource, PthFile, RawTensor, TensorFile, TensorSource, WeightsError};

/// Token id of EOS in the umT5 vocabulary.
pub const EOS_ID: usize = 1;
/// RMSNorm epsilon of T5.
pub const T5_EPS: f64 = 1e-6;
/// Name of the tensor in the written safetensors file.
pub const NULL_CONTEXT_KEY: &str = "null_context";

/// Errors of the null-context computation.
#[derive(Debug, thiserror::Error)]
pub enum T5Error {
    #[error(transparent)]
    Weights(#[from] WeightsError),
    #[error("T5 weights: missing tensor `{key}`")]
    Missing { key: String },
    #[error("T5 weights: tensor `{key}`: expected shape {expected:?}, found {found:?}")]
    Shape {
        key: String,
        expected: Vec<usize>,
        found: Vec<usize>,
    },
    #[error("T5 weights: {0}")]
    Invalid(String),
}

type Result<T, E = T5Error> = std::result::Result<T, E>;

/// Read access to a umT5 encoder state dict (`token_embedding.weight`, `blocks.N.*`, `norm.weight`).
pub trait T5Weights {
    /// The tensor under `key`, or `None` when absent.
    fn t5_tensor(&self, key: &str) -> Result<Option<RawTensor<'_>>>;
    /// All keys.
    fn t5_keys(&self) -> Vec<String>;
}

macro_rules! impl_t5_for_source {
    ($($t:ty),*) => {$(
        impl T5Weights for $t {
            fn t5_tensor(&self, key: &str) -> Result<Option<RawTensor<'_>>> {
                if self.index().get(key).is_none() {
                    return Ok(None);
                }
                Ok(Some(self.raw(key)?))
            }
            fn t5_keys(&self) -> Vec<String> {
                self.index().keys().map(str::to_string).collect()
            }
        }
    )*};
}
impl_t5_for_source!(PthFile, TensorFile, MemorySource);

/// Plain f32 tensors: key -> (shape, row-major values).
impl T5Weights for HashMap<String, (Vec<usize>, Vec<f32>)> {
    fn t5_tensor(&self, key: &str) -> Result<Option<RawTensor<'_>>> {
        Ok(self
            .get(key)
            .map(|(shape, data)| RawTensor::from_f32(key, shape.clone(), data)))
    }
    fn t5_keys(&self) -> Vec<String> {
        self.keys().cloned().collect()
    }
}

fn need<'a>(w: &'a impl T5Weights, key: &str) -> Result<RawTensor<'a>> {
    w.t5_tensor(key)?
        .ok_or_else(|| T5Error::Missing { key: key.to_string() })
}

fn need_shape<'a>(w: &'a impl T5Weights, key: &str, shape: &[usize]) -> Result<RawTensor<'a>> {
    let t = need(w, key)?;
    if t.shape != shape {
        return Err(T5Error::Shape {
            key: key.to_string(),
            expected: shape.to_vec(),
            found: t.shape.clone(),
        });
    }
    Ok(t)
}

/// Check that `t` holds whole float elements for its shape.
fn check(t: &RawTensor<'_>) -> Result<()> {
    let want = t.numel() * t.dtype.size();
    if t.bytes.len() != want {
        return Err(T5Error::Invalid(format!(
            "tensor `{}`: {} bytes, expected {want}",
            t.key,
            t.bytes.len()
        )));
    }
    if !t.dtype.is_float() {
        return Err(T5Error::Invalid(format!(
            "tensor `{}`: dtype {} is not a float type",
            t.key, t.dtype
        )));
    }
    Ok(())
}

/// Row `r` of a 2-D tensor widened to f64 (only that row: whole matrices are never widened).
fn row(t: &RawTensor<'_>, r: usize) -> Result<Vec<f64>> {
    check(t)?;
    let rb = t.shape[1] * t.dtype.size();
    tc3r_dtype::to_f64_vec(t.dtype, &t.bytes[r * rb..(r + 1) * rb])
        .map_err(|e| T5Error::Invalid(format!("tensor `{}`: {e}", t.key)))
}

/// `W x` for `W` `[out, in]`, f64 accumulation.
fn matvec(w: &RawTensor<'_>, x: &[f64]) -> Result<Vec<f64>> {
    let (out, inp) = (w.shape[0], w.shape[1]);
    if inp != x.len() {
        return Err(T5Error::Invalid(format!(
            "tensor `{}` has {inp} columns for a vector of {}",
            w.key,
            x.len()
        )));
    }
    (0..out)
        .map(|r| Ok(row(w, r)?.iter().zip(x).map(|(a, xi)| a * xi).sum()))
        .collect()
}

fn rms(x: &[f64], w: &RawTensor<'_>) -> Result<Vec<f64>> {
    check(w)?;
    let g = w.to_f64_vec()?;
    let ms = x.iter().map(|v| v * v).sum::<f64>() / x.len() as f64;
    let s = 1.0 / (ms + T5_EPS).sqrt();
    Ok(x.iter().zip(&g).map(|(v, g)| v * s * g).collect())
}

fn gelu_tanh(x: f64) -> f64 {
    let c = (2.0 / std::f64::consts::PI).sqrt();
    0.5 * x * (1.0 + (c * (x + 0.044715 * x * x * x)).tanh())
}

/// Number of encoder blocks: `blocks.N.norm1.weight` for N = 0.. (must be contiguous).
fn num_layers(w: &impl T5Weights) -> Result<usize> {
    let mut ids: Vec<usize> = w
        .t5_keys()
        .iter()
        .filter_map(|k| k.strip_prefix("blocks.")?.split('.').next()?.parse().ok())
        .collect();
    ids.sort_unstable();
    ids.dedup();
    if ids.is_empty() {
        return Err(T5Error::Invalid("no `blocks.N.*` tensors".into()));
    }
    if ids.iter().enumerate().any(|(i, &n)| i != n) {
        return Err(T5Error::Invalid(format!(
            "block indices are not contiguous from 0: {ids:?}"
        )));
    }
    Ok(ids.len())
}

/// The null context `(text_len x dim, row-major f32; row 0 = encoder output of EOS, rest 0)`
/// and its shape.
pub fn null_context(w: &impl T5Weights, text_len: usize) -> Result<(Vec<f32>, [usize; 2])> {
    null_context_for_token(w, text_len, EOS_ID)
}

/// [`null_context`] with another first token id.
pub fn null_context_for_token(w: &impl T5Weights, text_len: usize, token: usize) -> Result<(Vec<f32>, [usize; 2])> {
    if text_len == 0 {
        return Err(T5Error::Invalid("text_len must be at least 1".into()));
    }
    let emb = need(w, "token_embedding.weight")?;
    if emb.shape.len() != 2 || token >= emb.shape[0] {
        return Err(T5Error::Invalid(format!(
            "token_embedding.weight has shape {:?}; token {token} out of range",
            emb.shape
        )));
    }
    let dim = emb.shape[1];
    let mut x = row(&emb, token)?;
    for i in 0..num_layers(w)? {
        let p = format!("blocks.{i}.");
        let y = rms(&x, &need_shape(w, &format!("{p}norm1.weight"), &[dim])?)?;
        let v = need(w, &format!("{p}attn.v.weight"))?;
        let dim_attn = v.shape[0];
        let v = need_shape(w, &format!("{p}attn.v.weight"), &[dim_attn, dim])?;
        let o = need_shape(w, &format!("{p}attn.o.weight"), &[dim, dim_attn])?;
        let a = matvec(&o, &matvec(&v, &y)?)?;
        x.iter_mut().zip(&a).for_each(|(x, a)| *x += a);
        let y = rms(&x, &need_shape(w, &format!("{p}norm2.weight"), &[dim])?)?;
        let fc1 = need(w, &format!("{p}ffn.fc1.weight"))?;
        let ffn = fc1.shape[0];
        let fc1 = need_shape(w, &format!("{p}ffn.fc1.weight"), &[ffn, dim])?;
        let gate = need_shape(w, &format!("{p}ffn.gate.0.weight"), &[ffn, dim])?;
        let fc2 = need_shape(w, &format!("{p}ffn.fc2.weight"), &[dim, ffn])?;
        let h1 = matvec(&fc1, &y)?;
        let g = matvec(&gate, &y)?;
        let h: Vec<f64> = h1.iter().zip(&g).map(|(a, g)| a * gelu_tanh(*g)).collect();
        let f = matvec(&fc2, &h)?;
        x.iter_mut().zip(&f).for_each(|(x, f)| *x += f);
    }
    let out0 = rms(&x, &need_shape(w, "norm.weight", &[dim])?)?;
    let mut out = vec![0f32; text_len * dim];
    for (o, v) in out.iter_mut().zip(&out0) {
        *o = *v as f32;
    }
    Ok((out, [text_len, dim]))
}

/// Read a torch `.pth` umT5 encoder (e.g. `models_t5_umt5-xxl-enc-bf16.pth`) and compute
/// the null context.
pub fn null_context_from_pth(path: &Path, text_len: usize) -> Result<(Vec<f32>, [usize; 2])> {
    let f = PthFile::open(path)?;
    null_context(&f, text_len)
}

/// Write the null context as a safetensors file with one f32 tensor `null_context`.
pub fn write_null_context(path: &Path, data: &[f32], shape: [usize; 2]) -> Result<()> {
    if data.len() != shape[0] * shape[1] {
        return Err(T5Error::Invalid(format!("{} values for shape {shape:?}", data.len())));
    }
    write_safetensors_f32(path, &[(NULL_CONTEXT_KEY, &shape, data)])?;
    Ok(())
}
