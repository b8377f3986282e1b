//! Op throughput: the device's FMA peak, GEMM at the DiT's shapes, attention at head dim 128
//! and the VAE's 3x3 convolutions, as GFLOP/s and as a fraction of the measured peak.

use std::time::Instant;

use anyhow::{Context, Result};
use rand::{Rng, SeedableRng};
use serde_json::{json, Value};
use tc3r_gpu::gpu::{GpuBackend, GpuTensor};
use tc3r_gpu::{Act, Backend, DType};
use wgpu::util::DeviceExt;

const PEAK_WGSL: &str = include_str!("../shaders/peak_fma.wgsl");

/// Measured FMA peak in GFLOP/s for `scalar` ("f32" or "f16").
pub fn fma_peak(be: &GpuBackend, scalar: &str, quick: bool) -> Result<f64> {
    let dev = be.device();
    let mut src = PEAK_WGSL.replace("SCALAR", scalar);
    if scalar == "f16" {
        src = format!("enable f16;\n{src}");
    }
    let module = dev.create_shader_module(wgpu::ShaderModuleDescriptor {
        label: Some("peak_fma"),
        source: wgpu::ShaderSource::Wgsl(src.into()),
    });
    let pipeline = dev.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
        label: Some("peak_fma"),
        layout: None,
        module: &module,
        entry_point: Some("peak"),
        compilation_options: Default::default(),
        cache: None,
    });
    let wg = 256u32;
    let groups = 256u32;
    let threads = (wg * groups) as u64;
    let out = dev.create_buffer(&wgpu::BufferDescriptor {
        label: Some("peak out"),
        size: threads * 16,
        usage: wgpu::BufferUsages::STORAGE,
        mapped_at_creation: false,
    });
    let run = |iters: u32| -> Result<f64> {
        let u = dev.create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some("peak params"),
            contents: bytemuck::cast_slice(&[iters, 0, 0, 0]),
            usage: wgpu::BufferUsages::UNIFORM,
        });
        let bg = dev.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("peak"),
            layout: &pipeline.get_bind_group_layout(0),
            entries: &[
                wgpu::BindGroupEntry {
                    binding: 0,
                    resource: out.as_entire_binding(),
                },
                wgpu::BindGroupEntry {
                    binding: 1,
                    resource: u.as_entire_binding(),
                },
            ],
        });
        let mut enc = dev.create_command_encoder(&Default::default());
        {
            let mut pass = enc.begin_compute_pass(&Default::default());
            pass.set_pipeline(&pipeline);
            pass.set_bind_group(0, &bg, &[]);
            pass.dispatch_workgroups(groups, 1, 1);
        }
        let t0 = Instant::now();
        be.queue().submit([enc.finish()]);
        dev.poll(wgpu::PollType::wait_indefinitely())
            .map_err(|e| anyhow::anyhow!("poll: {e}"))?;
        Ok(t0.elapsed().as_secs_f64())
    };
    // Calibrate: double the loop until one dispatch takes long enough to time.
    let target = if quick { 0.2 } else { 0.5 };
    let mut iters = 16u32;
    let mut t = run(iters)?;
    while t < target && iters < (1 << 24) {
        iters *= 2;
        t = run(iters)?;
    }
    let best = (0..2).map(|_| run(iters)).collect::<Result<Vec<_>>>()?;
    let t = best.into_iter().fold(t, f64::min);
    let flops = threads as f64 * iters as f64 * 8.0 * 4.0 * 4.0 * 2.0;
    Ok(flops / t / 1e9)
}

/// Best wall time of `reps` runs of `f` (after one warm-up run that compiles the kernels).
pub fn time_op(be: &GpuBackend, reps: usize, mut f: impl FnMut() -> Result<()>) -> Result<f64> {
    f()?;
    be.sync()?;
    let mut best = f64::INFINITY;
    for _ in 0..reps.max(1) {
        let t0 = Instant::now();
        f()?;
        be.sync()?;
        best = best.min(t0.elapsed().as_secs_f64());
    }
    Ok(best)
}

pub fn rand_vec(n: usize, seed: u64) -> Vec<f32> {
    let mut r = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    (0..n).map(|_| r.gen_range(-1.0f32..1.0)).collect()
}

fn f16_bytes(v: &[f32]) -> Vec<u8> {
    tc3r_dtype::from_f32(DType::F16, v).expect("f16 is a float dtype")
}

fn entry(op: &str, shape: String, dtype: &str, secs: f64, flops: f64, peak: f64) -> Value {
    let gflops = flops / secs / 1e9;
    json!({
        "op": op, "shape": shape, "dtype": dtype, "seconds": secs,
        "gflop": flops / 1e9, "gflops": gflops, "fraction_of_peak": gflops / peak,
    })
}

