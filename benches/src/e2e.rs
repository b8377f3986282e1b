//! End-to-end runs: time per stage (load + LoRA merge, preprocess, encode, DiT, decode) and
//! peak GPU tensor memory, with the memory planner's prediction; the long-video scaling run;
//! the PyTorch reference on the same case.

use std::path::Path;
use std::process::Command;
use std::time::Instant;

use anyhow::{bail, Context, Result};
use serde_json::{json, Value};
use tc3r_gpu::gpu::GpuBackend;
use tc3r_gpu::{Backend, TensorLike, Unary};
use tc3r_model::{network_configs, HostTensor, TrackModel};
use tc3r_track::pipeline::{memory_estimate, vae_frame_batch, MemoryEstimate, RunOptions};
use tc3r_track::preprocess::{hwc_to_chw, pointmap, rgb_to_model, Clip, PreprocessConfig};
use tc3r_track::{auto_stride, interleaved_runs, track_video};
use tc3r_weights::{DType, Weights};

pub fn preprocess_config(w: &Weights) -> PreprocessConfig {
    let c = w.config();
    PreprocessConfig {
        max_depth: c.diag_max_depth,
        percentile_lo: c.percentile_lo,
        percentile_hi: c.percentile_hi,
    }
}

pub fn plan_json(e: &MemoryEstimate) -> Value {
    json!({"weights_bytes": e.weights, "dit_activation_bytes": e.dit, "vae_activation_bytes": e.vae,
           "frame_batch": e.frame_batch, "peak_bytes": e.peak})
}

fn secs_since(t: Instant) -> f64 {
    t.elapsed().as_secs_f64()
}

/// One clip through the model, stage by stage (each stage synced before its clock stops).
pub fn run_case(be: &GpuBackend, name: &str, w: &Weights, null: &HostTensor<'_>, clip: &Clip) -> Result<Value> {
    be.sync()?;
    be.trim_pool();
    let live0 = be.memory().0;
    be.reset_peak_memory();
    let t = Instant::now();
    let model = TrackModel::from_weights(be, w, null).with_context(|| format!("{name}: loading"))?;
    be.sync()?;
    let load = secs_since(t);
    let load_peak = be.memory().1 - live0;
    let weights = be.memory().0 - live0;
    be.reset_peak_memory();
    let (f, h, wd) = (clip.frames, clip.height, clip.width);
    let fb = vae_frame_batch(be.max_binding_bytes(), model.vae_cfg.dim, h, wd);

    let t = Instant::now();
    let pm = pointmap(clip, &preprocess_config(w))?;
    let rgb = be.upload(&[f, 3, h, wd], &rgb_to_model(&clip.rgb, f, h, wd))?;
    let pts = be.upload(&[f, 3, h, wd], &hwc_to_chw(&pm.normalized, f, h, wd))?;
    be.sync()?;
    let pre = secs_since(t);

    let t = Instant::now();
    let rl = model.rgb_encoder.encode(be, &rgb, fb)?;
    let pl = model.pointmap_encoder.encode(be, &pts, fb)?;
    be.sync()?;
    let enc = secs_since(t);

    let t = Instant::now();
    let geo = be.permute(&be.concat(&[&rl, &pl], 1)?, &[1, 0, 2, 3])?;
    let out = model.dit.forward(be, &geo, None)?;
    be.sync()?;
    let dit = secs_since(t);

    let t = Instant::now();
    let z = model.vae_cfg.z_dim;
    let lat = be.permute(&out, &[1, 0, 2, 3])?;
    let delta = model.delta_decoder.decode(be, &be.slice(&lat, 1, 0, z)?, fb)?;
    let vis = model.vis_decoder.decode(be, &be.slice(&lat, 1, z, 2 * z)?, fb)?;
    let prob = be.unary(&be.channel_mean(&vis.reshape(&[f, 3, h * wd])?)?, Unary::Sigmoid)?;
    let dv = be.download(&delta)?;
    let pv = be.download(&prob)?;
    let dec = secs_since(t);
    if dv.iter().chain(&pv).any(|x| !x.is_finite()) {
        bail!("{name}: non-finite outputs");
    }
    let run_peak = be.memory().1 - live0;
    drop((rgb, pts, rl, pl, geo, out, lat, delta, vis, prob));

    let (dc, vc) = network_configs(w.config());
    let predicted = memory_estimate(&dc, &vc, w.plan().weight_bytes(DType::F32).total, f, h, wd, fb);
    let total = load + pre + enc + dit + dec;
    eprintln!(
        "  {name}: load {load:.2}s, preprocess {pre:.2}s, encode {enc:.2}s, DiT {dit:.2}s, decode {dec:.2}s; \
         peak {:.1} MiB (predicted {:.1} MiB)",
        mib(run_peak.max(load_peak)),
        mib(predicted.peak)
    );
    Ok(json!({
        "case": name, "frames": f, "height": h, "width": wd, "frame_batch": fb,
        "dit": {"dim": dc.dim, "heads": dc.num_heads, "layers": dc.num_layers, "ffn": dc.ffn_dim,
                "tokens": 2 * f * (h / 16) * (wd / 16)},
        "vae_dim": vc.dim,
        "seconds": {"load_merge": load, "preprocess": pre, "encode": enc, "dit": dit, "decode": dec, "total": total},
        "memory": {"weights_bytes": weights, "load_peak_bytes": load_peak, "run_peak_bytes": run_peak,
                   "peak_bytes": run_peak.max(load_peak)},
        "predicted": plan_json(&predicted),
    }))
}

pub fn mib(b: u64) -> f64 {
    b as f64 / (1u64 << 20) as f64
}

/// The interleaved driver over videos of growing length on one loaded model.
pub fn scaling(be: &GpuBackend, w: &Weights, null: &HostTensor<'_>, lens: &[usize]) -> Result<Vec<Value>> {
    let model = TrackModel::from_weights(be, w, null)?;
    let c = w.config();
    let opts = RunOptions {
        preprocess: preprocess_config(w),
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
