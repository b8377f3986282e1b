//! A Hub-shaped HTTP server on loopback for the download tests: `resolve` answers with the
//! Hub's headers (`X-Repo-Commit`, `ETag` / `X-Linked-Etag`, `X-Linked-Size`, a 302 to a
//! "CDN" on a second loopback port for LFS files, a relative 307 for a renamed
//! repository), `Range` requests, the revision listing, the Hub's error codes, and faults:
//! a wrong checksum, a connection cut mid-file, a server that ignores ranges.
//!
//! Both listeners bind 127.0.0.1 port 0. One thread serves them, one connection at a time,
//! each answered with `Connection: close`; it stops when the server is dropped or after
//! [`LIFETIME`], whichever comes first, and every socket has read and write timeouts.

#![allow(dead_code)]

use std::collections::BTreeMap;
use std::io::{Read, Write};
use std::net::{Shutdown, TcpListener, TcpStream};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use sha1::Sha1;
use sha2::{Digest, Sha256};

/// The longest a server lives.
pub const LIFETIME: Duration = Duration::from_secs(120);
/// The commit every served repository is at.
pub const COMMIT: &str = "c0ffee0000000000000000000000000000c0ffee";

/// A served file and its faults.
#[derive(Clone, Default)]
pub struct ServedFile {
    pub content: Vec<u8>,
    /// Served through the LFS redirect (etag = sha256), else directly (etag = git sha1).
    pub lfs: bool,
    /// Send these bytes instead of `content` (its etag stays that of `content`).
    pub wrong_content: Option<Vec<u8>>,
    /// Close the connection after this many body bytes, `cuts` times.
    pub cut_after: Option<usize>,
    pub cuts: usize,
    /// Answer every GET with the whole file (200), ignoring `Range`.
    pub ignore_range: bool,
}

impl ServedFile {
    pub fn small(content: &[u8]) -> ServedFile {
        ServedFile {
            content: content.to_vec(),
            ..Default::default()
        }
    }
    pub fn lfs(content: &[u8]) -> ServedFile {
        ServedFile {
            content: content.to_vec(),
            lfs: true,
            ..Default::default()
        }
    }
    pub fn sha256(&self) -> String {
        hex(&Sha256::digest(&self.content))
    }
    pub fn git_sha1(&self) -> String {
        let mut h = Sha1::new();
        h.update(format!("blob {}\0", self.content.len()).as_bytes());
        h.update(&self.content);
        hex(&h.finalize())
    }
    /// The etag the Hub gives this file: its blob name in the cache.
    pub fn etag(&self) -> String {
        if self.lfs {
            self.sha256()
        } else {
            self.git_sha1()
        }
    }
}

pub fn hex(b: &[u8]) -> String {
    b.iter().map(|x| format!("{x:02x}")).collect()
}

/// One request as the server saw it.
#[derive(Debug, Clone)]
pub struct Seen {
    /// 0: the endpoint, 1: the CDN.
    pub listener: usize,
    pub method: String,
    pub path: String,
    pub headers: Vec<(String, String)>,
}

impl Seen {
    pub fn header(&self, name: &str) -> Option<&str> {
        self.headers
            .iter()
            .find(|(n, _)| n.eq_ignore_ascii_case(name))
            .map(|(_, v)| v.as_str())
    }
}

#[derive(Default)]
struct State {
    /// repo -> file -> served file
    repos: BTreeMap<String, BTreeMap<String, ServedFile>>,
    /// old repo id -> new (answered with a relative 307)
    renamed: BTreeMap<String, String>,
    seen: Vec<Seen>,
}

pub struct FakeHub {
    pub endpoint: String,
    pub cdn: String,
    state: Arc<Mutex<State>>,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

impl FakeHub {
    pub fn start() -> FakeHub {
        let api = TcpListener::bind("127.0.0.1:0").unwrap();
        let cdn = TcpListener::bind("127.0.0.1:0").unwrap();
        api.set_nonblocking(true).unwrap();
        cdn.set_nonblocking(true).unwrap();
        let endpoint = format!("http://{}", api.local_addr().unwrap());
        let cdn_url = format!("http://{}", cdn.local_addr().unwrap());
        let state = Arc::new(Mutex::new(State::default()));
        let stop = Arc::new(AtomicBool::new(false));
        let (st, sp, cu) = (state.clone(), stop.clone(), cdn_url.clone());
        let thread = std::thread::spawn(move || {
            let deadline = Instant::now() + LIFETIME;
            while !sp.load(Ordering::Relaxed) && Instant::now() < deadline {
                let mut idle = true;
                for (i, l) in [&api, &cdn].into_iter().enumerate() {
                    if let Ok((s, _)) = l.accept() {
                        idle = false;
                        serve(s, i, &st, &cu);
                    }
                }
                if idle {
                    std::thread::sleep(Duration::from_millis(2));
                }
            }
        });
        FakeHub {
            endpoint,
            cdn: cdn_url,
            state,
            stop,
            thread: Some(thread),
        }
    }

