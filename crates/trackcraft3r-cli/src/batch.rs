//! `trackcraft3r batch`: many clips through one loaded model, resumable.
//!
//! The per-clip work is the library's [`trackcraft3r::batch::run_job`] (the same call the
//! Python `trackcraft3r.ray` workers make): read the clip, track it, write `tracks.npz` and
//! the exporters into a temporary folder, `done.json` last, rename the folder to
//! `<output>/<name>/`. A rerun skips the clips whose `done.json` is there; `--force` redoes
//! them. Failed clips are listed with their errors in `failures.jsonl` and do not stop the
//! batch; `summary.json` has the totals (done, skipped, failed, seconds per clip).
//!
//! Exit status: 0 when every clip is done (now or by an earlier run), 2 when some clips
//! failed ([`crate::report::PartialFailure`]), 1 for an error that stopped the batch (bad
//! arguments, no clips, a model that does not load, an output folder that cannot be written).

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{bail, Context, Result};
use clap::Args;
use trackcraft3r::batch::{self, Batch, Exports, Record, Status, Summary};
use trackcraft3r::internals::io::ply::PlyFormat;

use crate::args::{device_of, score_options, AlignArg, ClipArgs, Da3Args, ModelArgs, VariantArg};
use crate::report::{headline, PartialFailure, Progress};

#[derive(Args)]
pub(crate) struct BatchArgs {
    #[command(flatten)]
    model: ModelArgs,
    /// A folder of clip NPZs, videos and/or frame folders (each with depth.npy,
    /// intrinsics.json, extrinsics.npy inside, or without: then DA3 gives them), or a JSON
    /// Lines manifest (one clip per line with its files and options; see docs/ray.md).
    #[arg(long)]
    input: PathBuf,
    /// Output folder: <name>/tracks.npz (+ exporters, done.json) per clip, summary.json,
    /// failures.jsonl. Created if missing.
    #[arg(long)]
    output: PathBuf,
    // The per-clip options: defaults of the clips whose manifest line does not set them.
    #[command(flatten)]
    clip: ClipArgs,
    /// The DA3 model of the clips without depth and cameras (loaded once, when one needs it,
    /// and kept beside the tracker).
    #[command(flatten)]
    da3: Da3Args,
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

pub(crate) fn run(a: BatchArgs) -> Result<()> {
    let t0 = Instant::now();
    let defaults = a.clip.options()?;
    for (v, what) in [(a.csv_grid, "--csv-grid"), (a.grid, "--grid")] {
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
    let pending = |j: &batch::Job| a.force || batch::done_record(&a.output, &j.name).is_none();
    let geometry = if jobs.iter().any(|j| pending(j) && j.needs_geometry()) {
        let m = &a.model;
        let reference = m.da3(a.da3.da3.as_deref());
        let mut b = trackcraft3r::geometry::Geometry::builder()
            .da3(&reference)
            .device(device_of(m.device, m.adapter.clone(), m.precision))
            .process_res(a.da3.process_res)
            .ipp_cubic(a.da3.ipp_cubic)
            .offline(m.offline);
        if std::io::IsTerminal::is_terminal(&std::io::stderr()) {
            b = b.download_progress(Box::new(tc3r_hub::IndicatifProgress::new()));
        }
        let g = b.build().with_context(|| format!("loading DA3 from {reference}"))?;
        if !a.quiet {
            eprintln!(
                "depth and cameras of the clips without them: DA3 {} ({})",
                g.model_name(),
                g.device_name()
            );
        }
        Some(std::sync::Arc::new(g))
    } else {
        None
    };
    let plan = Batch {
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
        defaults,
        force: a.force,
        model: a.model.label(),
        score: a.score.then(|| score_options(a.variant, a.align, a.seed)),
        geometry,
    };

    let mut progress = Progress::new(jobs.len(), !a.quiet, !a.quiet);
    // The model is loaded once, and only when a clip needs it.
    let mut tracker = None;
    let mut records: Vec<Record> = Vec::with_capacity(jobs.len());
    for job in &jobs {
        progress.start_clip(&job.name);
        let skip = !a.force && batch::done_record(&a.output, &job.name).is_some();
        if !skip && tracker.is_none() {
            tracker = Some(crate::args::build_tracker(&a.model, plan.defaults.max_memory, a.quiet)?);
        }
        if !skip {
            progress.begin_work();
        }
        let r = match &tracker {
            Some(t) => batch::run_job(t, job, &plan),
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
