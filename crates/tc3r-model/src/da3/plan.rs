//! The DA3 memory plan: the bytes a backend holds for a network's weights, and the peak of a
//! forward pass over `S` views of `H x W`, both before anything is loaded.
//!
//! [`weight_bytes`] mirrors what [`super::Da3::load`] uploads (every tensor in the backend's
//! size classes, in the file's dtype where the loader keeps it); [`plan_forward`] replays the
//! allocations of [`super::Da3::forward_with`] in its order, tensor by tensor, on a [`Tally`]
//! (the backbone, each view's head, the camera decoder; both branches of a nested model). The
//! wgpu backend's measured resident bytes and peak equal them (tests/memory.rs in tc3r-track):
//! any change to the forward's allocations or drops must be made here too.
//!
//! Streamed blocks ([`WeightsMode::Streamed`]) leave the backbone blocks out of the resident
//! weights; the pass holds block `i` from the end of block `i - 1` (where it is uploaded, beside
//! block `i - 1`) to the end of its own iteration.
//!
//! The only data-dependent allocation is the reordering around the reference view (a
//! permutation of the views, free when the chosen view is view 0); unless the view is given,
//! the plan takes the largest over every choice.

use std::collections::HashMap;

use tc3r_gpu::{Backend, DType};

use super::backbone::{inverse, view_runs};
use super::config::{BackboneArch, BranchArch, Da3Arch, Ffn, HeadArch, HeadKind, HeadNorm};
use super::host::reference_order;
use crate::tally::Tally;
use crate::WeightsMode;

/// What a DA3 forward needs: its resident weights and the peak of the pass above them.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Da3Plan {
    /// Bytes of the uploaded weights.
    pub weights: u64,
    /// The most bytes the forward pass holds at once above the weights (the input included).
    pub activations: u64,
    /// Views, height and width planned for.
    pub views: usize,
    pub height: usize,
    pub width: usize,
}

impl Da3Plan {
    /// Weights plus activations: the device memory the pass needs.
    pub fn peak(&self) -> u64 {
        self.weights + self.activations
    }
}

/// What [`plan_forward`] is told about the pass.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct PassShape {
    /// Views `S`.
    pub views: usize,
    /// Processing height and width (multiples of the 14-pixel patch).
    pub height: usize,
    pub width: usize,
    /// Whether DualDPT's ray branch runs ([`super::Da3Options::rays`]).
    pub rays: bool,
    /// The reference view, when known; `None` plans for the costliest choice.
    pub ref_view: Option<usize>,
    /// The device's binding window in bytes (attention splits beyond it).
    pub max_binding: u64,
}

/// The full plan of `arch` for `pass` on backend `B` with the blocks kept as `mode` says, with
/// the weights' dtypes from `dtype_of(key)` (the file's dtype of each tensor key, `model.*`).
pub fn plan<B: Backend>(
    arch: &Da3Arch,
    dtype_of: &dyn Fn(&str) -> DType,
    pass: &PassShape,
    mode: WeightsMode,
) -> Da3Plan {
    let mut t = Tally::new::<B>();
    let streamed = match mode {
        WeightsMode::Resident => Vec::new(),
        WeightsMode::Streamed => block_bytes::<B>(arch, dtype_of),
    };
    plan_forward(&mut t, arch, pass, &streamed);
    Da3Plan {
        weights: weight_bytes::<B>(arch, dtype_of, mode),
        activations: t.peak(),
        views: pass.views,
        height: pass.height,
        width: pass.width,
    }
}

/// The blocks' mode a `budget` calls for: resident unless the resident weights and a 2-view
/// pass of `h x w` (the largest processing size: `process_res` square) exceed it, then
/// streamed.
pub fn mode_for_budget<B: Backend>(
    arch: &Da3Arch,
    dtype_of: &dyn Fn(&str) -> DType,
    budget: u64,
    (h, w): (usize, usize),
    max_binding: u64,
) -> WeightsMode {
    let pass = PassShape {
        views: 2,
        height: h,
        width: w,
        rays: false,
        ref_view: None,
        max_binding,
    };
    if plan::<B>(arch, dtype_of, &pass, WeightsMode::Resident).peak() <= budget {
        WeightsMode::Resident
    } else {
        WeightsMode::Streamed
    }
}

