//! The Wan2.1 DiT as TrackCraft3R runs it: one regression step at a fixed timestep, a null
//! text context, dual latents (geometry then track frames) and temporal RoPE alignment
//! (docs/model.md §4-§6). Everything that does not depend on the clip is folded at load.

mod cache;

use tc3r_gpu::{Act, Backend, Binary, DType, TensorLike};

use crate::error::{ModelError, Result};
use tc3r_weights::RawTensor;

use crate::source::{expect, Upload, WeightSource};
use crate::tally::Tally;

/// DiT sizes: the one definition, resolved by the planner of [`crate::checkpoint`] from
/// config.json and the checkpoint's shapes.
pub use crate::checkpoint::DitConfig;

struct Linear<B: Backend> {
    w: B::Tensor,
    b: B::Tensor,
}

impl<B: Backend> Linear<B> {
    /// Load `key.weight` [out, in] and `key.bias` [out], merging a LoRA pair when the source has one.
    fn load(be: &B, src: &dyn WeightSource, key: &str, din: usize, dout: usize) -> Result<Self> {
        let wk = format!("{key}.weight");
        let w = expect(src, &wk, &[dout, din])?;
        let w = match src.lora(&wk)? {
            None => w.upload(be)?,
            Some(pair) => {
                let r = pair.a.shape.first().copied().unwrap_or(0);
                if pair.a.shape != [r, din] || pair.b.shape != [dout, r] {
                    return Err(ModelError::WeightShape {
                        key: format!("{key} LoRA A {:?} / B {:?}", pair.a.shape, pair.b.shape),
                        expected: vec![r, din, dout, r],
                        found: [pair.a.shape.clone(), pair.b.shape.clone()].concat(),
                    });
                }
                be.lora_merge_host(w.stored(), pair.b.stored(), pair.a.stored(), pair.scale)?
            }
        };
        // The bytes are on the device now: let a memory-mapped file drop their pages.
        src.release(&wk);
        Ok(Linear {
            w,
            b: expect(src, &format!("{key}.bias"), &[dout])?.upload_f32(be)?,
        })
    }

    fn run(&self, be: &B, x: &B::Tensor, act: Act) -> Result<B::Tensor> {
        Ok(be.linear(x, &self.w, Some(&self.b), act)?)
    }

    /// [`Linear::run`] with the output stored as `out`.
    fn run_as(&self, be: &B, x: &B::Tensor, act: Act, out: DType) -> Result<B::Tensor> {
        Ok(be.linear_as(x, &self.w, Some(&self.b), act, out)?)
    }
}

fn vector<B: Backend>(be: &B, src: &dyn WeightSource, key: &str, d: usize) -> Result<B::Tensor> {
    expect(src, key, &[d])?.upload_f32(be)
}

/// Where the DiT blocks' weights live between uses.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
pub enum WeightsMode {
    /// Every block on the device for the model's lifetime.
    #[default]
    Resident,
    /// Each block's merged weights (and folded constants) in host memory, in their stored
    /// dtype, uploaded just before the block runs and dropped after it: the next block uploads
    /// while the current one computes, so at most two blocks are on the device at once.
    Streamed,
}

impl WeightsMode {
    /// `"resident"` or `"streamed"` (the command line's names).
    pub fn as_str(self) -> &'static str {
        match self {
            WeightsMode::Resident => "resident",
            WeightsMode::Streamed => "streamed",
        }
    }
}

impl std::fmt::Display for WeightsMode {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

impl std::str::FromStr for WeightsMode {
    type Err = ModelError;

