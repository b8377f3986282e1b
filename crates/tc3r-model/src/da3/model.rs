//! The DA3 networks on the backend: [`Da3`] (one branch, or the nested pair), built from a
//! weight source and its configuration, and its forward pass.

use std::path::Path;

use tc3r_gpu::{Act, Backend, Unary};
use tc3r_weights::{TensorFile, TensorSource};

use super::backbone::Backbone;
use super::config::{self, Da3Arch, Da3Config};
use super::error::{Da3Error, Result};
use super::head::{Head, UvCache};
use super::host::{self, Camera};
use super::io::Stages;
use super::io::{Da3Input, Da3Options, Da3Output};
use super::params::{stack_rows, FileSource, Linear};
use super::tensors;
use super::trace::Tracer;
use crate::source::{VarBuilder, WeightSource};
use crate::WeightsMode;

/// CameraDec: `relu(L2(relu(L1(cam))))`, then `fc_t`, `fc_qvec`, `fc_fov` stacked as one
/// linear to the 9 pose values (ReLU on the two fields of view on the host).
struct CameraDec<B: Backend> {
    l1: Linear<B>,
    l2: Linear<B>,
    out: Linear<B>,
}

impl<B: Backend> CameraDec<B> {
    fn load(be: &B, vb: &VarBuilder<'_>, c: usize) -> Result<Self> {
        let mut w = Vec::new();
        let mut b = Vec::new();
        for (name, n) in [("fc_t", 3), ("fc_qvec", 4), ("fc_fov.0", 2)] {
            w.push(vb.get(&format!("{name}.weight"), &[n, c])?);
            b.push(vb.get(&format!("{name}.bias"), &[n])?);
        }
        let b: Vec<f32> = b
            .iter()
            .map(|t| t.to_f32_vec().map_err(Into::into))
            .collect::<crate::Result<Vec<_>>>()?
            .concat();
        Ok(CameraDec {
            l1: Linear::load(be, vb, "backbone.0", c, c)?,
            l2: Linear::load(be, vb, "backbone.2", c, c)?,
            out: Linear::from_host(
                be,
                &stack_rows(&w),
                Some(&tc3r_weights::RawTensor::from_f32("cam_dec.bias", vec![9], &b)),
            )?,
        })
    }

    /// Pose encodings `[S, 9]` of the camera tokens `cam` [S, C].
    fn run(&self, be: &B, cam: &B::Tensor) -> Result<Vec<[f32; 9]>> {
        let mut h = be.unary(&self.l1.run(be, cam, Act::None)?, Unary::Relu)?;
        h = be.unary(&self.l2.run(be, &h, Act::None)?, Unary::Relu)?;
        let p = be.download(&self.out.run(be, &h, Act::None)?)?;
        Ok(p.chunks_exact(9)
            .map(|c| {
                let mut v: [f32; 9] = c.try_into().expect("rows of 9");
                v[7] = v[7].max(0.0);
                v[8] = v[8].max(0.0);
                v
            })
            .collect())
    }
}

/// One `DepthAnything3Net` on the backend.
struct Branch<B: Backend> {
    backbone: Backbone<B>,
    head: Head<B>,
    cam_dec: Option<CameraDec<B>>,
}

/// A branch's outputs (before any nested combination; the mono sky fill applied).
struct BranchOut {
    depth: Vec<f32>,
    conf: Option<Vec<f32>>,
    sky: Option<Vec<f32>>,
    cameras: Option<Vec<Camera>>,
    rays: Option<(Vec<f32>, Vec<f32>)>,
    ref_view: Option<usize>,
    sky_depth: Option<f32>,
}

impl<B: Backend> Branch<B> {
    fn load(be: &B, vb: &VarBuilder<'_>, arch: &config::BranchArch, mode: WeightsMode) -> Result<Self> {
        Ok(Branch {
            backbone: Backbone::load(be, &vb.pp("backbone.pretrained"), &arch.backbone, mode)?,
            head: Head::load(be, &vb.pp("head"), &arch.head)?,
            cam_dec: match &arch.cam_dec {
                Some(c) => Some(CameraDec::load(be, &vb.pp("cam_dec"), c.dim_in)?),
                None => None,
            },
        })
    }

