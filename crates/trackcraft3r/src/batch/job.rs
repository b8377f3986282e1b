//! One clip to track ([`Job`]) with its per-clip options ([`JobOptions`]), and the jobs of a
//! folder.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use tc3r_track::resize::ResizeMode;
use tc3r_track::Settings;

use super::{FAILURES_FILE, SUMMARY_FILE};
use crate::{Clip, ClipFiles, Error, TrackOptions};

/// Per-clip options: the frame selection and the tracking options of one clip, as the batch
/// manifest, the batch's defaults (`trackcraft3r batch` flags, Python's `defaults`) and the
/// command line give them. `None` takes the batch's default ([`JobOptions::or`]), then the
/// model's ([`Settings`]).
///
/// As JSON, every field is a key of the same name (a manifest line's option keys); unknown
/// keys are refused.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct JobOptions {
    /// Use only the first N frames (after `stride`).
    #[serde(deserialize_with = "at_least_one")]
    pub frames: Option<usize>,
    /// Take every S-th frame (default 1: all).
    #[serde(deserialize_with = "at_least_one")]
    pub stride: Option<usize>,
    /// Model height (multiple of 16).
    #[serde(deserialize_with = "count")]
    pub height: Option<usize>,
    /// Model width (multiple of 16).
    #[serde(deserialize_with = "count")]
    pub width: Option<usize>,
    /// Stretch or pad.
    pub resize: Option<ResizeMode>,
    /// Long videos: the interleave stride.
    #[serde(deserialize_with = "at_least_one")]
    pub interleave_stride: Option<usize>,
    /// Long videos: the longest clip, frame 0 included (12).
    #[serde(deserialize_with = "count")]
    pub clip_frames: Option<usize>,
    /// Frames per VAE pass (0: automatic).
    #[serde(deserialize_with = "count")]
    pub frame_batch: Option<usize>,
    /// Peak device memory budget in bytes.
    #[serde(deserialize_with = "count")]
    pub max_memory: Option<u64>,
}

/// The longest model clip when the options do not say (the training clip length).
pub const DEFAULT_CLIP_FRAMES: usize = 12;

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

    /// The options of a JSON object text of option keys (Python's `defaults`); errors name
    /// the key.
    pub fn from_json_str(text: &str) -> Result<JobOptions, Error> {
        Ok(super::manifest::from_json_object(text)?)
    }

    /// As JSON (every key, `null` where unset: the form the clip records hold).
    pub fn to_json(&self) -> serde_json::Value {
        serde_json::to_value(self).expect("options serialize")
    }

    /// The stride of the frame selection (default 1: every frame).
    pub fn stride_or_one(&self) -> usize {
        self.stride.unwrap_or(1)
    }

    /// `clip` with these options' frames selected ([`Clip::select_frames`]).
    pub fn select_frames(&self, clip: Clip) -> Result<Clip, Error> {
        Ok(clip.select_frames(self.frames, self.stride_or_one())?)
    }

    /// The resize mode of a run with these options on a model with `settings`.
    pub fn resize_mode(&self, settings: &Settings) -> ResizeMode {
        self.resize.unwrap_or(settings.resize_mode)
    }

    /// The tracking options of these options (no progress or cancel token, explicit runs
    /// from the model's settings): unset sizes and the resize mode follow the model's
    /// settings, `clip_frames` defaults to [`DEFAULT_CLIP_FRAMES`], `frame_batch` to 0
    /// (planned).
    pub fn track_options(&self) -> TrackOptions {
        TrackOptions {
            height: self.height,
            width: self.width,
            resize: self.resize,
            interleave_stride: self.interleave_stride,
            clip_frames: self.clip_frames.unwrap_or(DEFAULT_CLIP_FRAMES),
            frame_batch: self.frame_batch.unwrap_or(0),
            max_memory: self.max_memory,
            ..Default::default()
        }
    }
}

/// An optional non-negative integer.
fn count<'de, D, T>(d: D) -> Result<Option<T>, D::Error>
where
    D: serde::Deserializer<'de>,
    T: TryFrom<u64>,
{
    struct Count<T>(std::marker::PhantomData<T>);
    impl<'de, T: TryFrom<u64>> serde::de::Visitor<'de> for Count<T> {
        type Value = Option<T>;
        fn expecting(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
            f.write_str("a non-negative integer")
        }
        fn visit_u64<E: serde::de::Error>(self, v: u64) -> Result<Self::Value, E> {
            T::try_from(v)
                .map(Some)
                .map_err(|_| E::custom(format!("{v} is too large")))
        }
        fn visit_none<E: serde::de::Error>(self) -> Result<Self::Value, E> {
            Ok(None)
        }
        fn visit_unit<E: serde::de::Error>(self) -> Result<Self::Value, E> {
            Ok(None)
        }
        fn visit_some<D: serde::Deserializer<'de>>(self, d: D) -> Result<Self::Value, D::Error> {
            d.deserialize_u64(self)
        }
    }
    d.deserialize_option(Count(std::marker::PhantomData))
}

