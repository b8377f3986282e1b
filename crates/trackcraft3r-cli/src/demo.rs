//! `trackcraft3r demo`: track the shipped synthetic clip with the shipped trained model.
//!
//! Both are embedded in the library (`trackcraft3r::demo`, cargo feature `demo`; the files
//! are in `crates/trackcraft3r/assets/demo/`): a small TrackCraft3R (Wan-layout base DiT + LoRA checkpoint,
//! three VAEs) trained by `training/train.py` on procedural scenes from
//! `training/scene.py`, and one held-out clip of such a scene with its exact ground truth.
//! The command writes the tracks NPZ, a preview GIF and the 3D viewer page and prints the clip's metrics next
//! to the two trivial baselines.

use std::path::Path;

use anyhow::{Context, Result};
use trackcraft3r::demo::{self, GRID};
use trackcraft3r::Device;

pub fn demo_cmd(output: &Path, device: Device, viewer: Option<&Path>) -> Result<()> {
    let (run, files) = demo::run_into_with(output, device, viewer).context("the embedded demo")?;
    let tracks = &run.tracks;
    println!(
        "tracked the demo clip ({} frames, {}x{}) on {} in {:.2}s",
        tracks.frames,
        tracks.height,
        tracks.width,
        run.device,
        tracks.elapsed.as_secs_f64()
    );
    println!("tracks:  {}", files.tracks.display());
    println!("preview: {}", files.preview.display());
    println!("viewer:  {} (open it in a web browser)", files.viewer.display());
    println!("\nmetrics on the frame-0 pixels of a {GRID}-pixel grid (Sim(3)-aligned, visibility threshold 0.5):");
    println!("{:<26} {:>8} {:>8} {:>8}", "", "AJ", "APD3D", "OA");
    for r in &run.rows {
        let g = |k: &str| r.metrics.get(k).copied().unwrap_or(f64::NAN);
        println!(
            "{:<26} {:>8.4} {:>8.4} {:>8.4}",
            r.name,
            g("average_jaccard_th05"),
            g("average_pts_within_thresh_th05"),
            g("occlusion_accuracy_th05")
        );
    }
    Ok(())
}