/// The dtype a loaded weight keeps: f64 files are widened to f32 ([`crate::storable`]).
fn stored(d: DType) -> DType {
    match d {
        DType::F64 => DType::F32,
        other => other,
    }
}

/// Counts uploaded weights as [`super::Da3::load`] makes them.
struct Weights<'a, B: Backend> {
    dtype_of: &'a dyn Fn(&str) -> DType,
    bytes: u64,
    _b: std::marker::PhantomData<B>,
}

impl<B: Backend> Weights<'_, B> {
    fn add(&mut self, numel: usize, dtype: DType) {
        self.bytes += B::tensor_bytes(numel, dtype);
    }
    fn dtype(&self, key: &str) -> DType {
        stored((self.dtype_of)(key))
    }
    /// An f32 vector ([`super::params::vector`], a bias or a norm's parameter).
    fn vector(&mut self, n: usize) {
        self.add(n, DType::F32);
    }
    fn norm(&mut self, n: usize) {
        self.vector(n);
        self.vector(n);
    }
    /// A `[out, inp]` weight stored as `key`'s dtype, and its f32 bias.
    fn linear(&mut self, key: &str, out: usize, inp: usize) {
        let d = self.dtype(&format!("{key}.weight"));
        self.add(out * inp, d);
        self.vector(out);
    }
    fn conv(&mut self, key: &str, out: usize, inp: usize, k: usize, stride: usize, bias: bool) {
        let d = self.dtype(&format!("{key}.weight"));
        self.add(B::conv2d_weight_numel(&[out, inp, k, k], stride), d);
        if bias {
            self.vector(out);
        }
    }

    fn backbone(&mut self, p: &str, a: &BackboneArch, blocks: bool) {
        let (d, ps) = (a.embed_dim, a.patch_size);
        self.conv(&format!("{p}.patch_embed.proj"), d, 3, ps, ps, true);
        if blocks {
            for i in 0..a.depth {
                self.block(&format!("{p}.blocks.{i}"), a, i);
            }
        }
        self.norm(d);
    }

    /// Backbone block `i`, its keys under `b`.
    fn block(&mut self, b: &str, a: &BackboneArch, i: usize) {
        let (d, h) = (a.embed_dim, a.ffn_hidden);
        self.norm(d);
        self.norm(d);
        for _ in 0..3 {
            self.linear(&format!("{b}.attn.qkv"), d, d);
        }
        if a.qknorm_start().is_some_and(|s| i >= s) {
            self.norm(a.head_dim);
            self.norm(a.head_dim);
        }
        self.linear(&format!("{b}.attn.proj"), d, d);
        self.vector(d);
        self.vector(d);
        match a.ffn {
            Ffn::MlpGelu => {
                self.linear(&format!("{b}.mlp.fc1"), h, d);
                self.linear(&format!("{b}.mlp.fc2"), d, h);
            }
            Ffn::SwiGlu => {
                self.linear(&format!("{b}.mlp.w12"), h, d);
                self.linear(&format!("{b}.mlp.w12"), h, d);
                self.linear(&format!("{b}.mlp.w3"), d, h);
            }
        }
    }

    fn chain(&mut self, p: &str, f: usize, suffix: &str) {
        for r in 1..=4 {
            let q = format!("{p}.refinenet{r}{suffix}");
            let units: &[&str] = if r != 4 {
                &["resConfUnit1", "resConfUnit2"]
            } else {
                &["resConfUnit2"]
            };
            for u in units {
                self.conv(&format!("{q}.{u}.conv1"), f, f, 3, 1, true);
                self.conv(&format!("{q}.{u}.conv2"), f, f, 3, 1, true);
            }
            self.conv(&format!("{q}.out_conv"), f, f, 1, 1, true);
        }
    }

    fn head(&mut self, p: &str, a: &HeadArch) {
        let (c, f, oc, h2) = (a.dim_in, a.features, &a.out_channels, a.head_features_2);
        if a.norm == HeadNorm::Layer {
            self.norm(c);
        }
        let sc = format!("{p}.scratch");
        for (k, &o) in oc.iter().enumerate() {
            self.linear(&format!("{p}.projects.{k}"), o, c);
            self.conv(&format!("{sc}.layer{}_rn", k + 1), f, o, 3, 1, false);
        }
        for (k, r) in [(0, 4), (1, 2)] {
            let key = format!("{p}.resize_layers.{k}.weight");
            let d = self.dtype(&key);
            self.add(oc[k] * r * r * oc[k], d);
            self.vector(oc[k] * r * r);
        }
        self.conv(&format!("{p}.resize_layers.3"), oc[3], oc[3], 3, 2, true);
        let conv2 = |w: &mut Self, name: &str, out: usize| {
            w.conv(&format!("{sc}.{name}.0"), h2, f / 2, 3, 1, true);
            w.conv(&format!("{sc}.{name}.2"), out, h2, 1, 1, true);
        };
        if a.kind == HeadKind::DualDpt {
            let last = a.aux_levels.unwrap_or(4) - 1;
            for j in 0..a.aux_out1_conv_num.unwrap_or(5) {
                let (o, i) = if j % 2 == 0 { (f / 2, f) } else { (f, f / 2) };
                self.conv(&format!("{sc}.output_conv1_aux.{last}.{j}"), o, i, 3, 1, true);
            }
            let o2 = format!("{sc}.output_conv2_aux.{last}");
            self.chain(&sc, f, "_aux");
            self.conv(&format!("{o2}.0"), h2, f / 2, 3, 1, true);
            self.norm(h2);
            self.linear(&format!("{o2}.5"), a.aux_output_dim.unwrap_or(7), h2);
        }
        self.chain(&sc, f, "");
        self.conv(&format!("{sc}.output_conv1"), f / 2, f, 3, 1, true);
        conv2(self, "output_conv2", a.output_dim);
        if a.sky() {
            conv2(self, "sky_output_conv2", 1);
        }
    }

    fn branch(&mut self, p: &str, a: &BranchArch, blocks: bool) {
        self.backbone(&format!("{p}.backbone.pretrained"), &a.backbone, blocks);
        self.head(&format!("{p}.head"), &a.head);
        if let Some(cd) = &a.cam_dec {
            let c = cd.dim_in;
            self.linear(&format!("{p}.cam_dec.backbone.0"), c, c);
            self.linear(&format!("{p}.cam_dec.backbone.2"), c, c);
            let d = self.dtype(&format!("{p}.cam_dec.fc_t.weight"));
            self.add(9 * c, d);
            self.vector(9);
        }
    }
}

