//! `trackcraft3r eval`: run the tracker over every WorldTrack / TAPVid-3D clip NPZ of a
//! folder and score it with the official protocol.
//!
//! Per clip (`<data>/<name>.npz`):
//! 1. The clip is read with [`Clip::from_arrays`] (`images_jpeg_bytes` or `rgb`, `depth_map`,
//!    `fx_fy_cx_cy`, `extrinsics_w2c`: the estimated cameras the model uses) plus the ground
//!    truth `tracks_XYZ` (T,N,3) in each frame's camera coordinates, `visibility` (T,N) and
//!    optionally `extrinsics_w2c_gt` (T,4,4; default: `extrinsics_w2c`).
//! 2. Frames are selected like the official script: every `--stride`-th frame, the first
//!    `--frames` of them; long clips run as interleaved clips of `--clip-frames` frames (or
//!    `--interleave-stride`), all starting with frame 0.
//! 3. Queries are the GT points visible in frame 0, projected with the intrinsics into
//!    frame-0 pixels and rounded to the nearest pixel (points behind the camera or outside
//!    the image are skipped, with a warning). At model resolution the pixel coordinates are
//!    mapped like the intrinsics (`x * content_w / W + left`, see `resize::plan`), then
//!    rounded. The predicted track of a query is `track_map[:, v, u]`, its visibility
//!    `visibility[:, v, u]`.
//! 4. The ground truth is moved into frame-0 camera coordinates with the GT cameras:
//!    `w2c_gt[0] * inverse(w2c_gt[t]) * X_t`, so prediction and ground truth share the frame-0
//!    camera; then the official metric sweep (Sim(3) alignment unless `--align` says otherwise).
//!
//! Outputs: `<output>/<name>.json` per clip (written atomically; its presence marks the clip
//! done, so a rerun resumes; `--force` re-runs), `<output>/summary.txt` (a fixed-width table of
//! AJ, APD3D and OA per clip and their means, then the failed clips with their errors) and
//! `<output>/summary.json` (the mean of every metric key over the scored clips) and
//! `<output>/failures.jsonl` (one `{"clip", "error"}` per failed clip). A clip that cannot be
//! scored is reported and skipped. Progress, the failures file and the exit status are
//! `batch`'s (`crate::report`): 0 when every clip is scored, 2 when some failed, 1 when none
//! could be scored or the run could not start.

use std::collections::BTreeMap;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{bail, Context, Result};
use clap::Args;
use serde_json::{json, Value};
use trackcraft3r::batch::{JobOptions, DEFAULT_CLIP_FRAMES};
use trackcraft3r::eval::{self, GroundTruth};
use trackcraft3r::internals::io;
use trackcraft3r::Tracker;

use crate::args::{build_tracker, ClipArgs, ModelArgs, ScoreArgs, VariantArg};
use crate::report::{PartialFailure, Progress, HEADLINE};

#[derive(Args)]
pub(crate) struct EvalArgs {
    #[command(flatten)]
    model: ModelArgs,
    /// Folder of clip NPZs (WorldTrack / TAPVid-3D layout: images_jpeg_bytes or rgb, depth_map,
    /// fx_fy_cx_cy, extrinsics_w2c, tracks_XYZ, visibility, optional extrinsics_w2c_gt).
    #[arg(long)]
    data: PathBuf,
    /// Folder for the per-clip JSONs, summary.txt and summary.json (created if missing).
    #[arg(long)]
    output: PathBuf,
    // The per-clip options, the same for every clip.
    #[command(flatten)]
    clip: ClipArgs,
    #[command(flatten)]
    score: ScoreArgs,
    /// Re-run clips whose per-clip JSON already exists.
    #[arg(long)]
    force: bool,
    /// No progress bar.
    #[arg(long)]
    quiet: bool,
}

/// The result of one clip as its JSON holds it.
struct Scored {
    frames: usize,
    queries: usize,
    metrics: BTreeMap<String, f64>,
}

enum Outcome {
    Scored(Scored),
    Failed(String),
}

