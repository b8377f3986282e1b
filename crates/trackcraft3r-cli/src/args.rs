//! The arguments several subcommands share: the model files and modes ([`ModelArgs`]), the
//! per-clip options ([`ClipArgs`]) and the scoring protocol, and loading the model.

use std::io::IsTerminal;
use std::path::PathBuf;
use std::sync::Arc;

use anyhow::{bail, Context, Result};
use clap::{Args, ValueEnum};
use trackcraft3r::batch::JobOptions;
use trackcraft3r::geometry::{Geometry, GeometryOutput};
use trackcraft3r::internals::gpu;
use trackcraft3r::internals::io::video::VideoOptions;
use trackcraft3r::internals::track::{self, resize::ResizeMode};
use trackcraft3r::{Device, Tracker};

/// Which metric protocol scores the tracks.
#[derive(Clone, Copy, ValueEnum, PartialEq, Debug)]
pub(crate) enum VariantArg {
    /// The released evaluation: Sim(3) alignment (see --align), thresholds 0.1 .. 1.0 m.
    Official,
    /// The TAPVid-3D paper: median scaling, thresholds of 1 .. 16 pixels at the depth of
    /// each point, with intrinsics scaled to a 256-pixel short side.
    Tapvid3d,
}

#[derive(Clone, Copy, ValueEnum)]
pub(crate) enum AlignArg {
    /// Closed-form Sim(3) on the visible points (official).
    Sim3,
    /// RANSAC Sim(3), 1000 iterations, 0.05 inlier threshold, refit on inliers.
    Ransac,
    /// No alignment.
    None,
}

impl VariantArg {
    pub(crate) fn variant(self) -> trackcraft3r::eval::Variant {
        match self {
            VariantArg::Official => trackcraft3r::eval::Variant::Official,
            VariantArg::Tapvid3d => trackcraft3r::eval::Variant::Tapvid3d,
        }
    }
}

impl AlignArg {
    pub(crate) fn alignment(self, seed: u64) -> track::metrics::Alignment {
        match self {
            AlignArg::Sim3 => track::metrics::Alignment::Sim3,
            AlignArg::None => track::metrics::Alignment::None,
            AlignArg::Ransac => trackcraft3r::eval::ransac(seed),
        }
    }
}

/// The scoring of `eval` and `batch --score`.
pub(crate) fn score_options(variant: VariantArg, align: AlignArg, seed: u64) -> trackcraft3r::eval::ScoreOptions {
    trackcraft3r::eval::ScoreOptions {
        variant: variant.variant(),
        alignment: align.alignment(seed),
    }
}

/// How `eval` and `metrics` score: the protocol, and the alignment of the official one.
#[derive(Args, Clone, Copy)]
pub(crate) struct ScoreArgs {
    /// Alignment of predictions to ground truth before scoring.
    #[arg(long, value_enum, default_value_t = AlignArg::Sim3)]
    pub(crate) align: AlignArg,
    /// Seed of the RANSAC alignment.
    #[arg(long, default_value_t = 0)]
    pub(crate) seed: u64,
    /// official: the released sweep; tapvid3d: the TAPVid-3D paper's protocol (median
    /// scaling instead of --align, thresholds of 1..16 pixels at each point's depth, with
    /// the intrinsics scaled to a 256-pixel short side; `metrics` needs --focal for it).
    #[arg(long, value_enum, default_value_t = VariantArg::Official)]
    pub(crate) variant: VariantArg,
}

impl ScoreArgs {
    /// The scoring these flags ask for.
    pub(crate) fn options(&self) -> trackcraft3r::eval::ScoreOptions {
        score_options(self.variant, self.align, self.seed)
    }
}

/// Where to run (`--device`).
#[derive(Clone, Copy, ValueEnum, PartialEq)]
pub(crate) enum DeviceArg {
    Gpu,
    Cpu,
}