    /// `resident` or `streamed` (ASCII case-insensitive, surrounding spaces ignored).
    fn from_str(s: &str) -> Result<Self> {
        match s.trim().to_ascii_lowercase().as_str() {
            "resident" => Ok(WeightsMode::Resident),
            "streamed" => Ok(WeightsMode::Streamed),
            _ => Err(ModelError::Config(format!(
                "unknown weights mode {s:?} (expected \"resident\" or \"streamed\")"
            ))),
        }
    }
}

/// How the DiT stores its transient token activations: everything in the blocks but the
/// residual stream (the norm outputs, q, k, v, the attention and projection outputs, the FFN's
/// chunks and output). The residual stream and everything outside the blocks stay f32, and
/// every op computes in f32 either way.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
pub enum Activations {
    /// Everything f32 (the reference's numbers, to the last bit the device gives).
    #[default]
    F32,
    /// Stored as f16, rounded once per tensor to nearest even: the self-attention's peak of
    /// five token tensors [n, dim] (the stream, q, k, v and the attention output) becomes one
    /// f32 and four f16, 3 f32-equivalents instead of 5. Needs no f16 feature of the device
    /// (the kernels pack and unpack the halves themselves). An f16 value overflows past 65504.
    F16,
}

impl Activations {
    /// `"f32"` or `"f16"` (the command line's names).
    pub fn as_str(self) -> &'static str {
        match self {
            Activations::F32 => "f32",
            Activations::F16 => "f16",
        }
    }

    /// The dtype the stored activations have.
    pub fn dtype(self) -> DType {
        match self {
            Activations::F32 => DType::F32,
            Activations::F16 => DType::F16,
        }
    }
}

impl std::fmt::Display for Activations {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

impl std::str::FromStr for Activations {
    type Err = ModelError;

    /// `f32` or `f16` (ASCII case-insensitive, surrounding spaces ignored).
    fn from_str(s: &str) -> Result<Self> {
        match s.trim().to_ascii_lowercase().as_str() {
            "f32" => Ok(Activations::F32),
            "f16" => Ok(Activations::F16),
            _ => Err(ModelError::Config(format!(
                "unknown activation storage {s:?} (expected \"f32\" or \"f16\")"
            ))),
        }
    }
}

struct Block<B: Backend> {
    /// shift1, scale1, gate1, shift2, scale2, gate2 (modulation + t_mod), each [D].
    modv: Vec<B::Tensor>,
    q: Linear<B>,
    k: Linear<B>,
    v: Linear<B>,
    o: Linear<B>,
    norm_q: B::Tensor,
    norm_k: B::Tensor,
    norm3_w: B::Tensor,
    norm3_b: B::Tensor,
    cq: Linear<B>,
    cnorm_q: B::Tensor,
    co: Linear<B>,
    /// Cross-attention keys and values of the constant context, [1, L, H, d].
    ck: B::Tensor,
    cv: B::Tensor,
    ffn0: Linear<B>,
    ffn2: Linear<B>,
}

/// Tensors of one block, in [`Block::tensors`] order.
const BLOCK_TENSORS: usize = 29;

impl<B: Backend> Block<B> {
    /// Every tensor of the block in one fixed order (the order [`Block::from_tensors`] reads).
    fn tensors(&self) -> [&B::Tensor; BLOCK_TENSORS] {
        let m = &self.modv;
        [
            &m[0],
            &m[1],
            &m[2],
            &m[3],
            &m[4],
            &m[5],
            &self.q.w,
            &self.q.b,
            &self.k.w,
            &self.k.b,
            &self.v.w,
            &self.v.b,
            &self.o.w,
            &self.o.b,
            &self.norm_q,
            &self.norm_k,
            &self.norm3_w,
            &self.norm3_b,
            &self.cq.w,
            &self.cq.b,
            &self.cnorm_q,
            &self.co.w,
            &self.co.b,
            &self.ck,
            &self.cv,
            &self.ffn0.w,
            &self.ffn0.b,
            &self.ffn2.w,
            &self.ffn2.b,
        ]
    }

    fn from_tensors(t: [B::Tensor; BLOCK_TENSORS]) -> Block<B> {
        let [m0, m1, m2, m3, m4, m5, qw, qb, kw, kb, vw, vb, ow, ob, norm_q, norm_k, norm3_w, norm3_b, cqw, cqb, cnorm_q, cow, cob, ck, cv, f0w, f0b, f2w, f2b] =
            t;
        let lin = |w, b| Linear { w, b };
        Block {
            modv: vec![m0, m1, m2, m3, m4, m5],
            q: lin(qw, qb),
            k: lin(kw, kb),
            v: lin(vw, vb),
            o: lin(ow, ob),
            norm_q,
            norm_k,
            norm3_w,
            norm3_b,
            cq: lin(cqw, cqb),
            cnorm_q,
            co: lin(cow, cob),
            ck,
            cv,
            ffn0: lin(f0w, f0b),
            ffn2: lin(f2w, f2b),
        }
    }

