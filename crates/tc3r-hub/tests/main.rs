//! tc3r-hub's integration tests (downloads and the cache shared with huggingface_hub), one module per file, in one test binary:
//! one compile and one link against the workspace and its dependencies instead of one per file.

mod common;
mod download;
mod python_interop;
