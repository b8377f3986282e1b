//! `tc3r-bench`: op throughput against the device's measured FMA peak, end-to-end stage times
//! and peak memory (with the planner's prediction) side by side with the PyTorch reference,
//! long-video scaling, and the memory plan of the released model. Writes
//! `<out>/latest.json` and `<out>/latest.md`.
//!
//! ```text
//! cargo run --release -p tc3r-bench -- --out benches/results
//! ```

mod cold;
mod da3;
mod e2e;
mod ops;
mod synth;
mod video;

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use clap::Parser;
use serde_json::{json, Value};
use tc3r_gpu::gpu::{GpuBackend, GpuOptions, KernelFamily, KernelTime, MergePlace};
use tc3r_gpu::Backend;
use tc3r_model::checkpoint::{Config, Weights};
use tc3r_model::{read_null_context, Activations, WeightsMode};
use tc3r_weights::RawTensor;

#[derive(Parser)]
#[command(about = "trackcraft3r benchmarks (ops, end to end, memory) beside the PyTorch reference")]
struct Args {
    /// Folder for latest.json and latest.md.
    #[arg(long, default_value = "benches/results")]
    out: PathBuf,
    /// Fewer shapes and repetitions (a smoke run).
    #[arg(long)]
    quick: bool,
    /// Run only the op-throughput section and print its table (writes no results files).
    #[arg(long)]
    ops_only: bool,
    /// Only the FMA probe: the full (0.5 s dispatches) and quick (0.2 s) readings, three of each,
    /// alternated, to see how far this device's peak moves between readings
    #[arg(long)]
    probe: bool,
    /// Read the FMA probe right before and after every end-to-end stage, and give each stage's
    /// share of the larger reading beside the share of the run's one probe (this machine's peak
    /// moves by 2-3x within an hour)
    #[arg(long)]
    probe_stages: bool,
    /// Run only the small model (with --released DIR: the released-dimension one), once to
    /// compile and once under the per-kernel profiler (every dispatch timed alone), and print
    /// where its time goes, per kernel and per stage, with GFLOP/s (writes no results files).
    /// With --cold-start: also a third start, without the cache, under the profiler.
    #[arg(long)]
    profile: bool,
    /// Only the cold start of the released-layout files in this folder (written by
    /// benches/make_released_random.py; `--layers N` there for fewer DiT blocks): the first
    /// start (merges, writes the merged-weights cache) and the second (reads it), timed by
    /// part, beside the merges' FLOPs as plain linear layers; writes
    /// `<out>/cold_start_<blocks>.json` and prints its table row.
    #[arg(long)]
    cold_start: Option<PathBuf>,
    /// Only the LoRA merges of one released DiT layer (the ten rank-1024 bf16 merges, random
    /// values), once to compile and once under the per-kernel profiler, beside a plain linear
    /// layer of the same FLOPs: where a cold start's merge time goes.
    #[arg(long)]
    merges: bool,
    /// LoRA rank of --merges (the released checkpoint's is 1024).
    #[arg(long, default_value_t = 1024)]
    merge_rank: usize,
    /// Do not run the PyTorch reference.
    #[arg(long)]
    no_torch: bool,
    /// Request no optional device features (subgroups, f16, timestamps): the portable kernels.
    #[arg(long)]
    portable: bool,
    /// Kernel family: auto (the device's: CPU family on CPU devices, GPU family elsewhere;
    /// TRACKCRAFT3R_KERNELS overrides auto), cpu or gpu.
    #[arg(long, default_value = "auto", value_parser = ["auto", "cpu", "gpu"])]
    kernels: String,
    /// Operand precision of the GPU family's GEMM, convolution and attention: auto (f16 on
    /// GPUs with f16 shaders), f32 or f16.
    #[arg(long, default_value = "auto", value_parser = ["auto", "f32", "f16"])]
    precision: String,
    /// Create the GPU family's trusted kernels with wgpu's bounds checks too (what the checks
    /// cost: run the op bench with and without).
    #[arg(long)]
    checked_shaders: bool,
    /// Where the load's LoRA merges run: auto (on the host when the device is a CPU one),
    /// device or host.
    #[arg(long, default_value = "auto", value_parser = ["auto", "device", "host"])]
    merge: String,
    /// With --cold-start: also a start without the cache on a second backend that merges in
    /// the other place (device against host), side by side in the same run.
    #[arg(long)]
    compare_merges: bool,
    /// Shapes of the op-throughput section: default (the table's, sized for a CPU device) or
    /// released (the released model's at 448 x 448, 12 frames: for GPUs). --quick overrides.
    #[arg(long, default_value = "default", value_parser = ["default", "released"])]
    op_sizes: String,
    /// With --ops-only: also write the op results (and the machine, the FMA peaks) as JSON here.
    #[arg(long)]
    ops_json: Option<PathBuf>,
    /// Adapter name filter (else TRACKCRAFT3R_ADAPTER, else the best adapter).
    #[arg(long)]
    adapter: Option<String>,
    /// Frames of the small-model clip.
    #[arg(long, default_value_t = 12)]
    small_frames: usize,
    /// Resolution of the small-model clip (multiples of 16).
    #[arg(long, default_value_t = 128)]
    small_height: usize,
    #[arg(long, default_value_t = 224)]
    small_width: usize,
    /// Video lengths of the scaling run (tiny model, interleaved clips of 12 frames).
    #[arg(long, value_delimiter = ',', default_values_t = [12, 24, 36, 48])]
    lengths: Vec<usize>,
    /// Run only the released-size case: the folder written by benches/make_released_random.py
    /// (diffusion_pytorch_model.safetensors, model.safetensors, null_context.safetensors in the
    /// released layout and dtype), one clip of --released-frames at --released-height x
    /// --released-width; writes `<out>/released.json` and prints its table row.
    #[arg(long)]
    released: Option<PathBuf>,
    /// Run only DA3's forward from this model folder (config.json + model.safetensors, as the
    /// Hub has them or as the package's save_pretrained writes them) on random frames: seconds,
    /// GFLOP/s beside the FMA probe read right before and after, peak memory; with --profile,
    /// per kernel too. Writes `<out>/da3.json`
    #[arg(long)]
    da3: Option<PathBuf>,
    /// Views of each --da3 forward (one forward per value)
    #[arg(long, num_args = 1.., default_value = "1")]
    da3_views: Vec<usize>,
    /// Frame size of --da3 (multiples of 14, as DA3's input processor makes them)
    #[arg(long, default_value_t = 336)]
    da3_height: usize,
    #[arg(long, default_value_t = 504)]
    da3_width: usize,
    #[arg(long, default_value_t = 12)]
    released_frames: usize,
    #[arg(long, default_value_t = 64)]
    released_height: usize,
    #[arg(long, default_value_t = 96)]
    released_width: usize,
    /// Only streaming's cost: the small model with resident and with streamed DiT weights,
    /// alternated (resident, streamed, resident, streamed) after a warm-up run, in one
    /// process; writes `<out>/streaming.json` and `.md`.
    #[arg(long)]
    streaming: bool,
    /// Only f16 activation storage's cost: the small model on one load with f32 and f16 DiT
    /// activations, alternated (f32, f16, f32, f16) after a warm-up run of each, in one
    /// process; writes `<out>/activations.json` and `.md`.
    #[arg(long)]
    activations_cost: bool,
    /// Only video decoding: frames/s of the native H.264 decoder at 480p and 1080p beside
    /// ffmpeg's on the same files (needs ffmpeg on PATH; no GPU); writes `<out>/video.json` and `.md`.
    #[arg(long)]
    video: bool,
    /// The released-size case with the DiT weights resident, streamed, or both side by side
    /// in one run (each on a fresh model load).
    #[arg(long, default_value = "resident", value_parser = ["resident", "streamed", "both"])]
    released_weights: String,
    /// The released-size case with the DiT's activations stored as f32, f16, or both side by
    /// side (both on each model load).
    #[arg(long, default_value = "f32", value_parser = ["f32", "f16", "both"])]
    released_activations: String,
}

