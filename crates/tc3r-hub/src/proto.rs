//! The Hub protocol without any I/O: what the `resolve` answers' headers mean, the
//! repository listing JSON, ref files, `Content-Range`, redirect targets and URL encoding.
//! Every function here is total (a typed error, never a panic, bounded allocation) and is
//! a fuzz target (`tc3r-fuzz`, target `hub`).
//!
//! What the Hub sends for `HEAD {endpoint}/{repo}/resolve/{revision}/{file}`, and what
//! huggingface_hub reads from it:
//! - `X-Repo-Commit`: the commit the revision resolved to (names `snapshots/{commit}/`);
//! - `X-Linked-Etag` (LFS files: the sha256 of the content) else `ETag` (small files: the
//!   git blob sha1), quoted, maybe `W/`-prefixed: names `blobs/{etag}` and is the checksum;
//! - `X-Linked-Size` else (when not a redirect) `Content-Length`: the size;
//! - `Location` on a 302: where the content lives (a CDN), without the token.

use serde::Deserialize;

use crate::error::ProtoError;
use crate::reference::validate_repo_file;

/// The largest repository listing read (the JSON of `/api/models/{repo}/revision/{rev}`).
pub const MAX_LISTING_BYTES: u64 = 64 << 20;
/// The most files a listing may hold.
pub const MAX_LISTING_FILES: usize = 1 << 20;
/// Bytes read from a `refs/` file (a commit hash is 40).
pub const MAX_REF_BYTES: u64 = 256;
/// Small (non-LFS) files whose sha256 etag may be a git blob id rather than the content
/// hash (huggingface_hub's `_MAX_REGULAR_FILE_SIZE`).
pub const MAX_REGULAR_FILE_SIZE: u64 = 10 << 20;

/// Response headers, names in any case.
pub type Headers = [(String, String)];

fn header<'a>(h: &'a Headers, name: &str) -> Option<&'a str> {
    h.iter()
        .find(|(n, _)| n.eq_ignore_ascii_case(name))
        .map(|(_, v)| v.trim())
}

/// What one `HEAD .../resolve/...` answer says about a file.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FileMetadata {
    /// The commit hash (`X-Repo-Commit`).
    pub commit: String,
    /// The normalized etag: the blob's name and its checksum.
    pub etag: String,
    pub checksum: Checksum,
    /// The file size, when the answer states it.
    pub size: Option<u64>,
    /// The `Location` header of a redirect, as sent (maybe relative).
    pub location: Option<String>,
}

/// How a blob is verified, from its etag.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Checksum {
    /// 64 hex digits: the sha256 of the content (LFS), or for a small file in a sha256
    /// repository the sha256 git blob id.
    Sha256([u8; 32]),
    /// 40 hex digits: the git blob id, `sha1("blob {len}\0" + content)`.
    GitSha1([u8; 20]),
}

impl Checksum {
    /// The checksum an etag stands for: 40 or 64 hex digits, or an error (an etag that
    /// cannot be checked is refused).
    pub fn from_etag(etag: &str) -> Result<Checksum, ProtoError> {
        let bad = |reason| ProtoError::BadHeader {
            name: "ETag",
            value: truncate(etag),
            reason,
        };
        match etag.len() {
            64 => decode_hex::<32>(etag).map(Checksum::Sha256).ok_or(bad("not hex")),
            40 => decode_hex::<20>(etag).map(Checksum::GitSha1).ok_or(bad("not hex")),
            _ => Err(bad(
                "neither a sha256 (64 hex digits) nor a git sha1 (40): cannot verify the file",
            )),
        }
    }

    pub fn algorithm(&self) -> &'static str {
        match self {
            Checksum::Sha256(_) => "sha256",
            Checksum::GitSha1(_) => "git-sha1",
        }
    }
}

fn decode_hex<const N: usize>(s: &str) -> Option<[u8; N]> {
    let b = s.as_bytes();
    if b.len() != 2 * N {
        return None;
    }
    let nib = |c: u8| (c as char).to_digit(16).map(|d| d as u8);
    let mut out = [0u8; N];
    for (i, o) in out.iter_mut().enumerate() {
        *o = nib(b[2 * i])? << 4 | nib(b[2 * i + 1])?;
    }
    Some(out)
}

