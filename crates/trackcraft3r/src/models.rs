//! Where the model files come from. Every weight argument is a local file, a folder, or a
//! Hugging Face Hub reference `org/name[@revision][:file]` ([`tc3r_hub::ModelRef`]), found in
//! the shared Hub cache first (so files the official Python pipeline downloaded are used in
//! place) and downloaded into it when missing, unless offline. Without arguments the set is
//! the official one ([`ModelFiles::official`]); `--model-dir` names one folder holding it
//! ([`ModelFiles::in_dir`]).
//!
//! The null text context is a product of the umT5 encoder: given as a file it is used as is;
//! otherwise it is computed once from the T5 file and kept in trackcraft3r's cache
//! ([`tc3r_model::default_cache_dir`]`/null-context/`), keyed by what identifies the T5 file
//! (its content fingerprint, or its Hub commit), so the 11 GB T5 file is not needed again.

use std::path::{Path, PathBuf};

use tc3r_hub::{Hub, HubRef, ModelRef, Progress, RepoId};
use tc3r_weights::{fingerprint, sha256_hex, PthFile};

use crate::Error;

/// The base DiT's repository (Wan2.1-T2V-1.3B, which also holds the T5 encoder).
pub const BASE_REPO: &str = "Wan-AI/Wan2.1-T2V-1.3B";
/// The base DiT's file in [`BASE_REPO`].
pub const BASE_FILE: &str = "diffusion_pytorch_model.safetensors";
/// The TrackCraft3R checkpoint's repository.
pub const CHECKPOINT_REPO: &str = "trackcraft3r/checkpoint";
/// The checkpoint's file in [`CHECKPOINT_REPO`].
pub const CHECKPOINT_FILE: &str = "model.safetensors";
/// The umT5 encoder the null context comes from (in the base model's repository).
pub const T5_FILE: &str = "models_t5_umt5-xxl-enc-bf16.pth";
/// The Depth Anything 3 model of TrackCraft3R's official preprocessing (`preprocess_da3.py`).
pub const DA3_REPO: &str = "depth-anything/DA3NESTED-GIANT-LARGE";
/// The files of a DA3 model folder, as the Hub publishes them.
pub const DA3_FILES: [&str; 2] = ["config.json", "model.safetensors"];
/// The DA3 folder's name inside a `--model-dir` (its `model.safetensors` would clash with the
/// checkpoint's).
pub const DA3_DIR: &str = "da3";
/// A null-context file's name in a model folder.
pub const NULL_CONTEXT_FILE: &str = "null_context.safetensors";
/// Rows of the null context (the T5 text length the DiT was trained with).
pub const NULL_CONTEXT_ROWS: usize = 512;

/// The weight arguments of one model, as given (paths, folders or Hub references).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ModelFiles {
    /// The base DiT.
    pub base: String,
    /// The TrackCraft3R checkpoint.
    pub checkpoint: String,
    /// The null text context; `None`: computed from [`ModelFiles::t5`] (and cached).
    pub null_context: Option<String>,
    /// The umT5 encoder the null context is computed from.
    pub t5: String,
    /// The Depth Anything 3 model (a folder of [`DA3_FILES`], or a Hub repository) that gives
    /// depth and cameras to inputs without them.
    pub da3: String,
}

impl ModelFiles {
    /// The official files: the base DiT and T5 of `Wan-AI/Wan2.1-T2V-1.3B`, the checkpoint of
    /// `trackcraft3r/checkpoint`, the null context computed from the T5 file once.
    pub fn official() -> ModelFiles {
        ModelFiles {
            base: format!("{BASE_REPO}:{BASE_FILE}"),
            checkpoint: format!("{CHECKPOINT_REPO}:{CHECKPOINT_FILE}"),
            null_context: None,
            t5: format!("{BASE_REPO}:{T5_FILE}"),
            da3: DA3_REPO.to_string(),
        }
    }

    /// Every file in one folder under its released name (`diffusion_pytorch_model.safetensors`,
    /// `model.safetensors`, and `null_context.safetensors` or `models_t5_umt5-xxl-enc-bf16.pth`);
    /// the null context falls back to the official T5 file when the folder has neither. DA3 is
    /// the subfolder [`DA3_DIR`] when it holds a `config.json`, else the official [`DA3_REPO`].
    pub fn in_dir(dir: &Path) -> ModelFiles {
        let file = |name: &str| dir.join(name).to_string_lossy().into_owned();
        let t5 = dir.join(T5_FILE);
        ModelFiles {
            base: file(BASE_FILE),
            checkpoint: file(CHECKPOINT_FILE),
            null_context: dir.join(NULL_CONTEXT_FILE).exists().then(|| file(NULL_CONTEXT_FILE)),
            t5: if t5.exists() {
                file(T5_FILE)
            } else {
                format!("{BASE_REPO}:{T5_FILE}")
            },
            da3: if dir.join(DA3_DIR).join(DA3_FILES[0]).is_file() {
                file(DA3_DIR)
            } else {
                DA3_REPO.to_string()
            },
        }
    }
}

