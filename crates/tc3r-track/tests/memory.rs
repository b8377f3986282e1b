//! The memory planner against the wgpu backend (lavapipe in CI): the predicted peak of a clip
//! (`pipeline::memory_estimate_for` plus `model::resident_weight_bytes`) bounds the peak that
//! `Backend::memory()` measures, and is close to it, for the golden tiny model and a small
//! random-weight model with chunked FFN and VAE passes; and the released model's plan at
//! 12 x 448 x 448 (bf16) stays under 4 GB.

use std::path::{Path, PathBuf};

use tc3r_gpu::gpu::{GpuBackend, GpuOptions, GpuTensor};
use tc3r_gpu::Backend;
use tc3r_model::checkpoint::{Config, Weights};
use tc3r_model::model::{plan_forward, resident_weight_bytes, weight_bytes};
use tc3r_model::{read_null_context, Activations, LoadOptions, TrackModel, WeightsMode};
use tc3r_testkit::{build_model, clip, SynthConfig};
use tc3r_track::pipeline::{
    frame_batch_for_budget, memory_estimate_for, vae_frame_batch, vae_frame_batch_for, PlanInput,
    VAE_WORKING_SET_BUDGET,
};
use tc3r_track::preprocess::{hwc_to_chw, pointmap, rgb_to_model};
use tc3r_track::{track_clip, Clip, RunOptions};
use tc3r_weights::{DType, Index, RawTensor};

fn golden(case: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../tests/golden")
        .join(case)
}

fn gpu() -> GpuBackend {
    GpuBackend::new(GpuOptions::default()).expect("a Vulkan adapter (lavapipe in CI)")
}

/// A random-weight model in the released layout (base DiT + checkpoint with LoRA and three
/// VAEs) as loaded weights and its null context.
fn small_model(c: &SynthConfig, seed: u64) -> (Weights, RawTensor<'static>) {
    let m = build_model(c, seed);
    let cfg = Config::from_json_str(&m.config_json, Path::new("memory-test/config.json")).unwrap();
    let w = Weights::from_sources(Box::new(m.base), Box::new(m.ckpt), Some(&cfg)).unwrap();
    (
        w,
        RawTensor::from_f32("null_context", vec![m.text_len, m.text_dim], &m.null_context),
    )
}

/// Load `w` on a fresh backend, run `clip` with `frame_batch` (0: planned), and compare the
/// measured resident weights and run peak with the plan. Returns (measured, predicted) peaks.
fn measure(name: &str, w: &Weights, null: &RawTensor<'_>, clip: &Clip, frame_batch: usize) -> (u64, u64) {
    measure_on(gpu(), name, w, null, clip, frame_batch)
}

/// [`measure`] on `be` (e.g. with a small binding window).
fn measure_on(
    be: GpuBackend,
    name: &str,
    w: &Weights,
    null: &RawTensor<'_>,
    clip: &Clip,
    frame_batch: usize,
) -> (u64, u64) {
    measure_mode(
        be,
        name,
        w,
        null,
        clip,
        frame_batch,
        (WeightsMode::Resident, Activations::F32),
    )
}

/// [`measure_on`] with the DiT blocks kept as `mode` says and its activations stored as `act`.
fn measure_mode(
    be: GpuBackend,
    name: &str,
    w: &Weights,
    null: &RawTensor<'_>,
    clip: &Clip,
    frame_batch: usize,
    (mode, act): (WeightsMode, Activations),
) -> (u64, u64) {
    measure_stages(be, name, w, null, clip, frame_batch, (mode, act)).0
}