    /// The block's tensors read back to host memory in their stored dtypes.
    fn to_host(&self, be: &B) -> Result<Vec<RawTensor<'static>>> {
        self.tensors()
            .iter()
            .map(|t| {
                Ok(RawTensor {
                    key: "streamed DiT block".into(),
                    dtype: t.dtype(),
                    shape: t.shape().to_vec(),
                    bytes: std::borrow::Cow::Owned(be.download_raw(t)?),
                })
            })
            .collect()
    }

    /// A block uploaded from its host copy ([`Block::to_host`]), bit for bit.
    fn upload(be: &B, host: &[RawTensor<'static>]) -> Result<Block<B>> {
        let v = host.iter().map(|h| h.upload(be)).collect::<Result<Vec<_>>>()?;
        let t: [B::Tensor; BLOCK_TENSORS] = v.try_into().map_err(|v: Vec<_>| {
            ModelError::Config(format!(
                "a streamed DiT block holds {} tensors, expected {BLOCK_TENSORS}",
                v.len()
            ))
        })?;
        Ok(Block::from_tensors(t))
    }
}

/// The loaded DiT with its folded constants.
pub struct Dit<B: Backend> {
    pub cfg: DitConfig,
    patch: Linear<B>,
    /// The blocks on the device ([`WeightsMode::Resident`]; empty when streamed).
    blocks: Vec<Block<B>>,
    /// The blocks in host memory ([`WeightsMode::Streamed`]; empty when resident).
    host_blocks: Vec<Vec<RawTensor<'static>>>,
    head: Linear<B>,
    head_shift: B::Tensor,
    head_scale: B::Tensor,
    /// How the blocks store their transient activations ([`Dit::set_activations`]).
    activations: Activations,
    /// Folded constants, kept for inspection and tests.
    pub time_embedding: B::Tensor,
    pub t_mod: B::Tensor,
    pub context: B::Tensor,
}

/// What [`Dit::forward`] can report besides its output.
pub struct DitTrace<T> {
    pub patch_tokens: Option<T>,
    pub block0_output: Option<T>,
}

impl<T> Default for DitTrace<T> {
    fn default() -> Self {
        DitTrace {
            patch_tokens: None,
            block0_output: None,
        }
    }
}

impl<B: Backend> Dit<B> {
    /// Load the DiT (Wan key layout, LoRA merged by the source) and fold its constants for
    /// `timestep` and the null text context `null_context` [L, text_dim].
    pub fn load(
        be: &B,
        src: &dyn WeightSource,
        cfg: &DitConfig,
        timestep: f32,
        null_context: &RawTensor<'_>,
    ) -> Result<Self> {
        Self::load_with_progress(be, src, cfg, timestep, null_context, WeightsMode::Resident, &|_| {})
    }

