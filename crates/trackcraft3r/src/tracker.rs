//! Loading a model and tracking clips with it.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use tc3r_gpu::cpu::CpuBackend;
use tc3r_gpu::gpu::{GpuBackend, GpuOptions};
use tc3r_gpu::Backend;
use tc3r_model::{read_null_context, TrackModel};
use tc3r_track::resize::{self, ResizeMode};
use tc3r_track::{auto_stride, interleaved_runs, track_video, PreprocessConfig, RunOptions};
use tc3r_weights::{Config, ModelConfig, Weights};

use crate::{Clip, Error};

/// Where the networks run.
pub enum Device {
    /// A wgpu device the tracker creates (adapter chosen by the options or `TRACKCRAFT3R_ADAPTER`).
    Gpu(GpuOptions),
    /// A device owned by the host application.
    Shared(Box<SharedDevice>),
    /// The naive CPU reference (slow; for checking and for machines without Vulkan).
    Cpu,
}

impl Default for Device {
    fn default() -> Self {
        Device::Gpu(GpuOptions::default())
    }
}

/// A wgpu device and queue owned by the host application.
pub struct SharedDevice {
    pub device: wgpu::Device,
    pub queue: wgpu::Queue,
    pub info: wgpu::AdapterInfo,
}

/// Builder of a [`Tracker`].
#[derive(Default)]
pub struct TrackerBuilder {
    base: Option<PathBuf>,
    checkpoint: Option<PathBuf>,
    null_context: Option<PathBuf>,
    config: Option<PathBuf>,
    device: Device,
}

impl TrackerBuilder {
    /// The base DiT (`diffusion_pytorch_model.safetensors`, Wan or diffusers layout).
    pub fn base(mut self, p: impl AsRef<Path>) -> Self {
        self.base = Some(p.as_ref().into());
        self
    }
    /// The TrackCraft3R checkpoint (`model.safetensors` with `pipe.*` keys).
    pub fn checkpoint(mut self, p: impl AsRef<Path>) -> Self {
        self.checkpoint = Some(p.as_ref().into());
        self
    }
    /// The null text context (`null_context` tensor), made once by `trackcraft3r null-context`.
    pub fn null_context(mut self, p: impl AsRef<Path>) -> Self {
        self.null_context = Some(p.as_ref().into());
        self
    }
    /// An optional `config.json`; without one, sizes are inferred from the tensors.
    pub fn config(mut self, p: impl AsRef<Path>) -> Self {
        self.config = Some(p.as_ref().into());
        self
    }
    /// Where to run (default: a GPU through wgpu).
    pub fn device(mut self, d: Device) -> Self {
        self.device = d;
        self
    }

    /// Open, validate and upload the weights (LoRA merged on the device).
    pub fn build(self) -> Result<Tracker, Error> {
        let missing = |what: &str, flag: &str| Error::Input(format!("no {what} given ({flag})"));
        let base = self.base.ok_or_else(|| missing("base DiT", "base"))?;
        let ckpt = self
            .checkpoint
            .ok_or_else(|| missing("TrackCraft3R checkpoint", "checkpoint"))?;
        let nc = self
            .null_context
            .ok_or_else(|| missing("null context", "null_context"))?;
        let start = Instant::now();
        let cfg = self.config.as_deref().map(Config::from_file).transpose()?;
        let weights = Weights::open(&base, &ckpt, cfg.as_ref())?;
        let null_context = read_null_context(&nc)?;
        let engine = match self.device {
            Device::Cpu => {
                let be = CpuBackend::new();
                let m = TrackModel::from_weights(&be, &weights, &null_context)?;
                Engine::Cpu(be, Box::new(m))
            }
            Device::Gpu(o) => {
                let be = GpuBackend::new(o)?;
                let m = TrackModel::from_weights(&be, &weights, &null_context)?;
                Engine::Gpu(Box::new(be), Box::new(m))
            }
            Device::Shared(s) => {
                let SharedDevice { device, queue, info } = *s;
                let be = GpuBackend::from_device(device, queue, info)?;
                let m = TrackModel::from_weights(&be, &weights, &null_context)?;
                Engine::Gpu(Box::new(be), Box::new(m))
            }
        };
        Ok(Tracker {
            engine: Mutex::new(engine),
            config: weights.config().clone(),
            load_time: start.elapsed(),
        })
    }
}

