//! The DINOv2 backbone with DA3's alternating local / global attention (docs/da3.md
//! section 3): patch embedding, interpolated position embedding, pre-norm blocks with
//! LayerScale, QK-norm and 2D RoPE from their start blocks, the reference view chosen from
//! the cls tokens and the views reordered, the camera tokens, and the exported layers
//! (`cat_token`: local and global halves) put back in the original view order.

use tc3r_gpu::{Act, Backend, Binary, TensorLike, Unary};

use tc3r_weights::{MemorySource, RawTensor};

use super::config::{BackboneArch, Ffn};
use super::host::{self, RefViewStrategy};
use super::params::{host_f32, rows, vector, Conv, FileSource, Linear, Norm};
use super::tensors::block_tensors;
use super::trace::Tracer;
use crate::error::Result;
use crate::source::VarBuilder;
use crate::WeightsMode;

enum FfnW<B: Backend> {
    Mlp {
        fc1: Linear<B>,
        fc2: Linear<B>,
    },
    /// `w12` split on the host into its two halves: `silu(x W1) * (x W2)`, then `w3`.
    SwiGlu {
        w1: Linear<B>,
        w2: Linear<B>,
        w3: Linear<B>,
    },
}

struct Block<B: Backend> {
    norm1: Norm<B>,
    norm2: Norm<B>,
    /// `qkv` split on the host into its three thirds (the same dot products).
    q: Linear<B>,
    k: Linear<B>,
    v: Linear<B>,
    qk_norm: Option<(Norm<B>, Norm<B>)>,
    rope: bool,
    proj: Linear<B>,
    ls1: B::Tensor,
    ls2: B::Tensor,
    ffn: FfnW<B>,
}

/// A linear whose weight is rows `start..end` of `name.weight` (and bias).
fn linear_rows<B: Backend>(
    be: &B,
    vb: &VarBuilder<'_>,
    name: &str,
    shape: [usize; 2],
    start: usize,
    end: usize,
) -> Result<Linear<B>> {
    let w = vb.get(&format!("{name}.weight"), &shape)?;
    let b = vb.get(&format!("{name}.bias"), &[shape[0]])?;
    Linear::from_host(be, &rows(&w, start, end), Some(&rows(&b, start, end)))
}

impl<B: Backend> Block<B> {
    fn load(be: &B, vb: &VarBuilder<'_>, a: &BackboneArch, i: usize) -> Result<Self> {
        let d = a.embed_dim;
        let eps = a.block_norm_eps;
        let qkv = [3 * d, d];
        let qk_norm = match a.qknorm_start() {
            Some(s) if i >= s => {
                let e = a.qk_norm_eps.unwrap_or(1e-5);
                Some((
                    Norm::load(be, vb, "attn.q_norm", a.head_dim, e)?,
                    Norm::load(be, vb, "attn.k_norm", a.head_dim, e)?,
                ))
            }
            _ => None,
        };
        let h = a.ffn_hidden;
        let ffn = match a.ffn {
            Ffn::MlpGelu => FfnW::Mlp {
                fc1: Linear::load(be, vb, "mlp.fc1", h, d)?,
                fc2: Linear::load(be, vb, "mlp.fc2", d, h)?,
            },
            Ffn::SwiGlu => FfnW::SwiGlu {
                w1: linear_rows(be, vb, "mlp.w12", [2 * h, d], 0, h)?,
                w2: linear_rows(be, vb, "mlp.w12", [2 * h, d], h, 2 * h)?,
                w3: Linear::load(be, vb, "mlp.w3", d, h)?,
            },
        };
        let blk = Block {
            norm1: Norm::load(be, vb, "norm1", d, eps)?,
            norm2: Norm::load(be, vb, "norm2", d, eps)?,
            q: linear_rows(be, vb, "attn.qkv", qkv, 0, d)?,
            k: linear_rows(be, vb, "attn.qkv", qkv, d, 2 * d)?,
            v: linear_rows(be, vb, "attn.qkv", qkv, 2 * d, 3 * d)?,
            qk_norm,
            rope: a.rope_start().is_some_and(|s| i >= s),
            proj: Linear::load(be, vb, "attn.proj", d, d)?,
            ls1: vector(be, vb, "ls1.gamma", d)?,
            ls2: vector(be, vb, "ls2.gamma", d)?,
            ffn,
        };
        for n in ["attn.qkv.weight", "attn.qkv.bias", "mlp.w12.weight", "mlp.w12.bias"] {
            vb.release(n);
        }
        Ok(blk)
    }