/// Lowercase hex of a digest.
pub fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

fn truncate(s: &str) -> String {
    s.chars().take(120).collect()
}

/// An etag as huggingface_hub normalizes it: without a `W/` prefix and quotes.
pub fn normalize_etag(raw: &str) -> &str {
    let s = raw.trim();
    let s = s.strip_prefix("W/").unwrap_or(s);
    s.trim_matches('"')
}

/// Whether `s` is a full commit hash (40 hex digits).
pub fn is_commit_hash(s: &str) -> bool {
    s.len() == 40 && s.bytes().all(|c| c.is_ascii_hexdigit())
}

/// The file metadata of a `HEAD .../resolve/...` answer (`redirect`: its status was 3xx).
pub fn parse_file_metadata(h: &Headers, redirect: bool) -> Result<FileMetadata, ProtoError> {
    let commit = header(h, "X-Repo-Commit").ok_or(ProtoError::MissingHeader(
        "X-Repo-Commit (is HF_ENDPOINT a Hugging Face Hub endpoint?)",
    ))?;
    if !is_commit_hash(commit) {
        return Err(ProtoError::BadHeader {
            name: "X-Repo-Commit",
            value: truncate(commit),
            reason: "not a 40-digit commit hash",
        });
    }
    let raw = header(h, "X-Linked-Etag")
        .or_else(|| header(h, "ETag"))
        .ok_or(ProtoError::MissingHeader("ETag"))?;
    let etag = normalize_etag(raw);
    let checksum = Checksum::from_etag(etag)?;
    let size = match header(h, "X-Linked-Size") {
        Some(v) => Some(parse_u64("X-Linked-Size", v)?),
        None if !redirect => header(h, "Content-Length")
            .map(|v| parse_u64("Content-Length", v))
            .transpose()?,
        None => None,
    };
    Ok(FileMetadata {
        commit: commit.to_ascii_lowercase(),
        etag: etag.to_string(),
        checksum,
        size,
        location: header(h, "Location").map(str::to_string),
    })
}

fn parse_u64(name: &'static str, v: &str) -> Result<u64, ProtoError> {
    if v.is_empty() || v.len() > 20 || !v.bytes().all(|c| c.is_ascii_digit()) {
        return Err(ProtoError::BadHeader {
            name,
            value: truncate(v),
            reason: "not a byte count",
        });
    }
    v.parse().map_err(|_| ProtoError::BadHeader {
        name,
        value: truncate(v),
        reason: "not a byte count",
    })
}

/// The Hub's error code of a failed answer (`X-Error-Code`: `RepoNotFound`,
/// `RevisionNotFound`, `EntryNotFound`, `GatedRepo`, ...) and message.
pub fn error_code(h: &Headers) -> (Option<&str>, Option<&str>) {
    (header(h, "X-Error-Code"), header(h, "X-Error-Message"))
}

/// `Content-Range: bytes START-END/TOTAL` (TOTAL may be `*`), or `bytes */TOTAL` (416).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ContentRange {
    /// `None` for `bytes */TOTAL`.
    pub range: Option<(u64, u64)>,
    pub total: Option<u64>,
}

pub fn parse_content_range(v: &str) -> Result<ContentRange, ProtoError> {
    let bad = |reason| ProtoError::BadHeader {
        name: "Content-Range",
        value: truncate(v),
        reason,
    };
    let rest = v.trim().strip_prefix("bytes ").ok_or(bad("not in bytes"))?;
    let (range, total) = rest.split_once('/').ok_or(bad("no /total"))?;
    let total = match total {
        "*" => None,
        t => Some(parse_u64("Content-Range", t)?),
    };
    let range = match range {
        "*" => None,
        r => {
            let (a, b) = r.split_once('-').ok_or(bad("no start-end"))?;
            let (a, b) = (parse_u64("Content-Range", a)?, parse_u64("Content-Range", b)?);
            if a > b || total.is_some_and(|t| b >= t) {
                return Err(bad("range out of order or past the total"));
            }
            Some((a, b))
        }
    };
    Ok(ContentRange { range, total })
}

