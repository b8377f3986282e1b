//! The Hub client: finds a file in the cache or downloads it there (resumable, verified,
//! never under its final name before it is complete), lists a repository, downloads the
//! files of a repository that match `--include` patterns.

use std::fs::{self, File, OpenOptions};
use std::io::{Read, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Duration;

use sha1::Sha1;
use sha2::{Digest, Sha256};

use crate::cache::{hf_home, Cache};
use crate::error::{io, HubError, ProtoError, Result};
use crate::progress::Progress;
use crate::proto::{self, Checksum, FileMetadata, RepoListing, MAX_LISTING_BYTES, MAX_REGULAR_FILE_SIZE};
use crate::reference::{validate_repo_file, validate_revision, ModelRef, RepoId};

/// The public Hub.
pub const DEFAULT_ENDPOINT: &str = "https://huggingface.co";
/// Redirects followed for one request (the Hub sends one or two).
const MAX_REDIRECTS: usize = 10;
/// Bytes read from the network per write.
const CHUNK: usize = 1 << 20;

/// Where to look for and fetch model files: a cache, an endpoint, a token, online or not.
///
/// ```no_run
/// # fn main() -> tc3r_hub::Result<()> {
/// use tc3r_hub::{Hub, ModelRef, NoProgress};
/// let hub = Hub::from_env()?; // HF_HUB_CACHE / HF_HOME, HF_ENDPOINT, HF_TOKEN, HF_HUB_OFFLINE
/// let r = ModelRef::parse("trackcraft3r/checkpoint")?;
/// let path = hub.resolve(&r, Some("model.safetensors"), &mut NoProgress)?;
/// # let _ = path; Ok(()) }
/// ```
#[derive(Clone)]
pub struct Hub {
    cache: Cache,
    endpoint: String,
    token: Option<String>,
    offline: bool,
    retries: u32,
    retry_delay: Duration,
    connect_timeout: Duration,
    read_timeout: Duration,
    agent: ureq::Agent,
}

impl std::fmt::Debug for Hub {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Hub")
            .field("cache", &self.cache.root())
            .field("endpoint", &self.endpoint)
            .field("token", &self.token.as_ref().map(|_| "<set>"))
            .field("offline", &self.offline)
            .finish()
    }
}

/// Whether an environment value means "on" (huggingface_hub: 1, ON, YES, TRUE).
fn truthy(v: &str) -> bool {
    matches!(v.trim().to_ascii_uppercase().as_str(), "1" | "ON" | "YES" | "TRUE")
}

impl Hub {
    /// The public Hub, no token, online, over `cache`.
    pub fn new(cache: Cache) -> Hub {
        let (connect_timeout, read_timeout) = (Duration::from_secs(10), Duration::from_secs(60));
        Hub {
            cache,
            endpoint: DEFAULT_ENDPOINT.to_string(),
            token: None,
            offline: false,
            retries: 5,
            retry_delay: Duration::from_secs(1),
            connect_timeout,
            read_timeout,
            agent: agent(connect_timeout, read_timeout),
        }
    }

    /// As huggingface_hub configures itself: the cache of [`crate::default_cache_dir`],
    /// `HF_ENDPOINT`, the token of `HF_TOKEN` (or `HUGGING_FACE_HUB_TOKEN`, or the file
    /// `HF_TOKEN_PATH`, default `HF_HOME/token`, that `hf auth login` writes) and offline
    /// when `HF_HUB_OFFLINE` (or `TRANSFORMERS_OFFLINE`) is 1/ON/YES/TRUE.
    pub fn from_env() -> Result<Hub> {
        Hub::from_vars(|k| std::env::var(k).ok().filter(|v| !v.is_empty()))
    }