    fn forward(
        &self,
        be: &B,
        x: &B::Tensor,
        input: &Da3Input,
        opts: &Da3Options,
        tr: &mut Tracer,
    ) -> Result<BranchOut> {
        let (s, h, w) = (input.views(), input.height(), input.width());
        let bb = self.backbone.forward(be, x, opts.ref_view_strategy, tr)?;
        let plane = h * w;
        let mut depth = Vec::with_capacity(s * plane);
        let mut conf: Option<Vec<f32>> = None;
        let mut sky: Option<Vec<f32>> = None;
        let mut rays: Option<(Vec<f32>, Vec<f32>)> = None;
        let mut uv = UvCache::new();
        for v in 0..s {
            let tokens = bb
                .layers
                .iter()
                .map(|l| be.slice(&l.tokens, 0, v, v + 1))
                .collect::<tc3r_gpu::Result<Vec<_>>>()?;
            let o = self.head.forward(be, tokens, [h, w], opts.rays, &mut uv, tr)?;
            depth.extend_from_slice(&o.depth);
            if let Some(c) = o.conf {
                conf.get_or_insert_with(Vec::new).extend_from_slice(&c);
            }
            if let Some(c) = o.sky {
                sky.get_or_insert_with(Vec::new).extend_from_slice(&c);
            }
            if let Some((r, c)) = o.rays {
                let acc = rays.get_or_insert_with(Default::default);
                acc.0.extend_from_slice(&r);
                acc.1.extend_from_slice(&c);
            }
        }
        let cameras = match (&self.cam_dec, bb.layers.last()) {
            (Some(cd), Some(last)) => {
                let poses = cd.run(be, &last.cam)?;
                tr.host("cam.pose_enc", &[s, 9], &poses.concat());
                Some(poses.iter().map(|p| host::camera_from_pose(p, h, w)).collect())
            }
            _ => None,
        };
        let sky_depth = match &sky {
            Some(sk) => host::fill_mono_sky(&mut depth, sk),
            None => None,
        };
        Ok(BranchOut {
            depth,
            conf,
            sky,
            cameras,
            rays,
            ref_view: bb.ref_view,
            sky_depth,
        })
    }
}

/// A DA3 network on the backend, built from a weight source and its configuration.
pub struct Da3<B: Backend> {
    config: Da3Config,
    /// The single network, or the nested model's any-view branch.
    main: Branch<B>,
    /// The nested model's metric branch.
    metric: Option<Branch<B>>,
}

impl<B: Backend> Da3<B> {
    /// Open a model folder (`config.json` + `model.safetensors` as the Hub has them): the
    /// config resolved, the file's tensors checked against it (every problem listed), the
    /// weights uploaded.
    pub fn open(be: &B, dir: &Path) -> Result<Self> {
        let (cfg_path, weights) = config::model_files(dir);
        let cfg = Da3Config::from_file(&cfg_path)?;
        let file = TensorFile::open(&weights)?;
        Self::from_tensor_source(be, &cfg, &file)
    }

    /// [`Da3::load`] from a tensor file (or any [`TensorSource`]), its index checked first.
    pub fn from_tensor_source(be: &B, cfg: &Da3Config, file: &dyn TensorSource) -> Result<Self> {
        Self::from_tensor_source_with(be, cfg, file, WeightsMode::Resident)
    }

    /// [`Da3::from_tensor_source`] with the backbone blocks kept as `mode` says: on the device,
    /// or (streamed) in host memory, each uploaded when it runs and dropped after
    /// ([`super::plan`] counts both).
    pub fn from_tensor_source_with(
        be: &B,
        cfg: &Da3Config,
        file: &dyn TensorSource,
        mode: WeightsMode,
    ) -> Result<Self> {
        tensors::check_index(&cfg.arch, file.index(), &file.path().display().to_string())?;
        Self::load_with(be, cfg, &FileSource(file), mode)
    }

