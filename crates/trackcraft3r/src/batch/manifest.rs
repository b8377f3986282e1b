//! The JSON Lines manifest: one [`Job`] per line, read by serde ([`Job`]'s `Deserialize`,
//! unknown keys refused), with errors that name the line and the key.

use std::path::{Path, PathBuf};

use serde::de::DeserializeOwned;
use serde::Serialize;
use serde_json::{Map, Value};

use super::job::{check_name, check_unique, default_name};
use super::Job;
use crate::Error;

/// What is wrong with a manifest line (or with a JSON object of job options).
#[derive(Debug, thiserror::Error)]
pub enum ManifestError {
    /// The text is not JSON.
    #[error("not JSON: {0}")]
    NotJson(serde_json::Error),
    /// The JSON is not an object.
    #[error("expected a JSON object (one per line)")]
    NotObject,
    /// A key that no field has (a typo would otherwise silently change nothing).
    #[error("unknown key `{key}` (known: {})", .known.join(", "))]
    UnknownKey {
        /// The key.
        key: String,
        /// Every key a line may have.
        known: Vec<String>,
    },
    /// A line without its clip.
    #[error("missing `input` (a clip NPZ or frame folder)")]
    MissingInput,
    /// A value of the wrong type or out of range.
    #[error("`{key}`: {message}")]
    Value {
        /// The key.
        key: String,
        /// What is wrong with its value.
        message: String,
    },
    /// Values that are each valid but not together.
    #[error("{0}")]
    Invalid(serde_json::Error),
    /// A line that reads but does not make a job (e.g. its name).
    #[error(transparent)]
    Job(Box<Error>),
    /// An error of line `line` (1-based) of the manifest `path` (the message says all; no
    /// separate source, so that a printed error chain does not repeat it).
    #[error("{} line {line}: {error}", .path.display())]
    Line {
        /// The manifest.
        path: PathBuf,
        /// The line number, from 1.
        line: usize,
        /// What is wrong with the line.
        error: Box<ManifestError>,
    },
}

/// The jobs of a JSON Lines manifest (see the module docs of [`crate::batch`]), in file
/// order.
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
        let job = parse_line(l, base).map_err(|e| ManifestError::Line {
            path: path.to_path_buf(),
            line: i + 1,
            error: Box::new(e),
        })?;
        jobs.push(job);
    }
    check_unique(&jobs)?;
    Ok(jobs)
}

/// One manifest line; relative paths are joined to `base`.
pub fn parse_manifest_line(line: &str, base: &Path) -> Result<Job, Error> {
    Ok(parse_line(line, base)?)
}

fn parse_line(line: &str, base: &Path) -> Result<Job, ManifestError> {
    let m = object(line)?;
    if !m.contains_key("input") {
        return Err(ManifestError::MissingInput);
    }
    let named = m.contains_key("name");
    let sample = Job {
        name: String::new(),
        input: PathBuf::new(),
        files: Default::default(),
        options: Default::default(),
    };
    let mut job: Job = keyed(m, "input", &sample)?;
    job.input = base.join(&job.input);
    for p in [
        &mut job.files.depth,
        &mut job.files.intrinsics,
        &mut job.files.extrinsics,
    ]
    .into_iter()
    .flatten()
    {
        *p = base.join(&*p);
    }
    let bad = |e: Error| ManifestError::Job(Box::new(e));
    if !named {
        job.name = default_name(&job.input).map_err(bad)?;
    }
    check_name(&job.name).map_err(bad)?;
    Ok(job)
}

/// A `T` from a JSON object text of its keys, errors naming the key.
pub(super) fn from_json_object<T: DeserializeOwned + Serialize + Default>(text: &str) -> Result<T, ManifestError> {
    keyed(object(text)?, "", &T::default())
}

/// The object of a line; `null` values are dropped (a key set to `null` is a key not given).
fn object(text: &str) -> Result<Map<String, Value>, ManifestError> {
    match serde_json::from_str(text).map_err(ManifestError::NotJson)? {
        Value::Object(mut m) => {
            m.retain(|_, v| !v.is_null());
            Ok(m)
        }
        _ => Err(ManifestError::NotObject),
    }
}

/// Deserialize `m` as a `T` (`sample`: any `T`, whose serialized keys are the known ones);
/// on failure, find the key at fault by reading each key alone (with the `required` key
/// beside it) and name it. Every value is a scalar, so a key's validity does not depend on
/// the others.
fn keyed<T: DeserializeOwned + Serialize>(
    m: Map<String, Value>,
    required: &str,
    sample: &T,
) -> Result<T, ManifestError> {
    let known: Vec<String> = match serde_json::to_value(sample) {
        Ok(Value::Object(k)) => k.into_iter().map(|(k, _)| k).collect(),
        _ => Vec::new(),
    };
    if let Some(k) = m.keys().find(|k| !known.contains(k)) {
        return Err(ManifestError::UnknownKey { key: k.clone(), known });
    }
    let whole = match T::deserialize(&Value::Object(m.clone())) {
        Ok(t) => return Ok(t),
        Err(e) => e,
    };
    let alone = |k: &str, v: &Value| {
        let mut one = Map::new();
        if let Some(r) = m.get(required) {
            one.insert(required.to_string(), r.clone());
        }
        one.insert(k.to_string(), v.clone());
        T::deserialize(&Value::Object(one)).err()
    };
    match m.iter().find_map(|(k, v)| alone(k, v).map(|e| (k, e))) {
        Some((k, e)) => Err(ManifestError::Value {
            key: k.clone(),
            message: e.to_string(),
        }),
        None => Err(ManifestError::Invalid(whole)),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tc3r_track::resize::ResizeMode;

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
}
