//! `--cold-start DIR`: what a user waits for before the first clip, measured. The released
//! layout's files in `DIR` (benches/make_released_random.py, `--layers N` for fewer DiT
//! blocks) are loaded twice into a fresh merged-weights cache folder: the first start merges
//! every LoRA pair and writes the cache, the second reads the cache and merges nothing. Each
//! start is timed by part (the four VAE halves, the DiT blocks, the cache file); the merges'
//! FLOPs are set beside the same FLOPs run as plain bf16-weight linear layers on the same
//! device in the same process, the GEMM speed a merge should reach. With `--compare-merges`
//! a third start, without the cache, runs on a second backend that merges in the other place
//! (on the device where the first merges on the host, or the reverse), in the same process.

use std::path::Path;
use std::sync::Mutex;
use std::time::Instant;

use anyhow::{bail, Context, Result};
use serde_json::{json, Value};
use tc3r_gpu::gpu::GpuBackend;
use tc3r_gpu::{Backend, DType};
use tc3r_model::checkpoint::Weights;
use tc3r_model::{merge_cache_for, CacheOutcome, LoadOptions, TrackModel, WeightsMode};

use crate::ops;

/// One start: seconds to the end of the VAEs and of the DiT, the total, its cache outcome
/// and the host's peak resident set during it (bytes; `None` where it cannot be reset).
struct Start {
    vae: f64,
    dit: f64,
    total: f64,
    outcome: CacheOutcome,
    peak_rss: Option<u64>,
}

fn start(be: &GpuBackend, w: &Weights, null: &tc3r_weights::RawTensor<'_>, cache_dir: &Path) -> Result<Start> {
    let cache = merge_cache_for(cache_dir, w, null, &be.identity())?;
    let opts = LoadOptions {
        cache: Some(cache),
        ..LoadOptions::new(null, WeightsMode::Resident)
    };
    let rss_reset = crate::reset_peak_rss();
    let t = Instant::now();
    // (done, seconds since the start) of each part as it lands
    let marks = Mutex::new(Vec::new());
    let (model, outcome) = TrackModel::from_weights_with(be, w, &opts, &|done, _| {
        if let Ok(mut m) = marks.lock() {
            m.push((done, t.elapsed().as_secs_f64()));
        }
    })?;
    be.sync()?;
    let total = t.elapsed().as_secs_f64();
    let peak_rss = if rss_reset { crate::peak_rss() } else { None };
    drop(model);
    be.sync()?;
    be.trim_pool();
    let marks = marks.into_inner().unwrap_or_default();
    let at = |part: usize| marks.iter().find(|(d, _)| *d == part).map(|(_, s)| *s);
    let vae = at(4).context("the load reported no progress for the VAEs")?;
    let dit = marks.last().map(|(_, s)| *s).unwrap_or(total) - vae;
    Ok(Start {
        vae,
        dit,
        total,
        outcome,
        peak_rss,
    })
}

/// A start without the cache, timed whole.
fn uncached_start(be: &GpuBackend, w: &Weights, null: &tc3r_weights::RawTensor<'_>) -> Result<f64> {
    let t = Instant::now();
    let opts = LoadOptions::new(null, WeightsMode::Resident);
    let (model, _) = TrackModel::from_weights_with(be, w, &opts, &|_, _| {})?;
    be.sync()?;
    let total = t.elapsed().as_secs_f64();
    drop(model);
    be.sync()?;
    be.trim_pool();
    Ok(total)
}