    /// [`Hub::from_env`] over any environment.
    pub fn from_vars(var: impl Fn(&str) -> Option<String>) -> Result<Hub> {
        let pvar = |k: &str| var(k).map(PathBuf::from);
        let cache = Cache::new(crate::cache::env_cache_dir(pvar));
        let mut hub = Hub::new(cache);
        if let Some(e) = var("HF_ENDPOINT") {
            hub = hub.with_endpoint(&e)?;
        }
        let clean = |t: String| Some(t.replace(['\r', '\n'], "").trim().to_string()).filter(|t| !t.is_empty());
        let token = var("HF_TOKEN")
            .or_else(|| var("HUGGING_FACE_HUB_TOKEN"))
            .and_then(clean)
            .or_else(|| {
                let path = pvar("HF_TOKEN_PATH").unwrap_or_else(|| hf_home(&pvar).join("token"));
                fs::read_to_string(path).ok().and_then(clean)
            });
        hub.token = token;
        hub.offline = var("HF_HUB_OFFLINE")
            .or_else(|| var("TRANSFORMERS_OFFLINE"))
            .is_some_and(|v| truthy(&v));
        Ok(hub)
    }

    /// Another Hub-compatible endpoint (a mirror, or a test server).
    pub fn with_endpoint(mut self, endpoint: &str) -> Result<Hub> {
        let e = endpoint.trim().trim_end_matches('/');
        proto::origin(e).map_err(|source| HubError::BadResponse {
            url: endpoint.to_string(),
            source,
        })?;
        self.endpoint = e.to_string();
        Ok(self)
    }

    pub fn with_token(mut self, token: Option<String>) -> Hub {
        self.token = token.filter(|t| !t.is_empty());
        self
    }

    /// Offline: files come from the cache only, and what is missing is an error that says
    /// how to fetch it.
    pub fn offline(mut self, offline: bool) -> Hub {
        self.offline = offline;
        self
    }

    /// How often a broken transfer is resumed within one call (default 5), waiting
    /// `delay` times the attempt number in between (default 1 s).
    pub fn with_retries(mut self, retries: u32, delay: Duration) -> Hub {
        self.retries = retries;
        self.retry_delay = delay;
        self
    }

    /// Connect timeout (default 10 s) and the longest wait for any answer or for the next
    /// bytes of a body (default 60 s: a stalled transfer fails, and is resumed).
    pub fn with_timeouts(mut self, connect: Duration, read: Duration) -> Hub {
        self.connect_timeout = connect;
        self.read_timeout = read;
        self.agent = agent(connect, read);
        self
    }

    pub fn cache(&self) -> &Cache {
        &self.cache
    }

    pub fn endpoint(&self) -> &str {
        &self.endpoint
    }

    pub fn is_offline(&self) -> bool {
        self.offline
    }

    pub fn has_token(&self) -> bool {
        self.token.is_some()
    }

    /// The file (or folder) a weight argument names. A path is itself (a folder with a
    /// `default_file` is that file inside it). A Hub reference names its `:file`, else
    /// `default_file`, else its whole snapshot (every file downloaded; the folder returned).
    pub fn resolve(&self, r: &ModelRef, default_file: Option<&str>, progress: &mut dyn Progress) -> Result<PathBuf> {
        match r {
            ModelRef::Path(p) => match default_file {
                Some(f) if p.is_dir() => {
                    let q = p.join(f);
                    if q.exists() {
                        Ok(q)
                    } else {
                        Err(io("find", q)(std::io::ErrorKind::NotFound.into()))
                    }
                }
                _ => Ok(p.clone()),
            },
            ModelRef::Hub(h) => match h.file.as_deref().or(default_file) {
                Some(f) => self.file(&h.repo, h.revision(), f, progress),
                None => self.download(&h.repo, h.revision(), &[], progress).map(|s| s.dir),
            },
        }
    }

    /// [`Hub::resolve`] from the cache only, whatever the offline setting.
    pub fn locate(&self, r: &ModelRef, default_file: Option<&str>) -> Result<PathBuf> {
        self.clone()
            .offline(true)
            .resolve(r, default_file, &mut crate::progress::NoProgress)
    }

    fn offline_error(&self, repo: &RepoId, revision: &str, what: String, include: Option<&str>) -> HubError {
        HubError::Offline {
            repo: repo.to_string(),
            revision: revision.to_string(),
            what,
            include: include.map(str::to_string),
            cache: self.cache.root().to_path_buf(),
        }
    }

