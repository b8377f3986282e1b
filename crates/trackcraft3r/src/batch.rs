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
//! [`Settings::force`] redoes them. A clip that fails returns a [`Record`] with the error
//! instead of stopping the caller; [`Summary`] aggregates the records.
//!
//! With [`Settings::score`], every clip NPZ that carries ground truth (`tracks_XYZ`,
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
//! Keys: `input` (required), `name` (default: the input's file or folder name), `depth`,
//! `intrinsics`, `extrinsics_file`, `extrinsics` (`w2c`/`c2w`), `depth_convention`,
//! `depth_scale` (see [`ClipFiles`]), `frames`, `stride` (frame selection, like `track`),
//! and the [`JobOptions`]: `height`, `width`, `resize`, `interleave_stride`, `clip_frames`,
//! `frame_batch`, `max_memory` (bytes). Unknown keys are refused (a typo would otherwise
//! silently change nothing).

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::{Duration, Instant};

use serde_json::{json, Map, Value};
use tc3r_io::ply::PlyFormat;
use tc3r_track::resize::ResizeMode;

use crate::eval::ScoreOptions;
use crate::{export, Clip, ClipFiles, Error, TrackOptions, Tracker, Tracks};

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

/// Per-clip tracking options; `None` takes the batch's default ([`Settings::defaults`]),
/// then the model's.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct JobOptions {
    /// Use only the first N frames (after `stride`).
    pub frames: Option<usize>,
    /// Take every S-th frame (default 1: all).
    pub stride: Option<usize>,
    /// Model height (multiple of 16).
    pub height: Option<usize>,
    /// Model width (multiple of 16).
    pub width: Option<usize>,
    /// Stretch or pad.
    pub resize: Option<ResizeMode>,
    /// Long videos: the interleave stride.
    pub interleave_stride: Option<usize>,
    /// Long videos: the longest clip, frame 0 included (12).
    pub clip_frames: Option<usize>,
    /// Frames per VAE pass (0: automatic).
    pub frame_batch: Option<usize>,
    /// Peak device memory budget in bytes.
    pub max_memory: Option<u64>,
}

impl JobOptions {
    /// These options with `fallback`'s where these have none.
    pub fn or(&self, fallback: &JobOptions) -> JobOptions {
        JobOptions {
            frames: self.frames.or(fallback.frames),
            stride: self.stride.or(fallback.stride),
            height: self.height.or(fallback.height),
            width: self.width.or(fallback.width),
            resize: self.resize.or(fallback.resize),
            interleave_stride: self.interleave_stride.or(fallback.interleave_stride),
            clip_frames: self.clip_frames.or(fallback.clip_frames),
            frame_batch: self.frame_batch.or(fallback.frame_batch),
            max_memory: self.max_memory.or(fallback.max_memory),
        }
    }

    fn to_json(&self) -> Value {
        json!({
            "frames": self.frames,
            "stride": self.stride,
            "height": self.height,
            "width": self.width,
            "resize": self.resize.map(|m| m.as_str()),
            "interleave_stride": self.interleave_stride,
            "clip_frames": self.clip_frames,
            "frame_batch": self.frame_batch,
            "max_memory": self.max_memory,
        })
    }
}

/// One clip to track.
#[derive(Clone, Debug)]
pub struct Job {
    /// Unique name: the clip's output folder `<output>/<name>/`.
    pub name: String,
    /// An NPZ clip or a folder of frames.
    pub input: PathBuf,
    /// Depth and camera files (replacing an NPZ's arrays; needed for a frame folder).
    pub files: ClipFiles,
    /// Frame selection and tracking options of this clip.
    pub options: JobOptions,
}

impl Job {
    /// A job for `input` with the default files and options, named after the input.
    pub fn new(input: impl Into<PathBuf>) -> Result<Job, Error> {
        let input = input.into();
        let name = default_name(&input)?;
        Ok(Job {
            name,
            input,
            files: ClipFiles::default(),
            options: JobOptions::default(),
        })
    }

