//! The released model's dimensions and dtype on every commit: dim 1536, 12 heads of 128, ffn
//! 8960, text dim 4096 (512 context rows), LoRA rank 1024 on every released target, VAE dim 96,
//! every tensor of both files bf16 as released (the LoRA pairs and the null context too), with 2
//! of the 30 DiT layers and random weights of sane scale generated here (seeded), not committed.
//! This runs the real binding sizes, the rank-1024 bf16 merges on the device and the bf16
//! weight paths of every network, on lavapipe and on the CPU reference, and the merged-weights
//! cache of a released-size model.

use crate::common;

use common::load_and_track;

use std::borrow::Cow;
use std::path::Path;

use tc3r_gpu::cpu::CpuBackend;
use tc3r_gpu::gpu::{GpuBackend, GpuOptions, KernelFamily};
use tc3r_gpu::{Backend, DType};
use tc3r_model::checkpoint::{Config, Weights};
use tc3r_model::model::{resident_weight_bytes, weight_bytes};
use tc3r_model::{merge_cache_for, CacheOutcome, WeightsMode};
use tc3r_testkit::{build_model, clip, SynthConfig};
use tc3r_weights::RawTensor;

const FRAMES: usize = 2;
const H: usize = 32;
const W: usize = 48;

fn released_2_layers() -> (Weights, RawTensor<'static>) {
    let c = SynthConfig::released(2, H, W);
    let m = build_model(&c, 2026);
    let cfg = Config::from_json_str(&m.config_json, Path::new("released-size/config.json")).unwrap();
    let w = Weights::from_sources(Box::new(m.base), Box::new(m.ckpt), Some(&cfg)).unwrap();
    let bytes = tc3r_dtype::from_f32(DType::BF16, &m.null_context).unwrap();
    let null = RawTensor {
        key: "null_context".into(),
        dtype: DType::BF16,
        shape: vec![m.text_len, m.text_dim],
        bytes: Cow::Owned(bytes),
    };
    (w, null)
}

fn max_abs(a: &[f32], b: &[f32]) -> f32 {
    a.iter().zip(b).fold(0f32, |m, (x, y)| m.max((x - y).abs()))
}

fn max_rel(a: &[f32], b: &[f32]) -> f32 {
    let scale = b.iter().fold(0f32, |m, x| m.max(x.abs())).max(1e-12);
    a.iter().zip(b).fold(0f32, |m, (x, y)| m.max((x - y).abs())) / scale
}

/// One released-size bf16 model, loaded four times. On lavapipe with resident weights (exactly
/// the planned bytes; its merges on the host's SGEMM, lavapipe's default), writing the
/// merged-weights cache, against the CPU reference (its own merges). Then from that cache, which skips the merges (most of this test's time): with
/// streamed DiT weights, bit for bit the resident tracks (a cached load is an uncached one), the
/// loaded model keeping exactly the planned non-block bytes; and through the GPU kernel family's
/// workgroup-tiled GEMM, attention and convolution, forced on this device (within the GPU/CPU
/// bound). The GPU family's own merges are the ops registry's `lora_merge` cases (odd sizes,
/// every dtype); at rank 1024 they take minutes on lavapipe, and only change which of two
/// neighbouring bf16 values a rare weight rounds to.
#[test]
fn released_dimensions_bf16_two_layers() {
    let (w, null) = released_2_layers();
    let cfg = w.config();
    assert_eq!(
        (cfg.dit.dim, cfg.dit.ffn_dim, cfg.dit.text_dim, cfg.vae.dim),
        (1536, 8960, 4096, 96)
    );
    let (dc, vc) = (&cfg.dit, &cfg.vae);
    let dir = std::env::temp_dir().join(format!("tc3r-released-size-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);

    let c = clip(FRAMES, H, W);
    let gpu = GpuBackend::new(GpuOptions::default()).expect("a Vulkan adapter (lavapipe in CI)");
    let cache = merge_cache_for(&dir, &w, &null, &gpu.identity()).unwrap();
    let (g_tracks, g_vis, g_resident, outcome) =
        load_and_track(&gpu, &w, &null, WeightsMode::Resident, Some(cache.clone()), &c);
    assert_eq!(outcome, CacheOutcome::Written(cache.path.clone()));
    // Weights stay bf16 on the device, merged ones included: exactly what the planner counts.
    assert_eq!(
        g_resident,
        resident_weight_bytes::<GpuBackend>(dc, vc, DType::BF16, null.shape[0])
    );
    assert_eq!(g_tracks.len(), FRAMES * H * W * 3);
    assert!(
        g_tracks.iter().chain(&g_vis).all(|x| x.is_finite()),
        "non-finite output"
    );
    assert!(g_vis.iter().all(|v| (0.0..=1.0).contains(v)));

    let (c_tracks, c_vis, _, _) = load_and_track(&CpuBackend::new(), &w, &null, WeightsMode::Resident, None, &c);
    let (et, ev) = (max_rel(&g_tracks, &c_tracks), max_abs(&g_vis, &c_vis));
    println!("released size, 2 layers, bf16: tracks {et:.2e} relative, visibility {ev:.2e} absolute");
    // Both round every merged weight once to bf16; f32 (GPU) and f64 (CPU) sums can round a
    // rare weight to the neighbouring bf16 value (measured 1.8e-6 on lavapipe), hence 2e-5.
    assert!(et < 2e-5, "tracks differ by {et:e}");
    assert!(ev < 2e-5, "visibility differs by {ev:e}");

    let (s_tracks, s_vis, s_resident, outcome) =
        load_and_track(&gpu, &w, &null, WeightsMode::Streamed, Some(cache.clone()), &c);
    assert_eq!(outcome, CacheOutcome::Hit(cache.path.clone()));
    let planned = weight_bytes::<GpuBackend>(dc, vc, DType::BF16, null.shape[0], WeightsMode::Streamed);
    assert_eq!(s_resident, planned.resident);
    let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    assert!(
        bits(&s_tracks) == bits(&g_tracks),
        "streamed tracks from the cache differ from the resident uncached ones"
    );
    assert!(
        bits(&s_vis) == bits(&g_vis),
        "streamed visibility from the cache differs from the resident uncached one"
    );
    drop(gpu);

    let tiled = GpuBackend::new(GpuOptions {
        kernels: KernelFamily::Gpu,
        ..Default::default()
    })
    .expect("a Vulkan adapter");
    // The first load's cache, read on purpose by the other family (a user's cache is keyed by
    // the family: see Backend::identity).
    let (t_tracks, t_vis, _, outcome) =
        load_and_track(&tiled, &w, &null, WeightsMode::Resident, Some(cache.clone()), &c);
    assert_eq!(outcome, CacheOutcome::Hit(cache.path.clone()));
    let (et, ev) = (max_rel(&t_tracks, &g_tracks), max_abs(&t_vis, &g_vis));
    println!("released size, 2 layers, bf16, GPU kernel family vs CPU family: tracks {et:.2e}, visibility {ev:.2e}");
    assert!(et < 2e-5, "tracks differ by {et:e}");
    assert!(ev < 2e-5, "visibility differs by {ev:e}");
    let _ = std::fs::remove_dir_all(&dir);
}
