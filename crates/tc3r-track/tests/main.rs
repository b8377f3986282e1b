//! tc3r-track's integration tests (golden parity, the memory planner, the merge cache and the released sizes), one module per file, in one test binary:
//! one compile and one link against the workspace and its dependencies instead of one per file.

mod common;
mod da3_chunks;
mod da3_geometry;
mod da3_golden;
mod da3_memory;
mod da3_preprocess;
mod golden;
mod memory;
mod merge_cache;
mod metrics;
mod released_size;
mod resize_golden;
