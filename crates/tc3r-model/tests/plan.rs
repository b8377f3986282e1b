use std::path::PathBuf;

use tc3r_model::checkpoint::{plan, CheckpointError, Config, DitLayout, FileRole, VaeRole, VaeTensorKind, Weights};
use tc3r_weights::{DType, Index, RawTensor, TensorFile};

fn golden(rel: &str) -> PathBuf {
    PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../../tests/golden")).join(rel)
}

fn tmpdir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("tc3r-model-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn load_case(case: &str) -> Weights {
    let cfg = Config::from_file(golden(&format!("{case}/config.json"))).unwrap();
    Weights::open(
        golden(&format!("{case}/base_dit.safetensors")),
        golden(&format!("{case}/trackcraft3r.safetensors")),
        Some(&cfg),
    )
    .unwrap_or_else(|e| panic!("{case}: {e}"))
}

fn check_tiny(case: &str) {
    let w = load_case(case);
    let c = w.config();
    assert_eq!(c.dit.dim, 48);
    assert_eq!(c.dit.num_heads, 2);
    assert_eq!(c.dit.head_dim, 24);
    assert_eq!(c.dit.ffn_dim, 96);
    assert_eq!(c.dit.num_layers, 2);
    assert_eq!(c.dit.text_dim, 32);
    assert_eq!(c.dit.freq_dim, 16);
    assert_eq!(c.dit.in_dim, 32);
    assert_eq!(c.dit.out_dim, 32);
    assert_eq!(c.dit.base_in_dim, 16);
    assert_eq!(c.vae.dim, 8);
    let lora = c.lora.as_ref().unwrap();
    assert_eq!((lora.rank, lora.scale), (4, 1.0));
    assert_eq!(c.timestep, 4.96875);
    let p = w.plan();
    assert_eq!(p.dit_layout, DitLayout::Wan);
    assert_eq!(p.dit.len(), 15 + 27 * 2);
    assert_eq!(p.lora_count(), 20);
    assert_eq!(p.dit["patch_embedding.weight"].source.file, FileRole::Checkpoint);
    assert_eq!(
        p.dit["patch_embedding.weight"].source.key,
        "pipe.dit.patch_embedding.weight"
    );
    assert_eq!(p.dit["head.modulation"].source.file, FileRole::Checkpoint);
    assert_eq!(p.dit["blocks.1.ffn.2.weight"].source.file, FileRole::Base);
    // 5 base tensors replaced, 4 time_conv tensors x 3 VAEs ignored
    assert_eq!(p.ignored.len(), 5 + 3 * 8);
    for v in &p.vaes {
        assert_eq!(v.tensors.len(), 194, "{:?}", v.role);
    }
    // every planned tensor is readable, with bytes matching its shape
    let dit = w.dit();
    for (k, t) in &p.dit {
        let r = dit.get(k, &t.source.shape).unwrap();
        assert_eq!(r.to_f32_vec().unwrap().len(), r.numel());
        if t.lora.is_some() {
            let l = dit.lora(k).unwrap().unwrap();
            assert_eq!(l.a.shape[0], 4);
            let merged = dit.get_merged_f32(k, &t.source.shape).unwrap();
            assert_eq!(merged.len(), r.numel());
        }
    }
    for role in VaeRole::ALL {
        let vb = w.vae(role);
        for (k, t) in &w.plan().vae(role).tensors {
            let r = vb.get(k, &t.source.shape).unwrap();
            if t.kind == VaeTensorKind::CausalConv3d && r.shape.len() == 5 {
                let s = r.causal_last_slice().unwrap();
                assert_eq!(s.numel() * r.shape[2], r.numel());
            }
        }
    }
    let k = w
        .vae(VaeRole::Rgb)
        .pp("encoder")
        .get_conv2d("conv1.weight", &[8, 3, 3, 3])
        .unwrap();
    let full = w
        .vae(VaeRole::Rgb)
        .get("encoder.conv1.weight", &[8, 3, 3, 3, 3])
        .unwrap();
    let fv = full.to_f32_vec().unwrap();
    let kv = k.to_f32_vec().unwrap();
    // [o, c, 2, y, x] of the full kernel == [o, c, y, x] of the slice
    for o in 0..8 {
        for c in 0..3 {
            for yx in 0..9 {
                assert_eq!(kv[(o * 3 + c) * 9 + yx], fv[((o * 3 + c) * 3 + 2) * 9 + yx]);
            }
        }
    }
    let bytes = p.weight_bytes(DType::F32);
    assert!(bytes.total > 0 && bytes.total == bytes.dit + bytes.vae);
}

