//! The Hugging Face cache, laid out exactly as Python's `huggingface_hub` writes it, so
//! files it downloaded are found here and files downloaded here are found by it:
//!
//! ```text
//! {root}/models--{org}--{name}/
//!     blobs/{etag}                     the file contents, named by etag (sha256 or git sha1)
//!     blobs/{etag}.incomplete          a download in progress (resumed from its length)
//!     refs/{revision}                  the commit hash a branch or tag pointed to
//!     snapshots/{commit}/{file}        relative symlinks into ../../blobs/{etag}
//! {root}/.locks/models--{org}--{name}/{etag}.lock   held (flock) while a blob is written
//! ```
//!
//! The root is `HF_HUB_CACHE`, else `HUGGINGFACE_HUB_CACHE`, else `HF_HOME/hub`, else
//! `XDG_CACHE_HOME/huggingface/hub`, else `~/.cache/huggingface/hub` (huggingface_hub's
//! order; a leading `~` is expanded).

use std::fs;
use std::io::Read;
use std::path::{Path, PathBuf};

use crate::error::{io, Result};
use crate::proto::{self, MAX_REF_BYTES};
use crate::reference::{validate_repo_file, validate_revision, RepoId};

/// The cache root that huggingface_hub would use in this environment.
pub fn default_cache_dir() -> PathBuf {
    env_cache_dir(|k| std::env::var_os(k).filter(|v| !v.is_empty()).map(PathBuf::from))
}

/// [`default_cache_dir`] over any environment (tests pass a map).
pub fn env_cache_dir(var: impl Fn(&str) -> Option<PathBuf>) -> PathBuf {
    if let Some(p) = var("HF_HUB_CACHE").or_else(|| var("HUGGINGFACE_HUB_CACHE")) {
        return expand_home(p, &var);
    }
    hf_home(&var).join("hub")
}

/// Where libraries keep what they derive from Hub files (huggingface_hub's
/// `cached_assets_path`): `HF_ASSETS_CACHE`, else `HUGGINGFACE_ASSETS_CACHE`, else
/// `HF_HOME/assets`, then `{library}/{namespace}`. A fit for caches such as merged weights:
/// `assets_dir("trackcraft3r", "merged")`.
pub fn assets_dir(library: &str, namespace: &str) -> PathBuf {
    env_assets_dir(|k| std::env::var_os(k).filter(|v| !v.is_empty()).map(PathBuf::from))
        .join(library)
        .join(namespace)
}

/// The assets root of [`assets_dir`] over any environment.
pub fn env_assets_dir(var: impl Fn(&str) -> Option<PathBuf>) -> PathBuf {
    if let Some(p) = var("HF_ASSETS_CACHE").or_else(|| var("HUGGINGFACE_ASSETS_CACHE")) {
        return expand_home(p, &var);
    }
    hf_home(&var).join("assets")
}

/// The content id of a file in a Hugging Face cache: the sha256 that names its blob, when
/// `path` (a snapshot link or the blob itself) resolves to `.../blobs/{64 hex digits}`.
/// Downloads here are verified against that name, so it identifies the content without
/// reading it (`None` for any other file, or a git-sha1-named small file).
pub fn blob_sha256(path: &Path) -> Option<String> {
    let real = fs::canonicalize(path).ok()?;
    let name = real.file_name()?.to_str()?;
    let in_blobs = real.parent()?.file_name()? == "blobs";
    (in_blobs && name.len() == 64 && name.bytes().all(|c| c.is_ascii_hexdigit())).then(|| name.to_ascii_lowercase())
}

/// `HF_HOME`, else `XDG_CACHE_HOME/huggingface`, else `~/.cache/huggingface`.
pub(crate) fn hf_home(var: &impl Fn(&str) -> Option<PathBuf>) -> PathBuf {
    if let Some(p) = var("HF_HOME") {
        return expand_home(p, var);
    }
    let cache = var("XDG_CACHE_HOME")
        .map(|p| expand_home(p, var))
        .unwrap_or_else(|| home(var).join(".cache"));
    cache.join("huggingface")
}

