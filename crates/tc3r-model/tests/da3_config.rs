//! DA3's preset table, config.json and the tensor check, against the manifests of every
//! released preset (tests/golden/da3/manifests: names and shapes as `save_pretrained` writes
//! them; no weights needed) and the golden models' files; and the typed errors of bad
//! configs, bad files and bad input.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use tc3r_model::checkpoint::PlanIssue;
use tc3r_model::da3::config::{family_of, preset, Da3Arch, Family, PRESETS};
use tc3r_model::da3::tensors::{check_index, expected, num_params};
use tc3r_model::da3::{Da3Config, Da3Error, Da3Input};
use tc3r_weights::{DType, Index, TensorFile};

fn golden(rel: &str) -> PathBuf {
    PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../../tests/golden/da3")).join(rel)
}

fn manifest(name: &str) -> serde_json::Value {
    let text = std::fs::read_to_string(golden(&format!("manifests/{name}.json"))).unwrap();
    serde_json::from_str(&text).unwrap()
}

fn manifest_index(name: &str) -> Index {
    let path = golden(&format!("manifests/{name}.json"));
    Index::from_manifest_file(&path, "tensors", DType::F32).unwrap()
}

#[test]
fn every_preset_matches_its_manifest() {
    for name in PRESETS {
        let m = manifest(name);
        // the preset table is the manifest's architecture, number for number
        let arch: Da3Arch = serde_json::from_value(m["arch"].clone()).unwrap();
        assert_eq!(
            preset(name).as_ref(),
            Some(&arch),
            "{name}: preset table differs from the manifest"
        );
        // config.json as save_pretrained writes it resolves to that preset
        let cfg = Da3Config::from_json(&m["config_json"].to_string(), Path::new("config.json")).unwrap();
        assert_eq!(cfg.model_name, name);
        assert_eq!(cfg.arch, arch);
        // every tensor, name and shape, and nothing else
        let want = expected(&arch);
        let idx = manifest_index(name);
        let have: BTreeMap<String, Vec<usize>> =
            idx.tensors.iter().map(|(k, v)| (k.clone(), v.shape.clone())).collect();
        for (k, s) in &want {
            assert_eq!(have.get(k), Some(s), "{name}: `{k}`");
        }
        for k in have.keys() {
            assert!(want.contains_key(k), "{name}: `{k}` in the file but not expected");
        }
        check_index(&arch, &idx, name).unwrap();
        assert_eq!(num_params(&arch), m["num_params"].as_u64().unwrap(), "{name}");
        // the shared LayerNorm's other names are not in the file
        for k in m["shared_not_saved"].as_object().unwrap().keys() {
            assert!(!want.contains_key(k), "{name}: `{k}` is shared, not saved");
        }
        println!("{name}: {} tensors, {} parameters", want.len(), num_params(&arch));
    }
}

#[test]
fn golden_models_pass_the_tensor_check() {
    for (case, files) in [
        ("anyview", &["model.safetensors", "model_bf16.safetensors"][..]),
        ("mono", &["model.safetensors"][..]),
        ("nested", &["model.safetensors"][..]),
    ] {
        let cfg = Da3Config::from_file(golden(&format!("{case}/config.json"))).unwrap();
        let fam = match case {
            "anyview" => Family::AnyView,
            "mono" => Family::Mono,
            _ => Family::Nested,
        };
        assert_eq!(cfg.family(), fam);
        for f in files {
            let file = TensorFile::open(golden(&format!("{case}/{f}"))).unwrap();
            check_index(&cfg.arch, file.index(), f).unwrap_or_else(|e| panic!("{case}/{f}: {e}"));
        }
    }
}

fn issues(e: Da3Error) -> Vec<PlanIssue> {
    match e {
        Da3Error::Tensors { issues } => issues,
        other => panic!("expected a tensor error, got {other}"),
    }
}

#[test]
fn a_bad_file_names_every_wrong_tensor() {
    let arch = preset("da3-small").unwrap();
    let mut idx = manifest_index("da3-small");
    let gone = "model.backbone.pretrained.blocks.4.attn.q_norm.weight";
    idx.tensors.remove(gone);
    let bent = "model.head.projects.2.weight";
    idx.tensors.get_mut(bent).unwrap().shape = vec![192, 768, 3, 3];
    idx.insert("model.backbone.pretrained.register_tokens", DType::F32, vec![1, 4, 384]);
    idx.tensors.get_mut("model.cam_dec.fc_t.bias").unwrap().dtype = DType::I64;
    let e = check_index(&arch, &idx, "small.safetensors").unwrap_err();
    let text = e.to_string();
    assert!(
        text.contains(gone) && text.contains(bent) && text.contains("small.safetensors"),
        "{text}"
    );
    let found = issues(e);
    assert_eq!(found.len(), 4, "{found:?}");
    assert!(found.contains(&PlanIssue::Missing {
        file: "small.safetensors".into(),
        key: gone.into(),
        expected: vec![64],
    }));
    assert!(found.contains(&PlanIssue::Shape {
        file: "small.safetensors".into(),
        key: bent.into(),
        expected: vec![192, 768, 1, 1],
        found: vec![192, 768, 3, 3],
    }));
    assert!(found
        .iter()
        .any(|i| matches!(i, PlanIssue::Unexpected { key, .. } if key.ends_with("register_tokens"))));
    assert!(found
        .iter()
        .any(|i| matches!(i, PlanIssue::Dtype { key, dtype: DType::I64, .. } if key == "model.cam_dec.fc_t.bias")));
}