enum Engine {
    Gpu(Box<GpuBackend>, Box<TrackModel<GpuBackend>>),
    Cpu(CpuBackend, Box<TrackModel<CpuBackend>>),
}

/// Observes a long run: called with (clips done, clip count).
pub type ProgressFn = Arc<dyn Fn(usize, usize) + Send + Sync>;

/// How to track a clip. The defaults follow the official inference.
#[derive(Clone, Default)]
pub struct TrackOptions {
    /// Model resolution (multiples of 16); default from the config (480 x 832 without one).
    pub height: Option<usize>,
    pub width: Option<usize>,
    /// How to fit the clip to the model resolution; default from the config (stretch).
    pub resize: Option<ResizeMode>,
    /// Interleave stride for long videos (SPEC section 9); `None`: derived from `clip_frames`.
    pub interleave_stride: Option<usize>,
    /// Longest clip the model sees, frame 0 included (12 in training); 0 means 12.
    pub clip_frames: usize,
    /// Explicit clip frame lists (each starting with 0); overrides the stride.
    pub runs: Option<Vec<Vec<usize>>>,
    /// Frames per VAE pass (0: as many as the device's buffer limit allows).
    pub frame_batch: usize,
    /// Called after each clip.
    pub progress: Option<ProgressFn>,
    /// Set to stop between clips with [`Error::Cancelled`].
    pub cancel: Option<Arc<AtomicBool>>,
}

/// Tracks of every frame-0 pixel (at model resolution).
#[derive(Clone, Debug)]
pub struct Tracks {
    /// (T, H, W, 3) position of each frame-0 pixel in every frame, frame-0 camera coordinates.
    pub track_map: Vec<f32>,
    /// (T, H, W) visibility probability.
    pub visibility: Vec<f32>,
    /// (T, H, W, 3) the input depth back-projected into frame-0 camera coordinates.
    pub recon_map: Vec<f32>,
    /// (T, H, W, 3) the frames the model saw.
    pub rgb: Vec<u8>,
    pub frames: usize,
    pub height: usize,
    pub width: usize,
    /// fx, fy, cx, cy at model resolution.
    pub intrinsics: [f64; 4],
    /// World-to-camera per frame.
    pub w2c: Vec<[[f64; 4]; 4]>,
    /// The clip frame lists that were run.
    pub runs: Vec<Vec<usize>>,
    /// Wall time of the run.
    pub elapsed: Duration,
    /// Peak bytes of tensor memory on the device during the run.
    pub peak_memory: u64,
}

impl Tracks {
    /// Track of the frame-0 pixel (u, v): T positions.
    pub fn query(&self, u: usize, v: usize) -> Option<Vec<[f32; 3]>> {
        if u >= self.width || v >= self.height {
            return None;
        }
        let hw = self.height * self.width;
        Some(
            (0..self.frames)
                .map(|t| {
                    let i = (t * hw + v * self.width + u) * 3;
                    [self.track_map[i], self.track_map[i + 1], self.track_map[i + 2]]
                })
                .collect(),
        )
    }

    /// Project a frame-0-camera point into frame `t`'s image: (u, v, depth).
    pub fn project(&self, p: [f32; 3], t: usize) -> Option<[f64; 3]> {
        let m = tc3r_track::preprocess::mat4(&self.w2c[t]) * tc3r_track::preprocess::mat4(&self.w2c[0]).inverse();
        let q = m * glam_vec(p);
        let [fx, fy, cx, cy] = self.intrinsics;
        (q.z > 1e-9).then(|| [fx * q.x / q.z + cx, fy * q.y / q.z + cy, q.z])
    }
}

fn glam_vec(p: [f32; 3]) -> tc3r_track::preprocess::DVec4 {
    tc3r_track::preprocess::DVec4::new(p[0] as f64, p[1] as f64, p[2] as f64, 1.0)
}

/// A loaded model. `Send + Sync`; concurrent [`Tracker::track`] calls are serialized.
pub struct Tracker {
    engine: Mutex<Engine>,
    config: ModelConfig,
    load_time: Duration,
}

impl Tracker {
    pub fn builder() -> TrackerBuilder {
        TrackerBuilder::default()
    }