    /// The block on `x` [b, n, D] (b sequences of n tokens); `pos` [b * n, 2] the RoPE
    /// positions (used if the block has RoPE).
    fn run(&self, be: &B, x: &B::Tensor, pos: &B::Tensor, heads: usize, rope_freq: f32) -> Result<B::Tensor> {
        let s = x.shape().to_vec();
        let (b, n, d) = (s[0], s[1], s[2]);
        let hd = d / heads;
        let h = self.norm1.run(be, x)?;
        let qk = |l: &Linear<B>, norm: Option<&Norm<B>>| -> Result<B::Tensor> {
            let mut t = l.run(be, &h, Act::None)?;
            if let Some(nm) = norm {
                t = nm.run(be, &t.reshape(&[b * n * heads, hd])?)?;
            }
            if self.rope {
                t = be.rope2d(&t.reshape(&[b * n, heads, hd])?, pos, rope_freq)?;
            }
            Ok(t.reshape(&[b, n, heads, hd])?)
        };
        let q = qk(&self.q, self.qk_norm.as_ref().map(|p| &p.0))?;
        let k = qk(&self.k, self.qk_norm.as_ref().map(|p| &p.1))?;
        let v = self.v.run(be, &h, Act::None)?.reshape(&[b, n, heads, hd])?;
        drop(h);
        // Each intermediate is dropped as soon as it is consumed (the planner, plan.rs,
        // replays exactly this order).
        let a = be.attention(&q, &k, &v, 1.0 / (hd as f32).sqrt())?;
        drop((q, k, v));
        let y = self.proj.run(be, &a.reshape(&[b, n, d])?, Act::None)?;
        drop(a);
        let x = be.gated_residual(x, &self.ls1, &y)?;
        drop(y);
        let h2 = self.norm2.run(be, &x)?;
        let f = match &self.ffn {
            FfnW::Mlp { fc1, fc2 } => {
                let t = fc1.run(be, &h2, Act::None)?;
                drop(h2);
                let g = be.unary(&t, Unary::GeluErf)?;
                drop(t);
                fc2.run(be, &g, Act::None)?
            }
            FfnW::SwiGlu { w1, w2, w3 } => {
                let a = w1.run(be, &h2, Act::Silu)?;
                let g = w2.run(be, &h2, Act::None)?;
                drop(h2);
                let m = be.binary(&a, &g, Binary::Mul)?;
                drop((a, g));
                w3.run(be, &m, Act::None)?
            }
        };
        Ok(be.gated_residual(&x, &self.ls2, &f)?)
    }
}

/// A streamed block ([`WeightsMode::Streamed`]): its file tensors in host memory, as the
/// source gave them, uploaded through [`Block::load`] (the resident path, bit for bit) when it
/// runs.
struct HostBlock {
    src: MemorySource,
    /// The block's key prefix in the file (`model.backbone.pretrained.blocks.3`).
    prefix: String,
}

impl HostBlock {
    fn copy(vb: &VarBuilder<'_>, a: &BackboneArch, i: usize) -> Result<Self> {
        let mut src = MemorySource::new(vb.prefix());
        for (name, shape) in block_tensors(a, i) {
            let t = vb.get(&name, &shape)?;
            src.insert(RawTensor {
                key: vb.full_key(&name),
                dtype: t.dtype,
                shape: t.shape.clone(),
                bytes: std::borrow::Cow::Owned(t.bytes.into_owned()),
            });
            vb.release(&name);
        }
        Ok(HostBlock {
            src,
            prefix: vb.prefix().to_string(),
        })
    }

    fn upload<B: Backend>(&self, be: &B, a: &BackboneArch, i: usize) -> Result<Block<B>> {
        let fs = FileSource(&self.src);
        Block::load(be, &VarBuilder::new(&fs).pp(&self.prefix), a, i)
    }
}

/// One exported layer (original view order): the head's tokens and the camera token.
pub(crate) struct Layer<T> {
    /// [S, P, C]: with `cat_token` the local half raw and the global half through the final
    /// norm; else the tokens through the final norm.
    pub tokens: T,
    /// [S, C]: slot 0 of the raw (un-normed) output.
    pub cam: T,
}

/// What the backbone gives the heads.
pub(crate) struct BackboneOut<T> {
    pub layers: Vec<Layer<T>>,
    /// The reference view, where one was chosen (alternating attention, 3 or more views).
    pub ref_view: Option<usize>,
}

/// The backbone's weights on the backend (position embedding and tokens on the host: they
/// are combined per resolution).
pub(crate) struct Backbone<B: Backend> {
    arch: BackboneArch,
    patch: Conv<B>,
    cls: Vec<f32>,
    pos_embed: Vec<f32>,
    camera_token: Option<Vec<f32>>,
    norm: Norm<B>,
    /// The blocks on the device ([`WeightsMode::Resident`]; empty when streamed).
    blocks: Vec<Block<B>>,
    /// The blocks in host memory ([`WeightsMode::Streamed`]; empty when resident).
    host_blocks: Vec<HostBlock>,
}

