//! DA3's host-side math against the golden stages (tests/golden/da3): each function is fed
//! the package's own inputs of that step and must give the package's outputs.

use std::collections::BTreeMap;
use std::path::PathBuf;

use tc3r_model::da3::host::{
    camera_from_pose, fill_mono_sky, interpolate_pos_embed, nested_align, reference_order, select_reference_view,
    uv_embed_chw, RefViewStrategy,
};
use tc3r_weights::{DType, TensorFile};

fn dir(case: &str) -> PathBuf {
    PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../../tests/golden/da3")).join(case)
}

fn read(case: &str, file: &str) -> BTreeMap<String, (Vec<usize>, Vec<f32>)> {
    let f = TensorFile::open(dir(case).join(file)).unwrap();
    let names: Vec<String> = f.names().map(String::from).collect();
    names
        .into_iter()
        .map(|n| {
            let t = f.tensor(&n).unwrap();
            let v = match t.dtype {
                DType::U8 => t.bytes.iter().map(|&b| b as f32).collect(),
                DType::I64 => t
                    .bytes
                    .chunks_exact(8)
                    .map(|c| i64::from_le_bytes(c.try_into().unwrap()) as f32)
                    .collect(),
                _ => t.to_f32_vec().unwrap(),
            };
            (n, (t.shape.clone(), v))
        })
        .collect()
}

/// `max|a - b| / max|b|`.
fn rel(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len());
    let d = a.iter().zip(b).fold(0f32, |m, (x, y)| m.max((x - y).abs()));
    d / b.iter().fold(0f32, |m, y| m.max(y.abs())).max(1e-30)
}

#[test]
fn position_grid_resample_matches_the_package() {
    for (case, prefix, key) in [
        ("anyview", "", "model.backbone.pretrained.pos_embed"),
        ("mono", "", "model.backbone.pretrained.pos_embed"),
        ("nested", "anyview.", "model.da3.backbone.pretrained.pos_embed"),
        ("nested", "metric.", "model.da3_metric.backbone.pretrained.pos_embed"),
    ] {
        let exp = read(case, "expected.safetensors");
        let m = read(case, "model.safetensors");
        let (shape, pe) = &m[key];
        let d = shape[2];
        let (rs, _) = &exp["input.resized"];
        let (ph, pw) = (rs[1] / 14, rs[2] / 14);
        let got = interpolate_pos_embed(pe, 37, d, ph, pw, 0.1);
        let want = &exp[&format!("{prefix}backbone.pos_embed")].1;
        let e = rel(&got, want);
        println!("{case} {prefix}pos_embed: {e:.2e}");
        assert!(e <= 1e-6, "{case}: {e}");
    }
}

#[test]
fn reference_view_matches_the_package() {
    for (case, prefix, alt) in [("anyview", "", 4), ("nested", "anyview.", 3)] {
        let exp = read(case, "expected.safetensors");
        // the input of block alt - 1 is the output of block alt - 2 (still in view order)
        let (shape, x) = &exp[&format!("{prefix}backbone.block{}", alt - 2)];
        let (s, n, d) = (shape[0], shape[1], shape[2]);
        let cls: Vec<f32> = (0..s)
            .flat_map(|v| x[v * n * d..v * n * d + d].iter().copied())
            .collect();
        let b = select_reference_view(&cls, s, RefViewStrategy::SaddleBalanced);
        assert_eq!(b as f32, exp[&format!("{prefix}backbone.ref_view")].1[0], "{case}");
        let order: Vec<f32> = reference_order(s, b).iter().map(|&v| v as f32).collect();
        assert_eq!(order, exp[&format!("{prefix}backbone.view_order")].1, "{case}");
        assert_eq!(select_reference_view(&cls, s, RefViewStrategy::First), 0);
        assert_eq!(select_reference_view(&cls, s, RefViewStrategy::Middle), s / 2);
        assert!(select_reference_view(&cls, s, RefViewStrategy::SaddleSimRange) < s);
    }
}

