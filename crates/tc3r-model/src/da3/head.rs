//! The dense heads (docs/da3.md sections 4 and 6): DualDPT (depth + confidence, and the ray
//! branch) and DPT (depth + sky), run one view at a time (the package runs chunks of 8; the
//! result does not depend on it), so the UV position embeddings are uploaded once per size
//! and never repeated per view.
//!
//! Layouts: the 1x1 projections run as linears on the `[1, P, C]` tokens (channels last), the
//! UV embedding is added there, and the ConvTranspose2d with kernel = stride is a linear to
//! `C_out k^2` followed by a pixel shuffle (`permute`), exactly the same sums as the
//! transposed convolution; everything after is NCHW.

use std::collections::HashMap;

use tc3r_gpu::{Act, Backend, Binary, TensorLike, Unary};

use super::config::{HeadArch, HeadKind, HeadNorm};
use super::host;
use super::params::{permute_host, Conv, Linear, Norm};
use super::trace::Tracer;
use crate::error::Result;
use crate::source::VarBuilder;

/// `x + conv2(relu(conv1(relu(x))))`.
struct Rcu<B: Backend> {
    conv1: Conv<B>,
    conv2: Conv<B>,
}

impl<B: Backend> Rcu<B> {
    fn load(be: &B, vb: &VarBuilder<'_>, f: usize) -> Result<Self> {
        Ok(Rcu {
            conv1: Conv::load(be, vb, "conv1", f, f, 3, 1, 1, true)?,
            conv2: Conv::load(be, vb, "conv2", f, f, 3, 1, 1, true)?,
        })
    }

    fn run(&self, be: &B, x: &B::Tensor) -> Result<B::Tensor> {
        let t = self.conv1.run(be, &be.unary(x, Unary::Relu)?)?;
        let t2 = self.conv2.run(be, &be.unary(&t, Unary::Relu)?)?;
        drop(t);
        Ok(be.binary(&t2, x, Binary::Add)?)
    }
}

/// `out_conv(up(RCU2(a + RCU1(b)), size))`, `up` bilinear with aligned corners.
struct Fusion<B: Backend> {
    rcu1: Option<Rcu<B>>,
    rcu2: Rcu<B>,
    out_conv: Conv<B>,
}

impl<B: Backend> Fusion<B> {
    fn load(be: &B, vb: &VarBuilder<'_>, f: usize, residual: bool) -> Result<Self> {
        Ok(Fusion {
            rcu1: if residual {
                Some(Rcu::load(be, &vb.pp("resConfUnit1"), f)?)
            } else {
                None
            },
            rcu2: Rcu::load(be, &vb.pp("resConfUnit2"), f)?,
            out_conv: Conv::load(be, vb, "out_conv", f, f, 1, 1, 0, true)?,
        })
    }

    fn run(&self, be: &B, a: &B::Tensor, b: Option<&B::Tensor>, size: [usize; 2]) -> Result<B::Tensor> {
        let y = match (b, &self.rcu1) {
            (Some(b), Some(r)) => be.binary(a, &r.run(be, b)?, Binary::Add)?,
            _ => a.clone(),
        };
        let r = self.rcu2.run(be, &y)?;
        drop(y);
        let up = be.resize_bilinear(&r, size[0], size[1])?;
        drop(r);
        self.out_conv.run(be, &up)
    }
}

/// The four fusion blocks of one chain (`refinenet1..4`, index 0 = refinenet1).
struct Chain<B: Backend>([Fusion<B>; 4]);

impl<B: Backend> Chain<B> {
    fn load(be: &B, vb: &VarBuilder<'_>, f: usize, suffix: &str) -> Result<Self> {
        let one = |r: usize| Fusion::load(be, &vb.pp(format!("refinenet{r}{suffix}")), f, r != 4);
        Ok(Chain([one(1)?, one(2)?, one(3)?, one(4)?]))
    }

    /// Top-down fusion of the four levels `l` (after `layer*_rn`) -> [1, F, 2 h1, 2 w1].
    fn run(&self, be: &B, l: &[B::Tensor; 4]) -> Result<B::Tensor> {
        let hw = |t: &B::Tensor| [t.shape()[2], t.shape()[3]];
        let [r1, r2, r3, r4] = &self.0;
        let mut out = r4.run(be, &l[3], None, hw(&l[2]))?;
        out = r3.run(be, &out, Some(&l[2]), hw(&l[1]))?;
        out = r2.run(be, &out, Some(&l[1]), hw(&l[0]))?;
        let [h1, w1] = hw(&l[0]);
        r1.run(be, &out, Some(&l[0]), [2 * h1, 2 * w1])
    }
}