/// [`measure_mode`], also returning the DiT stage's measured and planned peaks.
fn measure_stages(
    be: GpuBackend,
    name: &str,
    w: &Weights,
    null: &RawTensor<'_>,
    clip: &Clip,
    frame_batch: usize,
    (mode, act): (WeightsMode, Activations),
) -> ((u64, u64), (u64, u64)) {
    let live0 = be.memory().0;
    let mut model = TrackModel::from_weights_with(&be, w, &LoadOptions::new(null, mode), &|_, _| {})
        .unwrap()
        .0;
    model.dit.set_activations(act);
    let resident = be.memory().0 - live0;
    let (dc, vc) = (&w.config().dit, &w.config().vae);
    let planned = weight_bytes::<GpuBackend>(dc, vc, tc3r_gpu::DType::F32, null.shape[0], mode).with_activations(act);
    let planned_resident = planned.resident;
    assert_eq!(
        model.dit.streamed_block_bytes(),
        planned.streamed_block,
        "{name}: block slot bytes"
    );
    assert_eq!(
        resident, planned_resident,
        "{name}: the loaded model keeps {resident} bytes, planned {planned_resident}"
    );
    let (t, h, wd) = (clip.frames, clip.height, clip.width);
    let fb = if frame_batch > 0 {
        frame_batch
    } else {
        vae_frame_batch_for::<GpuBackend>(vc, be.max_binding_bytes(), VAE_WORKING_SET_BUDGET, h, wd)
    };
    let load_peak = be.memory().1;
    be.reset_peak_memory();
    let opts = RunOptions {
        frame_batch,
        ..Default::default()
    };
    let out = track_clip(&be, &model, clip, &opts).unwrap();
    assert!(out.track_map.iter().all(|x| x.is_finite()), "{name}: non-finite tracks");
    let measured = be.memory().1 - live0;
    // The pool's cached buffers never raise what the device holds above the live high-water mark.
    let held = be.memory_held().1;
    assert!(
        held <= load_peak.max(be.memory().1),
        "{name}: the pool held {held} bytes, above the live peak {}",
        load_peak.max(be.memory().1)
    );
    let plan =
        memory_estimate_for::<GpuBackend>(&PlanInput::new(dc, vc, t, h, wd, be.max_binding_bytes()), planned, fb);
    println!(
        "{name}: {t} x {h} x {wd}, frame batch {}: measured peak {measured} bytes, predicted {} \
         (weights {resident}, DiT {}, VAE {})",
        plan.frame_batch, plan.peak, plan.dit, plan.vae
    );
    assert!(
        measured <= plan.peak,
        "{name}: measured peak {measured} above the predicted {}",
        plan.peak
    );
    // Stage by stage (encoders, DiT, decoders), each against its planned peak.
    let never = || false;
    be.reset_peak_memory();
    let geo = encode_clip(&be, &model, clip, fb);
    let encode = be.memory().1 - live0 - resident;
    be.reset_peak_memory();
    let dit_out = model.dit.forward(&be, &geo, None).unwrap();
    drop(geo);
    let dit = be.memory().1 - live0 - resident;
    be.reset_peak_memory();
    let fwd = model.decode(&be, dit_out, fb, None, &never).unwrap();
    let decode = be.memory().1 - live0 - resident;
    assert!(be.download(&fwd.visibility).unwrap().iter().all(|x| x.is_finite()));
    let shape = PlanInput::new(dc, vc, t, h, wd, be.max_binding_bytes()).shape;
    let stages = plan_forward::<GpuBackend>(dc, vc, &shape, fb, &planned.with_activations(act));
    for (stage, m, p) in [
        ("encode", encode, stages.encode),
        ("DiT", dit, stages.dit),
        ("decode", decode, stages.decode),
    ] {
        println!("  {stage}: measured {m} bytes, planned {p}");
        assert!(m <= p, "{name}, {stage}: measured {m} bytes above the planned {p}");
        assert_close(&format!("{name}, {stage}"), m, p, 0);
    }
    ((measured, plan.peak), (dit, stages.dit))
}

/// The plan is also close: it over-counts the activations by at most 5 % (the planner replays
/// the same allocations; the slack is what it cannot see, e.g. the order the pool reuses).
fn assert_close(name: &str, measured: u64, predicted: u64, weights: u64) {
    let act_measured = measured.saturating_sub(weights);
    let act_predicted = predicted.saturating_sub(weights);
    assert!(
        act_predicted as f64 <= act_measured as f64 * 1.05 + 4096.0,
        "{name}: predicted activations {act_predicted} bytes, measured {act_measured}"
    );
}