/// The bytes backend `B` holds for the weights of `arch` once loaded with the blocks kept as
/// `mode` says (streamed: the backbone blocks are not resident), with each tensor's file dtype
/// from `dtype_of(key)`.
pub fn weight_bytes<B: Backend>(arch: &Da3Arch, dtype_of: &dyn Fn(&str) -> DType, mode: WeightsMode) -> u64 {
    let mut w = Weights::<B> {
        dtype_of,
        bytes: 0,
        _b: std::marker::PhantomData,
    };
    let blocks = mode == WeightsMode::Resident;
    for (prefix, b) in super::tensors::branch_prefixes(arch) {
        w.branch(prefix, b, blocks);
    }
    w.bytes
}

/// The device bytes of each backbone block's weights, per branch in file order (what a
/// streamed block holds while it is on the device).
pub fn block_bytes<B: Backend>(arch: &Da3Arch, dtype_of: &dyn Fn(&str) -> DType) -> Vec<Vec<u64>> {
    super::tensors::branch_prefixes(arch)
        .into_iter()
        .map(|(prefix, b)| {
            (0..b.backbone.depth)
                .map(|i| {
                    let mut w = Weights::<B> {
                        dtype_of,
                        bytes: 0,
                        _b: std::marker::PhantomData,
                    };
                    w.block(&format!("{prefix}.backbone.pretrained.blocks.{i}"), &b.backbone, i);
                    w.bytes
                })
                .collect()
        })
        .collect()
}

/// Shared tensors (a handle cloned) over a [`Tally`]: a buffer is counted once and freed
/// with its last handle, as the backend's reference-counted buffers are.
struct Live<'a> {
    t: &'a mut Tally,
    bufs: Vec<(u64, usize)>,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
struct Id(usize);

