//! `trackcraft3r batch`: many clips through one loaded model, resumable, and the progress and
//! exit-status machinery `eval` shares.
//!
//! The per-clip work is the library's [`trackcraft3r::batch::run_job`] (the same call the
//! Python `trackcraft3r.ray` workers make): read the clip, track it, write `tracks.npz` and
//! the exporters into a temporary folder, `done.json` last, rename the folder to
//! `<output>/<name>/`. A rerun skips the clips whose `done.json` is there; `--force` redoes
//! them. Failed clips are listed with their errors in `failures.jsonl` and do not stop the
//! batch; `summary.json` has the totals (done, skipped, failed, seconds per clip).
//!
//! Exit status: 0 when every clip is done (now or by an earlier run), 2 when some clips
//! failed ([`PartialFailure`]), 1 for an error that stopped the batch (bad arguments, no
//! clips, a model that does not load, an output folder that cannot be written).

use std::io::IsTerminal;
use std::path::PathBuf;
use std::time::Instant;

use anyhow::{bail, Context, Result};
use clap::Args;
use trackcraft3r::batch::{self, Exports, JobOptions, Record, Settings, Status, Summary};
use trackcraft3r::internals::io::ply::PlyFormat;
use trackcraft3r::internals::track::resize::ResizeMode;

use crate::{AlignArg, ModelArgs, VariantArg};

/// Exit status of a run in which some clips failed and the others were done.
pub(crate) const EXIT_PARTIAL: i32 = 2;

/// Some clips failed (their errors are in the failures file); the rest were done.
#[derive(Debug)]
pub(crate) struct PartialFailure {
    pub failed: usize,
    pub total: usize,
    pub listed_in: PathBuf,
}

impl std::fmt::Display for PartialFailure {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{} of {} clips failed (listed in {})",
            self.failed,
            self.total,
            self.listed_in.display()
        )
    }
}

impl std::error::Error for PartialFailure {}

#[derive(Args)]
pub(crate) struct BatchArgs {
    #[command(flatten)]
    model: ModelArgs,
    /// A folder of clip NPZs and/or frame folders (each with depth.npy, intrinsics.json,
    /// extrinsics.npy inside), or a JSON Lines manifest (one clip per line with its files and
    /// options; see docs/ray.md).
    #[arg(long)]
    input: PathBuf,
    /// Output folder: <name>/tracks.npz (+ exporters, done.json) per clip, summary.json,
    /// failures.jsonl. Created if missing.
    #[arg(long)]
    output: PathBuf,
    /// Use only N frames of each clip (after --stride), unless its manifest line says.
    #[arg(long)]
    frames: Option<usize>,
    /// Take every S-th frame, unless the clip's manifest line says.
    #[arg(long)]
    stride: Option<usize>,
    /// Model height (multiple of 16; default from the config).
    #[arg(long)]
    height: Option<usize>,
    /// Model width (multiple of 16; default from the config).
    #[arg(long)]
    width: Option<usize>,
    /// stretch or pad (default from the config).
    #[arg(long)]
    resize: Option<String>,
    /// Long videos: the interleave stride.
    #[arg(long)]
    interleave_stride: Option<usize>,
    /// Long videos: the longest clip, frame 0 included (default 12).
    #[arg(long)]
    clip_frames: Option<usize>,
    /// Frames per VAE pass (0: automatic).
    #[arg(long)]
    frame_batch: Option<usize>,
    /// Peak GPU memory budget per clip (e.g. 4G).
    #[arg(long, value_parser = crate::parse_size)]
    max_memory: Option<u64>,
    /// Also write preview.gif per clip.
    #[arg(long)]
    preview: bool,
    /// Also write viewer.html per clip (the interactive 3D viewer).
    #[arg(long)]
    viewer: bool,
    /// Also write tapip3d.npz per clip (grid of --grid model pixels, default W/32).
    #[arg(long)]
    tapip3d: bool,
    /// Also write exr/ per clip (one float EXR per frame).
    #[arg(long)]
    exr: bool,
    /// Also write ply/ per clip (one point cloud per frame).
    #[arg(long)]
    ply: bool,
    /// PLY as ASCII instead of binary little-endian.
    #[arg(long)]
    ply_ascii: bool,
    /// Also write tracks.csv per clip for the frame-0 pixels of a grid of this step (input pixels).
    #[arg(long)]
    csv_grid: Option<usize>,
    /// Grid step of tapip3d.npz (model pixels).
    #[arg(long)]
    grid: Option<usize>,
    /// Score every clip NPZ that carries ground truth (tracks_XYZ, visibility: the
    /// WorldTrack / TAPVid-3D layout) as `eval` does; the metrics go into its done.json and
    /// their means into summary.json.
    #[arg(long)]
    score: bool,
    /// With --score: official or tapvid3d (see `eval --help`).
    #[arg(long, value_enum, default_value_t = VariantArg::Official, requires = "score")]
    variant: VariantArg,
    /// With --score: alignment of predictions to ground truth (official variant).
    #[arg(long, value_enum, default_value_t = AlignArg::Sim3, requires = "score")]
    align: AlignArg,
    /// With --score: seed of the RANSAC alignment.
    #[arg(long, default_value_t = 0, requires = "score")]
    seed: u64,
    /// Redo clips that are already done.
    #[arg(long)]
    force: bool,
    /// No progress bar or per-clip lines (the summary and failures are still written).
    #[arg(long)]
    quiet: bool,
}

