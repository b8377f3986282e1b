//! Model references as users type them: a local file, a local folder, or a Hub reference
//! `org/name[@revision][:file]`.
//!
//! ```
//! use tc3r_hub::{HubRef, ModelRef};
//! let r: HubRef = "Wan-AI/Wan2.1-T2V-1.3B@main:diffusion_pytorch_model.safetensors".parse().unwrap();
//! assert_eq!(r.repo.as_str(), "Wan-AI/Wan2.1-T2V-1.3B");
//! assert_eq!(r.revision(), "main");
//! assert_eq!(r.file.as_deref(), Some("diffusion_pytorch_model.safetensors"));
//! // A path that exists is a path; one that does not must be a well-formed Hub reference.
//! assert!(matches!(ModelRef::parse("trackcraft3r/checkpoint").unwrap(), ModelRef::Hub(_)));
//! assert!(ModelRef::parse("weights/missing.safetensors").is_err());
//! ```

use std::fmt;
use std::path::{Path, PathBuf};
use std::str::FromStr;

use crate::error::RefError;

/// The branch a reference without `@revision` means.
pub const DEFAULT_REVISION: &str = "main";

/// Longest repository id the Hub accepts (`org/name`), as huggingface_hub checks it.
const MAX_REPO_ID: usize = 96;
/// Longest revision and file path accepted here.
const MAX_REVISION: usize = 255;
const MAX_FILE: usize = 1024;

/// File extensions that mark a non-existing `a/b.ext` as a mistyped local path rather than
/// a repository name (no Hub repository is called `x.safetensors`).
const FILE_EXTENSIONS: &[&str] = &["safetensors", "pth", "pt", "bin", "ckpt", "json", "npz", "npy", "gguf"];

/// A model repository on the Hub: `org/name`, validated as the Hub validates it (ASCII
/// letters, digits, `-`, `_`, `.`; no `--` or `..`; each part starts and ends with a letter,
/// digit or `_`; at most 96 characters).
#[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct RepoId(String);

impl RepoId {
    pub fn parse(s: &str) -> Result<RepoId, RefError> {
        let bad = |reason: &str| RefError::BadRepoId {
            input: s.to_string(),
            reason: reason.to_string(),
        };
        if s.len() > MAX_REPO_ID {
            return Err(bad("longer than 96 characters"));
        }
        let Some((org, name)) = s.split_once('/') else {
            return Err(bad("expected org/name"));
        };
        for part in [org, name] {
            if part.is_empty() {
                return Err(bad("expected org/name, both non-empty"));
            }
            if let Some(c) = part
                .chars()
                .find(|c| !(c.is_ascii_alphanumeric() || matches!(c, '-' | '_' | '.')))
            {
                return Err(bad(&format!("character {c:?} (allowed: letters, digits, - _ .)")));
            }
            let word = |c: char| c.is_ascii_alphanumeric() || c == '_';
            if !part.starts_with(word) || !part.ends_with(word) {
                return Err(bad("each part must start and end with a letter, digit or _"));
            }
        }
        if s.contains("--") || s.contains("..") {
            return Err(bad("`--` and `..` are not allowed"));
        }
        Ok(RepoId(s.to_string()))
    }

    pub fn as_str(&self) -> &str {
        &self.0
    }

    /// The repository's folder in the cache: `models--org--name`.
    pub fn folder_name(&self) -> String {
        format!("models--{}", self.0.replace('/', "--"))
    }

    /// The inverse of [`RepoId::folder_name`] (`None` for any other folder).
    pub fn from_folder_name(folder: &str) -> Option<RepoId> {
        let rest = folder.strip_prefix("models--")?;
        let (org, name) = rest.split_once("--")?;
        RepoId::parse(&format!("{org}/{name}")).ok()
    }
}

impl fmt::Display for RepoId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

impl FromStr for RepoId {
    type Err = RefError;
    fn from_str(s: &str) -> Result<Self, RefError> {
        RepoId::parse(s)
    }
}

/// A revision: a branch, a tag, `refs/pr/N` or a commit hash. It names a file under
/// `refs/` in the cache, so it must be a clean relative path: ASCII letters, digits and
/// `- _ . /`, no empty, `.` or `..` component, at most 255 characters.
pub fn validate_revision(rev: &str) -> Result<(), RefError> {
    let bad = |reason: &str| RefError::BadRevision {
        input: rev.to_string(),
        reason: reason.to_string(),
    };
    if rev.is_empty() {
        return Err(bad("empty"));
    }
    if rev.len() > MAX_REVISION {
        return Err(bad("longer than 255 characters"));
    }
    if let Some(c) = rev
        .chars()
        .find(|c| !(c.is_ascii_alphanumeric() || matches!(c, '-' | '_' | '.' | '/')))
    {
        return Err(bad(&format!("character {c:?} (allowed: letters, digits, - _ . /)")));
    }
    if rev.split('/').any(|p| p.is_empty() || p == "." || p == "..") {
        return Err(bad("empty, `.` or `..` path component"));
    }
    Ok(())
}