    /// [`Dit::load`] with the blocks kept as `mode` says, calling `progress(i)` once block i's
    /// weights are merged (i = 1 ..= num_layers; the device is synced first, so it reports
    /// work done). Streamed blocks are built on the device one at a time (LoRA merged there),
    /// read back to host memory and dropped, so the load holds one block at most.
    pub fn load_with_progress(
        be: &B,
        src: &dyn WeightSource,
        cfg: &DitConfig,
        timestep: f32,
        null_context: &RawTensor<'_>,
        mode: WeightsMode,
        progress: &dyn Fn(usize),
    ) -> Result<Self> {
        let d = cfg.dim;
        let hd = cfg.head_dim;
        if cfg.num_heads == 0 || !d.is_multiple_of(cfg.num_heads) {
            return Err(ModelError::Config(format!(
                "dim {d} is not divisible by {} heads",
                cfg.num_heads
            )));
        }
        if !(hd / 3).is_multiple_of(2) || !(hd - 2 * (hd / 3)).is_multiple_of(2) {
            return Err(ModelError::Config(format!(
                "head dim {hd} does not split into even frame/row/column RoPE parts"
            )));
        }
        if null_context.shape.len() != 2 || null_context.shape[1] != cfg.text_dim {
            return Err(ModelError::WeightShape {
                key: "null_context".into(),
                expected: vec![0, cfg.text_dim],
                found: null_context.shape.clone(),
            });
        }
        let l = null_context.shape[0];
        let pw = expect(src, "patch_embedding.weight", &[d, cfg.in_dim, 1, 2, 2])?;
        let pw = pw.reshape(vec![d, cfg.in_dim * 4])?;
        let patch = Linear {
            w: pw.upload(be)?,
            b: vector(be, src, "patch_embedding.bias", d)?,
        };

        // Constants: time embedding, t_mod, embedded context.
        let sinus = be
            .timestep_embedding(timestep, cfg.freq_dim)?
            .reshape(&[1, cfg.freq_dim])?;
        let te0 = Linear::load(be, src, "time_embedding.0", cfg.freq_dim, d)?;
        let te2 = Linear::load(be, src, "time_embedding.2", d, d)?;
        let t_emb = te2.run(be, &te0.run(be, &sinus, Act::Silu)?, Act::None)?;
        let tp = Linear::load(be, src, "time_projection.1", d, 6 * d)?;
        let t_mod = tp
            .run(be, &be.unary(&t_emb, tc3r_gpu::Unary::Silu)?, Act::None)?
            .reshape(&[6, d])?;
        let t_emb = t_emb.reshape(&[d])?;
        let ctx_in = null_context.upload_f32(be)?;
        let tx0 = Linear::load(be, src, "text_embedding.0", cfg.text_dim, d)?;
        let tx2 = Linear::load(be, src, "text_embedding.2", d, d)?;
        let context = tx2.run(be, &tx0.run(be, &ctx_in, Act::Gelu)?, Act::None)?;

        let mut blocks = Vec::with_capacity(cfg.num_layers);
        let mut host_blocks = Vec::new();
        for i in 0..cfg.num_layers {
            let p = |s: &str| format!("blocks.{i}.{s}");
            let m = expect(src, &p("modulation"), &[1, 6, d])?
                .upload_f32(be)?
                .reshape(&[6, d])?;
            let m = be.binary(&m, &t_mod, Binary::Add)?;
            let modv = (0..6)
                .map(|j| Ok(be.slice(&m, 0, j, j + 1)?.reshape(&[d])?))
                .collect::<Result<Vec<_>>>()?;
            let ck = Linear::load(be, src, &p("cross_attn.k"), d, d)?;
            let cv = Linear::load(be, src, &p("cross_attn.v"), d, d)?;
            let cnorm_k = vector(be, src, &p("cross_attn.norm_k.weight"), d)?;
            let kc = be
                .rms_norm(&ck.run(be, &context, Act::None)?, &cnorm_k, cfg.eps as f32)?
                .reshape(&[1, l, cfg.num_heads, hd])?;
            let vc = cv.run(be, &context, Act::None)?.reshape(&[1, l, cfg.num_heads, hd])?;
            let block = Block {
                modv,
                q: Linear::load(be, src, &p("self_attn.q"), d, d)?,
                k: Linear::load(be, src, &p("self_attn.k"), d, d)?,
                v: Linear::load(be, src, &p("self_attn.v"), d, d)?,
                o: Linear::load(be, src, &p("self_attn.o"), d, d)?,
                norm_q: vector(be, src, &p("self_attn.norm_q.weight"), d)?,
                norm_k: vector(be, src, &p("self_attn.norm_k.weight"), d)?,
                norm3_w: vector(be, src, &p("norm3.weight"), d)?,
                norm3_b: vector(be, src, &p("norm3.bias"), d)?,
                cq: Linear::load(be, src, &p("cross_attn.q"), d, d)?,
                cnorm_q: vector(be, src, &p("cross_attn.norm_q.weight"), d)?,
                co: Linear::load(be, src, &p("cross_attn.o"), d, d)?,
                ck: kc,
                cv: vc,
                ffn0: Linear::load(be, src, &p("ffn.0"), d, cfg.ffn_dim)?,
                ffn2: Linear::load(be, src, &p("ffn.2"), cfg.ffn_dim, d)?,
            };
            be.sync()?;
            match mode {
                WeightsMode::Resident => blocks.push(block),
                WeightsMode::Streamed => host_blocks.push(block.to_host(be)?),
            }
            progress(i + 1);
        }
        let hm = expect(src, "head.modulation", &[1, 2, d])?
            .upload_f32(be)?
            .reshape(&[2, d])?;
        let head_shift = be.binary(&be.slice(&hm, 0, 0, 1)?.reshape(&[d])?, &t_emb, Binary::Add)?;
        let head_scale = be.binary(&be.slice(&hm, 0, 1, 2)?.reshape(&[d])?, &t_emb, Binary::Add)?;
        let head = Linear::load(be, src, "head.head", d, cfg.out_dim * 4)?;
        be.flush()?;
        Ok(Dit {
            cfg: cfg.clone(),
            patch,
            blocks,
            host_blocks,
            head,
            head_shift,
            head_scale,
            activations: Activations::F32,
            time_embedding: t_emb,
            t_mod,
            context,
        })
    }