    pub fn add(&self, repo: &str, file: &str, f: ServedFile) {
        let mut s = self.state.lock().unwrap();
        s.repos.entry(repo.to_string()).or_default().insert(file.to_string(), f);
    }

    pub fn rename(&self, old: &str, new: &str) {
        self.state
            .lock()
            .unwrap()
            .renamed
            .insert(old.to_string(), new.to_string());
    }

    pub fn seen(&self) -> Vec<Seen> {
        self.state.lock().unwrap().seen.clone()
    }

    pub fn clear_seen(&self) {
        self.state.lock().unwrap().seen.clear();
    }
}

impl Drop for FakeHub {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// Method, path and headers of a request.
type Head = (String, String, Vec<(String, String)>);

fn read_head(s: &mut TcpStream) -> Option<Head> {
    let mut buf = Vec::new();
    let mut byte = [0u8; 1];
    while !buf.ends_with(b"\r\n\r\n") {
        if buf.len() > 64 << 10 || s.read(&mut byte).ok()? == 0 {
            return None;
        }
        buf.push(byte[0]);
    }
    let text = String::from_utf8_lossy(&buf).to_string();
    let mut lines = text.split("\r\n");
    let mut first = lines.next()?.split(' ');
    let (method, path) = (first.next()?.to_string(), first.next()?.to_string());
    let headers = lines
        .filter_map(|l| l.split_once(':'))
        .map(|(k, v)| (k.trim().to_string(), v.trim().to_string()))
        .collect();
    Some((method, path, headers))
}

struct Answer {
    status: u16,
    headers: Vec<(String, String)>,
    body: Vec<u8>,
    /// Close after this many body bytes (a cut connection).
    cut: Option<usize>,
}

impl Answer {
    fn new(status: u16) -> Answer {
        Answer {
            status,
            headers: Vec::new(),
            body: Vec::new(),
            cut: None,
        }
    }
    fn h(mut self, k: &str, v: impl Into<String>) -> Answer {
        self.headers.push((k.to_string(), v.into()));
        self
    }
    fn error(status: u16, code: &str) -> Answer {
        Answer::new(status)
            .h("X-Error-Code", code)
            .h("X-Error-Message", format!("{code} (fake hub)"))
    }
}

fn serve(mut s: TcpStream, listener: usize, state: &Mutex<State>, cdn: &str) {
    let _ = s.set_nonblocking(false);
    let _ = s.set_read_timeout(Some(Duration::from_secs(5)));
    let _ = s.set_write_timeout(Some(Duration::from_secs(5)));
    let Some((method, path, headers)) = read_head(&mut s) else {
        return;
    };
    let seen = Seen {
        listener,
        method: method.clone(),
        path: path.clone(),
        headers,
    };
    let a = {
        let mut st = state.lock().unwrap();
        st.seen.push(seen.clone());
        route(&mut st, &seen, cdn)
    };
    let body_len = a.body.len();
    let mut head = format!("HTTP/1.1 {} X\r\n", a.status);
    for (k, v) in &a.headers {
        head.push_str(&format!("{k}: {v}\r\n"));
    }
    if !a.headers.iter().any(|(k, _)| k.eq_ignore_ascii_case("content-length")) {
        head.push_str(&format!("Content-Length: {body_len}\r\n"));
    }
    head.push_str("Connection: close\r\n\r\n");
    let _ = s.write_all(head.as_bytes());
    if method != "HEAD" {
        let n = a.cut.unwrap_or(body_len).min(body_len);
        let _ = s.write_all(&a.body[..n]);
    }
    let _ = s.flush();
    let _ = s.shutdown(Shutdown::Both);
}

fn range_start(seen: &Seen) -> Option<usize> {
    seen.header("Range")?
        .strip_prefix("bytes=")?
        .strip_suffix('-')?
        .parse()
        .ok()
}

/// The body of a GET of `f` (honouring `Range`), with its faults.
fn content(f: &mut ServedFile, seen: &Seen) -> Answer {
    let data = f.wrong_content.clone().unwrap_or_else(|| f.content.clone());
    let len = data.len();
    let start = if f.ignore_range { None } else { range_start(seen) };
    let mut a = match start {
        Some(s) if s >= len => return Answer::new(416).h("Content-Range", format!("bytes */{len}")),
        Some(s) => {
            let mut a = Answer::new(206).h("Content-Range", format!("bytes {s}-{}/{len}", len - 1));
            a.body = data[s..].to_vec();
            a
        }
        None => {
            let mut a = Answer::new(200);
            a.body = data;
            a
        }
    };
    a = a.h("Accept-Ranges", "bytes");
    if f.cuts > 0 {
        if let Some(c) = f.cut_after {
            f.cuts -= 1;
            a.cut = Some(c);
        }
    }
    a
}

fn route(st: &mut State, seen: &Seen, cdn: &str) -> Answer {
    let path = seen.path.split('?').next().unwrap_or("");
    let parts: Vec<&str> = path.trim_start_matches('/').split('/').collect();
    if seen.listener == 1 {
        // CDN: /blob/{repo-org}/{repo-name}/{file...}
        if parts.len() >= 4 && parts[0] == "blob" {
            let repo = format!("{}/{}", parts[1], parts[2]);
            let file = decode(&parts[3..].join("/"));
            if let Some(f) = st.repos.get_mut(&repo).and_then(|r| r.get_mut(&file)) {
                return content(f, seen);
            }
        }
        return Answer::new(404);
    }
    // /api/models/{org}/{name}/revision/{rev}
    if parts.len() == 6 && parts[0] == "api" && parts[1] == "models" && parts[4] == "revision" {
        let repo = format!("{}/{}", parts[2], parts[3]);
        let Some(files) = st.repos.get(&repo) else {
            return Answer::error(401, "RepoNotFound");
        };
        if !["main", COMMIT].contains(&decode(parts[5]).as_str()) {
            return Answer::error(404, "RevisionNotFound");
        }
        let siblings: Vec<String> = files.keys().map(|k| format!("{{\"rfilename\":\"{k}\"}}")).collect();
        let mut a = Answer::new(200).h("Content-Type", "application/json");
        a.body = format!(
            "{{\"id\":\"{repo}\",\"sha\":\"{COMMIT}\",\"siblings\":[{}]}}",
            siblings.join(",")
        )
        .into_bytes();
        return a;
    }
    // /{org}/{name}/resolve/{rev}/{file...}
    if parts.len() >= 5 && parts[2] == "resolve" {
        let repo = format!("{}/{}", parts[0], parts[1]);
        if let Some(new) = st.renamed.get(&repo) {
            let rest = parts[2..].join("/");
            return Answer::new(307).h("Location", format!("/{new}/{rest}"));
        }
        let rev = decode(parts[3]);
        let file = decode(&parts[4..].join("/"));
        let Some(files) = st.repos.get_mut(&repo) else {
            return Answer::error(401, "RepoNotFound");
        };
        if !["main", COMMIT].contains(&rev.as_str()) {
            return Answer::error(404, "RevisionNotFound");
        }
        let Some(f) = files.get_mut(&file) else {
            return Answer::error(404, "EntryNotFound").h("X-Repo-Commit", COMMIT);
        };
        if f.lfs {
            let location = format!("{cdn}/blob/{repo}/{}?X-Amz-Signature=fake", parts[4..].join("/"));
            return Answer::new(302)
                .h("X-Repo-Commit", COMMIT)
                .h("X-Linked-Etag", format!("\"{}\"", f.sha256()))
                .h("X-Linked-Size", f.content.len().to_string())
                .h("ETag", "\"0000000000000000000000000000000000000000\"")
                .h("Location", location);
        }
        let etag = f.git_sha1();
        let size = f.content.len();
        if seen.method == "HEAD" {
            return Answer::new(200)
                .h("X-Repo-Commit", COMMIT)
                .h("ETag", format!("\"{etag}\""))
                .h("Content-Length", size.to_string());
        }
        return content(f, seen)
            .h("X-Repo-Commit", COMMIT)
            .h("ETag", format!("\"{etag}\""));
    }
    Answer::new(404)
}

/// Percent-decoding of a path part.
fn decode(s: &str) -> String {
    let b = s.as_bytes();
    let nib = |c: u8| (c as char).to_digit(16).map(|d| d as u8);
    let mut out = Vec::with_capacity(b.len());
    let mut i = 0;
    while i < b.len() {
        if b[i] == b'%' && i + 3 <= b.len() {
            if let (Some(h), Some(l)) = (nib(b[i + 1]), nib(b[i + 2])) {
                out.push(h << 4 | l);
                i += 3;
                continue;
            }
        }
        out.push(b[i]);
        i += 1;
    }
    String::from_utf8_lossy(&out).to_string()
}
