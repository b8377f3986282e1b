//! Many clips through one loaded model: the per-clip job that `trackcraft3r batch`,
//! `trackcraft3r eval`'s loop and the Python `trackcraft3r.ray` pipeline share.
//!
//! A [`Job`] names one clip (an NPZ or a folder of frames, with optional depth and camera
//! files and per-clip options); jobs come from a folder ([`jobs_from_dir`]) or a JSON Lines
//! manifest ([`read_manifest`]). [`run_job`] tracks one job with a loaded [`Tracker`] and
//! commits its outputs **atomically**: everything is written into a temporary folder next to
//! the output, each file synced, the record `done.json` last, then the folder is renamed to
//! `<output>/<name>/`. A clip folder that exists is therefore complete; a process killed
//! mid-clip leaves at most a hidden temporary folder (`.<name>.tmp-*`), which the next run of
//! that clip removes. A rerun skips clips whose `done.json` is readable ([`Status::Skipped`]);
//! [`Batch::force`] redoes them. A clip that fails returns a [`Record`] with the error
//! instead of stopping the caller; [`Summary`] aggregates the records.
//!
//! With [`Batch::score`], every clip NPZ that carries ground truth (`tracks_XYZ`,
//! `visibility`: the WorldTrack / TAPVid-3D layout, see [`crate::eval`]) is scored like
//! `trackcraft3r eval` scores it, and its [`Record::metrics`] hold the metric sweep; the
//! [`Summary`] averages them over the clips. Clips without ground truth are tracked and not
//! scored (the record says so in its warnings).
//!
//! Layout of an output folder:
//!
//! | path | what |
//! | --- | --- |
//! | `<name>/tracks.npz` | the tracks, as `trackcraft3r track --output` writes them |
//! | `<name>/preview.gif`, `tapip3d.npz`, `exr/`, `ply/`, `tracks.csv`, `viewer.html` | the exporters asked for ([`Exports`]) |
//! | `<name>/done.json` | the clip's [`Record`] (written last; its presence marks the clip done) |
//! | `summary.json` | the [`Summary`] of the last run |
//! | `failures.jsonl` | one `{"clip", "error"}` line per failed clip of the last run |
//!
//! Manifest lines (blank lines and lines starting with `#` are skipped; relative paths are
//! relative to the manifest's folder):
//!
//! ```json
//! {"name": "walk_01", "input": "clips/walk_01.npz"}
//! {"input": "frames/street", "depth": "frames/street_depth.npy", "intrinsics": "k.json", "extrinsics_file": "poses.npy", "extrinsics": "c2w", "frames": 24, "stride": 2, "resize": "pad"}
//! ```
//!
//! A line is a [`Job`] as JSON: `input` (required), `name` (default: the input's file or
//! folder name), the file keys of [`ClipFiles`](tc3r_track::ClipFiles) (`depth`, `intrinsics`, `extrinsics_file`,
//! `extrinsics` (`w2c`/`c2w`), `depth_convention`, `depth_scale`) and the option keys of
//! [`JobOptions`] (`frames`, `stride`: the frame selection, like `track`; `height`, `width`,
//! `resize`, `interleave_stride`, `clip_frames`, `frame_batch`, `max_memory` in bytes). A key
//! set to `null` is a key not given. Unknown keys are refused (a typo would otherwise
//! silently change nothing); errors are [`ManifestError`]s naming the line and the key.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Instant;

use serde_json::{json, Value};

use crate::eval::ScoreOptions;
use crate::{export, Clip, Error, Tracker};

mod exports;
mod job;
mod manifest;
mod record;

pub use exports::Exports;
pub use job::{jobs_from, jobs_from_dir, Job, JobOptions, DEFAULT_CLIP_FRAMES};
pub use manifest::{parse_manifest_line, read_manifest, ManifestError};
pub use record::{write_failures, Record, Status, Summary};

/// Name of the record a finished clip's folder holds (written last).
pub const DONE_FILE: &str = "done.json";
/// Name of the tracks NPZ in a clip's folder.
pub const TRACKS_FILE: &str = "tracks.npz";
/// The summary of a run, in the output folder.
pub const SUMMARY_FILE: &str = "summary.json";
/// The failed clips of a run (JSON Lines), in the output folder.
pub const FAILURES_FILE: &str = "failures.jsonl";