/// Turns weight arguments into local files through the Hub cache.
pub struct Resolver {
    hub: Hub,
    progress: Box<dyn Progress + Send>,
}

impl Resolver {
    /// The Hub as the environment configures it (`HF_ENDPOINT`, `HF_TOKEN`, `HF_HUB_CACHE`, ...;
    /// offline with `HF_HUB_OFFLINE=1` or `offline`), reporting downloads to `progress`.
    pub fn from_env(offline: bool, progress: Box<dyn Progress + Send>) -> Result<Resolver, Error> {
        let hub = Hub::from_env()?;
        let offline = offline || hub.is_offline();
        Ok(Resolver {
            hub: hub.offline(offline),
            progress,
        })
    }

    /// Over an explicit Hub client (tests: a loopback endpoint and a private cache).
    pub fn new(hub: Hub, progress: Box<dyn Progress + Send>) -> Resolver {
        Resolver { hub, progress }
    }

    /// The local file `reference` names: itself (a folder: its `default_file`), or a Hub file
    /// (its `:file`, else `default_file`) found in the cache or downloaded.
    pub fn resolve(&mut self, reference: &str, default_file: &str) -> Result<PathBuf, Error> {
        let r = ModelRef::parse(reference)?;
        Ok(self.hub.resolve(&r, Some(default_file), self.progress.as_mut())?)
    }

    /// The DA3 model folder `reference` names: a folder as is (a file: the folder holding it),
    /// or a Hub repository whose [`DA3_FILES`] are found in the cache or downloaded (both land
    /// in one snapshot folder, which is returned).
    pub fn da3_dir(&mut self, reference: &str) -> Result<PathBuf, Error> {
        match ModelRef::parse(reference)? {
            ModelRef::Path(p) if p.is_file() => Ok(p.parent().map_or_else(|| PathBuf::from("."), Path::to_path_buf)),
            ModelRef::Path(p) => Ok(p),
            ModelRef::Hub(h) => {
                let mut dir: Option<PathBuf> = None;
                for f in DA3_FILES {
                    let r = ModelRef::Hub(HubRef {
                        file: Some(f.to_string()),
                        ..h.clone()
                    });
                    let path = self.hub.resolve(&r, None, self.progress.as_mut())?;
                    let parent = path.parent().map(Path::to_path_buf);
                    match (&dir, parent) {
                        (None, p) => dir = p,
                        (Some(d), Some(p)) if *d == p => {}
                        (Some(d), p) => {
                            return Err(Error::Input(format!(
                                "{reference}: {f} resolved to {}, not beside the other DA3 files in {}",
                                p.unwrap_or_default().display(),
                                d.display()
                            )))
                        }
                    }
                }
                dir.ok_or_else(|| Error::Input(format!("{reference}: no DA3 folder")))
            }
        }
    }

    /// The null context of `files`: its file when one is given, else the cached product of
    /// its T5 file, computed (and cached in `cache_dir`) when there is none yet. A T5 file on
    /// the Hub is identified by its commit, so once the null context is cached the T5 file
    /// itself is not needed (nor downloaded) again.
    pub fn null_context(&mut self, files: &ModelFiles, cache_dir: Option<&Path>) -> Result<PathBuf, Error> {
        if let Some(nc) = &files.null_context {
            return self.resolve(nc, NULL_CONTEXT_FILE);
        }
        let t5_ref = ModelRef::parse(&files.t5)?;
        let Some(dir) = cache_dir else {
            return Err(Error::Input(format!(
                "no null context given and no cache folder to keep one computed from {}: pass \
                 --null-context (make one with `trackcraft3r null-context`) or set TRACKCRAFT3R_CACHE",
                files.t5
            )));
        };
        let cached = |identity: &str| {
            dir.join("null-context").join(format!(
                "null-context-{}.safetensors",
                &sha256_hex(identity.as_bytes())[..16]
            ))
        };
        // The identity before the T5 file is read: a Hub file's commit, when the cache knows it.
        let hub_identity = |h: &HubRef, commit: &str| {
            let file = h.file.as_deref().unwrap_or(T5_FILE);
            format!("hub:{}@{commit}:{file}", h.repo)
        };
        if let ModelRef::Hub(h) = &t5_ref {
            if let Some(commit) = self.hub.cache().commit_of(&h.repo, h.revision()) {
                let p = cached(&hub_identity(h, &commit));
                if tc3r_model::read_null_context(&p).is_ok() {
                    return Ok(p);
                }
            }
        }
        let t5 = self.hub.resolve(&t5_ref, Some(T5_FILE), self.progress.as_mut())?;
        let identity = match &t5_ref {
            ModelRef::Hub(h) => {
                let commit = commit_in_snapshot(&t5, &h.repo).unwrap_or_else(|| h.revision().to_string());
                hub_identity(h, &commit)
            }
            ModelRef::Path(_) => format!("file:{}", fingerprint(&PthFile::open(&t5)?)?),
        };
        let out = cached(&identity);
        if tc3r_model::read_null_context(&out).is_ok() {
            return Ok(out);
        }
        if let Some(parent) = out.parent() {
            std::fs::create_dir_all(parent)
                .map_err(|e| Error::Input(format!("creating the cache folder {}: {e}", parent.display())))?;
        }
        self.progress
            .note(&format!("computing the null context from {} (once)", t5.display()));
        let (data, shape) = tc3r_model::t5::null_context_from_pth(&t5, NULL_CONTEXT_ROWS)?;
        tc3r_model::t5::write_null_context(&out, &data, shape)?;
        Ok(out)
    }
}