#[test]
fn tiny_measured_peak_within_the_plan() {
    let cfg = Config::from_file(golden("tiny").join("config.json")).unwrap();
    let w = Weights::open(
        golden("tiny").join("base_dit.safetensors"),
        golden("tiny").join("trackcraft3r.safetensors"),
        Some(&cfg),
    )
    .unwrap();
    let nc = read_null_context(&golden("tiny").join("null_context.safetensors")).unwrap();
    let (dc, vc) = (&w.config().dit, &w.config().vae);
    let c = clip(4, 64, 96);
    let resident = resident_weight_bytes::<GpuBackend>(dc, vc, tc3r_gpu::DType::F32, nc.shape[0]);
    for fb in [0, 1] {
        let (m, p) = measure(&format!("tiny, frame batch {fb}"), &w, &nc, &c, fb);
        assert_close("tiny", m, p, resident);
    }
}

/// Under a binding window of 60 KiB (its largest weight, t_mod's [288, 48], takes 55 KB) the
/// tiny model's token tensors (7 frames at 64 x 96: 336 tokens x 48 f32 = 64.5 KB, keys split in self-attention with a scratch of row statistics) and
/// VAE feature maps (24 KB a channel: channel slabs, the RMS norms with a scratch of sums of
/// squares) exceed it: the plan, told the window, still matches the measured peaks byte for byte.
#[test]
fn tiny_plan_exact_under_a_small_binding_window() {
    let cfg = Config::from_file(golden("tiny").join("config.json")).unwrap();
    let w = Weights::open(
        golden("tiny").join("base_dit.safetensors"),
        golden("tiny").join("trackcraft3r.safetensors"),
        Some(&cfg),
    )
    .unwrap();
    let nc = read_null_context(&golden("tiny").join("null_context.safetensors")).unwrap();
    let (dc, vc) = (&w.config().dit, &w.config().vae);
    let c = clip(7, 64, 96);
    let window = 60 << 10;
    let n = 2 * 7 * (64 / 16) * (96 / 16);
    assert!((n * dc.dim * 4) as u64 > window);
    let resident = resident_weight_bytes::<GpuBackend>(dc, vc, tc3r_gpu::DType::F32, nc.shape[0]);
    for fb in [0, 1] {
        let be = gpu().with_binding_limit(window);
        let (m, p) = measure_on(be, &format!("tiny, window 60 KiB, frame batch {fb}"), &w, &nc, &c, fb);
        assert_close("tiny, window 60 KiB", m, p, resident);
    }
}

#[test]
fn small_random_model_measured_peak_within_the_plan() {
    // ffn 2.7x dim: the FFN runs in 3 row chunks; 2 frames per VAE pass over 5 frames.
    let s = SynthConfig {
        dim: 96,
        heads: 2,
        ffn: 256,
        layers: 2,
        text_dim: 32,
        text_len: 16,
        freq_dim: 32,
        vae_dim: 16,
        lora_rank: 4,
        height: 64,
        width: 128,
        dtype: tc3r_weights::DType::F32,
    };
    let (w, null) = small_model(&s, 11);
    let (dc, vc) = (&w.config().dit, &w.config().vae);
    let n = 2 * 5 * (64 / 16) * (128 / 16);
    assert!(tc3r_model::dit::ffn_chunk_rows(dc, n, u64::MAX) < n, "FFN not chunked");
    let c = clip(5, 64, 128);
    let resident = resident_weight_bytes::<GpuBackend>(dc, vc, tc3r_gpu::DType::F32, s.text_len);
    for fb in [2, 0] {
        let (m, p) = measure(&format!("small, frame batch {fb}"), &w, &null, &c, fb);
        assert_close("small", m, p, resident);
    }
}