    /// One file of a repository at a revision: from the cache when it is there (and, when
    /// online, the revision still points at the cached commit), else downloaded into it.
    /// Returns its path in `snapshots/{commit}/`.
    pub fn file(&self, repo: &RepoId, revision: &str, file: &str, progress: &mut dyn Progress) -> Result<PathBuf> {
        validate_revision(revision)?;
        validate_repo_file(file)?;
        if proto::is_commit_hash(revision) {
            if let Some(p) = self.cache.find(repo, revision, file) {
                return Ok(p);
            }
        }
        if self.offline {
            return self
                .cache
                .find(repo, revision, file)
                .ok_or_else(|| self.offline_error(repo, revision, format!("file `{file}`"), Some(file)));
        }
        let (meta, url) = match self.metadata(repo, revision, file) {
            Ok(m) => m,
            Err(e) if e.cache_may_answer() => {
                return match self.cache.find(repo, revision, file) {
                    Some(p) => {
                        progress.note(&format!("{e}; using the cached {repo}/{file}"));
                        Ok(p)
                    }
                    None => Err(e),
                };
            }
            Err(e) => return Err(e),
        };
        let pointer = self.cache.pointer_path(repo, &meta.commit, file);
        if !pointer.is_file() {
            let blobs = self.cache.repo_dir(repo).join("blobs");
            fs::create_dir_all(&blobs).map_err(io("create folder", &blobs))?;
            let _lock = self.lock(repo, &meta.etag, file, progress)?;
            if !self.cache.blob_path(repo, &meta.etag).is_file() {
                self.fetch_blob(repo, file, &meta, &url, progress)?;
            }
            self.cache.link(repo, &meta.commit, file, &meta.etag)?;
        }
        self.cache.write_ref(repo, revision, &meta.commit)?;
        Ok(pointer)
    }

    /// The files of a repository at a revision (`/api/models/{repo}/revision/{revision}`).
    pub fn listing(&self, repo: &RepoId, revision: &str) -> Result<RepoListing> {
        validate_revision(revision)?;
        if self.offline {
            return Err(self.offline_error(repo, revision, "the file listing".into(), None));
        }
        let url = format!(
            "{}/api/models/{repo}/revision/{}",
            self.endpoint,
            proto::encode_path(revision, false)
        );
        let (mut resp, url) = self.get_following(&url, &[])?;
        let status = resp.status().as_u16();
        if status != 200 {
            let h = headers(&resp);
            return Err(self.status_error(&url, status, &h, repo, revision, None));
        }
        let body = resp
            .body_mut()
            .with_config()
            .limit(MAX_LISTING_BYTES)
            .read_to_vec()
            .map_err(|e| transport(&url, e))?;
        proto::parse_listing(&body).map_err(|source| HubError::BadResponse { url, source })
    }

