//! End-to-end runs: time per stage (load + LoRA merge, preprocess, encode, DiT, decode) and
//! peak GPU tensor memory, with the memory planner's prediction; the long-video scaling run;
//! the PyTorch reference on the same case.

use std::path::Path;
use std::process::Command;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

use anyhow::{bail, Context, Result};
use serde_json::{json, Value};
use tc3r_gpu::gpu::{GpuBackend, Work};
use tc3r_gpu::Backend;
use tc3r_model::checkpoint::Weights;
use tc3r_model::model::{resident_weight_bytes, weight_bytes};
use tc3r_model::{Activations, LoadOptions, TrackModel, WeightsMode};
use tc3r_track::pipeline::{
    memory_estimate_for, vae_frame_batch, vae_frame_batch_for, MemoryEstimate, PlanInput, RunOptions,
    VAE_WORKING_SET_BUDGET,
};
use tc3r_track::preprocess::{hwc_to_chw, pointmap, rgb_to_model, PreprocessConfig};
use tc3r_track::{auto_stride, interleaved_runs, track_video};
use tc3r_track::{Clip, Settings};
use tc3r_weights::DType;
use tc3r_weights::RawTensor;

pub fn plan_json(e: &MemoryEstimate) -> Value {
    json!({"weights_bytes": e.weights, "dit_activation_bytes": e.dit, "vae_activation_bytes": e.vae,
           "frame_batch": e.frame_batch, "peak_bytes": e.peak})
}

#[allow(dead_code)]
/// The peak the released model must stay under at 12 x 448 x 448 (the paper reports 7.63 GB).
pub const RELEASED_TARGET_BYTES: u64 = 4_000_000_000;

/// The released model's memory plan from the checkpoint manifest (bf16 weights, the 512-token
/// null context) for `t` frames at `h` x `w`, on a device whose binding limit is not the
/// constraint: the JSON of the report's `released_model_plan` and its one-line summary
/// (weights, DiT and VAE activations, frame batch, predicted peak against the 4 GB target).
pub fn released_model_plan(manifest: &Path, t: usize, h: usize, w: usize) -> Result<(Value, String)> {
    use tc3r_weights::Index;
    let base = Index::from_manifest_file(manifest, "diffusion_pytorch_model.safetensors", DType::BF16)?;
    let ckpt = Index::from_manifest_file(manifest, "model.safetensors", DType::BF16)?;
    let plan = tc3r_model::checkpoint::plan(&base, &ckpt, None)?;
    let (dc, vc) = (&plan.config.dit, &plan.config.vae);
    let stored = plan.weight_bytes(DType::BF16);
    let resident = resident_weight_bytes::<GpuBackend>(dc, vc, DType::BF16, RELEASED_CONTEXT_LEN);
    let limit = u32::MAX as u64;
    let fb = vae_frame_batch::<GpuBackend>(limit, vc.dim, h, w);
    let e = memory_estimate_for::<GpuBackend>(&PlanInput::new(dc, vc, t, h, w, limit), resident, fb);
    let streamed_weights = weight_bytes::<GpuBackend>(dc, vc, DType::BF16, RELEASED_CONTEXT_LEN, WeightsMode::Streamed);
    let st = memory_estimate_for::<GpuBackend>(&PlanInput::new(dc, vc, t, h, w, limit), streamed_weights, fb);
    let gb = |b: u64| b as f64 / 1e9;
    let verdict = if e.peak < RELEASED_TARGET_BYTES {
        "under"
    } else {
        "OVER"
    };
    let line = format!(
        "Released model, {t} frames at {h} x {w} (planner, from tests/golden/real_checkpoint_manifest.json): \
         weights {:.2} GB (bf16 on the device; stored DiT {:.2} GB, VAEs {:.2} GB), DiT activations {:.2} GB, \
         VAE activations {:.2} GB ({} frame{} per pass), predicted peak {:.2} GB: {verdict} the {:.0} GB target \
         (paper: 7.63 GB). With streamed DiT weights (`--weights streamed`): {:.2} GB resident, two block slots \
         of {:.3} GB in the DiT stage, predicted peak {:.2} GB.",
        gb(e.weights),
        gb(stored.dit),
        gb(stored.vae),
        gb(e.dit),
        gb(e.vae),
        e.frame_batch,
        if e.frame_batch == 1 { "" } else { "s" },
        gb(e.peak),
        gb(RELEASED_TARGET_BYTES),
        gb(st.weights),
        gb(streamed_weights.streamed_block),
        gb(st.peak)
    );
    let js = json!({"frames": t, "height": h, "width": w, "weights_dit_bytes": stored.dit,
                    "weights_vae_bytes": stored.vae, "weights_stored_bytes": stored.total,
                    "weights_f32_bytes": plan.weight_bytes(DType::F32).total,
                    "plan": plan_json(&e), "streamed_plan": plan_json(&st),
                    "streamed_block_bytes": streamed_weights.streamed_block, "target_peak_bytes": RELEASED_TARGET_BYTES,
                    "under_target": e.peak < RELEASED_TARGET_BYTES, "paper_peak_gb": 7.63, "summary": line});
    Ok((js, line))
}