/// Where the DiT blocks' weights live (`--weights`), and DA3's backbone blocks'
/// (`--da3-weights`).
#[derive(Clone, Copy, Debug, ValueEnum, PartialEq)]
pub(crate) enum WeightsArg {
    /// Resident unless --max-memory needs them streamed.
    Auto,
    /// Every block on the device (fastest).
    Resident,
    /// Blocks in host memory, uploaded one ahead as the DiT runs (at most two on the device).
    Streamed,
}

impl WeightsArg {
    /// The mode asked for; `None` for auto.
    pub(crate) fn mode(self) -> Option<trackcraft3r::WeightsMode> {
        match self {
            WeightsArg::Auto => None,
            WeightsArg::Resident => Some(trackcraft3r::WeightsMode::Resident),
            WeightsArg::Streamed => Some(trackcraft3r::WeightsMode::Streamed),
        }
    }
}

/// How the DiT stores its transient activations (`--activations`).
#[derive(Clone, Copy, ValueEnum, PartialEq)]
pub(crate) enum ActivationsArg {
    /// f32 unless --max-memory needs f16.
    Auto,
    /// Every activation f32 (exact).
    F32,
    /// Every DiT block activation but the residual stream stored as f16 (computed in f32): about
    /// 40% less DiT activation memory, tracks within 3e-4.
    F16,
}

impl ActivationsArg {
    /// The storage asked for; `None` for auto.
    pub(crate) fn storage(self) -> Option<trackcraft3r::Activations> {
        match self {
            ActivationsArg::Auto => None,
            ActivationsArg::F32 => Some(trackcraft3r::Activations::F32),
            ActivationsArg::F16 => Some(trackcraft3r::Activations::F16),
        }
    }
}

#[derive(Args)]
pub(crate) struct ModelArgs {
    /// Base DiT: a file, a folder holding diffusion_pytorch_model.safetensors, or a Hub
    /// reference org/name[@revision][:file] (default: Wan-AI/Wan2.1-T2V-1.3B, or --model-dir).
    #[arg(long)]
    pub(crate) base: Option<String>,
    /// TrackCraft3R checkpoint: a file, folder or Hub reference (default:
    /// trackcraft3r/checkpoint:model.safetensors, or --model-dir).
    #[arg(long)]
    pub(crate) checkpoint: Option<String>,
    /// Null text context (see `trackcraft3r null-context`); default: computed once from the
    /// T5 encoder (--t5) and cached.
    #[arg(long)]
    pub(crate) null_context: Option<String>,
    /// The umT5 encoder for the null context when none is given (default: --model-dir's, else
    /// Wan-AI/Wan2.1-T2V-1.3B:models_t5_umt5-xxl-enc-bf16.pth); needed once, then cached.
    #[arg(long)]
    pub(crate) t5: Option<String>,
    /// One folder holding the released files under their names (base DiT, checkpoint, null
    /// context or T5); without it, and without --base/--checkpoint, the official Hub repositories.
    #[arg(long)]
    pub(crate) model_dir: Option<PathBuf>,
    /// Find Hub files in the Hugging Face cache only, never download (also HF_HUB_OFFLINE=1).
    #[arg(long)]
    pub(crate) offline: bool,
    /// Merge the LoRA weights on every load, without reading or writing the merged-weights
    /// cache (TRACKCRAFT3R_CACHE, else ~/.cache/trackcraft3r).
    #[arg(long)]
    pub(crate) no_cache: bool,
    /// Optional config.json (sizes are otherwise inferred from the tensors).
    #[arg(long)]
    pub(crate) config: Option<PathBuf>,
    /// Where to run: a GPU through wgpu, or the (slow) CPU reference.
    #[arg(long, value_enum, default_value_t = DeviceArg::Gpu)]
    pub(crate) device: DeviceArg,
    /// Pick the GPU adapter whose name contains this (also TRACKCRAFT3R_ADAPTER).
    #[arg(long)]
    pub(crate) adapter: Option<String>,
    #[command(flatten)]
    pub(crate) modes: MemoryModes,
    /// Operands of the GPU kernels' matrix products, convolutions and attention: f16 (half
    /// the workgroup memory, about 1e-3 relative error; needs f16 shaders), f32, or auto: f16
    /// on GPUs that have f16 shaders, f32 on CPU devices (also TRACKCRAFT3R_PRECISION).
    #[arg(long, value_enum, default_value_t = PrecisionArg::Auto)]
    pub(crate) precision: PrecisionArg,
}