    /// Every file of a repository at a revision that matches one of `include` (glob
    /// patterns as huggingface_hub's `allow_patterns`: `*` crosses `/`, a trailing `/`
    /// means the whole folder; none: every file), found in the cache or downloaded. The
    /// revision's ref is updated to the commit listed. Offline, the cached snapshot's
    /// matching files (an error if there are none).
    pub fn download(
        &self,
        repo: &RepoId,
        revision: &str,
        include: &[String],
        progress: &mut dyn Progress,
    ) -> Result<Snapshot> {
        validate_revision(revision)?;
        let patterns = compile_patterns(include)?;
        let wanted = |name: &str| patterns.is_empty() || patterns.iter().any(|p| p.matches(name));
        let include_hint = (include.len() == 1).then(|| include[0].as_str());
        let listed = if self.offline {
            None
        } else {
            match self.listing(repo, revision) {
                Ok(l) => Some(l),
                Err(e) if e.cache_may_answer() && self.cache.commit_of(repo, revision).is_some() => {
                    progress.note(&format!("{e}; using the cached snapshot of {repo}"));
                    None
                }
                Err(e) => return Err(e),
            }
        };
        let Some(listing) = listed else {
            let Some(dir) = self.cache.snapshot_dir(repo, revision) else {
                return Err(self.offline_error(repo, revision, "the snapshot".into(), include_hint));
            };
            let mut names = crate::cache::files_under(&dir, false);
            names.retain(|n| wanted(n));
            if names.is_empty() {
                return Err(self.offline_error(repo, revision, format!("a file matching {include:?}"), include_hint));
            }
            let commit = self.cache.commit_of(repo, revision).unwrap_or_default();
            let files = names
                .iter()
                .map(|n| self.cache.pointer_path(repo, &commit, n))
                .collect();
            return Ok(Snapshot {
                repo: repo.clone(),
                commit,
                dir,
                names,
                files,
            });
        };
        let names: Vec<String> = listing
            .files
            .iter()
            .map(|f| f.name.clone())
            .filter(|n| wanted(n))
            .collect();
        if names.is_empty() {
            let mut available: Vec<&str> = listing.files.iter().map(|f| f.name.as_str()).take(30).collect();
            if listing.files.len() > 30 {
                available.push("...");
            }
            return Err(HubError::NoMatch {
                repo: repo.to_string(),
                revision: revision.to_string(),
                patterns: include.to_vec(),
                available: available.join(", "),
            });
        }
        let mut files = Vec::with_capacity(names.len());
        for n in &names {
            files.push(self.file(repo, &listing.commit, n, progress)?);
        }
        self.cache.write_ref(repo, revision, &listing.commit)?;
        Ok(Snapshot {
            repo: repo.clone(),
            dir: self.cache.repo_dir(repo).join("snapshots").join(&listing.commit),
            commit: listing.commit,
            names,
            files,
        })
    }

    /// `HEAD .../resolve/{revision}/{file}`, following redirects that stay on the endpoint
    /// unless the answer already describes the file (`X-Linked-Etag`), as huggingface_hub
    /// does. Returns the metadata and the URL to download from.
    fn metadata(&self, repo: &RepoId, revision: &str, file: &str) -> Result<(FileMetadata, String)> {
        let mut url = format!(
            "{}/{repo}/resolve/{}/{}",
            self.endpoint,
            proto::encode_path(revision, false),
            proto::encode_path(file, true)
        );
        for _ in 0..MAX_REDIRECTS {
            let resp = self.send(self.agent.head(&url), &url, &[])?;
            let status = resp.status().as_u16();
            let h = headers(&resp);
            let location = h
                .iter()
                .find(|(n, _)| n.eq_ignore_ascii_case("location"))
                .map(|(_, v)| v.clone());
            let redirect = (300..400).contains(&status);
            if redirect {
                let Some(loc) = location else {
                    return Err(self.status_error(&url, status, &h, repo, revision, Some(file)));
                };
                let target = proto::join_location(&url, &loc).map_err(|source| bad(&url, source))?;
                let linked = h.iter().any(|(n, _)| n.eq_ignore_ascii_case("x-linked-etag"));
                if !linked && self.on_endpoint(&target) {
                    url = target;
                    continue;
                }
                let meta = proto::parse_file_metadata(&h, true).map_err(|source| bad(&url, source))?;
                return Ok((meta, target));
            }
            if status >= 400 {
                return Err(self.status_error(&url, status, &h, repo, revision, Some(file)));
            }
            let meta = proto::parse_file_metadata(&h, false).map_err(|source| bad(&url, source))?;
            return Ok((meta, url));
        }
        Err(HubError::Status {
            url,
            status: 310,
            message: Some(format!("more than {MAX_REDIRECTS} redirects")),
        })
    }

    /// Whether `url` is on the endpoint's origin (the only one the token is sent to).
    fn on_endpoint(&self, url: &str) -> bool {
        matches!((proto::origin(url), proto::origin(&self.endpoint)), (Ok(a), Ok(b)) if a == b)
    }