fn home(var: &impl Fn(&str) -> Option<PathBuf>) -> PathBuf {
    var("HOME")
        .or_else(|| var("USERPROFILE"))
        .unwrap_or_else(|| PathBuf::from("."))
}

fn expand_home(p: PathBuf, var: &impl Fn(&str) -> Option<PathBuf>) -> PathBuf {
    match p.strip_prefix("~") {
        Ok(rest) => home(var).join(rest),
        Err(_) => p,
    }
}

/// A Hugging Face cache folder.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Cache {
    root: PathBuf,
}

impl Cache {
    pub fn new(root: impl Into<PathBuf>) -> Cache {
        Cache { root: root.into() }
    }

    /// The cache huggingface_hub uses here ([`default_cache_dir`]).
    pub fn from_env() -> Cache {
        Cache::new(default_cache_dir())
    }

    pub fn root(&self) -> &Path {
        &self.root
    }

    /// `{root}/models--org--name`.
    pub fn repo_dir(&self, repo: &RepoId) -> PathBuf {
        self.root.join(repo.folder_name())
    }

    pub(crate) fn blob_path(&self, repo: &RepoId, etag: &str) -> PathBuf {
        self.repo_dir(repo).join("blobs").join(etag)
    }

    pub(crate) fn incomplete_path(&self, repo: &RepoId, etag: &str) -> PathBuf {
        self.repo_dir(repo).join("blobs").join(format!("{etag}.incomplete"))
    }

    pub(crate) fn lock_path(&self, repo: &RepoId, etag: &str) -> PathBuf {
        self.root
            .join(".locks")
            .join(repo.folder_name())
            .join(format!("{etag}.lock"))
    }

    /// `snapshots/{commit}/{file}` (the file path validated by the caller).
    pub(crate) fn pointer_path(&self, repo: &RepoId, commit: &str, file: &str) -> PathBuf {
        let mut p = self.repo_dir(repo).join("snapshots").join(commit);
        for part in file.split('/') {
            p.push(part);
        }
        p
    }

    /// The commit a revision names in this cache: a full commit hash is itself, a branch
    /// or tag is what `refs/{revision}` holds (`None` if there is no such ref or it does
    /// not hold a commit hash).
    pub fn commit_of(&self, repo: &RepoId, revision: &str) -> Option<String> {
        if proto::is_commit_hash(revision) {
            return Some(revision.to_ascii_lowercase());
        }
        validate_revision(revision).ok()?;
        let mut p = self.repo_dir(repo).join("refs");
        for part in revision.split('/') {
            p.push(part);
        }
        read_ref(&p).ok()
    }

    /// The snapshot folder of a revision, if it is in the cache.
    pub fn snapshot_dir(&self, repo: &RepoId, revision: &str) -> Option<PathBuf> {
        let commit = self.commit_of(repo, revision)?;
        let d = self.repo_dir(repo).join("snapshots").join(commit);
        d.is_dir().then_some(d)
    }

    /// A cached file: `snapshots/{commit of revision}/{file}`, if it is there and its blob
    /// too (a dangling link is not a file).
    pub fn find(&self, repo: &RepoId, revision: &str, file: &str) -> Option<PathBuf> {
        validate_repo_file(file).ok()?;
        let commit = self.commit_of(repo, revision)?;
        let p = self.pointer_path(repo, &commit, file);
        p.is_file().then_some(p)
    }

    /// Records that `revision` (a branch or tag) points at `commit` (atomically: a
    /// temporary file renamed over the ref). A commit-hash revision needs no ref.
    pub(crate) fn write_ref(&self, repo: &RepoId, revision: &str, commit: &str) -> Result<()> {
        if revision == commit || proto::is_commit_hash(revision) {
            return Ok(());
        }
        validate_revision(revision)?;
        let mut p = self.repo_dir(repo).join("refs");
        for part in revision.split('/') {
            p.push(part);
        }
        if read_ref(&p).ok().as_deref() == Some(commit) {
            return Ok(());
        }
        let dir = p.parent().unwrap_or(&self.root).to_path_buf();
        fs::create_dir_all(&dir).map_err(io("create folder", &dir))?;
        let tmp = unique_sibling(&p, "tmp");
        fs::write(&tmp, commit).map_err(io("write", &tmp))?;
        fs::rename(&tmp, &p).map_err(|e| {
            let _ = fs::remove_file(&tmp);
            io("rename into place", &p)(e)
        })
    }

