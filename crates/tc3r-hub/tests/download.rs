//! Downloads against a Hub-shaped loopback server (`common`): the cache layout as
//! huggingface_hub writes it, resume after a cut connection, refusal of a bad checksum
//! with nothing left under the final name, errors of the Hub, offline mode, `--include`.

use crate::common;

use std::fs;
use std::path::{Path, PathBuf};
use std::time::Duration;

use common::{FakeHub, ServedFile, COMMIT};
use tc3r_hub::{Cache, Hub, HubError, ModelRef, Progress, RepoId};

const REPO: &str = "org/model";

/// Records what a download reports.
#[derive(Default)]
struct Record {
    starts: Vec<(String, Option<u64>, u64)>,
    bytes: u64,
    restarts: usize,
    notes: Vec<String>,
    finished: Vec<String>,
}

impl Progress for Record {
    fn start(&mut self, file: &str, total: Option<u64>, resumed: u64) {
        self.starts.push((file.to_string(), total, resumed));
    }
    fn advance(&mut self, bytes: u64) {
        self.bytes += bytes;
    }
    fn restart(&mut self) {
        self.restarts += 1;
    }
    fn note(&mut self, message: &str) {
        self.notes.push(message.to_string());
    }
    fn finish(&mut self, file: &str) {
        self.finished.push(file.to_string());
    }
}

fn repo() -> RepoId {
    RepoId::parse(REPO).unwrap()
}

/// Deterministic bytes that are not all alike.
fn bytes(n: usize, seed: u8) -> Vec<u8> {
    (0..n)
        .map(|i| (i as u32).wrapping_mul(2_654_435_761).to_le_bytes()[3] ^ seed)
        .collect()
}

/// A small safetensors file (two f32 tensors), made by tc3r-weights.
fn safetensors_bytes(dir: &Path) -> Vec<u8> {
    let p = dir.join("gen.safetensors");
    tc3r_weights::write_safetensors_f32(&p, &[("a", &[2, 3], &[1.0; 6]), ("b", &[4], &[0.5; 4])]).unwrap();
    fs::read(p).unwrap()
}

fn hub(server: &FakeHub, cache: &Path) -> Hub {
    Hub::new(Cache::new(cache))
        .with_endpoint(&server.endpoint)
        .unwrap()
        .with_timeouts(Duration::from_secs(5), Duration::from_secs(5))
        .with_retries(0, Duration::ZERO)
}

fn no_partial_files(cache: &Path) -> Vec<PathBuf> {
    let mut found = Vec::new();
    let blobs = cache.join("models--org--model/blobs");
    if let Ok(rd) = fs::read_dir(blobs) {
        for e in rd.flatten() {
            if e.file_name().to_string_lossy().ends_with(".incomplete") {
                found.push(e.path());
            }
        }
    }
    found
}