    /// Sends a request with the identity encoding and, on the endpoint only, the token.
    fn send(
        &self,
        req: ureq::RequestBuilder<ureq::typestate::WithoutBody>,
        url: &str,
        extra: &[(&str, String)],
    ) -> Result<ureq::http::Response<ureq::Body>> {
        let mut req = req.header("Accept-Encoding", "identity");
        if let Some(t) = self.token.as_deref().filter(|_| self.on_endpoint(url)) {
            req = req.header("Authorization", format!("Bearer {t}"));
        }
        for (k, v) in extra {
            req = req.header(*k, v.as_str());
        }
        req.call().map_err(|e| transport(url, e))
    }

    /// GET, following every redirect (the token dropped off the endpoint). Returns the
    /// last answer and its URL.
    fn get_following(&self, url: &str, extra: &[(&str, String)]) -> Result<(ureq::http::Response<ureq::Body>, String)> {
        let mut url = url.to_string();
        for _ in 0..MAX_REDIRECTS {
            let resp = self.send(self.agent.get(&url), &url, extra)?;
            let status = resp.status().as_u16();
            if (300..400).contains(&status) {
                let h = headers(&resp);
                if let Some((_, loc)) = h.iter().find(|(n, _)| n.eq_ignore_ascii_case("location")) {
                    url = proto::join_location(&url, loc).map_err(|source| bad(&url, source))?;
                    continue;
                }
            }
            return Ok((resp, url));
        }
        Err(HubError::Status {
            url,
            status: 310,
            message: Some(format!("more than {MAX_REDIRECTS} redirects")),
        })
    }

    fn status_error(
        &self,
        url: &str,
        status: u16,
        h: &proto::Headers,
        repo: &RepoId,
        revision: &str,
        file: Option<&str>,
    ) -> HubError {
        let (code, message) = proto::error_code(h);
        let not_found = || match file {
            Some(f) => HubError::FileNotFound {
                repo: repo.to_string(),
                revision: revision.to_string(),
                file: f.to_string(),
            },
            None => HubError::RepoNotFound {
                repo: repo.to_string(),
                endpoint: self.endpoint.clone(),
                token: self.token.is_some(),
            },
        };
        match (code, status) {
            (Some("RevisionNotFound"), _) => HubError::RevisionNotFound {
                repo: repo.to_string(),
                revision: revision.to_string(),
            },
            (Some("EntryNotFound"), _) => not_found(),
            (Some("GatedRepo"), _) => HubError::GatedRepo { repo: repo.to_string() },
            (Some("RepoNotFound"), _) | (None, 401) => HubError::RepoNotFound {
                repo: repo.to_string(),
                endpoint: self.endpoint.clone(),
                token: self.token.is_some(),
            },
            (None, 404) => not_found(),
            _ => HubError::Status {
                url: url.to_string(),
                status,
                message: message.map(|m| m.chars().take(300).collect()),
            },
        }
    }

    /// Takes `.locks/models--org--name/{etag}.lock` (flock, as huggingface_hub's filelock),
    /// waiting, with a note, while another process holds it. Released when dropped.
    fn lock(&self, repo: &RepoId, etag: &str, file: &str, progress: &mut dyn Progress) -> Result<File> {
        use fs4::fs_std::FileExt;
        let p = self.cache.lock_path(repo, etag);
        if let Some(d) = p.parent() {
            fs::create_dir_all(d).map_err(io("create folder", d))?;
        }
        let f = OpenOptions::new()
            .create(true)
            .truncate(false)
            .write(true)
            .open(&p)
            .map_err(io("open lock", &p))?;
        if !FileExt::try_lock_exclusive(&f).map_err(io("lock", &p))? {
            progress.note(&format!(
                "waiting for another download of {repo}/{file} to finish (lock {})",
                p.display()
            ));
            FileExt::lock_exclusive(&f).map_err(io("lock", &p))?;
        }
        Ok(f)
    }