/// How the model is held in memory: where the DiT weights live and how the DiT stores its
/// activations (`track`, `batch`, `eval` and `inspect`). Each `auto` is decided by
/// `--max-memory`.
#[derive(Args, Clone, Copy)]
pub(crate) struct MemoryModes {
    /// DiT weights on the device (resident), streamed from host memory block by block
    /// (streamed: about 1.5 GB less on the device for the released model, slower), or auto:
    /// resident unless --max-memory needs them streamed (inspect: plan both).
    #[arg(long, value_enum, default_value_t = WeightsArg::Auto)]
    pub(crate) weights: WeightsArg,
    /// How the DiT blocks store their activations (all but the residual stream): f32, f16 (computed in f32
    /// either way; about 40% less DiT activation memory, tracks within 3e-4, any device), or auto:
    /// f32 unless --max-memory needs f16 (inspect: plan both).
    #[arg(long, value_enum, default_value_t = ActivationsArg::Auto)]
    pub(crate) activations: ActivationsArg,
}

#[derive(Clone, Copy, Debug, ValueEnum)]
pub(crate) enum PrecisionArg {
    Auto,
    F32,
    F16,
}

/// The per-clip options of `track`, `batch` and `eval`: which frames, the model resolution,
/// how long videos are split and the memory budget. In `batch` each is the default of the
/// clips whose manifest line does not set it.
#[derive(Args, Clone, Debug, Default)]
pub(crate) struct ClipArgs {
    /// Use only N frames of each clip (after --stride), like the official script (default: all).
    #[arg(long)]
    pub(crate) frames: Option<usize>,
    /// Take every S-th input frame (default 1: every frame).
    #[arg(long)]
    pub(crate) stride: Option<usize>,
    /// Model height (multiple of 16; default from the config, else 480).
    #[arg(long)]
    pub(crate) height: Option<usize>,
    /// Model width (multiple of 16; default from the config, else 832).
    #[arg(long)]
    pub(crate) width: Option<usize>,
    /// stretch (plain resize) or pad (aspect-preserving on a black canvas); default from the config.
    #[arg(long)]
    pub(crate) resize: Option<String>,
    /// Long videos: the interleave stride (clip o takes 0, o, o+s, ...).
    #[arg(long)]
    pub(crate) interleave_stride: Option<usize>,
    /// Long videos: the longest clip, frame 0 included (default 12; sets the stride automatically).
    #[arg(long)]
    pub(crate) clip_frames: Option<usize>,
    /// Frames per VAE pass (default 0: planned from --max-memory, else as many as the device allows).
    #[arg(long)]
    pub(crate) frame_batch: Option<usize>,
    /// Peak GPU memory budget, weights included (e.g. 4G, 3.5GB, 512M, or bytes): decides the
    /// auto weights and activation modes; the VAE runs in the largest frame batch that fits;
    /// a clip that cannot fit fails before any GPU work.
    #[arg(long, value_parser = parse_size)]
    pub(crate) max_memory: Option<u64>,
}

impl ClipArgs {
    /// The options these flags give, checked (flags named in the errors).
    pub(crate) fn options(&self) -> Result<JobOptions> {
        for (v, flag) in [
            (self.frames, "--frames"),
            (self.stride, "--stride"),
            (self.interleave_stride, "--interleave-stride"),
        ] {
            if v == Some(0) {
                bail!("{flag} must be at least 1");
            }
        }
        let resize = self
            .resize
            .as_deref()
            .map(str::parse::<ResizeMode>)
            .transpose()
            .map_err(|e| anyhow::anyhow!("--resize: {e}"))?;
        Ok(JobOptions {
            frames: self.frames,
            stride: self.stride,
            height: self.height,
            width: self.width,
            resize,
            interleave_stride: self.interleave_stride,
            clip_frames: self.clip_frames,
            frame_batch: self.frame_batch,
            max_memory: self.max_memory,
        })
    }
}