#[test]
fn downloads_into_the_huggingface_layout() {
    let tmp = tempfile::tempdir().unwrap();
    let server = FakeHub::start();
    let st = ServedFile::lfs(&safetensors_bytes(tmp.path()));
    let cfg = ServedFile::small(br#"{"dim": 4}"#);
    let nested = ServedFile::lfs(&bytes(3000, 7));
    server.add(REPO, "model.safetensors", st.clone());
    server.add(REPO, "config.json", cfg.clone());
    server.add(REPO, "sub/dir/data.bin", nested.clone());
    let cache = tmp.path().join("hub");
    let hub = hub(&server, &cache).with_token(Some("hf_secret".into()));
    let mut rec = Record::default();
    let snap = hub.download(&repo(), "main", &[], &mut rec).unwrap();

    assert_eq!(snap.commit, COMMIT);
    assert_eq!(snap.names, ["config.json", "model.safetensors", "sub/dir/data.bin"]);
    let root = cache.join("models--org--model");
    assert_eq!(snap.dir, root.join("snapshots").join(COMMIT));
    assert_eq!(fs::read_to_string(root.join("refs/main")).unwrap(), COMMIT);
    for (name, f, link) in [
        ("model.safetensors", &st, format!("../../blobs/{}", st.sha256())),
        ("config.json", &cfg, format!("../../blobs/{}", cfg.git_sha1())),
        (
            "sub/dir/data.bin",
            &nested,
            format!("../../../../blobs/{}", nested.sha256()),
        ),
    ] {
        let p = root.join("snapshots").join(COMMIT).join(name);
        assert_eq!(fs::read_link(&p).unwrap(), PathBuf::from(&link), "{name}");
        assert_eq!(fs::read(&p).unwrap(), f.content, "{name}");
        assert_eq!(fs::read(root.join("blobs").join(f.etag())).unwrap(), f.content);
        assert!(cache
            .join(".locks/models--org--model")
            .join(format!("{}.lock", f.etag()))
            .exists());
    }
    assert!(no_partial_files(&cache).is_empty());
    let total = (st.content.len() + cfg.content.len() + nested.content.len()) as u64;
    assert_eq!(rec.bytes, total);
    assert_eq!(rec.finished.len(), 3);
    assert!(rec.starts.iter().all(|(_, t, r)| t.is_some() && *r == 0));

    // The token goes to the endpoint, never to the CDN the LFS files redirect to.
    let seen = server.seen();
    assert!(seen.iter().any(|s| s.listener == 1), "LFS content came from the CDN");
    for s in &seen {
        let auth = s.header("Authorization");
        if s.listener == 0 {
            assert_eq!(auth, Some("Bearer hf_secret"), "{} {}", s.method, s.path);
        } else {
            assert_eq!(auth, None, "token leaked to {}", s.path);
        }
        assert_eq!(s.header("Accept-Encoding"), Some("identity"));
    }

    // Again: everything is in the cache; only the listing is asked for.
    server.clear_seen();
    let again = hub.download(&repo(), "main", &[], &mut Record::default()).unwrap();
    assert_eq!(again, snap);
    let seen = server.seen();
    assert_eq!(seen.len(), 1, "{seen:?}");
    assert!(seen[0].path.starts_with("/api/models/org/model/revision/main"));

    // The listing `trackcraft3r models` prints.
    let list = hub.cache().list(None, true).unwrap();
    let rows: Vec<(String, String, Option<u64>, Option<String>)> = list
        .iter()
        .map(|f| {
            (
                f.file.clone(),
                f.revision_label(),
                f.size,
                f.dtypes.as_ref().map(|d| d.to_string()),
            )
        })
        .collect();
    assert_eq!(
        rows,
        [
            (
                "config.json".into(),
                "main".into(),
                Some(cfg.content.len() as u64),
                None
            ),
            (
                "model.safetensors".into(),
                "main".into(),
                Some(st.content.len() as u64),
                Some("F32".into())
            ),
            ("sub/dir/data.bin".into(), "main".into(), Some(3000), None),
        ]
    );
    assert!(list.iter().all(|f| f.repo == repo() && f.commit == COMMIT));
}

#[test]
fn one_file_by_reference_and_include_patterns() {
    let tmp = tempfile::tempdir().unwrap();
    let server = FakeHub::start();
    let big = ServedFile::lfs(&bytes(50_000, 1));
    server.add(REPO, "models_t5.pth", big.clone());
    server.add(REPO, "config.json", ServedFile::small(b"{}"));
    server.add(
        REPO,
        "diffusion_pytorch_model.safetensors",
        ServedFile::lfs(&bytes(100, 2)),
    );
    let cache = tmp.path().join("hub");
    let hub = hub(&server, &cache);

    let only = hub
        .download(
            &repo(),
            "main",
            &["*.json".into(), "diffusion_*".into()],
            &mut Record::default(),
        )
        .unwrap();
    assert_eq!(only.names, ["config.json", "diffusion_pytorch_model.safetensors"]);
    assert!(
        !cache.join("models--org--model/blobs").join(big.sha256()).exists(),
        "the .pth was not fetched"
    );

    let r = ModelRef::parse("org/model:models_t5.pth").unwrap();
    let p = hub.resolve(&r, None, &mut Record::default()).unwrap();
    assert_eq!(fs::read(&p).unwrap(), big.content);
    // a reference without a file takes the caller's default file
    let r = ModelRef::parse("org/model").unwrap();
    let p = hub.resolve(&r, Some("config.json"), &mut Record::default()).unwrap();
    assert_eq!(fs::read(p).unwrap(), b"{}");

    match hub.download(&repo(), "main", &["*.gguf".into()], &mut Record::default()) {
        Err(HubError::NoMatch { available, .. }) => assert!(available.contains("models_t5.pth"), "{available}"),
        other => panic!("{other:?}"),
    }
}

#[test]
fn resumes_after_a_cut_connection() {
    let tmp = tempfile::tempdir().unwrap();
    let server = FakeHub::start();
    let mut f = ServedFile::lfs(&bytes(300_000, 3));
    f.cut_after = Some(100_000);
    f.cuts = 1;
    server.add(REPO, "model.safetensors", f.clone());
    let cache = tmp.path().join("hub");
    let hub = hub(&server, &cache);

    // No retries: the call fails, the partial file stays for the next one.
    let e = hub
        .file(&repo(), "main", "model.safetensors", &mut Record::default())
        .unwrap_err();
    assert!(e.is_transient(), "{e}");
    let partial = cache
        .join("models--org--model/blobs")
        .join(format!("{}.incomplete", f.sha256()));
    assert_eq!(fs::metadata(&partial).unwrap().len(), 100_000);
    assert!(!cache.join("models--org--model/blobs").join(f.sha256()).exists());
    assert!(!cache
        .join("models--org--model/snapshots")
        .join(COMMIT)
        .join("model.safetensors")
        .exists());
    assert!(
        !cache.join("models--org--model/refs/main").exists(),
        "no ref before a file is in place"
    );

    // The next call asks for the rest only.
    server.clear_seen();
    let mut rec = Record::default();
    let p = hub.file(&repo(), "main", "model.safetensors", &mut rec).unwrap();
    assert_eq!(fs::read(&p).unwrap(), f.content);
    assert_eq!(rec.starts, [("model.safetensors".into(), Some(300_000), 100_000)]);
    assert_eq!(rec.bytes, 200_000);
    let gets: Vec<_> = server.seen().into_iter().filter(|s| s.method == "GET").collect();
    assert_eq!(gets.len(), 1);
    assert_eq!(gets[0].header("Range"), Some("bytes=100000-"));
    assert!(no_partial_files(&cache).is_empty());

    // With retries, one call rides over two cuts.
    let mut g = ServedFile::lfs(&bytes(200_000, 4));
    g.cut_after = Some(70_000);
    g.cuts = 2;
    server.add(REPO, "other.bin", g.clone());
    let mut rec = Record::default();
    let p = hub
        .clone()
        .with_retries(3, Duration::ZERO)
        .file(&repo(), "main", "other.bin", &mut rec)
        .unwrap();
    assert_eq!(fs::read(p).unwrap(), g.content);
    assert_eq!(rec.notes.len(), 2, "{:?}", rec.notes);
    assert_eq!(rec.bytes, 200_000);
}

#[test]
fn a_server_that_ignores_the_range_restarts_the_file() {
    let tmp = tempfile::tempdir().unwrap();
    let server = FakeHub::start();
    let mut f = ServedFile::lfs(&bytes(10_000, 5));
    f.ignore_range = true;
    server.add(REPO, "w.bin", f.clone());
    let cache = tmp.path().join("hub");
    let blobs = cache.join("models--org--model/blobs");
    fs::create_dir_all(&blobs).unwrap();
    fs::write(blobs.join(format!("{}.incomplete", f.sha256())), &f.content[..4000]).unwrap();
    let mut rec = Record::default();
    let p = hub(&server, &cache).file(&repo(), "main", "w.bin", &mut rec).unwrap();
    assert_eq!(fs::read(p).unwrap(), f.content);
    assert_eq!(rec.restarts, 1);
}

#[test]
fn refuses_a_bad_checksum_and_leaves_nothing() {
    let tmp = tempfile::tempdir().unwrap();
    let server = FakeHub::start();
    let mut lfs = ServedFile::lfs(&bytes(5000, 6));
    lfs.wrong_content = Some(bytes(5000, 9));
    let mut small = ServedFile::small(b"{\"a\": 1}");
    small.wrong_content = Some(b"{\"a\": 2}".to_vec());
    server.add(REPO, "model.safetensors", lfs.clone());
    server.add(REPO, "config.json", small.clone());
    let cache = tmp.path().join("hub");
    let hub = hub(&server, &cache);
    for (name, f, algo) in [
        ("model.safetensors", &lfs, "sha256"),
        ("config.json", &small, "git-sha1"),
    ] {
        match hub.file(&repo(), "main", name, &mut Record::default()) {
            Err(HubError::ChecksumMismatch {
                algorithm, expected, ..
            }) => {
                assert_eq!(algorithm, algo);
                assert_eq!(expected, f.etag());
            }
            other => panic!("{name}: {other:?}"),
        }
        let root = cache.join("models--org--model");
        assert!(!root.join("blobs").join(f.etag()).exists(), "{name}");
        assert!(!root.join("snapshots").join(COMMIT).join(name).exists(), "{name}");
    }
    assert!(no_partial_files(&cache).is_empty());
    assert!(!cache.join("models--org--model/refs/main").exists());

    // A corrupt partial file is resumed, fails the check, and is fetched again whole.
    let good = ServedFile::lfs(&bytes(8000, 10));
    server.add(REPO, "good.bin", good.clone());
    let blobs = cache.join("models--org--model/blobs");
    fs::write(blobs.join(format!("{}.incomplete", good.sha256())), bytes(3000, 99)).unwrap();
    let mut rec = Record::default();
    let p = hub.file(&repo(), "main", "good.bin", &mut rec).unwrap();
    assert_eq!(fs::read(p).unwrap(), good.content);
    assert_eq!(rec.starts.len(), 2, "resumed, then from the start");
    assert_eq!(rec.starts[1].2, 0);
}

#[test]
fn hub_errors_are_typed() {
    let tmp = tempfile::tempdir().unwrap();
    let server = FakeHub::start();
    server.add(REPO, "config.json", ServedFile::small(b"{}"));
    let hub = hub(&server, &tmp.path().join("hub"));
    let mut rec = Record::default();
    assert!(matches!(
        hub.file(&repo(), "main", "missing.bin", &mut rec),
        Err(HubError::FileNotFound { .. })
    ));
    assert!(matches!(
        hub.file(&repo(), "v9", "config.json", &mut rec),
        Err(HubError::RevisionNotFound { .. })
    ));
    let other = RepoId::parse("org/nothing").unwrap();
    let e = hub.file(&other, "main", "config.json", &mut rec).unwrap_err();
    assert!(matches!(e, HubError::RepoNotFound { token: false, .. }), "{e}");
    assert!(e.to_string().contains("HF_TOKEN"), "{e}");
    assert!(matches!(
        hub.listing(&other, "main"),
        Err(HubError::RepoNotFound { .. })
    ));
    assert!(matches!(
        hub.download(&repo(), "main", &["[".into()], &mut rec),
        Err(HubError::BadPattern { .. })
    ));
    // a renamed repository answers with a relative redirect, which is followed
    server.rename("old/model", REPO);
    let p = hub
        .file(&RepoId::parse("old/model").unwrap(), "main", "config.json", &mut rec)
        .unwrap();
    assert_eq!(fs::read(p).unwrap(), b"{}");
}

#[test]
fn offline_uses_the_cache_only() {
    let tmp = tempfile::tempdir().unwrap();
    let server = FakeHub::start();
    server.add(REPO, "config.json", ServedFile::small(b"{}"));
    server.add(REPO, "model.safetensors", ServedFile::lfs(&bytes(64, 1)));
    let cache = tmp.path().join("hub");
    let online = hub(&server, &cache);
    let cached = online
        .file(&repo(), "main", "config.json", &mut Record::default())
        .unwrap();
    server.clear_seen();

    let vars = |k: &str| match k {
        "HF_HUB_CACHE" => Some(cache.display().to_string()),
        "HF_ENDPOINT" => Some(server.endpoint.clone()),
        "HF_HUB_OFFLINE" => Some("1".to_string()),
        _ => None,
    };
    let offline = Hub::from_vars(vars).unwrap();
    assert!(offline.is_offline());
    let mut rec = Record::default();
    assert_eq!(offline.file(&repo(), "main", "config.json", &mut rec).unwrap(), cached);
    let r = ModelRef::parse("org/model:config.json").unwrap();
    assert_eq!(offline.resolve(&r, None, &mut rec).unwrap(), cached);
    assert_eq!(online.locate(&r, None).unwrap(), cached);

    let e = offline
        .file(&repo(), "main", "model.safetensors", &mut rec)
        .unwrap_err();
    let msg = e.to_string();
    assert!(matches!(e, HubError::Offline { .. }), "{msg}");
    for part in [
        "org/model",
        "model.safetensors",
        "trackcraft3r download org/model --include 'model.safetensors'",
    ] {
        assert!(msg.contains(part), "{msg} lacks {part}");
    }
    let snap = offline.download(&repo(), "main", &[], &mut rec).unwrap();
    assert_eq!(snap.names, ["config.json"]);
    assert!(matches!(
        offline.download(&repo(), "main", &["*.safetensors".into()], &mut rec),
        Err(HubError::Offline { .. })
    ));
    let other = RepoId::parse("org/other").unwrap();
    assert!(matches!(
        offline.download(&other, "main", &[], &mut rec),
        Err(HubError::Offline { .. })
    ));
    assert!(server.seen().is_empty(), "offline made requests: {:?}", server.seen());
}

#[test]
fn no_network_falls_back_to_the_cache() {
    let tmp = tempfile::tempdir().unwrap();
    let cache = tmp.path().join("hub");
    let cached = {
        let server = FakeHub::start();
        server.add(REPO, "config.json", ServedFile::small(b"{}"));
        hub(&server, &cache)
            .file(&repo(), "main", "config.json", &mut Record::default())
            .unwrap()
    };
    // nothing listens on this port any more
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let down = Hub::new(Cache::new(&cache))
        .with_endpoint(&format!("http://127.0.0.1:{port}"))
        .unwrap()
        .with_timeouts(Duration::from_secs(2), Duration::from_secs(2));
    let mut rec = Record::default();
    assert_eq!(down.file(&repo(), "main", "config.json", &mut rec).unwrap(), cached);
    assert_eq!(rec.notes.len(), 1, "says it used the cache");
    assert!(down
        .file(&repo(), "main", "absent.json", &mut rec)
        .unwrap_err()
        .is_transient());
}

#[test]
fn environment_configures_the_hub() {
    let tmp = tempfile::tempdir().unwrap();
    let home = tmp.path().join("hf");
    fs::create_dir_all(&home).unwrap();
    fs::write(home.join("token"), "hf_from_file\n").unwrap();
    let h = home.display().to_string();
    let hub = Hub::from_vars(|k| match k {
        "HF_HOME" => Some(h.clone()),
        "HF_ENDPOINT" => Some("http://127.0.0.1:9/".into()),
        "HF_HUB_OFFLINE" => Some("no".into()),
        _ => None,
    })
    .unwrap();
    assert_eq!(hub.cache().root(), home.join("hub"));
    assert_eq!(hub.endpoint(), "http://127.0.0.1:9");
    assert!(hub.has_token());
    assert!(!hub.is_offline());
    let hub = Hub::from_vars(|k| match k {
        "HF_HOME" => Some(h.clone()),
        "HF_TOKEN" => Some("  ".into()),
        "TRANSFORMERS_OFFLINE" => Some("yes".into()),
        _ => None,
    })
    .unwrap();
    assert!(hub.has_token(), "a blank HF_TOKEN falls through to the token file");
    assert!(hub.is_offline());
    assert!(Hub::from_vars(|k| (k == "HF_ENDPOINT").then(|| "ftp://x".to_string())).is_err());
}