/// The commit of a file resolved into the Hub cache (`.../models--org--name/snapshots/<commit>/file`).
fn commit_in_snapshot(path: &Path, repo: &RepoId) -> Option<String> {
    let mut parts = path.components().map(|c| c.as_os_str().to_string_lossy().into_owned());
    parts.find(|c| *c == repo.folder_name())?;
    (parts.next()? == "snapshots").then_some(())?;
    parts.next()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn official_and_folder_sets() {
        let o = ModelFiles::official();
        assert_eq!(o.base, "Wan-AI/Wan2.1-T2V-1.3B:diffusion_pytorch_model.safetensors");
        assert_eq!(o.checkpoint, "trackcraft3r/checkpoint:model.safetensors");
        assert!(o.null_context.is_none());
        let d = std::env::temp_dir().join(format!("tc3r-model-files-{}", std::process::id()));
        std::fs::create_dir_all(&d).unwrap();
        let f = ModelFiles::in_dir(&d);
        assert!(f.base.ends_with(BASE_FILE) && f.null_context.is_none());
        assert_eq!(f.t5, o.t5, "no T5 in the folder: the official one");
        assert_eq!(
            (o.da3.as_str(), f.da3.as_str()),
            (DA3_REPO, DA3_REPO),
            "no da3/ in the folder"
        );
        std::fs::create_dir_all(d.join(DA3_DIR)).unwrap();
        std::fs::write(d.join(DA3_DIR).join("config.json"), b"{}").unwrap();
        assert_eq!(PathBuf::from(ModelFiles::in_dir(&d).da3), d.join(DA3_DIR));
        std::fs::write(d.join(NULL_CONTEXT_FILE), b"x").unwrap();
        assert!(ModelFiles::in_dir(&d)
            .null_context
            .unwrap()
            .ends_with(NULL_CONTEXT_FILE));
    }

    #[test]
    fn da3_folders_from_paths_and_the_hub_cache() {
        let root = std::env::temp_dir().join(format!("tc3r-da3-cache-{}", std::process::id()));
        let commit = "0123456789abcdef0123456789abcdef01234567";
        let snap = root.join("models--depth-anything--DA3-TEST/snapshots").join(commit);
        std::fs::create_dir_all(&snap).unwrap();
        std::fs::create_dir_all(root.join("models--depth-anything--DA3-TEST/refs")).unwrap();
        std::fs::write(root.join("models--depth-anything--DA3-TEST/refs/main"), commit).unwrap();
        for f in DA3_FILES {
            std::fs::write(snap.join(f), b"{}").unwrap();
        }
        let hub = Hub::new(tc3r_hub::Cache::new(&root)).offline(true);
        let mut r = Resolver::new(hub, Box::new(tc3r_hub::NoProgress));
        // a Hub repository: the snapshot folder holding both files, found offline
        assert_eq!(r.da3_dir("depth-anything/DA3-TEST").unwrap(), snap);
        // a folder as is; a file: its folder
        assert_eq!(r.da3_dir(snap.to_str().unwrap()).unwrap(), snap);
        assert_eq!(
            r.da3_dir(snap.join("model.safetensors").to_str().unwrap()).unwrap(),
            snap
        );
        // a repository the cache lacks, offline: an error naming it, not a download
        let e = r.da3_dir("depth-anything/DA3-MISSING").unwrap_err().to_string();
        assert!(e.contains("DA3-MISSING"), "{e}");
        let _ = std::fs::remove_dir_all(&root);
    }

    #[test]
    fn commit_from_a_snapshot_path() {
        let repo = RepoId::parse("Wan-AI/Wan2.1-T2V-1.3B").unwrap();
        let p = Path::new("/c/hub/models--Wan-AI--Wan2.1-T2V-1.3B/snapshots/abc123/models_t5.pth");
        assert_eq!(commit_in_snapshot(p, &repo).as_deref(), Some("abc123"));
        assert_eq!(commit_in_snapshot(Path::new("/x/models_t5.pth"), &repo), None);
    }
}