    /// Downloads a blob into `blobs/{etag}.incomplete` (resuming what is there), verifies
    /// it and renames it to `blobs/{etag}`. A checksum mismatch removes the partial file
    /// (after a resumed transfer, the whole file is fetched once more first).
    fn fetch_blob(
        &self,
        repo: &RepoId,
        file: &str,
        meta: &FileMetadata,
        url: &str,
        progress: &mut dyn Progress,
    ) -> Result<()> {
        let job = Job {
            repo,
            file,
            meta,
            url,
            inc: self.cache.incomplete_path(repo, &meta.etag),
        };
        let blob = self.cache.blob_path(repo, &meta.etag);
        let mut fresh = false;
        loop {
            let (part, resumed) = self.transfer(&job, progress)?;
            let sha: [u8; 32] = part.sha.finalize().into();
            match verify(&job.inc, meta.checksum, sha, part.have) {
                Ok(()) => {
                    part.f.sync_all().map_err(io("sync", &job.inc))?;
                    drop(part.f);
                    fs::rename(&job.inc, &blob).map_err(io("rename into place", &blob))?;
                    progress.finish(file);
                    return Ok(());
                }
                Err(actual) => {
                    drop(part.f);
                    fs::remove_file(&job.inc).map_err(io("remove", &job.inc))?;
                    if resumed && !fresh {
                        fresh = true;
                        progress.note(&format!(
                            "{repo}/{file}: the resumed download does not match its checksum; fetching it again from the start"
                        ));
                        continue;
                    }
                    return Err(HubError::ChecksumMismatch {
                        repo: repo.to_string(),
                        file: file.to_string(),
                        algorithm: meta.checksum.algorithm(),
                        expected: meta.etag.clone(),
                        actual,
                    });
                }
            }
        }
    }

    /// Brings the partial file to the full file: hashes what it holds, then appends ranges
    /// until the announced size (or the end of an unsized body), resuming after transient
    /// failures up to the retry limit. Returns it and whether it resumed an earlier one.
    fn transfer(&self, job: &Job<'_>, progress: &mut dyn Progress) -> Result<(Partial, bool)> {
        let inc = &job.inc;
        let f = OpenOptions::new()
            .create(true)
            .truncate(false)
            .read(true)
            .write(true)
            .open(inc)
            .map_err(io("open", inc))?;
        let have = f.metadata().map_err(io("stat", inc))?.len();
        let mut part = Partial {
            f,
            sha: Sha256::new(),
            have,
        };
        if job.meta.size.is_some_and(|s| have > s) {
            part.f.set_len(0).map_err(io("truncate", inc))?;
            part.have = 0;
        }
        if part.have > 0 {
            hash_prefix(&mut part.f, part.have, &mut part.sha).map_err(io("read", inc))?;
        }
        let resumed = part.have > 0;
        progress.start(job.file, job.meta.size, part.have);
        let mut failures = 0u32;
        loop {
            if job.meta.size == Some(part.have) {
                break;
            }
            let before = part.have;
            match self.fetch_range(job, &mut part, progress) {
                Ok(()) => break,
                Err(e) if e.is_transient() && failures < self.retries => {
                    failures = if part.have > before { 0 } else { failures + 1 };
                    progress.note(&format!(
                        "{}/{}: {e}; resuming at byte {} (try {} of {})",
                        job.repo,
                        job.file,
                        part.have,
                        failures + 1,
                        self.retries + 1
                    ));
                    std::thread::sleep(self.retry_delay.saturating_mul(failures.max(1)));
                }
                Err(e) => return Err(e),
            }
        }
        match job.meta.size {
            Some(s) if part.have != s => Err(job.size_mismatch(part.have)),
            _ => Ok((part, resumed)),
        }
    }