impl Live<'_> {
    /// A new f32 tensor of `elems`.
    fn alloc(&mut self, elems: usize) -> Id {
        let b = self.t.alloc(elems);
        self.bufs.push((b, 1));
        Id(self.bufs.len() - 1)
    }
    /// Tensors already sized in backend bytes (a streamed block's weights).
    fn alloc_bytes(&mut self, bytes: u64) -> Id {
        let b = self.t.alloc_bytes(bytes);
        self.bufs.push((b, 1));
        Id(self.bufs.len() - 1)
    }
    /// Another handle to `id` (`clone()`).
    fn share(&mut self, id: Id) -> Id {
        self.bufs[id.0].1 += 1;
        id
    }
    /// Drop one handle.
    fn release(&mut self, id: Id) {
        let (b, rc) = &mut self.bufs[id.0];
        *rc -= 1;
        if *rc == 0 {
            self.t.free(*b);
        }
    }
    /// A temporary: allocated and dropped (the op's output dies at the end of its statement).
    fn temp(&mut self, elems: usize) {
        let i = self.alloc(elems);
        self.release(i);
    }
    /// [`super::backbone::gather_views`] of `x` (`per` elements a view) into `order`.
    fn gather(&mut self, x: Id, order: &[usize], per: usize) -> Id {
        if order.iter().enumerate().all(|(p, &v)| p == v) {
            return self.share(x);
        }
        let parts: Vec<Id> = view_runs(order)
            .iter()
            .map(|&(s, e)| self.alloc((e - s) * per))
            .collect();
        let out = self.alloc(order.len() * per);
        for p in parts {
            self.release(p);
        }
        out
    }
}

/// One backbone block on `e` = tokens x D elements in `b` sequences of `n` tokens.
fn block(l: &mut Live<'_>, a: &BackboneArch, i: usize, b: usize, n: usize, window: u64) -> Id {
    let e = b * n * a.embed_dim;
    let h = l.alloc(e);
    let mut qk = [Id(0); 2];
    for q in qk.iter_mut() {
        let mut t = l.alloc(e);
        if a.qknorm_start().is_some_and(|s| i >= s) {
            let u = l.alloc(e);
            l.release(t);
            t = u;
        }
        if a.rope_start().is_some_and(|s| i >= s) {
            let u = l.alloc(e);
            l.release(t);
            t = u;
        }
        *q = t;
    }
    let v = l.alloc(e);
    l.release(h);
    let att = l.alloc(e);
    let q = [b, n, a.num_heads, a.head_dim];
    l.t.attention_scratch(&q, &q, &q, [DType::F32; 2], window);
    l.release(qk[0]);
    l.release(qk[1]);
    l.release(v);
    let y = l.alloc(e);
    l.release(att);
    let x = l.alloc(e);
    l.release(y);
    let h2 = l.alloc(e);
    let hid = b * n * a.ffn_hidden;
    let f = match a.ffn {
        Ffn::MlpGelu => {
            let t = l.alloc(hid);
            l.release(h2);
            let g = l.alloc(hid);
            l.release(t);
            let f = l.alloc(e);
            l.release(g);
            f
        }
        Ffn::SwiGlu => {
            let s = l.alloc(hid);
            let g = l.alloc(hid);
            l.release(h2);
            let m = l.alloc(hid);
            l.release(s);
            l.release(g);
            let f = l.alloc(e);
            l.release(m);
            f
        }
    };
    let out = l.alloc(e);
    l.release(x);
    l.release(f);
    out
}

