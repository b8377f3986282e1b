//! trackcraft3r-cli's integration tests (the `trackcraft3r` binary as a user runs it), one module per file, in one test binary:
//! one compile and one link against the workspace and its dependencies instead of one per file.

mod batch;
mod cli;
mod common;
mod demo;
mod eval;
mod frames;
mod geometry;
mod hub;
mod track_inputs;
mod untrusted;