    /// Read and check the clip, then select its frames (`o`: the job's options merged with
    /// the batch's, see [`JobOptions::or`]).
    pub fn read_clip(&self, o: &JobOptions) -> Result<Clip, Error> {
        select_frames(self.read_all_frames()?, o.frames, o.stride.unwrap_or(1))
    }

    /// Read and check the clip, every frame of it.
    pub fn read_all_frames(&self) -> Result<Clip, Error> {
        if self.input.is_dir() {
            Ok(Clip::from_frames_dir(&self.input, &self.files)?)
        } else {
            Ok(Clip::from_npz_with(&self.input, &self.files)?)
        }
    }

    fn to_json(&self) -> Value {
        let p = |x: &Option<PathBuf>| x.as_ref().map(|p| p.display().to_string());
        json!({
            "name": self.name,
            "input": self.input.display().to_string(),
            "depth": p(&self.files.depth),
            "intrinsics": p(&self.files.intrinsics),
            "extrinsics_file": p(&self.files.extrinsics),
            "extrinsics": match self.files.convention {
                crate::Extrinsics::WorldToCamera => "w2c",
                crate::Extrinsics::CameraToWorld => "c2w",
            },
            "depth_convention": match self.files.depth_convention {
                crate::DepthConvention::Z => "z",
                crate::DepthConvention::Euclidean => "euclidean",
            },
            "depth_scale": self.files.depth_scale,
        })
    }
}

impl Job {
    /// This job as a manifest line ([`parse_manifest_line`] reads it back; paths as they
    /// are, so absolute paths stay valid on every machine that mounts them alike).
    pub fn to_line(&self) -> String {
        let Value::Object(mut m) = self.to_json() else {
            unreachable!("to_json builds an object")
        };
        if let Value::Object(o) = self.options.to_json() {
            m.extend(o);
        }
        m.retain(|_, v| !v.is_null());
        Value::Object(m).to_string()
    }
}

fn default_name(input: &Path) -> Result<String, Error> {
    let stem = if input.is_dir() {
        input.file_name()
    } else {
        input.file_stem()
    };
    stem.and_then(|s| s.to_str())
        .map(str::to_string)
        .ok_or_else(|| Error::Input(format!("{}: cannot name a clip after it (not UTF-8?)", input.display())))
}

/// A clip name must be a plain folder name that does not collide with the run's own files.
fn check_name(name: &str) -> Result<(), Error> {
    let bad = name.is_empty()
        || name.starts_with('.')
        || name.contains(['/', '\\'])
        || name == SUMMARY_FILE
        || name == FAILURES_FILE;
    if bad {
        return Err(Error::Input(format!(
            "clip name `{name}`: use a plain folder name (no slashes, not starting with '.', not {SUMMARY_FILE} or {FAILURES_FILE})"
        )));
    }
    Ok(())
}

fn check_unique(jobs: &[Job]) -> Result<(), Error> {
    let mut seen = BTreeSet::new();
    for j in jobs {
        check_name(&j.name)?;
        if !seen.insert(j.name.as_str()) {
            return Err(Error::Input(format!(
                "two clips are named `{}`: names must be unique (they are the output folders)",
                j.name
            )));
        }
    }
    Ok(())
}

/// The official frame selection of a clip of `total` frames: every `stride`-th frame (at
/// least 1), the first `frames` of them.
pub fn frame_indices(total: usize, frames: Option<usize>, stride: usize) -> Vec<usize> {
    let mut idx: Vec<usize> = (0..total).step_by(stride.max(1)).collect();
    if let Some(n) = frames {
        idx.truncate(n);
    }
    idx
}

/// Use only the first `frames` frames after taking every `stride`-th (the official
/// selection, as `trackcraft3r track --frames/--stride` and `eval` do).
pub fn select_frames(clip: Clip, frames: Option<usize>, stride: usize) -> Result<Clip, Error> {
    if stride == 0 {
        return Err(Error::Input("stride must be at least 1".into()));
    }
    if frames == Some(0) {
        return Err(Error::Input("frames must be at least 1".into()));
    }
    let idx = frame_indices(clip.frames, frames, stride);
    if idx.len() == clip.frames {
        return Ok(clip);
    }
    // A subset of a validated clip's frames is valid: no second validation (which would
    // report the already masked depth pixels again).
    let hw = clip.height * clip.width;
    let mut out = clip.clone();
    out.rgb = idx
        .iter()
        .flat_map(|&f| clip.rgb[f * hw * 3..(f + 1) * hw * 3].iter().copied())
        .collect();
    out.depth = idx
        .iter()
        .flat_map(|&f| clip.depth[f * hw..(f + 1) * hw].iter().copied())
        .collect();
    out.w2c = idx.iter().map(|&f| clip.w2c[f]).collect();
    out.frames = idx.len();
    Ok(out)
}