pub(crate) fn run(a: EvalArgs) -> Result<()> {
    let options = a.clip.options()?;
    let clips = list_clips(&a.data)?;
    if clips.is_empty() {
        bail!("no .npz clips in {}", a.data.display());
    }
    std::fs::create_dir_all(&a.output).with_context(|| format!("creating {}", a.output.display()))?;
    let mut run = Evaluation {
        protocol: protocol_json(&a, &options),
        a: &a,
        options,
        tracker: None,
    };

    // --quiet hides the bar only: eval prints its per-clip lines and warnings regardless.
    let mut progress = Progress::new(clips.len(), !a.quiet, true);
    let mut outcomes: Vec<(String, Outcome)> = Vec::new();
    for (name, path) in &clips {
        progress.start_clip(name);
        let json_path = a.output.join(format!("{name}.json"));
        let mut ran = true;
        let log = |m: String| progress.log(m);
        let outcome = if name == "summary" {
            Outcome::Failed("the clip name `summary` collides with summary.json; rename the file".into())
        } else if !a.force && json_path.exists() {
            match read_clip_json(&json_path) {
                Ok((s, old_protocol)) => {
                    ran = false;
                    log(format!("{name}: skipping (done: {})", json_path.display()));
                    if old_protocol.as_ref() != Some(&run.protocol) {
                        log(format!(
                            "warning: {name}: {} was computed with other evaluation settings; pass --force to re-run",
                            json_path.display()
                        ));
                    }
                    Outcome::Scored(s)
                }
                Err(e) => {
                    log(format!(
                        "{name}: {} is unreadable ({e:#}); re-running",
                        json_path.display()
                    ));
                    run.clip(name, path, &json_path, &log)?
                }
            }
        } else {
            run.clip(name, path, &json_path, &log)?
        };
        if ran {
            progress.begin_work();
        }
        if let Outcome::Failed(e) = &outcome {
            progress.warn(format!("{name}: failed: {e}"));
            if a.force && json_path.exists() {
                // A stale result from an earlier run must not stand in for this failure.
                std::fs::remove_file(&json_path).with_context(|| format!("removing {}", json_path.display()))?;
            }
        }
        outcomes.push((name.clone(), outcome));
        progress.finish_clip(ran);
    }
    progress.finish();

    let (table, summary) = summarize(&outcomes, &run.protocol);
    let txt = a.output.join("summary.txt");
    io::atomic_write(&txt, |f| f.write_all(table.as_bytes())).with_context(|| format!("writing {}", txt.display()))?;
    let sj = a.output.join("summary.json");
    let body = serde_json::to_string_pretty(&summary)?;
    io::atomic_write(&sj, |f| f.write_all(body.as_bytes())).with_context(|| format!("writing {}", sj.display()))?;
    let failed: Vec<(String, String)> = outcomes
        .iter()
        .filter_map(|(n, o)| match o {
            Outcome::Failed(e) => Some((n.clone(), e.clone())),
            Outcome::Scored(_) => None,
        })
        .collect();
    trackcraft3r::batch::write_failures(&a.output, &failed)
        .with_context(|| format!("writing the failures into {}", a.output.display()))?;
    if !a.quiet {
        eprint!("{table}");
    }
    let scored = outcomes.len() - failed.len();
    if scored == 0 {
        bail!(
            "none of the {} clips in {} could be scored (see {})",
            outcomes.len(),
            a.data.display(),
            txt.display()
        );
    }
    if !failed.is_empty() {
        return Err(PartialFailure {
            failed: failed.len(),
            total: outcomes.len(),
            listed_in: a.output.join(trackcraft3r::batch::FAILURES_FILE),
        }
        .into());
    }
    Ok(())
}

/// `*.npz` files of `dir` (not recursive) by name: (file stem, path).
fn list_clips(dir: &Path) -> Result<Vec<(String, PathBuf)>> {
    let mut out = Vec::new();
    for e in std::fs::read_dir(dir).with_context(|| format!("listing {}", dir.display()))? {
        let p = e.with_context(|| format!("listing {}", dir.display()))?.path();
        let is_npz = p
            .extension()
            .and_then(|x| x.to_str())
            .is_some_and(|x| x.eq_ignore_ascii_case("npz"));
        if !is_npz || !p.is_file() {
            continue;
        }
        let Some(stem) = p.file_stem().and_then(|s| s.to_str()) else {
            eprintln!("warning: skipping {} (the file name is not UTF-8)", p.display());
            continue;
        };
        out.push((stem.to_string(), p));
    }
    out.sort();
    Ok(out)
}

