//! What became of each clip ([`Record`], its `done.json`) and of the run ([`Summary`],
//! `summary.json` and `failures.jsonl`).

use std::collections::BTreeMap;
use std::path::Path;
use std::time::Duration;

use serde_json::{json, Map, Value};

use super::{FAILURES_FILE, SUMMARY_FILE};
use crate::Error;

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

/// The outcome of one clip: what [`run_job`](super::run_job) returns and `done.json` holds.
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
    pub(super) fn failed(clip: &str, error: String, seconds: f64, settings: Value) -> Record {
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

    /// Read a record back from the text of [`Record::to_json`]'s layout (a `done.json`).
    pub fn from_json_str(text: &str) -> Result<Record, Error> {
        let v: Value = serde_json::from_str(text).map_err(|e| Error::Input(format!("a record is not JSON: {e}")))?;
        Record::from_json(&v)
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