/// Peak resident set size of this process so far (Linux `VmHWM`), in bytes.
pub(crate) fn peak_rss() -> Option<u64> {
    let s = std::fs::read_to_string("/proc/self/status").ok()?;
    let kb = s
        .lines()
        .find_map(|l| l.strip_prefix("VmHWM:"))?
        .trim()
        .trim_end_matches("kB")
        .trim();
    kb.parse::<u64>().ok().map(|k| k * 1024)
}

/// Reset the peak resident set size to the current one (Linux `clear_refs` 5), so that
/// [`peak_rss`] reports the peak of what follows; false where the kernel refuses.
pub(crate) fn reset_peak_rss() -> bool {
    std::fs::write("/proc/self/clear_refs", "5").is_ok()
}

/// The released-layout files of `dir` (benches/make_released_random.py) opened and planned,
/// with the null context and the seconds it took.
pub(crate) fn open_released(dir: &Path) -> Result<(Weights, RawTensor<'static>, f64)> {
    let t = std::time::Instant::now();
    let w = Weights::open(
        dir.join("diffusion_pytorch_model.safetensors"),
        dir.join("model.safetensors"),
        None,
    )
    .with_context(|| format!("opening the released-layout files in {}", dir.display()))?;
    let null = read_null_context(&dir.join("null_context.safetensors"))?;
    Ok((w, null, t.elapsed().as_secs_f64()))
}