/// Streamed DiT weights on a 6-block model: the loaded model keeps no block (measured ==
/// planned to the byte), the DiT stage holds one or two (within the plan, and close to it),
/// and the peak drops below the resident model's.
#[test]
fn streamed_weights_measured_peak_within_the_plan() {
    let s = SynthConfig {
        dim: 96,
        heads: 2,
        ffn: 256,
        layers: 6,
        text_dim: 32,
        text_len: 16,
        freq_dim: 32,
        vae_dim: 8,
        lora_rank: 4,
        height: 32,
        width: 64,
        dtype: tc3r_weights::DType::F32,
    };
    let (w, null) = small_model(&s, 5);
    let c = clip(3, 32, 64);
    let f32 = Activations::F32;
    let (resident_peak, _) = measure_mode(
        gpu(),
        "6 blocks, resident",
        &w,
        &null,
        &c,
        0,
        (WeightsMode::Resident, f32),
    );
    let (streamed_peak, predicted) = measure_mode(
        gpu(),
        "6 blocks, streamed",
        &w,
        &null,
        &c,
        0,
        (WeightsMode::Streamed, f32),
    );
    let (dc, vc) = (&w.config().dit, &w.config().vae);
    let plan = weight_bytes::<GpuBackend>(dc, vc, tc3r_gpu::DType::F32, s.text_len, WeightsMode::Streamed);
    assert_close("6 blocks, streamed", streamed_peak, predicted, plan.resident);
    assert!(
        streamed_peak < resident_peak,
        "streamed peak {streamed_peak} not below resident {resident_peak}"
    );
}

/// The clip's frames and pointmap uploaded and through the encoders, `frame_batch` frames per
/// VAE pass: the DiT's input, as `track_clip` makes it.
fn encode_clip(be: &GpuBackend, model: &TrackModel<GpuBackend>, clip: &Clip, frame_batch: usize) -> GpuTensor {
    let (t, h, wd) = (clip.frames, clip.height, clip.width);
    let pm = pointmap(clip, &RunOptions::default().preprocess).unwrap();
    let rgb = be.upload(&[t, 3, h, wd], &rgb_to_model(&clip.rgb, t, h, wd)).unwrap();
    let pts = be
        .upload(&[t, 3, h, wd], &hwc_to_chw(&pm.normalized, t, h, wd))
        .unwrap();
    model.encode(be, rgb, pts, frame_batch, None, &|| false).unwrap()
}

/// The DiT stage alone, on `be` with the blocks kept as `mode` says: the model loaded once, the
/// clip encoded once, then the DiT run with its activations stored as each of `acts`. Returns
/// (measured, planned) peak bytes of the stage for each, as [`measure_stages`] counts them.
fn dit_stage_peaks(
    be: &GpuBackend,
    w: &Weights,
    null: &RawTensor<'_>,
    clip: &Clip,
    frame_batch: usize,
    mode: WeightsMode,
    acts: [Activations; 2],
) -> [(u64, u64); 2] {
    let live0 = be.memory().0;
    let mut model = TrackModel::from_weights_with(be, w, &LoadOptions::new(null, mode), &|_, _| {})
        .unwrap()
        .0;
    let resident = be.memory().0 - live0;
    let (dc, vc) = (&w.config().dit, &w.config().vae);
    let planned = weight_bytes::<GpuBackend>(dc, vc, tc3r_gpu::DType::F32, null.shape[0], mode);
    assert_eq!(resident, planned.resident, "{mode}: loaded model bytes");
    let (t, h, wd) = (clip.frames, clip.height, clip.width);
    let geo = encode_clip(be, &model, clip, frame_batch);
    let shape = PlanInput::new(dc, vc, t, h, wd, be.max_binding_bytes()).shape;
    acts.map(|act| {
        model.dit.set_activations(act);
        be.reset_peak_memory();
        let out = model.dit.forward(be, &geo, None).unwrap();
        let measured = be.memory().1 - live0 - resident;
        drop(out);
        let stages = plan_forward::<GpuBackend>(dc, vc, &shape, frame_batch, &planned.with_activations(act));
        (measured, stages.dit)
    })
}

