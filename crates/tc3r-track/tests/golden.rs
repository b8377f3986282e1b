//! Golden parity: every stage of `golden/tiny` and the merged `golden/tiny_long` output,
//! loading the golden files exactly as a user loads the released ones, on the wgpu backend
//! (lavapipe in CI) and on the CPU reference.

use std::collections::BTreeMap;
use std::path::PathBuf;

use tc3r_gpu::cpu::CpuBackend;
use tc3r_gpu::gpu::{GpuBackend, GpuOptions};
use tc3r_gpu::Backend;
use tc3r_io::npy::Array;
use tc3r_model::checkpoint::{Config, Weights};
use tc3r_model::{read_null_context, Activations, LoadOptions, TrackModel, WeightsMode};
use tc3r_track::{track_clip, track_video, Clip, Extrinsics, RunOptions};
use tc3r_weights::{DType, TensorFile};

fn golden(case: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../tests/golden")
        .join(case)
}

fn clip_from(npz: &BTreeMap<String, Array>) -> Clip {
    Clip::from_arrays(npz, Extrinsics::WorldToCamera).unwrap()
}

/// Every floating-point tensor of a case's `expected.safetensors` (integer tensors, such as
/// tiny_long's `runs`, are metadata, not stages); one that cannot be read fails the test.
fn expected(case: &str) -> BTreeMap<String, Vec<f32>> {
    let f = TensorFile::open(golden(case).join("expected.safetensors")).unwrap();
    let names: Vec<String> = f.names().map(String::from).collect();
    let mut out = BTreeMap::new();
    for n in names {
        let t = f
            .tensor(&n)
            .unwrap_or_else(|e| panic!("{case}/expected.safetensors `{n}`: {e}"));
        if !matches!(t.dtype, DType::F16 | DType::BF16 | DType::F32 | DType::F64) {
            continue;
        }
        let v = t.to_f32_vec();
        out.insert(
            n.clone(),
            v.unwrap_or_else(|e| panic!("{case}/expected.safetensors `{n}`: {e}")),
        );
    }
    out
}

/// The bound every stage is held to: the golden ceiling is 1e-3 (README), the runtime reaches
/// about 3e-7, and bf16 weights move the outputs by about 1e-3, so 1e-5 tells a wrong dtype path
/// from a right one.
const TOL: f32 = 1e-5;

/// Two bounds per stage, both at [`TOL`]: the largest error against the largest value,
/// `max|a-b| / max|b|` (for visibility, a probability, `max|a-b|`: README tolerances), and the
/// normalized mean squared error `sum((a-b)^2) / sum(b^2) <= TOL^2`, in which every element
/// counts, the small ones included. Returns the first; both are printed.
fn check(name: &str, got: &[f32], want: &[f32]) -> Result<f32, String> {
    check_tol(name, got, want, TOL)
}

/// [`check`] with the bound `tol` for both measures (NMSE: `tol^2`).
fn check_tol(name: &str, got: &[f32], want: &[f32], tol: f32) -> Result<f32, String> {
    if got.len() != want.len() {
        return Err(format!("{name}: {} values, expected {}", got.len(), want.len()));
    }
    let diff = got.iter().zip(want).fold(0f32, |a, (x, y)| a.max((x - y).abs()));
    let absolute = name == "visibility";
    let err = if absolute {
        diff
    } else {
        diff / want.iter().fold(0f32, |a, b| a.max(b.abs())).max(1e-12)
    };
    let (num, den) = got.iter().zip(want).fold((0f64, 0f64), |(n, d), (&x, &y)| {
        let e = (x - y) as f64;
        (n + e * e, d + y as f64 * y as f64)
    });
    let nmse = if absolute {
        num / got.len().max(1) as f64
    } else {
        num / den.max(1e-300)
    };
    let nmse_tol = (tol as f64) * (tol as f64);
    if err.is_nan() || err > tol || nmse.is_nan() || nmse > nmse_tol {
        return Err(format!(
            "{name}: error {err:.3e} (bound {tol:e}), {} {nmse:.3e} (bound {nmse_tol:e})",
            if absolute { "MSE" } else { "NMSE" }
        ));
    }
    println!("    {name}: NMSE {nmse:.2e}");
    Ok(err)
}

