use std::collections::HashMap;
use std::path::PathBuf;

use tc3r_model::t5::{null_context, null_context_from_pth, write_null_context, T5Error, T5Weights};
use tc3r_weights::{PthFile, TensorFile};

fn golden(rel: &str) -> PathBuf {
    PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../../tests/golden")).join(rel)
}

fn text_len() -> usize {
    let cfg: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(golden("t5/t5_tiny_config.json")).unwrap()).unwrap();
    assert_eq!(cfg["eos_id"].as_u64(), Some(1));
    cfg["text_len"].as_u64().unwrap() as usize
}

fn max_rel(got: &[f32], want: &[f32]) -> f64 {
    let m = want.iter().fold(0f64, |a, b| a.max(b.abs() as f64));
    got.iter()
        .zip(want)
        .fold(0f64, |a, (g, w)| a.max((*g as f64 - *w as f64).abs()))
        / m
}

#[test]
fn t5_tiny_null_context_matches_golden() {
    let f = PthFile::open(golden("t5/t5_tiny_bf16.pth")).unwrap();
    let (got, shape) = null_context(&f, text_len()).unwrap();
    let want_f = TensorFile::open(golden("t5/t5_tiny_null_context.safetensors")).unwrap();
    let want = want_f.tensor("null_context").unwrap();
    assert_eq!(want.shape, shape.to_vec());
    let want = want.to_f32_vec().unwrap();
    let err = max_rel(&got, &want);
    println!("null_context max rel err {err:.2e}");
    assert!(err <= 1e-5, "max rel err {err}");
    assert!(got[shape[1]..].iter().all(|v| *v == 0.0));

    // written file round-trips
    let p = std::env::temp_dir().join(format!("tc3r-t5-{}.safetensors", std::process::id()));
    write_null_context(&p, &got, shape).unwrap();
    let back = TensorFile::open(&p)
        .unwrap()
        .tensor("null_context")
        .unwrap()
        .to_f32_vec()
        .unwrap();
    assert_eq!(back, got);
    let (again, _) = null_context_from_pth(&golden("t5/t5_tiny_bf16.pth"), text_len()).unwrap();
    assert_eq!(again, got);
}

#[test]
fn f32_map_gives_same_result_and_missing_is_named() {
    let f = PthFile::open(golden("t5/t5_tiny_bf16.pth")).unwrap();
    let mut m: HashMap<String, (Vec<usize>, Vec<f32>)> = HashMap::new();
    for k in f.t5_keys() {
        let t = f.tensor(&k).unwrap();
        m.insert(k, (t.shape.clone(), t.to_f32_vec().unwrap()));
    }
    let (a, _) = null_context(&f, 4).unwrap();
    let (b, _) = null_context(&m, 4).unwrap();
    assert_eq!(a, b);
    m.remove("blocks.1.ffn.gate.0.weight");
    let e = null_context(&m, 4).unwrap_err();
    assert!(matches!(e, T5Error::Missing { .. }));
    assert!(e.to_string().contains("blocks.1.ffn.gate.0.weight"), "{e}");
}