/// Progress over a list of clips: a bar on a terminal, one line per clip otherwise; both
/// with the rate of the clips processed in this run (skipped ones excluded) and an ETA.
pub(crate) struct Progress {
    bar: Option<indicatif::ProgressBar>,
    quiet: bool,
    total: usize,
    finished: usize,
    processed: usize,
    started: Option<Instant>,
}

impl Progress {
    /// `bar`: show a bar when stderr is a terminal; `lines`: print per-clip lines.
    pub(crate) fn new(total: usize, bar: bool, lines: bool) -> Progress {
        let bar = (bar && std::io::stderr().is_terminal()).then(|| {
            let b = indicatif::ProgressBar::new(total as u64);
            b.set_style(
                indicatif::ProgressStyle::with_template("{bar:30} clips {pos}/{len} [{elapsed}] {msg}")
                    .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
            );
            b
        });
        Progress {
            bar,
            quiet: !lines,
            total,
            finished: 0,
            processed: 0,
            started: None,
        }
    }

    /// Print a line (above the bar, if any).
    pub(crate) fn log(&self, m: String) {
        match &self.bar {
            Some(b) => b.println(m),
            None if !self.quiet => eprintln!("{m}"),
            None => {}
        }
    }

    /// A warning or error: printed even with --quiet.
    pub(crate) fn warn(&self, m: String) {
        match &self.bar {
            Some(b) => b.println(m),
            None => eprintln!("{m}"),
        }
    }

    /// A clip starts (skipped clips too: call [`Progress::finish_clip`] for each).
    pub(crate) fn start_clip(&mut self, name: &str) {
        if let Some(b) = &self.bar {
            b.set_message(name.to_string());
        }
    }

    /// Mark the clip just started as finished; `ran` says whether it was processed in this
    /// run (done or failed) rather than skipped. Returns the rate/ETA text.
    pub(crate) fn finish_clip(&mut self, ran: bool) -> String {
        self.finished += 1;
        if ran {
            self.processed += 1;
        }
        if let Some(b) = &self.bar {
            b.inc(1);
        }
        let text = match self.started {
            Some(t0) if self.processed > 0 => {
                let secs = t0.elapsed().as_secs_f64();
                let rate = self.processed as f64 / secs.max(1e-9);
                let left = self.total - self.finished;
                format!("{rate:.2} clips/s, ETA {:.0}s", left as f64 / rate)
            }
            _ => String::new(),
        };
        if let Some(b) = &self.bar {
            b.set_message(text.clone());
        }
        text
    }

    /// The clock for the rate starts when the first clip is actually processed.
    pub(crate) fn begin_work(&mut self) {
        self.started.get_or_insert_with(Instant::now);
    }

    pub(crate) fn finish(self) {
        if let Some(b) = self.bar {
            b.finish_and_clear();
        }
    }

    pub(crate) fn count(&self) -> String {
        format!("[{}/{}]", self.finished, self.total)
    }
}