/// The whole released size, end to end: load (with the 300 rank-1024 merges), then one clip
/// stage by stage; measured peak device memory beside the planner's, host peak RSS, finite
/// outputs (run_case fails otherwise).
fn released_case(be: &GpuBackend, args: &Args, dir: &Path, machine: &Value) -> Result<()> {
    let (w, null, open) = open_released(dir)?;
    // The full probe: the quick one (0.2 s dispatches) has read a quarter of it on lavapipe.
    let peak = ops::fma_peak(be, "f32", false)?;
    eprintln!("FMA peak (f32): {peak:.1} GFLOP/s");
    let (f, h, wd) = (args.released_frames, args.released_height, args.released_width);
    let clip = synth::clip(f, h, wd);
    eprintln!("released size: {f} frames at {h} x {wd} (files opened and planned in {open:.2}s)");
    let modes: Vec<WeightsMode> = match args.released_weights.as_str() {
        "both" => vec![WeightsMode::Resident, WeightsMode::Streamed],
        m => vec![m.parse()?],
    };
    let acts: Vec<Activations> = match args.released_activations.as_str() {
        "both" => vec![Activations::F32, Activations::F16],
        a => vec![a.parse()?],
    };
    let mut cases = Vec::new();
    for mode in modes {
        cases.extend(e2e::run_case_acts(
            be,
            "released (random weights)",
            &w,
            &null,
            &clip,
            mode,
            &acts,
        )?);
    }
    // The layers the files hold (make_released_random.py --layers N writes fewer than 30).
    let layers = w.config().dit.num_layers;
    let mut results = Vec::new();
    let mut rows = Vec::new();
    for mut r in cases {
        let (mode, act) = (
            r["weights_mode"].as_str().unwrap_or("?").to_string(),
            r["activations"].as_str().unwrap_or("?").to_string(),
        );
        let rss = peak_rss();
        r["host_peak_rss_bytes"] = json!(rss);
        r["open_seconds"] = json!(open);
        let s = &r["seconds"];
        let m = &r["memory"];
        let mibv = |v: &Value| e2e::mib(v.as_u64().unwrap_or(0));
        let row = format!(
        "| released (random weights, {layers} of 30 layers, bf16), {mode} weights, {act} activations | {f} x {h} x {wd} | {:.1} | {:.2} | {:.1} | {:.1} | {:.1} | {:.1} | {:.0} | {:.0} | {:.0} | {:.0} | {} |",
        s["load_merge"].as_f64().unwrap_or(0.0),
        s["preprocess"].as_f64().unwrap_or(0.0),
        s["encode"].as_f64().unwrap_or(0.0),
        s["dit"].as_f64().unwrap_or(0.0),
        s["decode"].as_f64().unwrap_or(0.0),
        s["total"].as_f64().unwrap_or(0.0),
        mibv(&m["run_peak_bytes"]),
        mibv(&r["predicted"]["peak_bytes"]),
        mibv(&m["load_peak_bytes"]),
        e2e::mib(rss.unwrap_or(0)),
        if m["within_plan"].as_bool() == Some(true) { "yes" } else { "NO" },
    );
        rows.push(row);
        r["fma_peak_gflops_f32"] = json!(peak);
        r["stage_table"] = json!(e2e::stage_table(&r, peak));
        results.push(r);
    }
    println!(
        "| case | frames x H x W | load+merge s | preprocess s | encode s | DiT s | decode s | total s | run peak MiB | predicted MiB | load peak MiB | host peak RSS MiB | within plan |"
    );
    println!("| --- | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | --- |");
    for row in &rows {
        println!("{row}");
    }
    for r in &results {
        println!(
            "\nWork per stage ({} weights, {} activations; FLOPs and bytes counted from the dispatched shapes):\n\n{}",
            r["weights_mode"].as_str().unwrap_or("?"),
            r["activations"].as_str().unwrap_or("?"),
            r["stage_table"].as_str().unwrap_or("")
        );
    }
    std::fs::create_dir_all(&args.out).with_context(|| format!("creating {}", args.out.display()))?;
    let (released, table_row) = if results.len() == 1 {
        (results.remove(0), json!(rows.remove(0)))
    } else {
        (json!(results), json!(rows))
    };
    let report = json!({"machine": machine, "released": released, "table_row": table_row,
                        "command": std::env::args().collect::<Vec<_>>().join(" ")});
    let js = serde_json::to_string_pretty(&report)?;
    tc3r_io::atomic_write(&args.out.join("released.json"), |f| {
        std::io::Write::write_all(f, js.as_bytes())
    })?;
    Ok(())
}

/// [`e2e::run_case`] twice: the first run compiles the case's shader pipelines (kept in
/// `seconds.first_run_total`), the second is the measurement.
fn warm_case(be: &GpuBackend, name: &str, w: &Weights, null: &RawTensor<'_>, clip: &tc3r_track::Clip) -> Result<Value> {
    let cold = e2e::run_case(be, name, w, null, clip, WeightsMode::Resident)?;
    let mut warm = e2e::run_case(be, name, w, null, clip, WeightsMode::Resident)?;
    warm["seconds"]["first_run_total"] = cold["seconds"]["total"].clone();
    Ok(warm)
}

/// The random-weight small model (seed 7) at the clip size asked for, its clip and config.
fn small_model(args: &Args) -> Result<(synth::SynthModel, tc3r_track::Clip, Config)> {
    let mut sc = synth::SynthConfig::small();
    sc.height = args.small_height;
    sc.width = args.small_width;
    let small = synth::build_model(&sc, 7);
    let clip = synth::clip(args.small_frames, sc.height, sc.width);
    let cfg = Config::from_json_str(&small.config_json, Path::new("small/config.json"))?;
    Ok((small, clip, cfg))
}

/// The small model planned as weights, with its null context and clip.
fn small_weights(args: &Args) -> Result<(Weights, RawTensor<'static>, tc3r_track::Clip)> {
    let (small, clip, cfg) = small_model(args)?;
    let null = RawTensor::from_f32(
        "null_context",
        vec![small.text_len, small.text_dim],
        &small.null_context,
    );
    let w = Weights::from_sources(Box::new(small.base), Box::new(small.ckpt), Some(&cfg))?;
    Ok((w, null, clip))
}