    /// How the blocks store their transient activations (f32 unless set).
    pub fn activations(&self) -> Activations {
        self.activations
    }

    /// Store the blocks' transient activations as `a` from the next forward on (see
    /// [`Activations`]; [`plan_forward`] counts them so).
    pub fn set_activations(&mut self, a: Activations) {
        self.activations = a;
    }

    /// How the blocks are kept.
    pub fn weights_mode(&self) -> WeightsMode {
        if self.host_blocks.is_empty() {
            WeightsMode::Resident
        } else {
            WeightsMode::Streamed
        }
    }

    /// Device bytes of one streamed block as this backend counts them (0 when resident): what
    /// the memory planner adds per block slot ([`WeightPlan`](crate::WeightPlan)).
    pub fn streamed_block_bytes(&self) -> u64 {
        self.host_blocks.first().map_or(0, |b| {
            b.iter()
                .map(|t| B::tensor_bytes(t.shape.iter().product(), t.dtype))
                .sum()
        })
    }

    /// Run on the geometry latents `geo` [in_dim, T, h, w] (RGB latent channels then pointmap
    /// latent channels). Builds the dual input `g_0..g_{T-1}, r_0..r_{T-1}` with `r_j = g_0`,
    /// and returns the track half of the output, [out_dim, T, h, w].
    ///
    /// Memory: each intermediate is dropped after its last use, so a block holds at most five
    /// token tensors [n, dim] at once (self-attention: the stream, q, k, v and its output; all
    /// but the stream in f16 with [`Activations::F16`]), and
    /// the FFN runs in row chunks of [`ffn_chunk_rows`] so its hidden state [n, ffn_dim] is
    /// never whole. [`plan_forward`] replays the allocations.
    pub fn forward(&self, be: &B, geo: &B::Tensor, trace: Option<&mut DitTrace<B::Tensor>>) -> Result<B::Tensor> {
        self.forward_cancellable(be, geo, trace, &|| false)
    }

