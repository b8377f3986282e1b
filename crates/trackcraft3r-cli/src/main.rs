//! `trackcraft3r`: dense 3D tracking from the command line.

use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

use anyhow::{bail, Context, Result};
use clap::{Args, Parser, Subcommand, ValueEnum};
use trackcraft3r::internals::{gpu, io, model, track};
use trackcraft3r::{Clip, Device, TrackOptions, Tracker, Tracks};

mod batch;
mod commands;
mod demo;
mod eval;
mod geometry;

#[derive(Parser)]
#[command(
    name = "trackcraft3r",
    version,
    about = "Dense 3D tracking with TrackCraft3R on any Vulkan GPU"
)]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    /// Track every frame-0 pixel of a clip through all its frames.
    Track(Box<TrackArgs>),
    /// Make the null text context from the released umT5 encoder (.pth), once.
    NullContext {
        /// models_t5_umt5-xxl-enc-bf16.pth
        #[arg(long)]
        t5: PathBuf,
        #[arg(long)]
        output: PathBuf,
        /// Rows of the context (the official text length is 512).
        #[arg(long, default_value_t = 512)]
        text_len: usize,
    },
    /// Show what checkpoint files hold, the config they imply and the memory the model takes.
    Inspect {
        /// safetensors checkpoints (a base DiT and/or a TrackCraft3R checkpoint)
        files: Vec<PathBuf>,
        #[arg(long)]
        config: Option<PathBuf>,
        /// Model resolution for the activation estimate.
        #[arg(long, default_value_t = 480)]
        height: usize,
        #[arg(long, default_value_t = 832)]
        width: usize,
        /// Frames per clip for the activation estimate.
        #[arg(long, default_value_t = 12)]
        frames: usize,
        /// A peak GPU memory budget (e.g. 4G): print the weights mode and VAE frame batch
        /// that fit it (fails, naming the smallest possible peak, when nothing does).
        #[arg(long, value_parser = parse_size)]
        max_memory: Option<u64>,
        /// Plan only this weights mode (default auto: both, resident chosen when it fits).
        #[arg(long, value_enum, default_value_t = WeightsArg::Auto)]
        weights: WeightsArg,
        /// Plan only this DiT activation storage (default auto: both, f32 chosen when it fits).
        #[arg(long, value_enum, default_value_t = ActivationsArg::Auto)]
        activations: ActivationsArg,
    },
    /// Track the embedded demo clip with the embedded trained model; write tracks.npz,
    /// preview.gif and the 3D viewer page viewer.html and print the clip's metrics next to two trivial baselines.
    Demo {
        /// Output folder.
        #[arg(long, default_value = "trackcraft3r-demo")]
        output: PathBuf,
        /// Where to run: a GPU through wgpu, or the (slow) CPU reference.
        #[arg(long, value_enum, default_value_t = DeviceArg::Gpu)]
        device: DeviceArg,
        /// Where to write the 3D viewer page (default: OUTPUT/viewer.html).
        #[arg(long)]
        viewer: Option<PathBuf>,
    },
    /// Track many clips (a folder or a JSON Lines manifest) with the model loaded once;
    /// resumable: finished clips are skipped, failed ones listed. Exit status 2: some failed.
    Batch(Box<batch::BatchArgs>),
    /// Track and score every WorldTrack / TAPVid-3D clip NPZ of a folder (official protocol).
    Eval(Box<eval::EvalArgs>),
    /// Depth and cameras of a video's frames with Depth Anything 3 (depth.npy, extrinsics.npy,
    /// intrinsics.npy, conf.npy as the official preprocess_da3.py writes them).
    Geometry(Box<geometry::GeometryArgs>),
    /// Score predicted tracks against ground truth (TAPVid-3D metrics, official sweep).
    Metrics {
        /// NPZ with gt_tracks, pred_tracks (T,N,3), gt_visible (T,N), pred_visibility (T,N).
        #[arg(long)]
        input: PathBuf,
        #[arg(long)]
        output: PathBuf,
        /// Alignment of predictions to ground truth before scoring.
        #[arg(long, value_enum, default_value_t = AlignArg::Sim3)]
        align: AlignArg,
        /// Seed of the RANSAC alignment.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// official: the sweep of the released evaluation; tapvid3d: the TAPVid-3D paper's
        /// (median scaling instead of --align, depth-adaptive thresholds; needs --focal).
        #[arg(long, value_enum, default_value_t = VariantArg::Official)]
        variant: VariantArg,
        /// tapvid3d: focal lengths FX,FY in pixels of the evaluation resolution (the paper
        /// scales intrinsics to a 256-pixel short side: FX = fx * 256 / min(H, W)).
        #[arg(long)]
        focal: Option<String>,
    },
}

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
enum AlignArg {
    /// Closed-form Sim(3) on the visible points (official).
    Sim3,
    /// RANSAC Sim(3), 1000 iterations, 0.05 inlier threshold, refit on inliers.
    Ransac,
    /// No alignment.
    None,
}

