//! Loading a model and tracking clips with it.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use tc3r_gpu::cpu::CpuBackend;
use tc3r_gpu::gpu::{GpuBackend, GpuOptions};
use tc3r_gpu::Backend;
use tc3r_hub::ModelRef;
use tc3r_model::checkpoint::{Config, ModelConfig, Weights};
use tc3r_model::{merge_cache_for, Activations, CacheOutcome, LoadOptions, TrackModel, WeightsMode};
use tc3r_track::resize::{self, ResizeMode};
use tc3r_track::{auto_stride, interleaved_runs, track_video, RunOptions, Settings, TrackError};
use tc3r_weights::{RawTensor, TensorFile, TensorSource};

use crate::models::{ModelFiles, Resolver};
use crate::{Clip, Error};

/// Where the networks run.
pub enum Device {
    /// A wgpu device the tracker creates (adapter chosen by the options or the
    /// `TRACKCRAFT3R_ADAPTER` environment variable).
    Gpu(GpuOptions),
    /// A device owned by the host application (see [`Device::shared`]).
    Shared(Box<SharedDevice>),
    /// The naive CPU reference (slow; for checking and for machines without Vulkan).
    Cpu,
}

impl Default for Device {
    fn default() -> Self {
        Device::Gpu(GpuOptions::default())
    }
}

impl Device {
    /// Run on the host application's device. It must have been requested with at least
    /// [`Tracker::required_limits`]; building the tracker fails with [`Error::Backend`]
    /// naming each missing limit otherwise. The handles are cloned by wgpu, so the host keeps
    /// using its own copies; work of the tracker and of the host interleaves on the queue.
    pub fn shared(device: wgpu::Device, queue: wgpu::Queue, info: wgpu::AdapterInfo) -> Device {
        Device::Shared(Box::new(SharedDevice { device, queue, info }))
    }
}

/// A wgpu device and queue owned by the host application.
pub struct SharedDevice {
    /// The device (request it with [`Tracker::required_limits`]).
    pub device: wgpu::Device,
    /// Its queue; the tracker submits its work here.
    pub queue: wgpu::Queue,
    /// The adapter's description (`adapter.get_info()`), used in messages and device info.
    pub info: wgpu::AdapterInfo,
}

/// Where a weight file comes from.
enum Source {
    Path(PathBuf),
    Bytes(Vec<u8>, String),
    Tensors(Box<dyn TensorSource + Send + Sync>),
}

impl Source {
    /// A path that names a folder or a Hub reference, as the local file it means.
    fn resolved(self, resolver: &mut Resolver, default_file: &str) -> Result<Source, Error> {
        match self {
            Source::Path(p) if p.is_file() => Ok(Source::Path(p)),
            // A missing local file stays a path: opening it reports the file.
            Source::Path(p) if p.is_dir() || !p.exists() && looks_like_hub_ref(&p) => {
                Ok(Source::Path(resolver.resolve(&p.to_string_lossy(), default_file)?))
            }
            other => Ok(other),
        }
    }

    fn open(self) -> Result<Box<dyn TensorSource + Send + Sync>, Error> {
        Ok(match self {
            Source::Path(p) => Box::new(TensorFile::open(p)?),
            Source::Bytes(b, label) => Box::new(TensorFile::from_bytes(b, label)?),
            Source::Tensors(t) => t,
        })
    }
}

/// Whether a path that does not exist is a Hub reference (`org/name[@revision][:file]`).
fn looks_like_hub_ref(p: &Path) -> bool {
    matches!(ModelRef::parse(&p.to_string_lossy()), Ok(ModelRef::Hub(_)))
}

enum ConfigSource {
    Path(PathBuf),
    Json(String),
    Value(Box<Config>),
}

/// Builder of a [`Tracker`]: three weight sources (each a path or in-memory bytes), an
/// optional config, and the device.
#[derive(Default)]
pub struct TrackerBuilder {
    base: Option<Source>,
    checkpoint: Option<Source>,
    null_context: Option<Source>,
    config: Option<ConfigSource>,
    settings: Option<Settings>,
    weights: Option<WeightsMode>,
    activations: Option<Activations>,
    memory_budget: Option<u64>,
    device: Device,
    load_progress: Option<ProgressFn>,
    /// The T5 file a missing null context is computed from (and cached).
    t5: Option<String>,
    /// Where unset weight sources come from ([`TrackerBuilder::model_dir`],
    /// [`TrackerBuilder::official`]).
    defaults: Option<ModelFiles>,
    offline: bool,
    download_progress: Option<Box<dyn tc3r_hub::Progress + Send>>,
    /// `None`: the default cache folder; `Some(None)`: no merged-weights cache.
    merge_cache: Option<Option<PathBuf>>,
}

