//! The loader the networks use: a validated plan plus the open files, seen as one
//! [`WeightSource`] whose keys are scoped by part (`dit.<Wan key>`, `vae.<key>`,
//! `vae_pj.<key>`, `vae_vis.<key>`), and [`Weights::dit`] / [`Weights::vae`] giving the
//! prefix-scoped [`VarBuilder`] of each part.

use std::path::Path;

use tc3r_weights::{fmt_shape, RawTensor, TensorFile, TensorSource, WeightsError};

use super::config::{Config, ModelConfig};
use super::error::{CheckpointError, Result};
use super::keys::VaeRole;
use super::plan::{plan, FileRole, ModelPlan, SourceRef};
use crate::error::Result as ModelResult;
use crate::source::{storable, LoraPair, VarBuilder, WeightSource};

/// The scope of the DiT's tensors among the [`WeightSource`] keys of [`Weights`]
/// (the VAEs' are [`VaeRole::name`]).
pub const DIT_SCOPE: &str = "dit";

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

    /// The two sources: the base DiT and the TrackCraft3R checkpoint.
    pub fn sources(&self) -> (&dyn TensorSource, &dyn TensorSource) {
        (self.base.as_ref(), self.ckpt.as_ref())
    }

    pub fn config(&self) -> &ModelConfig {
        &self.plan.config
    }

    /// View over the DiT tensors (canonical Wan keys, e.g. `blocks.0.self_attn.q.weight`).
    pub fn dit(&self) -> VarBuilder<'_> {
        VarBuilder::new(self).pp(DIT_SCOPE)
    }

    /// View over one VAE (keys without prefix, e.g. `encoder.conv1.weight`).
    pub fn vae(&self, role: VaeRole) -> VarBuilder<'_> {
        VarBuilder::new(self).pp(role.name())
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

impl Scope {
    /// `dit.blocks.0.x` -> (Dit, `blocks.0.x`); `vae_pj.conv2.weight` -> (Vae(Pointmap), ...).
    fn split(key: &str) -> Option<(Scope, &str)> {
        let (scope, rest) = key.split_once('.')?;
        if scope == DIT_SCOPE {
            return Some((Scope::Dit, rest));
        }
        let role = VaeRole::ALL.into_iter().find(|r| r.name() == scope)?;
        Some((Scope::Vae(role), rest))
    }

    fn name(self) -> &'static str {
        match self {
            Scope::Dit => DIT_SCOPE,
            Scope::Vae(r) => r.name(),
        }
    }
}

impl Weights {
    fn lookup(&self, scope: Scope, key: &str) -> Option<&SourceRef> {
        match scope {
            Scope::Dit => self.plan.dit.get(key).map(|t| &t.source),
            Scope::Vae(r) => self.plan.vae(r).tensors.get(key).map(|t| &t.source),
        }
    }

    /// The part and the key within it, or why `key` is not in the plan.
    fn scoped<'k>(&self, key: &'k str) -> Result<(Scope, &'k str)> {
        Scope::split(key).ok_or_else(|| CheckpointError::NotInPlan {
            key: key.to_string(),
            hint: format!(
                " (keys start with one of {DIT_SCOPE}, {})",
                VaeRole::ALL.map(|r| r.name()).join(", ")
            ),
        })
    }

    fn not_in_plan(scope: Scope, key: &str) -> CheckpointError {
        CheckpointError::NotInPlan {
            key: key.to_string(),
            hint: format!(" ({} weights)", scope.name()),
        }
    }

    /// The stored tensor behind `key` of `scope`, named by that key.
    fn read_planned(&self, scope: Scope, key: &str) -> Result<RawTensor<'_>> {
        let src = self.lookup(scope, key).ok_or_else(|| Self::not_in_plan(scope, key))?;
        let mut t = self.read(src)?;
        t.key = key.to_string();
        Ok(t)
    }
}

impl WeightSource for Weights {
    fn tensor(&self, key: &str) -> ModelResult<RawTensor<'_>> {
        let (scope, key) = self.scoped(key)?;
        storable(self.read_planned(scope, key)?)
    }

    fn contains(&self, key: &str) -> bool {
        Scope::split(key).is_some_and(|(scope, key)| self.lookup(scope, key).is_some())
    }

    /// The DiT's LoRA pair merged into `key` (`x.weight` or the module path `x`); the VAEs
    /// have none.
    fn lora(&self, key: &str) -> ModelResult<Option<LoraPair<'_>>> {
        let (scope, key) = self.scoped(key)?;
        if scope != Scope::Dit {
            return Ok(None);
        }
        let mut key = key.to_string();
        if !key.ends_with(".weight") {
            key.push_str(".weight");
        }
        let t = self.plan.dit.get(&key).ok_or_else(|| Self::not_in_plan(scope, &key))?;
        match &t.lora {
            None => Ok(None),
            Some(l) => Ok(Some(LoraPair {
                a: storable(self.read(&l.a)?)?,
                b: storable(self.read(&l.b)?)?,
                scale: l.scale,
            })),
        }
    }

    /// Hint that `key` (and its LoRA pair, if any) has been uploaded: a memory-mapped file
    /// hands those pages back to the OS ([`TensorSource::release`]). Unknown keys are ignored.
    fn release(&self, key: &str) {
        let Some((scope, key)) = Scope::split(key) else {
            return;
        };
        let Some(src) = self.lookup(scope, key) else {
            return;
        };
        self.source_of(src).release(&src.key);
        if let (Scope::Dit, Some(Some(l))) = (scope, self.plan.dit.get(key).map(|t| t.lora.as_ref())) {
            self.source_of(&l.a).release(&l.a.key);
            self.source_of(&l.b).release(&l.b.key);
        }
    }
}
