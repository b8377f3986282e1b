//! The non-tracking subcommands: inspect and metrics.

use std::io::Write;
use std::path::Path;

use anyhow::{bail, Context, Result};
use trackcraft3r::internals::{checkpoint, gpu, io, model, track, weights};

use crate::{AlignArg, VariantArg};

fn mib(b: u64) -> String {
    format!("{:.1} MiB", b as f64 / (1u64 << 20) as f64)
}

/// What each file holds; with a base and a checkpoint, the plan, config and memory.
#[allow(clippy::too_many_arguments)]
pub fn inspect(
    files: &[std::path::PathBuf],
    config: Option<&Path>,
    height: usize,
    width: usize,
    frames: usize,
    max_memory: Option<u64>,
    weights_mode: Option<model::WeightsMode>,
    activations: Option<model::Activations>,
) -> Result<()> {
    if files.is_empty() {
        bail!("give one or more .safetensors files");
    }
    let mut base = None;
    let mut ckpt = None;
    for f in files {
        let tf = weights::TensorFile::open(f)?;
        let idx = tf.index();
        let mut by_dtype = std::collections::BTreeMap::<String, (usize, u64)>::new();
        for k in idx.keys() {
            let i = idx.get(k).expect("listed key");
            let e = by_dtype.entry(format!("{:?}", i.dtype)).or_default();
            e.0 += 1;
            e.1 += i.nbytes() as u64;
        }
        let is_ckpt = idx.keys().any(|k| k.starts_with("pipe."));
        let role = if is_ckpt {
            "TrackCraft3R checkpoint (pipe.* keys)"
        } else {
            "base DiT"
        };
        println!("{}: {} tensors, {role}", f.display(), idx.len());
        for (dt, (n, b)) in &by_dtype {
            println!("  {dt:>5}: {n:5} tensors, {}", mib(*b));
        }
        let prefixes: std::collections::BTreeSet<&str> = idx
            .keys()
            .map(|k| k.split('.').take(if is_ckpt { 2 } else { 1 }).last().unwrap_or(""))
            .collect();
        println!(
            "  top-level groups: {}",
            prefixes.into_iter().collect::<Vec<_>>().join(", ")
        );
        if is_ckpt {
            ckpt = Some(f.clone());
        } else {
            base = Some(f.clone());
        }
    }
    let (Some(b), Some(c)) = (base, ckpt) else {
        println!("(give a base DiT and a TrackCraft3R checkpoint together to see the model plan)");
        return Ok(());
    };
    // One config.json text gives the model config and the tracking settings.
    let text = config
        .map(|p| {
            std::fs::read_to_string(p)
                .with_context(|| format!("reading {}", p.display()))
                .map(|t| (t, p))
        })
        .transpose()?;
    let cfg = text
        .as_ref()
        .map(|(t, p)| checkpoint::Config::from_json_str(t, p))
        .transpose()?;
    let w = checkpoint::Weights::open(&b, &c, cfg.as_ref())?;
    let mc = w.config();
    println!("model config:\n{}", serde_json::to_string_pretty(mc)?);
    let settings = match &text {
        Some((t, p)) => track::Settings::from_json_str(t, p)?,
        None => track::Settings::default(),
    };
    println!("tracking settings:\n{}", serde_json::to_string_pretty(&settings)?);
    let plan = w.plan();
    println!("LoRA merges: {}", plan.lora_count());
    for (name, dt) in [("bf16", weights::DType::BF16), ("f32", weights::DType::F32)] {
        let wb = plan.weight_bytes(dt);
        println!(
            "weights on the GPU as {name}: {} (DiT {}, VAEs {})",
            mib(wb.total),
            mib(wb.dit),
            mib(wb.vae)
        );
    }
    print_memory_plan(mc, height, width, frames, max_memory, weights_mode, activations)
}