/// Every op case. `peak_f32` is the measured f32 FMA peak (GFLOP/s).
/// Which shapes [`op_cases`] times.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum OpSizes {
    /// One shape per op, one repetition (a smoke run).
    Quick,
    /// The table's shapes: released layer widths at 256 and 1024 tokens, small maps (sized
    /// for a CPU device).
    Default,
    /// The released model's own shapes at 448 x 448, 12 frames (4704 DiT tokens, 12 heads,
    /// full-size VAE maps of one frame): what a GPU runs, too large for a CPU device's bench.
    Released,
}

pub fn op_cases(be: &GpuBackend, peak_f32: f64, sizes: OpSizes) -> Result<Vec<Value>> {
    let reps = match sizes {
        OpSizes::Quick => 1,
        OpSizes::Default => 2,
        OpSizes::Released => 5,
    };
    let mut out = Vec::new();
    let tokens: &[usize] = match sizes {
        OpSizes::Quick => &[256],
        OpSizes::Default => &[256, 1024],
        OpSizes::Released => &[4704],
    };
    let shapes = [(1536usize, 1536usize), (8960, 1536), (1536, 8960)];
    for &m in tokens {
        for &(n, k) in &shapes {
            let x = be.upload(&[m, k], &rand_vec(m * k, 1))?;
            let wv = rand_vec(n * k, 2);
            for dt in ["f32", "f16"] {
                let w = match dt {
                    "f32" => be.upload(&[n, k], &wv)?,
                    _ => be.upload_raw(&[n, k], DType::F16, &f16_bytes(&wv))?,
                };
                let secs = time_op(be, reps, || {
                    be.linear(&x, &w, None, Act::None)?;
                    Ok(())
                })
                .with_context(|| format!("gemm {m}x{k} by {k}x{n}"))?;
                let label = if dt == "f32" { "f32" } else { "f16 weights, f32 math" };
                out.push(entry(
                    "gemm",
                    format!("{m}x{k} * {k}x{n}"),
                    label,
                    secs,
                    2.0 * (m * n * k) as f64,
                    peak_f32,
                ));
                eprintln!("  {}", out.last().map(short).unwrap_or_default());
            }
        }
    }
    let (lens, heads, d): (&[usize], usize, usize) = match sizes {
        OpSizes::Quick => (&[1024], 1, 128),
        OpSizes::Default => (&[1024, 2048, 4096], 1, 128),
        OpSizes::Released => (&[4704], 12, 128),
    };
    // DA3's heads: 64 wide (DA3-LARGE has 16 of them), at about one 504 x 336 view's tokens.
    let da3 = [(864usize, 2usize, 64usize)];
    let cases = lens
        .iter()
        .map(|&n| (n, heads, d))
        .chain(da3.into_iter().filter(|_| sizes != OpSizes::Released));
    for (n, heads, d) in cases {
        let q = be.upload(&[1, n, heads, d], &rand_vec(n * heads * d, 3))?;
        let k = be.upload(&[1, n, heads, d], &rand_vec(n * heads * d, 4))?;
        let v = be.upload(&[1, n, heads, d], &rand_vec(n * heads * d, 5))?;
        let scale = 1.0 / (d as f32).sqrt();
        let secs = time_op(be, reps, || {
            be.attention(&q, &k, &v, scale)?;
            Ok(())
        })?;
        out.push(entry(
            "attention",
            format!("{n} tokens, {heads} head{}, d {d}", if heads == 1 { "" } else { "s" }),
            "f32",
            secs,
            4.0 * (n * n * d * heads) as f64,
            peak_f32,
        ));
        eprintln!("  {}", out.last().map(short).unwrap_or_default());
    }
    let convs: &[(usize, usize)] = match sizes {
        OpSizes::Quick => &[(96, 32), (192, 16), (384, 8)],
        OpSizes::Default => &[(96, 64), (192, 32), (384, 16)],
        OpSizes::Released => &[(96, 448), (192, 224), (384, 112)],
    };
    for &(c, s) in convs {
        let x = be.upload(&[1, c, s, s], &rand_vec(c * s * s, 6))?;
        let wv = rand_vec(c * c * 9, 7);
        // Weights uploaded as the VAE loads them: 3x3 stride-1 kernels laid out for the shader.
        for dt in ["f32", "f16"] {
            let (dtype, bytes) = match dt {
                "f32" => (DType::F32, wv.iter().flat_map(|v| v.to_le_bytes()).collect::<Vec<u8>>()),
                _ => (DType::F16, f16_bytes(&wv)),
            };
            let w = be.upload_conv2d_weight(&[c, c, 3, 3], dtype, &bytes, 1)?;
            let secs = time_op(be, reps, || {
                be.conv2d(&x, &w, None, 1, [1, 1, 1, 1])?;
                Ok(())
            })?;
            let label = if dt == "f32" { "f32" } else { "f16 weights, f32 math" };
            out.push(entry(
                "conv3x3",
                format!("{c}->{c} ch, {s}x{s}"),
                label,
                secs,
                2.0 * (c * c * 9 * s * s) as f64,
                peak_f32,
            ));
            eprintln!("  {}", out.last().map(short).unwrap_or_default());
        }
    }
    Ok(out)
}

