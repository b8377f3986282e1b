//! DA3 golden parity (tests/golden/da3, made by the `depth-anything-3` package with random
//! weights): the frames through the input processor, then every stage of each case (patch
//! tokens, position embedding, every block, each exported layer, the head's resize stages,
//! depth / confidence / rays / sky, the camera decoder, the final depth, confidence, extrinsics
//! and intrinsics, the nested alignment), on the wgpu backend (lavapipe in CI) and the CPU
//! reference; the bf16 file; f16 precision against the package's f16 autocast; the host-side
//! math step by step; and the typed errors of bad files and input.

use std::collections::BTreeMap;
use std::path::PathBuf;

use tc3r_gpu::cpu::CpuBackend;
use tc3r_gpu::gpu::{GpuBackend, GpuOptions};
use tc3r_gpu::Backend;
use tc3r_model::checkpoint::PlanIssue;
use tc3r_model::da3::host::{
    camera_from_pose, fill_mono_sky, interpolate_pos_embed, nested_align, reference_order, select_reference_view,
    uv_embed_chw, RefViewStrategy,
};
use tc3r_model::da3::{Da3, Da3Config, Da3Error, Da3Input, Da3Options, Da3Output};
use tc3r_track::da3_input::{self, CubicFlavor, ProcessResMethod};
use tc3r_weights::{DType, MemorySource, RawTensor, TensorFile};

fn dir(case: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../tests/golden/da3")
        .join(case)
}

/// Every tensor of a golden file as (shape, f32 values); u8 and i64 tensors widened.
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

/// The bound of every f32 stage: the largest error within 1e-5 of the largest value, and the
/// normalized mean squared error `sum((a-b)^2) / sum(b^2)` within 1e-10 (every element
/// counts). Returns both measures.
const TOL: f32 = 1e-5;

fn check(name: &str, got: &[f32], want: &[f32]) -> Result<(f32, f64), String> {
    check_tol(name, got, want, TOL)
}

/// [`check`] with the bound `tol` (NMSE: `tol^2`).
fn check_tol(name: &str, got: &[f32], want: &[f32], tol: f32) -> Result<(f32, f64), String> {
    if got.len() != want.len() {
        return Err(format!("{name}: {} values, expected {}", got.len(), want.len()));
    }
    let diff = got.iter().zip(want).fold(0f32, |a, (x, y)| a.max((x - y).abs()));
    let err = diff / want.iter().fold(0f32, |a, b| a.max(b.abs())).max(1e-12);
    let (num, den) = got.iter().zip(want).fold((0f64, 0f64), |(n, d), (&x, &y)| {
        let e = (x - y) as f64;
        (n + e * e, d + y as f64 * y as f64)
    });
    let nmse = num / den.max(1e-300);
    let bound = (tol as f64).powi(2);
    if err.is_nan() || err > tol || nmse.is_nan() || nmse > bound {
        return Err(format!(
            "{name}: error {err:.3e} (bound {tol:e}), NMSE {nmse:.3e} (bound {bound:e})"
        ));
    }
    Ok((err, nmse))
}

/// The golden cases: process_res of each (make_golden.py's CASES).
const CASES: [(&str, usize); 3] = [("anyview", 84), ("mono", 56), ("nested", 84)];

/// The network input of a case: its frames through the input processor (bit-exact with the
/// package's `input.resized`, OpenCV without IPP), normalized.
fn input(case: &str, exp: &BTreeMap<String, (Vec<usize>, Vec<f32>)>) -> Da3Input {
    let res = CASES.iter().find(|c| c.0 == case).unwrap().1;
    let (fs, frames) = &exp["input.frames"];
    let (rs, resized) = &exp["input.resized"];
    let (s, h, w) = (fs[0], fs[1], fs[2]);
    let (hp, wp) = (rs[1], rs[2]);
    let mut pixels = Vec::new();
    for v in 0..s {
        let rgb: Vec<u8> = frames[v * h * w * 3..(v + 1) * h * w * 3]
            .iter()
            .map(|&x| x as u8)
            .collect();
        let (img, plan) =
            da3_input::resize_frame(&rgb, h, w, res, ProcessResMethod::UpperBoundResize, CubicFlavor::OpenCv).unwrap();
        assert_eq!((plan.h, plan.w), (hp, wp), "{case}: processed size");
        let want: Vec<u8> = resized[v * hp * wp * 3..(v + 1) * hp * wp * 3]
            .iter()
            .map(|&x| x as u8)
            .collect();
        assert!(
            img == want,
            "{case} view {v}: the input processor differs from the package"
        );
        pixels.extend(da3_input::normalize(&img, hp, wp));
    }
    Da3Input::new(hp, wp, pixels).unwrap()
}