    /// [`Dit::forward`], calling `cancelled` before each block and returning
    /// [`ModelError::Cancelled`] as soon as it says true.
    pub fn forward_cancellable(
        &self,
        be: &B,
        geo: &B::Tensor,
        trace: Option<&mut DitTrace<B::Tensor>>,
        cancelled: &dyn Fn() -> bool,
    ) -> Result<B::Tensor> {
        let s = geo.shape().to_vec();
        if s.len() != 4 || s[0] != self.cfg.in_dim || s[2] % 2 != 0 || s[3] % 2 != 0 {
            return Err(ModelError::Input(format!(
                "DiT input must be [{}, T, h, w] with even h and w, got {s:?}",
                self.cfg.in_dim
            )));
        }
        let (t, h, w) = (s[1], s[2], s[3]);
        let (hp, wp) = (h / 2, w / 2);
        let n = 2 * t * hp * wp;
        let x5 = {
            let g0 = be.slice(geo, 1, 0, 1)?;
            let mut parts = vec![geo];
            parts.extend(std::iter::repeat_n(&g0, t));
            be.concat(&parts, 1)?
        };
        let patches = be.patchify(&x5, 2 * t, h, w)?;
        drop(x5);
        let mut x = self.patch.run(be, &patches, Act::None)?;
        drop(patches);
        let mut trace = trace;
        if let Some(tr) = trace.as_deref_mut() {
            tr.patch_tokens = Some(x.clone());
        }
        // RoPE positions: (frame mod T, row, col) per token.
        let mut pos = Vec::with_capacity(n * 3);
        for f in 0..2 * t {
            for rr in 0..hp {
                for cc in 0..wp {
                    pos.extend_from_slice(&[(f % t) as f32, rr as f32, cc as f32]);
                }
            }
        }
        let pos = be.upload(&[n, 3], &pos)?;
        let rows = ffn_chunk_rows(&self.cfg, n, be.max_binding_bytes());
        let layers = self.blocks.len() + self.host_blocks.len();
        let streamed = !self.host_blocks.is_empty();
        // Streamed: block 0 now, then block i + 1 once block i is recorded and submitted (its
        // host copy overlaps block i on the device; the upload is queued after block i's work,
        // and recycled buffers are written in queue order), then block i dropped.
        let mut next = if streamed {
            Some(Block::upload(be, &self.host_blocks[0])?)
        } else {
            None
        };
        for i in 0..layers {
            if cancelled() {
                return Err(ModelError::Cancelled);
            }
            let owned;
            let b = if streamed {
                owned = next.take().expect("block uploaded ahead");
                &owned
            } else {
                &self.blocks[i]
            };
            x = self.block(be, b, x, &pos, rows)?;
            if streamed && i + 1 < layers {
                be.flush()?;
                next = Some(Block::upload(be, &self.host_blocks[i + 1])?);
            }
            if i == 0 {
                if let Some(tr) = trace.as_deref_mut() {
                    tr.block0_output = Some(x.clone());
                }
            }
        }
        drop(pos);
        let eps = self.cfg.eps as f32;
        let y = be.layer_norm_modulate(&x, &self.head_shift, &self.head_scale, eps)?;
        drop(x);
        let out = self.head.run(be, &y, Act::None)?;
        drop(y);
        let un = be.unpatchify(&out, 2 * t, hp, wp)?;
        drop(out);
        Ok(be.slice(&un, 1, t, 2 * t)?)
    }

    /// One block on the stream `x` [n, dim] (consumed), FFN chunks of `rows` tokens.
    fn block(&self, be: &B, b: &Block<B>, x: B::Tensor, pos: &B::Tensor, rows: usize) -> Result<B::Tensor> {
        let n = x.shape()[0];
        let (d, heads, hd) = (self.cfg.dim, self.cfg.num_heads, self.cfg.head_dim);
        let eps = self.cfg.eps as f32;
        let scale = 1.0 / (hd as f32).sqrt();
        // The transient activations' dtype (the stream x stays f32).
        let st = self.activations.dtype();
        // Self-attention: q and k go linear -> RMS norm -> RoPE, each step dropping its input.
        let y = be.layer_norm_modulate_as(&x, &b.modv[0], &b.modv[1], eps, st)?;
        let qk = |lin: &Linear<B>, norm: &B::Tensor| -> Result<B::Tensor> {
            let l = lin.run_as(be, &y, Act::None, st)?;
            let r = be.rms_norm(&l, norm, eps)?.reshape(&[n, heads, hd])?;
            drop(l);
            Ok(be.rope3d(&r, pos, 10000.0)?.reshape(&[1, n, heads, hd])?)
        };
        let q = qk(&b.q, &b.norm_q)?;
        let k = qk(&b.k, &b.norm_k)?;
        let v = b.v.run_as(be, &y, Act::None, st)?.reshape(&[1, n, heads, hd])?;
        drop(y);
        let a = be.attention_as(&q, &k, &v, scale, st)?.reshape(&[n, d])?;
        drop((q, k, v));
        let o = b.o.run_as(be, &a, Act::None, st)?;
        drop(a);
        let x2 = be.gated_residual(&x, &b.modv[2], &o)?;
        drop((x, o));
        // Cross-attention on the folded context keys and values.
        let y = be.layer_norm_as(&x2, Some(&b.norm3_w), Some(&b.norm3_b), eps, st)?;
        let ql = b.cq.run_as(be, &y, Act::None, st)?;
        drop(y);
        let q = be.rms_norm(&ql, &b.cnorm_q, eps)?.reshape(&[1, n, heads, hd])?;
        drop(ql);
        let a = be.attention_as(&q, &b.ck, &b.cv, scale, st)?.reshape(&[n, d])?;
        drop(q);
        let c = b.co.run_as(be, &a, Act::None, st)?;
        drop(a);
        let x3 = be.binary(&x2, &c, Binary::Add)?;
        drop((x2, c));
        // FFN in row chunks.
        let y = be.layer_norm_modulate_as(&x3, &b.modv[3], &b.modv[4], eps, st)?;
        let f = Self::ffn(be, b, y, rows, st)?;
        Ok(be.gated_residual(&x3, &b.modv[5], &f)?)
    }