pub fn short(v: &Value) -> String {
    format!(
        "{} {} {}: {:.2} GFLOP/s ({:.1}% of peak)",
        v["op"].as_str().unwrap_or(""),
        v["shape"].as_str().unwrap_or(""),
        v["dtype"].as_str().unwrap_or(""),
        v["gflops"].as_f64().unwrap_or(0.0),
        100.0 * v["fraction_of_peak"].as_f64().unwrap_or(0.0)
    )
}

/// The ten LoRA-merged linears of one DiT block of width `d` and FFN width `f`, as
/// (name, out, in): q, k, v, o of self- and cross-attention, then ffn.0 and ffn.2.
pub fn dit_layer_lora_shapes(d: usize, f: usize) -> Vec<(String, usize, usize)> {
    let mut shapes = Vec::new();
    for attn in ["self_attn", "cross_attn"] {
        for m in ["q", "k", "v", "o"] {
            shapes.push((format!("{attn}.{m}"), d, d));
        }
    }
    shapes.push(("ffn.0".into(), f, d));
    shapes.push(("ffn.2".into(), d, f));
    shapes
}

/// Seconds of the merges' FLOPs as plain linear layers: `x` [rank, in] times each weight's
/// transpose, once to compile and once timed (synced): the GEMM speed a merge is held to.
pub fn linear_same_flops(be: &GpuBackend, weights: &[&GpuTensor], rank: usize) -> Result<f64> {
    let linear_all = || -> Result<()> {
        for w in weights {
            let k = w.shape[1];
            let x = be.upload(&[rank, k], &rand_vec(rank * k, 99))?;
            let y = be.linear(&x, w, None, Act::None)?;
            drop((x, y));
        }
        be.sync()?;
        Ok(())
    };
    linear_all()?;
    let t0 = Instant::now();
    linear_all()?;
    Ok(t0.elapsed().as_secs_f64())
}

/// `--merges`: the ten LoRA merges of one released DiT layer (`w + B A`, all bf16 as released,
/// rank `rank`), once to compile the kernels and once under the per-kernel profiler (every
/// dispatch waited for alone), beside a plain bf16-weight linear layer of the same FLOPs
/// (M = the rank's worth of rows): where a cold start's merge time goes.
pub fn merge_profile(be: &GpuBackend, rank: usize) -> Result<()> {
    let shapes = dit_layer_lora_shapes(1536, 8960);
    let bf16 = |v: &[f32]| tc3r_dtype::from_f32(DType::BF16, v).expect("bf16 is a float dtype");
    let mut uploaded = Vec::new();
    for (i, (name, n, k)) in shapes.iter().enumerate() {
        let seed = 10 * i as u64;
        let w = be.upload_raw(&[*n, *k], DType::BF16, &bf16(&rand_vec(n * k, seed)))?;
        let b = be.upload_raw(&[*n, rank], DType::BF16, &bf16(&rand_vec(n * rank, seed + 1)))?;
        let a = be.upload_raw(&[rank, *k], DType::BF16, &bf16(&rand_vec(rank * k, seed + 2)))?;
        uploaded.push((name.clone(), *n, *k, w, b, a));
    }
    let flops: f64 = shapes.iter().map(|(_, n, k)| 2.0 * (*n * *k * rank) as f64).sum();
    let merge_all = || -> Result<()> {
        for (_, _, _, w, b, a) in &uploaded {
            let merged = be.lora_merge(w, b, a, 1.0)?;
            drop(merged);
        }
        be.sync()?;
        Ok(())
    };
    eprintln!("merges: a first run compiles the kernels");
    let t0 = Instant::now();
    merge_all()?;
    let first = t0.elapsed().as_secs_f64();
    let t0 = Instant::now();
    merge_all()?;
    let plain = t0.elapsed().as_secs_f64();
    eprintln!("merges: the profiled run");
    be.start_profile()?;
    merge_all()?;
    let times = tc3r_gpu::gpu::KernelTime::per_kernel(&be.take_profile()?);
    let weights: Vec<&GpuTensor> = uploaded.iter().map(|u| &u.3).collect();
    let linear = linear_same_flops(be, &weights, rank)?;
    let total: f64 = times.iter().map(|k| k.seconds).sum();
    println!(
        "One released DiT layer's ten LoRA merges (rank {rank}, bf16): {:.1} GFLOP; first run {first:.2} s, \
         second {plain:.2} s ({:.2} GFLOP/s); the same FLOPs as bf16-weight linear layers {linear:.2} s \
         ({:.2} GFLOP/s).\n",
        flops / 1e9,
        flops / plain / 1e9,
        flops / linear / 1e9
    );
    println!("Profiled (every dispatch waited for alone): {total:.2} s in kernels\n");
    println!("| op | kernel | calls | seconds | % of kernel time |\n| --- | --- | ---: | ---: | ---: |");
    for k in &times {
        println!(
            "| {} | {} | {} | {:.3} | {:.1} |",
            k.op,
            k.kernel,
            k.calls,
            k.seconds,
            100.0 * k.seconds / total.max(1e-12)
        );
    }
    Ok(())
}
