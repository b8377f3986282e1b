//! Track a clip stored as an NPZ (`rgb` or `images_jpeg_bytes`, `depth_map`, `fx_fy_cx_cy`,
//! `extrinsics_w2c`) and print a summary with a few sparse tracks.
//!
//! ```text
//! cargo run --release -p trackcraft3r --example track_npz -- BASE CHECKPOINT NULL_CONTEXT [CONFIG] INPUT
//! ```
//!
//! For example, on the golden tiny model:
//!
//! ```text
//! cargo run -p trackcraft3r --example track_npz -- tests/golden/tiny/base_dit.safetensors \
//!     tests/golden/tiny/trackcraft3r.safetensors tests/golden/tiny/null_context.safetensors \
//!     tests/golden/tiny/config.json tests/golden/tiny/input.npz
//! ```
//!
//! Runs on the default GPU (`TRACKCRAFT3R_ADAPTER` picks one by name); set
//! `TRACKCRAFT3R_DEVICE=cpu` for the CPU reference.

use std::sync::Arc;

use trackcraft3r::{Clip, Device, TrackOptions, Tracker};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let (base, ckpt, nc, config, input) = match args.as_slice() {
        [b, c, n, i] => (b, c, n, None, i),
        [b, c, n, cfg, i] => (b, c, n, Some(cfg), i),
        _ => {
            eprintln!("usage: track_npz BASE CHECKPOINT NULL_CONTEXT [CONFIG] INPUT");
            std::process::exit(2);
        }
    };
    let device = match std::env::var("TRACKCRAFT3R_DEVICE").as_deref() {
        Ok("cpu") => Device::Cpu,
        _ => Device::default(),
    };
    let mut builder = Tracker::builder()
        .base(base)
        .checkpoint(ckpt)
        .null_context(nc)
        .device(device);
    if let Some(c) = config {
        builder = builder.config(c);
    }
    let tracker = builder.build()?;
    let (dev, _, _) = tracker.device_info();
    println!("loaded in {:.2}s on {dev}", tracker.load_time().as_secs_f64());

    let clip = Clip::from_npz(input)?;
    for w in &clip.warnings {
        eprintln!("warning: {w}");
    }
    let opts = TrackOptions {
        progress: Some(Arc::new(|done, total| eprintln!("clip {done}/{total}"))),
        ..Default::default()
    };
    let tracks = tracker.track(&clip, &opts)?;
    println!(
        "{} frames of {}x{} in {} clip(s), {:.2}s, peak tensor memory {:.1} MiB",
        tracks.frames,
        tracks.height,
        tracks.width,
        tracks.runs.len(),
        tracks.elapsed.as_secs_f64(),
        tracks.peak_memory as f64 / (1 << 20) as f64
    );
    let mean_vis = tracks.visibility.iter().sum::<f32>() / tracks.visibility.len() as f32;
    println!("mean visibility {mean_vis:.3}");

    // A 4x4 grid of queries: where each point is in the last frame, and where it lands there.
    let step = (tracks.height.min(tracks.width) / 4).max(1);
    let q = tracks.sample_grid(step)?;
    let last = tracks.frames - 1;
    for (i, &(u, v)) in q.uv.iter().enumerate().take(16) {
        let p = q.point(last, i).ok_or("query out of range")?;
        let vis = q.visibility[last * q.uv.len() + i];
        match tracks.project(p, last) {
            Some([pu, pv, z]) => println!(
                "pixel ({u:3}, {v:3}) -> frame {last}: [{:8.3}, {:8.3}, {:8.3}] (frame-0 camera), at ({pu:7.1}, {pv:7.1}) depth {z:.3}, visibility {vis:.2}",
                p[0], p[1], p[2]
            ),
            None => println!("pixel ({u:3}, {v:3}) -> frame {last}: behind the camera"),
        }
    }
    Ok(())
}