/// Tokens of the released null text context (T5 length).
pub const RELEASED_CONTEXT_LEN: usize = 512;

fn secs_since(t: Instant) -> f64 {
    t.elapsed().as_secs_f64()
}

/// One clip through the model, stage by stage (each stage synced before its clock stops), the
/// stages holding and freeing exactly what `track_clip` does, so the measured peak is the
/// pipeline's. The planner's prediction (resident weights + `memory_estimate_for`) must bound
/// the measured peak: `memory.within_plan` says whether it did.
/// `mode`: resident or streamed DiT weights.
pub fn run_case(
    be: &GpuBackend,
    name: &str,
    w: &Weights,
    null: &RawTensor<'_>,
    clip: &Clip,
    mode: WeightsMode,
) -> Result<Value> {
    let mut runs = run_case_acts(be, name, w, null, clip, mode, &[Activations::F32])?;
    Ok(runs.remove(0))
}

/// [`run_case`] on one model load, once per DiT activation storage in `acts` (side by side:
/// the same load, the same device), one result each.
pub fn run_case_acts(
    be: &GpuBackend,
    name: &str,
    w: &Weights,
    null: &RawTensor<'_>,
    clip: &Clip,
    mode: WeightsMode,
    acts: &[Activations],
) -> Result<Vec<Value>> {
    be.sync()?;
    be.trim_pool();
    let live0 = be.memory().0;
    be.reset_peak_memory();
    let before = probe(be)?;
    let w0 = be.work()?;
    let t = Instant::now();
    let mut model = TrackModel::from_weights_with(be, w, &LoadOptions::new(null, mode), &|_, _| {})
        .with_context(|| format!("{name}: loading"))?
        .0;
    be.sync()?;
    let load = secs_since(t);
    let load_work = be.work()?.since(w0);
    let load_probe = (before, probe(be)?);
    let load_peak = be.memory().1 - live0;
    let weights = be.memory().0 - live0;
    let mut out = Vec::with_capacity(acts.len());
    for &act in acts {
        model.dit.set_activations(act);
        out.push(run_loaded(
            be,
            name,
            &model,
            w,
            null,
            clip,
            [live0, load_peak, weights],
            (load, load_work, load_probe),
        )?);
    }
    Ok(out)
}

/// One stage's work ([`Work`], counted from the dispatched shapes) and seconds as JSON.
fn stage_work(work: Work, seconds: f64) -> Value {
    json!({"dispatches": work.dispatches, "gflop": work.flops as f64 / 1e9, "gbytes_bound": work.bytes as f64 / 1e9,
           "seconds": seconds, "gflops": work.flops as f64 / 1e9 / seconds.max(1e-12)})
}

static PROBE_STAGES: AtomicBool = AtomicBool::new(false);

/// Measure the device's f32 FMA peak (the full probe) right before and right after every stage
/// of the following runs, so each stage's share of the peak is taken against readings from its
/// own minutes: on a shared machine the probe moves by 2-3x over an hour. The readings go into
/// each stage's `work` JSON as `peak_before` / `peak_after`; the probes' own time is outside
/// every stage's clock.
pub fn probe_stages(on: bool) {
    PROBE_STAGES.store(on, Ordering::Relaxed);
}

fn probe(be: &GpuBackend) -> Result<Option<f64>> {
    if !PROBE_STAGES.load(Ordering::Relaxed) {
        return Ok(None);
    }
    be.sync()?;
    crate::ops::fma_peak(be, "f32", false).map(Some)
}

/// The stages of a run, in order, with the names its JSON uses.
pub const STAGES: [(&str, &str); 5] = [
    ("load_merge", "load + merge"),
    ("preprocess", "preprocess"),
    ("encode", "encode"),
    ("dit", "DiT"),
    ("decode", "decode"),
];

