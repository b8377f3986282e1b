//! DA3's forward on the device (`tc3r-bench --da3 DIR`): seconds, GFLOP and GB bound counted
//! from the dispatched shapes, GFLOP/s and its share of the FMA probe read right before and
//! right after the forward, and the measured peak device memory; with `--profile`, a third
//! forward under the per-kernel profiler. The PyTorch side of the comparison is
//! `benches/da3_vs_torch.py` (it needs the `depth-anything-3` package).

use std::path::Path;
use std::time::Instant;

use anyhow::{Context, Result};
use serde_json::{json, Value};
use tc3r_gpu::gpu::GpuBackend;
use tc3r_gpu::Backend;
use tc3r_model::da3::{Da3, Da3Input};

use crate::ops;

/// One forward per entry of `views`, each after a first forward that compiles its pipelines.
/// Writes `<out>/da3.json` and prints the table.
#[allow(clippy::too_many_arguments)]
pub fn run(
    be: &GpuBackend,
    dir: &Path,
    views: &[usize],
    height: usize,
    width: usize,
    out: &Path,
    machine: &Value,
    profile: bool,
) -> Result<()> {
    let t = Instant::now();
    let model = Da3::open(be, dir).with_context(|| format!("opening the DA3 model in {}", dir.display()))?;
    be.sync()?;
    let load = t.elapsed().as_secs_f64();
    let name = model.config().model_name.clone();
    eprintln!("{name}: loaded from {} in {load:.1}s", dir.display());
    let mut rows = Vec::new();
    let mut results = Vec::new();
    let mut profiles = String::new();
    for &v in views {
        let input = Da3Input::new(height, width, ops::rand_vec(v * 3 * height * width, 7))?;
        let t = Instant::now();
        model.forward(be, &input)?;
        let first = t.elapsed().as_secs_f64();
        be.trim_pool();
        let live0 = be.memory().0;
        be.reset_peak_memory();
        let before = ops::fma_peak(be, "f32", false)?;
        let w0 = be.work()?;
        let t = Instant::now();
        let o = model.forward(be, &input)?;
        let secs = t.elapsed().as_secs_f64();
        let work = be.work()?.since(w0);
        let peak_bytes = be.memory().1 - live0;
        let after = ops::fma_peak(be, "f32", false)?;
        anyhow::ensure!(o.depth.iter().all(|x| x.is_finite()), "{name}: non-finite depth");
        let gflop = work.flops as f64 / 1e9;
        let gflops = gflop / secs.max(1e-12);
        let share = 100.0 * gflops / before.max(after).max(1e-12);
        eprintln!("  {v} views: first {first:.1}s (compiles), forward {secs:.1}s, {gflops:.2} GFLOP/s, {share:.1}% of the larger probe");
        rows.push(format!(
            "| {name} | {v} | {height} x {width} | {first:.1} | {secs:.1} | {gflop:.1} | {gflops:.2} | {before:.1} / {after:.1} | {share:.1} | {:.2} | {} | {:.1} |",
            work.bytes as f64 / 1e9,
            work.dispatches,
            crate::e2e::mib(peak_bytes),
        ));
        results.push(
            json!({"model": name, "views": v, "height": height, "width": width, "first_seconds": first,
            "seconds": secs, "gflop": gflop, "gflops": gflops, "gbytes_bound": work.bytes as f64 / 1e9,
            "dispatches": work.dispatches, "peak_before": before, "peak_after": after,
            "percent_of_larger_peak": share, "peak_device_bytes": peak_bytes}),
        );
        if profile {
            be.start_profile()?;
            let t = Instant::now();
            model.forward(be, &input)?;
            let total = t.elapsed().as_secs_f64();
            let times = be.take_profile()?;
            let run = json!({"case": name, "frames": v, "height": height, "width": width,
                             "seconds": {"total": total}});
            profiles += &format!(
                "\n{v} views, profiled (every dispatch waited for alone; views are the table's frames):\n\n{}",
                crate::profile_markdown(&run, &times, before.max(after))
            );
        }
    }
    let table = format!(
        "| model | views | H x W | first forward s | forward s | GFLOP | GFLOP/s | probe before / after, GFLOP/s | % of the larger | GB bound | dispatches | pass peak MiB (beside the weights) |\n\
         | --- | ---: | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |\n{}\n",
        rows.join("\n")
    );
    println!("{table}{profiles}");
    std::fs::create_dir_all(out)?;
    let path = out.join("da3.json");
    let report = json!({"command": std::env::args().collect::<Vec<_>>().join(" "), "machine": machine,
                        "load_seconds": load, "runs": results});
    std::fs::write(&path, serde_json::to_string_pretty(&report)?)
        .with_context(|| format!("writing {}", path.display()))?;
    eprintln!("wrote {}", path.display());
    Ok(())
}