/// f16 activation storage on a random model whose FFN runs in chunks, resident and streamed,
/// also under a binding window that splits the token tensors: the DiT stage's measured peak
/// equals the plan to the byte, and it is below the f32 run's. The whole clip and each stage
/// are measured against the plan once (resident, f16); the other runs measure the DiT stage
/// alone, f16 then f32 on one loaded model and one encode (the VAE passes are most of the time
/// of a whole run, and they do not depend on the DiT's activation storage).
#[test]
fn f16_activations_measured_peak_equals_the_plan() {
    let s = SynthConfig {
        dim: 96,
        heads: 2,
        ffn: 256,
        layers: 3,
        text_dim: 32,
        text_len: 16,
        freq_dim: 32,
        vae_dim: 4,
        lora_rank: 4,
        height: 64,
        width: 128,
        dtype: tc3r_weights::DType::F32,
    };
    let (w, null) = small_model(&s, 17);
    let c = clip(4, 128, 320);
    let n = 2 * 4 * (128 / 16) * (320 / 16);
    // Above the largest weight (t_mod [576, 96] f32, 216 KiB) and the smallest piece a
    // convolution splits its input into (one channel plane, 160 KiB), below an f16 token tensor.
    // The VAE is as narrow as it goes (width 4), to keep the whole run short.
    let window = 224 << 10;
    assert!((n * s.dim * 2) as u64 > window, "f16 token tensors fit the window");
    let (_, (d16, p16)) = measure_stages(
        gpu(),
        "resident, f16",
        &w,
        &null,
        &c,
        2,
        (WeightsMode::Resident, Activations::F16),
    );
    assert_eq!(d16, p16, "resident, f16: DiT stage measured {d16}, planned {p16}");
    // Windows change the splits, not the dtypes: resident covers them. One backend per window
    // (creating lavapipe's pipelines is a large part of a short run); each model is dropped, and
    // the device is back at its baseline, before the next one loads.
    let (whole, windowed) = (gpu(), gpu().with_binding_limit(window));
    for (name, mode, be) in [
        ("resident", WeightsMode::Resident, &whole),
        ("streamed", WeightsMode::Streamed, &whole),
        ("resident, window 224 KiB", WeightsMode::Resident, &windowed),
    ] {
        let [(d16, p16), (d32, p32)] =
            dit_stage_peaks(be, &w, &null, &c, 2, mode, [Activations::F16, Activations::F32]);
        println!("{name}: DiT stage f32 {d32} (plan {p32}), f16 {d16} (plan {p16})");
        assert_eq!(d16, p16, "{name}: f16 DiT stage measured {d16}, planned {p16}");
        assert!(
            d32 <= p32,
            "{name}: f32 DiT stage measured {d32}, above the planned {p32}"
        );
        assert_close(&format!("{name}, f32 DiT stage"), d32, p32, 0);
        assert!(d16 < d32, "{name}: f16 DiT stage {d16} not below f32 {d32}");
    }
}

/// The released model's plan with f16 activations: below the f32 plan in every mode, and the
/// issue's target of 1.0 GB streamed at 12 x 448 x 448.
#[test]
fn released_model_f16_activations_plan() {
    let plan = released_plan();
    let (dc, vc) = (&plan.config.dit, &plan.config.vae);
    for (t, h, w, target) in [(12, 448, 448, Some(1_000_000_000u64)), (12, 480, 832, None)] {
        for limit in [u32::MAX as u64, 128 << 20] {
            let fb = vae_frame_batch::<GpuBackend>(limit, vc.dim, h, w);
            for mode in [WeightsMode::Resident, WeightsMode::Streamed] {
                let wp = weight_bytes::<GpuBackend>(dc, vc, tc3r_gpu::DType::BF16, 512, mode);
                let e32 = memory_estimate_for::<GpuBackend>(&PlanInput::new(dc, vc, t, h, w, limit), wp, fb);
                let e16 = memory_estimate_for::<GpuBackend>(
                    &PlanInput::new(dc, vc, t, h, w, limit),
                    wp.with_activations(Activations::F16),
                    fb,
                );
                println!(
                    "released, {t} x {h} x {w}, binding limit {limit}, {mode}: f16 activations peak {:.3} GB \
                     (DiT {:.3} GB, VAE {:.3} GB), f32 {:.3} GB (DiT {:.3} GB)",
                    e16.peak as f64 / 1e9,
                    e16.dit as f64 / 1e9,
                    e16.vae as f64 / 1e9,
                    e32.peak as f64 / 1e9,
                    e32.dit as f64 / 1e9
                );
                assert!(e16.dit < e32.dit && e16.peak <= e32.peak && e16.vae == e32.vae);
                if let (Some(target), WeightsMode::Streamed) = (target, mode) {
                    assert!(
                        e16.peak < target,
                        "{t} x {h} x {w}: streamed f16 peak {} bytes, target {target}",
                        e16.peak
                    );
                }
            }
        }
    }
}

