//! The merged-weights cache: the DiT as loaded (every LoRA pair merged and rounded once to its
//! base weight's dtype, the constants folded: time embedding, t_mod, the embedded null context
//! and each block's cross-attention keys and values) written once to one safetensors file, so
//! a later load uploads it instead of merging again. Every tensor goes back to the device bit
//! for bit as it was, so a cached load tracks exactly as an uncached one.
//!
//! A cache file is valid for one [`MergeCache::key`]: a SHA-256 over the identities of
//! everything the merged tensors depend on (the two weight files' fingerprints, the model
//! configuration, the null context's bytes, the backend's identity (on the GPU: adapter, driver,
//! kernel family and precision), [`CACHE_FORMAT`] and this crate's
//! version). The key is stored in the file's metadata and every tensor's CRC-32 beside it; a
//! file with another key, a checksum that does not match, a missing or mis-shaped tensor, or a
//! truncated file is refused ([`CacheOutcome::Rebuilt`] says why) and written anew.

use std::path::{Path, PathBuf};

use tc3r_weights::sha256_hex;

/// The layout of a cache file. Change it whenever the cached tensors, their names or the way
/// they are computed change, so older files are not taken for current ones.
pub const CACHE_FORMAT: &str = "trackcraft3r-merged-dit/1";

/// Metadata keys of a cache file.
pub const META_FORMAT: &str = "format";
pub const META_KEY: &str = "key";

/// Where one model's merged DiT is cached, and the key a valid file carries.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct MergeCache {
    pub path: PathBuf,
    pub key: String,
}

impl MergeCache {
    /// The cache for `parts` (name, value pairs: what the merged tensors depend on) in `dir`:
    /// the key is a SHA-256 of [`CACHE_FORMAT`], this crate's version and the parts; the file
    /// `merged-dit-<first 16 hex digits of the key>.safetensors`.
    pub fn new(dir: &Path, parts: &[(&str, String)]) -> MergeCache {
        let mut text = format!("{CACHE_FORMAT}\nversion={}\n", env!("CARGO_PKG_VERSION"));
        for (name, value) in parts {
            text.push_str(name);
            text.push('=');
            text.push_str(value);
            text.push('\n');
        }
        let key = sha256_hex(text.as_bytes());
        MergeCache {
            path: dir.join(format!("merged-dit-{}.safetensors", &key[..16])),
            key,
        }
    }
}

/// What a load did with the merged-weights cache.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum CacheOutcome {
    /// No cache was asked for: every LoRA pair was merged.
    Disabled,
    /// The DiT came from the cache file: no merge ran.
    Hit(PathBuf),
    /// There was no cache file: the weights were merged and the file written.
    Written(PathBuf),
    /// A cache file was there but not valid for these inputs (`reason`): merged, and written
    /// anew over it.
    Rebuilt { path: PathBuf, reason: String },
    /// The weights were merged, but the cache file could not be written (`reason`); the load
    /// itself succeeded.
    WriteFailed { path: PathBuf, reason: String },
}

impl std::fmt::Display for CacheOutcome {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            CacheOutcome::Disabled => write!(f, "merged-weights cache off"),
            CacheOutcome::Hit(p) => write!(f, "merged weights from the cache {}", p.display()),
            CacheOutcome::Written(p) => write!(f, "merged weights cached in {}", p.display()),
            CacheOutcome::Rebuilt { path, reason } => {
                write!(f, "merged-weights cache {} rebuilt ({reason})", path.display())
            }
            CacheOutcome::WriteFailed { path, reason } => {
                write!(f, "merged weights could not be cached in {} ({reason})", path.display())
            }
        }
    }
}

/// The default directory of trackcraft3r's caches: `$TRACKCRAFT3R_CACHE`, else
/// `$XDG_CACHE_HOME/trackcraft3r`, else `~/.cache/trackcraft3r`; `None` when neither a cache
/// variable nor a home directory is set.
pub fn default_cache_dir() -> Option<PathBuf> {
    let var = |name| std::env::var_os(name).filter(|v| !v.is_empty()).map(PathBuf::from);
    var("TRACKCRAFT3R_CACHE")
        .or_else(|| var("XDG_CACHE_HOME").map(|d| d.join("trackcraft3r")))
        .or_else(|| var("HOME").map(|h| h.join(".cache").join("trackcraft3r")))
}