/// A run's per-stage work as a markdown table: GFLOP, seconds, achieved GFLOP/s and its share
/// of the device's measured f32 FMA peak (`peak`, GFLOP/s), GB bound, dispatches.
/// With probes beside the stages ([`probe_stages`]), two more columns: the readings right
/// before and after the stage, and its share of the larger of the two (the stricter measure).
pub fn stage_table(run: &Value, peak: f64) -> String {
    let probed = STAGES
        .iter()
        .all(|(k, _)| run["work"][k]["peak_before"].is_f64() && run["work"][k]["peak_after"].is_f64());
    let mut s = format!("| stage | GFLOP | seconds | GFLOP/s | % of f32 FMA peak ({peak:.1} GFLOP/s) |");
    if probed {
        s += " peak before / after, GFLOP/s | % of the larger |";
    }
    s += " GB bound | dispatches |\n| --- | ---: | ---: | ---: | ---: |";
    if probed {
        s += " ---: | ---: |";
    }
    s += " ---: | ---: |\n";
    for (key, label) in STAGES {
        let st = &run["work"][key];
        let g = st["gflops"].as_f64().unwrap_or(0.0);
        s += &format!(
            "| {label} | {:.2} | {:.2} | {g:.2} | {:.1} |",
            st["gflop"].as_f64().unwrap_or(0.0),
            st["seconds"].as_f64().unwrap_or(0.0),
            100.0 * g / peak.max(1e-12),
        );
        if probed {
            let (b, a) = (
                st["peak_before"].as_f64().unwrap_or(0.0),
                st["peak_after"].as_f64().unwrap_or(0.0),
            );
            s += &format!(" {b:.1} / {a:.1} | {:.1} |", 100.0 * g / b.max(a).max(1e-12));
        }
        s += &format!(
            " {:.2} | {} |\n",
            st["gbytes_bound"].as_f64().unwrap_or(0.0),
            st["dispatches"].as_u64().unwrap_or(0),
        );
    }
    s
}

/// One measured clip on a loaded `model`: `mem` = [live bytes before the load, the load's
/// peak, the weights' bytes], `load` its seconds and work.
#[allow(clippy::too_many_arguments)]
fn run_loaded(
    be: &GpuBackend,
    name: &str,
    model: &TrackModel<GpuBackend>,
    w: &Weights,
    null: &RawTensor<'_>,
    clip: &Clip,
    mem: [u64; 3],
    (load, load_work, load_probe): (f64, Work, (Option<f64>, Option<f64>)),
) -> Result<Value> {
    let [live0, load_peak, weights] = mem;
    let mode = model.dit.weights_mode();
    let act = model.dit.activations();
    be.sync()?;
    be.trim_pool();
    be.reset_peak_memory();
    let (f, h, wd) = (clip.frames, clip.height, clip.width);
    let fb = vae_frame_batch_for::<GpuBackend>(&model.vae_cfg, be.max_binding_bytes(), VAE_WORKING_SET_BUDGET, h, wd);
    let never = || false;

    let with_probes = |mut v: Value, (b, a): (Option<f64>, Option<f64>)| {
        if let (Some(b), Some(a)) = (b, a) {
            v["peak_before"] = json!(b);
            v["peak_after"] = json!(a);
        }
        v
    };
    let mut works = vec![with_probes(stage_work(load_work, load), load_probe)];
    let mut before = probe(be)?;
    let mut mark = be.work()?;
    let mut stage = |secs: f64| -> Result<()> {
        let now = be.work()?;
        let after = probe(be)?;
        works.push(with_probes(stage_work(now.since(mark), secs), (before, after)));
        before = after;
        mark = be.work()?;
        Ok(())
    };

    let t = Instant::now();
    // The bench's models all use the official preprocessing constants.
    let pm = pointmap(clip, &PreprocessConfig::default())?;
    let rgb = be.upload(&[f, 3, h, wd], &rgb_to_model(&clip.rgb, f, h, wd))?;
    let pts = be.upload(&[f, 3, h, wd], &hwc_to_chw(&pm.normalized, f, h, wd))?;
    be.sync()?;
    let pre = secs_since(t);
    stage(pre)?;

    let t = Instant::now();
    let geo = model.encode(be, rgb, pts, fb, None, &never)?;
    be.sync()?;
    be.release_cached();
    let enc = secs_since(t);
    stage(enc)?;

    let t = Instant::now();
    let out = model.dit.forward(be, &geo, None)?;
    drop(geo);
    be.sync()?;
    be.release_cached();
    let dit = secs_since(t);
    stage(dit)?;

    let t = Instant::now();
    let fwd = model.decode(be, out, fb, None, &never)?;
    let dv = be.download(&fwd.delta)?;
    let pv = be.download(&fwd.visibility)?;
    let dec = secs_since(t);
    stage(dec)?;
    if dv.iter().chain(&pv).any(|x| !x.is_finite()) {
        bail!("{name}: non-finite outputs");
    }
    let run_peak = be.memory().1 - live0;
    // What the device held for tensors, pool included (the pool was empty at the start).
    let held_peak = be.memory_held().1 - live0;
    drop(fwd);

    let (dc, vc) = (&w.config().dit, &w.config().vae);
    let wdtype = w.plan().dit_storage_dtype();
    let plan = weight_bytes::<GpuBackend>(dc, vc, wdtype, null.shape[0], mode).with_activations(act);
    let planned_weights = plan.resident;
    let predicted =
        memory_estimate_for::<GpuBackend>(&PlanInput::new(dc, vc, f, h, wd, be.max_binding_bytes()), plan, fb);
    let within = run_peak <= predicted.peak && weights <= planned_weights;
    let total = load + pre + enc + dit + dec;
    eprintln!(
        "  {name}, {mode} weights, {act} activations: load {load:.2}s, preprocess {pre:.2}s, encode {enc:.2}s, DiT {dit:.2}s, decode {dec:.2}s; \
         peak {:.2} MiB (load {:.2} MiB), predicted {:.2} MiB (weights {:.2} MiB measured, {:.2} MiB planned; \
         DiT {:.2} MiB, VAE {:.2} MiB, {} frames per pass); held with the pool {:.2} MiB{}",
        mib(run_peak),
        mib(load_peak),
        mib(predicted.peak),
        mib(weights),
        mib(planned_weights),
        mib(predicted.dit),
        mib(predicted.vae),
        predicted.frame_batch,
        mib(held_peak),
        if within { "" } else { " -- MEASURED ABOVE THE PLAN" }
    );
    Ok(json!({
        "case": name, "weights_mode": mode.as_str(), "activations": act.as_str(), "frames": f, "height": h, "width": wd, "frame_batch": predicted.frame_batch,
        "dit": {"dim": dc.dim, "heads": dc.num_heads, "layers": dc.num_layers, "ffn": dc.ffn_dim,
                "tokens": 2 * f * (h / 16) * (wd / 16)},
        "vae_dim": vc.dim,
        "seconds": {"load_merge": load, "preprocess": pre, "encode": enc, "dit": dit, "decode": dec, "total": total},
        "work": STAGES.iter().map(|(k, _)| k.to_string()).zip(works).collect::<serde_json::Map<String, Value>>(),
        "memory": {"weights_bytes": weights, "load_peak_bytes": load_peak, "run_peak_bytes": run_peak,
                   "held_peak_bytes": held_peak, "peak_bytes": run_peak.max(load_peak), "within_plan": within},
        "predicted": plan_json(&predicted),
    }))
}

