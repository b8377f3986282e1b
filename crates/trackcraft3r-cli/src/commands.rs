//! The non-tracking subcommands: inspect, metrics and null-context.

use std::io::{IsTerminal, Write};
use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use clap::Args;
use trackcraft3r::internals::{checkpoint, gpu, io, model, track, weights};

use crate::args::{parse_size, MemoryModes, ScoreArgs, VariantArg};

// The arguments of `trackcraft3r inspect` (its help is the subcommand's).
#[derive(Args)]
pub(crate) struct InspectArgs {
    /// Weight files: a base DiT and/or a TrackCraft3R checkpoint (.safetensors or .pth), a T5
    /// file, or a DA3 model (its folder, or its model.safetensors with config.json beside it)
    files: Vec<PathBuf>,
    #[arg(long)]
    config: Option<PathBuf>,
    /// Model resolution for the activation estimate.
    #[arg(long, default_value_t = 480)]
    height: usize,
    #[arg(long, default_value_t = 832)]
    width: usize,
    /// Frames per clip for the activation estimate.
    #[arg(long, default_value_t = 12)]
    frames: usize,
    /// DA3 models: the longest side DA3 processes the --height x --width frames at.
    #[arg(long, default_value_t = 504)]
    process_res: usize,
    /// A peak GPU memory budget (e.g. 4G): print the weights mode and VAE frame batch
    /// that fit it (fails, naming the smallest possible peak, when nothing does).
    #[arg(long, value_parser = parse_size)]
    max_memory: Option<u64>,
    // The modes to plan (auto: both).
    #[command(flatten)]
    modes: MemoryModes,
}

// The arguments of `trackcraft3r metrics`.
#[derive(Args)]
pub(crate) struct MetricsArgs {
    /// NPZ with gt_tracks, pred_tracks (T,N,3), gt_visible (T,N), pred_visibility (T,N).
    #[arg(long)]
    input: PathBuf,
    #[arg(long)]
    output: PathBuf,
    #[command(flatten)]
    score: ScoreArgs,
    /// tapvid3d: focal lengths FX,FY in pixels of the evaluation resolution (the paper
    /// scales intrinsics to a 256-pixel short side: FX = fx * 256 / min(H, W)).
    #[arg(long)]
    focal: Option<String>,
}

fn mib(b: u64) -> String {
    format!("{:.1} MiB", b as f64 / (1u64 << 20) as f64)
}

/// What each file holds; with a base and a checkpoint, the plan, config and memory.
pub fn inspect(a: &InspectArgs) -> Result<()> {
    let (files, config) = (&a.files, a.config.as_deref());
    if files.is_empty() {
        bail!("give one or more .safetensors or .pth files");
    }
    let mut base = None;
    let mut ckpt = None;
    let mut da3 = 0;
    let mut da3_plan = None;
    for f in files {
        if let Some(model) = da3_model_file(f)? {
            da3_plan = Some(inspect_da3(&model, a)?);
            da3 += 1;
            continue;
        }
        let tf = weights::open_tensors(f)?;
        let idx = tf.index();
        let is_ckpt = idx.keys().any(|k| k.starts_with("pipe."));
        let is_t5 = idx.get("token_embedding.weight").is_some();
        let role = if is_ckpt {
            "TrackCraft3R checkpoint (pipe.* keys)"
        } else if is_t5 {
            "umT5 encoder (the null context comes from it: `trackcraft3r null-context`)"
        } else {
            "base DiT"
        };
        println!("{}: {} tensors, {role}", f.display(), idx.len());
        print_dtypes(idx);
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
        } else if !is_t5 {
            base = Some(f.clone());
        }
    }
    let (Some(b), Some(c)) = (base, ckpt) else {
        if da3 < files.len() {
            println!("(give a base DiT and a TrackCraft3R checkpoint together to see the model plan)");
        }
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
    let tracker_peak = print_memory_plan(mc, a)?;
    if let (Some((name, da3_peak)), Some(tp)) = (da3_plan, tracker_peak) {
        println!(
            "one command (track --input VIDEO: DA3 {name}, then the tracker; DA3 leaves the device before the DiT loads): \
             peak {} = max(DA3 {}, tracker {})",
            mib(da3_peak.max(tp)),
            mib(da3_peak),
            mib(tp)
        );
    }
    Ok(())
}