/// Our value of a golden key, if we produce it.
fn produced(out: &Da3Output, key: &str) -> Option<Vec<f32>> {
    if let Some((_, v)) = out.stages.get(key) {
        return Some(v.clone());
    }
    let nested = out.nested.as_ref();
    let bools = |m: &[bool]| m.iter().map(|&b| b as u8 as f32).collect();
    Some(match key {
        "out.depth" => out.depth.clone(),
        "out.depth_conf" => out.depth_conf.clone()?,
        "out.sky" => out.sky.clone()?,
        "out.extrinsics" => out.extrinsics()?,
        "out.intrinsics" => out.intrinsics()?,
        "out.sky_depth" | "metric.mono_sky_depth" => vec![out.sky_depth?],
        "nested.metric_depth_scaled" => nested?.metric_depth_scaled.clone(),
        "nested.non_sky_mask" => bools(&nested?.non_sky),
        "nested.align_mask" => bools(&nested?.align_mask),
        "nested.median_conf" => vec![nested?.median_conf],
        "nested.scale_factor" => vec![nested?.scale],
        "nested.sky_depth" => vec![nested?.sky_depth],
        _ => return None,
    })
}

/// Golden keys that are not outputs of the network: the input (checked in [`input`]), the
/// official script's files (the CLI's job) and the autocast runs (compared separately).
fn not_a_stage(key: &str) -> bool {
    key.starts_with("input.") || key.starts_with("official.") || key.starts_with("autocast_")
}

/// Exact stages: the reference view and the masks are discrete.
fn exact(key: &str) -> bool {
    key.ends_with("ref_view") || key.ends_with("view_order") || key.ends_with("_mask")
}

fn run_case<B: Backend>(be: &B, case: &str, model_file: &str, expected_file: &str) {
    let exp = read(case, "expected.safetensors");
    let want = if expected_file == "expected.safetensors" {
        exp.clone()
    } else {
        read(case, expected_file)
    };
    let cfg = Da3Config::from_file(dir(case).join("config.json")).unwrap();
    let file = TensorFile::open(dir(case).join(model_file)).unwrap();
    let model = Da3::from_tensor_source(be, &cfg, &file).unwrap();
    let x = input(case, &exp);
    let opts = Da3Options {
        rays: true,
        trace: true,
        ..Default::default()
    };
    let t0 = std::time::Instant::now();
    let out = model.forward_with(be, &x, &opts).unwrap();
    println!(
        "{} {case} ({model_file}): forward {:.2} s",
        be.name(),
        t0.elapsed().as_secs_f64()
    );
    let mut failures = Vec::new();
    let mut checked = 0;
    for (key, (_, w)) in want.iter().filter(|(k, _)| !not_a_stage(k)) {
        let Some(g) = produced(&out, key) else {
            failures.push(format!("{key}: not produced"));
            continue;
        };
        checked += 1;
        if exact(key) {
            if g != *w {
                let n = g.iter().zip(w).filter(|(a, b)| a != b).count();
                failures.push(format!("{key}: {n} of {} values differ", w.len()));
            } else {
                println!("    {case} {key:32} exact");
            }
            continue;
        }
        match check(key, &g, w) {
            Ok((e, n)) => println!("    {case} {key:32} {e:.2e}  NMSE {n:.1e}"),
            Err(e) => failures.push(e),
        }
    }
    assert!(
        failures.is_empty(),
        "{} {case} ({model_file}): {failures:#?}",
        be.name()
    );
    assert!(checked > 10, "{case}: only {checked} stages checked");
}

/// The stated bound of f16 precision against the package's f16 autocast (depth and cameras,
/// both measures as [`check`]). The two round differently (our GEMMs, attention and
/// convolutions take f16 operands everywhere, the package's autocast covers the backbone only
/// and keeps LayerNorm and softmax in f32): each is about 2e-3 from the f32 result (README).
const F16_AUTOCAST_TOL: f32 = 1e-2;

/// The value a run wrote into its sky pixels: the most frequent depth, if more than 10 pixels
/// hold exactly it (no predicted depth repeats that often).
fn sky_fill(depth: &[f32]) -> Option<f32> {
    let mut counts: BTreeMap<u32, usize> = BTreeMap::new();
    for d in depth {
        *counts.entry(d.to_bits()).or_default() += 1;
    }
    let (&bits, &n) = counts.iter().max_by_key(|(_, &n)| n)?;
    (n > 10).then_some(f32::from_bits(bits))
}

