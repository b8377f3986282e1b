//! `trackcraft3r geometry`: depth and cameras of a video's frames with Depth Anything 3 on the
//! same runtime, written as TrackCraft3R's official `scripts/preprocess_da3.py` writes them
//! (`depth.npy`, `extrinsics.npy`, `intrinsics.npy`, plus `conf.npy`), ready for `track`
//! (`--depth`, `--extrinsics-file`, `--intrinsics`) and for the official `build_user_npz.py`.

use std::io::IsTerminal;
use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, Result};
use clap::Args;
use trackcraft3r::geometry::{self, Geometry};
use trackcraft3r::internals::gpu;
use trackcraft3r::Device;

use crate::DeviceArg;

#[derive(Args)]
pub(crate) struct GeometryArgs {
    /// DA3 model folder: config.json + model.safetensors as the Hub publishes them (any
    /// released preset with cameras; DA3NESTED-GIANT-LARGE is TrackCraft3R's default).
    #[arg(long)]
    da3: PathBuf,
    /// Frames: a folder of PNG/JPEG images (sorted by name, numbers compared as numbers), or
    /// a clip NPZ (`rgb` (T,H,W,3) uint8 or `images_jpeg_bytes`).
    #[arg(long)]
    input: PathBuf,
    /// Output folder (created or replaced atomically): depth.npy (T,H,W) z-depth,
    /// extrinsics.npy (T,4,4) world-to-camera, intrinsics.npy (T,3,3), conf.npy (T,H,W), all
    /// f32 at the frames' resolution.
    #[arg(long)]
    output: PathBuf,
    /// The longest side DA3 processes (multiples of 14 after rounding; the official default).
    #[arg(long, default_value_t = 504)]
    process_res: usize,
    /// Where to run: a GPU through wgpu, or the (slow) CPU reference.
    #[arg(long, value_enum, default_value_t = DeviceArg::Gpu)]
    device: DeviceArg,
    /// Pick the GPU adapter whose name contains this (also TRACKCRAFT3R_ADAPTER).
    #[arg(long)]
    adapter: Option<String>,
    /// Enlarge small frames with a model of the x86-64 OpenCV wheels' IPP cubic (what the
    /// official script gets there) instead of OpenCV's own, bit-exact cubic.
    #[arg(long)]
    ipp_cubic: bool,
    /// No progress messages.
    #[arg(long)]
    quiet: bool,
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
    let bar = spinner(!a.quiet && std::io::stderr().is_terminal());
    let step = |m: &str| {
        if let Some(b) = &bar {
            b.set_message(m.to_string());
        }
    };
    step("reading frames");
    let (rgb, t, h, w) =
        geometry::read_frames(&a.input).with_context(|| format!("reading the frames of {}", a.input.display()))?;
    step("loading DA3");
    let device = match a.device {
        DeviceArg::Cpu => Device::Cpu,
        DeviceArg::Gpu => Device::Gpu(gpu::gpu::GpuOptions {
            adapter: a.adapter.clone(),
            ..Default::default()
        }),
    };
    let model = Geometry::builder()
        .da3(&a.da3)
        .device(device)
        .process_res(a.process_res)
        .ipp_cubic(a.ipp_cubic)
        .build()
        .with_context(|| format!("loading DA3 from {}", a.da3.display()))?;
    let (ph, pw) = model.process_size(h, w)?;
    step(&format!(
        "DA3 {} on {t} views at {ph}x{pw} ({})",
        model.model_name(),
        model.device_name()
    ));
    let out = model.estimate(&rgb, t, h, w).context("estimating depth and cameras")?;
    step("writing");
    let files = out
        .save(&a.output)
        .with_context(|| format!("writing {}", a.output.display()))?;
    if let Some(b) = bar {
        b.finish_and_clear();
    }
    println!(
        "geometry: {} on {}, {t} views, {w}x{h} (processed {pw}x{ph}), load {:.2}s, estimate {:.2}s, total {:.2}s, peak device memory {:.1} MiB",
        model.model_name(),
        model.device_name(),
        model.load_time().as_secs_f64(),
        out.elapsed.as_secs_f64(),
        start.elapsed().as_secs_f64(),
        out.peak_memory as f64 / (1u64 << 20) as f64,
    );
    let names: Vec<String> = files
        .iter()
        .filter_map(|f| f.file_name().map(|n| n.to_string_lossy().into_owned()))
        .collect();
    println!("  wrote {} into {}", names.join(", "), a.output.display());
    Ok(())
}
