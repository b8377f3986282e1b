//! What the networks read their weights from: the one source trait, [`WeightSource`]
//! (key -> host tensor, a [`RawTensor`], with the LoRA pair to merge), and the one way to scope it by a key
//! prefix, [`VarBuilder`] (in the spirit of candle's: `vb.pp("blocks").pp(0)`, shape-checked
//! reads). The checkpoint ([`crate::checkpoint::Weights`]) implements the trait for the
//! released files; tests may implement it over anything.

use tc3r_gpu::{Backend, DType};
use tc3r_weights::{merge_lora_f32, RawTensor};

use crate::error::{ModelError, Result};

/// A stored tensor as a backend can hold it: f32, f16 and bf16 as stored (bytes still
/// borrowed), f64 narrowed to f32; other dtypes are refused, naming the key.
pub fn storable(t: RawTensor<'_>) -> Result<RawTensor<'_>> {
    match t.dtype {
        DType::F32 | DType::F16 | DType::BF16 => Ok(t),
        DType::F64 => Ok(RawTensor::from_f32(t.key.clone(), t.shape.clone(), &t.to_f32_vec()?)),
        other => Err(ModelError::Weights(format!(
            "tensor `{}` has dtype {other:?}; weights must be floating point",
            t.key
        ))),
    }
}

/// Uploading a host tensor ([`RawTensor`], the workspace's one host tensor) to a backend.
pub trait Upload {
    /// Upload as stored (f16/bf16 stay two bytes an element).
    fn upload<B: Backend>(&self, be: &B) -> Result<B::Tensor>;
    /// Upload widened to f32 (for vectors used by elementwise ops).
    fn upload_f32<B: Backend>(&self, be: &B) -> Result<B::Tensor>;
    /// The stored form, borrowed, as the backend's host-operand ops take it.
    fn stored(&self) -> tc3r_gpu::Stored<'_>;
}

impl Upload for RawTensor<'_> {
    fn upload<B: Backend>(&self, be: &B) -> Result<B::Tensor> {
        Ok(be.upload_raw(&self.shape, self.dtype, &self.bytes)?)
    }
    fn upload_f32<B: Backend>(&self, be: &B) -> Result<B::Tensor> {
        Ok(be.upload(&self.shape, &self.to_f32_vec()?)?)
    }
    fn stored(&self) -> tc3r_gpu::Stored<'_> {
        tc3r_gpu::Stored {
            shape: &self.shape,
            dtype: self.dtype,
            bytes: &self.bytes,
        }
    }
}

/// A LoRA pair for one linear weight: `W + scale * B A`.
#[derive(Clone, Debug)]
pub struct LoraPair<'a> {
    pub a: RawTensor<'a>,
    pub b: RawTensor<'a>,
    pub scale: f32,
}

/// Where a network's weights come from, by canonical key (Wan layout for the DiT,
/// `encoder.conv1.weight`-style keys for a VAE).
pub trait WeightSource {
    /// The tensor under `key`; must exist.
    fn tensor(&self, key: &str) -> Result<RawTensor<'_>>;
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

/// Fetch `key` and check its shape (size-1 axes are not ignored: shapes must match).
/// [`VarBuilder::get`] is this under its prefix.
pub fn expect<'a, S: WeightSource + ?Sized>(src: &'a S, key: &str, shape: &[usize]) -> Result<RawTensor<'a>> {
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
pub fn expect_numel<'a, S: WeightSource + ?Sized>(src: &'a S, key: &str, shape: &[usize]) -> Result<RawTensor<'a>> {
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

/// A prefix-scoped, shape-checking view of a [`WeightSource`]: `vb.pp("blocks").pp(0)`
/// addresses `blocks.0.*`. Cheap to clone. It is itself a [`WeightSource`] (keys relative
/// to its prefix), so a network loader takes `&dyn WeightSource` and is handed a view.
#[derive(Clone)]
pub struct VarBuilder<'a> {
    src: &'a dyn WeightSource,
    prefix: String,
}