/// Print a side-by-side measurement's table and write it as `<out>/<stem>.md` and, with the
/// machine, the runs and the command, `<out>/<stem>.json`.
fn write_side_by_side(args: &Args, stem: &str, machine: &Value, runs: &[Value], md: &str) -> Result<()> {
    print!("{md}");
    std::fs::create_dir_all(&args.out).with_context(|| format!("creating {}", args.out.display()))?;
    let report = json!({"machine": machine, "runs": runs, "table": md,
                        "command": std::env::args().collect::<Vec<_>>().join(" ")});
    let js = serde_json::to_string_pretty(&report)?;
    tc3r_io::atomic_write(&args.out.join(format!("{stem}.json")), |f| {
        std::io::Write::write_all(f, js.as_bytes())
    })?;
    let page = format!("{}\n{md}", machine_line(machine));
    tc3r_io::atomic_write(&args.out.join(format!("{stem}.md")), |f| {
        std::io::Write::write_all(f, page.as_bytes())
    })?;
    Ok(())
}

/// `--activations-cost`: the small model's run with f32 and f16 DiT activations side by side,
/// on one load.
fn activations_cost(be: &GpuBackend, args: &Args, machine: &Value) -> Result<()> {
    let (w, null, clip) = small_weights(args)?;
    let name = "small (random weights)";
    eprintln!("{name}: a first run of each storage compiles the pipelines");
    let (f32a, f16a) = (Activations::F32, Activations::F16);
    let all = e2e::run_case_acts(
        be,
        name,
        &w,
        &null,
        &clip,
        WeightsMode::Resident,
        &[f32a, f16a, f32a, f16a, f32a, f16a],
    )?;
    let runs = &all[2..];
    let mean = |act: &str, key: &str| -> f64 {
        runs.iter()
            .filter(|r| r["activations"] == act)
            .map(|r| f(&r["seconds"][key]))
            .sum::<f64>()
            / 2.0
    };
    let peak = |act: &str| {
        runs.iter()
            .find(|r| r["activations"] == act)
            .map(|r| e2e::mib(r["memory"]["run_peak_bytes"].as_u64().unwrap_or(0)))
            .unwrap_or(0.0)
    };
    let dit_peak = |act: &str| {
        runs.iter()
            .find(|r| r["activations"] == act)
            .map(|r| e2e::mib(r["predicted"]["dit_activation_bytes"].as_u64().unwrap_or(0)))
            .unwrap_or(0.0)
    };
    let mut md = format!(
        "{name}, {} x {} x {}, resident weights, one load, mean of two alternated runs each (after a warm-up run of each):\n\n\
         | DiT activations | DiT s | total s | run peak MiB | planned DiT stage MiB |\n| --- | ---: | ---: | ---: | ---: |\n",
        clip.frames, clip.height, clip.width
    );
    for act in ["f32", "f16"] {
        md += &format!(
            "| {act} | {:.2} | {:.2} | {:.1} | {:.1} |\n",
            mean(act, "dit"),
            mean(act, "total"),
            peak(act),
            dit_peak(act)
        );
    }
    md += &format!(
        "\nf16 / f32: DiT {:.3}x, whole run {:.3}x\n",
        mean("f16", "dit") / mean("f32", "dit"),
        mean("f16", "total") / mean("f32", "total")
    );
    write_side_by_side(args, "activations", machine, runs, &md)
}

/// `--streaming`: the small model's run with resident and streamed DiT weights side by side.
fn streaming_cost(be: &GpuBackend, args: &Args, machine: &Value) -> Result<()> {
    let (w, null, clip) = small_weights(args)?;
    let name = "small (random weights)";
    eprintln!("{name}: a first run compiles the pipelines");
    e2e::run_case(be, name, &w, &null, &clip, WeightsMode::Resident)?;
    let mut runs = Vec::new();
    for mode in [
        WeightsMode::Resident,
        WeightsMode::Streamed,
        WeightsMode::Resident,
        WeightsMode::Streamed,
    ] {
        runs.push(e2e::run_case(be, name, &w, &null, &clip, mode)?);
    }
    let sum = |mode: &str, key: &str| -> f64 {
        runs.iter()
            .filter(|r| r["weights_mode"] == mode)
            .map(|r| f(&r["seconds"][key]))
            .sum::<f64>()
            / 2.0
    };
    let peak = |mode: &str| {
        runs.iter()
            .find(|r| r["weights_mode"] == mode)
            .map(|r| e2e::mib(r["memory"]["run_peak_bytes"].as_u64().unwrap_or(0)))
            .unwrap_or(0.0)
    };
    let mut md = format!(
        "{name}, {} x {} x {}, mean of two alternated runs each:\n\n\
         | weights | load+merge s | DiT s | total s | run peak MiB |\n| --- | ---: | ---: | ---: | ---: |\n",
        clip.frames, clip.height, clip.width
    );
    for mode in ["resident", "streamed"] {
        md += &format!(
            "| {mode} | {:.2} | {:.2} | {:.2} | {:.1} |\n",
            sum(mode, "load_merge"),
            sum(mode, "dit"),
            sum(mode, "total"),
            peak(mode)
        );
    }
    md += &format!(
        "\nstreamed / resident: DiT {:.3}x, whole run {:.3}x\n",
        sum("streamed", "dit") / sum("resident", "dit"),
        sum("streamed", "total") / sum("resident", "total")
    );
    write_side_by_side(args, "streaming", machine, &runs, &md)
}