pub fn mib(b: u64) -> f64 {
    b as f64 / (1u64 << 20) as f64
}

/// The interleaved driver over videos of growing length on one loaded model.
/// `settings`: the model's tracking settings (its resolution and preprocessing).
pub fn scaling(
    be: &GpuBackend,
    w: &Weights,
    settings: &Settings,
    null: &RawTensor<'_>,
    lens: &[usize],
) -> Result<Vec<Value>> {
    let model = TrackModel::from_weights(be, w, null)?;
    let c = settings;
    let opts = RunOptions {
        preprocess: settings.preprocess(),
        ..Default::default()
    };
    let mut out = Vec::new();
    for &len in lens {
        let clip = crate::synth::clip(len, c.height, c.width);
        let runs = interleaved_runs(len, auto_stride(len, 12));
        be.sync()?;
        let live = be.memory().0;
        be.reset_peak_memory();
        let t = Instant::now();
        let tracks = track_video(be, &model, &clip, &runs, &opts, None)?;
        let secs = secs_since(t);
        let peak = be.memory().1;
        if tracks.track_map.iter().any(|x| !x.is_finite()) {
            bail!("scaling {len}: non-finite tracks");
        }
        eprintln!(
            "  {len} frames, {} clips: {secs:.2}s, peak {:.1} MiB (weights {:.1} MiB)",
            runs.len(),
            mib(peak),
            mib(live)
        );
        out.push(json!({"frames": len, "clips": runs.len(), "seconds": secs,
                        "seconds_per_frame": secs / len as f64, "peak_bytes": peak, "weights_bytes": live}));
    }
    Ok(out)
}

/// Run `benches/torch_ref.py` on a case folder (golden layout) and read its JSON report.
pub fn torch_reference(script: &Path, case: &Path) -> Result<Value> {
    let out = Command::new("python3")
        .arg(script)
        .arg("--case")
        .arg(case)
        .arg("--json")
        .output()
        .with_context(|| format!("running python3 {}", script.display()))?;
    if !out.status.success() {
        bail!(
            "python3 {} --case {} failed ({}): {}",
            script.display(),
            case.display(),
            out.status,
            String::from_utf8_lossy(&out.stderr)
        );
    }
    let text = String::from_utf8_lossy(&out.stdout);
    let line = text
        .lines()
        .rev()
        .find(|l| l.trim_start().starts_with('{'))
        .context("torch_ref.py printed no JSON")?;
    Ok(serde_json::from_str(line)?)
}
