//! What the cache holds, for `trackcraft3r models`: every file of every model snapshot,
//! with the refs pointing at its commit, its size and the dtypes of its tensors (read from
//! a safetensors header or a `.pth` pickle through `tc3r-weights`; no tensor data is read).

use std::collections::BTreeMap;
use std::fmt;
use std::fs;
use std::path::{Path, PathBuf};

use tc3r_weights::{DType, PthFile, TensorFile};

use crate::cache::{files_under, read_ref, Cache};
use crate::error::{io, Result};
use crate::proto;
use crate::reference::RepoId;

/// Tensor counts per dtype of one weight file.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TensorDtypes(pub BTreeMap<DType, usize>);

impl fmt::Display for TensorDtypes {
    /// `BF16`, or `BF16 x 240 + F32 x 3` when mixed.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.0.len() == 1 {
            if let Some(d) = self.0.keys().next() {
                return write!(f, "{d}");
            }
        }
        let parts: Vec<String> = self.0.iter().map(|(d, n)| format!("{d} x {n}")).collect();
        if parts.is_empty() {
            f.write_str("(no tensors)")
        } else {
            f.write_str(&parts.join(" + "))
        }
    }
}

/// The dtypes of a `.safetensors` or `.pth`/`.pt`/`.bin` (torch zip) file; `None` for other
/// files and for files that do not parse.
pub fn tensor_dtypes(path: &Path) -> Option<TensorDtypes> {
    let ext = path.extension()?.to_str()?.to_ascii_lowercase();
    let index = match ext.as_str() {
        "safetensors" => TensorFile::open(path).ok()?.index().clone(),
        "pth" | "pt" | "bin" => PthFile::open(path).ok()?.index().clone(),
        _ => return None,
    };
    let mut counts = BTreeMap::new();
    for t in index.tensors.values() {
        *counts.entry(t.dtype).or_insert(0) += 1;
    }
    Some(TensorDtypes(counts))
}

/// One file of one cached snapshot.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct CachedFile {
    pub repo: RepoId,
    pub commit: String,
    /// Branches and tags (`refs/...`) that point at `commit`, sorted.
    pub refs: Vec<String>,
    /// Path inside the repository.
    pub file: String,
    /// `snapshots/{commit}/{file}`.
    pub path: PathBuf,
    /// `None` when the snapshot entry is a dangling link (its blob was deleted).
    pub size: Option<u64>,
    /// Filled when asked for, for weight files.
    pub dtypes: Option<TensorDtypes>,
}

impl CachedFile {
    /// The revision to show: the refs, else the commit's first 12 digits.
    pub fn revision_label(&self) -> String {
        if self.refs.is_empty() {
            self.commit.chars().take(12).collect()
        } else {
            self.refs.join(",")
        }
    }
}

impl Cache {
    /// Every file of every model snapshot in the cache (`repo`: one repository only),
    /// sorted by repository, commit and path; `dtypes` reads each weight file's header.
    /// A cache that does not exist yet holds nothing.
    pub fn list(&self, repo: Option<&RepoId>, dtypes: bool) -> Result<Vec<CachedFile>> {
        let mut repos = Vec::new();
        match repo {
            Some(r) => repos.push(r.clone()),
            None => {
                let rd = match fs::read_dir(self.root()) {
                    Ok(rd) => rd,
                    Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Vec::new()),
                    Err(e) => return Err(io("read folder", self.root())(e)),
                };
                for e in rd.flatten() {
                    if let Some(r) = e.file_name().to_str().and_then(RepoId::from_folder_name) {
                        repos.push(r);
                    }
                }
            }
        }
        repos.sort();
        let mut out = Vec::new();
        for r in repos {
            let dir = self.repo_dir(&r);
            let mut refs: BTreeMap<String, Vec<String>> = BTreeMap::new();
            for n in files_under(&dir.join("refs"), false) {
                if let Ok(c) = read_ref(&dir.join("refs").join(&n)) {
                    refs.entry(c).or_default().push(n);
                }
            }
            let Ok(rd) = fs::read_dir(dir.join("snapshots")) else {
                continue;
            };
            let mut commits: Vec<String> = rd
                .flatten()
                .filter_map(|e| e.file_name().to_str().map(str::to_string))
                .filter(|c| proto::is_commit_hash(c))
                .collect();
            commits.sort();
            for c in commits {
                let snap = dir.join("snapshots").join(&c);
                let files = files_under(&snap, true);
                let mut crefs = refs.get(&c).cloned().unwrap_or_default();
                crefs.sort();
                for f in files {
                    let path = self.pointer_path(&r, &c, &f);
                    let size = fs::metadata(&path).ok().map(|m| m.len());
                    let dt = if dtypes && size.is_some() {
                        tensor_dtypes(&path)
                    } else {
                        None
                    };
                    out.push(CachedFile {
                        repo: r.clone(),
                        commit: c.clone(),
                        refs: crefs.clone(),
                        file: f,
                        path,
                        size,
                        dtypes: dt,
                    });
                }
            }
        }
        Ok(out)
    }
}