impl TrackerBuilder {
    /// The base DiT file (`diffusion_pytorch_model.safetensors`, Wan or diffusers layout).
    /// Memory-mapped; only the tensors the model uses are read. Like every weight argument it
    /// may also be a folder holding the file under its released name, or a Hub reference
    /// `org/name[@revision][:file]` found in the Hugging Face cache or downloaded into it
    /// ([`crate::models`]).
    pub fn base(mut self, p: impl AsRef<Path>) -> Self {
        self.base = Some(Source::Path(p.as_ref().into()));
        self
    }
    /// The base DiT as the bytes of a safetensors file.
    pub fn base_bytes(mut self, bytes: impl Into<Vec<u8>>) -> Self {
        self.base = Some(Source::Bytes(bytes.into(), "<base bytes>".into()));
        self
    }
    /// The base DiT from any tensor source (e.g. a [`tc3r_weights::MemorySource`] of
    /// converted tensors, or a torch `.pth` through [`tc3r_weights::PthFile`]).
    pub fn base_source(mut self, s: impl TensorSource + Send + Sync + 'static) -> Self {
        self.base = Some(Source::Tensors(Box::new(s)));
        self
    }
    /// The TrackCraft3R checkpoint (`model.safetensors` with `pipe.*` keys).
    pub fn checkpoint(mut self, p: impl AsRef<Path>) -> Self {
        self.checkpoint = Some(Source::Path(p.as_ref().into()));
        self
    }
    /// The TrackCraft3R checkpoint as the bytes of a safetensors file.
    pub fn checkpoint_bytes(mut self, bytes: impl Into<Vec<u8>>) -> Self {
        self.checkpoint = Some(Source::Bytes(bytes.into(), "<checkpoint bytes>".into()));
        self
    }
    /// The TrackCraft3R checkpoint from any tensor source.
    pub fn checkpoint_source(mut self, s: impl TensorSource + Send + Sync + 'static) -> Self {
        self.checkpoint = Some(Source::Tensors(Box::new(s)));
        self
    }
    /// The null text context file (a `null_context` tensor of shape (text_len, text_dim)),
    /// made once by `trackcraft3r null-context`.
    pub fn null_context(mut self, p: impl AsRef<Path>) -> Self {
        self.null_context = Some(Source::Path(p.as_ref().into()));
        self
    }
    /// The null text context as the bytes of a safetensors file.
    pub fn null_context_bytes(mut self, bytes: impl Into<Vec<u8>>) -> Self {
        self.null_context = Some(Source::Bytes(bytes.into(), "<null context bytes>".into()));
        self
    }
    /// An optional `config.json`; without one, sizes are inferred from the tensors and the
    /// official inference constants are used. The file gives both the model part
    /// ([`Config`]) and the tracking settings ([`Settings`]).
    pub fn config(mut self, p: impl AsRef<Path>) -> Self {
        self.config = Some(ConfigSource::Path(p.as_ref().into()));
        self
    }
    /// The text of a `config.json`.
    pub fn config_json(mut self, json: impl Into<String>) -> Self {
        self.config = Some(ConfigSource::Json(json.into()));
        self
    }
    /// A parsed model config (network sizes, LoRA, timestep); the tracking settings stay
    /// the official ones unless [`TrackerBuilder::settings`] gives others.
    pub fn config_value(mut self, c: Config) -> Self {
        self.config = Some(ConfigSource::Value(Box::new(c)));
        self
    }
    /// Tracking settings (model resolution, resize mode, preprocessing, long-video runs),
    /// replacing those of the config file.
    pub fn settings(mut self, s: Settings) -> Self {
        self.settings = Some(s);
        self
    }
    /// Keep the DiT blocks on the device ([`WeightsMode::Resident`], fastest) or stream them
    /// from host memory block by block ([`WeightsMode::Streamed`]: at most two blocks on the
    /// device). Default: chosen by [`TrackerBuilder::memory_budget`] (resident without one).
    pub fn weights(mut self, mode: WeightsMode) -> Self {
        self.weights = Some(mode);
        self
    }
    /// How the DiT stores its transient activations: [`Activations::F32`] (exact) or
    /// [`Activations::F16`] (every block activation but the residual stream as f16, computed in f32:
    /// about 40% less DiT activation memory, tracks within 3e-4, on any device). Default: chosen by
    /// [`TrackerBuilder::memory_budget`] (f32 without one).
    pub fn activations(mut self, a: Activations) -> Self {
        self.activations = Some(a);
        self
    }
    /// The peak device memory (bytes, weights included) a clip of the default length (12
    /// frames) at the settings' resolution must fit: without [`TrackerBuilder::weights`] and
    /// [`TrackerBuilder::activations`] the tracker takes the first of resident/f32,
    /// streamed/f32, resident/f16 and streamed/f16 that fits, and `build` fails
    /// before loading anything, naming the smallest possible peak, when neither fits. Give
    /// the same budget as [`TrackOptions::max_memory`] to bound each run too.
    pub fn memory_budget(mut self, bytes: u64) -> Self {
        self.memory_budget = Some(bytes);
        self
    }
    /// Where to run (default: a GPU the tracker opens through wgpu).
    pub fn device(mut self, d: Device) -> Self {
        self.device = d;
        self
    }
    /// Called as the model lands on the device during [`TrackerBuilder::build`]: `(done,
    /// total)` parts, the four VAE halves then each DiT block with its LoRA merges (the
    /// released model: 34 parts, the merges most of the time).
    pub fn load_progress(mut self, f: ProgressFn) -> Self {
        self.load_progress = Some(f);
        self
    }