    /// Build from a weight source with the file's keys (`model.*`). Every tensor read is
    /// shape-checked ([`crate::ModelError::WeightShape`] / missing-tensor errors name the key);
    /// [`Da3::from_tensor_source`] checks the whole file first.
    pub fn load(be: &B, cfg: &Da3Config, src: &dyn WeightSource) -> Result<Self> {
        Self::load_with(be, cfg, src, WeightsMode::Resident)
    }

    /// [`Da3::load`] with the backbone blocks kept as `mode` says.
    pub fn load_with(be: &B, cfg: &Da3Config, src: &dyn WeightSource, mode: WeightsMode) -> Result<Self> {
        let root = VarBuilder::new(src);
        let (main, metric) = match &cfg.arch {
            Da3Arch::Single(b) => (Branch::load(be, &root.pp("model"), b, mode)?, None),
            Da3Arch::Nested { anyview, metric } => (
                Branch::load(be, &root.pp("model.da3"), anyview, mode)?,
                Some(Branch::load(be, &root.pp("model.da3_metric"), metric, mode)?),
            ),
        };
        Ok(Da3 {
            config: cfg.clone(),
            main,
            metric,
        })
    }

    pub fn config(&self) -> &Da3Config {
        &self.config
    }

    /// Depth, confidence and cameras of the views, with the default options.
    pub fn forward(&self, be: &B, input: &Da3Input) -> Result<Da3Output> {
        self.forward_with(be, input, &Da3Options::default())
    }

    /// [`Da3::forward`] with options (reference-view strategy, rays, traced stages).
    pub fn forward_with(&self, be: &B, input: &Da3Input, opts: &Da3Options) -> Result<Da3Output> {
        let (s, h, w) = (input.views(), input.height(), input.width());
        let ps = 14;
        if h % ps != 0 || w % ps != 0 {
            return Err(Da3Error::Input(format!(
                "{h} x {w} is not a multiple of the {ps}-pixel patch (the input processor makes it one)"
            )));
        }
        let x = be.upload(&[s, 3, h, w], input.pixels())?;
        let mut tr = Tracer::new(opts.trace);
        let mut out = Da3Output {
            views: s,
            height: h,
            width: w,
            depth: Vec::new(),
            depth_conf: None,
            sky: None,
            cameras: None,
            rays: None,
            ref_view: None,
            sky_depth: None,
            nested: None,
            stages: Stages::new(),
        };
        match &self.metric {
            None => {
                let o = self.main.forward(be, &x, input, opts, &mut tr)?;
                out.depth = o.depth;
                out.depth_conf = o.conf;
                out.sky = o.sky;
                out.cameras = o.cameras;
                out.rays = o.rays;
                out.ref_view = o.ref_view;
                out.sky_depth = o.sky_depth;
            }
            Some(metric) => {
                tr.set_prefix("anyview.");
                let a = self.main.forward(be, &x, input, opts, &mut tr)?;
                tr.set_prefix("metric.");
                let m = metric.forward(be, &x, input, &Da3Options { rays: false, ..*opts }, &mut tr)?;
                tr.set_prefix("");
                let (mut depth, mut conf, mut cameras) = match (a.conf, a.cameras) {
                    (Some(c), Some(k)) => (a.depth, c, k),
                    _ => unreachable!("the any-view branch gives confidence and cameras"),
                };
                let msky = m
                    .sky
                    .as_ref()
                    .ok_or_else(|| Da3Error::Input("the metric branch of a nested model needs its sky head".into()))?;
                let al = host::nested_align(&mut depth, &mut conf, &mut cameras, &m.depth, msky, h * w).ok_or_else(
                    || Da3Error::Input("10 or fewer non-sky pixels: the nested model cannot align its depth".into()),
                )?;
                out.depth = depth;
                out.depth_conf = Some(conf);
                out.cameras = Some(cameras);
                out.rays = a.rays;
                out.ref_view = a.ref_view;
                out.sky_depth = m.sky_depth;
                out.nested = Some(al);
            }
        }
        out.stages = tr.stages;
        Ok(out)
    }
}
