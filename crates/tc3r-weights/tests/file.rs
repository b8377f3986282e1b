//! Safetensors files and manifests: truncated or malformed inputs fail naming the file.

use std::path::PathBuf;

use tc3r_weights::{DType, Index, TensorFile, WeightsError};

fn golden(rel: &str) -> PathBuf {
    PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../../tests/golden")).join(rel)
}

fn tmpdir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("tc3r-weights-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

#[test]
fn truncated_file_fails_naming_it() {
    let d = tmpdir("trunc");
    let bytes = std::fs::read(golden("tiny/trackcraft3r.safetensors")).unwrap();
    let p = d.join("truncated.safetensors");
    std::fs::write(&p, &bytes[..bytes.len() - 1000]).unwrap();
    let e = TensorFile::open(&p).unwrap_err();
    assert!(matches!(e, WeightsError::InvalidSafetensors { .. }));
    let msg = e.to_string();
    assert!(
        msg.contains("truncated.safetensors") && msg.contains("truncated"),
        "{msg}"
    );
    // header cut short, and garbage
    std::fs::write(&p, &bytes[..100]).unwrap();
    assert!(TensorFile::open(&p)
        .unwrap_err()
        .to_string()
        .contains("truncated.safetensors"));
    std::fs::write(&p, b"not a safetensors file").unwrap();
    assert!(TensorFile::open(&p).is_err());
    std::fs::write(&p, b"").unwrap();
    assert!(TensorFile::open(&p).is_err());
}

#[test]
fn manifest_index_errors() {
    let e = Index::from_manifest_str(
        "{\"a\": {\"x\": [1, 2]}}",
        std::path::Path::new("m.json"),
        "b",
        DType::F32,
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("m.json") && e.contains("`b`"), "{e}");
    let i = Index::from_manifest_str(
        "{\"a\": {\"x\": {\"dtype\": \"F16\", \"shape\": [3]}}}",
        std::path::Path::new("m.json"),
        "a",
        DType::F32,
    )
    .unwrap();
    assert_eq!(i.get("x").unwrap().dtype, DType::F16);
}
