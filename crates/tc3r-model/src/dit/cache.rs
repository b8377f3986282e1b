//! [`Dit`] to and from the merged-weights cache file ([`crate::merge_cache`]): every tensor
//! of the loaded DiT under a stable name, in its stored dtype.

use std::borrow::Cow;
use std::collections::BTreeMap;

use tc3r_gpu::{Backend, TensorLike};
use tc3r_weights::{verify_crc32, write_safetensors_streamed, RawTensor, TensorFile, TensorSpec};

use super::{Block, Dit, DitConfig, Linear, WeightsMode, BLOCK_TENSORS};
use crate::dit::Activations;
use crate::error::{ModelError, Result};
use crate::merge_cache::{MergeCache, CACHE_FORMAT, META_FORMAT, META_KEY};
use crate::source::Upload;

/// The names of a block's tensors in the cache, in [`Block::tensors`] order.
const BLOCK_TENSOR_NAMES: [&str; BLOCK_TENSORS] = [
    "shift1",
    "scale1",
    "gate1",
    "shift2",
    "scale2",
    "gate2",
    "q.w",
    "q.b",
    "k.w",
    "k.b",
    "v.w",
    "v.b",
    "o.w",
    "o.b",
    "norm_q",
    "norm_k",
    "norm3.w",
    "norm3.b",
    "cross_q.w",
    "cross_q.b",
    "cross_norm_q",
    "cross_o.w",
    "cross_o.b",
    "cross_k_context",
    "cross_v_context",
    "ffn0.w",
    "ffn0.b",
    "ffn2.w",
    "ffn2.b",
];

/// The tensors outside the blocks, in [`Dit::outer_tensors`] order.
const OUTER_NAMES: [&str; 9] = [
    "patch.w",
    "patch.b",
    "head.w",
    "head.b",
    "head_shift",
    "head_scale",
    "time_embedding",
    "t_mod",
    "context",
];

/// A cached tensor's source while writing.
enum Held<'a, T> {
    Device(&'a T),
    Host(&'a RawTensor<'static>),
}

impl<B: Backend> Dit<B> {
    fn outer_tensors(&self) -> [&B::Tensor; 9] {
        [
            &self.patch.w,
            &self.patch.b,
            &self.head.w,
            &self.head.b,
            &self.head_shift,
            &self.head_scale,
            &self.time_embedding,
            &self.t_mod,
            &self.context,
        ]
    }

    /// Write every tensor of this DiT to `cache.path` (atomically, with `cache.key` and a
    /// CRC-32 of each tensor in the header), reading the resident tensors back from the device
    /// one at a time.
    pub fn write_cache(&self, be: &B, cache: &MergeCache) -> Result<()> {
        let mut held: Vec<(String, Held<'_, B::Tensor>)> = OUTER_NAMES
            .iter()
            .zip(self.outer_tensors())
            .map(|(n, t)| (n.to_string(), Held::Device(t)))
            .collect();
        for (i, b) in self.blocks.iter().enumerate() {
            for (n, t) in BLOCK_TENSOR_NAMES.iter().zip(b.tensors()) {
                held.push((format!("blocks.{i}.{n}"), Held::Device(t)));
            }
        }
        for (i, b) in self.host_blocks.iter().enumerate() {
            for (n, t) in BLOCK_TENSOR_NAMES.iter().zip(b) {
                held.push((format!("blocks.{i}.{n}"), Held::Host(t)));
            }
        }
        let specs: Vec<TensorSpec> = held
            .iter()
            .map(|(key, t)| {
                let (dtype, shape) = match t {
                    Held::Device(t) => (t.dtype(), t.shape().to_vec()),
                    Held::Host(t) => (t.dtype, t.shape.clone()),
                };
                TensorSpec {
                    key: key.clone(),
                    dtype,
                    shape,
                }
            })
            .collect();
        let meta = BTreeMap::from([
            (META_FORMAT.to_string(), CACHE_FORMAT.to_string()),
            (META_KEY.to_string(), cache.key.clone()),
            ("layers".to_string(), self.cfg.num_layers.to_string()),
        ]);
        if let Some(dir) = cache.path.parent() {
            std::fs::create_dir_all(dir)
                .map_err(|e| ModelError::Weights(format!("creating the cache folder {}: {e}", dir.display())))?;
        }
        let mut bytes = |i: usize| -> tc3r_weights::Result<Cow<'_, [u8]>> {
            match &held[i].1 {
                Held::Host(t) => Ok(Cow::Borrowed(&t.bytes[..])),
                Held::Device(t) => {
                    be.download_raw(t)
                        .map(Cow::Owned)
                        .map_err(|e| tc3r_weights::WeightsError::BadTensor {
                            key: held[i].0.clone(),
                            reason: format!("reading it back from the device: {e}"),
                        })
                }
            }
        };
        write_safetensors_streamed(&cache.path, &specs, &meta, &mut bytes)?;
        Ok(())
    }