impl VariantArg {
    fn variant(self) -> trackcraft3r::eval::Variant {
        match self {
            VariantArg::Official => trackcraft3r::eval::Variant::Official,
            VariantArg::Tapvid3d => trackcraft3r::eval::Variant::Tapvid3d,
        }
    }
}

impl AlignArg {
    fn alignment(self, seed: u64) -> track::metrics::Alignment {
        match self {
            AlignArg::Sim3 => track::metrics::Alignment::Sim3,
            AlignArg::None => track::metrics::Alignment::None,
            AlignArg::Ransac => trackcraft3r::eval::ransac(seed),
        }
    }
}

/// The scoring of `eval` and `batch --score`.
fn score_options(variant: VariantArg, align: AlignArg, seed: u64) -> trackcraft3r::eval::ScoreOptions {
    trackcraft3r::eval::ScoreOptions {
        variant: variant.variant(),
        alignment: align.alignment(seed),
    }
}

#[derive(Clone, Copy, ValueEnum, PartialEq)]
enum DeviceArg {
    Gpu,
    Cpu,
}

/// Where the DiT blocks' weights live (`--weights`).
#[derive(Clone, Copy, ValueEnum, PartialEq)]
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
    /// Base DiT: Wan2.1-T2V-1.3B/diffusion_pytorch_model.safetensors.
    #[arg(long)]
    base: PathBuf,
    /// TrackCraft3R checkpoint: trackcraft3r/model.safetensors.
    #[arg(long)]
    checkpoint: PathBuf,
    /// Null text context (see `trackcraft3r null-context`).
    #[arg(long)]
    null_context: PathBuf,
    /// Optional config.json (sizes are otherwise inferred from the tensors).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Where to run: a GPU through wgpu, or the (slow) CPU reference.
    #[arg(long, value_enum, default_value_t = DeviceArg::Gpu)]
    device: DeviceArg,
    /// Pick the GPU adapter whose name contains this (also TRACKCRAFT3R_ADAPTER).
    #[arg(long)]
    adapter: Option<String>,
    /// DiT weights on the device (resident), streamed from host memory block by block
    /// (streamed: about 1.5 GB less on the device for the released model, slower), or auto:
    /// resident unless --max-memory needs them streamed.
    #[arg(long, value_enum, default_value_t = WeightsArg::Auto)]
    weights: WeightsArg,
    /// Operands of the GPU kernels' matrix products, convolutions and attention: f16 (half
    /// the workgroup memory, about 1e-3 relative error; needs f16 shaders), f32, or auto: f16
    /// on GPUs that have f16 shaders, f32 on CPU devices (also TRACKCRAFT3R_PRECISION).
    #[arg(long, value_enum, default_value_t = PrecisionArg::Auto)]
    precision: PrecisionArg,
    /// How the DiT blocks store their activations (all but the residual stream): f32, f16 (computed in f32
    /// either way; about 40% less DiT activation memory, tracks within 3e-4, any device), or auto:
    /// f32 unless --max-memory needs f16.
    #[arg(long, value_enum, default_value_t = ActivationsArg::Auto)]
    activations: ActivationsArg,
}