/// The jobs of a folder, by name: every `*.npz` file, and every sub-folder of frames (its
/// depth, intrinsics and extrinsics taken from files inside it named `depth.npy`/`.npz` or a
/// `depth/` folder, `intrinsics.json`/`.npy`/`.npz`, `extrinsics.npy`/`.npz`). Hidden
/// entries are ignored.
pub fn jobs_from_dir(dir: &Path) -> Result<Vec<Job>, Error> {
    let rd = std::fs::read_dir(dir).map_err(|e| Error::Input(format!("cannot list {}: {e}", dir.display())))?;
    let mut jobs = Vec::new();
    for e in rd {
        let p = e
            .map_err(|e| Error::Input(format!("cannot list {}: {e}", dir.display())))?
            .path();
        let Some(file_name) = p.file_name().and_then(|s| s.to_str()) else {
            continue;
        };
        if file_name.starts_with('.') {
            continue;
        }
        let is_npz = p
            .extension()
            .and_then(|x| x.to_str())
            .is_some_and(|x| x.eq_ignore_ascii_case("npz"));
        if p.is_file() && is_npz {
            jobs.push(Job::new(&p)?);
        } else if p.is_dir() {
            let mut job = Job::new(&p)?;
            let find = |names: &[&str]| names.iter().map(|n| p.join(n)).find(|c| c.exists());
            job.files.depth = find(&["depth.npy", "depth.npz", "depth"]);
            job.files.intrinsics = find(&["intrinsics.json", "intrinsics.npy", "intrinsics.npz"]);
            job.files.extrinsics = find(&["extrinsics.npy", "extrinsics.npz"]);
            jobs.push(job);
        }
    }
    jobs.sort_by(|a, b| a.name.cmp(&b.name));
    check_unique(&jobs)?;
    Ok(jobs)
}

/// The jobs of `input`: a folder ([`jobs_from_dir`]) or a manifest file ([`read_manifest`]).
pub fn jobs_from(input: &Path) -> Result<Vec<Job>, Error> {
    if input.is_dir() {
        jobs_from_dir(input)
    } else if input.is_file() {
        read_manifest(input)
    } else {
        Err(Error::Input(format!(
            "{} does not exist (give a folder of clips or a JSON Lines manifest)",
            input.display()
        )))
    }
}

/// The jobs of a JSON Lines manifest (see the module docs), in file order.
pub fn read_manifest(path: &Path) -> Result<Vec<Job>, Error> {
    let text = std::fs::read_to_string(path)
        .map_err(|e| Error::Input(format!("cannot read the manifest {}: {e}", path.display())))?;
    let base = path.parent().unwrap_or(Path::new(""));
    let mut jobs = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let l = line.trim();
        if l.is_empty() || l.starts_with('#') {
            continue;
        }
        let job = parse_manifest_line(l, base)
            .map_err(|e| Error::Input(format!("{} line {}: {e}", path.display(), i + 1)))?;
        jobs.push(job);
    }
    check_unique(&jobs)?;
    Ok(jobs)
}