/// f16 precision (the GPU family with f16 operands) against `autocast_f16.*`; skipped, with a
/// line saying so, where the device lacks SHADER_F16. Where a model fills its sky pixels (mono,
/// nested), the two runs' sky masks differ on pixels near the 0.3 threshold, so depth is
/// compared on the pixels that neither run filled, and the pixels filled by one run only must
/// stay under 1% of the image.
#[test]
fn f16_precision_near_the_f16_autocast() {
    use tc3r_gpu::gpu::{KernelFamily, Precision};
    let Ok(be) = GpuBackend::new(GpuOptions {
        kernels: KernelFamily::Gpu,
        precision: Precision::F16,
        ..Default::default()
    }) else {
        assert!(
            !gpu().features().shader_f16,
            "f16 precision refused on a device with SHADER_F16"
        );
        println!("no SHADER_F16 on this device: f16 precision not run");
        return;
    };
    let mut failures = Vec::new();
    for (case, _) in CASES {
        let exp = read(case, "expected.safetensors");
        let model = Da3::open(&be, &dir(case)).unwrap();
        let out = model.forward(&be, &input(case, &exp)).unwrap();
        if let Some(r) = exp.get("autocast_f16.ref_view") {
            assert_eq!(out.ref_view.map(|v| v as f32), Some(r.1[0]), "{case}: reference view");
        }
        for k in ["depth", "extrinsics", "intrinsics"] {
            let Some((_, want)) = exp.get(&format!("autocast_f16.{k}")) else {
                continue;
            };
            let mut got = produced(&out, &format!("out.{k}")).unwrap();
            let mut want = want.clone();
            if k == "depth" {
                if let (Some(a), Some(b)) = (sky_fill(&got), sky_fill(&want)) {
                    let keep: Vec<bool> = got.iter().zip(&want).map(|(&g, &w)| g != a && w != b).collect();
                    let one_side = got.iter().zip(&want).filter(|(&g, &w)| (g == a) != (w == b)).count();
                    println!(
                        "    {case} sky filled by one run only: {one_side} of {} pixels",
                        got.len()
                    );
                    if one_side * 100 > got.len() {
                        failures.push(format!("{case}: {one_side} pixels are sky in one run only"));
                    }
                    let pick = |v: &[f32]| v.iter().zip(&keep).filter(|(_, &k)| k).map(|(&x, _)| x).collect();
                    (got, want) = (pick(&got), pick(&want));
                }
            }
            match check_tol(k, &got, &want, F16_AUTOCAST_TOL) {
                Ok((e, n)) => println!("    {case} f16 vs autocast f16 {k:12} {e:.2e}  NMSE {n:.1e}"),
                Err(e) => failures.push(format!("{case}: {e}")),
            }
        }
    }
    assert!(failures.is_empty(), "{failures:#?}");
}

fn gpu() -> GpuBackend {
    GpuBackend::new(GpuOptions::default()).expect("a Vulkan adapter (lavapipe in CI)")
}

#[test]
fn anyview_every_stage_gpu() {
    run_case(&gpu(), "anyview", "model.safetensors", "expected.safetensors");
}

#[test]
fn anyview_every_stage_cpu_reference() {
    run_case(
        &CpuBackend::new(),
        "anyview",
        "model.safetensors",
        "expected.safetensors",
    );
}

/// The bf16 file run in f32: its expected outputs are the package's f32 run of the bf16
/// weights widened exactly, so the f32 bound holds.
#[test]
fn anyview_bf16_file_gpu() {
    run_case(&gpu(), "anyview", "model_bf16.safetensors", "expected_bf16.safetensors");
}

#[test]
fn anyview_bf16_file_cpu_reference() {
    run_case(
        &CpuBackend::new(),
        "anyview",
        "model_bf16.safetensors",
        "expected_bf16.safetensors",
    );
}

#[test]
fn mono_every_stage_gpu() {
    run_case(&gpu(), "mono", "model.safetensors", "expected.safetensors");
}

#[test]
fn mono_every_stage_cpu_reference() {
    run_case(&CpuBackend::new(), "mono", "model.safetensors", "expected.safetensors");
}

#[test]
fn nested_every_stage_gpu() {
    run_case(&gpu(), "nested", "model.safetensors", "expected.safetensors");
}

#[test]
fn nested_every_stage_cpu_reference() {
    run_case(
        &CpuBackend::new(),
        "nested",
        "model.safetensors",
        "expected.safetensors",
    );
}