#[test]
fn tiny_plans_and_loads() {
    check_tiny("tiny");
}

#[test]
fn tiny_long_plans_and_loads() {
    check_tiny("tiny_long");
}

#[test]
fn lora_merge_matches_manual() {
    let w = load_case("tiny");
    let blk = w.dit().pp("blocks").pp(1);
    let base = blk.get("cross_attn.o.weight", &[48, 48]).unwrap().to_f32_vec().unwrap();
    let l = blk.lora("cross_attn.o").unwrap().unwrap();
    let a = l.a.to_f32_vec().unwrap();
    let b = l.b.to_f32_vec().unwrap();
    let merged = blk.get_merged_f32("cross_attn.o.weight", &[48, 48]).unwrap();
    for i in 0..48 {
        for j in 0..48 {
            let mut acc = 0f64;
            for r in 0..4 {
                acc += b[i * 4 + r] as f64 * a[r * 48 + j] as f64;
            }
            let want = (base[i * 48 + j] as f64 + acc) as f32;
            assert!((merged[i * 48 + j] - want).abs() <= 1e-6 * want.abs().max(1.0));
        }
    }
}

#[test]
fn tiny_without_config_needs_heads_only() {
    let base = TensorFile::open(golden("tiny/base_dit.safetensors")).unwrap();
    let ckpt = TensorFile::open(golden("tiny/trackcraft3r.safetensors")).unwrap();
    let err = plan(base.index(), ckpt.index(), None).unwrap_err();
    let msg = err.to_string();
    assert!(msg.contains("dit.num_heads"), "{msg}");
    match err {
        CheckpointError::Plan(issues) => assert_eq!(issues.len(), 1, "{msg}"),
        other => panic!("{other}"),
    }
    // with only the head count given, everything else is inferred
    let mut cfg = Config::default();
    cfg.dit.num_heads = Some(2);
    let p = plan(base.index(), ckpt.index(), Some(&cfg)).unwrap();
    assert_eq!(p.config.dit.ffn_dim, 96);
    assert_eq!(p.config.dit.num_layers, 2);
    assert_eq!(p.config.dit.in_dim, 32);
    assert_eq!(p.config.vae.dim, 8);
    assert_eq!(p.config.lora.as_ref().unwrap().rank, 4);
    assert_eq!(p.config.timestep, 4.96875);
}

#[test]
fn diffusers_layout_maps_to_same_tensors() {
    let cfg = Config::from_file(golden("tiny/config.json")).unwrap();
    let wan = load_case("tiny");
    let dif = Weights::open(
        golden("tiny/base_dit_diffusers.safetensors"),
        golden("tiny/trackcraft3r.safetensors"),
        Some(&cfg),
    )
    .unwrap();
    assert_eq!(dif.plan().dit_layout, DitLayout::Diffusers);
    assert_eq!(wan.plan().dit.len(), dif.plan().dit.len());
    assert_eq!(
        dif.plan().dit["blocks.0.norm3.weight"].source.key,
        "blocks.0.norm2.weight"
    );
    assert_eq!(dif.plan().dit["head.modulation"].source.file, FileRole::Checkpoint);
    assert_eq!(
        dif.plan().dit["time_projection.1.weight"].source.key,
        "condition_embedder.time_proj.weight"
    );
    for (k, t) in &wan.plan().dit {
        let a: RawTensor = wan.dit().get(k, &t.source.shape).unwrap();
        let b: RawTensor = dif.dit().get(k, &t.source.shape).unwrap();
        assert_eq!(a.dtype, b.dtype, "{k}");
        assert_eq!(a.bytes, b.bytes, "{k}");
        assert_eq!(
            t.lora.as_ref().map(|l| &l.a.key),
            dif.plan().dit[k].lora.as_ref().map(|l| &l.a.key)
        );
    }
}