fn load<B: Backend>(be: &B, case: &str) -> (TrackModel<B>, Config) {
    load_as(be, case, WeightsMode::Resident)
}

fn load_as<B: Backend>(be: &B, case: &str, mode: WeightsMode) -> (TrackModel<B>, Config) {
    load_with(be, case, mode, Activations::F32)
}

/// [`load_as`] with the DiT's activations stored as `act`.
fn load_with<B: Backend>(be: &B, case: &str, mode: WeightsMode, act: Activations) -> (TrackModel<B>, Config) {
    let cfg = Config::from_file(golden(case).join("config.json")).unwrap();
    let w = Weights::open(
        golden(case).join("base_dit.safetensors"),
        golden(case).join("trackcraft3r.safetensors"),
        Some(&cfg),
    )
    .unwrap();
    let nc = read_null_context(&golden(case).join("null_context.safetensors")).unwrap();
    let mut model = TrackModel::from_weights_with(be, &w, &LoadOptions::new(&nc, mode), &|_, _| {})
        .unwrap()
        .0;
    assert_eq!(model.dit.weights_mode(), mode);
    model.dit.set_activations(act);
    (model, cfg)
}

/// Streamed DiT blocks (uploaded one ahead, dropped after use) give the resident model's
/// tracks bit for bit, within a clip and across the clips of a long video, and the golden
/// stages.
fn streamed_is_resident<B: Backend>(be: &B, case: &str) {
    streamed_is_resident_with(be, case, Activations::F32)
}

/// [`streamed_is_resident`] with the DiT's activations stored as `act` (the golden outputs then
/// within [`f16_activation_tol`] for f16).
fn streamed_is_resident_with<B: Backend>(be: &B, case: &str, act: Activations) {
    let clip = clip_from(&tc3r_io::npz::read_npz(golden(case).join("input.npz")).unwrap());
    let runs = tc3r_track::interleaved_runs(clip.frames, 2);
    let run = |mode| {
        let (model, _) = load_with(be, case, mode, act);
        let one = track_clip(be, &model, &clip, &RunOptions::default()).unwrap();
        let long = track_video(be, &model, &clip, &runs, &RunOptions::default(), None).unwrap();
        (one, long)
    };
    let (resident, resident_long) = run(WeightsMode::Resident);
    let (streamed, streamed_long) = run(WeightsMode::Streamed);
    let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    for (what, r, s) in [
        ("track_map", &resident.track_map, &streamed.track_map),
        ("visibility", &resident.visibility, &streamed.visibility),
        ("long track_map", &resident_long.track_map, &streamed_long.track_map),
        ("long visibility", &resident_long.visibility, &streamed_long.visibility),
    ] {
        assert!(
            bits(r) == bits(s),
            "{} {case}: streamed {what} differs from resident",
            be.name()
        );
    }
    let exp = expected(case);
    let tol = |stage: &str| {
        if act == Activations::F16 {
            f16_activation_tol(stage)
        } else {
            TOL
        }
    };
    check_tol("track_map", &streamed.track_map, &exp["track_map"], tol("track_map")).unwrap();
    check_tol(
        "visibility",
        &streamed.visibility,
        &exp["visibility"],
        tol("visibility"),
    )
    .unwrap();
}

#[test]
fn streamed_weights_match_resident_bit_for_bit_gpu() {
    streamed_is_resident(&gpu(), "tiny");
    streamed_is_resident(&gpu(), "tiny_bf16");
}

#[test]
fn streamed_weights_match_resident_bit_for_bit_cpu_reference() {
    streamed_is_resident(&CpuBackend::new(), "tiny");
    streamed_is_resident(&CpuBackend::new(), "tiny_bf16");
}

fn tiny_all_stages<B: Backend>(be: &B, case: &str) {
    tiny_all_stages_tol(be, case, |_| TOL);
}

/// Every stage of `case` within `tol(stage name)`.
fn tiny_all_stages_tol<B: Backend>(be: &B, case: &str, tol: impl Fn(&str) -> f32) {
    tiny_all_stages_with(be, case, Activations::F32, tol)
}