/// A file path inside a repository (`/`-separated, relative): no empty, `.` or `..`
/// component, no backslash, NUL or control character, at most 1024 bytes.
pub fn validate_repo_file(file: &str) -> Result<(), RefError> {
    let bad = |reason: &str| RefError::BadFile {
        input: file.to_string(),
        reason: reason.to_string(),
    };
    if file.is_empty() {
        return Err(bad("empty"));
    }
    if file.len() > MAX_FILE {
        return Err(bad("longer than 1024 bytes"));
    }
    if let Some(c) = file.chars().find(|c| c.is_control() || *c == '\\') {
        return Err(bad(&format!("character {c:?}")));
    }
    if file.split('/').any(|p| p.is_empty() || p == "." || p == "..") {
        return Err(bad(
            "empty, `.` or `..` path component (paths are relative, `/`-separated)",
        ));
    }
    Ok(())
}

/// A Hub reference: `org/name[@revision][:file]`. Without a revision it means the `main`
/// branch; without a file, the whole snapshot (a folder).
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub struct HubRef {
    pub repo: RepoId,
    /// `None`: [`DEFAULT_REVISION`].
    pub revision: Option<String>,
    pub file: Option<String>,
}

impl HubRef {
    /// Parses strictly: the first `:` ends the repository (and revision) part, the first
    /// `@` before it starts the revision.
    pub fn parse(s: &str) -> Result<HubRef, RefError> {
        if s.is_empty() {
            return Err(RefError::Empty);
        }
        let (head, file) = match s.split_once(':') {
            Some((h, f)) => (h, Some(f)),
            None => (s, None),
        };
        let (repo, revision) = match head.split_once('@') {
            Some((r, v)) => (r, Some(v)),
            None => (head, None),
        };
        let repo = RepoId::parse(repo)?;
        if let Some(v) = revision {
            validate_revision(v)?;
        }
        if let Some(f) = file {
            validate_repo_file(f)?;
        }
        Ok(HubRef {
            repo,
            revision: revision.map(str::to_string),
            file: file.map(str::to_string),
        })
    }

    pub fn new(repo: RepoId) -> HubRef {
        HubRef {
            repo,
            revision: None,
            file: None,
        }
    }

    /// The revision, `main` when none was given.
    pub fn revision(&self) -> &str {
        self.revision.as_deref().unwrap_or(DEFAULT_REVISION)
    }

    /// The same reference naming `file` (replacing any file it named).
    pub fn with_file(&self, file: &str) -> Result<HubRef, RefError> {
        validate_repo_file(file)?;
        Ok(HubRef {
            file: Some(file.to_string()),
            ..self.clone()
        })
    }
}

impl fmt::Display for HubRef {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}", self.repo)?;
        if let Some(r) = &self.revision {
            write!(f, "@{r}")?;
        }
        if let Some(p) = &self.file {
            write!(f, ":{p}")?;
        }
        Ok(())
    }
}

impl FromStr for HubRef {
    type Err = RefError;
    fn from_str(s: &str) -> Result<Self, RefError> {
        HubRef::parse(s)
    }
}

/// What a weight argument names: a local path (file or folder) or a Hub reference.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum ModelRef {
    Path(PathBuf),
    Hub(HubRef),
}

impl ModelRef {
    /// An existing file or folder is a path (it wins over a Hub reference of the same
    /// spelling, as in the Python ecosystem). Anything else must be a Hub reference; a
    /// string that does not look like one (no `org/name` part, an absolute or `./` path, a
    /// name ending in a weight-file extension such as `.safetensors`) is a missing path.
    pub fn parse(s: &str) -> Result<ModelRef, RefError> {
        if s.is_empty() {
            return Err(RefError::Empty);
        }
        let p = Path::new(s);
        if p.exists() {
            return Ok(ModelRef::Path(p.to_path_buf()));
        }
        if !looks_like_hub_ref(s) {
            return Err(RefError::NotFound { input: s.to_string() });
        }
        HubRef::parse(s).map(ModelRef::Hub)
    }
}

impl From<PathBuf> for ModelRef {
    fn from(p: PathBuf) -> ModelRef {
        ModelRef::Path(p)
    }
}

impl From<HubRef> for ModelRef {
    fn from(r: HubRef) -> ModelRef {
        ModelRef::Hub(r)
    }
}

impl fmt::Display for ModelRef {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            ModelRef::Path(p) => write!(f, "{}", p.display()),
            ModelRef::Hub(r) => write!(f, "{r}"),
        }
    }
}