/// The golden model's file with `edit` applied to its tensors.
fn edited(case: &str, edit: impl Fn(&str, RawTensor<'_>) -> Option<RawTensor<'static>>) -> MemorySource {
    let f = TensorFile::open(dir(case).join("model.safetensors")).unwrap();
    let mut m = MemorySource::new(dir(case).join("edited.safetensors"));
    let names: Vec<String> = f.names().map(String::from).collect();
    for n in names {
        if let Some(t) = edit(&n, f.tensor(&n).unwrap()) {
            m.insert(t);
        }
    }
    m
}

/// The golden model's weights rounded to f16, stored as `store` (f16, or widened back to f32).
fn rounded_to_f16(case: &str, store: DType) -> MemorySource {
    edited(case, |_, t| {
        let h = t.to_dtype_bytes(DType::F16).unwrap();
        let bytes = match store {
            DType::F16 => h,
            other => tc3r_dtype::convert(DType::F16, &h, other).unwrap(),
        };
        Some(RawTensor {
            key: t.key.clone(),
            dtype: store,
            shape: t.shape.clone(),
            bytes: std::borrow::Cow::Owned(bytes),
        })
    })
}

/// An f16 file runs as its weights widened to f32, bit for bit (the backends widen f16 weights
/// exactly inside the GEMMs and convolutions), on both backends and every family.
fn f16_file<B: Backend>(be: &B) {
    for (case, _) in CASES {
        let exp = read(case, "expected.safetensors");
        let cfg = Da3Config::from_file(dir(case).join("config.json")).unwrap();
        let x = input(case, &exp);
        let run = |store| {
            let m = Da3::from_tensor_source(be, &cfg, &rounded_to_f16(case, store)).unwrap();
            m.forward(be, &x).unwrap()
        };
        let (half, wide) = (run(DType::F16), run(DType::F32));
        for key in [
            "out.depth",
            "out.depth_conf",
            "out.sky",
            "out.extrinsics",
            "out.intrinsics",
        ] {
            if let (Some(h), Some(w)) = (produced(&half, key), produced(&wide, key)) {
                assert!(
                    h == w,
                    "{} {case} {key}: the f16 file differs from its widened weights",
                    be.name()
                );
            }
        }
    }
}

#[test]
fn f16_file_gpu() {
    f16_file(&gpu());
}

#[test]
fn f16_file_cpu_reference() {
    f16_file(&CpuBackend::new());
}

#[test]
fn bad_files_and_input_get_typed_errors() {
    let be = CpuBackend::new();
    let cfg = Da3Config::from_file(dir("anyview").join("config.json")).unwrap();
    let gone = "model.backbone.pretrained.blocks.5.attn.k_norm.bias";
    let missing = edited("anyview", |n, t| (n != gone).then(|| t.into_owned()));
    match Da3::from_tensor_source(&be, &cfg, &missing) {
        Err(Da3Error::Tensors { issues }) => {
            assert!(
                matches!(&issues[..], [PlanIssue::Missing { key, file, .. }] if key == gone && file.ends_with("edited.safetensors"))
            );
        }
        Err(e) => panic!("{e}"),
        Ok(_) => panic!("loaded without {gone}"),
    }
    // loading without the index check still names the key (and the file)
    let e = Da3::load(&be, &cfg, &tc3r_model::da3::FileSource(&missing))
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains(gone) && e.contains("edited.safetensors"), "{e}");

    let bent = "model.head.scratch.refinenet2.out_conv.weight";
    let misshaped = edited("anyview", |n, t| {
        Some(if n == bent {
            t.into_owned().reshape(vec![8, 8]).unwrap()
        } else {
            t.into_owned()
        })
    });
    match Da3::from_tensor_source(&be, &cfg, &misshaped) {
        Err(Da3Error::Tensors { issues }) => assert!(
            matches!(&issues[..], [PlanIssue::Shape { key, expected, found, .. }] if key == bent && expected == &[8, 8, 1, 1] && found == &[8, 8])
        ),
        Err(e) => panic!("{e}"),
        Ok(_) => panic!("loaded a misshaped {bent}"),
    }
    // the mono file under the any-view config
    let mono = TensorFile::open(dir("mono").join("model.safetensors")).unwrap();
    assert!(matches!(
        Da3::from_tensor_source(&be, &cfg, &mono),
        Err(Da3Error::Tensors { .. })
    ));
    assert!(matches!(
        Da3::open(&be, &dir("no-such-model")),
        Err(Da3Error::ConfigRead { .. })
    ));

    // a frame size that is not a multiple of the patch
    let model = Da3::open(&be, &dir("anyview")).unwrap();
    let x = Da3Input::new(15, 28, vec![0.0; 3 * 15 * 28]).unwrap();
    assert!(matches!(model.forward(&be, &x), Err(Da3Error::Input(_))));
}

// The host-side math, each function fed the package's own inputs of its step.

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