/// [`tiny_all_stages_tol`] with the DiT's activations stored as `act`.
fn tiny_all_stages_with<B: Backend>(be: &B, case: &str, act: Activations, tol: impl Fn(&str) -> f32) {
    let (model, _) = load_with(be, case, WeightsMode::Resident, act);
    let clip = clip_from(&tc3r_io::npz::read_npz(golden(case).join("input.npz")).unwrap());
    let out = track_clip(
        be,
        &model,
        &clip,
        &RunOptions {
            capture_stages: true,
            ..Default::default()
        },
    )
    .unwrap();
    let exp = expected(case);
    let mut got = out.stages.clone();
    got.insert("track_map".into(), (vec![], out.track_map.clone()));
    got.insert("visibility".into(), (vec![], out.visibility.clone()));
    // Sparse queries: integer pixel (u, v) of frame 0 -> track_map[:, v, u].
    let uv = &exp["query_uv"];
    let (t, h, w) = (clip.frames, clip.height, clip.width);
    let m = uv.len() / 2;
    let mut q = vec![0f32; t * m * 3];
    for j in 0..t {
        for i in 0..m {
            let (u, v) = (uv[2 * i] as usize, uv[2 * i + 1] as usize);
            for c in 0..3 {
                q[(j * m + i) * 3 + c] = out.track_map[((j * h + v) * w + u) * 3 + c];
            }
        }
    }
    got.insert("query_tracks".into(), (vec![], q));
    let mut failures = vec![];
    for name in exp.keys().filter(|n| n.as_str() != "query_uv") {
        let Some((_, g)) = got.get(name) else {
            failures.push(format!("{name}: stage not produced"));
            continue;
        };
        match check_tol(name, g, &exp[name], tol(name)) {
            Ok(e) => println!("{:>14} {case} {name:22} {e:.2e}", be.name()),
            Err(e) => failures.push(e),
        }
    }
    assert!(failures.is_empty(), "{}: {failures:#?}", be.name());
}

fn tiny_long<B: Backend>(be: &B) {
    let (model, _) = load(be, "tiny_long");
    // The case's config.json gives the tracking settings: stride 2 and the runs it makes.
    let settings = tc3r_track::Settings::from_file(golden("tiny_long").join("config.json")).unwrap();
    assert_eq!(settings.interleave_stride, 2);
    let clip = clip_from(&tc3r_io::npz::read_npz(golden("tiny_long").join("input.npz")).unwrap());
    let runs = tc3r_track::interleaved_runs(clip.frames, settings.interleave_stride);
    assert_eq!(
        Some(&runs),
        settings.runs.as_ref(),
        "interleaved frame lists differ from the golden runs"
    );
    let out = track_video(be, &model, &clip, &runs, &RunOptions::default(), None).unwrap();
    let exp = expected("tiny_long");
    for (name, g) in [("track_map", &out.track_map), ("visibility", &out.visibility)] {
        let e = check(name, g, &exp[name]).unwrap();
        println!("{:>14} tiny_long {name:12} {e:.2e}", be.name());
    }
}

fn gpu() -> GpuBackend {
    GpuBackend::new(GpuOptions::default()).expect("a Vulkan adapter (lavapipe in CI)")
}

#[test]
fn tiny_every_stage_gpu() {
    tiny_all_stages(&gpu(), "tiny");
}

/// The GPU kernel family (GEMM, attention and convolution through workgroup-memory tiles), forced on this device, through every
/// golden stage, in f32 and bf16.
#[test]
fn tiny_every_stage_gpu_kernel_family() {
    use tc3r_gpu::gpu::KernelFamily;
    let be = GpuBackend::new(GpuOptions {
        kernels: KernelFamily::Gpu,
        ..Default::default()
    })
    .expect("a Vulkan adapter (lavapipe in CI)");
    assert_eq!(be.kernel_family(), KernelFamily::Gpu);
    tiny_all_stages(&be, "tiny");
    tiny_all_stages(&be, "tiny_bf16");
}

/// The stated bounds of f16 precision on the golden stages (both measures, as [`check`]): the
/// outputs (tracks, visibility) within 1e-3 (the golden README's f32 ceiling, f16's stated bound), the intermediate stages
/// within 1e-2 (the decoders' 40-odd convolutions in a row compound the rounding: measured at
/// most 4.5e-3, on delta_decoded, and 2.3e-4 / 3.2e-4 on the tracks / visibility, on lavapipe).
fn f16_stage_tol(stage: &str) -> f32 {
    match stage {
        "track_map" | "visibility" | "query_tracks" => 1e-3,
        _ => 1e-2,
    }
}