pub fn cold_start(
    be: &GpuBackend,
    other: Option<&GpuBackend>,
    dir: &Path,
    out: &Path,
    machine: &Value,
    profile: bool,
) -> Result<()> {
    let (w, null, open) = crate::open_released(dir)?;
    let cfg = w.config().clone();
    let (layers, d, f) = (cfg.dit.num_layers, cfg.dit.dim, cfg.dit.ffn_dim);
    let Some(lora) = cfg.lora.clone() else {
        bail!(
            "{}: the checkpoint has no LoRA pairs, so there is nothing to merge",
            dir.display()
        );
    };
    let shapes = ops::dit_layer_lora_shapes(d, f);
    let flops_per_layer: f64 = shapes.iter().map(|(_, n, k)| 2.0 * (n * k * lora.rank) as f64).sum();
    eprintln!(
        "cold start: {layers} DiT blocks (dim {d}, ffn {f}), LoRA rank {}: {:.1} GFLOP of merges per block; files opened in {open:.2} s",
        lora.rank,
        flops_per_layer / 1e9
    );
    let cache_dir = std::env::temp_dir().join(format!("tc3r-cold-start-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&cache_dir);
    let result = (|| -> Result<(Start, Start, u64)> {
        eprintln!("cold start: first start (merges, writes the cache)");
        let first = start(be, &w, &null, &cache_dir)?;
        let CacheOutcome::Written(path) = &first.outcome else {
            bail!(
                "the first start should write a fresh cache, it reported: {}",
                first.outcome
            );
        };
        let cache_bytes = std::fs::metadata(path).map(|m| m.len()).unwrap_or(0);
        eprintln!("cold start: second start (reads the cache)");
        let second = start(be, &w, &null, &cache_dir)?;
        if !matches!(second.outcome, CacheOutcome::Hit(_)) {
            bail!("the second start should hit the cache, it reported: {}", second.outcome);
        }
        Ok((first, second, cache_bytes))
    })();
    let _ = std::fs::remove_dir_all(&cache_dir);
    let (first, second, cache_bytes) = result?;
    let compared = match other {
        Some(o) => {
            eprintln!(
                "cold start: a start without the cache, {:?} merges (the first start's: {:?})",
                o.merge_place(),
                be.merge_place()
            );
            Some((o.merge_place(), uncached_start(o, &w, &null)?))
        }
        None => None,
    };

    // The same FLOPs as one block's linear layers (bf16 weights, M = rank), same device.
    let bf16 = |n: usize, seed: u64| {
        let v = ops::rand_vec(n, seed);
        tc3r_dtype::from_f32(DType::BF16, &v).expect("bf16 is a float dtype")
    };
    let mut weights = Vec::new();
    for (i, (_, n, k)) in shapes.iter().enumerate() {
        weights.push(be.upload_raw(&[*n, *k], DType::BF16, &bf16(n * k, 40 + i as u64))?);
    }
    let refs: Vec<_> = weights.iter().collect();
    let gemm_layer = ops::linear_same_flops(be, &refs, lora.rank)?;
    drop(weights);

    let mut kernels = Vec::new();
    if profile {
        eprintln!("cold start: a third start without the cache, every dispatch waited for alone");
        be.start_profile()?;
        let t = Instant::now();
        let opts = LoadOptions::new(&null, WeightsMode::Resident);
        drop(TrackModel::from_weights_with(be, &w, &opts, &|_, _| {})?);
        be.sync()?;
        let wall = t.elapsed().as_secs_f64();
        let times = tc3r_gpu::gpu::KernelTime::per_kernel(&be.take_profile()?);
        let total: f64 = times.iter().map(|k| k.seconds).sum();
        println!(
            "Profiled start without the cache: {wall:.1} s, of which {total:.1} s in kernels ({:.0}%); the rest is \
             host work (reading, uploading) and waits\n",
            100.0 * total / wall.max(1e-9)
        );
        println!("| op | kernel | calls | seconds | % of wall |\n| --- | --- | ---: | ---: | ---: |");
        for k in times.iter().take(15) {
            println!(
                "| {} | {} | {} | {:.2} | {:.1} |",
                k.op,
                k.kernel,
                k.calls,
                k.seconds,
                100.0 * k.seconds / wall.max(1e-9)
            );
            kernels.push(json!({"op": k.op, "kernel": k.kernel, "calls": k.calls, "seconds": k.seconds}));
        }
        println!();
    }

    let per_block = first.dit / layers as f64;
    let merge_gflops = flops_per_layer / per_block / 1e9;
    let gemm_gflops = flops_per_layer / gemm_layer / 1e9;
    let mib = |b: Option<u64>| b.map_or_else(|| "?".to_string(), |b| format!("{:.0}", b as f64 / (1u64 << 20) as f64));
    let row = format!(
        "| {layers} | {open:.2} | {:.1} | {:.1} | {per_block:.2} | {merge_gflops:.2} | {gemm_layer:.2} | {gemm_gflops:.2} | {:.2} | {:.1} | {} | {:.1} | {} | {:.0} |",
        first.vae,
        first.dit,
        merge_gflops / gemm_gflops,
        first.total,
        mib(first.peak_rss),
        second.total,
        mib(second.peak_rss),
        cache_bytes as f64 / (1u64 << 20) as f64,
    );
    let header = "| DiT blocks | open s | first start: VAEs s | DiT (merge + cache write) s | s per block | merge GFLOP/s | same FLOPs as linear s | GEMM GFLOP/s | merge / GEMM speed | first start s | its host peak RSS MiB | second start (cache) s | its host peak RSS MiB | cache MiB |\n\
                  | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |";
    println!("{header}\n{row}");
    println!("\nFirst start's merges: {:?}.", be.merge_place());
    if let Some((place, secs)) = compared {
        println!(
            "Side by side, a start without the cache with {place:?} merges: {secs:.1} s (the first start above, \
             which also wrote the cache: {:.1} s; ratio {:.2}).",
            first.total,
            secs / first.total.max(1e-9)
        );
    }
    let report = json!({
        "machine": machine,
        "dir": dir.display().to_string(),
        "dit_blocks": layers,
        "lora_rank": lora.rank,
        "merge_gflop_per_block": flops_per_layer / 1e9,
        "open_seconds": open,
        "first_start": {"vae_seconds": first.vae, "dit_seconds": first.dit, "total_seconds": first.total,
                        "outcome": first.outcome.to_string(), "host_peak_rss_bytes": first.peak_rss},
        "second_start": {"vae_seconds": second.vae, "dit_seconds": second.dit, "total_seconds": second.total,
                         "outcome": second.outcome.to_string(), "host_peak_rss_bytes": second.peak_rss},
        "seconds_per_block": per_block,
        "merge_gflops": merge_gflops,
        "gemm_same_flops_seconds": gemm_layer,
        "gemm_gflops": gemm_gflops,
        "cache_bytes": cache_bytes,
        "merges": format!("{:?}", be.merge_place()),
        "compared_uncached_start": compared.map(|(p, s)| json!({"merges": format!("{p:?}"), "total_seconds": s})),
        "profiled_kernels": kernels,
        "table": format!("{header}\n{row}"),
        "command": std::env::args().collect::<Vec<_>>().join(" "),
    });
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let path = out.join(format!("cold_start_{layers}.json"));
    let js = serde_json::to_string_pretty(&report)?;
    tc3r_io::atomic_write(&path, |f| std::io::Write::write_all(f, js.as_bytes()))
        .with_context(|| format!("writing {}", path.display()))?;
    eprintln!("cold start: wrote {}", path.display());
    Ok(())
}