/// One manifest line; relative paths are joined to `base`.
pub fn parse_manifest_line(line: &str, base: &Path) -> Result<Job, Error> {
    let v: Value = serde_json::from_str(line).map_err(|e| Error::Input(format!("not JSON: {e}")))?;
    let Value::Object(m) = v else {
        return Err(Error::Input("expected a JSON object per line".into()));
    };
    const FILE_KEYS: [&str; 8] = [
        "name",
        "input",
        "depth",
        "intrinsics",
        "extrinsics_file",
        "extrinsics",
        "depth_convention",
        "depth_scale",
    ];
    let known = || FILE_KEYS.iter().chain(OPTION_KEYS.iter());
    if let Some(k) = m.keys().find(|k| !known().any(|x| x == k)) {
        let list: Vec<&str> = known().copied().collect();
        return Err(Error::Input(format!("unknown key `{k}` (known: {})", list.join(", "))));
    }
    let path = |k: &str| -> Result<Option<PathBuf>, Error> { Ok(json_str(&m, k)?.map(|s| base.join(s))) };
    let input = path("input")?.ok_or_else(|| Error::Input("missing `input` (a clip NPZ or frame folder)".into()))?;
    let mut job = Job::new(&input)?;
    if let Some(n) = json_str(&m, "name")? {
        job.name = n.to_string();
    }
    check_name(&job.name)?;
    job.files.depth = path("depth")?;
    job.files.intrinsics = path("intrinsics")?;
    job.files.extrinsics = path("extrinsics_file")?;
    if let Some(s) = json_str(&m, "extrinsics")? {
        job.files.convention = s.parse()?;
    }
    if let Some(s) = json_str(&m, "depth_convention")? {
        job.files.depth_convention = s.parse()?;
    }
    match m.get("depth_scale") {
        None | Some(Value::Null) => {}
        Some(v) => match v.as_f64() {
            Some(x) if x.is_finite() && x > 0.0 => job.files.depth_scale = x,
            _ => {
                return Err(Error::Input(format!(
                    "`depth_scale` must be a positive number, got {v}"
                )))
            }
        },
    }
    job.options = JobOptions::from_json(&m)?;
    Ok(job)
}

fn json_str<'a>(m: &'a Map<String, Value>, k: &str) -> Result<Option<&'a str>, Error> {
    match m.get(k) {
        None | Some(Value::Null) => Ok(None),
        Some(Value::String(s)) => Ok(Some(s.as_str())),
        Some(other) => Err(Error::Input(format!("`{k}` must be a string, got {other}"))),
    }
}

fn json_count(m: &Map<String, Value>, k: &str) -> Result<Option<usize>, Error> {
    match m.get(k) {
        None | Some(Value::Null) => Ok(None),
        Some(v) => v
            .as_u64()
            .map(|x| Some(x as usize))
            .ok_or_else(|| Error::Input(format!("`{k}` must be a non-negative integer, got {v}"))),
    }
}

/// The option keys of a manifest line.
pub const OPTION_KEYS: [&str; 9] = [
    "frames",
    "stride",
    "height",
    "width",
    "resize",
    "interleave_stride",
    "clip_frames",
    "frame_batch",
    "max_memory",
];

impl JobOptions {
    /// The options among a manifest line's keys ([`OPTION_KEYS`]; others are ignored here).
    pub fn from_json(m: &Map<String, Value>) -> Result<JobOptions, Error> {
        let count = |k: &str| json_count(m, k);
        let o = JobOptions {
            frames: count("frames")?,
            stride: count("stride")?,
            height: count("height")?,
            width: count("width")?,
            resize: json_str(m, "resize")?
                .map(|s| {
                    s.parse::<ResizeMode>()
                        .map_err(|_| Error::Input(format!("`resize` `{s}`: use stretch or pad")))
                })
                .transpose()?,
            interleave_stride: count("interleave_stride")?,
            clip_frames: count("clip_frames")?,
            frame_batch: count("frame_batch")?,
            max_memory: count("max_memory")?.map(|x| x as u64),
        };
        for (k, v) in [
            ("frames", o.frames),
            ("stride", o.stride),
            ("interleave_stride", o.interleave_stride),
        ] {
            if v == Some(0) {
                return Err(Error::Input(format!("`{k}` must be at least 1")));
            }
        }
        Ok(o)
    }
}