impl ModelArgs {
    /// The base DiT and checkpoint as given, else from --model-dir, else the official ones.
    pub(crate) fn files(&self) -> (String, String) {
        let defaults = match &self.model_dir {
            Some(d) => trackcraft3r::models::ModelFiles::in_dir(d),
            None => trackcraft3r::models::ModelFiles::official(),
        };
        (
            self.base.clone().unwrap_or(defaults.base),
            self.checkpoint.clone().unwrap_or(defaults.checkpoint),
        )
    }

    /// The DA3 model: `--da3` as given, else --model-dir's da3/ folder, else the official one.
    pub(crate) fn da3(&self, given: Option<&str>) -> String {
        given.map_or_else(
            || match &self.model_dir {
                Some(d) => trackcraft3r::models::ModelFiles::in_dir(d).da3,
                None => trackcraft3r::models::DA3_REPO.to_string(),
            },
            str::to_string,
        )
    }

    /// The model files, as recorded with batch results (a rerun with another model is noticed).
    pub(crate) fn label(&self) -> String {
        let (base, checkpoint) = self.files();
        format!("{base} + {checkpoint}")
    }
}

/// The Depth Anything 3 model that gives depth and cameras to frames without them
/// (`geometry`, and `track` on a video or frame folder given no depth).
#[derive(Args, Clone, Debug)]
pub(crate) struct Da3Args {
    /// DA3 model: a folder holding config.json + model.safetensors as the Hub publishes them,
    /// or a Hub reference org/name[@revision] (found in the Hugging Face cache, downloaded when
    /// missing). Default: --model-dir's da3/ folder, else depth-anything/DA3NESTED-GIANT-LARGE
    /// (the official preprocessing's).
    #[arg(long)]
    pub(crate) da3: Option<String>,
    /// The longest side DA3 processes (multiples of 14 after rounding; the official default).
    #[arg(long, default_value_t = 504)]
    pub(crate) process_res: usize,
    /// Enlarge small frames with a model of the x86-64 OpenCV wheels' IPP cubic (what the
    /// official script gets there) instead of OpenCV's own, bit-exact cubic.
    #[arg(long)]
    pub(crate) ipp_cubic: bool,
    /// Long videos: run DA3 on chunks of this many frames (at least 2), each aligned to the
    /// frames before it by a Sim(3) on the overlap (default: all frames in one pass, or the
    /// most that fit --max-memory).
    #[arg(long)]
    pub(crate) chunk_views: Option<usize>,
    /// Frames shared by consecutive chunks (default: a quarter of --chunk-views, at least 1).
    #[arg(long, requires = "chunk_views")]
    pub(crate) chunk_overlap: Option<usize>,
    /// DA3's backbone blocks on the device (resident) or in host memory, uploaded one ahead as
    /// the backbone runs (streamed); auto: resident unless --max-memory needs them streamed.
    #[arg(long, value_enum, default_value_t = WeightsArg::Auto)]
    pub(crate) da3_weights: WeightsArg,
}

/// Which frames of a video are read (`geometry`, `track`): the official scripts read every one.
#[derive(Args, Clone, Debug, Default)]
pub(crate) struct VideoArgs {
    /// Skip this many frames first (of a video's --fps sequence when given).
    #[arg(long, default_value_t = 0)]
    pub(crate) start: usize,
    /// Videos: resample to this frame rate first (each target time takes the nearest frame).
    #[arg(long)]
    pub(crate) fps: Option<f64>,
    /// The ffmpeg program for codecs other than H.264 in MP4 (default: ffmpeg on PATH).
    #[arg(long)]
    pub(crate) ffmpeg: Option<PathBuf>,
}

