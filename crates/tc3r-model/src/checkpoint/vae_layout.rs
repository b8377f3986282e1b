//! The expected tensors of a Wan VAE (`WanVAE_` of the official code), from its hyper-parameters.

use std::collections::BTreeMap;

use super::config::VaeConfig;

/// How the runtime uses a VAE tensor.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub enum VaeTensorKind {
    /// Causal 3-D conv kernel `[O, C, kt, kh, kw]`: only the last temporal slice is used
    /// for one frame ([`tc3r_weights::RawTensor::causal_last_slice`]).
    CausalConv3d,
    /// Plain 2-D kernel `[O, C, kh, kw]` (`resample.1`, attention `to_qkv` / `proj`).
    Conv2d,
    /// Bias vector.
    Bias,
    /// RMS-norm gamma (`[C, 1, 1, 1]` or `[C, 1, 1]`; C values).
    Gamma,
    /// Present in the checkpoint but without effect on a single frame (`time_conv`).
    Unused,
}

/// One expected tensor: shape and kind; `optional` ones may be absent.
#[derive(Debug, Clone, PartialEq)]
pub struct VaeExpected {
    pub shape: Vec<usize>,
    pub kind: VaeTensorKind,
    pub optional: bool,
}

struct B(BTreeMap<String, VaeExpected>);

impl B {
    fn put(&mut self, k: String, shape: Vec<usize>, kind: VaeTensorKind) {
        self.0.insert(
            k,
            VaeExpected {
                shape,
                kind,
                optional: kind == VaeTensorKind::Unused,
            },
        );
    }
    fn causal(&mut self, p: &str, o: usize, c: usize, k: usize) {
        self.put(format!("{p}.weight"), vec![o, c, k, k, k], VaeTensorKind::CausalConv3d);
        self.put(format!("{p}.bias"), vec![o], VaeTensorKind::Bias);
    }
    fn conv2d(&mut self, p: &str, o: usize, c: usize, k: usize) {
        self.put(format!("{p}.weight"), vec![o, c, k, k], VaeTensorKind::Conv2d);
        self.put(format!("{p}.bias"), vec![o], VaeTensorKind::Bias);
    }
    fn time_conv(&mut self, p: &str, o: usize, c: usize) {
        self.put(format!("{p}.weight"), vec![o, c, 3, 1, 1], VaeTensorKind::Unused);
        self.put(format!("{p}.bias"), vec![o], VaeTensorKind::Unused);
    }
    fn gamma(&mut self, p: &str, c: usize, images: bool) {
        let shape = if images { vec![c, 1, 1] } else { vec![c, 1, 1, 1] };
        self.put(format!("{p}.gamma"), shape, VaeTensorKind::Gamma);
    }
    fn res(&mut self, p: &str, a: usize, b: usize) {
        self.gamma(&format!("{p}.residual.0"), a, false);
        self.causal(&format!("{p}.residual.2"), b, a, 3);
        self.gamma(&format!("{p}.residual.3"), b, false);
        self.causal(&format!("{p}.residual.6"), b, b, 3);
        if a != b {
            self.causal(&format!("{p}.shortcut"), b, a, 1);
        }
    }
    fn attn(&mut self, p: &str, c: usize) {
        self.gamma(&format!("{p}.norm"), c, true);
        self.conv2d(&format!("{p}.to_qkv"), c.saturating_mul(3), c, 1);
        self.conv2d(&format!("{p}.proj"), c, c, 1);
    }
    fn middle(&mut self, p: &str, c: usize) {
        self.res(&format!("{p}.0"), c, c);
        self.attn(&format!("{p}.1"), c);
        self.res(&format!("{p}.2"), c, c);
    }
}

/// Expected tensors of one VAE, keyed without the `<prefix>model.` prefix
/// (e.g. `encoder.conv1.weight`). Follows `Encoder3d` / `Decoder3d` of the official code
/// (no attention inside the down/up stacks: `attn_scales = []`). The map has about
/// `10 * dim_mult.len() * num_res_blocks` entries (the caller bounds both); products
/// saturate, so absurd sizes give shapes no file matches.
pub fn vae_expected(cfg: &VaeConfig) -> BTreeMap<String, VaeExpected> {
    let mut b = B(BTreeMap::new());
    let c = cfg.dim;
    let z = cfg.z_dim;
    let nm = cfg.dim_mult.len();
    // encoder
    let mut dims = vec![c];
    dims.extend(cfg.dim_mult.iter().map(|m| c.saturating_mul(*m)));
    b.causal("encoder.conv1", dims[0], 3, 3);
    let mut idx = 0;
    let mut out_dim = dims[0];
    for i in 0..nm {
        let mut in_dim = dims[i];
        out_dim = dims[i + 1];
        for _ in 0..cfg.num_res_blocks {
            b.res(&format!("encoder.downsamples.{idx}"), in_dim, out_dim);
            idx += 1;
            in_dim = out_dim;
        }
        if i != nm - 1 {
            let p = format!("encoder.downsamples.{idx}");
            b.conv2d(&format!("{p}.resample.1"), out_dim, out_dim, 3);
            if cfg.temperal_downsample.get(i).copied().unwrap_or(false) {
                b.time_conv(&format!("{p}.time_conv"), out_dim, out_dim);
            }
            idx += 1;
        }
    }
    b.middle("encoder.middle", out_dim);
    b.gamma("encoder.head.0", out_dim, false);
    b.causal("encoder.head.2", z.saturating_mul(2), out_dim, 3);
    b.causal("conv1", z.saturating_mul(2), z.saturating_mul(2), 1);
    // decoder
    b.causal("conv2", z, z, 1);
    let last = *cfg.dim_mult.last().unwrap_or(&1);
    let mut ddims = vec![c.saturating_mul(last)];
    ddims.extend(cfg.dim_mult.iter().rev().map(|m| c.saturating_mul(*m)));
    b.causal("decoder.conv1", ddims[0], z, 3);
    b.middle("decoder.middle", ddims[0]);
    let temperal_upsample: Vec<bool> = cfg.temperal_downsample.iter().rev().copied().collect();
    let mut idx = 0;
    let mut out_dim = ddims[0];
    for i in 0..nm {
        let mut in_dim = ddims[i];
        out_dim = ddims[i + 1];
        if i == 1 || i == 2 || i == 3 {
            in_dim /= 2;
        }
        for _ in 0..cfg.num_res_blocks + 1 {
            b.res(&format!("decoder.upsamples.{idx}"), in_dim, out_dim);
            idx += 1;
            in_dim = out_dim;
        }
        if i != nm - 1 {
            let p = format!("decoder.upsamples.{idx}");
            b.conv2d(&format!("{p}.resample.1"), out_dim / 2, out_dim, 3);
            if temperal_upsample.get(i).copied().unwrap_or(false) {
                b.time_conv(&format!("{p}.time_conv"), out_dim.saturating_mul(2), out_dim);
            }
            idx += 1;
        }
    }
    b.gamma("decoder.head.0", out_dim, false);
    b.causal("decoder.head.2", 3, out_dim, 3);
    b.0
}