/// A file's tensors by dtype: how many, and their bytes as stored.
fn print_dtypes(idx: &weights::Index) {
    let mut by_dtype = std::collections::BTreeMap::<String, (usize, u64)>::new();
    for k in idx.keys() {
        let i = idx.get(k).expect("listed key");
        let e = by_dtype.entry(format!("{:?}", i.dtype)).or_default();
        e.0 += 1;
        e.1 += i.nbytes() as u64;
    }
    for (dt, (n, b)) in &by_dtype {
        println!("  {dt:>5}: {n:5} tensors, {}", mib(*b));
    }
}

/// The DA3 `model.safetensors` that `path` names: the file in a DA3 model folder (one with
/// config.json and model.safetensors, as the Hub publishes it), or a `.safetensors` whose
/// tensors are DA3's (`model.backbone.*`, or `model.da3.*` for the nested model). `None` for
/// anything else (a DiT, a checkpoint, a T5 file), which `inspect` reads as before.
fn da3_model_file(path: &Path) -> Result<Option<PathBuf>> {
    if path.is_dir() {
        let (config, file) = model::da3::config::model_files(path);
        if config.is_file() && file.is_file() {
            return Ok(Some(file));
        }
        bail!(
            "{}: a folder is inspected as a DA3 model, which needs config.json and model.safetensors in it",
            path.display()
        );
    }
    let tf = weights::open_tensors(path)?;
    let idx = tf.index();
    let da3 = idx
        .keys()
        .any(|k| k.starts_with("model.backbone.") || k.starts_with("model.da3.backbone."));
    Ok(da3.then(|| path.to_path_buf()))
}

/// `inspect` of a DA3 model: its preset (config.json beside the file), the architecture of
/// each branch, the file's tensors checked against the preset (every difference named), the
/// parameter count and the bytes by dtype (what the weights take on the device as stored); then
/// the planned device memory of `--frames` views of `--height` x `--width` frames (at DA3's
/// processing size for the default 504) and, with `--max-memory`, how they would run.
fn inspect_da3(file: &Path, a: &InspectArgs) -> Result<(String, u64)> {
    let dir = file.parent().unwrap_or(Path::new("."));
    let (config, _) = model::da3::config::model_files(dir);
    let tf = weights::open_tensors(file)?;
    let idx = tf.index();
    println!("{}: {} tensors, Depth Anything 3", file.display(), idx.len());
    print_dtypes(idx);
    if !config.is_file() {
        bail!(
            "{}: no config.json beside the DA3 weights (the Hub's folder has one: {{\"model_name\": \"da3-...\"}})",
            dir.display()
        );
    }
    let cfg = model::da3::Da3Config::from_file(&config)?;
    println!(
        "  preset {} ({:?}), from {}",
        cfg.model_name,
        cfg.family(),
        config.display()
    );
    for (prefix, b) in model::da3::tensors::branch_prefixes(&cfg.arch) {
        let bb = &b.backbone;
        println!(
            "  {prefix}: ViT {} blocks x {} dims ({} heads of {}), {:?} FFN {} wide, patch {}, \
             {}, out layers {:?}; {:?} head, {} features{}{}",
            bb.depth,
            bb.embed_dim,
            bb.num_heads,
            bb.head_dim,
            bb.ffn,
            bb.ffn_hidden,
            bb.patch_size,
            bb.alt_start()
                .map_or("views attended one at a time".to_string(), |s| format!(
                    "cross-view attention alternating from block {s}"
                )),
            bb.out_layers,
            b.head.kind,
            b.head.features,
            if b.cam_dec.is_some() { ", camera decoder" } else { "" },
            if b.head.sky() { ", sky output" } else { "" },
        );
    }
    let name = file.display().to_string();
    match model::da3::tensors::check_index(&cfg.arch, idx, &name) {
        Ok(()) => println!(
            "  every tensor present with its configured shape: {:.1} M parameters",
            model::da3::tensors::num_params(&cfg.arch) as f64 / 1e6
        ),
        Err(e) => bail!("{e}"),
    }
    let peak = print_da3_plan(&cfg, idx, a)?;
    Ok((cfg.model_name.clone(), peak))
}