    /// The T5 encoder file (`models_t5_umt5-xxl-enc-bf16.pth`, a path, folder or Hub
    /// reference) to compute the null context from when none is given: computed once and kept
    /// in trackcraft3r's cache folder, so later loads need neither the file nor the encoder.
    pub fn t5(mut self, reference: impl Into<String>) -> Self {
        self.t5 = Some(reference.into());
        self
    }

    /// Take every weight source not set otherwise from one folder holding the released files
    /// under their names ([`ModelFiles::in_dir`]: the base DiT, the checkpoint, and the null
    /// context or the T5 file to compute it from).
    pub fn model_dir(mut self, dir: impl AsRef<Path>) -> Self {
        self.defaults = Some(ModelFiles::in_dir(dir.as_ref()));
        self
    }

    /// Take every weight source not set otherwise from the official Hub repositories
    /// ([`ModelFiles::official`]): found in the Hugging Face cache, downloaded when missing.
    pub fn official(mut self) -> Self {
        self.defaults = Some(ModelFiles::official());
        self
    }

    /// Resolve Hub references from the cache only (also `HF_HUB_OFFLINE=1`): a missing file is
    /// an error naming the download command, not a download.
    pub fn offline(mut self, offline: bool) -> Self {
        self.offline = offline;
        self
    }

    /// Report downloads (files, bytes, resumes) to `progress`.
    pub fn download_progress(mut self, progress: Box<dyn tc3r_hub::Progress + Send>) -> Self {
        self.download_progress = Some(progress);
        self
    }

    /// Keep the merged DiT weights in `dir` (default: [`tc3r_model::default_cache_dir`]), or
    /// with `None` merge the LoRA pairs on every load and write nothing.
    pub fn merge_cache_dir(mut self, dir: Option<PathBuf>) -> Self {
        self.merge_cache = Some(dir);
        self
    }

    /// Open and validate the weights, then upload them to the device (LoRA merged there).
    ///
    /// Errors: [`Error::Input`] when a source is missing or the null context does not fit
    /// the model, [`Error::Weights`] for unreadable, truncated or mis-shaped files,
    /// [`Error::Backend`] when no adapter is found or a shared device lacks limits.
    pub fn build(mut self) -> Result<Tracker, Error> {
        let start = Instant::now();
        let (base, ckpt, nc) = self.resolve_sources()?;
        // One config.json text gives both parts: the model's (sizes, LoRA, timestep) and the
        // tracking settings.
        let both = |text: &str, origin: &Path| -> Result<_, Error> {
            let cfg = Config::from_json_str(text, origin)?;
            Ok((Some(cfg), Settings::from_json_str(text, origin).map_err(track_err)?))
        };
        let (cfg, settings) = match self.config {
            None => (None, Settings::default()),
            Some(ConfigSource::Path(p)) => {
                let text = std::fs::read_to_string(&p).map_err(|source| tc3r_weights::WeightsError::Io {
                    path: p.clone(),
                    source,
                })?;
                both(&text, &p)?
            }
            Some(ConfigSource::Json(s)) => both(&s, Path::new("<config json>"))?,
            Some(ConfigSource::Value(c)) => (Some(*c), Settings::default()),
        };
        let settings = self.settings.unwrap_or(settings);
        let weights = Weights::from_sources(base.open()?, ckpt.open()?, cfg.as_ref())?;
        let null_context = null_context_from(nc, weights.config().dit.text_dim)?;
        let choice = WeightsChoice {
            requested: self.weights,
            activations: self.activations,
            budget: self.memory_budget,
            settings: &settings,
            weights: &weights,
            context_len: null_context.shape[0],
        };
        let progress = self.load_progress;
        let report = move |done: usize, total: usize| {
            if let Some(p) = &progress {
                p(done, total)
            }
        };
        let cache_dir = match self.merge_cache.take() {
            None => tc3r_model::default_cache_dir(),
            Some(choice) => choice,
        };
        let load = Load {
            weights: &weights,
            null_context: &null_context,
            choice,
            cache_dir: cache_dir.as_deref(),
            progress: &report,
        };
        let (engine, merge_cache) = match self.device {
            Device::Cpu => {
                let be = CpuBackend::new();
                let (m, outcome) = load.run(&be)?;
                (Engine::Cpu(be, Box::new(m)), outcome)
            }
            Device::Gpu(o) => {
                let be = GpuBackend::new(o)?;
                let (m, outcome) = load.run(&be)?;
                (Engine::Gpu(Box::new(be), Box::new(m)), outcome)
            }
            Device::Shared(s) => {
                let SharedDevice { device, queue, info } = *s;
                let be = GpuBackend::from_device(device, queue, info)?;
                let (m, outcome) = load.run(&be)?;
                (Engine::Gpu(Box::new(be), Box::new(m)), outcome)
            }
        };
        Ok(Tracker {
            engine: Mutex::new(engine),
            config: weights.config().clone(),
            settings,
            load_time: start.elapsed(),
            merge_cache,
        })
    }