fn mib(b: u64) -> f64 {
    b as f64 / (1024.0 * 1024.0)
}

#[test]
fn real_manifest_plans_completely() {
    let m = golden("real_checkpoint_manifest.json");
    let base = Index::from_manifest_file(&m, "diffusion_pytorch_model.safetensors", DType::BF16).unwrap();
    let ckpt = Index::from_manifest_file(&m, "trackcraft3r/model.safetensors", DType::BF16).unwrap();
    assert_eq!(base.len(), 825);
    assert_eq!(ckpt.len(), 1187);
    let p = plan(&base, &ckpt, None).unwrap_or_else(|e| panic!("{e}"));
    let c = &p.config;
    assert_eq!(c.dit.dim, 1536);
    assert_eq!(c.dit.num_heads, 12);
    assert_eq!(c.dit.head_dim, 128);
    assert_eq!(c.dit.num_layers, 30);
    assert_eq!(c.dit.ffn_dim, 8960);
    assert_eq!(c.dit.text_dim, 4096);
    assert_eq!(c.dit.freq_dim, 256);
    assert_eq!(c.dit.in_dim, 32);
    assert_eq!(c.dit.out_dim, 32);
    assert_eq!(c.vae.dim, 96);
    assert_eq!(c.vae.z_dim, 16);
    let l = c.lora.as_ref().unwrap();
    assert_eq!((l.rank, l.scale), (1024, 1.0));
    assert_eq!(p.lora_count(), 300);
    assert_eq!(p.dit.len(), 825);
    for v in &p.vaes {
        assert_eq!(v.tensors.len(), 194);
    }
    // with the config spelled out the same plan comes out
    let mut cfg = Config::default();
    cfg.dit.dim = Some(1536);
    cfg.dit.num_heads = Some(12);
    cfg.dit.in_dim = Some(16);
    cfg.dit.out_dim = Some(16);
    let p2 = plan(&base, &ckpt, Some(&cfg)).unwrap();
    assert_eq!(p2.dit, p.dit);
    let bf16 = p.weight_bytes(DType::BF16);
    let f32b = p.weight_bytes(DType::F32);
    println!(
        "real model GPU weight memory: bf16 {:.1} MiB (DiT {:.1}, VAEs {:.1}); f32 {:.1} MiB (DiT {:.1}, VAEs {:.1}); LoRA A/B read once {:.1} MiB",
        mib(bf16.total), mib(bf16.dit), mib(bf16.vae),
        mib(f32b.total), mib(f32b.dit), mib(f32b.vae),
        mib(p.lora_source_bytes())
    );
    assert_eq!(f32b.total, 2 * bf16.total);
    // ~1.42 G DiT parameters
    assert!(bf16.dit > 2_700_000_000 && bf16.dit < 3_000_000_000, "{}", bf16.dit);
}

// ---------------------------------------------------------------- failure cases

/// Copy the tiny checkpoint with some tensors dropped / replaced.
fn write_variant(dir: &std::path::Path, drop: &[&str], replace: Vec<RawTensor<'static>>) -> PathBuf {
    let src = TensorFile::open(golden("tiny/trackcraft3r.safetensors")).unwrap();
    let mut out: Vec<RawTensor> = Vec::new();
    for name in src.names() {
        if drop.contains(&name) || replace.iter().any(|r| r.key == name) {
            continue;
        }
        out.push(src.tensor(name).unwrap());
    }
    out.extend(replace);
    let p = dir.join("ckpt.safetensors");
    tc3r_weights::write_safetensors(&p, &out).unwrap();
    p
}

fn open_err(ckpt: &std::path::Path) -> String {
    let cfg = Config::from_file(golden("tiny/config.json")).unwrap();
    let e = Weights::open(golden("tiny/base_dit.safetensors"), ckpt, Some(&cfg)).unwrap_err();
    e.to_string()
}

