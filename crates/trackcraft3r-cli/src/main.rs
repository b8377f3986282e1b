//! `trackcraft3r`: dense 3D tracking from the command line.

use std::path::PathBuf;

use clap::{Parser, Subcommand};
use trackcraft3r::Device;

use crate::args::DeviceArg;

mod args;
mod batch;
mod commands;
mod demo;
mod eval;
mod frames;
mod geometry;
mod hub;
mod report;
mod track;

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
    Track(Box<track::TrackArgs>),
    /// Make the null text context from the released umT5 encoder (.pth), once.
    NullContext {
        /// The umT5 encoder: models_t5_umt5-xxl-enc-bf16.pth, a folder holding it, or a Hub
        /// reference (default: Wan-AI/Wan2.1-T2V-1.3B's).
        #[arg(long, default_value = "Wan-AI/Wan2.1-T2V-1.3B:models_t5_umt5-xxl-enc-bf16.pth")]
        t5: String,
        /// Find a Hub file in the Hugging Face cache only, never download.
        #[arg(long)]
        offline: bool,
        #[arg(long)]
        output: PathBuf,
        /// Rows of the context (the official text length is 512).
        #[arg(long, default_value_t = 512)]
        text_len: usize,
    },
    /// Show what checkpoint files hold, the config they imply and the memory the model takes.
    Inspect(commands::InspectArgs),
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
    Metrics(commands::MetricsArgs),
    /// List the model files in the Hugging Face cache: repo, revision, file, size, dtype.
    Models(hub::ModelsArgs),
    /// Download a Hub repository (or the files matching --include) into the Hugging Face cache.
    Download(hub::DownloadArgs),
    /// Write a video's frames (H.264 MP4 natively, other codecs through ffmpeg) as a folder
    /// of PNGs, in display order with the rotation applied: --start, --max-frames, --stride, --fps.
    Frames(Box<frames::FramesArgs>),
}

fn main() {
    // Before any thread or Vulkan instance: Mesa's drivers complain without a runtime dir.
    trackcraft3r::ensure_runtime_dir();
    let cli = Cli::parse();
    let res = match cli.cmd {
        Cmd::Track(a) => track::run(*a),
        Cmd::NullContext {
            t5,
            offline,
            output,
            text_len,
        } => commands::null_context(&t5, offline, &output, text_len),
        Cmd::Inspect(a) => commands::inspect(&a),
        Cmd::Metrics(a) => commands::metrics(&a),
        Cmd::Eval(a) => eval::run(*a),
        Cmd::Geometry(a) => geometry::run(*a),
        Cmd::Batch(a) => batch::run(*a),
        Cmd::Models(a) => hub::models(a),
        Cmd::Download(a) => hub::download(a),
        Cmd::Frames(a) => frames::run(*a),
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
        let partial = e.downcast_ref::<report::PartialFailure>().is_some();
        std::process::exit(if partial { report::EXIT_PARTIAL } else { 1 });
    }
}
