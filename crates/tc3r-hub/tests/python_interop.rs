//! The cache is shared with Python's `huggingface_hub`, checked with huggingface_hub
//! itself against the loopback Hub of `common`: it finds our downloads
//! (`hf_hub_download(local_files_only=True)`, `try_to_load_from_cache`, `scan_cache_dir`),
//! and we find its downloads (made with `HF_ENDPOINT` pointing at the same server) offline,
//! and online without fetching them again.
//!
//! Needs `python3` with `huggingface_hub`; without it the test says so and passes, unless
//! `TC3R_REQUIRE_HF_HUB=1` (CI sets it, and installs the package).

use crate::common;

use std::fs;
use std::path::Path;
use std::process::Command;
use std::time::Duration;

use common::{FakeHub, ServedFile, COMMIT};
use tc3r_hub::{Cache, Hub, NoProgress, RepoId};

const REPO: &str = "org/shared";

fn python() -> Option<String> {
    let py = std::env::var("TC3R_PYTHON").unwrap_or_else(|_| "python3".into());
    let ok = Command::new(&py)
        .args(["-c", "import huggingface_hub"])
        .output()
        .is_ok_and(|o| o.status.success());
    if ok {
        return Some(py);
    }
    if std::env::var("TC3R_REQUIRE_HF_HUB").as_deref() == Ok("1") {
        panic!("{py} cannot import huggingface_hub (TC3R_REQUIRE_HF_HUB=1): pip install huggingface_hub");
    }
    eprintln!("skipped: {py} has no huggingface_hub (set TC3R_REQUIRE_HF_HUB=1 to require it)");
    None
}

/// Runs a Python snippet with huggingface_hub configured for `cache` and `endpoint` only
/// (no user token, config or cache); returns its standard output.
fn run_py(py: &str, script: &str, cache: &Path, endpoint: &str, home: &Path) -> String {
    let mut cmd = Command::new(py);
    cmd.args(["-c", script])
        .env_remove("HF_TOKEN")
        .env_remove("HUGGING_FACE_HUB_TOKEN")
        .env_remove("HF_HUB_OFFLINE")
        .env_remove("HF_HUB_CACHE")
        .env("HOME", home)
        .env("HF_HOME", home.join("hf"))
        .env("HF_HUB_CACHE", cache)
        .env("HF_ENDPOINT", endpoint)
        .env("HF_HUB_DISABLE_TELEMETRY", "1")
        .env("HF_HUB_DISABLE_XET", "1")
        .env("HF_HUB_DISABLE_PROGRESS_BARS", "1")
        .env("HF_HUB_ETAG_TIMEOUT", "5")
        .env("HF_HUB_DOWNLOAD_TIMEOUT", "10");
    let out = cmd.output().expect("run python");
    assert!(
        out.status.success(),
        "python failed:\n{}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout).unwrap()
}

fn files() -> Vec<(&'static str, ServedFile)> {
    let big: Vec<u8> = (0..200_000u32).map(|i| (i.wrapping_mul(7919) >> 3) as u8).collect();
    vec![
        ("config.json", ServedFile::small(br#"{"layers": 2}"#)),
        ("model.safetensors", ServedFile::lfs(&big)),
        ("sub/notes.txt", ServedFile::small(b"nested\n")),
    ]
}

#[test]
fn huggingface_hub_and_we_share_one_cache() {
    let Some(py) = python() else { return };
    let tmp = tempfile::tempdir().unwrap();
    let server = FakeHub::start();
    for (n, f) in files() {
        server.add(REPO, n, f);
    }
    let repo = RepoId::parse(REPO).unwrap();
    let names: Vec<&str> = files().iter().map(|(n, _)| *n).collect();
    let names_py = format!("{names:?}");

    // 1. We download; huggingface_hub finds every file without the network.
    let ours = tmp.path().join("ours");
    let hub = Hub::new(Cache::new(&ours))
        .with_endpoint(&server.endpoint)
        .unwrap()
        .with_timeouts(Duration::from_secs(5), Duration::from_secs(5));
    let snap = hub.download(&repo, "main", &[], &mut NoProgress).unwrap();
    let script = format!(
        r#"
import json
from huggingface_hub import hf_hub_download, try_to_load_from_cache, scan_cache_dir
out = {{}}
for name in {names_py}:
    a = hf_hub_download("{REPO}", name, local_files_only=True)
    b = try_to_load_from_cache("{REPO}", name)
    out[name] = [a, b]
info = scan_cache_dir()
repos = [r for r in info.repos if r.repo_id == "{REPO}"]
r = repos[0]
revs = list(r.revisions)
out["_scan"] = {{
    "warnings": [str(w) for w in info.warnings],
    "refs": sorted(r.refs),
    "commits": [v.commit_hash for v in revs],
    "files": sorted(f.file_name for v in revs for f in v.files),
    "size": r.size_on_disk,
}}
print(json.dumps(out))
"#
    );
    let out = run_py(&py, &script, &ours, &server.endpoint, tmp.path());
    let v: serde_json::Value = serde_json::from_str(out.trim()).unwrap();
    for (name, path) in snap.names.iter().zip(&snap.files) {
        let want = path.display().to_string();
        assert_eq!(v[name][0], want.as_str(), "hf_hub_download({name})");
        assert_eq!(v[name][1], want.as_str(), "try_to_load_from_cache({name})");
    }
    let scan = &v["_scan"];
    assert_eq!(scan["warnings"], serde_json::json!([]), "scan_cache_dir warnings");
    assert_eq!(scan["refs"], serde_json::json!(["main"]));
    assert_eq!(scan["commits"], serde_json::json!([COMMIT]));
    assert_eq!(
        scan["files"],
        serde_json::json!(["config.json", "model.safetensors", "notes.txt"])
    );
    let total: usize = files().iter().map(|(_, f)| f.content.len()).sum();
    assert_eq!(scan["size"], total as u64);

    // 2. huggingface_hub downloads from the same server; we find its files offline, and
    //    online we ask for metadata only (no content request).
    let theirs = tmp.path().join("theirs");
    let script = format!(
        r#"
from huggingface_hub import hf_hub_download
for name in {names_py}:
    print(hf_hub_download("{REPO}", name))
"#
    );
    let out = run_py(&py, &script, &theirs, &server.endpoint, tmp.path());
    let their_paths: Vec<&str> = out.lines().collect();
    assert_eq!(their_paths.len(), names.len());
    let offline = Hub::new(Cache::new(&theirs)).offline(true);
    for ((name, f), p) in files().iter().zip(&their_paths) {
        let found = offline.file(&repo, "main", name, &mut NoProgress).unwrap();
        assert_eq!(found.display().to_string(), *p, "{name}");
        assert_eq!(fs::read(&found).unwrap(), f.content, "{name}");
    }
    let listed = offline.cache().list(Some(&repo), true).unwrap();
    assert_eq!(listed.len(), names.len());
    assert!(listed.iter().all(|f| f.refs == ["main"] && f.size.is_some()));
    server.clear_seen();
    let online = Hub::new(Cache::new(&theirs))
        .with_endpoint(&server.endpoint)
        .unwrap()
        .with_timeouts(Duration::from_secs(5), Duration::from_secs(5));
    for name in &names {
        online.file(&repo, "main", name, &mut NoProgress).unwrap();
    }
    let seen = server.seen();
    assert!(seen.iter().all(|s| s.method == "HEAD" && s.listener == 0), "{seen:?}");
}
