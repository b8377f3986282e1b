//! The loader the model crate uses: a validated plan plus the open files, and
//! prefix-scoped views in the spirit of candle's `VarBuilder`.

use std::path::Path;

use tc3r_weights::{fmt_shape, merge_lora_f32, RawTensor, TensorFile, TensorSource, WeightsError};

use super::config::{Config, ModelConfig};
use super::error::{CheckpointError, Result};
use super::keys::VaeRole;
use super::plan::{plan, FileRole, ModelPlan, SourceRef};
use super::vae_layout::VaeTensorKind;

/// A validated plan with its two sources (base DiT, TrackCraft3R checkpoint).
pub struct Weights {
    plan: ModelPlan,
    base: Box<dyn TensorSource + Send + Sync>,
    ckpt: Box<dyn TensorSource + Send + Sync>,
}

impl std::fmt::Debug for Weights {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Weights")
            .field("base", &self.base.path())
            .field("ckpt", &self.ckpt.path())
            .finish()
    }
}

impl Weights {
    /// Memory-map both safetensors files and plan (validates everything; reads no weights).
    pub fn open(base: impl AsRef<Path>, ckpt: impl AsRef<Path>, config: Option<&Config>) -> Result<Weights> {
        let b = TensorFile::open(base)?;
        let c = TensorFile::open(ckpt)?;
        Self::from_sources(Box::new(b), Box::new(c), config)
    }

    /// Plan over arbitrary sources.
    pub fn from_sources(
        base: Box<dyn TensorSource + Send + Sync>,
        ckpt: Box<dyn TensorSource + Send + Sync>,
        config: Option<&Config>,
    ) -> Result<Weights> {
        let plan = plan(base.index(), ckpt.index(), config)?;
        Ok(Weights { plan, base, ckpt })
    }

    pub fn plan(&self) -> &ModelPlan {
        &self.plan
    }

    pub fn config(&self) -> &ModelConfig {
        &self.plan.config
    }

    /// View over the DiT tensors (canonical Wan keys, e.g. `blocks.0.self_attn.q.weight`).
    pub fn dit(&self) -> VarBuilder<'_> {
        VarBuilder {
            w: self,
            scope: Scope::Dit,
            prefix: String::new(),
        }
    }

    /// View over one VAE (keys without prefix, e.g. `encoder.conv1.weight`).
    pub fn vae(&self, role: VaeRole) -> VarBuilder<'_> {
        VarBuilder {
            w: self,
            scope: Scope::Vae(role),
            prefix: String::new(),
        }
    }

    fn source_of(&self, src: &SourceRef) -> &dyn TensorSource {
        match src.file {
            FileRole::Base => self.base.as_ref(),
            FileRole::Checkpoint => self.ckpt.as_ref(),
        }
    }

    fn read(&self, src: &SourceRef) -> Result<RawTensor<'_>> {
        let s: &dyn TensorSource = match src.file {
            FileRole::Base => self.base.as_ref(),
            FileRole::Checkpoint => self.ckpt.as_ref(),
        };
        let t = s.raw(&src.key)?;
        if t.shape != src.shape || t.dtype != src.dtype {
            return Err(WeightsError::BadTensor {
                key: src.key.clone(),
                reason: format!(
                    "{}: file has {} {}, the plan {} {} (file changed since planning?)",
                    s.path().display(),
                    t.dtype,
                    fmt_shape(&t.shape),
                    src.dtype,
                    fmt_shape(&src.shape)
                ),
            }
            .into());
        }
        Ok(t)
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Scope {
    Dit,
    Vae(VaeRole),
}

/// A LoRA pair for one weight: `W' = W + scale * B @ A`.
#[derive(Debug, Clone)]
pub struct Lora<'a> {
    /// `[rank, in]`
    pub a: RawTensor<'a>,
    /// `[out, rank]`
    pub b: RawTensor<'a>,
    pub scale: f32,
}

/// Prefix-scoped view of the planned tensors. Cheap to clone.
#[derive(Clone)]
pub struct VarBuilder<'a> {
    w: &'a Weights,
    scope: Scope,
    prefix: String,
}