impl VideoArgs {
    /// The decoder's selection: these flags, then every `stride`-th frame, at most `frames`.
    pub(crate) fn options(&self, frames: Option<usize>, stride: Option<usize>) -> Result<VideoOptions> {
        if let Some(f) = self.fps {
            if !(f.is_finite() && f > 0.0) {
                bail!("--fps must be a positive frame rate");
            }
        }
        Ok(VideoOptions {
            start: self.start,
            max_frames: frames,
            stride: stride.unwrap_or(1),
            fps: self.fps,
            ffmpeg: self.ffmpeg.clone(),
        })
    }
}

/// The device `--device` and `--adapter` (and `--precision`) ask for.
pub(crate) fn device_of(device: DeviceArg, adapter: Option<String>, precision: PrecisionArg) -> Device {
    match device {
        DeviceArg::Cpu => Device::Cpu,
        DeviceArg::Gpu => Device::Gpu(gpu::gpu::GpuOptions {
            adapter,
            precision: match precision {
                PrecisionArg::Auto => gpu::gpu::Precision::Auto,
                PrecisionArg::F32 => gpu::gpu::Precision::F32,
                PrecisionArg::F16 => gpu::gpu::Precision::F16,
            },
            ..Default::default()
        }),
    }
}

/// Load DA3 as `d` says (`reference`: the model, already defaulted), unless `quiet` with a
/// line on stderr, and estimate the depth and cameras of the frames.
pub(crate) fn estimate_geometry(
    d: &Da3Args,
    reference: &str,
    device: Device,
    offline: bool,
    frames: (&[u8], usize, usize, usize),
    budget: Option<u64>,
    quiet: bool,
) -> Result<(Geometry, GeometryOutput)> {
    let (rgb, t, h, w) = frames;
    let mut b = Geometry::builder()
        .da3(reference)
        .device(device)
        .process_res(d.process_res)
        .ipp_cubic(d.ipp_cubic)
        .offline(offline);
    if let Some(bytes) = budget {
        b = b.memory_budget(bytes);
    }
    if let Some(v) = d.chunk_views {
        b = b.chunk_views(v, d.chunk_overlap);
    }
    if let Some(m) = d.da3_weights.mode() {
        b = b.weights(m);
    }
    if std::io::stderr().is_terminal() {
        b = b.download_progress(Box::new(tc3r_hub::IndicatifProgress::new()));
    }
    let model = b.build().with_context(|| format!("loading DA3 from {reference}"))?;
    let (ph, pw) = model.process_size(h, w)?;
    let passes = model.passes(t, h, w)?;
    if !quiet {
        let how = match passes.chunks.as_slice() {
            [_] => "one pass".to_string(),
            c => format!(
                "{} chunks of {} frames overlapping by {}",
                c.len(),
                c[0].len(),
                c[0].end - c[1].start
            ),
        };
        eprintln!(
            "depth and cameras: DA3 {} on {t} frames at {pw}x{ph} ({}, {} blocks), loaded in {:.2}s; {how}, planned peak {:.1} MiB",
            model.model_name(),
            model.device_name(),
            model.weights_mode(),
            model.load_time().as_secs_f64(),
            passes.plan.peak() as f64 / (1u64 << 20) as f64
        );
    }
    let out = model
        .estimate(rgb, t, h, w)
        .context("estimating depth and cameras with DA3")?;
    if !quiet {
        eprintln!(
            "depth and cameras: {:.2}s, peak device memory {:.1} MiB (planned {:.1} MiB)",
            out.elapsed.as_secs_f64(),
            out.peak_memory as f64 / (1u64 << 20) as f64,
            out.passes.plan.peak() as f64 / (1u64 << 20) as f64
        );
    }
    Ok((model, out))
}

