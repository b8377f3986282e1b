//! Where model files live: Hub references, the Hugging Face cache, and downloads into it.
//!
//! - [`ModelRef`] / [`HubRef`]: a weight argument is a local file, a local folder, or a Hub
//!   reference `org/name[@revision][:file]`, parsed strictly ([`RefError`]).
//! - [`Cache`]: the standard Hugging Face cache (`HF_HUB_CACHE`, `HF_HOME/hub`,
//!   `~/.cache/huggingface/hub`), read and written exactly as Python's `huggingface_hub`
//!   lays it out, so a user who ran the official pipeline has every file found with no
//!   download and no copy, and Python tools find what is downloaded here.
//!   [`Cache::list`] is `trackcraft3r models` (repo, revision, file, size, dtype).
//! - [`Hub`]: finds a file in the cache or downloads it there: resumable after a kill
//!   (HTTP `Range` on `blobs/{etag}.incomplete`), verified before it is renamed into place
//!   (sha256 = the LFS etag, git blob sha1 for small files; a mismatch leaves nothing),
//!   with a [`Progress`] hook, `HF_ENDPOINT`, `HF_TOKEN` (or the token file of `hf auth
//!   login`), `--include` patterns over the repository listing, and offline mode
//!   (`HF_HUB_OFFLINE=1`) with an error naming what is missing and how to fetch it.
//! - [`proto`]: the protocol's parsers (headers, listing JSON, refs), total and fuzzed.
//!
//! ```no_run
//! # fn main() -> tc3r_hub::Result<()> {
//! use tc3r_hub::{Hub, ModelRef, NoProgress};
//! let hub = Hub::from_env()?;
//! let base = ModelRef::parse("Wan-AI/Wan2.1-T2V-1.3B")?;
//! let path = hub.resolve(&base, Some("diffusion_pytorch_model.safetensors"), &mut NoProgress)?;
//! for f in hub.cache().list(None, true)? {
//!     println!("{} {} {} {:?}", f.repo, f.revision_label(), f.file, f.size);
//! }
//! # let _ = path; Ok(()) }
//! ```
//!
//! # Why not the `hf-hub` crate
//!
//! The Hub protocol is small (a `HEAD` on `resolve`, a `GET` with `Range`, one listing
//! call); what matters is the cache layout and the guarantees around it. `hf-hub` 0.4's
//! blocking API (on ureq 2) writes the same layout but resumes from its own
//! `blobs/{etag}.part` files (not the `.incomplete` ones huggingface_hub uses), never
//! verifies a checksum, uses the server's etag as a path unchecked, has no offline mode
//! and finds cached files through `refs/main` only; `hf-hub` 1.x is async on reqwest and
//! tokio with the Xet client (a dependency tree many times this workspace's).
//! So this crate speaks the protocol itself on `ureq` 3 (blocking, HTTP/1.1, rustls with
//! the `ring` provider and the bundled Mozilla roots, as Python's `certifi`): about a
//! dozen small crates, no async runtime, no C toolchain beyond `ring`'s, nothing that
//! interacts with wgpu's dependency set. Hashes come from RustCrypto `sha2`/`sha1`,
//! patterns from `glob` (fnmatch semantics), the lock from `fs4` (the same `flock` that
//! huggingface_hub's `filelock` takes on the same `.locks/` files).

pub mod cache;
pub mod error;
pub mod hub;
pub mod listing;
pub mod progress;
pub mod proto;
pub mod reference;

pub use cache::{assets_dir, blob_sha256, default_cache_dir, Cache};
pub use error::{HubError, ProtoError, RefError, Result};
pub use hub::{Hub, Snapshot, DEFAULT_ENDPOINT};
pub use listing::{tensor_dtypes, CachedFile, TensorDtypes};
pub use progress::IndicatifProgress;
pub use progress::{NoProgress, Progress};
pub use reference::{HubRef, ModelRef, RepoId, DEFAULT_REVISION};