#[derive(Clone, Copy, Debug, ValueEnum)]
pub(crate) enum PrecisionArg {
    Auto,
    F32,
    F16,
}

#[derive(Args)]
struct TrackArgs {
    #[command(flatten)]
    model: ModelArgs,
    /// Input: an NPZ (`rgb` (T,H,W,3) uint8 or `images_jpeg_bytes`, plus `depth_map`,
    /// `fx_fy_cx_cy`, `extrinsics_w2c`) or a folder of frames (like --frames-dir).
    #[arg(long)]
    input: Option<PathBuf>,
    /// A folder of PNG/JPEG frames, sorted by name (numbers compared as numbers).
    #[arg(long, conflicts_with = "input")]
    frames_dir: Option<PathBuf>,
    /// Depth: (T,H,W) .npy/.npz, or a folder of per-frame .exr (channel Z, else Y, else the
    /// first) or 16-bit .png (see --depth-scale). Replaces an NPZ's depth_map.
    #[arg(long)]
    depth: Option<PathBuf>,
    /// Metres per unit of 16-bit PNG depth.
    #[arg(long, default_value_t = 0.001)]
    depth_scale: f64,
    /// z (distance along the optical axis) or euclidean (distance along the ray).
    #[arg(long, default_value = "z")]
    depth_convention: String,
    /// Intrinsics: .json ({"fx","fy","cx","cy"} or a 3x3 list, optional "width"/"height"
    /// they refer to) or .npy (4,), (T,4), (3,3), (T,3,3).
    #[arg(long)]
    intrinsics: Option<PathBuf>,
    /// Extrinsics: (T,4,4) or (T,3,4) .npy/.npz, in the --extrinsics convention.
    #[arg(long)]
    extrinsics_file: Option<PathBuf>,
    /// Output NPZ (track_map, visibility, recon_map, rgb, intrinsics, extrinsics_w2c, frame_indices).
    #[arg(long)]
    output: Option<PathBuf>,
    /// Also write the TAPIP3D / SpatialTrackerV2 result NPZ (coords, visibs, extrinsics
    /// w2c, intrinsics, depths, video) for a grid of frame-0 points (--grid, default W/32).
    #[arg(long)]
    tapip3d: Option<PathBuf>,
    /// Also write one float EXR per frame: R,G,B = track x,y,z, A = visibility.
    #[arg(long)]
    exr_dir: Option<PathBuf>,
    /// Also write one PLY point cloud per frame: the visible frame-0 points, colored.
    #[arg(long)]
    ply_dir: Option<PathBuf>,
    /// Write the PLY files as ASCII instead of binary little-endian.
    #[arg(long)]
    ply_ascii: bool,
    /// Also write sparse query tracks as CSV (query,u,v,frame,x,y,z,visibility).
    #[arg(long)]
    csv: Option<PathBuf>,
    /// Query points for --csv: a text file with one `u v` frame-0 pixel of the input per line.
    #[arg(long)]
    queries: Option<PathBuf>,
    /// Grid step for --csv without --queries (input pixels) and for --tapip3d (model pixels).
    #[arg(long)]
    grid: Option<usize>,
    /// Also draw track trails over the video: an animated .gif, or a folder of PNG frames.
    #[arg(long)]
    preview: Option<PathBuf>,
    /// Preview: grid step between points in model pixels (default: a 16th of the width).
    #[arg(long, default_value_t = 0)]
    preview_step: usize,
    /// Preview: enlargement of the frames (default: about 640 pixels across).
    #[arg(long, default_value_t = 0)]
    preview_scale: u32,
    /// Also write an interactive 3D viewer: one self-contained HTML file (open it in a browser).
    #[arg(long)]
    viewer: Option<PathBuf>,
    /// Viewer: embed every N-th frame-0 pixel in u and v (0: as many as keep the file small,
    /// 50,000 points for 12 frames; 1: all).
    #[arg(long, default_value_t = 0)]
    viewer_step: usize,
    /// The convention of the input extrinsics (DA3 writes w2c, ViPE c2w).
    #[arg(long, default_value = "w2c")]
    extrinsics: String,
    /// Model height (multiple of 16; default from the config, else 480).
    #[arg(long)]
    height: Option<usize>,
    /// Model width (multiple of 16; default from the config, else 832).
    #[arg(long)]
    width: Option<usize>,
    /// stretch (plain resize) or pad (aspect-preserving on a black canvas).
    #[arg(long)]
    resize: Option<String>,
    /// Use only N frames of the input (after --stride), like the official script.
    #[arg(long)]
    frames: Option<usize>,
    /// Take every S-th input frame.
    #[arg(long, default_value_t = 1)]
    stride: usize,
    /// Long videos: the interleave stride (clip o takes 0, o, o+s, ...).
    #[arg(long)]
    interleave_stride: Option<usize>,
    /// Long videos: the longest clip, frame 0 included (sets the stride automatically).
    #[arg(long, default_value_t = 12)]
    clip_frames: usize,
    /// Frames per VAE pass (0: planned from --max-memory, else as many as the device allows).
    #[arg(long, default_value_t = 0)]
    frame_batch: usize,
    /// Peak GPU memory budget, weights included (e.g. 4G, 3.5GB, 512M, or bytes): the VAE
    /// runs in the largest frame batch that fits; a clip that cannot fit fails before any GPU work.
    #[arg(long, value_parser = parse_size)]
    max_memory: Option<u64>,
    /// No progress bar, warnings or summary.
    #[arg(long)]
    quiet: bool,
}

