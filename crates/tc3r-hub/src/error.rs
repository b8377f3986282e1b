//! The crate's errors: a malformed reference ([`RefError`]), a malformed server answer
//! ([`ProtoError`]) and everything that can go wrong finding or fetching a file ([`HubError`]).

use std::path::PathBuf;

/// A model reference that is neither an existing path nor a well-formed Hub reference.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum RefError {
    #[error("empty model reference")]
    Empty,
    #[error(
        "`{input}` is neither an existing file or folder nor a Hub reference \
         (org/name[@revision][:file], e.g. trackcraft3r/checkpoint:model.safetensors)"
    )]
    NotFound { input: String },
    #[error("`{input}`: bad Hub repository id: {reason}")]
    BadRepoId { input: String, reason: String },
    #[error("`{input}`: bad revision: {reason}")]
    BadRevision { input: String, reason: String },
    #[error("`{input}`: bad file path inside the repository: {reason}")]
    BadFile { input: String, reason: String },
}

/// A server answer (headers, JSON listing) or a cache file (a ref) that does not parse.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ProtoError {
    #[error("missing header {0}")]
    MissingHeader(&'static str),
    #[error("header {name}: {reason} (`{value}`)")]
    BadHeader {
        name: &'static str,
        value: String,
        reason: &'static str,
    },
    #[error("repository listing: {0}")]
    BadListing(String),
    #[error("ref file: {0}")]
    BadRef(&'static str),
    #[error("URL `{url}`: {reason}")]
    BadUrl { url: String, reason: &'static str },
}

/// Everything finding, listing or downloading a model file can fail with.
#[derive(Debug, thiserror::Error)]
pub enum HubError {
    #[error(transparent)]
    Ref(#[from] RefError),
    #[error("{op} {path}: {source}")]
    Io {
        op: &'static str,
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{url}: {source}")]
    Transport {
        url: String,
        #[source]
        source: Box<ureq::Error>,
    },
    #[error(
        "{url}: the transfer stopped at byte {got}{}; the partial file is kept and the next try resumes it",
        expected.map(|e| format!(" of {e}")).unwrap_or_default()
    )]
    Incomplete {
        url: String,
        got: u64,
        expected: Option<u64>,
    },
    #[error("{url}: unexpected answer from the Hub: {source}")]
    BadResponse {
        url: String,
        #[source]
        source: ProtoError,
    },
    #[error("{url}: HTTP {status}{}", message.as_deref().map(|m| format!(": {m}")).unwrap_or_default())]
    Status {
        url: String,
        status: u16,
        message: Option<String>,
    },
    #[error(
        "repository {repo} not found on {endpoint}{}",
        if *token { " (or this token cannot read it)" } else { " (a private or gated repository needs a token: set HF_TOKEN or log in with `hf auth login`)" }
    )]
    RepoNotFound {
        repo: String,
        endpoint: String,
        token: bool,
    },
    #[error(
        "repository {repo} is gated: accept its conditions on the Hub, then set HF_TOKEN to a token of that account"
    )]
    GatedRepo { repo: String },
    #[error("repository {repo} has no revision `{revision}`")]
    RevisionNotFound { repo: String, revision: String },
    #[error("repository {repo} (revision {revision}) has no file `{file}`")]
    FileNotFound {
        repo: String,
        revision: String,
        file: String,
    },
    #[error(
        "offline (HF_HUB_OFFLINE or --offline): {what} of {repo} (revision {revision}) is not in the cache {cache}; \
         fetch it once with network access: `trackcraft3r download {repo}{}{}`",
        if revision == "main" { String::new() } else { format!(" --revision {revision}") },
        include.as_deref().map(|f| format!(" --include '{f}'")).unwrap_or_default()
    )]
    Offline {
        repo: String,
        revision: String,
        /// "file `x`", "the snapshot", "no file matching ...".
        what: String,
        /// The `--include` pattern that would fetch what is missing.
        include: Option<String>,
        cache: PathBuf,
    },
    #[error(
        "{repo}/{file}: checksum mismatch: the Hub says {algorithm} {expected}, the download has {actual}; \
         the partial file was removed, nothing was stored"
    )]
    ChecksumMismatch {
        repo: String,
        file: String,
        algorithm: &'static str,
        expected: String,
        actual: String,
    },
    #[error("{repo}/{file}: the server sent {got} bytes, the Hub announced {expected}")]
    SizeMismatch {
        repo: String,
        file: String,
        expected: u64,
        got: u64,
    },
    #[error("{repo} (revision {revision}): no file matches {patterns:?}; the repository holds: {available}")]
    NoMatch {
        repo: String,
        revision: String,
        patterns: Vec<String>,
        available: String,
    },
    #[error("bad --include pattern `{pattern}`: {reason}")]
    BadPattern { pattern: String, reason: String },
}

pub type Result<T, E = HubError> = std::result::Result<T, E>;

/// An `io::Error` with the operation and path it concerns.
pub(crate) fn io(op: &'static str, path: impl Into<PathBuf>) -> impl FnOnce(std::io::Error) -> HubError {
    let path = path.into();
    move |source| HubError::Io { op, path, source }
}
