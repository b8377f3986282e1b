//! What `batch` and `eval` tell about a run: progress over the clips (a bar on a terminal,
//! one line per clip otherwise), the headline metrics, and the partial failure behind exit
//! status 2.

use std::collections::BTreeMap;
use std::io::IsTerminal;
use std::path::PathBuf;
use std::time::Instant;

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

/// The headline metrics of the summary table: (key, column title).
pub(crate) const HEADLINE: [(&str, &str); 3] = [
    ("average_jaccard_th05", "AJ"),
    ("average_pts_within_thresh_th05", "APD3D"),
    ("occlusion_accuracy_th05", "OA"),
];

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

/// `, AJ 0.7160 APD3D 0.8580 OA 0.9005` of a clip's (or the run's mean) metrics; empty
/// when the clip was not scored.
pub(crate) fn headline(m: &BTreeMap<String, f64>) -> String {
    HEADLINE
        .iter()
        .filter_map(|(k, title)| m.get(*k).map(|v| format!(" {title} {v:.4}")))
        .collect::<Vec<_>>()
        .join("")
        .replacen(' ', ", ", 1)
}