/// f16 precision (the GPU family with f16 operands), forced on this device, through every
/// golden stage in f32 and bf16, within [`f16_stage_tol`]; skipped, with a line saying so,
/// where the device lacks SHADER_F16 (the registry checks that f16 is refused there).
#[test]
fn tiny_every_stage_f16_precision() {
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
    assert_eq!(be.precision(), Precision::F16);
    tiny_all_stages_tol(&be, "tiny", f16_stage_tol);
    tiny_all_stages_tol(&be, "tiny_bf16", f16_stage_tol);
}

/// The stated bounds of f16 activation storage on the golden stages (both measures, as
/// [`check`]): the outputs within 3e-4, the intermediate stages within 3e-3. Each stored tensor
/// is rounded once to f16 (2^-11 relative) and the residual stream stays f32, so the errors do
/// not compound like f16 operands do: measured at most 4.5e-5 (tracks; NMSE 1.6e-8),
/// 9.3e-5 (visibility) and 8.8e-4 (delta_decoded) on lavapipe, on both kernel families
/// and the CPU reference.
fn f16_activation_tol(stage: &str) -> f32 {
    match stage {
        "track_map" | "visibility" | "query_tracks" => 3e-4,
        _ => 3e-3,
    }
}

/// f16 activation storage (the DiT blocks' activations but the residual stream as f16, computed in
/// f32) through every golden stage, f32 and bf16 models, within [`f16_activation_tol`]: on this
/// device's own kernels, on the GPU family, and on the CPU reference (which rounds the same
/// tensors the same way).
#[test]
fn tiny_every_stage_f16_activations() {
    use tc3r_gpu::gpu::KernelFamily;
    let family = GpuBackend::new(GpuOptions {
        kernels: KernelFamily::Gpu,
        ..Default::default()
    })
    .expect("a Vulkan adapter (lavapipe in CI)");
    // One backend of each kind for both cases: each compiles its pipelines once (on lavapipe,
    // creating them was 40% of this test's time).
    let (device, cpu) = (gpu(), CpuBackend::new());
    for case in ["tiny", "tiny_bf16"] {
        tiny_all_stages_with(&device, case, Activations::F16, f16_activation_tol);
        tiny_all_stages_with(&family, case, Activations::F16, f16_activation_tol);
        tiny_all_stages_with(&cpu, case, Activations::F16, f16_activation_tol);
    }
}

/// Streamed weights with f16 activations: bit for bit the resident run with f16 activations,
/// on the device and on the CPU reference.
#[test]
fn streamed_weights_match_resident_bit_for_bit_f16_activations() {
    streamed_is_resident_with(&gpu(), "tiny", Activations::F16);
    streamed_is_resident_with(&CpuBackend::new(), "tiny_bf16", Activations::F16);
}

#[test]
fn tiny_every_stage_cpu_reference() {
    tiny_all_stages(&CpuBackend::new(), "tiny");
}

/// golden/tiny with every tensor of its model files and null context stored in bf16, as the
/// released files are (tests/golden/tiny_bf16, made by scripts/make_bf16_golden.py).
#[test]
fn tiny_bf16_every_stage_gpu() {
    tiny_all_stages(&gpu(), "tiny_bf16");
}

#[test]
fn tiny_bf16_every_stage_cpu_reference() {
    tiny_all_stages(&CpuBackend::new(), "tiny_bf16");
}

#[test]
fn tiny_long_interleaved_gpu() {
    tiny_long(&gpu());
}

#[test]
fn tiny_long_interleaved_cpu_reference() {
    tiny_long(&CpuBackend::new());
}

