//! The official preprocessing resize against `golden/tiny/resize_{stretch,pad}_*`:
//! RGB (Pillow bilinear), intrinsics, and depth (Pillow nearest) read back from the
//! frame-0 z of `recon_map`.

// Compiled straight from the source file so this test does not depend on how the crate
// root exposes the module.
#[path = "../src/resize.rs"]
#[allow(dead_code)]
mod resize;

use resize::{plan, resize_depth, resize_intrinsics, resize_rgb, ResizeMode};
use std::path::PathBuf;
use tc3r_weights::{DType, TensorFile};

fn golden(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../tests/golden/tiny")
        .join(name)
}

/// Raw little-endian bytes and shape of one golden tensor, checking its dtype.
fn tensor<'a>(f: &'a TensorFile, key: &str, dtype: DType) -> (&'a [u8], Vec<usize>) {
    let info = f.info(key).unwrap_or_else(|| panic!("{key} missing"));
    assert_eq!(info.dtype, dtype, "{key}");
    (f.bytes(key).unwrap(), info.shape.clone())
}

fn f32s(b: &[u8]) -> Vec<f32> {
    b.chunks_exact(4)
        .map(|b| f32::from_le_bytes(b.try_into().unwrap()))
        .collect()
}

fn f64s(b: &[u8]) -> Vec<f64> {
    b.chunks_exact(8)
        .map(|b| f64::from_le_bytes(b.try_into().unwrap()))
        .collect()
}

fn check(mode: ResizeMode) {
    let input = tc3r_io::npz::read_npz(golden(&format!("resize_{mode}_input.npz"))).unwrap();
    let expected = TensorFile::open(golden(&format!("resize_{mode}_expected.safetensors"))).unwrap();

    let rgb_in = &input["rgb"];
    let (t, in_h, in_w) = (rgb_in.shape[0], rgb_in.shape[1], rgb_in.shape[2]);
    assert_eq!(rgb_in.shape[3], 3);
    let rgb_in = rgb_in.as_u8().expect("rgb is uint8");

    let (want, shape) = tensor(&expected, "rgb_resized", DType::U8);
    assert_eq!((shape[0], shape[3]), (t, 3));
    let (out_h, out_w) = (shape[1], shape[2]);

    let p = plan(in_h, in_w, out_h, out_w, mode);
    eprintln!("{mode}: {in_h}x{in_w} -> {out_h}x{out_w}, plan {p:?}");

    // RGB: Pillow bilinear, bit for bit.
    let got = resize_rgb(rgb_in, t, &p);
    assert_eq!(got.len(), want.len());
    let (mut max, mut sum) = (0u32, 0u64);
    for (a, b) in got.iter().zip(want) {
        let d = (*a as i32 - *b as i32).unsigned_abs();
        max = max.max(d);
        sum += d as u64;
    }
    let mean = sum as f64 / got.len() as f64;
    eprintln!("{mode}: rgb vs Pillow: max |diff| = {max} levels, mean = {mean:.6}");
    assert!(max <= 1, "{mode}: rgb max diff {max} levels (mean {mean})");
    assert_eq!(got, want, "{mode}: rgb not bit-exact with Pillow");

    // Intrinsics.
    let k_in = input["fx_fy_cx_cy"].to_f64().unwrap();
    let k = resize_intrinsics([k_in[0], k_in[1], k_in[2], k_in[3]], &p);
    let k_want = f64s(tensor(&expected, "intrinsics_model", DType::F64).0);
    eprintln!("{mode}: intrinsics {k:?} (golden {k_want:?})");
    // Bit-exact: the same f64 products and sums as the official code.
    assert_eq!(k.as_slice(), k_want.as_slice(), "{mode}: intrinsics");

    // Depth: frame 0 of recon_map is in its own camera, so its z is the resized depth,
    // clipped to [1e-6, 80].
    let depth_in = &input["depth_map"];
    assert_eq!(depth_in.shape, vec![t, in_h, in_w]);
    let depth = resize_depth(&depth_in.to_f32().unwrap(), t, &p);
    assert_eq!(depth.len(), t * out_h * out_w);
    let (recon, recon_shape) = tensor(&expected, "recon_map", DType::F32);
    assert_eq!(recon_shape, [t, out_h, out_w, 3]);
    let recon = f32s(recon);
    let (mut worst, mut canvas) = (0f64, 0usize);
    for i in 0..out_h * out_w {
        let z_want = recon[i * 3 + 2] as f64;
        let z = (depth[i] as f64).clamp(1e-6, 80.0);
        let (y, x) = (i / out_w, i % out_w);
        let inside = y >= p.top && y < p.top + p.content_h && x >= p.left && x < p.left + p.content_w;
        if !inside {
            assert_eq!(depth[i], 0.0);
            canvas += 1;
        }
        let rel = (z - z_want).abs() / z_want.abs().max(1e-12);
        worst = worst.max(rel);
        assert!(rel <= 1e-5, "{mode}: depth at ({y}, {x}): {z} vs recon z {z_want}");
    }
    eprintln!("{mode}: frame-0 depth vs recon_map z: max rel err {worst:.2e}, {canvas} canvas pixels");
}

#[test]
fn stretch_matches_official() {
    check(ResizeMode::Stretch);
}

#[test]
fn pad_matches_official() {
    check(ResizeMode::Pad);
}