impl<'a> VarBuilder<'a> {
    /// Push a prefix: `vb.pp("blocks").pp(0)` addresses `blocks.0.*`.
    pub fn pp(&self, s: impl ToString) -> VarBuilder<'a> {
        let s = s.to_string();
        let prefix = if self.prefix.is_empty() {
            s
        } else {
            format!("{}.{s}", self.prefix)
        };
        VarBuilder {
            w: self.w,
            scope: self.scope,
            prefix,
        }
    }

    pub fn prefix(&self) -> &str {
        &self.prefix
    }

    /// The full canonical key of `name` under this prefix.
    pub fn full_key(&self, name: &str) -> String {
        if self.prefix.is_empty() {
            name.to_string()
        } else {
            format!("{}.{name}", self.prefix)
        }
    }

    fn scope_name(&self) -> String {
        match self.scope {
            Scope::Dit => "dit".into(),
            Scope::Vae(r) => r.name().into(),
        }
    }

    fn lookup(&self, key: &str) -> Option<(&'a SourceRef, Option<VaeTensorKind>)> {
        let plan = &self.w.plan;
        match self.scope {
            Scope::Dit => plan.dit.get(key).map(|t| (&t.source, None)),
            Scope::Vae(r) => plan.vae(r).tensors.get(key).map(|t| (&t.source, Some(t.kind))),
        }
    }

    fn not_in_plan(&self, key: &str) -> CheckpointError {
        CheckpointError::NotInPlan {
            key: key.to_string(),
            hint: format!(" ({} weights)", self.scope_name()),
        }
    }

    /// Whether the plan has `name` under this prefix.
    pub fn contains(&self, name: &str) -> bool {
        self.lookup(&self.full_key(name)).is_some()
    }

    /// Stored shape of `name`, if planned.
    pub fn shape(&self, name: &str) -> Option<&'a [usize]> {
        self.lookup(&self.full_key(name)).map(|(s, _)| s.shape.as_slice())
    }

    /// Where `name` comes from.
    pub fn source(&self, name: &str) -> Option<&'a SourceRef> {
        self.lookup(&self.full_key(name)).map(|(s, _)| s)
    }

    /// The stored tensor (bytes borrowed from the map), checked against `shape`.
    /// For DiT weights with a LoRA pair this is the *unmerged* base weight; see [`Self::lora`].
    pub fn get(&self, name: &str, shape: &[usize]) -> Result<RawTensor<'a>> {
        let key = self.full_key(name);
        let (src, _) = self.lookup(&key).ok_or_else(|| self.not_in_plan(&key))?;
        if src.shape != shape {
            return Err(WeightsError::ShapeMismatch {
                key,
                expected: shape.to_vec(),
                found: src.shape.clone(),
            }
            .into());
        }
        let mut t = self.w.read(src)?;
        t.key = key;
        Ok(t)
    }

    /// The stored tensor without a shape check.
    pub fn get_unchecked(&self, name: &str) -> Result<RawTensor<'a>> {
        let key = self.full_key(name);
        let (src, _) = self.lookup(&key).ok_or_else(|| self.not_in_plan(&key))?;
        let mut t = self.w.read(src)?;
        t.key = key;
        Ok(t)
    }

    /// A 2-D conv kernel `[O, C, kh, kw]` for one frame: causal 3-D kernels give their last
    /// temporal slice, plain 2-D kernels come as stored. `shape` is the 4-D shape expected.
    pub fn get_conv2d(&self, name: &str, shape: &[usize; 4]) -> Result<RawTensor<'a>> {
        let key = self.full_key(name);
        let (src, _) = self.lookup(&key).ok_or_else(|| self.not_in_plan(&key))?;
        let found4: Vec<usize> = match src.shape.len() {
            5 => vec![src.shape[0], src.shape[1], src.shape[3], src.shape[4]],
            _ => src.shape.clone(),
        };
        if found4 != shape {
            return Err(WeightsError::ShapeMismatch {
                key,
                expected: shape.to_vec(),
                found: src.shape.clone(),
            }
            .into());
        }
        let mut t = self.w.read(src)?;
        t.key = key;
        Ok(t.causal_last_slice()?)
    }

    /// The LoRA pair merged into `name` (`x.weight` or module path `x`), or `None`.
    pub fn lora(&self, name: &str) -> Result<Option<Lora<'a>>> {
        if self.scope != Scope::Dit {
            return Ok(None);
        }
        let mut key = self.full_key(name);
        if !key.ends_with(".weight") {
            key.push_str(".weight");
        }
        let t = self.w.plan.dit.get(&key).ok_or_else(|| self.not_in_plan(&key))?;
        match &t.lora {
            None => Ok(None),
            Some(l) => Ok(Some(Lora {
                a: self.w.read(&l.a)?,
                b: self.w.read(&l.b)?,
                scale: l.scale,
            })),
        }
    }

    /// Hint that `name` (and its LoRA pair, if any) has been uploaded: a memory-mapped file
    /// hands those pages back to the OS ([`TensorSource::release`]). Unknown names are ignored.
    pub fn release(&self, name: &str) {
        let key = self.full_key(name);
        let Some((src, _)) = self.lookup(&key) else {
            return;
        };
        self.w.source_of(src).release(&src.key);
        if let (Scope::Dit, Some(Some(l))) = (self.scope, self.w.plan.dit.get(&key).map(|t| t.lora.as_ref())) {
            self.w.source_of(&l.a).release(&l.a.key);
            self.w.source_of(&l.b).release(&l.b.key);
        }
    }

    /// The weight with its LoRA pair merged on the CPU (`W + scale * B @ A`, f64 accumulation),
    /// as f32. Fine for small models and tests; the runtime should merge on the device.
    pub fn get_merged_f32(&self, name: &str, shape: &[usize]) -> Result<Vec<f32>> {
        let w = self.get(name, shape)?;
        match self.lora(name)? {
            None => Ok(w.to_f32_vec()?),
            Some(l) => Ok(merge_lora_f32(&w, &l.a, &l.b, l.scale)?),
        }
    }
}
