//! Merged LoRA weights keep the base weight's storage dtype on both backends, with the value
//! of the f32 merge rounded once to that dtype.

use tc3r_gpu::cpu::CpuBackend;
use tc3r_gpu::gpu::{GpuBackend, GpuOptions, MergePlace};
use tc3r_gpu::{Backend, DType, Stored, TensorLike};

fn half_bytes(dt: DType, v: &[f32]) -> Vec<u8> {
    tc3r_dtype::from_f32(dt, v).unwrap()
}

fn round(dt: DType, x: f32) -> f32 {
    let mut v = [x];
    tc3r_dtype::round_to(dt, &mut v).unwrap();
    v[0]
}

fn check<B: Backend>(be: &B) {
    check_with(be, false);
}

/// Every weight dtype merged within one rounding step of the exact merge, by
/// [`Backend::lora_merge`] on uploaded operands or (`from_host`) by
/// [`Backend::lora_merge_host`] on the stored bytes.
fn check_with<B: Backend>(be: &B, from_host: bool) {
    let (n, k, r) = (37, 29, 5); // odd element count: the last packed word is half used
    let w: Vec<f32> = (0..n * k).map(|i| ((i * 7919) % 113) as f32 / 37.0 - 1.5).collect();
    let bm: Vec<f32> = (0..n * r).map(|i| ((i * 31) % 17) as f32 / 17.0 - 0.5).collect();
    let am: Vec<f32> = (0..r * k).map(|i| ((i * 13) % 11) as f32 / 11.0 - 0.5).collect();
    let b = be.upload(&[n, r], &bm).unwrap();
    let a = be.upload(&[r, k], &am).unwrap();
    for dt in [DType::F32, DType::F16, DType::BF16] {
        let wb = half_bytes(dt, &w);
        let m = if from_host {
            let (bb, ab) = (half_bytes(DType::F32, &bm), half_bytes(DType::F32, &am));
            let st = |shape: &'static [usize], dtype, bytes| Stored { shape, dtype, bytes };
            be.lora_merge_host(
                st(&[37, 29], dt, &wb),
                st(&[37, 5], DType::F32, &bb),
                st(&[5, 29], DType::F32, &ab),
                0.75,
            )
            .unwrap()
        } else {
            let wt = be.upload_raw(&[n, k], dt, &wb).unwrap();
            be.lora_merge(&wt, &b, &a, 0.75).unwrap()
        };
        assert_eq!(m.dtype(), dt, "{}: merged dtype", be.name());
        assert_eq!(m.shape(), &[n, k]);
        let got = be.download(&m).unwrap();
        let mut worst = 0f32;
        for i in 0..n {
            for j in 0..k {
                let base = round(dt, w[i * k + j]);
                let acc: f32 = (0..r).map(|t| bm[i * r + t] * am[t * k + j]).sum();
                let want = base + 0.75 * acc;
                let g = got[i * k + j];
                assert_eq!(g, round(dt, g), "{}: {dt:?} value {g} is not representable", be.name());
                // at most one rounding step of the stored dtype away from the exact merge
                let rel = match dt {
                    DType::BF16 => 2f32.powi(-7),
                    DType::F16 => 2f32.powi(-10),
                    _ => 1e-6,
                };
                worst = worst.max((g - want).abs() - (want.abs() * rel + 1e-5));
            }
        }
        assert!(
            worst <= 0.0,
            "{} {dt:?}: merge off by {worst} beyond one rounding step",
            be.name()
        );
    }
}

#[test]
fn lora_merge_keeps_the_weight_dtype_cpu() {
    check(&CpuBackend::new());
}

#[test]
fn lora_merge_keeps_the_weight_dtype_gpu() {
    let be = GpuBackend::new(GpuOptions::default()).expect("a wgpu adapter (set TRACKCRAFT3R_ADAPTER to pick one)");
    check(&be);
}