    /// The three weight sources, each as given or from the defaults
    /// ([`TrackerBuilder::model_dir`], [`TrackerBuilder::official`]); paths that name folders
    /// or Hub references resolved to local files (downloading what the cache lacks, unless
    /// offline); a missing null context computed from the T5 file (once: it is cached).
    fn resolve_sources(&mut self) -> Result<(Source, Source, Source), Error> {
        let missing = |what: &str, method: &str| {
            Error::Input(format!(
                "no {what} given: call TrackerBuilder::{method} (a path, folder or Hub reference) or \
                 {method}_bytes, or take the whole set from TrackerBuilder::model_dir or ::official"
            ))
        };
        let defaults = self.defaults.take();
        let default = |pick: fn(&ModelFiles) -> String| defaults.as_ref().map(|d| Source::Path(pick(d).into()));
        let base = self
            .base
            .take()
            .or_else(|| default(|d| d.base.clone()))
            .ok_or_else(|| missing("base DiT", "base"))?;
        let ckpt = self
            .checkpoint
            .take()
            .or_else(|| default(|d| d.checkpoint.clone()))
            .ok_or_else(|| missing("TrackCraft3R checkpoint", "checkpoint"))?;
        let progress = self
            .download_progress
            .take()
            .unwrap_or_else(|| Box::new(tc3r_hub::NoProgress));
        let mut resolver = Resolver::from_env(self.offline, progress)?;
        let base = base.resolved(&mut resolver, crate::models::BASE_FILE)?;
        let ckpt = ckpt.resolved(&mut resolver, crate::models::CHECKPOINT_FILE)?;
        let nc = match self.null_context.take() {
            Some(nc) => nc.resolved(&mut resolver, crate::models::NULL_CONTEXT_FILE)?,
            None => {
                let mut files = defaults.clone().unwrap_or_else(ModelFiles::official);
                if let Some(t5) = self.t5.take() {
                    files.t5 = t5;
                    files.null_context = None;
                } else if defaults.is_none() {
                    return Err(missing("null context", "null_context"));
                }
                let cache = tc3r_model::default_cache_dir();
                Source::Path(resolver.null_context(&files, cache.as_deref())?)
            }
        };
        Ok((base, ckpt, nc))
    }
}

/// One model load on a backend: the weights mode chosen, the model loaded through the
/// merged-weights cache (when there is a cache folder).
struct Load<'a> {
    weights: &'a Weights,
    null_context: &'a RawTensor<'a>,
    choice: WeightsChoice<'a>,
    cache_dir: Option<&'a Path>,
    progress: &'a dyn Fn(usize, usize),
}

impl Load<'_> {
    fn run<B: Backend>(&self, be: &B) -> Result<(TrackModel<B>, CacheOutcome), Error> {
        let (mode, act) = self.choice.choose(be)?;
        let cache = self
            .cache_dir
            .map(|dir| merge_cache_for(dir, self.weights, self.null_context, &be.identity()))
            .transpose()?;
        let opts = LoadOptions {
            null_context: self.null_context,
            weights: mode,
            cache,
        };
        let (mut m, outcome) = TrackModel::from_weights_with(be, self.weights, &opts, self.progress)?;
        m.dit.set_activations(act);
        Ok((m, outcome))
    }
}

