//! tc3r-model's integration tests (checkpoint plans, T5, DA3 configs and fuzzed inputs), one module per file, in one test binary:
//! one compile and one link against the workspace and its dependencies instead of one per file.

mod da3_config;
mod plan;
mod t5;
mod untrusted;
