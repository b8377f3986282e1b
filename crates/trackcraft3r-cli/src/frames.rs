//! `trackcraft3r frames`: a video's selected frames written as a folder of PNGs (what
//! `--frames-dir` reads), atomically: into a temporary folder beside the output, renamed
//! into place when every frame is written.

use std::io::IsTerminal;
use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use clap::Args;
use trackcraft3r::internals::io;
use trackcraft3r::internals::io::video::{open_video, VideoOptions};

/// The arguments of `trackcraft3r frames`.
#[derive(Args)]
pub(crate) struct FramesArgs {
    /// The video: H.264 MP4/MOV (decoded natively), or any format ffmpeg reads (with ffmpeg installed).
    #[arg(long)]
    input: PathBuf,
    /// The folder to create, holding 00000.png, 00001.png, ...
    #[arg(long)]
    output: PathBuf,
    /// Replace the output folder if it exists.
    #[arg(long)]
    force: bool,
    /// Skip this many frames (of the --fps sequence when given).
    #[arg(long, default_value_t = 0)]
    start: usize,
    /// Write at most N frames (after --stride; default: all).
    #[arg(long)]
    max_frames: Option<usize>,
    /// Take every S-th frame.
    #[arg(long, default_value_t = 1)]
    stride: usize,
    /// Resample to this frame rate first (each target time takes the nearest frame).
    #[arg(long)]
    fps: Option<f64>,
    /// The ffmpeg program for codecs other than H.264 (default: ffmpeg on PATH).
    #[arg(long)]
    ffmpeg: Option<PathBuf>,
    /// No progress bar or summary.
    #[arg(long)]
    quiet: bool,
}

/// Removes a folder on drop unless disarmed.
struct DirGuard(Option<PathBuf>);
impl Drop for DirGuard {
    fn drop(&mut self) {
        if let Some(p) = self.0.take() {
            let _ = std::fs::remove_dir_all(p);
        }
    }
}

fn sibling(out: &Path, tag: &str) -> Result<PathBuf> {
    let name = out
        .file_name()
        .with_context(|| format!("--output {} has no folder name", out.display()))?;
    Ok(out.with_file_name(format!(".{}.{tag}-{}", name.to_string_lossy(), std::process::id())))
}

pub(crate) fn run(a: FramesArgs) -> Result<()> {
    let out = &a.output;
    let parent = match out.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    };
    if !parent.is_dir() {
        bail!(
            "--output {}: the folder {} does not exist; create it first",
            out.display(),
            parent.display()
        );
    }
    if out.exists() && !a.force {
        bail!("--output {} exists; give --force to replace it", out.display());
    }
    if out.is_file() {
        bail!("--output {} is a file; give a folder path", out.display());
    }
    let opts = VideoOptions {
        start: a.start,
        max_frames: a.max_frames,
        stride: a.stride,
        fps: a.fps,
        ffmpeg: a.ffmpeg.clone(),
    };
    let mut reader = open_video(&a.input, &opts)?;
    let info = reader.info().clone();
    let total = info.indices.len();

    let tmp = sibling(out, "tmp")?;
    std::fs::create_dir(&tmp).with_context(|| format!("creating {}", tmp.display()))?;
    let mut guard = DirGuard(Some(tmp.clone()));
    let bar = (!a.quiet && std::io::stderr().is_terminal()).then(|| {
        let b = indicatif::ProgressBar::new(total as u64);
        b.set_style(
            indicatif::ProgressStyle::with_template("{spinner} frames {pos}/{len} [{elapsed}<{eta}]")
                .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
        );
        b
    });
    let mut n = 0;
    while let Some(f) = reader.next_frame()? {
        let png = io::image::encode_png_rgb8(&f.image)?;
        let p = tmp.join(format!("{n:05}.png"));
        std::fs::write(&p, png).with_context(|| format!("writing {}", p.display()))?;
        n += 1;
        if let Some(b) = &bar {
            b.set_position(n as u64);
        }
    }
    if let Some(b) = bar {
        b.finish_and_clear();
    }
    // Commit: move any old folder aside, rename the new one into place, then drop the old.
    let old = out.exists().then(|| sibling(out, "old")).transpose()?;
    if let Some(old) = &old {
        std::fs::rename(out, old).with_context(|| format!("moving the old {} aside", out.display()))?;
    }
    if let Err(e) = std::fs::rename(&tmp, out) {
        if let Some(old) = &old {
            let _ = std::fs::rename(old, out);
        }
        return Err(e).with_context(|| format!("renaming {} to {}", tmp.display(), out.display()));
    }
    guard.0 = None;
    if let Some(old) = old {
        let _ = std::fs::remove_dir_all(old);
    }
    if !a.quiet {
        eprintln!(
            "wrote {n} frames ({}x{}, {} decoded {}, {} of {} in the file{}) to {}/",
            info.width,
            info.height,
            info.codec,
            match info.decoder {
                io::video::Decoder::Native => "natively",
                io::video::Decoder::Ffmpeg => "by ffmpeg",
            },
            total,
            info.frames,
            if info.rotation != 0 {
                format!(", rotated {} degrees", info.rotation)
            } else {
                String::new()
            },
            out.display()
        );
    }
    Ok(())
}