/// `--profile`: the small model's per-kernel time split, or with `--released DIR` the
/// released-dimension model's (its clip size from `--released-frames/-height/-width`).
fn profile_small(be: &GpuBackend, args: &Args) -> Result<()> {
    let (w, null, clip, name) = match &args.released {
        Some(dir) => {
            let (w, null, _) = open_released(dir)?;
            let clip = synth::clip(args.released_frames, args.released_height, args.released_width);
            let layers = w.config().dit.num_layers;
            (
                w,
                null,
                clip,
                format!("released (random weights, {layers} of 30 layers, bf16)"),
            )
        }
        None => {
            let (w, null, clip) = small_weights(args)?;
            (w, null, clip, "small (random weights)".to_string())
        }
    };
    let name = name.as_str();
    eprintln!("{name}: a first run compiles the pipelines");
    e2e::run_case(be, name, &w, &null, &clip, WeightsMode::Resident)?;
    eprintln!("{name}: the profiled run");
    be.start_profile()?;
    let run = e2e::run_case(be, name, &w, &null, &clip, WeightsMode::Resident)?;
    let times = be.take_profile()?;
    let peak = ops::fma_peak(be, "f32", false)?;
    let quick = ops::fma_peak(be, "f32", true)?;
    println!("FMA peak (f32, benches/shaders/peak_fma.wgsl): {peak:.1} GFLOP/s (the quick probe: {quick:.1})\n");
    print!("{}", profile_markdown(&run, &times, peak));
    println!(
        "\nWork per stage of the profiled run (each dispatch waited for alone, so the seconds are the kernels' plus \
         the waits):\n\n{}",
        e2e::stage_table(&run, peak)
    );
    Ok(())
}

pub(crate) fn profile_markdown(run: &Value, detailed: &[KernelTime], peak: f64) -> String {
    let times = KernelTime::per_kernel(detailed);
    let total: f64 = times.iter().map(|k| k.seconds).sum();
    let mut s = format!(
        "{}, {} x {} x {}: {:.2} s in kernels, {:.2} s for the profiled run (every dispatch waited for alone)\n\n",
        run["case"].as_str().unwrap_or("?"),
        run["frames"],
        run["height"],
        run["width"],
        total,
        f(&run["seconds"]["total"])
    );
    s += &format!(
        "| op | kernel | calls | seconds | % of kernel time | GFLOP | GFLOP/s | % of f32 FMA peak ({peak:.1}) | GB bound | GB/s |\n\
         | --- | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |\n"
    );
    let row = |k: &KernelTime, name: String| {
        let (gflop, gb) = (k.flops as f64 / 1e9, k.bytes as f64 / 1e9);
        let secs = k.seconds.max(1e-12);
        format!(
            "| {} | {name} | {} | {:.3} | {:.1} | {gflop:.2} | {} | {} | {gb:.3} | {:.2} |\n",
            k.op,
            k.calls,
            k.seconds,
            100.0 * k.seconds / total.max(1e-12),
            if k.flops > 0 {
                format!("{:.2}", gflop / secs)
            } else {
                "-".into()
            },
            if k.flops > 0 {
                format!("{:.1}", 100.0 * gflop / secs / peak.max(1e-12))
            } else {
                "-".into()
            },
            gb / secs
        )
    };
    for k in &times {
        s += &row(k, k.kernel.clone());
    }
    // The same time by dispatch shape: which shapes of a kernel are slow.
    const SHAPES: usize = 25;
    s += &format!(
        "\nThe {SHAPES} longest (kernel, constants, shape) entries of {}:\n\n\
         | op | kernel, constants, parameters | calls | seconds | % of kernel time | GFLOP | GFLOP/s | % of f32 FMA peak ({peak:.1}) | GB bound | GB/s |\n\
         | --- | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |\n",
        detailed.len()
    );
    for k in detailed.iter().take(SHAPES) {
        s += &row(k, format!("{} ({})", k.kernel, k.detail));
    }
    s
}

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn cpu_model() -> String {
    std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("model name"))
                .and_then(|l| l.split(':').nth(1))
                .map(|s| s.trim().to_string())
        })
        .unwrap_or_else(|| "unknown CPU".into())
}

