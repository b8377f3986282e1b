//! The merged-weights cache (`tc3r_model::merge_cache`) on a small random-weight model in the
//! released layout, bf16 like the released files: a cached load tracks bit for bit as an
//! uncached one, resident and streamed, on lavapipe and on the CPU reference; a cache made
//! from other inputs is never used; a truncated or corrupt cache file is rebuilt; an
//! unwritable cache folder only costs the cache.

use crate::common;

use std::path::{Path, PathBuf};

use tc3r_gpu::cpu::CpuBackend;
use tc3r_gpu::gpu::{GpuBackend, GpuOptions};
use tc3r_gpu::Backend;
use tc3r_model::checkpoint::{Config, Weights};
use tc3r_model::{merge_cache_for, CacheOutcome, MergeCache, WeightsMode};
use tc3r_testkit::{build_model, clip, SynthConfig};
use tc3r_weights::{DType, RawTensor};

fn synth() -> SynthConfig {
    SynthConfig {
        dim: 96,
        heads: 2,
        ffn: 256,
        layers: 2,
        text_dim: 32,
        text_len: 16,
        freq_dim: 32,
        vae_dim: 8,
        lora_rank: 8,
        height: 32,
        width: 48,
        dtype: DType::BF16,
    }
}

fn model(seed: u64) -> (Weights, RawTensor<'static>) {
    let m = build_model(&synth(), seed);
    let cfg = Config::from_json_str(&m.config_json, Path::new("cache-test/config.json")).unwrap();
    let w = Weights::from_sources(Box::new(m.base), Box::new(m.ckpt), Some(&cfg)).unwrap();
    (
        w,
        RawTensor::from_f32("null_context", vec![m.text_len, m.text_dim], &m.null_context),
    )
}