/// Fault injection for the resume tests: with this set to N, the process aborts (like a
/// kill) while writing the outputs of its (N+1)-th clip, after N clips were committed.
#[doc(hidden)]
pub const ABORT_AFTER_ENV: &str = "TRACKCRAFT3R_TEST_ABORT_AFTER";

/// What a batch does with every job.
#[derive(Clone, Debug)]
pub struct Batch {
    /// The output folder (must exist; see [`prepare_output`]).
    pub output: PathBuf,
    /// Exporters besides `tracks.npz`.
    pub exports: Exports,
    /// Options of the clips whose job leaves them unset.
    pub defaults: JobOptions,
    /// Redo clips that are already done.
    pub force: bool,
    /// A label of the model (e.g. its file paths), recorded so that a rerun with another
    /// model is noticed.
    pub model: String,
    /// Score the clips that carry ground truth (see the module docs).
    pub score: Option<ScoreOptions>,
    /// Depth Anything 3 for the clips without depth and cameras ([`Job::needs_geometry`]):
    /// their frames are chosen first, then DA3 runs on them and the clip is built as the
    /// official `build_user_npz.py` does. `None`: such clips fail, saying what is missing.
    pub geometry: Option<std::sync::Arc<crate::geometry::Geometry>>,
}

fn io_err(path: &Path, source: std::io::Error) -> Error {
    Error::Io(tc3r_io::IoError::Io {
        path: path.to_path_buf(),
        source,
    })
}

/// Create the output folder if it is missing.
pub fn prepare_output(output: &Path) -> Result<(), Error> {
    if output.is_file() {
        return Err(Error::Input(format!(
            "output {} is a file; give a folder",
            output.display()
        )));
    }
    std::fs::create_dir_all(output).map_err(|e| io_err(output, e))
}

/// The folder `name`'s outputs are committed to.
pub fn clip_dir(output: &Path, name: &str) -> PathBuf {
    output.join(name)
}

/// The record of a clip an earlier run finished, if its folder holds a readable one.
pub fn done_record(output: &Path, name: &str) -> Option<Record> {
    let text = std::fs::read_to_string(clip_dir(output, name).join(DONE_FILE)).ok()?;
    let r = Record::from_json_str(&text).ok()?;
    (r.status == Status::Done && r.clip == name).then_some(r)
}

/// Remove what a killed run left of `name` (its hidden temporary folders). Only the clip
/// about to be redone is cleaned, so another process's clips are never touched.
pub fn remove_stale_temporaries(output: &Path, name: &str) {
    let (tmp, old) = (format!(".{name}.tmp-"), format!(".{name}.old-"));
    let Ok(rd) = std::fs::read_dir(output) else {
        return;
    };
    for e in rd.flatten() {
        let n = e.file_name();
        let n = n.to_string_lossy();
        if n.starts_with(&tmp) || n.starts_with(&old) {
            let _ = std::fs::remove_dir_all(e.path());
        }
    }
}

/// Everything that determines a job's outputs, as recorded in its `done.json`.
pub fn fingerprint(job: &Job, s: &Batch) -> Value {
    let mut v = json!({
        "job": job.source_json(),
        "options": job.options.or(&s.defaults).to_json(),
        "exports": s.exports.to_json(),
        "model": s.model,
    });
    // Recorded only when scoring, so that the records of unscored runs stay comparable.
    if let Some(o) = &s.score {
        v["score"] = score_json(o);
    }
    v
}

fn score_json(o: &ScoreOptions) -> Value {
    let seed = match o.alignment {
        tc3r_track::metrics::Alignment::Sim3Ransac { seed, .. } => Some(seed),
        _ => None,
    };
    json!({"variant": o.variant.as_str(), "align": o.alignment_name(), "seed": seed})
}

static COMMITTED: AtomicUsize = AtomicUsize::new(0);

/// Track one job and commit its outputs (see the module docs); a clip that is already done
/// is skipped unless [`Batch::force`]. Never fails: problems with the clip (unreadable,
/// invalid, tracking or writing errors) come back as a [`Status::Failed`] record. With
/// `force`, a failed clip's earlier outputs are removed so that they do not stand in for it.
///
/// With [`Batch::score`], a clip with ground truth is scored and its metrics stored in the
/// record; ground truth that cannot be used (mis-shaped, no visible query) fails the clip.
pub fn run_job(tracker: &Tracker, job: &Job, s: &Batch) -> Record {
    let start = Instant::now();
    let settings = fingerprint(job, s);
    let dir = clip_dir(&s.output, &job.name);
    if !s.force {
        if let Some(mut r) = done_record(&s.output, &job.name) {
            r.status = Status::Skipped;
            if r.settings != settings {
                r.warnings
                    .push("done with other settings (job, options, exports or model); force to redo it".into());
            }
            return r;
        }
    }
    remove_stale_temporaries(&s.output, &job.name);
    match track_and_commit(tracker, job, s, &settings, &dir, start) {
        Ok(r) => r,
        Err(e) => {
            if s.force && dir.exists() {
                let _ = std::fs::remove_dir_all(&dir);
            }
            Record::failed(&job.name, e.to_string(), start.elapsed().as_secs_f64(), settings)
        }
    }
}