/// The backbone on `S` views of `ph x pw` patches; returns each exported layer's (tokens, cam).
/// `blocks`: each block's bytes when they are streamed.
fn backbone(
    l: &mut Live<'_>,
    a: &BackboneArch,
    (s, ph, pw): (usize, usize, usize),
    pass: &PassShape,
    blocks: Option<&[u64]>,
) -> Vec<(Id, Id)> {
    let d = a.embed_dim;
    let (np, n) = (ph * pw, ph * pw + 1);
    let conv = l.alloc(s * d * np);
    let pt = l.alloc(s * np * d);
    l.release(conv);
    let g = l.alloc(s * np * d);
    let sum = l.alloc(s * np * d);
    l.release(pt);
    l.release(g);
    let cls = l.alloc(s * d);
    let mut x = l.alloc(s * n * d);
    l.release(cls);
    l.release(sum);
    let pos = if a.rope_start().is_some() {
        vec![l.alloc(s * n * 2), l.alloc(s * n * 2)]
    } else {
        vec![l.alloc(2)]
    };
    let mut local = l.share(x);
    let mut order: Option<Vec<usize>> = None;
    let mut layers = Vec::new();
    let mut cur = match blocks {
        Some(b) if a.depth > 0 => Some(l.alloc_bytes(b[0])),
        _ => None,
    };
    for i in 0..a.depth {
        if let Some(alt) = a.alt_start() {
            if i + 1 == alt && s >= 3 {
                l.temp(s * d);
                let o = reference_order(s, pass.ref_view.unwrap_or(0));
                let nx = l.gather(x, &o, n * d);
                l.release(x);
                x = nx;
                let nl = l.share(x);
                l.release(local);
                local = nl;
                order = Some(o);
            }
            if i == alt {
                let rest = l.alloc(s * (n - 1) * d);
                let cam = l.alloc(s * d);
                let nx = l.alloc(s * n * d);
                l.release(x);
                x = nx;
                l.release(cam);
                l.release(rest);
                let nl = l.share(x);
                l.release(local);
                local = nl;
            }
        }
        let y = if a.is_global(i) {
            block(l, a, i, 1, s * n, pass.max_binding)
        } else {
            block(l, a, i, s, n, pass.max_binding)
        };
        l.release(x);
        x = y;
        if !a.is_global(i) {
            let nl = l.share(x);
            l.release(local);
            local = nl;
        }
        if a.out_layers.contains(&i) {
            let sl = l.alloc(s * (n - 1) * d);
            let normed = l.alloc(s * (n - 1) * d);
            l.release(sl);
            let (mut tokens, mut cam, w) = if a.cat_token {
                let lt = l.alloc(s * (n - 1) * d);
                let tokens = l.alloc(s * (n - 1) * 2 * d);
                l.release(lt);
                l.release(normed);
                let c1 = l.alloc(s * d);
                let c2 = l.alloc(s * d);
                let cam = l.alloc(s * 2 * d);
                l.release(c1);
                l.release(c2);
                (tokens, cam, 2 * d)
            } else {
                (normed, l.alloc(s * d), d)
            };
            if let Some(o) = &order {
                let inv = inverse(o);
                let nt = l.gather(tokens, &inv, (n - 1) * w);
                l.release(tokens);
                tokens = nt;
                let nc = l.gather(cam, &inv, w);
                l.release(cam);
                cam = nc;
            }
            layers.push((tokens, cam));
        }
        if let (Some(b), Some(c)) = (blocks, cur) {
            let next = (i + 1 < a.depth).then(|| l.alloc_bytes(b[i + 1]));
            l.release(c);
            cur = next;
        }
    }
    for p in pos {
        l.release(p);
    }
    l.release(local);
    l.release(x);
    layers
}

/// `x + conv2(relu(conv1(relu(x))))` on `e` elements (f channels, every conv keeps the size).
fn rcu(l: &mut Live<'_>, e: usize) -> Id {
    let r = l.alloc(e);
    let t = l.alloc(e);
    l.release(r);
    let r2 = l.alloc(e);
    let t2 = l.alloc(e);
    l.release(r2);
    l.release(t);
    let out = l.alloc(e);
    l.release(t2);
    out
}

/// A fusion block on `a` (and `b`) of `e` elements, up to `up` elements.
fn fusion(l: &mut Live<'_>, a: Id, b: Option<Id>, e: usize, up: usize) -> Id {
    let y = match b {
        Some(_) => {
            let r = rcu(l, e);
            let y = l.alloc(e);
            l.release(r);
            y
        }
        None => l.share(a),
    };
    let r = rcu(l, e);
    l.release(y);
    let u = l.alloc(up);
    l.release(r);
    let out = l.alloc(up);
    l.release(u);
    out
}