    /// The resolved model configuration.
    pub fn config(&self) -> &ModelConfig {
        &self.config
    }

    /// Time taken to load and merge the weights.
    pub fn load_time(&self) -> Duration {
        self.load_time
    }

    /// Backend name and current / peak tensor memory in bytes.
    pub fn device_info(&self) -> (String, u64, u64) {
        let e = self.engine.lock().unwrap_or_else(|p| p.into_inner());
        match &*e {
            Engine::Gpu(b, _) => (b.name(), b.memory().0, b.memory().1),
            Engine::Cpu(b, _) => (b.name(), b.memory().0, b.memory().1),
        }
    }

    /// Track every frame-0 pixel of `clip` through all its frames.
    pub fn track(&self, clip: &Clip, opts: &TrackOptions) -> Result<Tracks, Error> {
        let start = Instant::now();
        let h = opts.height.unwrap_or(self.config.height);
        let w = opts.width.unwrap_or(self.config.width);
        if h == 0 || w == 0 || !h.is_multiple_of(16) || !w.is_multiple_of(16) {
            return Err(Error::Input(format!(
                "model resolution {h}x{w}: height and width must be positive multiples of 16"
            )));
        }
        let mode = opts.resize.unwrap_or(match self.config.resize_mode {
            tc3r_weights::ResizeMode::Pad => ResizeMode::Pad,
            _ => ResizeMode::Stretch,
        });
        let model_clip = to_model_resolution(clip, h, w, mode);
        let runs = match &opts.runs {
            Some(r) => r.clone(),
            None => {
                let clip_frames = if opts.clip_frames == 0 { 12 } else { opts.clip_frames };
                let s = opts
                    .interleave_stride
                    .unwrap_or_else(|| auto_stride(clip.frames, clip_frames));
                interleaved_runs(clip.frames, s)
            }
        };
        let ropts = RunOptions {
            preprocess: PreprocessConfig {
                max_depth: self.config.diag_max_depth,
                percentile_lo: self.config.percentile_lo,
                percentile_hi: self.config.percentile_hi,
            },
            frame_batch: opts.frame_batch,
            capture_stages: false,
        };
        let mut cancelled = false;
        let mut progress = |done: usize, total: usize| {
            if let Some(p) = &opts.progress {
                p(done, total);
            }
            if opts.cancel.as_ref().is_some_and(|c| c.load(Ordering::Relaxed)) {
                cancelled = true;
            }
        };
        let engine = self
            .engine
            .lock()
            .map_err(|_| Error::Input("a previous track call panicked; rebuild the tracker".into()))?;
        let (out, peak) = match &*engine {
            Engine::Gpu(be, m) => (
                track_video(&**be, m, &model_clip, &runs, &ropts, Some(&mut progress))?,
                be.memory().1,
            ),
            Engine::Cpu(be, m) => (
                track_video(be, m, &model_clip, &runs, &ropts, Some(&mut progress))?,
                be.memory().1,
            ),
        };
        if cancelled {
            return Err(Error::Cancelled);
        }
        Ok(Tracks {
            track_map: out.track_map,
            visibility: out.visibility,
            recon_map: out.recon_map,
            rgb: model_clip.rgb,
            frames: out.frames,
            height: h,
            width: w,
            intrinsics: model_clip.intrinsics,
            w2c: model_clip.w2c,
            runs,
            elapsed: start.elapsed(),
            peak_memory: peak,
        })
    }
}

/// Resize a validated clip to the model resolution (no-op when it already matches).
fn to_model_resolution(c: &Clip, h: usize, w: usize, mode: ResizeMode) -> tc3r_track::Clip {
    let (rgb, depth, k) = if (c.height, c.width) == (h, w) {
        (c.rgb.clone(), c.depth.clone(), c.intrinsics)
    } else {
        let p = resize::plan(c.height, c.width, h, w, mode);
        (
            resize::resize_rgb(&c.rgb, c.frames, &p),
            resize::resize_depth(&c.depth, c.frames, &p),
            resize::resize_intrinsics(c.intrinsics, &p),
        )
    };
    tc3r_track::Clip {
        rgb,
        depth,
        intrinsics: k,
        w2c: c.w2c.clone(),
        frames: c.frames,
        height: h,
        width: w,
    }
}