fn main() {
    // Before any thread or Vulkan instance: Mesa's drivers complain without a runtime dir.
    trackcraft3r::ensure_runtime_dir();
    let cli = Cli::parse();
    let res = match cli.cmd {
        Cmd::Track(a) => track_cmd(*a),
        Cmd::NullContext { t5, output, text_len } => null_context_cmd(&t5, &output, text_len),
        Cmd::Inspect {
            files,
            config,
            height,
            width,
            frames,
            max_memory,
            weights,
            activations,
        } => commands::inspect(
            &files,
            config.as_deref(),
            height,
            width,
            frames,
            max_memory,
            weights.mode(),
            activations.storage(),
        ),
        Cmd::Metrics {
            input,
            output,
            align,
            seed,
            variant,
            focal,
        } => commands::metrics(&input, &output, align, seed, variant, focal.as_deref()),
        Cmd::Eval(a) => eval::run(*a),
        Cmd::Geometry(a) => geometry::run(*a),
        Cmd::Batch(a) => batch::run(*a),
        Cmd::Demo { output, device, viewer } => demo::demo_cmd(
            &output,
            match device {
                DeviceArg::Cpu => Device::Cpu,
                DeviceArg::Gpu => Device::default(),
            },
            viewer.as_deref(),
        ),
    };
    if let Err(e) = res {
        eprintln!("error: {e:#}");
        let partial = e.downcast_ref::<batch::PartialFailure>().is_some();
        std::process::exit(if partial { batch::EXIT_PARTIAL } else { 1 });
    }
}

impl ModelArgs {
    /// The model files, as recorded with batch results (a rerun with another model is noticed).
    pub(crate) fn label(&self) -> String {
        format!("{} + {}", self.base.display(), self.checkpoint.display())
    }
}