/// The settings that make two runs comparable, as recorded in each per-clip JSON.
fn protocol_json(a: &EvalArgs, o: &JobOptions) -> Value {
    let mut p = json!({
        "frames": o.frames,
        "stride": o.stride_or_one(),
        "interleave_stride": o.interleave_stride,
        "clip_frames": o.clip_frames.unwrap_or(DEFAULT_CLIP_FRAMES),
        "height": o.height,
        "width": o.width,
        "resize": o.resize.map(|m| m.as_str()),
        "align": a.score.options().alignment_name(),
        "seed": a.score.seed,
        "base": a.model.files().0,
        "checkpoint": a.model.files().1,
    });
    // Recorded only for the paper variant, so that official runs keep matching the
    // per-clip JSONs of earlier versions.
    if a.score.variant == VariantArg::Tapvid3d {
        p["variant"] = json!("tapvid3d");
    }
    p
}

/// A per-clip JSON of an earlier run: its headline numbers and the protocol it recorded.
fn read_clip_json(p: &Path) -> Result<(Scored, Option<Value>)> {
    let text = std::fs::read_to_string(p)?;
    let v: Value = serde_json::from_str(&text)?;
    let m = v
        .get("metrics")
        .and_then(Value::as_object)
        .context("no `metrics` object")?;
    let metrics = m
        .iter()
        .map(|(k, x)| (k.clone(), x.as_f64().unwrap_or(f64::NAN)))
        .collect();
    let count = |k: &str| {
        v.get(k)
            .and_then(Value::as_u64)
            .with_context(|| format!("no `{k}` count"))
    };
    Ok((
        Scored {
            frames: count("frames")? as usize,
            queries: count("queries")? as usize,
            metrics,
        },
        v.get("protocol").cloned(),
    ))
}

/// One evaluation run: its arguments, options and protocol, and the model once a clip needs it.
struct Evaluation<'a> {
    a: &'a EvalArgs,
    options: JobOptions,
    /// The settings that make two runs comparable ([`protocol_json`]).
    protocol: Value,
    tracker: Option<Tracker>,
}

impl Evaluation<'_> {
    /// Track and score one clip. Clip problems become [`Outcome::Failed`]; only a model that
    /// cannot be loaded or a result that cannot be written stops the run.
    fn clip(&mut self, name: &str, path: &Path, json_path: &Path, log: &dyn Fn(String)) -> Result<Outcome> {
        let (a, o) = (self.a, &self.options);
        let start = Instant::now();
        let (clip, gt) = match GroundTruth::read(path, o.frames, o.stride_or_one()) {
            Ok(p) => p,
            Err(e) => return Ok(Outcome::Failed(e.to_string())),
        };
        if self.tracker.is_none() {
            self.tracker = Some(build_tracker(&a.model, o.max_memory, a.quiet)?);
        }
        let tracker = self.tracker.as_ref().expect("built above");
        let settings = tracker.settings();
        let (h, w) = (o.height.unwrap_or(settings.height), o.width.unwrap_or(settings.width));
        let mode = o.resize_mode(settings);
        let tracks = match tracker.track(&clip, &o.track_options()) {
            Ok(t) => t,
            Err(e) => return Ok(Outcome::Failed(format!("tracking: {e}"))),
        };
        let n_frames = gt.frame_indices.len();
        if tracks.frames != n_frames || tracks.height != h || tracks.width != w {
            return Ok(Outcome::Failed(format!(
                "the tracker returned {} frames of {}x{}, expected {n_frames} of {h}x{w}",
                tracks.frames, tracks.height, tracks.width
            )));
        }
        let report = match eval::score(&gt, &clip, &tracks, mode, &a.score.options()) {
            Ok(r) => r,
            Err(e) => return Ok(Outcome::Failed(e.to_string())),
        };
        let q = report.queries;
        let mut warnings = clip.warnings.clone();
        warnings.extend(gt.warnings.iter().cloned());
        warnings.extend(report.warnings.iter().cloned());
        for wmsg in &warnings {
            log(format!("warning: {name}: {wmsg}"));
        }
        let metrics: serde_json::Map<String, Value> =
            report.metrics.iter().map(|(k, &v)| (k.clone(), json_f64(v))).collect();
        let doc = json!({
            "clip": name,
            "file": path.display().to_string(),
            "frames": n_frames,
            "source_frames": gt.source_frames,
            "frame_indices": gt.frame_indices,
            "points": gt.points,
            "queries": q,
            "model_resolution": [h, w],
            "resize": mode.as_str(),
            "runs": tracks.runs.len(),
            "track_time_s": tracks.elapsed.as_secs_f64(),
            "time_s": start.elapsed().as_secs_f64(),
            "protocol": self.protocol,
            "warnings": warnings,
            "metrics": metrics,
        });
        let body = serde_json::to_string_pretty(&doc)?;
        io::atomic_write(json_path, |f| f.write_all(body.as_bytes()))
            .with_context(|| format!("writing {}", json_path.display()))?;
        let aj = report.metrics.get(HEADLINE[0].0).copied().unwrap_or(f64::NAN);
        log(format!(
            "{name}: {n_frames} frames, {q} queries, AJ {aj:.4} in {:.1}s -> {}",
            start.elapsed().as_secs_f64(),
            json_path.display()
        ));
        Ok(Outcome::Scored(Scored {
            frames: n_frames,
            queries: q,
            metrics: report.metrics,
        }))
    }
}