/// The outputs written for every clip besides `tracks.npz`.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Exports {
    /// `preview.gif`: track trails over the video.
    pub preview: bool,
    /// `tapip3d.npz`: the TAPIP3D / SpatialTrackerV2 layout for a grid of frame-0 points.
    pub tapip3d: bool,
    /// `exr/`: one float EXR per frame.
    pub exr: bool,
    /// `ply/`: one point cloud per frame, in this format.
    pub ply: Option<PlyFormat>,
    /// `tracks.csv`: the frame-0 pixels of a grid of this step (input pixels).
    pub csv_grid: Option<usize>,
    /// Grid step of `tapip3d.npz` in model pixels (default W/32).
    pub grid: Option<usize>,
    /// `viewer.html`: the interactive 3D viewer ([`crate::viewer`], default subsampling).
    pub viewer: bool,
}

impl Exports {
    fn to_json(&self) -> Value {
        json!({
            "preview": self.preview,
            "tapip3d": self.tapip3d,
            "exr": self.exr,
            "ply": self.ply.map(|f| match f {
                PlyFormat::Ascii => "ascii",
                PlyFormat::BinaryLittleEndian => "binary",
            }),
            "csv_grid": self.csv_grid,
            "grid": self.grid,
            "viewer": self.viewer,
        })
    }

    /// Write the exporters' files for `tracks` into `dir` (relative names returned).
    fn write(&self, dir: &Path, clip: &Clip, tracks: &Tracks, mode: ResizeMode) -> Result<Vec<String>, Error> {
        let mut out = Vec::new();
        if self.tapip3d {
            let step = self.grid.unwrap_or((tracks.width / 32).max(1));
            let uv = export::grid_pixels(tracks.width, tracks.height, step);
            let depth = export::model_depth(clip, tracks, mode);
            export::write_tapip3d(&dir.join("tapip3d.npz"), tracks, &depth, &uv)?;
            out.push("tapip3d.npz".to_string());
        }
        if self.exr {
            export::write_exr_dir(&dir.join("exr"), tracks)?;
            out.push("exr/".to_string());
        }
        if let Some(f) = self.ply {
            export::write_ply_dir(&dir.join("ply"), tracks, f, 0.5)?;
            out.push("ply/".to_string());
        }
        if let Some(step) = self.csv_grid {
            let uv: Vec<(f64, f64)> = export::grid_pixels(clip.width, clip.height, step)
                .into_iter()
                .map(|(u, v)| (u as f64, v as f64))
                .collect();
            let q = export::map_queries(&uv, (clip.height, clip.width), tracks, mode)?;
            export::write_csv(&dir.join("tracks.csv"), tracks, &q)?;
            out.push("tracks.csv".to_string());
        }
        if self.preview {
            let frames = export::render_preview(tracks, &export::PreviewOptions::default());
            export::write_preview(&dir.join("preview.gif"), &frames, 100)?;
            out.push("preview.gif".to_string());
        }
        if self.viewer {
            crate::viewer::write_viewer(
                &dir.join("viewer.html"),
                tracks,
                &crate::viewer::ViewerOptions::default(),
            )?;
            out.push("viewer.html".to_string());
        }
        Ok(out)
    }
}

/// What a batch does with every job.
#[derive(Clone, Debug)]
pub struct Settings {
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
}

/// What became of a clip.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Status {
    /// Tracked and committed in this run.
    Done,
    /// Already done by an earlier run (its record was read back).
    Skipped,
    /// Could not be tracked or written; see [`Record::error`].
    Failed,
}

impl Status {
    /// `"done"`, `"skipped"` or `"failed"`.
    pub fn as_str(self) -> &'static str {
        match self {
            Status::Done => "done",
            Status::Skipped => "skipped",
            Status::Failed => "failed",
        }
    }
}

/// The outcome of one clip: what [`run_job`] returns and `done.json` holds.
#[derive(Clone, Debug, PartialEq)]
pub struct Record {
    /// The job's name.
    pub clip: String,
    /// Done, skipped or failed.
    pub status: Status,
    /// Seconds the clip took (reading, tracking, writing); for a skipped clip, what it took
    /// when it was done.
    pub seconds: f64,
    /// Seconds of tracking alone.
    pub track_seconds: f64,
    /// Frames tracked.
    pub frames: usize,
    /// Files and folders in the clip's folder (`tracks.npz` first).
    pub outputs: Vec<String>,
    /// Warnings about the clip (masked depth, static camera, ...).
    pub warnings: Vec<String>,
    /// Why the clip failed.
    pub error: Option<String>,
    /// Metrics against ground truth, when the caller scored the clip.
    pub metrics: BTreeMap<String, f64>,
    /// The job and settings the outputs were made with.
    pub settings: Value,
}