/// `x` [S, ..] with its views in `order` (position p holds view `order[p]`), by slices of
/// consecutive runs and one concatenation; the identity order is returned as is.
pub(crate) fn gather_views<B: Backend>(be: &B, x: &B::Tensor, order: &[usize]) -> Result<B::Tensor> {
    if order.iter().enumerate().all(|(p, &v)| p == v) {
        return Ok(x.clone());
    }
    let parts = view_runs(order)
        .iter()
        .map(|&(s, e)| be.slice(x, 0, s, e))
        .collect::<tc3r_gpu::Result<Vec<_>>>()?;
    Ok(be.concat(&parts.iter().collect::<Vec<_>>(), 0)?)
}

/// The runs of consecutive views of `order`, `(first, end)` each: the slices
/// [`gather_views`] takes.
pub(crate) fn view_runs(order: &[usize]) -> Vec<(usize, usize)> {
    let mut runs: Vec<(usize, usize)> = Vec::new();
    for &v in order {
        match runs.last_mut() {
            Some((_, end)) if *end == v => *end += 1,
            _ => runs.push((v, v + 1)),
        }
    }
    runs
}

/// The inverse of a view order: `inv[v]` = the position holding view v.
pub(crate) fn inverse(order: &[usize]) -> Vec<usize> {
    let mut inv = vec![0; order.len()];
    for (p, &v) in order.iter().enumerate() {
        inv[v] = p;
    }
    inv
}

impl<B: Backend> Backbone<B> {
    /// From `vb` scoped at `backbone.pretrained`; the blocks on the device or, streamed, in
    /// host memory.
    pub fn load(be: &B, vb: &VarBuilder<'_>, arch: &BackboneArch, mode: WeightsMode) -> Result<Self> {
        let d = arch.embed_dim;
        let g = arch.pos_embed_grid;
        let p = arch.patch_size;
        let patch = Conv::load(be, vb, "patch_embed.proj", d, 3, p, p, 0, true)?;
        let (mut blocks, mut host_blocks) = (Vec::new(), Vec::new());
        for i in 0..arch.depth {
            let bvb = vb.pp("blocks").pp(i);
            match mode {
                WeightsMode::Resident => blocks.push(Block::load(be, &bvb, arch, i)?),
                WeightsMode::Streamed => host_blocks.push(HostBlock::copy(&bvb, arch, i)?),
            }
        }
        Ok(Backbone {
            patch,
            cls: host_f32(vb, "cls_token", &[1, 1, d])?,
            pos_embed: host_f32(vb, "pos_embed", &[1, g * g + 1, d])?,
            camera_token: if arch.camera_token {
                Some(host_f32(vb, "camera_token", &[1, 2, d])?)
            } else {
                None
            },
            norm: Norm::load(be, vb, "norm", d, arch.final_norm_eps)?,
            blocks,
            host_blocks,
            arch: arch.clone(),
        })
    }