fn json_f64(v: f64) -> Value {
    serde_json::Number::from_f64(v).map_or(Value::Null, Value::Number)
}

/// The summary table and JSON over the clips in `outcomes` (in order).
fn summarize(outcomes: &[(String, Outcome)], protocol: &Value) -> (String, Value) {
    let scored: Vec<(&String, &Scored)> = outcomes
        .iter()
        .filter_map(|(n, o)| match o {
            Outcome::Scored(s) => Some((n, s)),
            Outcome::Failed(_) => None,
        })
        .collect();
    let failed: Vec<(&String, &String)> = outcomes
        .iter()
        .filter_map(|(n, o)| match o {
            Outcome::Failed(e) => Some((n, e)),
            Outcome::Scored(_) => None,
        })
        .collect();
    let mut sums: BTreeMap<&str, (f64, usize)> = BTreeMap::new();
    for (_, s) in &scored {
        for (k, &v) in &s.metrics {
            if v.is_finite() {
                let e = sums.entry(k.as_str()).or_default();
                e.0 += v;
                e.1 += 1;
            }
        }
    }
    let mean: BTreeMap<&str, f64> = sums.iter().map(|(k, &(s, c))| (*k, s / c as f64)).collect();

    let mean_label = format!("mean ({} clips)", scored.len());
    let width = scored
        .iter()
        .map(|(n, _)| n.len())
        .chain([4, mean_label.len()])
        .max()
        .unwrap_or(4);
    let mut t = String::new();
    t.push_str(&format!(
        "TrackCraft3R evaluation: {} clips, {} scored, {} failed (align {})\n",
        outcomes.len(),
        scored.len(),
        failed.len(),
        protocol.get("align").and_then(Value::as_str).unwrap_or("?")
    ));
    t.push_str(&format!("{:<width$}  {:>6}  {:>7}", "clip", "frames", "queries"));
    for (_, title) in HEADLINE {
        t.push_str(&format!("  {title:>7}"));
    }
    t.push('\n');
    let cell = |v: Option<f64>| match v {
        Some(x) if x.is_finite() => format!("  {x:>7.4}"),
        _ => format!("  {:>7}", "-"),
    };
    for (n, s) in &scored {
        t.push_str(&format!("{n:<width$}  {:>6}  {:>7}", s.frames, s.queries));
        for (k, _) in HEADLINE {
            t.push_str(&cell(s.metrics.get(k).copied()));
        }
        t.push('\n');
    }
    t.push_str(&format!("{mean_label:<width$}  {:>6}  {:>7}", "", ""));
    for (k, _) in HEADLINE {
        t.push_str(&cell(mean.get(k).copied()));
    }
    t.push('\n');
    if !failed.is_empty() {
        t.push_str(&format!("failed ({}):\n", failed.len()));
        for (n, e) in &failed {
            t.push_str(&format!("{n:<width$}  FAILED: {}\n", e.replace('\n', " ")));
        }
    }

    let summary = json!({
        "num_clips": outcomes.len(),
        "num_scored": scored.len(),
        "num_failed": failed.len(),
        "clips": scored.iter().map(|(n, _)| n.as_str()).collect::<Vec<_>>(),
        "failed": failed.iter().map(|(n, e)| json!({"clip": n, "error": e})).collect::<Vec<_>>(),
        "protocol": protocol,
        "mean": mean.iter().map(|(k, &v)| (k.to_string(), json_f64(v))).collect::<serde_json::Map<_, _>>(),
    });
    (t, summary)
}