/// A `refs/{revision}` file of the cache: the commit hash it holds (surrounding
/// whitespace allowed, as a hand-edited file may have a newline).
pub fn parse_ref(bytes: &[u8]) -> Result<String, ProtoError> {
    if bytes.len() as u64 > MAX_REF_BYTES {
        return Err(ProtoError::BadRef("longer than a commit hash"));
    }
    let s = std::str::from_utf8(bytes)
        .map_err(|_| ProtoError::BadRef("not UTF-8"))?
        .trim();
    if !is_commit_hash(s) {
        return Err(ProtoError::BadRef("not a 40-digit commit hash"));
    }
    Ok(s.to_ascii_lowercase())
}

/// One file of a repository listing.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ListedFile {
    /// Path inside the repository (validated: safe as a relative path).
    pub name: String,
    /// Size in bytes, when the listing has it (`?blobs=true`).
    pub size: Option<u64>,
    /// The LFS sha256, when the listing has it.
    pub lfs_sha256: Option<String>,
}

/// A repository at one commit: `/api/models/{repo}/revision/{revision}`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RepoListing {
    pub commit: String,
    pub files: Vec<ListedFile>,
}

#[derive(Deserialize)]
struct RawListing {
    sha: Option<String>,
    #[serde(default)]
    siblings: Vec<RawSibling>,
}

#[derive(Deserialize)]
struct RawSibling {
    rfilename: String,
    size: Option<u64>,
    lfs: Option<RawLfs>,
}

#[derive(Deserialize)]
struct RawLfs {
    sha256: Option<String>,
}

/// Parses a repository listing. Files whose names are unsafe as paths (absolute, `..`) are
/// refused with the listing; a listing without a commit hash is refused.
pub fn parse_listing(bytes: &[u8]) -> Result<RepoListing, ProtoError> {
    if bytes.len() as u64 > MAX_LISTING_BYTES {
        return Err(ProtoError::BadListing(format!("larger than {MAX_LISTING_BYTES} bytes")));
    }
    let raw: RawListing = serde_json::from_slice(bytes).map_err(|e| ProtoError::BadListing(e.to_string()))?;
    let commit = raw
        .sha
        .ok_or_else(|| ProtoError::BadListing("no `sha` (commit hash)".into()))?;
    if !is_commit_hash(&commit) {
        return Err(ProtoError::BadListing(format!(
            "`sha` {:?} is not a commit hash",
            truncate(&commit)
        )));
    }
    if raw.siblings.len() > MAX_LISTING_FILES {
        return Err(ProtoError::BadListing(format!("more than {MAX_LISTING_FILES} files")));
    }
    let mut files = Vec::with_capacity(raw.siblings.len());
    for s in raw.siblings {
        validate_repo_file(&s.rfilename).map_err(|e| ProtoError::BadListing(e.to_string()))?;
        files.push(ListedFile {
            name: s.rfilename,
            size: s.size,
            lfs_sha256: s.lfs.and_then(|l| l.sha256),
        });
    }
    Ok(RepoListing {
        commit: commit.to_ascii_lowercase(),
        files,
    })
}

/// Percent-encodes `s` for a URL path, keeping RFC 3986's unreserved characters (and
/// `/` when `keep_slash`), as Python's `urllib.parse.quote` does for Hub URLs.
pub fn encode_path(s: &str, keep_slash: bool) -> String {
    let mut out = String::with_capacity(s.len());
    for &b in s.as_bytes() {
        if b.is_ascii_alphanumeric() || matches!(b, b'-' | b'_' | b'.' | b'~') || (keep_slash && b == b'/') {
            out.push(b as char);
        } else {
            out.push_str(&format!("%{b:02X}"));
        }
    }
    out
}

