//! `trackcraft3r`: dense 3D tracking from the command line.

use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use anyhow::{bail, Context, Result};
use clap::{Args, Parser, Subcommand, ValueEnum};
use trackcraft3r::internals::{gpu, io, model, track};
use trackcraft3r::{Clip, Device, Extrinsics, TrackOptions, Tracker, Tracks};

mod commands;
mod demo;
mod eval;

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
    },
    /// Track the embedded demo clip with the embedded trained model; write tracks.npz and
    /// preview.gif and print the clip's metrics next to two trivial baselines.
    Demo {
        /// Output folder.
        #[arg(long, default_value = "trackcraft3r-demo")]
        output: PathBuf,
        /// Where to run: a GPU through wgpu, or the (slow) CPU reference.
        #[arg(long, value_enum, default_value_t = DeviceArg::Gpu)]
        device: DeviceArg,
    },
    /// Track and score every WorldTrack / TAPVid-3D clip NPZ of a folder (official protocol).
    Eval(Box<eval::EvalArgs>),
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
    },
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

#[derive(Clone, Copy, ValueEnum, PartialEq)]
enum DeviceArg {
    Gpu,
    Cpu,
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
}

#[derive(Args)]
struct TrackArgs {
    #[command(flatten)]
    model: ModelArgs,
    /// Input NPZ: `rgb` (T,H,W,3) uint8 or `images_jpeg_bytes`, plus `depth_map`,
    /// `fx_fy_cx_cy`, `extrinsics_w2c`.
    #[arg(long)]
    input: PathBuf,
    /// Output NPZ (track_map, visibility, recon_map, rgb, intrinsics, extrinsics_w2c, frame_indices).
    #[arg(long)]
    output: PathBuf,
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
    /// Frames per VAE pass (0: as many as the device allows).
    #[arg(long, default_value_t = 0)]
    frame_batch: usize,
    /// No progress bar or summary.
    #[arg(long)]
    quiet: bool,
}

fn main() {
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
        } => commands::inspect(&files, config.as_deref(), height, width, frames),
        Cmd::Metrics {
            input,
            output,
            align,
            seed,
        } => commands::metrics(&input, &output, align, seed),
        Cmd::Eval(a) => eval::run(*a),
        Cmd::Demo { output, device } => demo::demo_cmd(
            &output,
            match device {
                DeviceArg::Cpu => Device::Cpu,
                DeviceArg::Gpu => Device::default(),
            },
        ),
    };
    if let Err(e) = res {
        eprintln!("error: {e:#}");
        std::process::exit(1);
    }
}

pub(crate) fn build_tracker(m: &ModelArgs) -> Result<Tracker> {
    let device = match m.device {
        DeviceArg::Cpu => Device::Cpu,
        DeviceArg::Gpu => Device::Gpu(gpu::gpu::GpuOptions {
            adapter: m.adapter.clone(),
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
    b.build().context("loading the model")
}

fn select_frames(clip: Clip, frames: Option<usize>, stride: usize) -> Result<Clip> {
    if stride == 0 {
        bail!("--stride must be at least 1");
    }
    let mut idx: Vec<usize> = (0..clip.frames).step_by(stride).collect();
    if let Some(n) = frames {
        if n == 0 {
            bail!("--frames must be at least 1");
        }
        idx.truncate(n);
    }
    if idx.len() == clip.frames {
        return Ok(clip);
    }
    let (h, w) = (clip.height, clip.width);
    let hw = h * w;
    let rgb = idx
        .iter()
        .flat_map(|&f| clip.rgb[f * hw * 3..(f + 1) * hw * 3].iter().copied())
        .collect();
    let depth = idx
        .iter()
        .flat_map(|&f| clip.depth[f * hw..(f + 1) * hw].iter().copied())
        .collect();
    let ext = idx.iter().map(|&f| clip.w2c[f]).collect();
    Ok(Clip::new(
        rgb,
        [idx.len(), h, w],
        depth,
        clip.intrinsics,
        ext,
        Extrinsics::WorldToCamera,
    )?)
}

fn track_cmd(a: TrackArgs) -> Result<()> {
    let convention: Extrinsics = a.extrinsics.parse()?;
    let resize = a
        .resize
        .as_deref()
        .map(str::parse::<track::resize::ResizeMode>)
        .transpose()
        .map_err(|e| anyhow::anyhow!("--resize: {e:?}"))?;
    let arrays = io::npz::read_npz(&a.input).with_context(|| format!("reading {}", a.input.display()))?;
    let clip = Clip::from_arrays(&arrays, convention).with_context(|| format!("input {}", a.input.display()))?;
    let clip = select_frames(clip, a.frames, a.stride)?;
    let show = !a.quiet && std::io::stderr().is_terminal();
    for w in &clip.warnings {
        eprintln!("warning: {w}");
    }
    let tracker = build_tracker(&a.model)?;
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
        resize,
        interleave_stride: a.interleave_stride,
        clip_frames: a.clip_frames,
        frame_batch: a.frame_batch,
        progress,
        ..Default::default()
    };
    let tracks = tracker.track(&clip, &opts)?;
    if let Some(b) = bar {
        b.finish_and_clear();
    }
    write_tracks_npz(&a.output, &tracks)?;
    if !a.quiet {
        let (dev, _, _) = tracker.device_info();
        eprintln!(
            "tracked {} frames of {}x{} in {} clip(s) on {dev}: load {:.2}s, track {:.2}s, peak tensor memory {:.1} MiB -> {}",
            tracks.frames,
            tracks.height,
            tracks.width,
            tracks.runs.len(),
            tracker.load_time().as_secs_f64(),
            tracks.elapsed.as_secs_f64(),
            tracks.peak_memory as f64 / (1 << 20) as f64,
            a.output.display()
        );
    }
    Ok(())
}

fn f32_array(shape: Vec<usize>, v: &[f32]) -> io::npy::Array {
    io::npy::Array {
        shape,
        data: io::npy::ArrayData::F32(v.to_vec()),
    }
}

/// The official output keys plus visibility, the cameras and the frame indices.
pub(crate) fn write_tracks_npz(path: &Path, t: &Tracks) -> Result<()> {
    let (n, h, w) = (t.frames, t.height, t.width);
    let ext: Vec<f64> = t.w2c.iter().flat_map(|m| m.iter().flatten().copied()).collect();
    let arrays = [
        ("track_map", f32_array(vec![n, h, w, 3], &t.track_map)),
        ("visibility", f32_array(vec![n, h, w], &t.visibility)),
        ("recon_map", f32_array(vec![n, h, w, 3], &t.recon_map)),
        (
            "rgb",
            io::npy::Array {
                shape: vec![n, h, w, 3],
                data: io::npy::ArrayData::U8(t.rgb.clone()),
            },
        ),
        (
            "fx_fy_cx_cy",
            io::npy::Array {
                shape: vec![4],
                data: io::npy::ArrayData::F64(t.intrinsics.to_vec()),
            },
        ),
        (
            "extrinsics_w2c",
            io::npy::Array {
                shape: vec![n, 4, 4],
                data: io::npy::ArrayData::F64(ext),
            },
        ),
        (
            "frame_indices",
            io::npy::Array {
                shape: vec![n],
                data: io::npy::ArrayData::I64((0..n as i64).collect()),
            },
        ),
    ];
    let refs: Vec<(&str, &io::npy::Array)> = arrays.iter().map(|(k, a)| (*k, a)).collect();
    io::npz::write_npz(path, &refs, io::npz::NpzCompression::Stored)
        .with_context(|| format!("writing {}", path.display()))?;
    Ok(())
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
