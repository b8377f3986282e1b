//! tc3r-weights's integration tests (safetensors, .pth and fuzzed containers), one module per file, in one test binary:
//! one compile and one link against the workspace and its dependencies instead of one per file.

mod file;
mod pth;
mod untrusted;