/// The origin of an absolute http(s) URL: `(scheme, lowercase host, port)`.
pub fn origin(url: &str) -> Result<(String, String, u16), ProtoError> {
    let bad = |reason| ProtoError::BadUrl {
        url: truncate(url),
        reason,
    };
    let (scheme, rest) = url.split_once("://").ok_or(bad("not absolute"))?;
    let scheme = scheme.to_ascii_lowercase();
    let default = match scheme.as_str() {
        "http" => 80,
        "https" => 443,
        _ => return Err(bad("not http or https")),
    };
    let authority = rest.split(['/', '?', '#']).next().unwrap_or("");
    let hostport = authority.rsplit('@').next().unwrap_or(authority);
    if hostport.is_empty() {
        return Err(bad("no host"));
    }
    // [v6]:port, host:port, host
    let (host, port) = if let Some(end) = hostport.strip_prefix('[').and_then(|h| h.find(']').map(|i| i + 1)) {
        let host = &hostport[..=end];
        let port = hostport[end + 1..].strip_prefix(':');
        (host, port)
    } else {
        match hostport.rsplit_once(':') {
            Some((h, p)) => (h, Some(p)),
            None => (hostport, None),
        }
    };
    let port = match port {
        None | Some("") => default,
        Some(p) => p.parse().map_err(|_| bad("bad port"))?,
    };
    if host.is_empty() {
        return Err(bad("no host"));
    }
    Ok((scheme, host.to_ascii_lowercase(), port))
}