/// What decides the weights mode and the DiT's activation storage at build time.
struct WeightsChoice<'a> {
    requested: Option<WeightsMode>,
    activations: Option<Activations>,
    budget: Option<u64>,
    settings: &'a Settings,
    weights: &'a Weights,
    context_len: usize,
}

/// The clip length [`TrackerBuilder::memory_budget`] is checked at (the official clip).
const BUDGET_FRAMES: usize = 12;

impl WeightsChoice<'_> {
    /// The requested mode and activations, or for what was not requested the first candidate
    /// ([`tc3r_track::pipeline::budget_candidates`]: resident/f32, streamed/f32,
    /// resident/f16, streamed/f16) whose planned peak for a 12-frame clip at the settings'
    /// resolution fits the budget (resident and f32 without a budget). With a budget that
    /// nothing fits: a memory error naming the smallest peak, before any weight reaches the
    /// device.
    fn choose<B: Backend>(&self, be: &B) -> Result<(WeightsMode, Activations), Error> {
        let Some(budget) = self.budget else {
            return Ok((self.requested.unwrap_or_default(), self.activations.unwrap_or_default()));
        };
        let modes = tc3r_track::pipeline::budget_candidates(self.requested, self.activations);
        let (dc, vc) = (&self.weights.config().dit, &self.weights.config().vae);
        let dtype = self.weights.plan().dit_storage_dtype();
        let input = tc3r_track::pipeline::PlanInput {
            dit: dc,
            vae: vc,
            shape: tc3r_model::RunShape {
                frames: BUDGET_FRAMES,
                height: self.settings.height,
                width: self.settings.width,
                max_binding: be.max_binding_bytes(),
            },
        };
        let (mode, act, _) =
            tc3r_track::pipeline::weights_for_budget::<B>(&input, dtype, self.context_len, &modes, budget)?;
        Ok((mode, act))
    }
}

/// Read the `null_context` tensor and check it against the model's text width.
fn null_context_from(src: Source, text_dim: usize) -> Result<RawTensor<'static>, Error> {
    let file = src.open()?;
    let label = file.path().display().to_string();
    let Some(info) = file.index().get("null_context") else {
        return Err(Error::Input(format!(
            "{label}: no `null_context` tensor (found {:?}); make one with `trackcraft3r null-context`",
            file.index().keys().take(8).collect::<Vec<_>>()
        )));
    };
    if info.shape.len() != 2 || info.shape[1] != text_dim || info.shape[0] == 0 {
        return Err(Error::Input(format!(
            "{label}: null_context has shape {:?}, expected (text_len, {text_dim}) for this model",
            info.shape
        )));
    }
    Ok(tc3r_model::host_tensor(file.raw("null_context")?)?)
}

enum Engine {
    Gpu(Box<GpuBackend>, Box<TrackModel<GpuBackend>>),
    Cpu(CpuBackend, Box<TrackModel<CpuBackend>>),
}

/// Observes a long run: called with (clips done, clip count) before each clip and once at
/// the end (done == count). Called on the thread that runs [`Tracker::track`].
pub type ProgressFn = Arc<dyn Fn(usize, usize) + Send + Sync>;

/// Stops a running [`Tracker::track`] from another thread.
///
/// Clones share one flag. The run checks it between clips, before each network stage (the
/// two encoders, the decoders) and before each DiT block, and returns [`Error::Cancelled`].
/// On a GPU each check waits for the work recorded so far, so a cancel takes effect within
/// about one stage or block of device time. A token stays cancelled until [`CancelToken::reset`].
#[derive(Clone, Debug, Default)]
pub struct CancelToken(Arc<AtomicBool>);

impl CancelToken {
    /// A token that is not cancelled.
    pub fn new() -> Self {
        Self::default()
    }
    /// Ask every run holding this token to stop.
    pub fn cancel(&self) {
        self.0.store(true, Ordering::Relaxed);
    }
    /// Whether [`CancelToken::cancel`] was called (and not reset since).
    pub fn is_cancelled(&self) -> bool {
        self.0.load(Ordering::Relaxed)
    }
    /// Clear the flag so that the token can be used for another run.
    pub fn reset(&self) {
        self.0.store(false, Ordering::Relaxed);
    }
}