/// An optional positive integer (a frame count or step).
fn at_least_one<'de, D: serde::Deserializer<'de>>(d: D) -> Result<Option<usize>, D::Error> {
    match count::<D, usize>(d)? {
        Some(0) => Err(serde::de::Error::custom("must be at least 1")),
        n => Ok(n),
    }
}

/// One clip to track: a batch manifest line.
///
/// As JSON it is one object: `name`, `input`, the file keys of [`ClipFiles`] and the option
/// keys of [`JobOptions`] (see [`super::parse_manifest_line`]).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Job {
    /// Unique name: the clip's output folder `<output>/<name>/` (default: the input's file
    /// or folder name).
    #[serde(default)]
    pub name: String,
    /// An NPZ clip, a folder of frames or a video.
    #[serde(serialize_with = "tc3r_track::clip::files::serialize_path")]
    pub input: PathBuf,
    /// Depth and camera files (replacing an NPZ's arrays). A frame folder or video without
    /// any gets its depth and cameras from DA3 ([`super::Batch::geometry`]).
    #[serde(flatten)]
    pub files: ClipFiles,
    /// Frame selection and tracking options of this clip.
    #[serde(flatten)]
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
        o.select_frames(self.read_all_frames()?)
    }

    /// Whether the clip gets its depth and cameras from DA3: a frame folder or video with none
    /// of the depth, intrinsics and extrinsics files.
    pub fn needs_geometry(&self) -> bool {
        let f = &self.files;
        let frames = self.input.is_dir() || tc3r_io::video::is_video_path(&self.input);
        frames && f.depth.is_none() && f.intrinsics.is_none() && f.extrinsics.is_none()
    }

    /// Read and check the clip, every frame of it.
    pub fn read_all_frames(&self) -> Result<Clip, Error> {
        if self.input.is_dir() {
            Ok(Clip::from_frames_dir(&self.input, &self.files)?)
        } else if tc3r_io::video::is_video_path(&self.input) {
            let all = tc3r_io::video::VideoOptions::default();
            Ok(Clip::from_video(&self.input, &all, &self.files)?)
        } else {
            Ok(Clip::from_npz_with(&self.input, &self.files)?)
        }
    }

    /// The clip's name, input and files as JSON (every key; the form the clip records hold).
    pub(crate) fn source_json(&self) -> serde_json::Value {
        // Paths serialize lossily and numbers as numbers (NaN as null): this cannot fail.
        let mut v = serde_json::to_value(&self.files).expect("clip files serialize");
        v["name"] = self.name.clone().into();
        v["input"] = self.input.display().to_string().into();
        v
    }

    /// This job as a manifest line ([`super::parse_manifest_line`] reads it back; paths as
    /// they are, so absolute paths stay valid on every machine that mounts them alike).
    pub fn to_line(&self) -> String {
        let serde_json::Value::Object(mut m) = serde_json::to_value(self).expect("a job serializes") else {
            unreachable!("a job serializes to an object")
        };
        m.retain(|_, v| !v.is_null());
        serde_json::Value::Object(m).to_string()
    }
}

pub(super) fn default_name(input: &Path) -> Result<String, Error> {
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
pub(super) fn check_name(name: &str) -> Result<(), Error> {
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

pub(super) fn check_unique(jobs: &[Job]) -> Result<(), Error> {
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

/// The jobs of a folder, by name: every `*.npz` file and every video (depth and cameras from
/// DA3), and every sub-folder of frames (its depth, intrinsics and extrinsics taken from
/// files inside it named `depth.npy`/`.npz` or a `depth/` folder, `intrinsics.json`/`.npy`/
/// `.npz`, `extrinsics.npy`/`.npz`; without any, from DA3). Hidden entries are ignored.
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
        if p.is_file() && (is_npz || tc3r_io::video::is_video_path(&p)) {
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

/// The jobs of `input`: a folder ([`jobs_from_dir`]) or a manifest file
/// ([`super::read_manifest`]).
pub fn jobs_from(input: &Path) -> Result<Vec<Job>, Error> {
    if input.is_dir() {
        jobs_from_dir(input)
    } else if input.is_file() {
        super::read_manifest(input)
    } else {
        Err(Error::Input(format!(
            "{} does not exist (give a folder of clips or a JSON Lines manifest)",
            input.display()
        )))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn duplicate_names_are_refused() {
        let a = Job::new("/x/a.npz").unwrap();
        let b = Job::new("/y/a.npz").unwrap();
        let e = check_unique(&[a, b]).unwrap_err().to_string();
        assert!(e.contains("two clips are named `a`"), "{e}");
    }
}