/// A ConvTranspose2d with kernel = stride = `k` as a linear `[C_out k k, C_in]` on channels-last
/// input and a pixel shuffle.
struct ConvT<B: Backend> {
    lin: Linear<B>,
    cout: usize,
    k: usize,
}

impl<B: Backend> ConvT<B> {
    fn load(be: &B, vb: &VarBuilder<'_>, name: &str, cin: usize, cout: usize, k: usize) -> Result<Self> {
        let w = vb.get(&format!("{name}.weight"), &[cin, cout, k, k])?;
        let b = vb.get(&format!("{name}.bias"), &[cout])?.to_f32_vec()?;
        // W[c, o, i, j] -> W'[(o, i, j), c]
        let mut wt = permute_host(&w, &[1, 2, 3, 0]);
        wt.shape = vec![cout * k * k, cin];
        let bt: Vec<f32> = b.iter().flat_map(|&v| std::iter::repeat_n(v, k * k)).collect();
        let lin = Linear::from_host(
            be,
            &wt,
            Some(&tc3r_weights::RawTensor::from_f32(
                format!("{name}.bias"),
                vec![cout * k * k],
                &bt,
            )),
        )?;
        vb.release(&format!("{name}.weight"));
        Ok(ConvT { lin, cout, k })
    }

    /// `x` [1, h, w, C_in] -> [1, C_out, h k, w k].
    fn run(&self, be: &B, x: &B::Tensor) -> Result<B::Tensor> {
        let (h, w) = (x.shape()[1], x.shape()[2]);
        let (o, k) = (self.cout, self.k);
        let y = self.lin.run(be, x, Act::None)?.reshape(&[1, h, w, o, k, k])?;
        Ok(be.permute(&y, &[0, 3, 1, 4, 2, 5])?.reshape(&[1, o, h * k, w * k])?)
    }
}

enum Resize<B: Backend> {
    ConvT(ConvT<B>),
    Identity,
    Down(Conv<B>),
}

/// The ray branch of DualDPT (only its last level is used).
struct Aux<B: Backend> {
    chain: Chain<B>,
    conv1: Vec<Conv<B>>,
    conv2: Conv<B>,
    norm: Norm<B>,
    out: Linear<B>,
}

/// What the head computes for one view.
pub(crate) struct HeadOut {
    /// [H, W].
    pub depth: Vec<f32>,
    /// [H, W] (DualDPT).
    pub conf: Option<Vec<f32>>,
    /// [H, W] (DPT with sky head).
    pub sky: Option<Vec<f32>>,
    /// [8 ph, 8 pw, 6] and [8 ph, 8 pw] (DualDPT, when asked).
    pub rays: Option<(Vec<f32>, Vec<f32>)>,
}

/// A DPT or DualDPT head on the backend.
pub(crate) struct Head<B: Backend> {
    arch: HeadArch,
    norm: Option<Norm<B>>,
    projects: Vec<Linear<B>>,
    resize: Vec<Resize<B>>,
    layer_rn: Vec<Conv<B>>,
    main: Chain<B>,
    output_conv1: Conv<B>,
    output_conv2: (Conv<B>, Conv<B>),
    sky_conv2: Option<(Conv<B>, Conv<B>)>,
    aux: Option<Aux<B>>,
}

/// The UV embeddings of one forward pass, uploaded once per (channels, h, w, layout) and
/// shared by its views.
pub(crate) struct UvCache<T>(HashMap<(usize, usize, usize, bool), T>);

impl<T> UvCache<T> {
    pub fn new() -> Self {
        UvCache(HashMap::new())
    }
}