/// Load the model; `budget` (a `--max-memory`) decides `--weights auto` and is checked
/// before any weight reaches the device.
pub(crate) fn build_tracker(m: &ModelArgs, budget: Option<u64>) -> Result<Tracker> {
    let device = match m.device {
        DeviceArg::Cpu => Device::Cpu,
        DeviceArg::Gpu => Device::Gpu(gpu::gpu::GpuOptions {
            adapter: m.adapter.clone(),
            precision: match m.precision {
                PrecisionArg::Auto => gpu::gpu::Precision::Auto,
                PrecisionArg::F32 => gpu::gpu::Precision::F32,
                PrecisionArg::F16 => gpu::gpu::Precision::F16,
            },
            ..Default::default()
        }),
    };
    let mut b = Tracker::builder()
        .base(&m.base)
        .checkpoint(&m.checkpoint)
        .null_context(&m.null_context)
        .device(device);
    if let Some(c) = &m.config {
        b = b.config(c);
    }
    if let Some(mode) = m.weights.mode() {
        b = b.weights(mode);
    }
    if let Some(a) = m.activations.storage() {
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
    tracker
}

fn select_frames(clip: Clip, frames: Option<usize>, stride: usize) -> Result<Clip> {
    if stride == 0 {
        bail!("--stride must be at least 1");
    }
    if frames == Some(0) {
        bail!("--frames must be at least 1");
    }
    Ok(trackcraft3r::batch::select_frames(clip, frames, stride)?)
}

/// Fail before any GPU work when an output cannot be written where it was asked for.
fn check_output(p: &Path, what: &str, folder: bool) -> Result<()> {
    let parent = match p.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    };
    if !parent.is_dir() {
        bail!(
            "{what} {}: the folder {} does not exist; create it first",
            p.display(),
            parent.display()
        );
    }
    if folder && p.is_file() {
        bail!("{what} {} is a file; give a folder path", p.display());
    }
    if !folder && p.is_dir() {
        bail!("{what} {} is a folder; give a file path", p.display());
    }
    Ok(())
}

fn load_clip(a: &TrackArgs) -> Result<Clip> {
    let files = trackcraft3r::ClipFiles {
        depth: a.depth.clone(),
        intrinsics: a.intrinsics.clone(),
        extrinsics: a.extrinsics_file.clone(),
        convention: a.extrinsics.parse()?,
        depth_convention: a.depth_convention.parse()?,
        depth_scale: a.depth_scale,
    };
    if !(files.depth_scale.is_finite() && files.depth_scale > 0.0) {
        bail!("--depth-scale must be a positive number of metres per unit");
    }
    let (path, dir) = match (&a.input, &a.frames_dir) {
        (_, Some(d)) => (d, true),
        (Some(p), None) => (p, p.is_dir()),
        (None, None) => bail!("no input: give --input clip.npz, or --frames-dir DIR with --depth and --intrinsics"),
    };
    if !path.exists() {
        bail!("input {} does not exist", path.display());
    }
    Ok(if dir {
        Clip::from_frames_dir(path, &files).with_context(|| format!("input frames {}", path.display()))?
    } else {
        Clip::from_npz_with(path, &files).with_context(|| format!("input {}", path.display()))?
    })
}