fn tmp_dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("tc3r-merge-cache-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// Load with `cache`, track the same small clip, return the tracks, visibility and outcome.
fn run<B: Backend>(
    be: &B,
    w: &Weights,
    null: &RawTensor<'_>,
    mode: WeightsMode,
    cache: Option<MergeCache>,
) -> (Vec<f32>, Vec<f32>, CacheOutcome) {
    let (tracks, vis, _, outcome) = common::load_and_track(be, w, null, mode, cache, &clip(3, 32, 48));
    (tracks, vis, outcome)
}

fn same_bits(a: &[f32], b: &[f32]) -> bool {
    a.len() == b.len() && a.iter().zip(b).all(|(x, y)| x.to_bits() == y.to_bits())
}

fn cached_equals_uncached<B: Backend>(be: &B, name: &str) {
    let (w, null) = model(5);
    let dir = tmp_dir(name);
    let cache = merge_cache_for(&dir, &w, &null, &be.identity()).unwrap();
    for mode in [WeightsMode::Resident, WeightsMode::Streamed] {
        let _ = std::fs::remove_file(&cache.path);
        let (t0, v0, o0) = run(be, &w, &null, mode, None);
        assert_eq!(o0, CacheOutcome::Disabled);
        let (t1, v1, o1) = run(be, &w, &null, mode, Some(cache.clone()));
        assert_eq!(o1, CacheOutcome::Written(cache.path.clone()), "{name} {mode}");
        let (t2, v2, o2) = run(be, &w, &null, mode, Some(cache.clone()));
        assert_eq!(o2, CacheOutcome::Hit(cache.path.clone()), "{name} {mode}");
        assert!(
            same_bits(&t0, &t1) && same_bits(&v0, &v1),
            "{name} {mode}: writing the cache changed the run"
        );
        assert!(
            same_bits(&t0, &t2) && same_bits(&v0, &v2),
            "{name} {mode}: the cached load tracks differently"
        );
    }
    // a cache written with the blocks resident serves a streamed load (and back)
    let (t0, v0, _) = run(be, &w, &null, WeightsMode::Resident, None);
    let (t1, v1, o1) = run(be, &w, &null, WeightsMode::Resident, Some(cache.clone()));
    assert_eq!(o1, CacheOutcome::Hit(cache.path.clone()));
    assert!(same_bits(&t0, &t1) && same_bits(&v0, &v1));
}

#[test]
fn cached_load_tracks_bit_for_bit_gpu() {
    cached_equals_uncached(&GpuBackend::new(GpuOptions::default()).unwrap(), "gpu");
}

#[test]
fn cached_load_tracks_bit_for_bit_cpu_reference() {
    cached_equals_uncached(&CpuBackend::new(), "cpu");
}

/// The two GPU kernel families order their sums differently, so a merge on one may round a
/// weight to the neighbouring value of the other: each family has its own cache, and a cache
/// written on one family is not read by the other.
#[test]
fn each_kernel_family_has_its_own_cache() {
    use tc3r_gpu::gpu::KernelFamily;
    let on = |kernels| {
        GpuBackend::new(GpuOptions {
            kernels,
            ..Default::default()
        })
        .expect("a Vulkan adapter (lavapipe in CI)")
    };
    let (cpu_family, gpu_family) = (on(KernelFamily::Cpu), on(KernelFamily::Gpu));
    assert_eq!(cpu_family.name(), gpu_family.name(), "one adapter");
    assert_ne!(cpu_family.identity(), gpu_family.identity());
    let dir = tmp_dir("families");
    let (w, null) = model(5);
    let a = merge_cache_for(&dir, &w, &null, &cpu_family.identity()).unwrap();
    let b = merge_cache_for(&dir, &w, &null, &gpu_family.identity()).unwrap();
    assert_ne!(a.path, b.path);
    let (_, _, written) = run(&cpu_family, &w, &null, WeightsMode::Resident, Some(a.clone()));
    assert_eq!(written, CacheOutcome::Written(a.path.clone()));
    let (_, _, other) = run(&gpu_family, &w, &null, WeightsMode::Resident, Some(b.clone()));
    assert_eq!(
        other,
        CacheOutcome::Written(b.path.clone()),
        "the other family's cache was used"
    );
}

#[test]
fn cache_of_other_inputs_is_not_used() {
    let be = CpuBackend::new();
    let dir = tmp_dir("other");
    let (w, null) = model(5);
    let (w2, null2) = model(6);
    let a = merge_cache_for(&dir, &w, &null, &be.identity()).unwrap();
    let b = merge_cache_for(&dir, &w2, &null2, &be.identity()).unwrap();
    let c = merge_cache_for(&dir, &w, &null2, &be.identity()).unwrap();
    let d = merge_cache_for(&dir, &w, &null, "another backend").unwrap();
    for other in [&b, &c, &d] {
        assert_ne!(a.key, other.key);
        assert_ne!(a.path, other.path);
    }
    assert_eq!(
        a,
        merge_cache_for(&dir, &w, &null, &be.identity()).unwrap(),
        "the key is stable"
    );
    // other weights' cache file put where this one's belongs: detected, rebuilt, right answer
    let (t0, v0, _) = run(&be, &w, &null, WeightsMode::Resident, None);
    let (_, _, o) = run(&be, &w2, &null2, WeightsMode::Resident, Some(b.clone()));
    assert_eq!(o, CacheOutcome::Written(b.path.clone()));
    std::fs::copy(&b.path, &a.path).unwrap();
    let (t1, v1, o1) = run(&be, &w, &null, WeightsMode::Resident, Some(a.clone()));
    match o1 {
        CacheOutcome::Rebuilt { reason, .. } => assert!(reason.contains("key differs"), "{reason}"),
        other => panic!("a foreign cache was not refused: {other:?}"),
    }
    assert!(same_bits(&t0, &t1) && same_bits(&v0, &v1));
    let (_, _, o2) = run(&be, &w, &null, WeightsMode::Resident, Some(a.clone()));
    assert_eq!(o2, CacheOutcome::Hit(a.path.clone()), "the rebuilt file is valid");
}

#[test]
fn truncated_or_corrupt_cache_is_rebuilt() {
    let be = CpuBackend::new();
    let dir = tmp_dir("corrupt");
    let (w, null) = model(7);
    let cache = merge_cache_for(&dir, &w, &null, &be.identity()).unwrap();
    let (t0, v0, o0) = run(&be, &w, &null, WeightsMode::Resident, Some(cache.clone()));
    assert_eq!(o0, CacheOutcome::Written(cache.path.clone()));
    let good = std::fs::read(&cache.path).unwrap();
    // truncated: half the file
    std::fs::write(&cache.path, &good[..good.len() / 2]).unwrap();
    let (t1, v1, o1) = run(&be, &w, &null, WeightsMode::Resident, Some(cache.clone()));
    assert!(matches!(o1, CacheOutcome::Rebuilt { .. }), "{o1:?}");
    assert!(same_bits(&t0, &t1) && same_bits(&v0, &v1));
    assert_eq!(std::fs::read(&cache.path).unwrap(), good, "rebuilt to the same bytes");
    // one flipped bit in the weights: the checksum finds it
    let mut bad = good.clone();
    let at = bad.len() - 5;
    bad[at] ^= 0x10;
    std::fs::write(&cache.path, &bad).unwrap();
    let (t2, v2, o2) = run(&be, &w, &null, WeightsMode::Resident, Some(cache.clone()));
    match o2 {
        CacheOutcome::Rebuilt { reason, .. } => assert!(reason.contains("corrupt"), "{reason}"),
        other => panic!("a corrupt cache was not refused: {other:?}"),
    }
    assert!(same_bits(&t0, &t2) && same_bits(&v0, &v2));
}

#[test]
fn unwritable_cache_folder_still_loads() {
    let be = CpuBackend::new();
    let dir = tmp_dir("unwritable");
    let file = dir.join("not-a-folder");
    std::fs::write(&file, b"x").unwrap();
    let (w, null) = model(8);
    let cache = merge_cache_for(&file, &w, &null, &be.identity()).unwrap();
    let (t0, v0, _) = run(&be, &w, &null, WeightsMode::Resident, None);
    let (t1, v1, o) = run(&be, &w, &null, WeightsMode::Resident, Some(cache));
    assert!(matches!(o, CacheOutcome::WriteFailed { .. }), "{o:?}");
    assert!(same_bits(&t0, &t1) && same_bits(&v0, &v1));
}
