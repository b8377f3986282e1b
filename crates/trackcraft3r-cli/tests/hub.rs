//! `models` and `download` on a Hugging Face cache laid out as huggingface_hub writes it
//! (no network: the download runs `--offline`; tc3r-hub's own tests cover the transfers).

use std::fs;
use std::path::Path;
use std::process::{Command, Output};

const COMMIT: &str = "c0ffee0000000000000000000000000000c0ffee";

fn run(cache: &Path, args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_trackcraft3r"))
        .args(args)
        .env("HF_HUB_CACHE", cache)
        .env_remove("HF_HUB_OFFLINE")
        .env_remove("HF_TOKEN")
        .env("HF_ENDPOINT", "http://127.0.0.1:9")
        .output()
        .unwrap()
}

/// `models--org--m` with a safetensors file and a config, as huggingface_hub leaves it.
fn cached_repo(cache: &Path) {
    let repo = cache.join("models--org--m");
    let blobs = repo.join("blobs");
    let snap = repo.join("snapshots").join(COMMIT);
    fs::create_dir_all(&blobs).unwrap();
    fs::create_dir_all(snap.join("sub")).unwrap();
    fs::create_dir_all(repo.join("refs")).unwrap();
    fs::write(repo.join("refs/main"), COMMIT).unwrap();
    let st = blobs.join("a948904f2f0f479b8f8197694b30184b0d2ed1c1cd2a1ec0fb85d299a192a447");
    tc3r_weights::write_safetensors_f32(&st, &[("w", &[2, 2], &[1.0; 4])]).unwrap();
    fs::write(blobs.join("3f68cd45302c7b4b532d933e71d9e6e54b1c7d5e"), b"{}").unwrap();
    #[cfg(unix)]
    {
        use std::os::unix::fs::symlink;
        symlink(
            "../../blobs/a948904f2f0f479b8f8197694b30184b0d2ed1c1cd2a1ec0fb85d299a192a447",
            snap.join("model.safetensors"),
        )
        .unwrap();
        symlink(
            "../../../blobs/3f68cd45302c7b4b532d933e71d9e6e54b1c7d5e",
            snap.join("sub/config.json"),
        )
        .unwrap();
    }
    #[cfg(not(unix))]
    {
        fs::copy(&st, snap.join("model.safetensors")).unwrap();
        fs::write(snap.join("sub/config.json"), b"{}").unwrap();
    }
}

#[test]
fn models_lists_the_cache() {
    let tmp = tempfile::tempdir().unwrap();
    let cache = tmp.path().join("hub");
    let out = run(&cache, &["models"]);
    assert!(out.status.success());
    assert!(String::from_utf8_lossy(&out.stdout).contains("no models in the cache"));

    cached_repo(&cache);
    let out = run(&cache, &["models"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let text = String::from_utf8_lossy(&out.stdout).to_string();
    let rows: Vec<Vec<&str>> = text.lines().skip(2).map(|l| l.split_whitespace().collect()).collect();
    assert_eq!(rows.len(), 2, "{text}");
    assert_eq!(rows[0][..3], ["org/m", "main", "model.safetensors"], "{text}");
    assert_eq!(rows[0].last(), Some(&"F32"), "{text}");
    assert_eq!(rows[1][..3], ["org/m", "main", "sub/config.json"], "{text}");
}

#[test]
fn download_offline_finds_or_names_what_is_missing() {
    let tmp = tempfile::tempdir().unwrap();
    let cache = tmp.path().join("hub");
    cached_repo(&cache);
    let out = run(
        &cache,
        &["download", "org/m", "--offline", "--include", "*.safetensors"],
    );
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let path = String::from_utf8_lossy(&out.stdout).trim().to_string();
    assert!(path.ends_with("model.safetensors"), "{path}");
    assert!(Path::new(&path).is_file());

    let out = run(&cache, &["download", "org/m:weights.pth", "--offline"]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("org/m") && err.contains("trackcraft3r download org/m"),
        "{err}"
    );

    let out = run(&cache, &["download", "org/m@v1", "--revision", "v2", "--offline"]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("revision given twice"));
    let out = run(&cache, &["download", "not a repo"]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("bad Hub repository id"));
}