/// The merge from host bytes, in both places a GPU backend can run it (on lavapipe the host's
/// SGEMM is the default; the device's GEMM when asked), and on the CPU reference (its default:
/// upload, then its own merge), holds the same bound; a malformed operand is a typed error.
#[test]
fn lora_merge_from_host_bytes_in_each_place() {
    check_with(&CpuBackend::new(), true);
    for merge in [MergePlace::Host, MergePlace::Device] {
        let be = GpuBackend::new(GpuOptions {
            merge,
            ..Default::default()
        })
        .expect("a wgpu adapter");
        assert_eq!(be.merge_place(), merge);
        check_with(&be, true);
        let w = half_bytes(DType::F32, &[0.0; 6]);
        let st = |shape: &'static [usize], bytes| Stored {
            shape,
            dtype: DType::F32,
            bytes,
        };
        // A of the wrong rank, then a weight shorter than its shape
        let err = be
            .lora_merge_host(st(&[2, 3], &w), st(&[2, 1], &w[..8]), st(&[2, 3], &w), 1.0)
            .unwrap_err()
            .to_string();
        assert!(err.contains("lora_merge") || err.contains("shape"), "{merge:?}: {err}");
        if merge == MergePlace::Host {
            let err = be
                .lora_merge_host(st(&[2, 3], &w[..20]), st(&[2, 1], &w[..8]), st(&[1, 3], &w[..12]), 1.0)
                .unwrap_err()
                .to_string();
            assert!(err.contains("holds 20 bytes, not 24"), "{err}");
        }
    }
}

/// Pairs stored as f16/bf16 (as released) merge to the same bits as the same values stored as
/// f32: the halves are widened exactly, and the GEMM sums in the same order whatever the
/// operands' storage (vector path: rank % 8 == 0; scalar path: any rank).
fn half_pairs_merge_like_their_f32_values<B: Backend>(be: &B) {
    for (n, k, r) in [(40, 24, 16), (37, 29, 5)] {
        let w: Vec<f32> = (0..n * k).map(|i| ((i * 7919) % 113) as f32 / 37.0 - 1.5).collect();
        let bm: Vec<f32> = (0..n * r).map(|i| ((i * 31) % 17) as f32 / 17.0 - 0.5).collect();
        let am: Vec<f32> = (0..r * k).map(|i| ((i * 13) % 11) as f32 / 11.0 - 0.5).collect();
        for dt in [DType::F16, DType::BF16] {
            let (bh, ah) = (half_bytes(dt, &bm), half_bytes(dt, &am));
            // the f32 values the halves hold
            let widen = |bytes: &[u8]| tc3r_dtype::to_f32_vec(dt, bytes).unwrap();
            let wt = be
                .upload_raw(&[n, k], DType::BF16, &half_bytes(DType::BF16, &w))
                .unwrap();
            let half = be
                .lora_merge(
                    &wt,
                    &be.upload_raw(&[n, r], dt, &bh).unwrap(),
                    &be.upload_raw(&[r, k], dt, &ah).unwrap(),
                    0.5,
                )
                .unwrap();
            let full = be
                .lora_merge(
                    &wt,
                    &be.upload(&[n, r], &widen(&bh)).unwrap(),
                    &be.upload(&[r, k], &widen(&ah)).unwrap(),
                    0.5,
                )
                .unwrap();
            let (h, f) = (be.download(&half).unwrap(), be.download(&full).unwrap());
            let differ = h.iter().zip(&f).filter(|(a, b)| a.to_bits() != b.to_bits()).count();
            assert_eq!(
                differ,
                0,
                "{} {dt:?} pairs, rank {r}: {differ} merged values differ from the f32 pairs'",
                be.name()
            );
        }
    }
}

#[test]
fn half_pairs_merge_like_their_f32_values_cpu() {
    half_pairs_merge_like_their_f32_values(&CpuBackend::new());
}

#[test]
fn half_pairs_merge_like_their_f32_values_gpu() {
    let be = GpuBackend::new(GpuOptions::default()).expect("a wgpu adapter (set TRACKCRAFT3R_ADAPTER to pick one)");
    half_pairs_merge_like_their_f32_values(&be);
}
