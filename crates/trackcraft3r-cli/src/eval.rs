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
//! `batch`'s (`crate::batch`): 0 when every clip is scored, 2 when some failed, 1 when none
//! could be scored or the run could not start.

use std::collections::BTreeMap;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{bail, Context, Result};
use clap::Args;
use serde_json::{json, Value};
use trackcraft3r::internals::{io, track, weights};
use trackcraft3r::{Clip, Extrinsics, TrackOptions, Tracker};

use track::preprocess::{mat4, DMat4, DVec4};
use track::resize::{ResizeMode, ResizePlan};

use crate::batch::{PartialFailure, Progress};
use crate::{AlignArg, ModelArgs, VariantArg};

/// The headline metrics of the summary table: (key, column title).
const HEADLINE: [(&str, &str); 3] = [
    ("average_jaccard_th05", "AJ"),
    ("average_pts_within_thresh_th05", "APD3D"),
    ("occlusion_accuracy_th05", "OA"),
];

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
    /// Use only N frames of each clip (after --stride), like the official script (default: all).
    #[arg(long)]
    frames: Option<usize>,
    /// Take every S-th frame.
    #[arg(long, default_value_t = 1)]
    stride: usize,
    /// Long videos: the interleave stride (clip o takes 0, o, o+s, ...).
    #[arg(long)]
    interleave_stride: Option<usize>,
    /// Long videos: the longest clip, frame 0 included (sets the stride automatically).
    #[arg(long, default_value_t = 12)]
    clip_frames: usize,
    /// Model height (multiple of 16; default from the config, else 480).
    #[arg(long)]
    height: Option<usize>,
    /// Model width (multiple of 16; default from the config, else 832).
    #[arg(long)]
    width: Option<usize>,
    /// stretch (plain resize) or pad (aspect-preserving on a black canvas); default from the config.
    #[arg(long)]
    resize: Option<String>,
    /// Alignment of predictions to ground truth before scoring.
    #[arg(long, value_enum, default_value_t = AlignArg::Sim3)]
    align: AlignArg,
    /// Seed of the RANSAC alignment.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// official: the released sweep; tapvid3d: the TAPVid-3D paper's protocol (median
    /// scaling instead of --align, thresholds of 1..16 pixels at each point's depth, with
    /// each clip's intrinsics scaled to a 256-pixel short side).
    #[arg(long, value_enum, default_value_t = VariantArg::Official)]
    variant: VariantArg,
    /// Frames per VAE pass (0: as many as the device allows).
    #[arg(long, default_value_t = 0)]
    frame_batch: usize,
    /// Re-run clips whose per-clip JSON already exists.
    #[arg(long)]
    force: bool,
    /// No progress bar.
    #[arg(long)]
    quiet: bool,
}

/// A clip ready to track: the selected frames, the queries in clip pixels and the ground
/// truth in frame-0 camera coordinates.
struct Prepared {
    clip: Clip,
    frame_indices: Vec<usize>,
    source_frames: usize,
    points: usize,
    /// (point index, x, y): frame-0 projection of each query in clip pixels (not rounded).
    queries: Vec<(usize, f64, f64)>,
    /// (T', Q, 3) ground truth of the queries in GT frame-0 camera coordinates.
    gt_tracks: Vec<f64>,
    /// (T', Q) ground-truth visibility of the queries.
    gt_visible: Vec<bool>,
    warnings: Vec<String>,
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
    let resize = a
        .resize
        .as_deref()
        .map(str::parse::<ResizeMode>)
        .transpose()
        .map_err(|e| anyhow::anyhow!("--resize: {e}"))?;
    if a.stride == 0 {
        bail!("--stride must be at least 1");
    }
    if a.frames == Some(0) {
        bail!("--frames must be at least 1");
    }
    if a.interleave_stride == Some(0) {
        bail!("--interleave-stride must be at least 1");
    }
    let clips = list_clips(&a.data)?;
    if clips.is_empty() {
        bail!("no .npz clips in {}", a.data.display());
    }
    std::fs::create_dir_all(&a.output).with_context(|| format!("creating {}", a.output.display()))?;
    let protocol = protocol_json(&a, resize);

