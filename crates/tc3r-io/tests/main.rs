//! tc3r-io's integration tests (NPY/NPZ, images and video), one module per file, in one test binary:
//! one compile and one link against the workspace and its dependencies instead of one per file.

mod golden;
mod untrusted;
mod video;