/// A redirect target: `location` resolved against the URL that answered it (absolute,
/// scheme-relative `//host/...`, absolute-path `/...`, or relative to its folder).
pub fn join_location(base: &str, location: &str) -> Result<String, ProtoError> {
    let location = location.trim();
    if location.is_empty() || location.chars().any(|c| c.is_control() || c == ' ') {
        return Err(ProtoError::BadUrl {
            url: truncate(location),
            reason: "empty or has spaces or control characters",
        });
    }
    if location.contains("://") && origin(location).is_ok() {
        return Ok(location.to_string());
    }
    let (scheme, rest) = base.split_once("://").ok_or(ProtoError::BadUrl {
        url: truncate(base),
        reason: "not absolute",
    })?;
    origin(base)?;
    if let Some(r) = location.strip_prefix("//") {
        return Ok(format!("{scheme}://{r}"));
    }
    let auth_end = rest.find(['/', '?', '#']).unwrap_or(rest.len());
    let authority = &rest[..auth_end];
    if location.starts_with('/') {
        return Ok(format!("{scheme}://{authority}{location}"));
    }
    let path = rest[auth_end..].split(['?', '#']).next().unwrap_or("");
    let dir = match path.rfind('/') {
        Some(i) => &path[..=i],
        None => "/",
    };
    Ok(format!("{scheme}://{authority}{dir}{location}"))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn h(pairs: &[(&str, &str)]) -> Vec<(String, String)> {
        pairs.iter().map(|(a, b)| (a.to_string(), b.to_string())).collect()
    }

    const C: &str = "0123456789abcdef0123456789abcdef01234567";
    const S: &str = "a948904f2f0f479b8f8197694b30184b0d2ed1c1cd2a1ec0fb85d299a192a447";

    #[test]
    fn lfs_redirect_metadata() {
        let m = parse_file_metadata(
            &h(&[
                ("x-repo-commit", C),
                ("X-Linked-Etag", &format!("\"{S}\"")),
                ("ETag", "\"pointer\""),
                ("X-Linked-Size", "1234"),
                ("Content-Length", "1"),
                ("Location", "https://cdn.example/x?sig=1"),
            ]),
            true,
        )
        .unwrap();
        assert_eq!(m.etag, S);
        assert!(matches!(m.checksum, Checksum::Sha256(_)));
        assert_eq!(m.size, Some(1234));
        assert_eq!(m.location.as_deref(), Some("https://cdn.example/x?sig=1"));
    }

    #[test]
    fn small_file_metadata_and_refusals() {
        let etag = "W/\"3f68cd45302c7b4b532d933e71d9e6e54b1c7d5e\"";
        let m = parse_file_metadata(
            &h(&[("X-Repo-Commit", C), ("ETag", etag), ("Content-Length", "7")]),
            false,
        )
        .unwrap();
        assert_eq!(m.etag, "3f68cd45302c7b4b532d933e71d9e6e54b1c7d5e");
        assert!(matches!(m.checksum, Checksum::GitSha1(_)));
        assert_eq!(m.size, Some(7));
        // a redirect's Content-Length is the redirect body's, not the file's
        let m = parse_file_metadata(
            &h(&[("X-Repo-Commit", C), ("ETag", etag), ("Content-Length", "7")]),
            true,
        )
        .unwrap();
        assert_eq!(m.size, None);
        for bad in [
            h(&[("ETag", etag)]),
            h(&[("X-Repo-Commit", "main"), ("ETag", etag)]),
            h(&[("X-Repo-Commit", C)]),
            h(&[("X-Repo-Commit", C), ("ETag", "\"abc\"")]),
            h(&[
                ("X-Repo-Commit", C),
                ("ETag", "\"../../../../etc/passwd/0123456789abcdef0123\""),
            ]),
            h(&[("X-Repo-Commit", C), ("ETag", etag), ("Content-Length", "-1")]),
            h(&[
                ("X-Repo-Commit", C),
                ("ETag", etag),
                ("X-Linked-Size", "99999999999999999999999"),
            ]),
        ] {
            assert!(parse_file_metadata(&bad, false).is_err(), "{bad:?}");
        }
    }

    #[test]
    fn content_ranges() {
        let r = parse_content_range("bytes 10-19/20").unwrap();
        assert_eq!(r.range, Some((10, 19)));
        assert_eq!(r.total, Some(20));
        assert_eq!(parse_content_range("bytes */20").unwrap().range, None);
        assert_eq!(parse_content_range("bytes 0-4/*").unwrap().total, None);
        for bad in [
            "bytes 5-4/20",
            "bytes 0-20/20",
            "items 0-1/2",
            "bytes 0-1",
            "bytes a-1/2",
            "bytes -1/2",
        ] {
            assert!(parse_content_range(bad).is_err(), "{bad}");
        }
    }

    #[test]
    fn refs_and_listings() {
        assert_eq!(parse_ref(format!("{C}\n").as_bytes()).unwrap(), C);
        assert!(parse_ref(b"main").is_err());
        assert!(parse_ref(&[0xff; 40]).is_err());
        let l = parse_listing(
            format!(
                r#"{{"id":"o/n","sha":"{C}","siblings":[{{"rfilename":"a.json"}},
                {{"rfilename":"d/m.safetensors","size":5,"lfs":{{"sha256":"{S}","size":5}}}}]}}"#
            )
            .as_bytes(),
        )
        .unwrap();
        assert_eq!(l.commit, C);
        assert_eq!(l.files.len(), 2);
        assert_eq!(l.files[1].size, Some(5));
        assert_eq!(l.files[1].lfs_sha256.as_deref(), Some(S));
        for bad in [
            "{}".to_string(),
            r#"{"sha":"main","siblings":[]}"#.to_string(),
            format!(r#"{{"sha":"{C}","siblings":[{{"rfilename":"../x"}}]}}"#),
            format!(r#"{{"sha":"{C}","siblings":[{{"size":1}}]}}"#),
            "[".into(),
        ] {
            assert!(parse_listing(bad.as_bytes()).is_err(), "{bad}");
        }
    }

    #[test]
    fn urls() {
        assert_eq!(encode_path("refs/pr/1", false), "refs%2Fpr%2F1");
        assert_eq!(encode_path("a b/c+d.bin", true), "a%20b/c%2Bd.bin");
        assert_eq!(
            origin("https://HF.co/x").unwrap(),
            ("https".into(), "hf.co".into(), 443)
        );
        assert_eq!(origin("http://127.0.0.1:8080").unwrap().2, 8080);
        assert_eq!(
            origin("http://u:p@[::1]:9/x").unwrap(),
            ("http".into(), "[::1]".into(), 9)
        );
        assert!(origin("ftp://x").is_err());
        assert!(origin("http://:80/").is_err());
        let base = "http://h:1/o/n/resolve/main/f.bin?x=1";
        assert_eq!(join_location(base, "/a/b").unwrap(), "http://h:1/a/b");
        assert_eq!(
            join_location(base, "g.bin").unwrap(),
            "http://h:1/o/n/resolve/main/g.bin"
        );
        assert_eq!(join_location(base, "//cdn/x").unwrap(), "http://cdn/x");
        assert_eq!(join_location(base, "https://cdn/x?s=1").unwrap(), "https://cdn/x?s=1");
        assert!(join_location(base, "").is_err());
        assert!(join_location("nope", "/x").is_err());
    }
}