    // --quiet hides the bar only: eval prints its per-clip lines and warnings regardless.
    let mut progress = Progress::new(clips.len(), !a.quiet, true);
    let mut tracker: Option<Tracker> = None;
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
                    if old_protocol.as_ref() != Some(&protocol) {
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
                    eval_clip(&a, resize, &protocol, name, path, &json_path, &mut tracker, &log)?
                }
            }
        } else {
            eval_clip(&a, resize, &protocol, name, path, &json_path, &mut tracker, &log)?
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

    let (table, summary) = summarize(&outcomes, &protocol);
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
fn protocol_json(a: &EvalArgs, resize: Option<ResizeMode>) -> Value {
    let mut p = json!({
        "frames": a.frames,
        "stride": a.stride,
        "interleave_stride": a.interleave_stride,
        "clip_frames": a.clip_frames,
        "height": a.height,
        "width": a.width,
        "resize": resize.map(|m| m.as_str()),
        "align": match a.variant {
            VariantArg::Official => align_name(a.align),
            VariantArg::Tapvid3d => "median",
        },
        "seed": a.seed,
        "base": a.model.base.display().to_string(),
        "checkpoint": a.model.checkpoint.display().to_string(),
    });
    // Recorded only for the paper variant, so that official runs keep matching the
    // per-clip JSONs of earlier versions.
    if a.variant == VariantArg::Tapvid3d {
        p["variant"] = json!("tapvid3d");
    }
    p
}

/// The TAPVid-3D paper's focal lengths: the clip's, scaled to a 256-pixel short side.
fn paper_focal(k: [f64; 4], h: usize, w: usize) -> (f64, f64) {
    let s = 256.0 / h.min(w).max(1) as f64;
    (k[0] * s, k[1] * s)
}

fn align_name(a: AlignArg) -> &'static str {
    match a {
        AlignArg::Sim3 => "sim3",
        AlignArg::Ransac => "ransac",
        AlignArg::None => "none",
    }
}

fn alignment(a: AlignArg, seed: u64) -> track::metrics::Alignment {
    use track::metrics::Alignment;
    match a {
        AlignArg::Sim3 => Alignment::Sim3,
        AlignArg::None => Alignment::None,
        AlignArg::Ransac => match Alignment::ransac() {
            Alignment::Sim3Ransac {
                iterations,
                inlier_threshold,
                ..
            } => Alignment::Sim3Ransac {
                iterations,
                inlier_threshold,
                seed,
            },
            other => other,
        },
    }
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

/// Track and score one clip. Clip problems become [`Outcome::Failed`]; only a model that
/// cannot be loaded or a result that cannot be written stops the run.
#[allow(clippy::too_many_arguments)]
fn eval_clip(
    a: &EvalArgs,
    resize: Option<ResizeMode>,
    protocol: &Value,
    name: &str,
    path: &Path,
    json_path: &Path,
    tracker: &mut Option<Tracker>,
    log: &dyn Fn(String),
) -> Result<Outcome> {
    let start = Instant::now();
    let prep = match prepare(path, a.frames, a.stride) {
        Ok(p) => p,
        Err(e) => return Ok(Outcome::Failed(format!("{e:#}"))),
    };
    if tracker.is_none() {
        *tracker = Some(crate::build_tracker(&a.model)?);
    }
    let tracker = tracker.as_ref().expect("built above");
    let cfg = tracker.config();
    let (h, w) = (a.height.unwrap_or(cfg.height), a.width.unwrap_or(cfg.width));
    let mode = resize.unwrap_or(match cfg.resize_mode {
        weights::ResizeMode::Pad => ResizeMode::Pad,
        _ => ResizeMode::Stretch,
    });
    let opts = TrackOptions {
        height: Some(h),
        width: Some(w),
        resize: Some(mode),
        interleave_stride: a.interleave_stride,
        clip_frames: a.clip_frames,
        frame_batch: a.frame_batch,
        ..Default::default()
    };
    let tracks = match tracker.track(&prep.clip, &opts) {
        Ok(t) => t,
        Err(e) => return Ok(Outcome::Failed(format!("tracking: {e}"))),
    };
    let n_frames = prep.frame_indices.len();
    if tracks.frames != n_frames || tracks.height != h || tracks.width != w {
        return Ok(Outcome::Failed(format!(
            "the tracker returned {} frames of {}x{}, expected {n_frames} of {h}x{w}",
            tracks.frames, tracks.height, tracks.width
        )));
    }
    let plan = track::resize::plan(prep.clip.height, prep.clip.width, h, w, mode);
    let pix: Vec<(usize, usize)> = prep.queries.iter().map(|&(_, x, y)| model_pixel(x, y, &plan)).collect();
    let q = pix.len();
    let (mut pred, mut vis) = (Vec::with_capacity(n_frames * q * 3), Vec::with_capacity(n_frames * q));
    for t in 0..n_frames {
        for &(u, v) in &pix {
            let i = (t * h + v) * w + u;
            pred.extend(tracks.track_map[3 * i..3 * i + 3].iter().map(|&x| x as f64));
            vis.push(tracks.visibility[i] as f64);
        }
    }
    let set = track::metrics::TrackSet {
        num_frames: n_frames,
        num_points: q,
        gt_tracks: &prep.gt_tracks,
        pred_tracks: &pred,
        gt_visible: &prep.gt_visible,
        pred_visibility: &vis,
    };
    let mopts = match a.variant {
        VariantArg::Official => track::metrics::MetricOptions {
            alignment: alignment(a.align, a.seed),
            ..Default::default()
        },
        VariantArg::Tapvid3d => {
            let (fx, fy) = paper_focal(prep.clip.intrinsics, prep.clip.height, prep.clip.width);
            track::metrics::MetricOptions::tapvid3d_paper(fx, fy)
        }
    };
    let report = match track::metrics::compute_metrics(&set, &mopts) {
        Ok(r) => r,
        Err(e) => return Ok(Outcome::Failed(format!("metrics: {e}"))),
    };
    let mut warnings = prep.warnings;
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
        "source_frames": prep.source_frames,
        "frame_indices": prep.frame_indices,
        "points": prep.points,
        "queries": q,
        "model_resolution": [h, w],
        "resize": mode.as_str(),
        "runs": tracks.runs.len(),
        "track_time_s": tracks.elapsed.as_secs_f64(),
        "time_s": start.elapsed().as_secs_f64(),
        "protocol": protocol,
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

fn json_f64(v: f64) -> Value {
    serde_json::Number::from_f64(v).map_or(Value::Null, Value::Number)
}

/// Clip pixel (x, y) (sub-pixel, inside the clip image) -> model pixel, mapped like the
/// intrinsics (`x * content_w / in_w + left`), rounded, and kept on the resized content.
fn model_pixel(x: f64, y: f64, p: &ResizePlan) -> (usize, usize) {
    let map = |c: f64, content: usize, input: usize, off: usize| {
        let m = (c * content as f64 / input as f64 + off as f64).round();
        (m.max(off as f64) as usize).min(off + content - 1)
    };
    (map(x, p.content_w, p.in_w, p.left), map(y, p.content_h, p.in_h, p.top))
}

fn array<'a>(a: &'a BTreeMap<String, io::npy::Array>, k: &str) -> Result<&'a io::npy::Array> {
    a.get(k)
        .with_context(|| format!("missing array `{k}` (found: {:?})", a.keys().collect::<Vec<_>>()))
}