/// Whether a string that names no existing path was meant as a Hub reference.
fn looks_like_hub_ref(s: &str) -> bool {
    let head = s.split(':').next().unwrap_or(s);
    let repo = head.split('@').next().unwrap_or(head);
    if repo.starts_with(['.', '/', '~']) || repo.contains('\\') || repo.matches('/').count() != 1 {
        return false;
    }
    let name = repo.rsplit('/').next().unwrap_or(repo);
    let ext = name.rsplit_once('.').map(|(_, e)| e.to_ascii_lowercase());
    !matches!(ext, Some(e) if FILE_EXTENSIONS.contains(&e.as_str()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn full_reference_round_trips() {
        for s in [
            "trackcraft3r/checkpoint",
            "trackcraft3r/checkpoint:model.safetensors",
            "Wan-AI/Wan2.1-T2V-1.3B@main:diffusion_pytorch_model.safetensors",
            "org/name@refs/pr/12:sub/dir/f.bin",
            "org/name@0123456789abcdef0123456789abcdef01234567",
            "a_b/c.d-e:x:y.json",
        ] {
            let r = HubRef::parse(s).unwrap();
            assert_eq!(r.to_string(), s);
        }
        let r = HubRef::parse("a_b/c.d-e:x:y.json").unwrap();
        assert_eq!(
            r.file.as_deref(),
            Some("x:y.json"),
            "the first colon ends the repo part"
        );
        assert_eq!(HubRef::parse("o/n").unwrap().revision(), "main");
    }

    #[test]
    fn malformed_references_name_the_part() {
        let kind = |e: &RefError| match e {
            RefError::Empty => "Empty",
            RefError::NotFound { .. } => "NotFound",
            RefError::BadRepoId { .. } => "BadRepoId",
            RefError::BadRevision { .. } => "BadRevision",
            RefError::BadFile { .. } => "BadFile",
        };
        for (s, want) in [
            ("", "Empty"),
            ("noslash", "BadRepoId"),
            ("a/b/c", "BadRepoId"),
            ("/b", "BadRepoId"),
            ("a--x/b", "BadRepoId"),
            ("a/b..c", "BadRepoId"),
            ("a/-b", "BadRepoId"),
            ("a/b.", "BadRepoId"),
            ("a/b c", "BadRepoId"),
            ("a/é", "BadRepoId"),
            ("a/b@", "BadRevision"),
            ("a/b@x/../y", "BadRevision"),
            ("a/b@x//y", "BadRevision"),
            ("a/b@x y", "BadRevision"),
            ("a/b@x@y", "BadRevision"),
            ("a/b:", "BadFile"),
            ("a/b:/abs", "BadFile"),
            ("a/b:x/../../etc", "BadFile"),
            ("a/b:x\\y", "BadFile"),
            ("a/b:x\ny", "BadFile"),
            ("a/b:./x", "BadFile"),
        ] {
            let e = HubRef::parse(s).expect_err(s);
            assert_eq!(kind(&e), want, "{s:?}: {e}");
        }
        let long = format!("o/{}", "n".repeat(95));
        assert!(HubRef::parse(&long).is_err());
    }

    #[test]
    fn paths_win_and_missing_paths_are_not_hub_refs() {
        let dir = tempfile::tempdir().unwrap();
        let f = dir.path().join("w.safetensors");
        std::fs::write(&f, b"x").unwrap();
        let s = f.to_str().unwrap();
        assert_eq!(ModelRef::parse(s).unwrap(), ModelRef::Path(f.clone()));
        let d = dir.path().to_str().unwrap();
        assert_eq!(ModelRef::parse(d).unwrap(), ModelRef::Path(dir.path().to_path_buf()));
        for missing in [
            "weights/base.safetensors",
            "./org/name",
            "/abs/org/name",
            "x.pth",
            "a/b/c.bin",
            "~/m/x",
        ] {
            assert!(
                matches!(ModelRef::parse(missing), Err(RefError::NotFound { .. })),
                "{missing}"
            );
        }
        assert!(matches!(ModelRef::parse("org/na me"), Err(RefError::BadRepoId { .. })));
        assert!(matches!(
            ModelRef::parse("org/name@main:model.safetensors").unwrap(),
            ModelRef::Hub(_)
        ));
    }

    #[test]
    fn cache_folder_names() {
        let r = RepoId::parse("Wan-AI/Wan2.1-T2V-1.3B").unwrap();
        assert_eq!(r.folder_name(), "models--Wan-AI--Wan2.1-T2V-1.3B");
        assert_eq!(RepoId::from_folder_name(&r.folder_name()), Some(r));
        assert_eq!(RepoId::from_folder_name("datasets--a--b"), None);
        assert_eq!(RepoId::from_folder_name("models--gpt2"), None);
    }
}