    /// One GET from byte `part.have` on, appended to the partial file. A server that
    /// ignores the range (200) restarts the file; a wrong `Content-Range` start too.
    fn fetch_range(&self, job: &Job<'_>, part: &mut Partial, progress: &mut dyn Progress) -> Result<()> {
        let inc = &job.inc;
        let size = job.meta.size;
        let range = [("Range", format!("bytes={}-", part.have))];
        let extra: &[(&str, String)] = if part.have > 0 { &range } else { &[] };
        let (resp, url) = self.get_following(job.url, extra)?;
        let status = resp.status().as_u16();
        let h = headers(&resp);
        let content_range = || {
            h.iter()
                .find(|(n, _)| n.eq_ignore_ascii_case("content-range"))
                .map(|(_, v)| proto::parse_content_range(v))
        };
        let incomplete = |url: String| HubError::Incomplete {
            url,
            got: 0,
            expected: size,
        };
        match status {
            200 if part.have > 0 => part.restart(inc, progress)?,
            200 => {}
            206 => {
                let cr = content_range()
                    .ok_or(ProtoError::MissingHeader("Content-Range"))
                    .and_then(|r| r)
                    .map_err(|source| bad(&url, source))?;
                if cr.range.map(|r| r.0) != Some(part.have) {
                    part.restart(inc, progress)?;
                    return Err(incomplete(url));
                }
            }
            416 => {
                // Nothing past byte `have`: complete if that is the file's size.
                let total = content_range().and_then(|r| r.ok()).and_then(|cr| cr.total);
                if size.or(total) == Some(part.have) {
                    return Ok(());
                }
                part.restart(inc, progress)?;
                return Err(incomplete(url));
            }
            _ => {
                let e = self.status_error(&url, status, &h, job.repo, &job.meta.commit, Some(job.file));
                return Err(e);
            }
        }
        part.f.seek(SeekFrom::End(0)).map_err(io("seek", inc))?;
        let mut body = resp.into_body().into_reader();
        let mut buf = vec![0u8; CHUNK];
        loop {
            let n = match body.read(&mut buf) {
                Ok(0) => break,
                Ok(n) => n,
                Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
                Err(e) => return Err(transport(&url, ureq::Error::Io(e))),
            };
            let next = part.have + n as u64;
            if size.is_some_and(|s| next > s) {
                part.restart(inc, progress)?;
                return Err(job.size_mismatch(next));
            }
            part.f.write_all(&buf[..n]).map_err(io("write", inc))?;
            part.sha.update(&buf[..n]);
            part.have = next;
            progress.advance(n as u64);
        }
        match size {
            Some(s) if part.have < s => Err(HubError::Incomplete {
                url,
                got: part.have,
                expected: Some(s),
            }),
            _ => Ok(()),
        }
    }
}

/// One blob being fetched: what, from where, into which partial file.
struct Job<'a> {
    repo: &'a RepoId,
    file: &'a str,
    meta: &'a FileMetadata,
    url: &'a str,
    /// `blobs/{etag}.incomplete`.
    inc: PathBuf,
}

impl Job<'_> {
    fn size_mismatch(&self, got: u64) -> HubError {
        HubError::SizeMismatch {
            repo: self.repo.to_string(),
            file: self.file.to_string(),
            expected: self.meta.size.unwrap_or(0),
            got,
        }
    }
}

/// The partial file, the sha256 of what it holds and its length.
struct Partial {
    f: File,
    sha: Sha256,
    have: u64,
}

impl Partial {
    /// Back to an empty file (the server ignored the range, or what it holds is bad).
    fn restart(&mut self, inc: &Path, progress: &mut dyn Progress) -> Result<()> {
        self.f.set_len(0).map_err(io("truncate", inc))?;
        self.f.seek(SeekFrom::Start(0)).map_err(io("seek", inc))?;
        self.sha = Sha256::new();
        self.have = 0;
        progress.restart();
        Ok(())
    }
}

/// The files of one snapshot that a [`Hub::download`] delivered.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Snapshot {
    pub repo: RepoId,
    pub commit: String,
    /// `snapshots/{commit}`.
    pub dir: PathBuf,
    /// The repository paths, and the matching paths in `dir`.
    pub names: Vec<String>,
    pub files: Vec<PathBuf>,
}

fn agent(connect: Duration, read: Duration) -> ureq::Agent {
    // rustls 0.23.48 deprecated its ring provider to steer users to aws-lc-rs (post-quantum
    // key exchange); ring keeps the build free of aws-lc's C/cmake toolchain and is still
    // a supported rustls backend for the classical TLS 1.2/1.3 suites the Hub serves.
    #[allow(deprecated)]
    let crypto = Arc::new(rustls::crypto::ring::default_provider());
    let tls = ureq::tls::TlsConfig::builder()
        .provider(ureq::tls::TlsProvider::Rustls)
        .unversioned_rustls_crypto_provider(crypto)
        .build();
    ureq::Agent::config_builder()
        .http_status_as_error(false)
        .max_redirects(0)
        .max_redirects_will_error(false)
        .timeout_connect(Some(connect))
        .timeout_recv_response(Some(read))
        .timeout_per_read(Some(read))
        .user_agent(format!("tc3r-hub/{}", env!("CARGO_PKG_VERSION")))
        .tls_config(tls)
        .build()
        .into()
}