pub(crate) fn run(a: BatchArgs) -> Result<()> {
    let t0 = Instant::now();
    let resize = a
        .resize
        .as_deref()
        .map(str::parse::<ResizeMode>)
        .transpose()
        .map_err(|e| anyhow::anyhow!("--resize: {e}"))?;
    for (v, what) in [
        (a.frames, "--frames"),
        (a.stride, "--stride"),
        (a.interleave_stride, "--interleave-stride"),
        (a.csv_grid, "--csv-grid"),
        (a.grid, "--grid"),
    ] {
        if v == Some(0) {
            bail!("{what} must be at least 1");
        }
    }
    let jobs = batch::jobs_from(&a.input).context("--input")?;
    if jobs.is_empty() {
        bail!(
            "no clips in {} (clip NPZs, frame folders or manifest lines)",
            a.input.display()
        );
    }
    batch::prepare_output(&a.output)?;
    let settings = Settings {
        output: a.output.clone(),
        exports: Exports {
            preview: a.preview,
            tapip3d: a.tapip3d,
            exr: a.exr,
            ply: a.ply.then_some(if a.ply_ascii {
                PlyFormat::Ascii
            } else {
                PlyFormat::BinaryLittleEndian
            }),
            csv_grid: a.csv_grid,
            grid: a.grid,
            viewer: a.viewer,
        },
        defaults: JobOptions {
            frames: a.frames,
            stride: a.stride,
            height: a.height,
            width: a.width,
            resize,
            interleave_stride: a.interleave_stride,
            clip_frames: a.clip_frames,
            frame_batch: a.frame_batch,
            max_memory: a.max_memory,
        },
        force: a.force,
        model: a.model.label(),
        score: a.score.then(|| crate::score_options(a.variant, a.align, a.seed)),
    };

    let mut progress = Progress::new(jobs.len(), !a.quiet, !a.quiet);
    // The model is loaded once, and only when a clip needs it.
    let mut tracker = None;
    let mut records: Vec<Record> = Vec::with_capacity(jobs.len());
    for job in &jobs {
        progress.start_clip(&job.name);
        let skip = !a.force && batch::done_record(&a.output, &job.name).is_some();
        if !skip && tracker.is_none() {
            tracker = Some(crate::build_tracker(&a.model, a.max_memory)?);
        }
        if !skip {
            progress.begin_work();
        }
        let r = match &tracker {
            Some(t) => batch::run_job(t, job, &settings),
            None => {
                let mut r = batch::done_record(&a.output, &job.name).context("the done record vanished")?;
                r.status = Status::Skipped;
                r
            }
        };
        let rate = progress.finish_clip(r.status != Status::Skipped);
        let n = progress.count();
        match r.status {
            Status::Done => progress.log(format!(
                "{n} {}: done, {} frames in {:.2}s{} ({rate})",
                r.clip,
                r.frames,
                r.seconds,
                headline(&r.metrics)
            )),
            Status::Skipped => progress.log(format!("{n} {}: skipping (done)", r.clip)),
            Status::Failed => progress.warn(format!("{n} {}: failed: {}", r.clip, r.error.as_deref().unwrap_or("?"))),
        }
        for w in &r.warnings {
            progress.log(format!("warning: {}: {w}", r.clip));
        }
        records.push(r);
    }
    progress.finish();

    let summary = Summary::of(&records, t0.elapsed());
    summary
        .write(&a.output)
        .with_context(|| format!("writing the summary into {}", a.output.display()))?;
    if !a.quiet {
        eprintln!(
            "{} clips: {} done, {} skipped, {} failed{} in {:.1}s -> {}",
            records.len(),
            summary.done,
            summary.skipped,
            summary.failed.len(),
            summary
                .seconds_per_clip
                .map(|s| format!(" ({s:.2} s per clip)"))
                .unwrap_or_default(),
            summary.wall_seconds,
            a.output.join(batch::SUMMARY_FILE).display()
        );
        if !summary.mean_metrics.is_empty() {
            eprintln!("mean over the scored clips:{}", headline(&summary.mean_metrics));
        }
    }
    if !summary.failed.is_empty() {
        return Err(PartialFailure {
            failed: summary.failed.len(),
            total: records.len(),
            listed_in: a.output.join(batch::FAILURES_FILE),
        }
        .into());
    }
    Ok(())
}

/// `, AJ 0.7160 APD3D 0.8580 OA 0.9005` of a clip's (or the run's mean) metrics; empty
/// when the clip was not scored.
fn headline(m: &std::collections::BTreeMap<String, f64>) -> String {
    crate::eval::HEADLINE
        .iter()
        .filter_map(|(k, title)| m.get(*k).map(|v| format!(" {title} {v:.4}")))
        .collect::<Vec<_>>()
        .join("")
        .replacen(' ', ", ", 1)
}