/// How to track a clip. The defaults follow the official inference.
#[derive(Clone, Default)]
pub struct TrackOptions {
    /// Model height (a positive multiple of 16); default from the config (480 without one).
    pub height: Option<usize>,
    /// Model width (a positive multiple of 16); default from the config (832 without one).
    pub width: Option<usize>,
    /// How to fit the clip to the model resolution; default from the config (stretch).
    pub resize: Option<ResizeMode>,
    /// Interleave stride for long videos (docs/model.md §9); `None`: the config's
    /// `interleave_stride` when it sets one, else derived from `clip_frames`.
    pub interleave_stride: Option<usize>,
    /// Longest clip the model sees, frame 0 included (12 in training); 0 means 12.
    pub clip_frames: usize,
    /// Explicit clip frame lists (each starting with 0, covering every frame); overrides the stride.
    pub runs: Option<Vec<Vec<usize>>>,
    /// Frames per VAE pass (0: planned from `max_memory`, else as many as the device's buffer
    /// limit and the default VAE working set allow).
    pub frame_batch: usize,
    /// Peak GPU tensor memory to stay under, in bytes, weights included: the VAE runs in the
    /// largest frame batch whose planned peak fits, and a clip that cannot fit fails with a
    /// memory error before any GPU work. `None`: no budget.
    pub max_memory: Option<u64>,
    /// Called before each clip and at the end.
    pub progress: Option<ProgressFn>,
    /// Cancels the run from another thread.
    pub cancel: Option<CancelToken>,
}

/// Tracks of every frame-0 pixel, at model resolution.
///
/// All 3D points are in frame 0's camera coordinates (x right, y down, z forward, z-depth
/// in the clip's depth units). Arrays are row-major: frame, row (v), column (u), channel.
#[derive(Clone, Debug)]
pub struct Tracks {
    /// (T, H, W, 3) position of each frame-0 pixel in every frame.
    pub track_map: Vec<f32>,
    /// (T, H, W) visibility probability of each frame-0 pixel in every frame.
    pub visibility: Vec<f32>,
    /// (T, H, W, 3) each frame's depth back-projected into frame-0 camera coordinates
    /// (indexed by that frame's own pixels, not by frame-0 pixels).
    pub recon_map: Vec<f32>,
    /// (T, H, W, 3) the frames the model saw (resized to the model resolution).
    pub rgb: Vec<u8>,
    /// Number of frames T (the clip's).
    pub frames: usize,
    /// Model height H in pixels.
    pub height: usize,
    /// Model width W in pixels.
    pub width: usize,
    /// Index in the input clip of each output frame (0..T: every frame is tracked).
    pub frame_indices: Vec<usize>,
    /// fx, fy, cx, cy at model resolution.
    pub intrinsics: [f64; 4],
    /// World-to-camera per frame (the clip's, after any c2w inversion).
    pub w2c: Vec<[[f64; 4]; 4]>,
    /// The clip frame lists that were run.
    pub runs: Vec<Vec<usize>>,
    /// Wall time of the run.
    pub elapsed: Duration,
    /// Peak bytes of tensor memory on the device since the tracker was built.
    pub peak_memory: u64,
}

/// Tracks of a set of frame-0 pixels (see [`Tracks::queries`]).
#[derive(Clone, Debug, PartialEq)]
pub struct QueryTracks {
    /// The queried frame-0 pixels (u = column, v = row).
    pub uv: Vec<(usize, usize)>,
    /// (T, N, 3) positions, frame-0 camera coordinates.
    pub points: Vec<[f32; 3]>,
    /// (T, N) visibility probabilities.
    pub visibility: Vec<f32>,
    /// Number of frames T.
    pub frames: usize,
}

impl QueryTracks {
    /// Position of query `i` in frame `t`.
    pub fn point(&self, t: usize, i: usize) -> Option<[f32; 3]> {
        (t < self.frames && i < self.uv.len()).then(|| self.points[t * self.uv.len() + i])
    }
}

impl Tracks {
    /// Track of the frame-0 pixel (u, v): T positions; `None` outside the image.
    pub fn query(&self, u: usize, v: usize) -> Option<Vec<[f32; 3]>> {
        if u >= self.width || v >= self.height {
            return None;
        }
        Some((0..self.frames).map(|t| self.point(t, u, v)).collect())
    }

    fn point(&self, t: usize, u: usize, v: usize) -> [f32; 3] {
        let i = ((t * self.height + v) * self.width + u) * 3;
        [self.track_map[i], self.track_map[i + 1], self.track_map[i + 2]]
    }

