//! Progress of downloads: a hook the caller implements ([`Progress`]), nothing
//! ([`NoProgress`]), or a bar per file with rate and ETA ([`IndicatifProgress`]).

/// Told what a download is doing. Every method has an empty default.
pub trait Progress {
    /// A file starts (or resumes): its size when known, the bytes already on disk.
    fn start(&mut self, _file: &str, _total: Option<u64>, _resumed: u64) {}
    /// `bytes` more arrived.
    fn advance(&mut self, _bytes: u64) {}
    /// The server ignored the resume range (or the partial file was bad): back to 0.
    fn restart(&mut self) {}
    /// Something worth a line: waiting for another process's download of the same file,
    /// retrying after a network error.
    fn note(&mut self, _message: &str) {}
    /// The file is verified and in place.
    fn finish(&mut self, _file: &str) {}
}

/// Reports nothing.
#[derive(Debug, Default, Clone, Copy)]
pub struct NoProgress;

impl Progress for NoProgress {}

impl<P: Progress + ?Sized> Progress for &mut P {
    fn start(&mut self, file: &str, total: Option<u64>, resumed: u64) {
        (**self).start(file, total, resumed)
    }
    fn advance(&mut self, bytes: u64) {
        (**self).advance(bytes)
    }
    fn restart(&mut self) {
        (**self).restart()
    }
    fn note(&mut self, message: &str) {
        (**self).note(message)
    }
    fn finish(&mut self, file: &str) {
        (**self).finish(file)
    }
}

pub use bar::IndicatifProgress;

mod bar {
    use indicatif::{MultiProgress, ProgressBar, ProgressDrawTarget, ProgressStyle};

    /// One bar per file (bytes, total, rate, ETA) on standard error; notes print above.
    pub struct IndicatifProgress {
        multi: MultiProgress,
        bar: Option<ProgressBar>,
    }

    impl Default for IndicatifProgress {
        fn default() -> Self {
            Self::new()
        }
    }

    impl IndicatifProgress {
        pub fn new() -> Self {
            IndicatifProgress {
                multi: MultiProgress::with_draw_target(ProgressDrawTarget::stderr()),
                bar: None,
            }
        }

        /// Draws nothing (for tests and `--quiet`).
        pub fn hidden() -> Self {
            IndicatifProgress {
                multi: MultiProgress::with_draw_target(ProgressDrawTarget::hidden()),
                bar: None,
            }
        }
    }

    impl super::Progress for IndicatifProgress {
        fn start(&mut self, file: &str, total: Option<u64>, resumed: u64) {
            let bar = match total {
                Some(t) => {
                    let b = ProgressBar::new(t);
                    b.set_style(
                        ProgressStyle::with_template(
                            "{msg:30!} [{bar:30}] {bytes}/{total_bytes} {binary_bytes_per_sec} ETA {eta}",
                        )
                        .unwrap_or_else(|_| ProgressStyle::default_bar())
                        .progress_chars("=> "),
                    );
                    b
                }
                None => {
                    let b = ProgressBar::new_spinner();
                    b.set_style(
                        ProgressStyle::with_template("{msg:30!} {bytes} {binary_bytes_per_sec}")
                            .unwrap_or_else(|_| ProgressStyle::default_spinner()),
                    );
                    b
                }
            };
            let bar = self.multi.add(bar);
            bar.set_message(file.to_string());
            bar.set_position(resumed);
            bar.reset_eta();
            self.bar = Some(bar);
        }
        fn advance(&mut self, bytes: u64) {
            if let Some(b) = &self.bar {
                b.inc(bytes);
            }
        }
        fn restart(&mut self) {
            if let Some(b) = &self.bar {
                b.set_position(0);
                b.reset_eta();
            }
        }
        fn note(&mut self, message: &str) {
            let _ = self.multi.println(message);
        }
        fn finish(&mut self, _file: &str) {
            if let Some(b) = self.bar.take() {
                b.finish();
            }
        }
    }
}