fn matrices(e: &io::npy::Array, t: usize, name: &str) -> Result<Vec<DMat4>> {
    if e.shape != [t, 4, 4] {
        bail!("{name} has shape {:?}, expected ({t}, 4, 4)", e.shape);
    }
    let v = e.to_f64()?;
    (0..t)
        .map(|i| {
            let mut m = [[0.0; 4]; 4];
            for (r, row) in m.iter_mut().enumerate() {
                for (c, x) in row.iter_mut().enumerate() {
                    *x = v[i * 16 + r * 4 + c];
                }
            }
            let m = mat4(&m);
            let det = m.determinant();
            if !(det.is_finite() && det.abs() > 1e-9) {
                bail!("{name} of frame {i} is not invertible (determinant {det})");
            }
            Ok(m)
        })
        .collect()
}

/// The official frame selection: every `stride`-th frame, the first `frames` of them.
fn frame_indices(total: usize, frames: Option<usize>, stride: usize) -> Vec<usize> {
    let mut idx: Vec<usize> = (0..total).step_by(stride).collect();
    if let Some(n) = frames {
        idx.truncate(n);
    }
    idx
}

fn subset_clip(c: Clip, idx: &[usize]) -> Result<Clip> {
    if idx.len() == c.frames {
        return Ok(c);
    }
    let hw = c.height * c.width;
    let rgb = idx
        .iter()
        .flat_map(|&f| c.rgb[f * hw * 3..(f + 1) * hw * 3].iter().copied())
        .collect();
    let depth = idx
        .iter()
        .flat_map(|&f| c.depth[f * hw..(f + 1) * hw].iter().copied())
        .collect();
    let ext = idx.iter().map(|&f| c.w2c[f]).collect();
    let mut out = Clip::new(
        rgb,
        [idx.len(), c.height, c.width],
        depth,
        c.intrinsics,
        ext,
        Extrinsics::WorldToCamera,
    )?;
    // Repairs noticed on the whole clip (masked depth, ...) still apply to the subset.
    for w in c.warnings {
        if !out.warnings.contains(&w) {
            out.warnings.push(w);
        }
    }
    Ok(out)
}