    /// Tracks and visibility of the frame-0 pixels `uv` (u = column, v = row).
    /// [`Error::Input`] names the first pixel outside the image.
    pub fn queries(&self, uv: &[(usize, usize)]) -> Result<QueryTracks, Error> {
        if let Some(&(u, v)) = uv.iter().find(|&&(u, v)| u >= self.width || v >= self.height) {
            return Err(Error::Input(format!(
                "query pixel (u {u}, v {v}) lies outside the {}x{} model image",
                self.width, self.height
            )));
        }
        let hw = self.height * self.width;
        let mut points = Vec::with_capacity(self.frames * uv.len());
        let mut visibility = Vec::with_capacity(self.frames * uv.len());
        for t in 0..self.frames {
            for &(u, v) in uv {
                points.push(self.point(t, u, v));
                visibility.push(self.visibility[t * hw + v * self.width + u]);
            }
        }
        Ok(QueryTracks {
            uv: uv.to_vec(),
            points,
            visibility,
            frames: self.frames,
        })
    }

    /// Queries on a regular grid of frame-0 pixels, `step` apart from (0, 0), row by row
    /// (the official evaluation's sparse queries use `step` 4).
    pub fn sample_grid(&self, step: usize) -> Result<QueryTracks, Error> {
        if step == 0 {
            return Err(Error::Input("grid step must be at least 1 pixel".into()));
        }
        let uv: Vec<(usize, usize)> = (0..self.height)
            .step_by(step)
            .flat_map(|v| (0..self.width).step_by(step).map(move |u| (u, v)))
            .collect();
        self.queries(&uv)
    }

    /// Project a point in frame-0 camera coordinates into frame `t`'s image: (u, v, depth).
    /// `None` behind the camera or for a frame that does not exist.
    pub fn project(&self, p: [f32; 3], t: usize) -> Option<[f64; 3]> {
        use tc3r_track::preprocess::mat4;
        let (w2c_t, w2c_0) = (self.w2c.get(t)?, self.w2c.first()?);
        let m = mat4(w2c_t) * mat4(w2c_0).inverse();
        let q = m * tc3r_track::preprocess::DVec4::new(p[0] as f64, p[1] as f64, p[2] as f64, 1.0);
        let [fx, fy, cx, cy] = self.intrinsics;
        (q.z > 1e-9).then(|| [fx * q.x / q.z + cx, fy * q.y / q.z + cy, q.z])
    }
}

/// A loaded model.
///
/// `Tracker` is `Send + Sync`: share it between threads with an `Arc`. Its device state sits
/// behind a mutex, so concurrent [`Tracker::track`] calls run one after another (each gets
/// the whole device and its memory budget); they never interleave on the device. A call that
/// panics (only a bug can) poisons the tracker: later calls return [`Error::Poisoned`].
pub struct Tracker {
    engine: Mutex<Engine>,
    config: ModelConfig,
    settings: Settings,
    load_time: Duration,
    merge_cache: CacheOutcome,
}

impl Tracker {
    /// Start building a tracker.
    pub fn builder() -> TrackerBuilder {
        TrackerBuilder::default()
    }

    /// The wgpu limits a host device must be created with for [`Device::shared`].
    pub fn required_limits() -> wgpu::Limits {
        GpuBackend::required_limits()
    }

    /// The resolved model configuration.
    pub fn config(&self) -> &ModelConfig {
        &self.config
    }

    /// Whether the DiT blocks stay on the device or stream from host memory.
    pub fn weights_mode(&self) -> WeightsMode {
        let e = self.engine.lock().unwrap_or_else(|p| p.into_inner());
        match &*e {
            Engine::Gpu(_, m) => m.dit.weights_mode(),
            Engine::Cpu(_, m) => m.dit.weights_mode(),
        }
    }

    /// The tracking settings (from the config file, or the official ones): the defaults of
    /// [`TrackOptions`]' resolution and resize mode, and the preprocessing constants.
    pub fn settings(&self) -> &Settings {
        &self.settings
    }

    /// Time taken to load and merge the weights.
    pub fn load_time(&self) -> Duration {
        self.load_time
    }

    /// What the load did with the merged-weights cache: merged and wrote it, loaded from it
    /// (no merge), rebuilt a stale file, or was told to do without.
    pub fn merge_cache(&self) -> &CacheOutcome {
        &self.merge_cache
    }

    /// Backend name and current / peak tensor memory in bytes.
    pub fn device_info(&self) -> (String, u64, u64) {
        let e = self.engine.lock().unwrap_or_else(|p| p.into_inner());
        match &*e {
            Engine::Gpu(b, _) => (b.name(), b.memory().0, b.memory().1),
            Engine::Cpu(b, _) => (b.name(), b.memory().0, b.memory().1),
        }
    }