#[test]
fn missing_tensors_are_all_reported() {
    let d = tmpdir("missing");
    let p = write_variant(
        &d,
        &[
            "pipe.dit.blocks.1.self_attn.q.lora_B.default.weight",
            "pipe.vae_vis.model.decoder.head.2.weight",
            "pipe.dit.head.modulation",
        ],
        vec![],
    );
    let msg = open_err(&p);
    println!("{msg}");
    assert!(msg.contains("3 problem(s)"), "{msg}");
    assert!(
        msg.contains("missing tensor `pipe.dit.blocks.1.self_attn.q.lora_B.default.weight` (expected shape [48, 4])"),
        "{msg}"
    );
    assert!(
        msg.contains("missing tensor `pipe.vae_vis.model.decoder.head.2.weight` (expected shape [3, 8, 3, 3, 3])"),
        "{msg}"
    );
    assert!(
        msg.contains("missing tensor `pipe.dit.head.modulation` (expected shape [1, 2, 48])"),
        "{msg}"
    );
    assert!(msg.contains("ckpt.safetensors"), "{msg}");
}

#[test]
fn wrong_shapes_and_extras_are_reported() {
    let d = tmpdir("shape");
    let p = write_variant(
        &d,
        &[],
        vec![
            RawTensor::from_f32(
                "pipe.dit.blocks.0.ffn.0.lora_A.default.weight",
                vec![4, 47],
                &[0.0; 4 * 47],
            ),
            RawTensor::from_f32("pipe.vae.model.encoder.conv1.weight", vec![8, 3, 3, 3], &[0.0; 8 * 27]),
            RawTensor::from_f32("pipe.dit.blocks.0.extra.weight", vec![2], &[0.0; 2]),
        ],
    );
    let msg = open_err(&p);
    println!("{msg}");
    assert!(
        msg.contains("tensor `pipe.dit.blocks.0.ffn.0.lora_A.default.weight`"),
        "{msg}"
    );
    assert!(msg.contains("expected shape [4, 48], found [4, 47]"), "{msg}");
    assert!(
        msg.contains("expected shape [8, 3, 3, 3, 3], found [8, 3, 3, 3]"),
        "{msg}"
    );
    assert!(
        msg.contains("unexpected tensor `pipe.dit.blocks.0.extra.weight`"),
        "{msg}"
    );
    assert!(msg.contains("3 problem(s)"), "{msg}");
}

#[test]
fn loader_errors_name_key_and_shapes() {
    let w = load_case("tiny");
    let e = w.dit().pp("blocks.0").get("self_attn.q.weight", &[48, 49]).unwrap_err();
    let msg = e.to_string();
    assert!(
        msg.contains("blocks.0.self_attn.q.weight") && msg.contains("[48, 49]") && msg.contains("[48, 48]"),
        "{msg}"
    );
    let e = w.dit().get("nope.weight", &[1]).unwrap_err().to_string();
    assert!(e.contains("nope.weight"), "{e}");
    assert!(w.dit().lora("time_embedding.0").unwrap().is_none());
}

#[test]
fn checkpoint_dit_keys_without_prefix_are_accepted() {
    let cfg = Config::from_file(golden("tiny/config.json")).unwrap();
    let base = TensorFile::open(golden("tiny/base_dit.safetensors")).unwrap();
    let ckpt = TensorFile::open(golden("tiny/trackcraft3r.safetensors")).unwrap();
    let mut idx = Index::new("renamed");
    for (k, t) in &ckpt.index().tensors {
        idx.insert(k.strip_prefix("pipe.dit.").unwrap_or(k), t.dtype, t.shape.clone());
    }
    let p = plan(base.index(), &idx, Some(&cfg)).unwrap();
    assert_eq!(p.ckpt_dit_prefix, "");
    assert_eq!(p.lora_count(), 20);
    assert_eq!(
        p.dit["blocks.0.ffn.0.weight"].lora.as_ref().unwrap().a.key,
        "blocks.0.ffn.0.lora_A.default.weight"
    );
    let full = plan(base.index(), ckpt.index(), Some(&cfg)).unwrap();
    assert_eq!(p.config, full.config);
    // an unknown `pipe.*` component is reported, not skipped
    idx.insert("pipe.text_encoder.w", DType::F32, vec![1]);
    let e = plan(base.index(), &idx, Some(&cfg)).unwrap_err().to_string();
    assert!(e.contains("unexpected tensor `pipe.text_encoder.w`"), "{e}");
}