    /// Points `snapshots/{commit}/{file}` at `blobs/{etag}`: a relative symlink, made under
    /// a temporary name and renamed into place (readers never see a half-made entry). Where
    /// symlinks are unavailable (Windows without the privilege) the blob is copied.
    pub(crate) fn link(&self, repo: &RepoId, commit: &str, file: &str, etag: &str) -> Result<PathBuf> {
        let pointer = self.pointer_path(repo, commit, file);
        let dir = pointer.parent().unwrap_or(&self.root).to_path_buf();
        fs::create_dir_all(&dir).map_err(io("create folder", &dir))?;
        let depth = file.split('/').count() + 1; // {file parts - 1} + commit + snapshots
        let mut target = PathBuf::new();
        for _ in 0..depth {
            target.push("..");
        }
        target.push("blobs");
        target.push(etag);
        let tmp = unique_sibling(&pointer, "tmp");
        let made = symlink(&target, &tmp).or_else(|_| fs::copy(self.blob_path(repo, etag), &tmp).map(|_| ()));
        made.map_err(io("create link", &tmp))?;
        fs::rename(&tmp, &pointer).map_err(|e| {
            let _ = fs::remove_file(&tmp);
            io("rename into place", &pointer)(e)
        })?;
        Ok(pointer)
    }
}

#[cfg(unix)]
fn symlink(target: &Path, link: &Path) -> std::io::Result<()> {
    std::os::unix::fs::symlink(target, link)
}

#[cfg(windows)]
fn symlink(target: &Path, link: &Path) -> std::io::Result<()> {
    std::os::windows::fs::symlink_file(target, link)
}

#[cfg(not(any(unix, windows)))]
fn symlink(_: &Path, _: &Path) -> std::io::Result<()> {
    Err(std::io::Error::new(std::io::ErrorKind::Unsupported, "no symlinks"))
}

/// `path` + `.{pid}-{counter}.{ext}`: a name no other writer uses.
pub(crate) fn unique_sibling(path: &Path, ext: &str) -> PathBuf {
    use std::sync::atomic::{AtomicU64, Ordering};
    static N: AtomicU64 = AtomicU64::new(0);
    let n = N.fetch_add(1, Ordering::Relaxed);
    let mut name = path.file_name().map(|n| n.to_os_string()).unwrap_or_default();
    name.push(format!(".{}-{n}.{ext}", std::process::id()));
    path.with_file_name(name)
}

/// Repository paths (`/`-separated, sorted) of the files under a snapshot or refs folder:
/// links followed to files (`keep_dangling`: dangling links too), folders walked to a
/// bounded depth, temporary files skipped.
pub(crate) fn files_under(dir: &Path, keep_dangling: bool) -> Vec<String> {
    fn walk(dir: &Path, prefix: &str, depth: usize, keep_dangling: bool, out: &mut Vec<String>) {
        if depth > 32 || out.len() > proto::MAX_LISTING_FILES {
            return;
        }
        let Ok(rd) = fs::read_dir(dir) else { return };
        for e in rd.flatten() {
            let Some(name) = e.file_name().to_str().map(str::to_string) else {
                continue;
            };
            let rel = if prefix.is_empty() {
                name.clone()
            } else {
                format!("{prefix}/{name}")
            };
            match e.file_type() {
                Ok(t) if t.is_dir() => walk(&e.path(), &rel, depth + 1, keep_dangling, out),
                Ok(_) if !name.ends_with(".tmp") && (keep_dangling || e.path().is_file()) => out.push(rel),
                _ => {}
            }
        }
    }
    let mut out = Vec::new();
    walk(dir, "", 0, keep_dangling, &mut out);
    out.sort();
    out
}

