//! Setup shared by the binary's end-to-end tests: the golden files, running the binary as a
//! user does (and failing on any panic), paths as arguments.
#![allow(dead_code)] // each test file uses its own share

use std::ffi::OsStr;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// A path under `tests/golden/`.
pub fn golden(p: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../tests/golden")
        .join(p)
}

/// Run the `trackcraft3r` binary; a panic message on stderr fails the test.
pub fn run<S: AsRef<OsStr>>(args: &[S]) -> Output {
    run_env(args, &[])
}

/// [`run`] with extra environment variables.
pub fn run_env<S: AsRef<OsStr>>(args: &[S], env: &[(&str, &str)]) -> Output {
    let out = Command::new(env!("CARGO_BIN_EXE_trackcraft3r"))
        .args(args)
        .envs(env.iter().copied())
        .output()
        .expect("run trackcraft3r");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!err.contains("panicked"), "the binary panicked: {err}");
    out
}

/// A path as an argument.
pub fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// What a run printed on stderr.
pub fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}