fn main() -> Result<()> {
    let args = Args::parse();
    if args.video {
        let cores = std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1);
        return video::run(&args.out, &json!({"cpu": cpu_model(), "cores": cores}), args.quick);
    }
    let kernels = match args.kernels.as_str() {
        "cpu" => KernelFamily::Cpu,
        "gpu" => KernelFamily::Gpu,
        _ => KernelFamily::Auto,
    };
    let op_sizes = match (args.quick, args.op_sizes.as_str()) {
        (true, _) => ops::OpSizes::Quick,
        (false, "released") => ops::OpSizes::Released,
        _ => ops::OpSizes::Default,
    };
    let be = GpuBackend::new(GpuOptions {
        adapter: args.adapter.clone(),
        no_optional_features: args.portable,
        kernels,
        precision: args.precision.parse()?,
        checked_shaders: args.checked_shaders,
        merge: args.merge.parse()?,
        ..Default::default()
    })?;
    let info = be.adapter_info().clone();
    let cores = std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1);
    let machine = json!({
        "adapter": info.name, "backend": format!("{:?}", info.backend),
        "device_type": format!("{:?}", info.device_type), "driver": info.driver, "driver_info": info.driver_info,
        "cpu": cpu_model(), "cores": cores, "shader_f16": be.features().shader_f16,
        "subgroup": be.features().subgroup, "subgroup_sizes": [info.subgroup_min_size, info.subgroup_max_size],
        "max_binding_bytes": be.max_binding_bytes(),
        "kernel_family": format!("{:?}", be.kernel_family()),
        "precision": format!("{:?}", be.precision()),
        "merges": format!("{:?}", be.merge_place()),
        "checked_shaders": args.checked_shaders,
        "max_workgroup_storage_bytes": be.limits().max_compute_workgroup_storage_size,
    });
    eprintln!(
        "adapter: {} ({:?}, {}), {} cores; shader f16 {}, subgroups {} (size {}..{}); {:?} kernel family, {:?}",
        info.name,
        info.backend,
        info.driver,
        cores,
        be.features().shader_f16,
        be.features().subgroup,
        info.subgroup_min_size,
        info.subgroup_max_size,
        be.kernel_family(),
        be.precision()
    );

    if let Some(dir) = &args.cold_start {
        let other = if args.compare_merges {
            let place = match be.merge_place() {
                MergePlace::Host => MergePlace::Device,
                _ => MergePlace::Host,
            };
            Some(GpuBackend::new(GpuOptions {
                adapter: args.adapter.clone(),
                no_optional_features: args.portable,
                kernels,
                precision: args.precision.parse()?,
                checked_shaders: args.checked_shaders,
                merge: place,
                ..Default::default()
            })?)
        } else {
            None
        };
        return cold::cold_start(&be, other.as_ref(), dir, &args.out, &machine, args.profile);
    }
    e2e::probe_stages(args.probe_stages);
    if args.probe {
        for i in 0..3 {
            let full = ops::fma_peak(&be, "f32", false)?;
            let quick = ops::fma_peak(&be, "f32", true)?;
            println!("reading {}: full {full:.1} GFLOP/s, quick {quick:.1} GFLOP/s", i + 1);
        }
        return Ok(());
    }
    if let Some(dir) = &args.da3 {
        let (v, h, w) = (&args.da3_views, args.da3_height, args.da3_width);
        return da3::run(&be, dir, v, h, w, &args.out, &machine, args.profile);
    }
    if args.profile {
        return profile_small(&be, &args);
    }
    if args.merges {
        return ops::merge_profile(&be, args.merge_rank);
    }
    if let Some(dir) = &args.released {
        return released_case(&be, &args, dir, &machine);
    }
    if args.streaming {
        return streaming_cost(&be, &args, &machine);
    }
    if args.activations_cost {
        return activations_cost(&be, &args, &machine);
    }

    eprintln!("FMA peak");
    let peak_f32 = ops::fma_peak(&be, "f32", args.quick)?;
    let peak_f16 = if be.features().shader_f16 {
        Some(ops::fma_peak(&be, "f16", args.quick)?)
    } else {
        None
    };
    eprintln!("  f32 {peak_f32:.2} GFLOP/s, f16 {peak_f16:?}");

    eprintln!("ops");
    let mut op_results = ops::op_cases(&be, peak_f32, op_sizes)?;
    if be.features().subgroup_size.is_some() {
        // The same cases through the portable entry points, on a second device without
        // optional features: the subgroup kernels' gain, measured side by side.
        eprintln!("ops, portable entry points (a device without optional features)");
        let portable = GpuBackend::new(GpuOptions {
            adapter: args.adapter.clone(),
            no_optional_features: true,
            kernels,
            precision: tc3r_gpu::gpu::Precision::F32,
            ..Default::default()
        })?;
        let other = ops::op_cases(&portable, peak_f32, op_sizes)?;
        for (o, p) in op_results.iter_mut().zip(&other) {
            o["kernels"] = json!("subgroup");
            o["portable_seconds"] = p["seconds"].clone();
            o["portable_fraction_of_peak"] = p["fraction_of_peak"].clone();
        }
    }
    if args.ops_only {
        let md = ops_markdown(&op_results, peak_f32, peak_f16);
        print!("{md}");
        if let Some(path) = &args.ops_json {
            let report = json!({
                "machine": machine, "fma_peak_gflops": {"f32": peak_f32, "f16": peak_f16},
                "ops": op_results, "table": md, "op_sizes": format!("{op_sizes:?}"),
                "command": std::env::args().collect::<Vec<_>>().join(" "),
            });
            let js = serde_json::to_string_pretty(&report)?;
            tc3r_io::atomic_write(path, |f| std::io::Write::write_all(f, js.as_bytes()))
                .with_context(|| format!("writing {}", path.display()))?;
        }
        return Ok(());
    }

    eprintln!("end to end");
    let script = root().join("benches/torch_ref.py");
    let tiny_dir = root().join("tests/golden/tiny");
    let tiny_cfg = Config::from_file(tiny_dir.join("config.json"))?;
    let tiny_settings = tc3r_track::Settings::from_file(tiny_dir.join("config.json"))?;
    let tiny_w = Weights::open(
        tiny_dir.join("base_dit.safetensors"),
        tiny_dir.join("trackcraft3r.safetensors"),
        Some(&tiny_cfg),
    )?;
    let tiny_null = read_null_context(&tiny_dir.join("null_context.safetensors"))?;
    let tiny_clip = synth::clip_from_npz(&tiny_dir.join("input.npz"))?;
    let mut cases = Vec::new();
    let mut tiny = warm_case(&be, "tiny (golden)", &tiny_w, &tiny_null, &tiny_clip)?;
    if !args.no_torch {
        tiny["torch"] = e2e::torch_reference(&script, &tiny_dir)?;
    }
    cases.push(tiny);

    let (small, small_clip, small_cfg) = small_model(&args)?;
    let small_dir = std::env::temp_dir().join(format!("tc3r-bench-small-{}", std::process::id()));
    if !args.no_torch {
        synth::write_case(&small_dir, &small, &small_clip)?;
    }
    let null = RawTensor::from_f32(
        "null_context",
        vec![small.text_len, small.text_dim],
        &small.null_context,
    );
    let small_w = Weights::from_sources(Box::new(small.base), Box::new(small.ckpt), Some(&small_cfg))?;
    let mut sres = warm_case(&be, "small (random weights)", &small_w, &null, &small_clip)?;
    if !args.no_torch {
        let r = e2e::torch_reference(&script, &small_dir);
        let _ = std::fs::remove_dir_all(&small_dir);
        sres["torch"] = r?;
    }
    cases.push(sres);
    drop(small_w);

    eprintln!("scaling (tiny model, interleaved clips of 12 frames)");
    let scale = e2e::scaling(&be, &tiny_w, &tiny_settings, &tiny_null, &args.lengths)?;

    eprintln!("memory plan of the released model");
    let manifest = root().join("tests/golden/real_checkpoint_manifest.json");
    let (real_json, line) = e2e::released_model_plan(&manifest, 12, 448, 448)?;
    let (real_832, line_832) = e2e::released_model_plan(&manifest, 12, 480, 832)?;
    eprintln!("  {line}\n  {line_832}");
    let real_json = json!({"448x448": real_json, "480x832": real_832});

    let report = json!({
        "machine": machine,
        "fma_peak_gflops": {"f32": peak_f32, "f16": peak_f16},
        "ops": op_results, "end_to_end": cases, "scaling": scale, "released_model_plan": real_json,
        "quick": args.quick,
        "command": std::env::args().collect::<Vec<_>>().join(" "),
    });
    std::fs::create_dir_all(&args.out).with_context(|| format!("creating {}", args.out.display()))?;
    let js = serde_json::to_string_pretty(&report)?;
    tc3r_io::atomic_write(&args.out.join("latest.json"), |f| {
        std::io::Write::write_all(f, js.as_bytes())
    })?;
    let md = markdown(&report);
    tc3r_io::atomic_write(&args.out.join("latest.md"), |f| {
        std::io::Write::write_all(f, md.as_bytes())
    })?;
    eprintln!("wrote {}/latest.json and latest.md", args.out.display());
    print!("{md}");
    Ok(())
}