fn track_cmd(a: TrackArgs) -> Result<()> {
    let t_start = Instant::now();
    let resize = a
        .resize
        .as_deref()
        .map(str::parse::<track::resize::ResizeMode>)
        .transpose()
        .map_err(|e| anyhow::anyhow!("--resize: {e:?}"))?;
    let outputs = [
        (&a.output, "--output", false),
        (&a.tapip3d, "--tapip3d", false),
        (&a.exr_dir, "--exr-dir", true),
        (&a.ply_dir, "--ply-dir", true),
        (&a.csv, "--csv", false),
        (&a.viewer, "--viewer", false),
    ];
    if outputs.iter().all(|(p, ..)| p.is_none()) && a.preview.is_none() {
        bail!(
            "nothing to write: give --output tracks.npz and/or --tapip3d, --exr-dir, --ply-dir, --csv, --preview, --viewer"
        );
    }
    for (p, what, folder) in outputs {
        if let Some(p) = p {
            check_output(p, what, folder)?;
        }
    }
    if let Some(p) = &a.preview {
        let gif = p.extension().is_some_and(|e| e.eq_ignore_ascii_case("gif"));
        check_output(p, "--preview", !gif)?;
    }
    if a.csv.is_some() && a.queries.is_none() && a.grid.is_none() {
        bail!("--csv needs query points: --queries FILE (one `u v` per line) or --grid STEP");
    }
    if a.grid == Some(0) {
        bail!("--grid must be at least 1 pixel");
    }
    let queries = a
        .queries
        .as_deref()
        .map(trackcraft3r::export::read_queries)
        .transpose()?;

    let clip = load_clip(&a)?;
    let clip = select_frames(clip, a.frames, a.stride)?;
    let query_uv: Option<Vec<(f64, f64)>> = match (queries, a.grid) {
        (Some(q), _) => Some(q),
        (None, Some(s)) if a.csv.is_some() => Some(
            trackcraft3r::export::grid_pixels(clip.width, clip.height, s)
                .into_iter()
                .map(|(u, v)| (u as f64, v as f64))
                .collect(),
        ),
        _ => None,
    };
    if let Some(q) = &query_uv {
        let (w, h) = (clip.width as f64, clip.height as f64);
        if let Some((i, (u, v))) = q
            .iter()
            .enumerate()
            .find(|(_, &(u, v))| !(u > -0.5 && v > -0.5 && u < w - 0.5 && v < h - 0.5))
        {
            bail!(
                "query {i} (u {u}, v {v}) lies outside the {}x{} input frames",
                clip.width,
                clip.height
            );
        }
    }
    let show = !a.quiet && std::io::stderr().is_terminal();
    if !a.quiet {
        for w in &clip.warnings {
            eprintln!("warning: {w}");
        }
    }
    let t_input = t_start.elapsed();
    let tracker = build_tracker(&a.model, a.max_memory)?;
    let mode = resize.unwrap_or(tracker.settings().resize_mode);
    let bar = show.then(|| {
        let b = indicatif::ProgressBar::new(1);
        b.set_style(indicatif::ProgressStyle::with_template("{spinner} clips {pos}/{len} [{elapsed}] {msg}").unwrap());
        b
    });
    let progress: Option<trackcraft3r::ProgressFn> = bar.clone().map(|b| {
        Arc::new(move |done: usize, total: usize| {
            b.set_length(total as u64);
            b.set_position(done as u64);
        }) as _
    });
    let opts = TrackOptions {
        height: a.height,
        width: a.width,
        resize: Some(mode),
        interleave_stride: a.interleave_stride,
        clip_frames: a.clip_frames,
        frame_batch: a.frame_batch,
        max_memory: a.max_memory,
        progress,
        ..Default::default()
    };
    let tracks = tracker.track(&clip, &opts)?;
    if let Some(b) = bar {
        b.finish_and_clear();
    }

    let t_write = Instant::now();
    let mut written: Vec<String> = Vec::new();
    if let Some(p) = &a.output {
        write_tracks_npz(p, &tracks)?;
        written.push(p.display().to_string());
    }
    if let Some(p) = &a.tapip3d {
        let step = a.grid.unwrap_or((tracks.width / 32).max(1));
        let uv = trackcraft3r::export::grid_pixels(tracks.width, tracks.height, step);
        let depth = trackcraft3r::export::model_depth(&clip, &tracks, mode);
        trackcraft3r::export::write_tapip3d(p, &tracks, &depth, &uv)
            .with_context(|| format!("writing {}", p.display()))?;
        written.push(p.display().to_string());
    }
    if let Some(p) = &a.exr_dir {
        trackcraft3r::export::write_exr_dir(p, &tracks).with_context(|| format!("writing {}", p.display()))?;
        written.push(format!("{}/", p.display()));
    }
    if let Some(p) = &a.ply_dir {
        let f = if a.ply_ascii {
            io::ply::PlyFormat::Ascii
        } else {
            io::ply::PlyFormat::BinaryLittleEndian
        };
        trackcraft3r::export::write_ply_dir(p, &tracks, f, 0.5).with_context(|| format!("writing {}", p.display()))?;
        written.push(format!("{}/", p.display()));
    }
    if let (Some(p), Some(q)) = (&a.csv, &query_uv) {
        let q = trackcraft3r::export::map_queries(q, (clip.height, clip.width), &tracks, mode)?;
        trackcraft3r::export::write_csv(p, &tracks, &q).with_context(|| format!("writing {}", p.display()))?;
        written.push(p.display().to_string());
    }
    if let Some(p) = &a.preview {
        let frames = trackcraft3r::export::render_preview(
            &tracks,
            &trackcraft3r::export::PreviewOptions {
                step: a.preview_step,
                scale: a.preview_scale,
                ..Default::default()
            },
        );
        trackcraft3r::export::write_preview(p, &frames, 100).with_context(|| format!("writing {}", p.display()))?;
        written.push(p.display().to_string());
    }
    if let Some(p) = &a.viewer {
        let opts = trackcraft3r::viewer::ViewerOptions {
            step: (a.viewer_step > 0).then_some(a.viewer_step),
            title: format!("trackcraft3r: {}", input_name(&a)),
            ..Default::default()
        };
        trackcraft3r::viewer::write_viewer(p, &tracks, &opts).with_context(|| format!("writing {}", p.display()))?;
        written.push(p.display().to_string());
    }
    let t_write = t_write.elapsed();
    if !a.quiet {
        let (mut dev, _, _) = tracker.device_info();
        if let Some((family, precision)) = tracker.kernels() {
            dev = format!("{dev} ({family:?} kernels, {precision:?})");
        }
        dev = format!("{dev}, {} DiT activations", tracker.activations());
        eprintln!(
            "tracked {} frames ({}x{} -> model {}x{}) in {} clip(s) on {dev}\n  load: input {:.2}s, model {:.2}s | preprocess+track {:.2}s | write {:.2}s | peak device memory {:.1} MiB\n  wrote {}",
            tracks.frames,
            clip.width,
            clip.height,
            tracks.width,
            tracks.height,
            tracks.runs.len(),
            t_input.as_secs_f64(),
            tracker.load_time().as_secs_f64(),
            tracks.elapsed.as_secs_f64(),
            t_write.as_secs_f64(),
            tracks.peak_memory as f64 / (1 << 20) as f64,
            written.join(", ")
        );
    }
    Ok(())
}