/// Reads a ref file (at most [`MAX_REF_BYTES`] + 1 bytes) and parses it.
pub(crate) fn read_ref(p: &Path) -> Result<String> {
    let f = fs::File::open(p).map_err(io("open", p))?;
    let mut buf = Vec::new();
    f.take(MAX_REF_BYTES + 1).read_to_end(&mut buf).map_err(io("read", p))?;
    proto::parse_ref(&buf).map_err(|source| crate::HubError::BadResponse {
        url: p.display().to_string(),
        source,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::HashMap;

    fn env(pairs: &[(&str, &str)]) -> impl Fn(&str) -> Option<PathBuf> {
        let m: HashMap<String, PathBuf> = pairs.iter().map(|(k, v)| (k.to_string(), PathBuf::from(v))).collect();
        move |k| m.get(k).cloned()
    }

    #[test]
    fn cache_root_follows_huggingface_hub_order() {
        let all = [
            ("HOME", "/h"),
            ("XDG_CACHE_HOME", "/x"),
            ("HF_HOME", "/hf"),
            ("HUGGINGFACE_HUB_CACHE", "/old"),
            ("HF_HUB_CACHE", "/new"),
        ];
        for (n, want) in [
            (5, "/new"),
            (4, "/old"),
            (3, "/hf/hub"),
            (2, "/x/huggingface/hub"),
            (1, "/h/.cache/huggingface/hub"),
        ] {
            assert_eq!(env_cache_dir(env(&all[..n])), PathBuf::from(want), "{n} vars");
        }
        assert_eq!(
            env_cache_dir(env(&[("HOME", "/h"), ("HF_HOME", "~/hf")])),
            PathBuf::from("/h/hf/hub")
        );
    }

    #[test]
    fn refs_links_and_lookups() {
        let d = tempfile::tempdir().unwrap();
        let c = Cache::new(d.path());
        let r = RepoId::parse("o/n").unwrap();
        let commit = "0123456789abcdef0123456789abcdef01234567";
        let etag = "3f68cd45302c7b4b532d933e71d9e6e54b1c7d5e";
        assert_eq!(c.find(&r, "main", "a/b.json"), None);
        fs::create_dir_all(c.blob_path(&r, etag).parent().unwrap()).unwrap();
        fs::write(c.blob_path(&r, etag), b"{}").unwrap();
        let p = c.link(&r, commit, "a/b.json", etag).unwrap();
        assert_eq!(
            fs::read_link(&p).unwrap(),
            PathBuf::from(format!("../../../blobs/{etag}"))
        );
        assert_eq!(c.find(&r, "main", "a/b.json"), None, "no ref yet");
        assert_eq!(c.find(&r, commit, "a/b.json"), Some(p.clone()));
        c.write_ref(&r, "refs/pr/3", commit).unwrap();
        assert_eq!(
            fs::read_to_string(c.repo_dir(&r).join("refs/refs/pr/3")).unwrap(),
            commit
        );
        assert_eq!(c.find(&r, "refs/pr/3", "a/b.json"), Some(p));
        assert_eq!(fs::read(c.find(&r, commit, "a/b.json").unwrap()).unwrap(), b"{}");
        assert!(c.find(&r, commit, "../x").is_none());
        assert_eq!(
            blob_sha256(&c.find(&r, commit, "a/b.json").unwrap()),
            None,
            "git-sha1 blob"
        );
        let sha = "a948904f2f0f479b8f8197694b30184b0d2ed1c1cd2a1ec0fb85d299a192a447";
        fs::write(c.blob_path(&r, sha), b"w").unwrap();
        let w = c.link(&r, commit, "w.safetensors", sha).unwrap();
        assert_eq!(blob_sha256(&w).as_deref(), Some(sha));
        fs::write(c.repo_dir(&r).join("refs/main"), b"not a commit").unwrap();
        assert_eq!(c.commit_of(&r, "main"), None);
    }
}