/// Load the model; `budget` (a `--max-memory`) decides `--weights auto` and is checked
/// before any weight reaches the device.
/// The tracker of `m`; unless `quiet`, a line on stderr says what the merged-weights cache did.
pub(crate) fn build_tracker(m: &ModelArgs, budget: Option<u64>, quiet: bool) -> Result<Tracker> {
    let device = device_of(m.device, m.adapter.clone(), m.precision);
    let mut b = match &m.model_dir {
        Some(d) => Tracker::builder().model_dir(d),
        None => Tracker::builder().official(),
    }
    .device(device)
    .offline(m.offline);
    if let Some(p) = &m.base {
        b = b.base(p);
    }
    if let Some(p) = &m.checkpoint {
        b = b.checkpoint(p);
    }
    if let Some(p) = &m.null_context {
        b = b.null_context(p);
    }
    if let Some(p) = &m.t5 {
        b = b.t5(p.clone());
    }
    if m.no_cache {
        b = b.merge_cache_dir(None);
    }
    if std::io::stderr().is_terminal() {
        b = b.download_progress(Box::new(tc3r_hub::IndicatifProgress::new()));
    }
    if let Some(c) = &m.config {
        b = b.config(c);
    }
    if let Some(mode) = m.modes.weights.mode() {
        b = b.weights(mode);
    }
    if let Some(a) = m.modes.activations.storage() {
        b = b.activations(a);
    }
    if let Some(budget) = budget {
        b = b.memory_budget(budget);
    }
    // The released model's load is minutes of LoRA merges on a slow device: show them.
    let bar = std::io::stderr().is_terminal().then(|| {
        let b = indicatif::ProgressBar::new(1);
        b.set_style(
            indicatif::ProgressStyle::with_template("loading {bar:30} {pos}/{len} parts [{elapsed} < {eta}]")
                .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
        );
        b
    });
    if let Some(bar) = bar.clone() {
        b = b.load_progress(Arc::new(move |done: usize, total: usize| {
            bar.set_length(total as u64);
            bar.set_position(done as u64);
        }));
    }
    let tracker = b.build().context("loading the model");
    if let Some(bar) = bar {
        bar.finish_and_clear();
    }
    if let (Ok(t), false) = (&tracker, quiet) {
        if !matches!(t.merge_cache(), trackcraft3r::CacheOutcome::Disabled) {
            eprintln!("{}", t.merge_cache());
        }
    }
    tracker
}

/// A byte count: a number with an optional K/M/G/T suffix (powers of 1000, or of 1024 with
/// `Ki`/`Mi`/`Gi`/`Ti`), an optional trailing `B`.
pub(crate) fn parse_size(s: &str) -> Result<u64, String> {
    let t = s.trim();
    let t = t.strip_suffix(['B', 'b']).unwrap_or(t);
    let (num, mult) = match t.char_indices().find(|(_, c)| c.is_ascii_alphabetic()) {
        None => (t, 1f64),
        Some((i, _)) => {
            let unit = t[i..].to_ascii_lowercase();
            let m = match unit.as_str() {
                "k" => 1e3,
                "m" => 1e6,
                "g" => 1e9,
                "t" => 1e12,
                "ki" => 1024f64,
                "mi" => 1024f64.powi(2),
                "gi" => 1024f64.powi(3),
                "ti" => 1024f64.powi(4),
                _ => return Err(format!("`{s}`: unknown unit (use K, M, G, T, or Ki, Mi, Gi, Ti)")),
            };
            (&t[..i], m)
        }
    };
    let v: f64 = num
        .trim()
        .parse()
        .map_err(|_| format!("`{s}` is not a size (e.g. 4G, 3.5GB, 512M, 1000000)"))?;
    if !v.is_finite() || v <= 0.0 {
        return Err(format!("`{s}`: the size must be positive"));
    }
    Ok((v * mult).round() as u64)
}

#[cfg(test)]
mod size_tests {
    use super::parse_size;

    #[test]
    fn sizes() {
        assert_eq!(parse_size("4G"), Ok(4_000_000_000));
        assert_eq!(parse_size("3.5GB"), Ok(3_500_000_000));
        assert_eq!(parse_size("512Mi"), Ok(512 << 20));
        assert_eq!(parse_size("1000"), Ok(1000));
        assert!(parse_size("4X").is_err());
        assert!(parse_size("-1G").is_err());
        assert!(parse_size("G").is_err());
    }
}