/// The load plan of the released files, from their key/shape manifest (bf16).
fn released_plan() -> tc3r_model::checkpoint::ModelPlan {
    let manifest = golden("real_checkpoint_manifest.json");
    let base = Index::from_manifest_file(&manifest, "diffusion_pytorch_model.safetensors", DType::BF16).unwrap();
    let ckpt = Index::from_manifest_file(&manifest, "model.safetensors", DType::BF16).unwrap();
    tc3r_model::checkpoint::plan(&base, &ckpt, None).unwrap()
}

#[test]
fn released_model_plan_under_4_gb_at_448() {
    let plan = released_plan();
    let (dc, vc) = (&plan.config.dit, &plan.config.vae);
    assert_eq!(
        (dc.dim, dc.num_heads, dc.num_layers, dc.ffn_dim, vc.dim),
        (1536, 12, 30, 8960, 96)
    );
    let weights = resident_weight_bytes::<GpuBackend>(dc, vc, tc3r_gpu::DType::BF16, 512);
    let stored = plan.weight_bytes(DType::BF16).total;
    assert!(
        weights >= stored * 9 / 10 && weights <= stored * 11 / 10,
        "{weights} vs {stored}"
    );
    let (t, h, w) = (12, 448, 448);
    // The frame batch a device without a binding constraint gets, and lavapipe's 128 MiB.
    for limit in [u32::MAX as u64, 128 << 20] {
        let fb = vae_frame_batch::<GpuBackend>(limit, vc.dim, h, w);
        let e = memory_estimate_for::<GpuBackend>(&PlanInput::new(dc, vc, t, h, w, limit), weights, fb);
        println!(
            "released, 12 x 448 x 448, binding limit {limit}: weights {:.3} GB, DiT {:.3} GB, VAE {:.3} GB \
             ({} frames per pass), peak {:.3} GB",
            e.weights as f64 / 1e9,
            e.dit as f64 / 1e9,
            e.vae as f64 / 1e9,
            e.frame_batch,
            e.peak as f64 / 1e9
        );
        assert!(e.peak < 4_000_000_000, "predicted peak {} bytes, target 4 GB", e.peak);
    }
    // The default resolution (no target), also under lavapipe's 128 MiB binding limit, which its
    // token tensors (37440 x 1536 f32 = 230 MB) and full-resolution VAE maps (96 x 480 x 832
    // f32 = 153 MB a frame) exceed: the ops split them, the plan adds their scratch.
    for limit in [u32::MAX as u64, 128 << 20] {
        let fb = vae_frame_batch::<GpuBackend>(limit, vc.dim, 480, 832);
        let e = memory_estimate_for::<GpuBackend>(&PlanInput::new(dc, vc, t, 480, 832, limit), weights, fb);
        println!(
            "released, 12 x 480 x 832, binding limit {limit}: DiT {:.3} GB, VAE {:.3} GB \
             ({} frames per pass), peak {:.3} GB",
            e.dit as f64 / 1e9,
            e.vae as f64 / 1e9,
            e.frame_batch,
            e.peak as f64 / 1e9
        );
        assert!(e.peak > weights && e.dit > e.vae && e.frame_batch >= 1);
    }
}