impl<'a> VarBuilder<'a> {
    /// The whole of `src`, no prefix.
    pub fn new(src: &'a dyn WeightSource) -> VarBuilder<'a> {
        VarBuilder {
            src,
            prefix: String::new(),
        }
    }

    /// Push a prefix: `vb.pp("blocks").pp(0)` addresses `blocks.0.*`.
    pub fn pp(&self, s: impl ToString) -> VarBuilder<'a> {
        VarBuilder {
            src: self.src,
            prefix: self.full_key(&s.to_string()),
        }
    }

    /// The prefix, without the trailing dot (empty at the root).
    pub fn prefix(&self) -> &str {
        &self.prefix
    }

    /// The key of `name` under this prefix, in the underlying source.
    pub fn full_key(&self, name: &str) -> String {
        if self.prefix.is_empty() {
            name.to_string()
        } else {
            format!("{}.{name}", self.prefix)
        }
    }

    /// Whether the source has `name` under this prefix.
    pub fn contains(&self, name: &str) -> bool {
        self.src.contains(&self.full_key(name))
    }

    /// The tensor `name`, whatever its shape.
    pub fn get_unchecked(&self, name: &str) -> Result<RawTensor<'a>> {
        self.src.tensor(&self.full_key(name))
    }

    /// The tensor `name`, checked against `shape`. For a weight with a LoRA pair this is
    /// the *unmerged* base weight; see [`Self::lora`].
    pub fn get(&self, name: &str, shape: &[usize]) -> Result<RawTensor<'a>> {
        expect(self.src, &self.full_key(name), shape)
    }

    /// The tensor `name` with any shape of `shape`'s element count, reshaped to `shape`
    /// (e.g. `[C, 1, 1, 1]` gammas as `[C]`).
    pub fn get_numel(&self, name: &str, shape: &[usize]) -> Result<RawTensor<'a>> {
        expect_numel(self.src, &self.full_key(name), shape)
    }

    /// A 2-D conv kernel `[O, C, kh, kw]` for one frame: a causal 3-D kernel
    /// `[O, C, kt, kh, kw]` gives its last temporal slice, a 2-D kernel comes as stored.
    pub fn get_conv2d(&self, name: &str, shape: &[usize; 4]) -> Result<RawTensor<'static>> {
        let key = self.full_key(name);
        let t = self.src.tensor(&key)?;
        let s = &t.shape;
        let found4: Vec<usize> = match s.len() {
            5 => vec![s[0], s[1], s[3], s[4]],
            _ => s.clone(),
        };
        if found4 != shape {
            return Err(ModelError::WeightShape {
                key,
                expected: shape.to_vec(),
                found: t.shape.clone(),
            });
        }
        // the checked slicing of the file-format crate: a kernel whose bytes do not match
        // its shape, or with a temporal size 0, is an error, not a panic
        Ok(t.causal_last_slice()?.into_owned())
    }

    /// The LoRA pair to merge into `name`, if any.
    pub fn lora(&self, name: &str) -> Result<Option<LoraPair<'a>>> {
        self.src.lora(&self.full_key(name))
    }

    /// Hint that `name` (and its LoRA pair) has been uploaded; see [`WeightSource::release`].
    pub fn release(&self, name: &str) {
        self.src.release(&self.full_key(name))
    }

    /// The weight with its LoRA pair merged on the CPU (`W + scale * B @ A`, f64
    /// accumulation), as f32, checked against `shape`. Fine for small models and tests; the
    /// runtime merges on the device.
    pub fn get_merged_f32(&self, name: &str, shape: &[usize]) -> Result<Vec<f32>> {
        let w = self.get(name, shape)?;
        Ok(match self.lora(name)? {
            None => w.to_f32_vec()?,
            Some(l) => merge_lora_f32(&w, &l.a, &l.b, l.scale)?,
        })
    }
}

impl WeightSource for VarBuilder<'_> {
    fn tensor(&self, key: &str) -> Result<RawTensor<'_>> {
        self.get_unchecked(key)
    }
    fn contains(&self, key: &str) -> bool {
        VarBuilder::contains(self, key)
    }
    fn lora(&self, key: &str) -> Result<Option<LoraPair<'_>>> {
        VarBuilder::lora(self, key)
    }
    fn release(&self, key: &str) {
        VarBuilder::release(self, key)
    }
}