#[test]
fn cameras_match_the_package() {
    for (case, prefix) in [("anyview", ""), ("nested", "anyview.")] {
        let exp = read(case, "expected.safetensors");
        let pose = &exp[&format!("{prefix}cam.pose_enc")].1;
        let (rs, _) = &exp["input.resized"];
        let (h, w) = (rs[1], rs[2]);
        let cams: Vec<_> = pose
            .chunks_exact(9)
            .map(|p| camera_from_pose(p.try_into().unwrap(), h, w))
            .collect();
        let k: Vec<f32> = cams
            .iter()
            .flat_map(|c| c.intrinsics.iter().flatten().copied())
            .collect();
        let e = rel(&k, &exp["out.intrinsics"].1);
        assert!(e <= 1e-6, "{case} intrinsics {e}");
        if case == "anyview" {
            let x: Vec<f32> = cams
                .iter()
                .flat_map(|c| c.extrinsics.iter().flatten().copied())
                .collect();
            let e = rel(&x, &exp["out.extrinsics"].1);
            println!("{case} extrinsics {e:.2e}");
            assert!(e <= 1e-6, "{case} extrinsics {e}");
        }
    }
}

#[test]
fn mono_sky_fill_matches_the_package() {
    let exp = read("mono", "expected.safetensors");
    let mut depth = exp["head.depth"].1.clone();
    let m = fill_mono_sky(&mut depth, &exp["head.sky"].1).unwrap();
    assert_eq!(m, exp["out.sky_depth"].1[0]);
    assert_eq!(depth, exp["out.depth"].1);
}

#[test]
fn nested_alignment_matches_the_package() {
    let exp = read("nested", "expected.safetensors");
    let g = |k: &str| exp[k].1.clone();
    let (rs, _) = &exp["input.resized"];
    let (h, w) = (rs[1], rs[2]);
    // the metric branch's depth after its own sky fill
    let mut metric = g("metric.head.depth");
    let m = fill_mono_sky(&mut metric, &g("metric.head.sky")).unwrap();
    assert_eq!(m, g("metric.mono_sky_depth")[0]);
    let mut depth = g("anyview.head.depth");
    let mut conf = g("anyview.head.depth_conf");
    let mut cams: Vec<_> = g("anyview.cam.pose_enc")
        .chunks_exact(9)
        .map(|p| camera_from_pose(p.try_into().unwrap(), h, w))
        .collect();
    let al = nested_align(&mut depth, &mut conf, &mut cams, &metric, &g("metric.head.sky"), h * w).unwrap();
    let scaled_err = rel(&al.metric_depth_scaled, &g("nested.metric_depth_scaled"));
    assert!(scaled_err <= 1e-6, "metric_depth_scaled {scaled_err}");
    let mask = |m: &[bool]| m.iter().map(|&b| b as u8 as f32).collect::<Vec<_>>();
    assert_eq!(mask(&al.non_sky), g("nested.non_sky_mask"));
    assert_eq!(al.median_conf, g("nested.median_conf")[0]);
    assert_eq!(mask(&al.align_mask), g("nested.align_mask"));
    let s_err = (al.scale - g("nested.scale_factor")[0]).abs() / g("nested.scale_factor")[0];
    assert!(s_err <= 1e-6, "scale {s_err}");
    let e = rel(&depth, &g("out.depth"));
    assert!(e <= 1e-6, "depth {e}");
    assert_eq!(conf, g("out.depth_conf"));
    let x: Vec<f32> = cams
        .iter()
        .flat_map(|c| c.extrinsics.iter().flatten().copied())
        .collect();
    let e = rel(&x, &g("out.extrinsics"));
    assert!(e <= 1e-6, "extrinsics {e}");
    println!("nested: scale {} sky depth {}", al.scale, al.sky_depth);
}

#[test]
fn uv_embedding_is_sin_cos_of_the_grid() {
    // 2 x 3 map of a 28 x 42 image, 8 channels: aspect 1.5, spans 1.5/sqrt(3.25), 1/sqrt(3.25)
    let pe = uv_embed_chw(8, 2, 3, 42, 28);
    let diag = (1.5f64 * 1.5 + 1.0).sqrt();
    let (sx, sy) = (1.5 / diag, 1.0 / diag);
    let u = [-sx * 2.0 / 3.0, 0.0, sx * 2.0 / 3.0];
    let v = [-sy / 2.0, sy / 2.0];
    for (y, &vv) in v.iter().enumerate() {
        for (x, &uu) in u.iter().enumerate() {
            let at = |c: usize| pe[c * 6 + y * 3 + x] as f64;
            for i in 0..2 {
                let om = 1.0 / 100f64.powf(i as f64 / 2.0);
                assert!((at(i) - 0.1 * (uu * om).sin()).abs() < 1e-7);
                assert!((at(2 + i) - 0.1 * (uu * om).cos()).abs() < 1e-7);
                assert!((at(4 + i) - 0.1 * (vv * om).sin()).abs() < 1e-7);
                assert!((at(6 + i) - 0.1 * (vv * om).cos()).abs() < 1e-7);
            }
        }
    }
}