/// Read and check a clip NPZ, select its frames, pick the queries and express the ground
/// truth in frame-0 camera coordinates. Everything that makes a clip unusable fails here,
/// before any model work.
fn prepare(path: &Path, frames: Option<usize>, stride: usize) -> Result<Prepared> {
    let arrays = io::npz::read_npz(path)?;
    let tracks = array(&arrays, "tracks_XYZ")?;
    let visibility = array(&arrays, "visibility")?;
    let clip = Clip::from_arrays(&arrays, Extrinsics::WorldToCamera).context("clip")?;
    let (t, hgt, wid) = (clip.frames, clip.height, clip.width);
    let [.., n, three] = tracks.shape[..] else {
        bail!("tracks_XYZ has shape {:?}, expected ({t}, N, 3)", tracks.shape);
    };
    if tracks.shape.len() != 3 || tracks.shape[0] != t || three != 3 {
        bail!(
            "tracks_XYZ has shape {:?}, expected ({t}, N, 3) for the clip's {t} frames",
            tracks.shape
        );
    }
    if visibility.shape != [t, n] {
        bail!(
            "visibility has shape {:?}, expected ({t}, {n}) like tracks_XYZ",
            visibility.shape
        );
    }
    let gt_xyz = tracks.to_f64().context("tracks_XYZ")?;
    let gt_vis = visibility.to_bool().context("visibility")?;
    let gt_w2c = match arrays.get("extrinsics_w2c_gt") {
        Some(e) => matrices(e, t, "extrinsics_w2c_gt")?,
        None => matrices(array(&arrays, "extrinsics_w2c")?, t, "extrinsics_w2c")?,
    };
    let idx = frame_indices(t, frames, stride);

    let mut warnings = Vec::new();
    let [fx, fy, cx, cy] = clip.intrinsics;
    let (mut visible, mut behind, mut outside) = (0usize, 0usize, 0usize);
    let mut queries = Vec::new();
    for p in 0..n {
        if !gt_vis[p] {
            continue;
        }
        visible += 1;
        let [x, y, z] = [gt_xyz[3 * p], gt_xyz[3 * p + 1], gt_xyz[3 * p + 2]];
        if !(x.is_finite() && y.is_finite() && z.is_finite() && z > 1e-9) {
            behind += 1;
            continue;
        }
        let (u, v) = (fx * x / z + cx, fy * y / z + cy);
        let (ur, vr) = (u.round(), v.round());
        if !(ur >= 0.0 && vr >= 0.0 && ur <= (wid - 1) as f64 && vr <= (hgt - 1) as f64) {
            outside += 1;
            continue;
        }
        queries.push((p, u, v));
    }
    if queries.is_empty() {
        bail!(
            "no visible query points: of {n} GT points {visible} are visible in frame 0, {behind} of them behind the camera or not finite, {outside} outside the {wid}x{hgt} image"
        );
    }
    if behind + outside > 0 {
        warnings.push(format!(
            "{} of the {visible} points visible in frame 0 are not queries: {behind} behind the camera or not finite, {outside} outside the image",
            behind + outside
        ));
    }

    let q = queries.len();
    let to_world0 = gt_w2c[idx[0]];
    let mut gt_tracks = Vec::with_capacity(idx.len() * q * 3);
    let mut gt_visible = Vec::with_capacity(idx.len() * q);
    for &f in &idx {
        let m = to_world0 * gt_w2c[f].inverse();
        for &(p, _, _) in &queries {
            let i = f * n + p;
            let c = m * DVec4::new(gt_xyz[3 * i], gt_xyz[3 * i + 1], gt_xyz[3 * i + 2], 1.0);
            gt_tracks.extend([c.x / c.w, c.y / c.w, c.z / c.w]);
            gt_visible.push(gt_vis[i]);
        }
    }
    let clip = subset_clip(clip, &idx)?;
    warnings.splice(0..0, clip.warnings.iter().cloned());
    Ok(Prepared {
        clip,
        frame_indices: idx,
        source_frames: t,
        points: n,
        queries,
        gt_tracks,
        gt_visible,
        warnings,
    })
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn model_pixel_follows_the_intrinsics_mapping() {
        // Stretch 80x120 -> 64x96: x * 0.8, y * 0.8.
        let p = track::resize::plan(80, 120, 64, 96, ResizeMode::Stretch);
        assert_eq!(model_pixel(0.0, 0.0, &p), (0, 0));
        assert_eq!(model_pixel(119.0, 79.0, &p), (95, 63));
        assert_eq!(model_pixel(10.0, 20.0, &p), (8, 16));
        // Pad 60x128 -> 64x96: scale 0.75, content 45x96 at row 9.
        let p = track::resize::plan(60, 128, 64, 96, ResizeMode::Pad);
        assert_eq!((p.content_h, p.top), (45, 9));
        assert_eq!(model_pixel(0.0, 0.0, &p), (0, 9));
        assert_eq!(model_pixel(127.0, 59.0, &p), (95, 53));
        assert_eq!(model_pixel(64.0, 30.0, &p), (48, 32));
    }

    #[test]
    fn frame_selection_matches_the_official_script() {
        assert_eq!(frame_indices(10, None, 1), (0..10).collect::<Vec<_>>());
        assert_eq!(frame_indices(10, None, 3), vec![0, 3, 6, 9]);
        assert_eq!(frame_indices(10, Some(2), 3), vec![0, 3]);
        assert_eq!(frame_indices(3, Some(8), 1), vec![0, 1, 2]);
    }
}