/// The four-block chain on the levels `lv` of sizes `hw` (f channels); its output is
/// `f x 2h0 x 2w0`.
fn chain(l: &mut Live<'_>, f: usize, lv: &[Id; 4], hw: &[(usize, usize); 4]) -> Id {
    let el = |k: usize| f * hw[k].0 * hw[k].1;
    let mut out = fusion(l, lv[3], None, el(3), el(2));
    for (k, up) in [(2, el(1)), (1, el(0))] {
        let o = fusion(l, out, Some(lv[k]), el(k), up);
        l.release(out);
        out = o;
    }
    let o = fusion(l, out, Some(lv[0]), el(0), 4 * el(0));
    l.release(out);
    o
}

/// The UV embeddings uploaded once per key in a pass.
type Uv = HashMap<(usize, usize, usize, bool), Id>;

fn uv(l: &mut Live<'_>, cache: &mut Uv, key: (usize, usize, usize, bool)) {
    cache.entry(key).or_insert_with(|| l.alloc(key.0 * key.1 * key.2));
}

/// The head on one view's four layers `tokens` (dropped once projected).
fn head(l: &mut Live<'_>, a: &HeadArch, tokens: Vec<Id>, img: (usize, usize), rays: bool, cache: &mut Uv) {
    let (ph, pw) = (img.0 / a.patch_size, img.1 / a.patch_size);
    let (c, f, h2) = (a.dim_in, a.features, a.head_features_2);
    let p = ph * pw;
    let (d3h, d3w) = ((ph - 1) / 2 + 1, (pw - 1) / 2 + 1);
    let hw = [(4 * ph, 4 * pw), (2 * ph, 2 * pw), (ph, pw), (d3h, d3w)];
    let mut lv = Vec::with_capacity(4);
    for (k, t) in tokens.into_iter().enumerate() {
        let oc = a.out_channels[k];
        let t = if a.norm == HeadNorm::Layer {
            let u = l.alloc(p * c);
            l.release(t);
            u
        } else {
            t
        };
        let mut y = l.alloc(p * oc);
        l.release(t);
        if a.pos_embed {
            uv(l, cache, (oc, ph, pw, true));
            let u = l.alloc(p * oc);
            l.release(y);
            y = u;
        }
        let z = match k {
            0 | 1 => {
                let r = if k == 0 { 16 } else { 4 };
                let lin = l.alloc(p * oc * r);
                let z = l.alloc(p * oc * r);
                l.release(lin);
                z
            }
            2 => l.alloc(p * oc),
            _ => {
                let pm = l.alloc(p * oc);
                let z = l.alloc(oc * d3h * d3w);
                l.release(pm);
                z
            }
        };
        l.release(y);
        lv.push(l.alloc(f * hw[k].0 * hw[k].1));
        l.release(z);
    }
    let lv: [Id; 4] = lv.try_into().expect("four levels");
    let (h8, w8) = (8 * ph, 8 * pw);
    let plane = img.0 * img.1;
    let ch = chain(l, f, &lv, &hw);
    let fused = l.alloc(f / 2 * h8 * w8);
    l.release(ch);
    let mut feat = l.alloc(f / 2 * plane);
    l.release(fused);
    if a.pos_embed {
        uv(l, cache, (f / 2, img.0, img.1, false));
        let u = l.alloc(f / 2 * plane);
        l.release(feat);
        feat = u;
    }
    let c0 = l.alloc(h2 * plane);
    let r0 = l.alloc(h2 * plane);
    l.release(c0);
    let logits = l.alloc(a.output_dim * plane);
    l.release(r0);
    match a.kind {
        HeadKind::DualDpt => {
            let mut outs = Vec::new();
            for _ in 0..2 {
                let s = l.alloc(plane);
                outs.push(l.alloc(plane));
                l.release(s);
            }
            for o in outs {
                l.release(o);
            }
        }
        HeadKind::Dpt => {
            l.temp(a.output_dim * plane);
            if a.sky() {
                let c0 = l.alloc(h2 * plane);
                let r = l.alloc(h2 * plane);
                let s = l.alloc(plane);
                l.release(r);
                l.release(c0);
                l.temp(plane);
                l.release(s);
            }
        }
    }
    l.release(feat);
    l.release(logits);
    if a.kind == HeadKind::DualDpt && rays {
        let mut y = chain(l, f, &lv, &hw);
        for j in 0..a.aux_out1_conv_num.unwrap_or(5) {
            let o = if j % 2 == 0 { f / 2 } else { f };
            let u = l.alloc(o * h8 * w8);
            l.release(y);
            y = u;
        }
        let yc = a
            .aux_out1_conv_num
            .unwrap_or(5)
            .checked_sub(1)
            .map_or(f, |j| if j % 2 == 0 { f / 2 } else { f });
        if a.pos_embed {
            uv(l, cache, (f / 2, h8, w8, false));
            let u = l.alloc(yc * h8 * w8);
            l.release(y);
            y = u;
        }
        let px = h8 * w8;
        let c2 = l.alloc(h2 * px);
        l.release(y);
        let pm = l.alloc(h2 * px);
        l.release(c2);
        let nrm = l.alloc(h2 * px);
        l.release(pm);
        let r = l.alloc(h2 * px);
        l.release(nrm);
        let out = l.alloc(a.aux_output_dim.unwrap_or(7) * px);
        l.release(r);
        l.temp(6 * px);
        let s = l.alloc(px);
        l.temp(px);
        l.release(s);
        l.release(out);
    }
    for v in lv {
        l.release(v);
    }
}