fn f(v: &Value) -> f64 {
    v.as_f64().unwrap_or(f64::NAN)
}

fn mb(v: &Value) -> String {
    format!("{:.1}", f(v) / (1u64 << 20) as f64)
}

/// The op-throughput table (markdown rows).
fn ops_table(s: &mut String, ops: &[Value]) {
    // With subgroup kernels, the portable entry points' times beside them (same cases).
    let both = ops.iter().any(|o| !o["portable_seconds"].is_null());
    let _ = write!(s, "| op | shape | dtype | ms | GFLOP/s | % of f32 peak |");
    if both {
        let _ = write!(s, " portable ms | portable % of peak | portable / subgroup time |");
    }
    let _ = write!(s, "\n| --- | --- | --- | ---: | ---: | ---: |");
    if both {
        let _ = write!(s, " ---: | ---: | ---: |");
    }
    let _ = writeln!(s);
    for o in ops {
        let _ = write!(
            s,
            "| {} | {} | {} | {:.1} | {:.2} | {:.1} |",
            o["op"].as_str().unwrap_or(""),
            o["shape"].as_str().unwrap_or(""),
            o["dtype"].as_str().unwrap_or(""),
            1e3 * f(&o["seconds"]),
            f(&o["gflops"]),
            100.0 * f(&o["fraction_of_peak"])
        );
        if both {
            let _ = write!(
                s,
                " {:.1} | {:.1} | {:.2} |",
                1e3 * f(&o["portable_seconds"]),
                100.0 * f(&o["portable_fraction_of_peak"]),
                f(&o["portable_seconds"]) / f(&o["seconds"]).max(1e-12)
            );
        }
        let _ = writeln!(s);
    }
}

/// `--ops-only` output: the measured peak and the op table.
fn ops_markdown(ops: &[Value], peak_f32: f64, peak_f16: Option<f64>) -> String {
    let mut s = String::new();
    let f16 = peak_f16.map_or("n/a".to_string(), |p| format!("{p:.1} GFLOP/s"));
    let _ = writeln!(s, "Measured FMA peak: f32 {peak_f32:.1} GFLOP/s, f16 {f16}.\n");
    ops_table(&mut s, ops);
    s
}

/// The line every result file starts with: the device and host the numbers come from.
fn machine_line(m: &Value) -> String {
    format!(
        "Machine: {} ({}, {}, driver {} {}), CPU {} x {} cores; shader f16: {}; subgroups: {} (size {}).\n",
        m["adapter"].as_str().unwrap_or(""),
        m["backend"].as_str().unwrap_or(""),
        m["device_type"].as_str().unwrap_or(""),
        m["driver"].as_str().unwrap_or(""),
        m["driver_info"].as_str().unwrap_or(""),
        m["cpu"].as_str().unwrap_or(""),
        m["cores"],
        m["shader_f16"],
        m["subgroup"],
        m["subgroup_sizes"][0]
    )
}