impl<B: Backend> Head<B> {
    /// From `vb` scoped at `head`.
    pub fn load(be: &B, vb: &VarBuilder<'_>, a: &HeadArch) -> Result<Self> {
        let (c, f, oc) = (a.dim_in, a.features, &a.out_channels);
        let norm = match a.norm {
            HeadNorm::Layer => Some(Norm::load(be, vb, "norm", c, 1e-5)?),
            HeadNorm::Identity => None,
        };
        let mut projects = Vec::new();
        let mut layer_rn = Vec::new();
        for (k, &o) in oc.iter().enumerate() {
            let key = format!("projects.{k}");
            let w = vb.get(&format!("{key}.weight"), &[o, c, 1, 1])?;
            let mut w2 = w.clone();
            w2.shape = vec![o, c];
            let b = vb.get(&format!("{key}.bias"), &[o])?;
            projects.push(Linear::from_host(be, &w2, Some(&b))?);
            layer_rn.push(Conv::load(
                be,
                vb,
                &format!("scratch.layer{}_rn", k + 1),
                f,
                o,
                3,
                1,
                1,
                false,
            )?);
        }
        let resize = vec![
            Resize::ConvT(ConvT::load(be, vb, "resize_layers.0", oc[0], oc[0], 4)?),
            Resize::ConvT(ConvT::load(be, vb, "resize_layers.1", oc[1], oc[1], 2)?),
            Resize::Identity,
            Resize::Down(Conv::load(be, vb, "resize_layers.3", oc[3], oc[3], 3, 2, 1, true)?),
        ];
        let sc = vb.pp("scratch");
        let h2 = a.head_features_2;
        let conv2 = |name: &str, out: usize| -> Result<(Conv<B>, Conv<B>)> {
            Ok((
                Conv::load(be, &sc, &format!("{name}.0"), h2, f / 2, 3, 1, 1, true)?,
                Conv::load(be, &sc, &format!("{name}.2"), out, h2, 1, 1, 0, true)?,
            ))
        };
        let aux = match a.kind {
            HeadKind::DualDpt => {
                let levels = a.aux_levels.unwrap_or(4);
                let last = levels - 1;
                let n = a.aux_out1_conv_num.unwrap_or(5);
                let conv1 = (0..n)
                    .map(|j| {
                        let (o, i) = if j % 2 == 0 { (f / 2, f) } else { (f, f / 2) };
                        Conv::load(be, &sc, &format!("output_conv1_aux.{last}.{j}"), o, i, 3, 1, 1, true)
                    })
                    .collect::<Result<Vec<_>>>()?;
                let o2 = sc.pp(format!("output_conv2_aux.{last}"));
                let out_dim = a.aux_output_dim.unwrap_or(7);
                let w = o2.get("5.weight", &[out_dim, h2, 1, 1])?;
                let mut w2 = w.clone();
                w2.shape = vec![out_dim, h2];
                Some(Aux {
                    chain: Chain::load(be, &sc, f, "_aux")?,
                    conv1,
                    conv2: Conv::load(be, &o2, "0", h2, f / 2, 3, 1, 1, true)?,
                    // one LayerNorm shared by every level, saved under level 0 only
                    norm: Norm::load(be, &sc, "output_conv2_aux.0.2", h2, 1e-5)?,
                    out: Linear::from_host(be, &w2, Some(&o2.get("5.bias", &[out_dim])?))?,
                })
            }
            HeadKind::Dpt => None,
        };
        Ok(Head {
            norm,
            projects,
            resize,
            layer_rn,
            main: Chain::load(be, &sc, f, "")?,
            output_conv1: Conv::load(be, &sc, "output_conv1", f / 2, f, 3, 1, 1, true)?,
            output_conv2: conv2("output_conv2", a.output_dim)?,
            sky_conv2: if a.sky() {
                Some(conv2("sky_output_conv2", 1)?)
            } else {
                None
            },
            aux,
            arch: a.clone(),
        })
    }

    /// The UV embedding of a `c`-channel `h x w` map of an `img = [H, W]` image, `[1, h*w, c]`
    /// (`hwc`) or `[1, c, h, w]`.
    #[allow(clippy::too_many_arguments)]
    fn uv(
        be: &B,
        cache: &mut UvCache<B::Tensor>,
        c: usize,
        h: usize,
        w: usize,
        img: [usize; 2],
        hwc: bool,
    ) -> Result<B::Tensor> {
        let key = (c, h, w, hwc);
        if let Some(t) = cache.0.get(&key) {
            return Ok(t.clone());
        }
        let t = if hwc {
            be.upload(&[1, h * w, c], &host::uv_embed_hwc(c, h, w, img[1], img[0]))?
        } else {
            be.upload(&[1, c, h, w], &host::uv_embed_chw(c, h, w, img[1], img[0]))?
        };
        cache.0.insert(key, t.clone());
        Ok(t)
    }