    /// The backbone on `x` [S, 3, H, W] (normalized images, H and W multiples of the patch).
    pub fn forward(
        &self,
        be: &B,
        x: &B::Tensor,
        strategy: RefViewStrategy,
        tr: &mut Tracer,
    ) -> Result<BackboneOut<B::Tensor>> {
        let a = &self.arch;
        let (s, hgt, wid) = (x.shape()[0], x.shape()[2], x.shape()[3]);
        let (d, ps) = (a.embed_dim, a.patch_size);
        let (ph, pw) = (hgt / ps, wid / ps);
        let (np, n) = (ph * pw, ph * pw + 1);

        // patch tokens [S, P, D]
        let pt = be
            .permute(&self.patch.run(be, x)?, &[0, 2, 3, 1])?
            .reshape(&[s, np, d])?;
        tr.put(be, "backbone.patch_embed", &pt)?;
        // + position embedding; the cls row is cls + its position
        let pos = host::interpolate_pos_embed(&self.pos_embed, a.pos_embed_grid, d, ph, pw, a.interpolate_offset);
        tr.host("backbone.pos_embed", &[1, n, d], &pos);
        let grid: Vec<f32> = (0..s).flat_map(|_| pos[d..].iter().copied()).collect();
        let pt = {
            let g = be.upload(&[s, np, d], &grid)?;
            let sum = be.binary(&pt, &g, Binary::Add)?;
            drop((pt, g));
            sum
        };
        let cls: Vec<f32> = (0..s)
            .flat_map(|_| self.cls.iter().zip(&pos[..d]).map(|(c, p)| c + p))
            .collect();
        let mut x = be.concat(&[&be.upload(&[s, 1, d], &cls)?, &pt], 1)?;
        drop(pt);
        tr.put(be, "backbone.tokens", &x)?;

        let rope_freq = a.rope_freq.unwrap_or(0.0) as f32;
        let rope = a.rope_start().is_some();
        let upload_pos =
            |local: bool| -> Result<B::Tensor> { Ok(be.upload(&[s * n, 2], &host::rope_positions(s, ph, pw, local))?) };
        // RoPE positions: local blocks see the patch grid, global blocks only token kinds
        let (pos_local, pos_global) = if rope {
            (upload_pos(true)?, upload_pos(false)?)
        } else {
            let none = be.upload(&[1, 2], &[0.0, 0.0])?;
            (none.clone(), none)
        };

        let mut local = x.clone();
        let mut order: Option<Vec<usize>> = None;
        let mut layers = Vec::with_capacity(4);
        // Streamed: block 0 now, then block i + 1 once block i's work is submitted, then
        // block i dropped (as the DiT streams its blocks).
        let streamed = !self.host_blocks.is_empty();
        let mut next = match self.host_blocks.first() {
            Some(h) => Some(h.upload(be, a, 0)?),
            None => None,
        };
        for i in 0..a.depth {
            let owned;
            let blk = if streamed {
                owned = next.take().expect("block uploaded ahead");
                &owned
            } else {
                &self.blocks[i]
            };
            if let Some(alt) = a.alt_start() {
                if i + 1 == alt && s >= 3 {
                    // the reference view from the cls tokens of this block's input
                    let cls = be.download(&be.slice(&x, 1, 0, 1)?)?;
                    let b = host::select_reference_view(&cls, s, strategy);
                    let o = host::reference_order(s, b);
                    x = gather_views(be, &x, &o)?;
                    local = x.clone();
                    order = Some(o);
                }
                if i == alt {
                    // slot 0 becomes the camera token: camera_token[0] for the reference view
                    // (position 0), camera_token[1] for the others. The package writes it in
                    // place into the tensor that is also the last local output, so the local
                    // half sees it too.
                    let ct = self
                        .camera_token
                        .as_ref()
                        .expect("alternating attention has camera tokens");
                    let cam: Vec<f32> = (0..s)
                        .flat_map(|p| ct[if p == 0 { 0 } else { d }..][..d].iter().copied())
                        .collect();
                    let rest = be.slice(&x, 1, 1, n)?;
                    x = be.concat(&[&be.upload(&[s, 1, d], &cam)?, &rest], 1)?;
                    drop(rest);
                    local = x.clone();
                }
            }
            if a.is_global(i) {
                let y = blk.run(be, &x.reshape(&[1, s * n, d])?, &pos_global, a.num_heads, rope_freq)?;
                x = y.reshape(&[s, n, d])?;
            } else {
                x = blk.run(be, &x, &pos_local, a.num_heads, rope_freq)?;
                local = x.clone();
            }
            tr.put(be, &format!("backbone.block{i}"), &x)?;
            if a.out_layers.contains(&i) {
                let normed = self.norm.run(be, &be.slice(&x, 1, 1, n)?)?;
                let (mut tokens, mut cam) = if a.cat_token {
                    let lt = be.slice(&local, 1, 1, n)?;
                    let tokens = be.concat(&[&lt, &normed], 2)?;
                    drop((lt, normed));
                    let cam = be.concat(&[&be.slice(&local, 1, 0, 1)?, &be.slice(&x, 1, 0, 1)?], 2)?;
                    (tokens, cam.reshape(&[s, 2 * d])?)
                } else {
                    (normed, be.slice(&x, 1, 0, 1)?.reshape(&[s, d])?)
                };
                if let Some(o) = &order {
                    let inv = inverse(o);
                    tokens = gather_views(be, &tokens, &inv)?;
                    cam = gather_views(be, &cam, &inv)?;
                }
                tr.put(be, &format!("backbone.layer{i}.tokens"), &tokens)?;
                tr.put(be, &format!("backbone.layer{i}.cam"), &cam)?;
                layers.push(Layer { tokens, cam });
            }
            if streamed && i + 1 < a.depth {
                be.flush()?;
                next = Some(self.host_blocks[i + 1].upload(be, a, i + 1)?);
            }
        }
        let ref_view = order.as_ref().map(|o| o[0]);
        if let (Some(o), true) = (&order, tr.on()) {
            let b = o[0] as f32;
            tr.host("backbone.ref_view", &[1], &[b]);
            let vo: Vec<f32> = o.iter().map(|&v| v as f32).collect();
            tr.host("backbone.view_order", &[s], &vo);
        }
        Ok(BackboneOut { layers, ref_view })
    }
}