/// One branch on the views (the input counted by the caller); `blocks`: each backbone block's
/// bytes when they are streamed.
fn branch(l: &mut Live<'_>, a: &BranchArch, pass: &PassShape, rays: bool, blocks: Option<&[u64]>) {
    let s = pass.views;
    let ps = a.backbone.patch_size;
    let (ph, pw) = (pass.height / ps, pass.width / ps);
    let layers = backbone(l, &a.backbone, (s, ph, pw), pass, blocks);
    let mut cache = Uv::new();
    let p = ph * pw;
    let c = a.backbone.out_dim();
    for _ in 0..s {
        let tokens = layers.iter().map(|_| l.alloc(p * c)).collect();
        head(l, &a.head, tokens, (pass.height, pass.width), rays, &mut cache);
    }
    if let (Some(cd), true) = (&a.cam_dec, !layers.is_empty()) {
        let c = cd.dim_in;
        let l1 = l.alloc(s * c);
        let h = l.alloc(s * c);
        l.release(l1);
        let l2 = l.alloc(s * c);
        let h2 = l.alloc(s * c);
        l.release(h);
        l.release(l2);
        l.temp(s * 9);
        l.release(h2);
    }
    for (_, id) in cache {
        l.release(id);
    }
    for (t, c) in layers {
        l.release(t);
        l.release(c);
    }
}

/// Replay [`super::Da3::forward_with`] on `t` (the input upload included); returns the peak.
/// Without a known reference view, the largest over every choice. `streamed`: each branch's
/// block bytes ([`block_bytes`]) when the blocks are streamed, empty when resident.
pub fn plan_forward(t: &mut Tally, arch: &Da3Arch, pass: &PassShape, streamed: &[Vec<u64>]) -> u64 {
    let alt = match arch {
        Da3Arch::Single(b) => b.backbone.alt_start().is_some(),
        Da3Arch::Nested { anyview, metric } => {
            anyview.backbone.alt_start().is_some() || metric.backbone.alt_start().is_some()
        }
    };
    if pass.ref_view.is_none() && alt && pass.views >= 3 {
        let start = t.clone();
        let mut best = t.clone();
        for b in 0..pass.views {
            let mut c = start.clone();
            replay(
                &mut c,
                arch,
                &PassShape {
                    ref_view: Some(b),
                    ..*pass
                },
                streamed,
            );
            if c.peak() > best.peak() {
                best = c;
            }
        }
        *t = best;
        return t.peak();
    }
    replay(t, arch, pass, streamed);
    t.peak()
}

fn replay(t: &mut Tally, arch: &Da3Arch, pass: &PassShape, streamed: &[Vec<u64>]) {
    let mut l = Live { t, bufs: Vec::new() };
    let x = l.alloc(pass.views * 3 * pass.height * pass.width);
    let blocks = |k: usize| streamed.get(k).map(Vec::as_slice);
    match arch {
        Da3Arch::Single(b) => branch(&mut l, b, pass, pass.rays, blocks(0)),
        Da3Arch::Nested { anyview, metric } => {
            branch(&mut l, anyview, pass, pass.rays, blocks(0));
            branch(&mut l, metric, pass, false, blocks(1));
        }
    }
    l.release(x);
}
