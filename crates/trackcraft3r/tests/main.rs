//! trackcraft3r's integration tests (the embedding API, its errors and the viewer), one module per file, in one test binary:
//! one compile and one link against the workspace and its dependencies instead of one per file.

mod common;
mod errors;
mod facade;
mod geometry;
mod viewer;