    /// The DiT of a valid cache file, its blocks kept as `mode` says. Errors (the file is
    /// then to be rebuilt) when the file is missing, truncated, made for another key or format,
    /// fails a checksum, or lacks a tensor or holds one of the wrong shape for `cfg`.
    pub fn load_cache(be: &B, cfg: &DitConfig, cache: &MergeCache, mode: WeightsMode) -> Result<Dit<B>> {
        let f = TensorFile::open(&cache.path)?;
        let meta = f.metadata();
        let bad = |what: String| ModelError::Weights(format!("{}: {what}", cache.path.display()));
        if meta.get(META_FORMAT).map(String::as_str) != Some(CACHE_FORMAT) {
            return Err(bad(format!("format {:?}, not {CACHE_FORMAT:?}", meta.get(META_FORMAT))));
        }
        if meta.get(META_KEY) != Some(&cache.key) {
            return Err(bad(
                "made from other weights, settings or backend (its key differs)".into()
            ));
        }
        verify_crc32(&f)?;
        let context_len = f.info("context").map_or(0, |i| i.shape.first().copied().unwrap_or(0));
        let expected = |name: &str| expected_shape(cfg, context_len, name);
        let get = |key: &str, name: &str| -> Result<RawTensor<'_>> {
            let t = f.tensor(key)?;
            let want = expected(name);
            if t.shape != want {
                return Err(ModelError::WeightShape {
                    key: format!("{} (cache {})", key, cache.path.display()),
                    expected: want,
                    found: t.shape,
                });
            }
            Ok(t)
        };
        let up = |key: &str| -> Result<B::Tensor> { get(key, key)?.upload(be) };
        let n_expected = OUTER_NAMES.len() + cfg.num_layers * BLOCK_TENSORS;
        if f.index().len() != n_expected {
            return Err(bad(format!(
                "{} tensors, expected {n_expected} for {} layers",
                f.index().len(),
                cfg.num_layers
            )));
        }
        let mut blocks = Vec::new();
        let mut host_blocks = Vec::new();
        for i in 0..cfg.num_layers {
            let tensors = BLOCK_TENSOR_NAMES
                .iter()
                .map(|n| get(&format!("blocks.{i}.{n}"), n))
                .collect::<Result<Vec<_>>>()?;
            match mode {
                WeightsMode::Resident => {
                    let up = tensors.iter().map(|t| t.upload(be)).collect::<Result<Vec<_>>>()?;
                    let arr: [B::Tensor; BLOCK_TENSORS] =
                        up.try_into().map_err(|_| bad("a block without its tensors".into()))?;
                    blocks.push(Block::from_tensors(arr));
                }
                WeightsMode::Streamed => host_blocks.push(tensors.into_iter().map(RawTensor::into_owned).collect()),
            }
        }
        let dit = Dit {
            cfg: cfg.clone(),
            patch: Linear {
                w: up("patch.w")?,
                b: up("patch.b")?,
            },
            blocks,
            host_blocks,
            head: Linear {
                w: up("head.w")?,
                b: up("head.b")?,
            },
            head_shift: up("head_shift")?,
            head_scale: up("head_scale")?,
            activations: Activations::F32,
            time_embedding: up("time_embedding")?,
            t_mod: up("t_mod")?,
            context: up("context")?,
        };
        be.flush()?;
        Ok(dit)
    }
}

/// The shape a cached tensor must have for `cfg` (`context_len`: the null context's rows).
fn expected_shape(cfg: &DitConfig, context_len: usize, name: &str) -> Vec<usize> {
    let (d, f) = (cfg.dim, cfg.ffn_dim);
    match name {
        "patch.w" => vec![d, cfg.in_dim * 4],
        "head.w" => vec![cfg.out_dim * 4, d],
        "head.b" => vec![cfg.out_dim * 4],
        "t_mod" => vec![6, d],
        "context" => vec![context_len, d],
        "cross_k_context" | "cross_v_context" => vec![1, context_len, cfg.num_heads, cfg.head_dim],
        "ffn0.w" => vec![f, d],
        "ffn0.b" => vec![f],
        "ffn2.w" => vec![d, f],
        n if n.ends_with(".w") && !n.starts_with("norm3") => vec![d, d],
        _ => vec![d],
    }
}