    /// The head on one view: `tokens` the four exported layers of it, each [1, P, C] (dropped
    /// once projected), for an
    /// `img = [H, W]` image. `rays`: also run the ray branch (DualDPT). `uv`: the pass's
    /// UV embeddings (one image size per pass).
    pub fn forward(
        &self,
        be: &B,
        tokens: Vec<B::Tensor>,
        img: [usize; 2],
        rays: bool,
        uv: &mut UvCache<B::Tensor>,
        tr: &mut Tracer,
    ) -> Result<HeadOut> {
        let a = &self.arch;
        let ps = a.patch_size;
        let (ph, pw) = (img[0] / ps, img[1] / ps);
        let f = a.features;
        let mut levels = Vec::with_capacity(4);
        for (k, t) in tokens.into_iter().enumerate() {
            let t = match &self.norm {
                Some(n) => {
                    let u = n.run(be, &t)?;
                    drop(t);
                    u
                }
                None => t,
            };
            let oc = a.out_channels[k];
            let mut y = self.projects[k].run(be, &t, Act::None)?;
            drop(t);
            if a.pos_embed {
                y = be.binary(&y, &Self::uv(be, uv, oc, ph, pw, img, true)?, Binary::Add)?;
            }
            let y = y.reshape(&[1, ph, pw, oc])?;
            let z = match &self.resize[k] {
                Resize::ConvT(ct) => ct.run(be, &y)?,
                Resize::Identity => be.permute(&y, &[0, 3, 1, 2])?,
                Resize::Down(conv) => conv.run(be, &be.permute(&y, &[0, 3, 1, 2])?)?,
            };
            drop(y);
            tr.put_view(be, &format!("head.resize{k}"), &z)?;
            levels.push(self.layer_rn[k].run(be, &z)?);
        }
        let levels: [B::Tensor; 4] = levels
            .try_into()
            .map_err(|_| crate::ModelError::Input("four levels".into()))?;

        let fused = self.output_conv1.run(be, &self.main.run(be, &levels)?)?;
        let mut feat = be.resize_bilinear(&fused, img[0], img[1])?;
        drop(fused);
        if a.pos_embed {
            feat = be.binary(
                &feat,
                &Self::uv(be, uv, f / 2, img[0], img[1], img, false)?,
                Binary::Add,
            )?;
        }
        let logits = {
            let c0 = self.output_conv2.0.run(be, &feat)?;
            let r0 = be.unary(&c0, Unary::Relu)?;
            drop(c0);
            self.output_conv2.1.run(be, &r0)?
        };
        let plane = [1, img[0], img[1]];
        let mut out = HeadOut {
            depth: Vec::new(),
            conf: None,
            sky: None,
            rays: None,
        };
        match a.kind {
            HeadKind::DualDpt => {
                let d = be.unary(&be.slice(&logits, 1, 0, 1)?, Unary::Exp)?;
                let c = be.unary(&be.slice(&logits, 1, 1, 2)?, Unary::ExpPlus1)?;
                out.depth = be.download(&d)?;
                out.conf = Some(be.download(&c)?);
            }
            HeadKind::Dpt => {
                out.depth = be.download(&be.unary(&logits, Unary::Exp)?)?;
                if let Some((c0, c1)) = &self.sky_conv2 {
                    let s = c1.run(be, &be.unary(&c0.run(be, &feat)?, Unary::Relu)?)?;
                    out.sky = Some(be.download(&be.unary(&s, Unary::Relu)?)?);
                }
            }
        }
        drop((feat, logits));
        tr.host_view("head.depth", &plane, &out.depth);
        if let Some(c) = &out.conf {
            tr.host_view("head.depth_conf", &plane, c);
        }
        if let Some(s) = &out.sky {
            tr.host_view("head.sky", &plane, s);
        }
        if let (Some(aux), true) = (&self.aux, rays) {
            let mut y = aux.chain.run(be, &levels)?;
            for c in &aux.conv1 {
                y = c.run(be, &y)?;
            }
            let (h8, w8) = (y.shape()[2], y.shape()[3]);
            if a.pos_embed {
                y = be.binary(&y, &Self::uv(be, uv, f / 2, h8, w8, img, false)?, Binary::Add)?;
            }
            // LayerNorm over the channels per pixel, then ReLU and the 1x1 conv, channels last
            let c2 = aux.conv2.run(be, &y)?;
            drop(y);
            let p = be.permute(&c2, &[0, 2, 3, 1])?;
            drop(c2);
            let nrm = aux.norm.run(be, &p)?;
            drop(p);
            let r = be.unary(&nrm, Unary::Relu)?;
            drop(nrm);
            let y = aux.out.run(be, &r, Act::None)?;
            drop(r);
            let ray = be.download(&be.slice(&y, 3, 0, 6)?)?;
            let conf = be.download(&be.unary(&be.slice(&y, 3, 6, 7)?, Unary::ExpPlus1)?)?;
            tr.host_view("head.ray", &[1, h8, w8, 6], &ray);
            tr.host_view("head.ray_conf", &[1, h8, w8], &conf);
            out.rays = Some((ray, conf));
        }
        Ok(out)
    }
}