/// The clip of a job without depth and cameras: its frames chosen by `o`, DA3's geometry.
fn geometry_clip(job: &Job, o: &JobOptions, s: &Batch) -> Result<Clip, Error> {
    let Some(geometry) = &s.geometry else {
        return Err(Error::Input(format!(
            "{} has no depth and cameras (depth, intrinsics, extrinsics files) and the batch has no DA3 model to estimate them (batch --da3)",
            job.input.display()
        )));
    };
    let select = tc3r_io::video::VideoOptions {
        max_frames: o.frames,
        stride: o.stride_or_one(),
        ..Default::default()
    };
    let (rgb, t, h, w) = crate::geometry::read_frames_with(&job.input, &select)?;
    let out = geometry
        .estimate(&rgb, t, h, w)
        .map_err(|e| Error::Input(format!("{}: DA3: {e}", job.input.display())))?;
    Ok(out.to_clip(rgb)?)
}

fn track_and_commit(
    tracker: &Tracker,
    job: &Job,
    s: &Batch,
    settings: &Value,
    dir: &Path,
    start: Instant,
) -> Result<Record, Error> {
    let o = job.options.or(&s.defaults);
    let (clip, gt) = if job.needs_geometry() {
        (geometry_clip(job, &o, s)?, None)
    } else {
        let all = job.read_all_frames()?;
        // The ground truth is checked before any model work, like the clip.
        let gt = match &s.score {
            Some(_) if !job.input.is_dir() && !tc3r_io::video::is_video_path(&job.input) => {
                crate::eval::GroundTruth::read_if_present(&job.input, &all, o.frames, o.stride_or_one())?
            }
            _ => None,
        };
        (o.select_frames(all)?, gt)
    };
    let mode = o.resize_mode(tracker.settings());
    let tracks = tracker.track(&clip, &o.track_options())?;
    let mut warnings = clip.warnings.clone();
    let mut metrics = BTreeMap::new();
    if let Some(so) = &s.score {
        match &gt {
            Some(gt) => {
                let sc = crate::eval::score(gt, &clip, &tracks, mode, so)?;
                warnings.extend(gt.warnings.iter().cloned());
                warnings.extend(sc.warnings);
                metrics = sc.metrics;
            }
            None => warnings.push("not scored: no ground truth (tracks_XYZ and visibility) in the clip".into()),
        }
    }
    let abort_after = std::env::var(ABORT_AFTER_ENV)
        .ok()
        .and_then(|v| v.parse::<usize>().ok());
    let mut record = Record {
        clip: job.name.clone(),
        status: Status::Done,
        seconds: 0.0,
        track_seconds: tracks.elapsed.as_secs_f64(),
        frames: tracks.frames,
        outputs: vec![TRACKS_FILE.to_string()],
        warnings,
        error: None,
        metrics,
        settings: settings.clone(),
    };
    export::write_dir_atomic(dir, |tmp| {
        export::write_tracks_npz(&tmp.join(TRACKS_FILE), &tracks)?;
        if abort_after.is_some_and(|n| COMMITTED.load(Ordering::SeqCst) >= n) {
            std::process::abort();
        }
        record.outputs.extend(s.exports.write(tmp, &clip, &tracks, mode)?);
        record.seconds = start.elapsed().as_secs_f64();
        let body = serde_json::to_string_pretty(&record.to_json())
            .map_err(|e| Error::Input(format!("serializing the record: {e}")))?;
        tc3r_io::atomic_write(&tmp.join(DONE_FILE), |f| std::io::Write::write_all(f, body.as_bytes()))?;
        Ok(())
    })?;
    // The rename is durable once the folder holding it is synced.
    if let Ok(d) = std::fs::File::open(&s.output) {
        let _ = d.sync_all();
    }
    COMMITTED.fetch_add(1, Ordering::SeqCst);
    Ok(record)
}