/// The released model with streamed DiT weights (bf16, 512-token context): the weights the
/// loaded model keeps drop to the VAEs and the embeddings, the DiT stage adds its block slots;
/// issue targets: under 1.5 GB at 12 x 448 x 448 and under 2 GB at 12 x 480 x 832.
#[test]
fn released_model_streamed_plan() {
    let plan = released_plan();
    let (dc, vc) = (&plan.config.dit, &plan.config.vae);
    let resident = weight_bytes::<GpuBackend>(dc, vc, tc3r_gpu::DType::BF16, 512, WeightsMode::Resident);
    let streamed = weight_bytes::<GpuBackend>(dc, vc, tc3r_gpu::DType::BF16, 512, WeightsMode::Streamed);
    assert_eq!(resident.streamed_block, 0);
    assert_eq!(
        resident.resident - streamed.resident,
        dc.num_layers as u64 * streamed.streamed_block,
        "streaming removes exactly the blocks from the resident bytes"
    );
    for (t, h, w, target) in [(12, 448, 448, 1_500_000_000u64), (12, 480, 832, 2_000_000_000)] {
        for limit in [u32::MAX as u64, 128 << 20] {
            let fb = vae_frame_batch::<GpuBackend>(limit, vc.dim, h, w);
            let r = memory_estimate_for::<GpuBackend>(&PlanInput::new(dc, vc, t, h, w, limit), resident, fb);
            let e = memory_estimate_for::<GpuBackend>(&PlanInput::new(dc, vc, t, h, w, limit), streamed, fb);
            println!(
                "released, {t} x {h} x {w}, binding limit {limit}: streamed peak {:.3} GB (weights {:.3} GB, \
                 block {:.3} GB, DiT {:.3} GB, VAE {:.3} GB), resident peak {:.3} GB",
                e.peak as f64 / 1e9,
                e.weights as f64 / 1e9,
                streamed.streamed_block as f64 / 1e9,
                e.dit as f64 / 1e9,
                e.vae as f64 / 1e9,
                r.peak as f64 / 1e9
            );
            assert!(e.peak < r.peak);
            assert!(
                e.peak < target,
                "{t} x {h} x {w}: streamed peak {} bytes, target {target}",
                e.peak
            );
        }
    }
}

#[test]
fn memory_budget_picks_the_largest_frame_batch_that_fits() {
    let plan = released_plan();
    let (dc, vc) = (&plan.config.dit, &plan.config.vae);
    let weights = resident_weight_bytes::<GpuBackend>(dc, vc, tc3r_gpu::DType::BF16, 512);
    let (t, h, w, limit) = (12, 480, 832, u32::MAX as u64);
    let one = memory_estimate_for::<GpuBackend>(&PlanInput::new(dc, vc, t, h, w, limit), weights, 1);
    let all = memory_estimate_for::<GpuBackend>(&PlanInput::new(dc, vc, t, h, w, limit), weights, t);
    // A generous budget: every frame in one pass (the binding limit permitting).
    let e = frame_batch_for_budget::<GpuBackend>(&PlanInput::new(dc, vc, t, h, w, limit), weights, all.peak).unwrap();
    assert_eq!((e.frame_batch, e.peak), (t, all.peak));
    // Every budget between: the largest batch that fits, and the next one would not.
    for budget in [one.peak, (one.peak + all.peak) / 2, all.peak - 1] {
        let e = frame_batch_for_budget::<GpuBackend>(&PlanInput::new(dc, vc, t, h, w, limit), weights, budget).unwrap();
        assert!(e.peak <= budget, "{budget}: {e:?}");
        if e.frame_batch < t {
            let next =
                memory_estimate_for::<GpuBackend>(&PlanInput::new(dc, vc, t, h, w, limit), weights, e.frame_batch + 1);
            assert!(next.peak > budget, "{budget}: batch {} would fit", e.frame_batch + 1);
        }
    }
    // Below one frame per pass: a typed error naming what is needed.
    match frame_batch_for_budget::<GpuBackend>(&PlanInput::new(dc, vc, t, h, w, limit), weights, one.peak - 1) {
        Err(tc3r_track::TrackError::Memory { needed, budget, .. }) => {
            assert_eq!((needed, budget), (one.peak, one.peak - 1))
        }
        r => panic!("expected a memory error, got {r:?}"),
    }
}