fn headers(resp: &ureq::http::Response<ureq::Body>) -> Vec<(String, String)> {
    resp.headers()
        .iter()
        .filter_map(|(k, v)| Some((k.as_str().to_string(), v.to_str().ok()?.to_string())))
        .collect()
}

fn transport(url: &str, e: ureq::Error) -> HubError {
    HubError::Transport {
        url: url.to_string(),
        source: Box::new(e),
    }
}

fn bad(url: &str, source: ProtoError) -> HubError {
    HubError::BadResponse {
        url: url.to_string(),
        source,
    }
}

impl HubError {
    /// A network failure or an overloaded server: worth resuming the transfer.
    pub fn is_transient(&self) -> bool {
        match self {
            HubError::Transport { .. } | HubError::Incomplete { .. } => true,
            HubError::Status { status, .. } => *status == 408 || *status == 429 || *status >= 500,
            _ => false,
        }
    }

    /// A failure after which a cached copy is a fine answer (no network, server trouble,
    /// a token problem), as huggingface_hub falls back to its cache.
    fn cache_may_answer(&self) -> bool {
        self.is_transient() || matches!(self, HubError::RepoNotFound { .. } | HubError::GatedRepo { .. })
    }
}

/// Feeds the first `len` bytes of `f` to `sha`.
fn hash_prefix(f: &mut File, len: u64, sha: &mut impl Digest) -> std::io::Result<()> {
    f.seek(SeekFrom::Start(0))?;
    let mut r = f.take(len);
    let mut buf = vec![0u8; CHUNK];
    loop {
        let n = r.read(&mut buf)?;
        if n == 0 {
            return Ok(());
        }
        sha.update(&buf[..n]);
    }
}

/// The git blob id of a file: `D("blob {len}\0" + content)`.
fn git_blob_id<D: Digest>(path: &Path, len: u64) -> std::io::Result<sha2::digest::Output<D>> {
    let mut d = D::new();
    d.update(format!("blob {len}\0").as_bytes());
    let mut f = File::open(path)?;
    let mut buf = vec![0u8; CHUNK];
    loop {
        let n = f.read(&mut buf)?;
        if n == 0 {
            return Ok(d.finalize());
        }
        d.update(&buf[..n]);
    }
}

/// Checks a complete download against its etag; `Err` carries the digest it has.
fn verify(path: &Path, want: Checksum, content_sha256: [u8; 32], len: u64) -> std::result::Result<(), String> {
    match want {
        Checksum::Sha256(w) => {
            // The content hash (LFS), or for a small file of a sha256 repository its git blob id.
            let blob_ok = || len <= MAX_REGULAR_FILE_SIZE && git_blob_id::<Sha256>(path, len).is_ok_and(|d| d[..] == w);
            if content_sha256 == w || blob_ok() {
                Ok(())
            } else {
                Err(proto::hex(&content_sha256))
            }
        }
        Checksum::GitSha1(w) => match git_blob_id::<Sha1>(path, len) {
            Ok(d) if d[..] == w => Ok(()),
            Ok(d) => Err(proto::hex(&d)),
            Err(e) => Err(format!("(unreadable: {e})")),
        },
    }
}

/// Compiles `--include` patterns (a trailing `/` gets a `*`, as huggingface_hub does).
fn compile_patterns(include: &[String]) -> Result<Vec<glob::Pattern>> {
    include
        .iter()
        .map(|p| {
            let full = if p.ends_with('/') { format!("{p}*") } else { p.clone() };
            glob::Pattern::new(&full).map_err(|e| HubError::BadPattern {
                pattern: p.clone(),
                reason: e.msg.to_string(),
            })
        })
        .collect()
}