fn markdown(r: &Value) -> String {
    let mut s = String::new();
    let _ = writeln!(s, "{}", machine_line(&r["machine"]));
    let pk = &r["fma_peak_gflops"];
    let f16 = if pk["f16"].is_null() {
        "n/a (no SHADER_F16)".to_string()
    } else {
        format!("{:.1} GFLOP/s", f(&pk["f16"]))
    };
    let _ = writeln!(s, "Command: `{}`.\n", r["command"].as_str().unwrap_or(""));
    let _ = writeln!(
        s,
        "Measured FMA peak (benches/shaders/peak_fma.wgsl): f32 {:.1} GFLOP/s, f16 {f16}.\n",
        f(&pk["f32"])
    );
    ops_table(&mut s, r["ops"].as_array().map(Vec::as_slice).unwrap_or_default());
    let _ = writeln!(
        s,
        "\nEnd to end, one clip (seconds; the second of two runs, the first compiling the shader pipelines; ours / PyTorch float32 reference on the same machine):\n"
    );
    let _ = writeln!(
        s,
        "| case | frames x H x W | load+merge | preprocess | encode | DiT | decode | total | first run | torch total | ours/torch |\n| --- | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"
    );
    for c in r["end_to_end"].as_array().into_iter().flatten() {
        let sec = &c["seconds"];
        let tt = &c["torch"]["seconds"]["total"];
        let _ = writeln!(
            s,
            "| {} | {} x {} x {} | {:.2} | {:.2} | {:.2} | {:.2} | {:.2} | {:.2} | {:.2} | {} | {} |",
            c["case"].as_str().unwrap_or(""),
            c["frames"],
            c["height"],
            c["width"],
            f(&sec["load_merge"]),
            f(&sec["preprocess"]),
            f(&sec["encode"]),
            f(&sec["dit"]),
            f(&sec["decode"]),
            f(&sec["total"]),
            f(&sec["first_run_total"]),
            if tt.is_null() {
                "-".into()
            } else {
                format!("{:.2}", f(tt))
            },
            if tt.is_null() {
                "-".into()
            } else {
                format!("{:.2}", f(&sec["total"]) / f(tt))
            },
        );
    }
    for c in r["end_to_end"].as_array().into_iter().flatten() {
        let _ = writeln!(
            s,
            "\nWork per stage, {} ({} x {} x {}; FLOPs and bytes counted from the dispatched shapes):\n\n{}",
            c["case"].as_str().unwrap_or(""),
            c["frames"],
            c["height"],
            c["width"],
            e2e::stage_table(c, f(&pk["f32"]))
        );
    }
    let _ = writeln!(s, "\nTorch stages (seconds): ");
    for c in r["end_to_end"].as_array().into_iter().flatten() {
        let t = &c["torch"];
        if t.is_null() {
            continue;
        }
        let ts = &t["seconds"];
        let _ = writeln!(
            s,
            "- {}: load+merge {:.2}, preprocess {:.2}, encode {:.2}, DiT {:.2}, decode {:.2} (torch {}, {} threads, {})",
            c["case"].as_str().unwrap_or(""),
            f(&ts["load_merge"]),
            f(&ts["preprocess"]),
            f(&ts["encode"]),
            f(&ts["dit"]),
            f(&ts["decode"]),
            t["torch_version"].as_str().unwrap_or(""),
            t["threads"],
            t["device"].as_str().unwrap_or("")
        );
    }
    let _ = writeln!(
        s,
        "\nMemory (MiB): our peak GPU tensor memory (`Backend::memory()`, live tensors), the planner's prediction, what the device held for tensors with the buffer pool's cached buffers (released between stages), and the reference's peak (CPU: max RSS, and its growth over the RSS after importing torch):\n"
    );
    let _ = writeln!(
        s,
        "| case | weights | our peak | predicted | held with pool | torch peak RSS | torch RSS growth | ours/torch growth |\n| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"
    );
    for c in r["end_to_end"].as_array().into_iter().flatten() {
        let mem = &c["memory"];
        let t = &c["torch"];
        let (tp, tg, ratio) = if t.is_null() {
            ("-".into(), "-".into(), "-".into())
        } else {
            (
                mb(&t["peak_bytes"]),
                mb(&t["peak_growth_bytes"]),
                format!("{:.2}", f(&mem["peak_bytes"]) / f(&t["peak_growth_bytes"])),
            )
        };
        let _ = writeln!(
            s,
            "| {} | {} | {} | {} | {} | {tp} | {tg} | {ratio} |",
            c["case"].as_str().unwrap_or(""),
            mb(&mem["weights_bytes"]),
            mb(&mem["peak_bytes"]),
            mb(&c["predicted"]["peak_bytes"]),
            mb(&mem["held_peak_bytes"]),
        );
    }
    let _ = writeln!(
        s,
        "\nLong videos (tiny model, interleaved clips of at most 12 frames):\n\n| frames | clips | seconds | s/frame | peak MiB |\n| ---: | ---: | ---: | ---: | ---: |"
    );
    for v in r["scaling"].as_array().into_iter().flatten() {
        let _ = writeln!(
            s,
            "| {} | {} | {:.2} | {:.3} | {} |",
            v["frames"],
            v["clips"],
            f(&v["seconds"]),
            f(&v["seconds_per_frame"]),
            mb(&v["peak_bytes"])
        );
    }
    for key in ["448x448", "480x832"] {
        if let Some(line) = r["released_model_plan"][key]["summary"].as_str() {
            let _ = writeln!(s, "\n{line}");
        }
    }
    s
}