/// `inspect`'s DA3 memory lines (see [`inspect_da3`]), from the planner that
/// `geometry --max-memory` uses.
/// Returns the planned peak of DA3's stage (its chunks' under `--max-memory`).
fn print_da3_plan(cfg: &model::da3::Da3Config, idx: &weights::Index, a: &InspectArgs) -> Result<u64> {
    use model::da3::plan::{mode_for_budget, plan, PassShape};
    use model::WeightsMode;
    type G = gpu::gpu::GpuBackend;
    let res = a.process_res;
    let p = track::da3_input::plan(a.height, a.width, res, Default::default())
        .map_err(|e| anyhow::anyhow!("{}x{} frames: {e}", a.width, a.height))?;
    let dtype_of = |k: &str| idx.get(k).map_or(weights::DType::F32, |t| t.dtype);
    // A device whose binding limit is not the constraint (as the DiT's plan below).
    let pass = |views| PassShape {
        views,
        height: p.h,
        width: p.w,
        rays: false,
        ref_view: None,
        max_binding: u32::MAX as u64,
    };
    println!(
        "  planned GPU memory for {} views of {}x{} (processed at {}x{}, process_res {res}):",
        a.frames, a.width, a.height, p.w, p.h,
    );
    for mode in [WeightsMode::Resident, WeightsMode::Streamed] {
        let e = plan::<G>(&cfg.arch, &dtype_of, &pass(a.frames), mode);
        println!(
            "    {mode:>8} blocks: peak {} = weights {} + pass {}",
            mib(e.peak()),
            mib(e.weights),
            mib(e.activations)
        );
    }
    let Some(b) = a.max_memory else {
        return Ok(plan::<G>(&cfg.arch, &dtype_of, &pass(a.frames), WeightsMode::Resident).peak());
    };
    // as `geometry --max-memory` chooses: the blocks' mode first (from a 2-view pass at the
    // largest processing size), then the chunks
    let sq = track::da3_input::plan(res, res, res, Default::default())
        .map_err(|e| anyhow::anyhow!("process_res {res}: {e}"))?;
    let mode = mode_for_budget::<G>(&cfg.arch, &dtype_of, b, (sq.h, sq.w), u32::MAX as u64);
    let one = plan::<G>(&cfg.arch, &dtype_of, &pass(a.frames), mode);
    let peak = |v| plan::<G>(&cfg.arch, &dtype_of, &pass(v), mode).peak();
    match track::da3_chunks::views_within(a.frames, b, peak) {
        Some(v) if v >= a.frames => {
            println!(
                "  with a budget of {}: {mode} blocks, one pass, peak {}",
                mib(b),
                mib(one.peak())
            );
            Ok(one.peak())
        }
        Some(v) => {
            let o = track::da3_chunks::default_overlap(v);
            let chunks = track::da3_chunks::chunk_ranges(a.frames, v, o)?;
            println!(
                "  with a budget of {}: {mode} blocks, {} chunks of {v} views overlapping by {o} (aligned by Sim(3)), peak {}",
                mib(b),
                chunks.len(),
                mib(peak(v))
            );
            Ok(peak(v))
        }
        None => bail!(
            "a budget of {} is below DA3's smallest pass (2 views): {}",
            mib(b),
            mib(peak(2.min(a.frames)))
        ),
    }
}