impl Record {
    fn failed(clip: &str, error: String, seconds: f64, settings: Value) -> Record {
        Record {
            clip: clip.to_string(),
            status: Status::Failed,
            seconds,
            track_seconds: 0.0,
            frames: 0,
            outputs: Vec::new(),
            warnings: Vec::new(),
            error: Some(error),
            metrics: BTreeMap::new(),
            settings,
        }
    }

    /// As JSON (the `done.json` layout, plus `status` and `error`).
    pub fn to_json(&self) -> Value {
        let metrics: Map<String, Value> = self.metrics.iter().map(|(k, &v)| (k.clone(), json_f64(v))).collect();
        json!({
            "clip": self.clip,
            "status": self.status.as_str(),
            "seconds": self.seconds,
            "track_seconds": self.track_seconds,
            "frames": self.frames,
            "outputs": self.outputs,
            "warnings": self.warnings,
            "error": self.error,
            "metrics": metrics,
            "settings": self.settings,
        })
    }

    /// Read a record back from [`Record::to_json`]'s layout.
    pub fn from_json(v: &Value) -> Result<Record, Error> {
        let bad = |what: &str| Error::Input(format!("not a clip record: {what}"));
        let s = |k: &str| v.get(k).and_then(Value::as_str);
        let status = match s("status") {
            Some("done") => Status::Done,
            Some("skipped") => Status::Skipped,
            Some("failed") => Status::Failed,
            _ => return Err(bad("no `status`")),
        };
        let strings = |k: &str| -> Vec<String> {
            v.get(k)
                .and_then(Value::as_array)
                .map(|a| a.iter().filter_map(|x| x.as_str().map(str::to_string)).collect())
                .unwrap_or_default()
        };
        Ok(Record {
            clip: s("clip").ok_or_else(|| bad("no `clip`"))?.to_string(),
            status,
            seconds: v
                .get("seconds")
                .and_then(Value::as_f64)
                .ok_or_else(|| bad("no `seconds`"))?,
            track_seconds: v.get("track_seconds").and_then(Value::as_f64).unwrap_or(0.0),
            frames: v.get("frames").and_then(Value::as_u64).unwrap_or(0) as usize,
            outputs: strings("outputs"),
            warnings: strings("warnings"),
            error: s("error").map(str::to_string),
            metrics: v
                .get("metrics")
                .and_then(Value::as_object)
                .map(|m| {
                    m.iter()
                        .map(|(k, x)| (k.clone(), x.as_f64().unwrap_or(f64::NAN)))
                        .collect()
                })
                .unwrap_or_default(),
            settings: v.get("settings").cloned().unwrap_or(Value::Null),
        })
    }
}