/// The input's file or folder name, for titles.
fn input_name(a: &TrackArgs) -> String {
    a.frames_dir
        .as_ref()
        .or(a.input.as_ref())
        .and_then(|p| p.file_name())
        .map_or_else(|| "tracks".into(), |n| n.to_string_lossy().into_owned())
}

/// The official output keys plus visibility, the cameras and the frame indices.
pub(crate) fn write_tracks_npz(path: &Path, t: &Tracks) -> Result<()> {
    trackcraft3r::export::write_tracks_npz(path, t).with_context(|| format!("writing {}", path.display()))
}

fn null_context_cmd(t5: &Path, output: &Path, text_len: usize) -> Result<()> {
    if text_len == 0 {
        bail!("--text-len must be at least 1");
    }
    let (data, shape) = model::t5::null_context_from_pth(t5, text_len)
        .with_context(|| format!("running the umT5 encoder from {}", t5.display()))?;
    model::t5::write_null_context(output, &data, shape).with_context(|| format!("writing {}", output.display()))?;
    eprintln!(
        "wrote null_context [{}, {}] -> {}",
        shape[0],
        shape[1],
        output.display()
    );
    Ok(())
}

/// A byte count: a number with an optional K/M/G/T suffix (powers of 1000, or of 1024 with
/// `Ki`/`Mi`/`Gi`/`Ti`), an optional trailing `B`.
fn parse_size(s: &str) -> Result<u64, String> {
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