    /// The kernel family and operand precision the GPU runs (see
    /// [`tc3r_gpu::gpu::KernelFamily`], [`tc3r_gpu::gpu::Precision`]); `None` on the CPU
    /// reference.
    pub fn kernels(&self) -> Option<(tc3r_gpu::gpu::KernelFamily, tc3r_gpu::gpu::Precision)> {
        let e = self.engine.lock().unwrap_or_else(|p| p.into_inner());
        match &*e {
            Engine::Gpu(b, _) => Some((b.kernel_family(), b.precision())),
            Engine::Cpu(..) => None,
        }
    }

    /// How the DiT stores its transient activations ([`TrackerBuilder::activations`]).
    pub fn activations(&self) -> Activations {
        let e = self.engine.lock().unwrap_or_else(|p| p.into_inner());
        match &*e {
            Engine::Gpu(_, m) => m.dit.activations(),
            Engine::Cpu(_, m) => m.dit.activations(),
        }
    }

    /// The wgpu device and queue the tracker runs on (cloned handles), so that a renderer
    /// can share a device the tracker created; `None` on the CPU reference.
    pub fn wgpu_device(&self) -> Option<(wgpu::Device, wgpu::Queue)> {
        let e = self.engine.lock().unwrap_or_else(|p| p.into_inner());
        match &*e {
            Engine::Gpu(b, _) => Some((b.device().clone(), b.queue().clone())),
            Engine::Cpu(..) => None,
        }
    }

    /// Track every frame-0 pixel of `clip` through all its frames.
    ///
    /// The clip is resized to the model resolution, split into interleaved clips when it is
    /// longer than `opts.clip_frames`, and merged. Blocks the calling thread; see
    /// [`TrackOptions::progress`] and [`TrackOptions::cancel`].
    pub fn track(&self, clip: &Clip, opts: &TrackOptions) -> Result<Tracks, Error> {
        let start = Instant::now();
        let h = opts.height.unwrap_or(self.settings.height);
        let w = opts.width.unwrap_or(self.settings.width);
        if h == 0 || w == 0 || !h.is_multiple_of(16) || !w.is_multiple_of(16) {
            return Err(Error::Input(format!(
                "model resolution {h}x{w}: height and width must be positive multiples of 16"
            )));
        }
        let mode = opts.resize.unwrap_or(self.settings.resize_mode);
        let runs = match &opts.runs {
            Some(r) => r.clone(),
            None => {
                let clip_frames = if opts.clip_frames == 0 { 12 } else { opts.clip_frames };
                let from_config = (self.settings.interleave_stride > 0).then_some(self.settings.interleave_stride);
                let s = opts
                    .interleave_stride
                    .or(from_config)
                    .unwrap_or_else(|| auto_stride(clip.frames, clip_frames));
                if s == 0 {
                    return Err(Error::Input("interleave stride must be at least 1".into()));
                }
                interleaved_runs(clip.frames, s)
            }
        };
        let model_clip = to_model_resolution(clip, h, w, mode);
        let ropts = RunOptions {
            preprocess: self.settings.preprocess(),
            frame_batch: opts.frame_batch,
            max_memory: opts.max_memory.unwrap_or(0),
            capture_stages: false,
            cancel: opts.cancel.as_ref().map(|c| c.0.clone()),
        };
        let mut progress = |done: usize, total: usize| {
            if let Some(p) = &opts.progress {
                p(done, total);
            }
        };
        let engine = self.engine.lock().map_err(|_| Error::Poisoned)?;
        let (out, peak) = match &*engine {
            Engine::Gpu(be, m) => (
                track_video(&**be, m, &model_clip, &runs, &ropts, Some(&mut progress)).map_err(track_err)?,
                be.memory().1,
            ),
            Engine::Cpu(be, m) => (
                track_video(be, m, &model_clip, &runs, &ropts, Some(&mut progress)).map_err(track_err)?,
                be.memory().1,
            ),
        };
        Ok(Tracks {
            track_map: out.track_map,
            visibility: out.visibility,
            recon_map: out.recon_map,
            rgb: model_clip.rgb,
            frames: out.frames,
            height: h,
            width: w,
            frame_indices: (0..out.frames).collect(),
            intrinsics: model_clip.intrinsics,
            w2c: model_clip.w2c,
            runs,
            elapsed: start.elapsed(),
            peak_memory: peak,
        })
    }
}

fn track_err(e: TrackError) -> Error {
    match e {
        e if e.is_cancelled() => Error::Cancelled,
        TrackError::Input(m) => Error::Input(m),
        TrackError::Clip(e) => e.into(),
        e => Error::Track(e),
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
        warnings: Vec::new(),
    }
}
