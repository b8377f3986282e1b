//! Regression tests for inputs found by fuzzing (issue 19): headers and configs that
//! panicked or allocated without bound in the plan are typed errors (the .pth reader's
//! findings are in tc3r-weights' `tests/untrusted.rs`).

use std::path::PathBuf;

use tc3r_model::checkpoint::{plan, CheckpointError, Config};
use tc3r_weights::{Index, TensorFile};

fn golden(rel: &str) -> PathBuf {
    PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../../tests/golden")).join(rel)
}

fn tiny() -> (Index, Index, Config) {
    let base = TensorFile::open(golden("tiny/base_dit.safetensors"))
        .unwrap()
        .index()
        .clone();
    let ckpt = TensorFile::open(golden("tiny/trackcraft3r.safetensors"))
        .unwrap()
        .index()
        .clone();
    let cfg = Config::from_file(golden("tiny/config.json")).unwrap();
    (base, ckpt, cfg)
}

fn plan_err(base: &Index, ckpt: &Index, cfg: Option<&Config>) -> String {
    match plan(base, ckpt, cfg) {
        Err(e @ CheckpointError::Plan(_)) => e.to_string(),
        other => panic!("expected a plan error, got {other:?}"),
    }
}

fn set_shape(idx: &mut Index, key: &str, shape: Vec<usize>) {
    idx.tensors.get_mut(key).unwrap_or_else(|| panic!("no {key}")).shape = shape;
}

/// Finding 1: a 0-d or 1-d tensor where a matrix is expected indexed `shape[0]`/`shape[1]`.
#[test]
fn low_rank_tensors_where_matrices_are_expected_are_plan_errors() {
    let (base, ckpt, cfg) = tiny();
    plan(&base, &ckpt, Some(&cfg)).unwrap();
    let lora_a = ckpt.keys().find(|k| k.contains("lora_A")).unwrap().to_string();
    let lora_b = ckpt.keys().find(|k| k.contains("lora_B")).unwrap().to_string();
    let cases: Vec<(bool, String)> = vec![
        (false, "pipe.dit.patch_embedding.weight".into()),
        (false, "pipe.dit.head.head.weight".into()),
        (true, "text_embedding.0.weight".into()),
        (true, "time_embedding.0.weight".into()),
        (true, "blocks.0.ffn.0.weight".into()),
        (true, "head.head.weight".into()),
        (true, "patch_embedding.weight".into()),
        (false, lora_a),
        (false, lora_b),
        (false, "pipe.vae.model.encoder.conv1.weight".into()),
        (false, "pipe.vae.model.conv2.weight".into()),
    ];
    for (in_base, key) in cases {
        for shape in [vec![], vec![3]] {
            let (mut b, mut c) = (base.clone(), ckpt.clone());
            set_shape(if in_base { &mut b } else { &mut c }, &key, shape.clone());
            // with the config, and without it (everything inferred from the shapes)
            let e = plan_err(&b, &c, Some(&cfg));
            assert!(e.contains(&key) || e.contains("config `dit."), "{key} {shape:?}: {e}");
            let _ = plan_err(&b, &c, None);
        }
    }
    // a config LoRA target whose weight is not a matrix
    for target in ["norm3", "self_attn.norm_q"] {
        let mut cfg = cfg.clone();
        cfg.lora.as_mut().unwrap().targets = Some(vec![target.into()]);
        let e = plan_err(&base, &ckpt, Some(&cfg));
        assert!(e.contains("not a matrix") && e.contains(target), "{e}");
    }
}

/// Finding 2: a layer count from a key name or the config drove an allocation loop.
#[test]
fn absurd_layer_and_block_counts_are_refused_before_expanding() {
    let (base, ckpt, cfg) = tiny();
    let mut b = base.clone();
    let info = b.tensors["blocks.0.norm3.weight"].clone();
    b.tensors.insert("blocks.100000000000.norm3.weight".into(), info);
    let e = plan_err(&b, &ckpt, None);
    assert!(e.contains("dit.num_layers") && e.contains("100000000001"), "{e}");
    let mut c = cfg.clone();
    c.dit.num_layers = Some(1_000_000_000_000);
    assert!(plan_err(&base, &ckpt, Some(&c)).contains("dit.num_layers"));
    let mut c = cfg.clone();
    c.vae.num_res_blocks = Some(1_000_000_000_000);
    assert!(plan_err(&base, &ckpt, Some(&c)).contains("vae.num_res_blocks"));
    let mut c = cfg.clone();
    c.vae.dim_mult = Some(vec![1; 100_000]);
    c.vae.temperal_downsample = Some(vec![false; 99_999]);
    assert!(plan_err(&base, &ckpt, Some(&c)).contains("vae.num_res_blocks"));
    // usize::MAX + 1 wraps to 0 when added; saturating sizes never match a file
    let mut c = cfg.clone();
    c.lora.as_mut().unwrap().rank = Some(usize::MAX);
    c.dit.dim = Some(usize::MAX);
    let _ = plan_err(&base, &ckpt, Some(&c));
    let mut c = cfg;
    c.vae.dim = Some(usize::MAX / 2);
    c.vae.dim_mult = Some(vec![1, 4, usize::MAX, 4]);
    let _ = plan_err(&base, &ckpt, Some(&c));
}

/// Finding 3: the patch volume overflowed (a panic in debug builds).
#[test]
fn patch_size_product_overflow_is_a_config_error() {
    let (base, ckpt, mut cfg) = tiny();
    cfg.dit.patch_size = Some([1 << 33, 1 << 33, 4]);
    let e = plan_err(&base, &ckpt, Some(&cfg));
    assert!(e.contains("dit.patch_size") && e.contains("overflows"), "{e}");
    cfg.dit.patch_size = Some([usize::MAX, 1, 1]);
    let _ = plan_err(&base, &ckpt, Some(&cfg));
}