fn json_f64(v: f64) -> Value {
    serde_json::Number::from_f64(v).map_or(Value::Null, Value::Number)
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
    let v: Value = serde_json::from_str(&text).ok()?;
    let r = Record::from_json(&v).ok()?;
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
pub fn fingerprint(job: &Job, s: &Settings) -> Value {
    let mut v = json!({
        "job": job.to_json(),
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
/// is skipped unless [`Settings::force`]. Never fails: problems with the clip (unreadable,
/// invalid, tracking or writing errors) come back as a [`Status::Failed`] record. With
/// `force`, a failed clip's earlier outputs are removed so that they do not stand in for it.
///
/// With [`Settings::score`], a clip with ground truth is scored and its metrics stored in the
/// record; ground truth that cannot be used (mis-shaped, no visible query) fails the clip.
pub fn run_job(tracker: &Tracker, job: &Job, s: &Settings) -> Record {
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

fn track_and_commit(
    tracker: &Tracker,
    job: &Job,
    s: &Settings,
    settings: &Value,
    dir: &Path,
    start: Instant,
) -> Result<Record, Error> {
    let o = job.options.or(&s.defaults);
    let all = job.read_all_frames()?;
    let stride = o.stride.unwrap_or(1);
    // The ground truth is checked before any model work, like the clip.
    let gt = match &s.score {
        Some(_) if !job.input.is_dir() => {
            crate::eval::GroundTruth::read_if_present(&job.input, &all, o.frames, stride)?
        }
        _ => None,
    };
    let clip = select_frames(all, o.frames, stride)?;
    let mode = o.resize.unwrap_or(tracker.settings().resize_mode);
    let opts = TrackOptions {
        height: o.height,
        width: o.width,
        resize: Some(mode),
        interleave_stride: o.interleave_stride,
        clip_frames: o.clip_frames.unwrap_or(12),
        frame_batch: o.frame_batch.unwrap_or(0),
        max_memory: o.max_memory,
        ..Default::default()
    };
    let tracks = tracker.track(&clip, &opts)?;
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

/// The totals of a run.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Summary {
    /// Clips tracked in this run.
    pub done: usize,
    /// Clips an earlier run had done.
    pub skipped: usize,
    /// Clips that failed, with their errors.
    pub failed: Vec<(String, String)>,
    /// Mean seconds per clip done in this run.
    pub seconds_per_clip: Option<f64>,
    /// Wall time of the run.
    pub wall_seconds: f64,
    /// Mean of every metric over the clips that have it (done or skipped).
    pub mean_metrics: BTreeMap<String, f64>,
}

impl Summary {
    /// Aggregate the records of a run that took `wall`.
    pub fn of(records: &[Record], wall: Duration) -> Summary {
        let mut s = Summary {
            wall_seconds: wall.as_secs_f64(),
            ..Default::default()
        };
        let mut secs = Vec::new();
        let mut sums: BTreeMap<&str, (f64, usize)> = BTreeMap::new();
        for r in records {
            match r.status {
                Status::Done => {
                    s.done += 1;
                    secs.push(r.seconds);
                }
                Status::Skipped => s.skipped += 1,
                Status::Failed => s.failed.push((r.clip.clone(), r.error.clone().unwrap_or_default())),
            }
            if r.status != Status::Failed {
                for (k, &v) in &r.metrics {
                    if v.is_finite() {
                        let e = sums.entry(k.as_str()).or_default();
                        e.0 += v;
                        e.1 += 1;
                    }
                }
            }
        }
        if !secs.is_empty() {
            s.seconds_per_clip = Some(secs.iter().sum::<f64>() / secs.len() as f64);
        }
        s.mean_metrics = sums.iter().map(|(k, &(t, n))| (k.to_string(), t / n as f64)).collect();
        s
    }

    /// As JSON (`summary.json`).
    pub fn to_json(&self) -> Value {
        let total = self.done + self.skipped + self.failed.len();
        json!({
            "clips": total,
            "done": self.done,
            "skipped": self.skipped,
            "failed": self.failed.len(),
            "seconds_per_clip": self.seconds_per_clip,
            "clips_per_second": (self.wall_seconds > 0.0 && self.done > 0).then(|| self.done as f64 / self.wall_seconds),
            "wall_seconds": self.wall_seconds,
            "failures": self.failed.iter().map(|(c, e)| json!({"clip": c, "error": e})).collect::<Vec<_>>(),
            "mean_metrics": self.mean_metrics.iter().map(|(k, &v)| (k.clone(), json_f64(v))).collect::<Map<_, _>>(),
        })
    }

    /// Write `summary.json` and `failures.jsonl` (one `{"clip", "error"}` per line, empty
    /// when nothing failed) into `output`, atomically.
    pub fn write(&self, output: &Path) -> Result<(), Error> {
        let body = serde_json::to_string_pretty(&self.to_json())
            .map_err(|e| Error::Input(format!("serializing the summary: {e}")))?;
        tc3r_io::atomic_write(&output.join(SUMMARY_FILE), |f| {
            std::io::Write::write_all(f, body.as_bytes())
        })?;
        write_failures(output, &self.failed)
    }
}

/// Write `failures.jsonl` into `output` atomically: one `{"clip", "error"}` per line.
pub fn write_failures(output: &Path, failed: &[(String, String)]) -> Result<(), Error> {
    let mut text = String::new();
    for (c, e) in failed {
        text.push_str(&json!({"clip": c, "error": e}).to_string());
        text.push('\n');
    }
    tc3r_io::atomic_write(&output.join(FAILURES_FILE), |f| {
        std::io::Write::write_all(f, text.as_bytes())
    })?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn manifest_lines_parse_with_relative_paths_and_refuse_typos() {
        let base = Path::new("/data");
        let j = parse_manifest_line(
            r#"{"input": "clips/a.npz", "frames": 4, "stride": 2, "resize": "pad", "extrinsics": "c2w", "depth": "d.npy"}"#,
            base,
        )
        .unwrap();
        assert_eq!(j.name, "a");
        assert_eq!(j.input, PathBuf::from("/data/clips/a.npz"));
        assert_eq!(j.files.depth, Some(PathBuf::from("/data/d.npy")));
        assert_eq!((j.options.frames, j.options.stride), (Some(4), Some(2)));
        assert_eq!(j.options.resize, Some(ResizeMode::Pad));
        assert_eq!(j.files.convention, crate::Extrinsics::CameraToWorld);
        let back = parse_manifest_line(&j.to_line(), Path::new("/elsewhere")).unwrap();
        assert_eq!(back.to_line(), j.to_line());
        assert_eq!(back.options, j.options);
        let j = parse_manifest_line(r#"{"input": "/abs/b.npz", "name": "bee"}"#, base).unwrap();
        assert_eq!((j.name.as_str(), j.input.as_path()), ("bee", Path::new("/abs/b.npz")));
        for (line, want) in [
            (r#"{"input": "a.npz", "frame": 3}"#, "unknown key `frame`"),
            (r#"{"name": "x"}"#, "missing `input`"),
            (r#"{"input": "a.npz", "stride": 0}"#, "stride"),
            (r#"{"input": "a.npz", "frames": "3"}"#, "non-negative integer"),
            (r#"{"input": "a.npz", "name": "../x"}"#, "plain folder name"),
            (r#"{"input": "a.npz", "resize": "crop"}"#, "stretch or pad"),
            (r#"[1, 2]"#, "JSON object"),
            (r#"{"input": "#, "not JSON"),
        ] {
            let e = parse_manifest_line(line, base).unwrap_err().to_string();
            assert!(e.contains(want), "{line}: {e}");
        }
    }

    #[test]
    fn duplicate_names_are_refused() {
        let a = Job::new("/x/a.npz").unwrap();
        let b = Job::new("/y/a.npz").unwrap();
        let e = check_unique(&[a, b]).unwrap_err().to_string();
        assert!(e.contains("two clips are named `a`"), "{e}");
    }

    #[test]
    fn records_round_trip_and_summaries_count() {
        let mut r = Record::failed("c", "boom".into(), 1.5, json!({"k": 1}));
        assert_eq!(Record::from_json(&r.to_json()).unwrap(), r);
        r.status = Status::Done;
        r.error = None;
        r.metrics.insert("aj".into(), 0.5);
        assert_eq!(Record::from_json(&r.to_json()).unwrap(), r);
        let mut r2 = r.clone();
        r2.seconds = 2.5;
        r2.metrics.insert("aj".into(), 0.7);
        let mut s2 = r.clone();
        s2.status = Status::Skipped;
        s2.metrics.insert("aj".into(), 0.9);
        let f = Record::failed("d", "bad npz".into(), 0.1, Value::Null);
        let s = Summary::of(&[r, r2, s2, f], Duration::from_secs(4));
        assert_eq!((s.done, s.skipped, s.failed.len()), (2, 1, 1));
        assert_eq!(s.seconds_per_clip, Some(2.0));
        assert!((s.mean_metrics["aj"] - 0.7).abs() < 1e-12);
        let j = s.to_json();
        assert_eq!(j["clips_per_second"], 0.5);
        assert_eq!(j["failures"][0]["error"], "bad npz");
    }
}