#[test]
fn another_presets_file_is_refused() {
    // da3-base weights under a da3-small config: every width differs
    let e = check_index(
        &preset("da3-small").unwrap(),
        &manifest_index("da3-base"),
        "base.safetensors",
    )
    .unwrap_err();
    assert!(issues(e).iter().all(|i| matches!(i, PlanIssue::Shape { .. })));
    // the metric model's file is not the nested one
    let e = check_index(
        &preset("da3nested-giant-large").unwrap(),
        &manifest_index("da3metric-large"),
        "metric.safetensors",
    )
    .unwrap_err();
    let found = issues(e);
    assert!(found.iter().any(|i| matches!(i, PlanIssue::Missing { .. })));
    assert!(found.iter().any(|i| matches!(i, PlanIssue::Unexpected { .. })));
}

#[test]
fn bad_configs_get_typed_errors() {
    let p = Path::new("cfg/config.json");
    match Da3Config::from_json(r#"{"model_name": "da3-medium"}"#, p) {
        Err(Da3Error::UnknownModel { file, name }) => {
            assert_eq!((file.as_path(), name.as_str()), (p, "da3-medium"));
        }
        other => panic!("{other:?}"),
    }
    let e = Da3Config::from_json(r#"{"model_name": "da3-medium"}"#, p)
        .unwrap_err()
        .to_string();
    assert!(e.contains("cfg/config.json") && e.contains("da3-small"), "{e}");
    assert!(matches!(Da3Config::from_json("{}", p), Err(Da3Error::Config { key, .. }) if key == "model_name"));
    assert!(matches!(
        Da3Config::from_json("{not json", p),
        Err(Da3Error::ConfigRead { .. })
    ));
    assert!(matches!(
        Da3Config::from_file("/nonexistent/config.json"),
        Err(Da3Error::ConfigRead { .. })
    ));
    // an explicit arch of another family than the preset's
    let mono = manifest("da3mono-large")["arch"].clone();
    let text = serde_json::json!({"model_name": "da3-small", "arch": mono}).to_string();
    assert!(matches!(Da3Config::from_json(&text, p), Err(Da3Error::Config { .. })));
    // numbers the runtime does not run
    let mut small = manifest("da3-small")["arch"].clone();
    small["backbone"]["num_register_tokens"] = 4.into();
    let text = serde_json::json!({"model_name": "da3-small", "arch": small}).to_string();
    match Da3Config::from_json(&text, p) {
        Err(Da3Error::Config { key, .. }) => assert_eq!(key, "arch.backbone.num_register_tokens"),
        other => panic!("{other:?}"),
    }
    let mut small = manifest("da3-small")["arch"].clone();
    small["head"]["dim_in"] = 384.into();
    let text = serde_json::json!({"model_name": "da3-small", "arch": small}).to_string();
    assert!(matches!(Da3Config::from_json(&text, p), Err(Da3Error::Config { key, .. }) if key == "arch.head.dim_in"));
    // sizes beyond any model are refused before any shape arithmetic
    let mut small = manifest("da3-small")["arch"].clone();
    small["backbone"]["embed_dim"] = (1u64 << 40).into();
    let text = serde_json::json!({"model_name": "da3-small", "arch": small}).to_string();
    assert!(
        matches!(Da3Config::from_json(&text, p), Err(Da3Error::Config { key, .. }) if key == "arch.backbone.embed_dim")
    );
    // extra keys in config.json are ignored, as the package ignores them
    let cfg = Da3Config::from_json(r#"{"model_name": "da3-large", "license": "cc-by-nc"}"#, p).unwrap();
    assert_eq!(cfg.family(), Family::AnyView);
    assert_eq!(family_of("da3metric-large"), Some(Family::Mono));
}

#[test]
fn bad_input_gets_typed_errors() {
    assert!(matches!(Da3Input::new(14, 14, vec![]), Err(Da3Error::NoViews)));
    assert!(matches!(Da3Input::from_views(&[]), Err(Da3Error::NoViews)));
    assert!(matches!(
        Da3Input::new(0, 14, vec![0.0; 3]),
        Err(Da3Error::EmptyView { height: 0, .. })
    ));
    let v = vec![0f32; 3 * 14 * 28];
    match Da3Input::from_views(&[(14, 28, &v), (0, 28, &[])]) {
        Err(Da3Error::EmptyView { view, height, width }) => assert_eq!((view, height, width), (1, 0, 28)),
        other => panic!("{other:?}"),
    }
    assert!(matches!(Da3Input::new(14, 28, vec![0.0; 100]), Err(Da3Error::Input(_))));
    let two = Da3Input::from_views(&[(14, 28, &v), (14, 28, &v)]).unwrap();
    assert_eq!((two.views(), two.height(), two.width()), (2, 14, 28));
    let w = vec![0f32; 3 * 28 * 28];
    assert!(matches!(
        Da3Input::from_views(&[(14, 28, &v), (28, 28, &w)]),
        Err(Da3Error::Input(_))
    ));
}