#[test]
fn diffusers_layout_gives_the_same_output() {
    let be = gpu();
    let cfg = Config::from_file(golden("tiny").join("config.json")).unwrap();
    let w = Weights::open(
        golden("tiny").join("base_dit_diffusers.safetensors"),
        golden("tiny").join("trackcraft3r.safetensors"),
        Some(&cfg),
    )
    .unwrap();
    let nc = read_null_context(&golden("tiny").join("null_context.safetensors")).unwrap();
    let model = TrackModel::from_weights(&be, &w, &nc).unwrap();
    let clip = clip_from(&tc3r_io::npz::read_npz(golden("tiny").join("input.npz")).unwrap());
    let out = track_clip(&be, &model, &clip, &RunOptions::default()).unwrap();
    let exp = expected("tiny");
    check("track_map", &out.track_map, &exp["track_map"]).unwrap();
    check("visibility", &out.visibility, &exp["visibility"]).unwrap();
}

/// The golden tiny model at the default 480 x 832 (its clip resized) under a binding window of
/// 2 MiB: its token tensors (4 frames: 12480 tokens x 48 f32 = 2.4 MB, split by rows, keys
/// split in self-attention), FFN (chunked at the window) and VAE feature maps (8 to 32 channels
/// of up to 480 x 832 f32 per frame, 1.6 MB a channel: channel slabs) exceed the window, so the
/// ops split their dispatches; the result matches the unsplit run (max abs 1.6e-5 on the
/// track map, 1.2e-6 relative on visibility). Ignored in CI: both runs take about 10 minutes
/// on a 2-core lavapipe machine (`cargo test -p tc3r-track --test integration -- --ignored golden::`); the
/// split paths run in CI through `ops_registry_split` and the memory test's small window.
#[test]
#[ignore = "about 10 minutes on lavapipe; run with --ignored"]
fn tiny_at_default_resolution_under_a_small_binding_window() {
    use tc3r_track::resize::{plan, resize_depth, resize_intrinsics, resize_rgb, ResizeMode};
    const FRAMES: usize = 4;
    const WINDOW: u64 = 2 << 20;
    let t0 = std::time::Instant::now();
    let cfg = Config::from_file(golden("tiny").join("config.json")).unwrap();
    let w = Weights::open(
        golden("tiny").join("base_dit.safetensors"),
        golden("tiny").join("trackcraft3r.safetensors"),
        Some(&cfg),
    )
    .unwrap();
    let nc = read_null_context(&golden("tiny").join("null_context.safetensors")).unwrap();
    let src = clip_from(&tc3r_io::npz::read_npz(golden("tiny").join("input.npz")).unwrap());
    let t = FRAMES.min(src.frames);
    let (h, wd) = (480, 832);
    let p = plan(src.height, src.width, h, wd, ResizeMode::Stretch);
    let hw = src.height * src.width;
    let clip = Clip {
        rgb: resize_rgb(&src.rgb[..t * hw * 3], t, &p),
        depth: resize_depth(&src.depth[..t * hw], t, &p),
        intrinsics: resize_intrinsics(src.intrinsics, &p),
        w2c: src.w2c[..t].to_vec(),
        frames: t,
        height: h,
        width: wd,
        warnings: Vec::new(),
    };
    let run = |be: &GpuBackend| {
        let model = TrackModel::from_weights(be, &w, &nc).unwrap();
        track_clip(be, &model, &clip, &RunOptions::default()).unwrap()
    };
    let whole = run(&gpu());
    let be = gpu().with_binding_limit(WINDOW);
    assert_eq!(be.max_binding_bytes(), WINDOW);
    let tokens = 2 * t * (h / 16) * (wd / 16);
    assert!(
        (tokens * 48 * 4) as u64 > WINDOW && cfg.dit.dim == Some(48),
        "token tensor fits the window"
    );
    let split = run(&be);
    for (name, a, b) in [
        ("track_map", &split.track_map, &whole.track_map),
        ("visibility", &split.visibility, &whole.visibility),
    ] {
        assert_eq!(a.len(), b.len());
        let (mut abs, mut scale) = (0f32, 0f32);
        for (x, y) in a.iter().zip(b.iter()) {
            abs = abs.max((x - y).abs());
            scale = scale.max(y.abs());
        }
        let rel = abs / scale.max(1e-12);
        println!("{name}: split vs unsplit max abs {abs:.3e}, rel to max {rel:.3e}");
        assert!(
            abs.is_finite() && rel <= 1e-4,
            "{name} differs by {abs} ({rel} relative)"
        );
    }
    println!("{t} frames at {h}x{wd}, both runs: {:.1} s", t0.elapsed().as_secs_f64());
}