    /// `ffn2(gelu(ffn0(y)))` over chunks of `rows` rows of `y` (consumed), concatenated; the
    /// hidden chunks and the output stored as `st`.
    fn ffn(be: &B, b: &Block<B>, y: B::Tensor, rows: usize, st: DType) -> Result<B::Tensor> {
        let n = y.shape()[0];
        if rows >= n {
            let hid = b.ffn0.run_as(be, &y, Act::Gelu, st)?;
            drop(y);
            return b.ffn2.run_as(be, &hid, Act::None, st);
        }
        let mut parts = Vec::with_capacity(n.div_ceil(rows));
        let mut s = 0;
        while s < n {
            let e = (s + rows).min(n);
            let yc = be.slice(&y, 0, s, e)?;
            let hid = b.ffn0.run_as(be, &yc, Act::Gelu, st)?;
            drop(yc);
            parts.push(b.ffn2.run_as(be, &hid, Act::None, st)?);
            s = e;
        }
        drop(y);
        let refs: Vec<&B::Tensor> = parts.iter().collect();
        Ok(be.concat(&refs, 0)?)
    }
}

/// Token rows per FFN chunk for `n` tokens: the hidden chunk [rows, ffn_dim] f32 takes at most
/// the bytes of one token tensor [n, dim] (so the FFN holds less than self-attention does) and
/// at most `max_binding` bytes; the chunks are balanced. `n` when one chunk suffices.
pub fn ffn_chunk_rows(cfg: &DitConfig, n: usize, max_binding: u64) -> usize {
    let n = n.max(1);
    let budget = ((n * cfg.dim * 4) as u64).min(max_binding);
    let max_rows = (budget / (cfg.ffn_dim.max(1) as u64 * 4)).clamp(1, n as u64) as usize;
    n.div_ceil(n.div_ceil(max_rows))
}

/// Replay [`Dit::forward`]'s allocations on `t` for `frames` latent frames of `lh` x `lw` (the
/// input, owned by the caller, already counted); returns the output's bytes (left alive).
/// `blocks.streamed_block`: the bytes of one block's weights when the blocks are streamed
/// ([`block_bytes`]; each uploaded before it runs, the next after it, then dropped), 0 when
/// they are resident; `blocks.activations`: how the blocks store their transient activations
/// ([`Activations`]).
pub fn plan_forward(
    t: &mut Tally,
    cfg: &DitConfig,
    frames: usize,
    lh: usize,
    lw: usize,
    max_binding: u64,
    blocks: &crate::WeightPlan,
) -> u64 {
    let (streamed_block, activations) = (blocks.streamed_block, blocks.activations);
    let st = activations.dtype();
    let c = cfg.in_dim;
    let n = 2 * frames * (lh / 2) * (lw / 2);
    let d = cfg.dim;
    let nd = n * d;
    let g0 = t.alloc(c * lh * lw);
    let x5 = t.alloc(c * 2 * frames * lh * lw);
    t.free(g0);
    let patches = t.alloc(n * c * 4);
    t.free(x5);
    let mut x = t.alloc(nd);
    t.free(patches);
    let pos = t.alloc(n * 3);
    let rows = ffn_chunk_rows(cfg, n, max_binding);
    let streamed = streamed_block > 0 && cfg.num_layers > 0;
    let mut block = if streamed { t.alloc_bytes(streamed_block) } else { 0 };
    for i in 0..cfg.num_layers {
        // Self-attention.
        let y = t.alloc_as(nd, st);
        let mut qk = [0u64; 2];
        for q in qk.iter_mut() {
            let l = t.alloc_as(nd, st);
            let r = t.alloc_as(nd, st);
            t.free(l);
            *q = t.alloc_as(nd, st);
            t.free(r);
        }
        let v = t.alloc_as(nd, st);
        t.free(y);
        let a = t.alloc_as(nd, st);
        let qkv = [1, n, cfg.num_heads, cfg.head_dim];
        t.attention_scratch(&qkv, &qkv, &qkv, [st, st], max_binding);
        t.free(qk[0]);
        t.free(qk[1]);
        t.free(v);
        let o = t.alloc_as(nd, st);
        t.free(a);
        let x2 = t.alloc(nd);
        t.free(x);
        t.free(o);
        // Cross-attention.
        let y = t.alloc_as(nd, st);
        let ql = t.alloc_as(nd, st);
        t.free(y);
        let q = t.alloc_as(nd, st);
        t.free(ql);
        let a = t.alloc_as(nd, st);
        t.free(q);
        let cc = t.alloc_as(nd, st);
        t.free(a);
        let x3 = t.alloc(nd);
        t.free(x2);
        t.free(cc);
        // FFN.
        let y = t.alloc_as(nd, st);
        let f = if rows >= n {
            let hid = t.alloc_as(n * cfg.ffn_dim, st);
            t.free(y);
            let f = t.alloc_as(nd, st);
            t.free(hid);
            f
        } else {
            let mut parts = Vec::new();
            let mut s = 0;
            while s < n {
                let e = (s + rows).min(n);
                let yc = t.alloc_as((e - s) * d, st);
                let hid = t.alloc_as((e - s) * cfg.ffn_dim, st);
                t.free(yc);
                parts.push(t.alloc_as((e - s) * d, st));
                t.free(hid);
                s = e;
            }
            t.free(y);
            let f = t.alloc_as(nd, st);
            for p in parts {
                t.free(p);
            }
            f
        };
        x = t.alloc(nd);
        t.free(f);
        t.free(x3);
        if streamed {
            let next = if i + 1 < cfg.num_layers {
                t.alloc_bytes(streamed_block)
            } else {
                0
            };
            t.free(block);
            block = next;
        }
    }
    t.free(pos);
    let y = t.alloc(nd);
    t.free(x);
    let out = t.alloc(n * cfg.out_dim * 4);
    t.free(y);
    let un = t.alloc(n * cfg.out_dim * 4);
    t.free(out);
    let res = t.alloc(cfg.out_dim * frames * lh * lw);
    t.free(un);
    res
}

/// Bytes the loaded DiT keeps on backend `B` ([`Backend::tensor_bytes`]): matrices in the storage
/// `dtype` (LoRA merged in place), vectors and the folded constants (time embedding, t_mod,
/// the embedded context [context_len, dim] and each block's cross-attention keys and values)
/// in f32, with the blocks kept as `mode` says (streamed blocks are not resident: the forward
/// holds up to two, [`plan_forward`] counts them). The embedding MLPs and the cross-attention
/// k/v projections are dropped after folding.
pub fn resident_bytes<B: Backend>(cfg: &DitConfig, dtype: DType, context_len: usize, mode: WeightsMode) -> u64 {
    let cls = |n: usize, dt: DType| B::tensor_bytes(n, dt);
    let v = |n: usize| cls(n, DType::F32);
    let lin = |din: usize, dout: usize| cls(din * dout, dtype) + v(dout);
    let blocks = match mode {
        WeightsMode::Resident => cfg.num_layers as u64 * block_bytes::<B>(cfg, dtype, context_len),
        WeightsMode::Streamed => 0,
    };
    lin(cfg.in_dim * 4, cfg.dim)
        + v(cfg.dim)
        + v(6 * cfg.dim)
        + v(context_len * cfg.dim)
        + blocks
        + 2 * v(cfg.dim)
        + lin(cfg.dim, cfg.out_dim * 4)
}

/// Bytes one loaded block takes on backend `B`: its six matrices and two FFN matrices in the
/// storage `dtype`, its vectors, modulation and the folded cross-attention keys and values of a
/// `context_len`-token context in f32.
pub fn block_bytes<B: Backend>(cfg: &DitConfig, dtype: DType, context_len: usize) -> u64 {
    let cls = |n: usize, dt: DType| B::tensor_bytes(n, dt);
    let v = |n: usize| cls(n, DType::F32);
    let (d, f) = (cfg.dim, cfg.ffn_dim);
    let lin = |din: usize, dout: usize| cls(din * dout, dtype) + v(dout);
    6 * v(d) + 6 * lin(d, d) + 5 * v(d) + 2 * v(context_len * d) + lin(d, f) + lin(f, d)
}
