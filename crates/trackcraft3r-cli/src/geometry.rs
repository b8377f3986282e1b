//! `trackcraft3r geometry`: depth and cameras of a video's frames with Depth Anything 3 on the
//! same runtime, written as TrackCraft3R's official `scripts/preprocess_da3.py` writes them
//! (`depth.npy`, `extrinsics.npy`, `intrinsics.npy`, plus `conf.npy`), ready for `track`
//! (`--depth`, `--extrinsics-file`, `--intrinsics`) and for the official `build_user_npz.py`,
//! or (`--clip-npz`) the tracker's input NPZ that script builds from them.

use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{bail, Context, Result};
use clap::Args;
use trackcraft3r::geometry;

use crate::args::{device_of, estimate_geometry, Da3Args, DeviceArg, PrecisionArg, VideoArgs};

#[derive(Args)]
pub(crate) struct GeometryArgs {
    #[command(flatten)]
    da3: Da3Args,
    /// Frames: a video (H.264 MP4 natively, other formats through ffmpeg), a folder of PNG/JPEG
    /// images (sorted by name, numbers compared as numbers), or a clip NPZ (`rgb` (T,H,W,3)
    /// uint8 or `images_jpeg_bytes`).
    #[arg(long)]
    input: PathBuf,
    /// Output folder (created or replaced atomically): depth.npy (T,H,W) z-depth,
    /// extrinsics.npy (T,4,4) world-to-camera, intrinsics.npy (T,3,3), conf.npy (T,H,W), all
    /// f32 at the frames' resolution.
    #[arg(long)]
    output: Option<PathBuf>,
    /// Also (or instead) write the tracker's input NPZ as the official build_user_npz.py
    /// builds it from these arrays (rgb, depth_map, fx_fy_cx_cy of frame 0, extrinsics_w2c
    /// normalized to frame 0), for `track --input`.
    #[arg(long)]
    clip_npz: Option<PathBuf>,
    /// Use at most N frames (after --stride; default: all).
    #[arg(long)]
    max_frames: Option<usize>,
    /// Take every S-th frame (default 1: every frame).
    #[arg(long)]
    stride: Option<usize>,
    #[command(flatten)]
    video: VideoArgs,
    /// Find a Hub model in the Hugging Face cache only, never download (also HF_HUB_OFFLINE=1).
    #[arg(long)]
    offline: bool,
    /// Where to run: a GPU through wgpu, or the (slow) CPU reference.
    #[arg(long, value_enum, default_value_t = DeviceArg::Gpu)]
    device: DeviceArg,
    /// Pick the GPU adapter whose name contains this (also TRACKCRAFT3R_ADAPTER).
    #[arg(long)]
    adapter: Option<String>,
    /// No progress messages (the summary on stdout stays).
    #[arg(long)]
    quiet: bool,
    /// Peak device memory budget, weights included (e.g. 4G, 512M, or bytes): frames that do
    /// not fit one pass run as aligned chunks of the most that fit (planned before any GPU work).
    #[arg(long, value_parser = crate::args::parse_size)]
    max_memory: Option<u64>,
}

/// The frames of `input` as `track` and `geometry` choose them (see
/// [`geometry::read_frames_with`]): --start and --fps, then every `stride`-th frame, at most
/// `frames`.
pub(crate) fn read_selected_frames(
    input: &Path,
    video: &VideoArgs,
    frames: Option<usize>,
    stride: Option<usize>,
) -> Result<(Vec<u8>, usize, usize, usize)> {
    for (v, flag) in [(frames, "--frames / --max-frames"), (stride, "--stride")] {
        if v == Some(0) {
            bail!("{flag} must be at least 1");
        }
    }
    geometry::read_frames_with(input, &video.options(frames, stride)?)
        .with_context(|| format!("reading the frames of {}", input.display()))
}

/// A spinner on stderr when it is a terminal.
fn spinner(show: bool) -> Option<indicatif::ProgressBar> {
    show.then(|| {
        let b = indicatif::ProgressBar::new_spinner();
        b.set_style(
            indicatif::ProgressStyle::with_template("{spinner} {msg} [{elapsed}]")
                .unwrap_or_else(|_| indicatif::ProgressStyle::default_spinner()),
        );
        b.enable_steady_tick(std::time::Duration::from_millis(120));
        b
    })
}

pub(crate) fn run(a: GeometryArgs) -> Result<()> {
    let start = Instant::now();
    if a.output.is_none() && a.clip_npz.is_none() {
        bail!("nothing to write: give --output DIR (the official arrays) and/or --clip-npz FILE (the tracker's input)");
    }
    if let Some(p) = &a.clip_npz {
        crate::track::check_output(p, "--clip-npz", false)?;
    }
    let bar = spinner(!a.quiet && std::io::stderr().is_terminal());
    let step = |m: &str| {
        if let Some(b) = &bar {
            b.set_message(m.to_string());
        }
    };
    step("reading frames");
    let (rgb, t, h, w) = read_selected_frames(&a.input, &a.video, a.max_frames, a.stride)?;
    step("loading DA3 and estimating depth and cameras");
    let device = device_of(a.device, a.adapter.clone(), PrecisionArg::Auto);
    let reference = a
        .da3
        .da3
        .clone()
        .unwrap_or_else(|| trackcraft3r::models::DA3_REPO.to_string());
    let (model, out) = estimate_geometry(
        &a.da3,
        &reference,
        device,
        a.offline,
        (&rgb, t, h, w),
        a.max_memory,
        true,
    )?;
    let (ph, pw) = out.process_size;
    step("writing");
    let mut names: Vec<String> = Vec::new();
    if let Some(dir) = &a.output {
        let files = out.save(dir).with_context(|| format!("writing {}", dir.display()))?;
        names.extend(files.iter().map(|f| f.display().to_string()));
    }
    if let Some(p) = &a.clip_npz {
        let clip = out
            .to_clip(rgb)
            .context("building the tracker's clip from the geometry")?;
        trackcraft3r::export::write_clip_npz(p, &clip).with_context(|| format!("writing {}", p.display()))?;
        names.push(p.display().to_string());
    }
    if let Some(b) = bar {
        b.finish_and_clear();
    }
    let mib = |b: u64| b as f64 / (1u64 << 20) as f64;
    let passes = match out.passes.chunks.len() {
        1 => String::new(),
        n => format!(" in {n} chunks of {}", out.passes.chunks[0].len()),
    };
    println!(
        "geometry: {} on {}, {t} views{passes}, {w}x{h} (processed {pw}x{ph}), load {:.2}s, estimate {:.2}s, total {:.2}s, peak device memory {:.1} MiB (planned {:.1} MiB)",
        model.model_name(),
        model.device_name(),
        model.load_time().as_secs_f64(),
        out.elapsed.as_secs_f64(),
        start.elapsed().as_secs_f64(),
        mib(out.peak_memory),
        mib(out.passes.plan.peak()),
    );
    println!("  wrote {}", names.join(", "));
    Ok(())
}