/// The planner's predicted peak GPU memory for one clip (`track::pipeline::memory_estimate`)
/// for each weights mode (resident, streamed) and DiT activation storage (f32, f16): the
/// weights as the loaded model keeps them (bf16 storage, LoRA merged, constants folded, a
/// 512-token null context) plus the larger of the DiT and VAE stages. With a budget, the VAE
/// frame batch that fits it and the choice the tracker would make (`requested`, else the first
/// of resident/f32, streamed/f32, resident/f16, streamed/f16 that fits); an error naming the
/// smallest possible peak when nothing fits.
#[allow(clippy::too_many_arguments)]
fn print_memory_plan(
    mc: &checkpoint::ModelConfig,
    height: usize,
    width: usize,
    frames: usize,
    budget: Option<u64>,
    requested: Option<model::WeightsMode>,
    activations: Option<model::Activations>,
) -> Result<()> {
    use model::WeightsMode;
    type G = gpu::gpu::GpuBackend;
    let (dc, vc) = (&mc.dit, &mc.vae);
    // The VAE pass size on a device whose binding limit is not the constraint.
    let limit = u32::MAX as u64;
    let gb = |b: u64| format!("{:.2} GB", b as f64 / 1e9);
    println!("predicted peak GPU memory for {frames} frames at {height}x{width} (bf16 weights):");
    let candidates = track::pipeline::budget_candidates(requested, activations);
    for &(mode, act) in &candidates {
        let plan = model::model::weight_bytes::<G>(dc, vc, gpu::DType::BF16, 512, mode).with_activations(act);
        let e = match budget {
            Some(b) => {
                match track::pipeline::frame_batch_for_budget::<G>(dc, vc, plan, frames, height, width, limit, b) {
                    Ok(e) => e,
                    Err(err) => {
                        println!("  {mode:>8} weights, {act} activations: {err}");
                        continue;
                    }
                }
            }
            None => {
                let fb = track::pipeline::vae_frame_batch::<G>(limit, vc.dim, height, width);
                track::pipeline::memory_estimate_for::<G>(dc, vc, plan, frames, height, width, fb, limit)
            }
        };
        let slots = match mode {
            WeightsMode::Resident => String::new(),
            WeightsMode::Streamed => format!(", DiT stage holding up to 2 blocks of {}", gb(plan.streamed_block)),
        };
        println!(
            "  {mode:>8} weights, {act} activations: peak {} = weights {} + max(DiT {}, VAE {} at {} frame{} per pass){slots}",
            gb(e.peak),
            gb(e.weights),
            gb(e.dit),
            gb(e.vae),
            e.frame_batch,
            if e.frame_batch == 1 { "" } else { "s" }
        );
    }
    println!(
        "  ({} DiT tokens: residual stream, q/k/v, attention output; FFN in token chunks)",
        2 * frames * (height / 16) * (width / 16)
    );
    let Some(b) = budget else {
        return Ok(());
    };
    // The tracker's own choice (TrackerBuilder::memory_budget).
    match track::pipeline::weights_for_budget::<G>(
        dc,
        vc,
        gpu::DType::BF16,
        512,
        &candidates,
        frames,
        height,
        width,
        limit,
        b,
    ) {
        Ok((mode, act, e)) => {
            println!(
                "with a budget of {}: {mode} weights, {act} activations, {} frame{} per VAE pass, peak {}",
                gb(b),
                e.frame_batch,
                if e.frame_batch == 1 { "" } else { "s" },
                gb(e.peak)
            );
            Ok(())
        }
        Err(err) => bail!("nothing fits the budget; the smallest possible peak: {err}"),
    }
}

/// The TAPVid-3D metric sweep of an NPZ of predictions and ground truth, as JSON.
pub fn metrics(
    input: &Path,
    output: &Path,
    align: AlignArg,
    seed: u64,
    variant: VariantArg,
    focal: Option<&str>,
) -> Result<()> {
    let paper_focal = match (variant, focal) {
        (VariantArg::Official, None) => None,
        (VariantArg::Official, Some(_)) => bail!("--focal is for --variant tapvid3d"),
        (VariantArg::Tapvid3d, None) => {
            bail!("--variant tapvid3d needs --focal FX,FY (pixels at a 256-pixel short side: fx * 256 / min(H, W))")
        }
        (VariantArg::Tapvid3d, Some(f)) => {
            let v: Vec<f64> = f
                .split(',')
                .map(|x| x.trim().parse::<f64>())
                .collect::<Result<_, _>>()
                .map_err(|_| anyhow::anyhow!("--focal {f:?}: expected two numbers FX,FY"))?;
            match v.as_slice() {
                &[fx, fy] if fx > 0.0 && fy > 0.0 && fx.is_finite() && fy.is_finite() => Some((fx, fy)),
                _ => bail!("--focal {f:?}: expected two positive numbers FX,FY"),
            }
        }
    };
    let a = io::npz::read_npz(input).with_context(|| format!("reading {}", input.display()))?;
    let get = |k: &str| {
        a.get(k)
            .with_context(|| format!("{}: missing array `{k}`", input.display()))
    };
    let gt = get("gt_tracks")?;
    let pred = get("pred_tracks")?;
    if gt.shape.len() != 3 || gt.shape[2] != 3 || pred.shape != gt.shape {
        bail!(
            "gt_tracks {:?} and pred_tracks {:?} must both be (T, N, 3)",
            gt.shape,
            pred.shape
        );
    }
    let (t, n) = (gt.shape[0], gt.shape[1]);
    let vis = get("gt_visible")?;
    let pv = get("pred_visibility")?;
    if vis.shape != [t, n] || pv.shape != [t, n] {
        bail!(
            "gt_visible {:?} and pred_visibility {:?} must be ({t}, {n})",
            vis.shape,
            pv.shape
        );
    }
    let (g, p, v, q) = (gt.to_f64()?, pred.to_f64()?, vis.to_bool()?, pv.to_f64()?);
    let set = track::metrics::TrackSet {
        num_frames: t,
        num_points: n,
        gt_tracks: &g,
        pred_tracks: &p,
        gt_visible: &v,
        pred_visibility: &q,
    };
    let alignment = align.alignment(seed);
    let opts = match paper_focal {
        Some((fx, fy)) => track::metrics::MetricOptions::tapvid3d_paper(fx, fy),
        None => track::metrics::MetricOptions {
            alignment,
            ..Default::default()
        },
    };
    let report = track::metrics::compute_metrics(&set, &opts)?;
    for w in &report.warnings {
        eprintln!("warning: {w}");
    }
    let json = track::metrics::metrics_to_json(&report.metrics);
    io::atomic_write(output, |f| f.write_all(json.as_bytes()))
        .with_context(|| format!("writing {}", output.display()))?;
    for k in [
        "average_jaccard_th05",
        "average_pts_within_thresh_th05",
        "occlusion_accuracy_th05",
    ] {
        if let Some(v) = report.metrics.get(k) {
            eprintln!("{k}: {v:.4}");
        }
    }
    eprintln!("wrote {} metrics -> {}", report.metrics.len(), output.display());
    Ok(())
}