/// The planner's predicted peak GPU memory for one clip (`track::pipeline::memory_estimate`)
/// for each weights mode (resident, streamed) and DiT activation storage (f32, f16): the
/// weights as the loaded model keeps them (bf16 storage, LoRA merged, constants folded, a
/// 512-token null context) plus the larger of the DiT and VAE stages. With a budget, the VAE
/// frame batch that fits it and the choice the tracker would make (`requested`, else the first
/// of resident/f32, streamed/f32, resident/f16, streamed/f16 that fits); an error naming the
/// smallest possible peak when nothing fits. Returns the planned peak of the tracker's choice
/// (the budget's, else the first candidate: what `track` runs).
fn print_memory_plan(mc: &checkpoint::ModelConfig, a: &InspectArgs) -> Result<Option<u64>> {
    use model::WeightsMode;
    let (height, width, frames, budget) = (a.height, a.width, a.frames, a.max_memory);
    let (requested, activations) = (a.modes.weights.mode(), a.modes.activations.storage());
    type G = gpu::gpu::GpuBackend;
    let (dc, vc) = (&mc.dit, &mc.vae);
    // The VAE pass size on a device whose binding limit is not the constraint.
    let limit = u32::MAX as u64;
    let gb = |b: u64| format!("{:.2} GB", b as f64 / 1e9);
    println!("predicted peak GPU memory for {frames} frames at {height}x{width} (bf16 weights):");
    let candidates = track::pipeline::budget_candidates(requested, activations);
    let mut first = None;
    // The model and clip of every plan below (the tracker's own choice too).
    let input = track::pipeline::PlanInput {
        dit: dc,
        vae: vc,
        shape: model::RunShape {
            frames,
            height,
            width,
            max_binding: limit,
        },
    };
    for &(mode, act) in &candidates {
        let plan = model::model::weight_bytes::<G>(dc, vc, gpu::DType::BF16, 512, mode).with_activations(act);
        let e = match budget {
            Some(b) => match track::pipeline::frame_batch_for_budget::<G>(&input, plan, b) {
                Ok(e) => e,
                Err(err) => {
                    println!("  {mode:>8} weights, {act} activations: {err}");
                    continue;
                }
            },
            None => {
                let fb = track::pipeline::vae_frame_batch::<G>(limit, vc.dim, height, width);
                track::pipeline::memory_estimate_for::<G>(&input, plan, fb)
            }
        };
        first = first.or(Some(e.peak));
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
        return Ok(first);
    };
    // The tracker's own choice (TrackerBuilder::memory_budget).
    match track::pipeline::weights_for_budget::<G>(&input, gpu::DType::BF16, 512, &candidates, b) {
        Ok((mode, act, e)) => {
            println!(
                "with a budget of {}: {mode} weights, {act} activations, {} frame{} per VAE pass, peak {}",
                gb(b),
                e.frame_batch,
                if e.frame_batch == 1 { "" } else { "s" },
                gb(e.peak)
            );
            Ok(Some(e.peak))
        }
        Err(err) => bail!("nothing fits the budget; the smallest possible peak: {err}"),
    }
}

/// The TAPVid-3D metric sweep of an NPZ of predictions and ground truth, as JSON.
pub fn metrics(m: &MetricsArgs) -> Result<()> {
    let (input, output) = (m.input.as_path(), m.output.as_path());
    let paper_focal = match (m.score.variant, m.focal.as_deref()) {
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
    let alignment = m.score.options().alignment;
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
    for (k, _) in crate::report::HEADLINE {
        if let Some(v) = report.metrics.get(k) {
            eprintln!("{k}: {v:.4}");
        }
    }
    eprintln!("wrote {} metrics -> {}", report.metrics.len(), output.display());
    Ok(())
}

pub fn null_context(t5: &str, offline: bool, output: &Path, text_len: usize) -> Result<()> {
    if text_len == 0 {
        bail!("--text-len must be at least 1");
    }
    let progress: Box<dyn tc3r_hub::Progress + Send> = if std::io::stderr().is_terminal() {
        Box::new(tc3r_hub::IndicatifProgress::new())
    } else {
        Box::new(tc3r_hub::NoProgress)
    };
    let t5 = &trackcraft3r::models::Resolver::from_env(offline, progress)?
        .resolve(t5, trackcraft3r::models::T5_FILE)
        .with_context(|| format!("finding the T5 encoder {t5}"))?;
    let (data, shape) = model::t5::null_context_from_pth(t5, text_len)
        .with_context(|| format!("running the umT5 encoder from {}", t5.display()))?;
    model::t5::write_null_context(output, &data, shape).with_context(|| format!("writing {}", output.display()))?;
    eprintln!(
        "wrote null_context [{}, {}] -> {}",
        shape[0],
        shape[1],
        output.display()
    );
    Ok(())
}
