//! `trackcraft3r demo`: track the shipped synthetic clip with the shipped trained model.
//!
//! Both live in `assets/demo/` and are embedded in the binary: a small TrackCraft3R
//! (Wan-layout base DiT + LoRA checkpoint, three VAEs) trained by `training/train.py` on
//! procedural scenes from `training/scene.py`, and one held-out clip of such a scene with its
//! exact ground truth. The command writes the tracks NPZ and a preview GIF and prints the
//! clip's metrics next to the two trivial baselines.

use std::collections::BTreeMap;
use std::io::Write;
use std::path::Path;

use anyhow::{bail, Context, Result};
use trackcraft3r::internals::{io, track};
use trackcraft3r::{Clip, Device, Extrinsics, TrackOptions, Tracker, Tracks};

/// The shipped model files and clip (see `assets/demo/README.md`).
pub const BASE: &[u8] = include_bytes!("../../../assets/demo/base_dit.safetensors");
pub const CHECKPOINT: &[u8] = include_bytes!("../../../assets/demo/trackcraft3r.safetensors");
pub const NULL_CONTEXT: &[u8] = include_bytes!("../../../assets/demo/null_context.safetensors");
pub const CONFIG: &str = include_str!("../../../assets/demo/config.json");
pub const CLIP: &[u8] = include_bytes!("../../../assets/demo/clip.npz");

/// Grid step (pixels) of the frame-0 query points used for the metrics and the preview.
const GRID: usize = 4;

pub fn build_demo_tracker(device: Device) -> Result<Tracker> {
    // The loader reads files: write the embedded ones to a private temporary folder.
    let dir = std::env::temp_dir().join(format!("trackcraft3r-demo-model-{}", std::process::id()));
    std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
    let files: [(&str, &[u8]); 4] = [
        ("base_dit.safetensors", BASE),
        ("trackcraft3r.safetensors", CHECKPOINT),
        ("null_context.safetensors", NULL_CONTEXT),
        ("config.json", CONFIG.as_bytes()),
    ];
    let built = (|| {
        for (name, bytes) in files {
            let p = dir.join(name);
            io::atomic_write(&p, |f| f.write_all(bytes)).with_context(|| format!("writing {}", p.display()))?;
        }
        Tracker::builder()
            .base(dir.join("base_dit.safetensors"))
            .checkpoint(dir.join("trackcraft3r.safetensors"))
            .null_context(dir.join("null_context.safetensors"))
            .config(dir.join("config.json"))
            .device(device)
            .build()
            .context("loading the embedded demo model")
    })();
    let _ = std::fs::remove_dir_all(&dir);
    built
}

/// The embedded clip's arrays (input layout plus `gt_track_map`, `gt_visibility`).
pub fn demo_arrays() -> Result<BTreeMap<String, io::npy::Array>> {
    let mut r = io::npz::NpzReader::new(std::io::Cursor::new(CLIP)).context("reading the embedded demo clip")?;
    r.read_all().context("reading the embedded demo clip")
}

/// One row of the metric table.
pub struct Row {
    pub name: &'static str,
    pub metrics: BTreeMap<String, f64>,
}

/// Metrics of the model and of the two trivial baselines against the clip's ground truth, on
/// the frame-0 pixels of a `GRID` grid that are visible in frame 0.
pub fn demo_metrics(tracks: &Tracks, gt_track: &[f32], gt_vis: &[f32]) -> Result<Vec<Row>> {
    let (t, h, w) = (tracks.frames, tracks.height, tracks.width);
    if gt_track.len() != t * h * w * 3 || gt_vis.len() != t * h * w {
        bail!("the demo clip's ground truth does not match the {t}x{h}x{w} tracks");
    }
    let px: Vec<usize> = (0..h)
        .step_by(GRID)
        .flat_map(|v| (0..w).step_by(GRID).map(move |u| v * w + u))
        .filter(|&i| gt_vis[i] > 0.5)
        .collect();
    let n = px.len();
    let hw = h * w;
    let gather3 = |src: &[f32], frame_of: &dyn Fn(usize) -> usize| -> Vec<f64> {
        (0..t)
            .flat_map(|f| px.iter().map(move |&i| (f, i)))
            .flat_map(|(f, i)| {
                let o = (frame_of(f) * hw + i) * 3;
                [src[o] as f64, src[o + 1] as f64, src[o + 2] as f64]
            })
            .collect()
    };
    let gt = gather3(gt_track, &|f| f);
    let gt_visible: Vec<bool> = (0..t)
        .flat_map(|f| px.iter().map(move |&i| gt_vis[f * hw + i] > 0.5))
        .collect();
    let ones = vec![1.0; t * n];
    let model_vis: Vec<f64> = (0..t)
        .flat_map(|f| px.iter().map(move |&i| tracks.visibility[f * hw + i] as f64))
        .collect();
    let preds: [(&'static str, Vec<f64>, &[f64]); 3] = [
        ("TrackCraft3R (shipped)", gather3(&tracks.track_map, &|f| f), &model_vis),
        ("nothing moves", gather3(&tracks.recon_map, &|_| 0), &ones),
        ("copy recon_map[t, v, u]", gather3(&tracks.recon_map, &|f| f), &ones),
    ];
    let opts = track::metrics::MetricOptions::default();
    preds
        .iter()
        .map(|(name, pred, vis)| {
            let set = track::metrics::TrackSet {
                num_frames: t,
                num_points: n,
                gt_tracks: &gt,
                pred_tracks: pred,
                gt_visible: &gt_visible,
                pred_visibility: vis,
            };
            let r = track::metrics::compute_metrics(&set, &opts).with_context(|| format!("metrics of {name}"))?;
            Ok(Row {
                name,
                metrics: r.metrics,
            })
        })
        .collect()
}

pub fn demo_cmd(output: &Path, device: Device) -> Result<()> {
    let arrays = demo_arrays()?;
    let clip = Clip::from_arrays(&arrays, Extrinsics::WorldToCamera).context("the embedded demo clip")?;
    let gt_track = arrays
        .get("gt_track_map")
        .context("the demo clip has no gt_track_map")?
        .to_f32()?;
    let gt_vis = arrays
        .get("gt_visibility")
        .context("the demo clip has no gt_visibility")?
        .to_f32()?;
    let tracker = build_demo_tracker(device)?;
    let tracks = tracker.track(&clip, &TrackOptions::default())?;
    std::fs::create_dir_all(output).with_context(|| format!("creating {}", output.display()))?;
    let npz = output.join("tracks.npz");
    crate::write_tracks_npz(&npz, &tracks)?;
    let gif = output.join("preview.gif");
    let bytes = preview_gif(&tracks, 3)?;
    io::atomic_write(&gif, |f| f.write_all(&bytes)).with_context(|| format!("writing {}", gif.display()))?;
    let rows = demo_metrics(&tracks, &gt_track, &gt_vis)?;
    let (dev, _, _) = tracker.device_info();
    println!(
        "tracked the demo clip ({} frames, {}x{}) on {dev} in {:.2}s",
        tracks.frames,
        tracks.height,
        tracks.width,
        tracks.elapsed.as_secs_f64()
    );
    println!("tracks:  {}", npz.display());
    println!("preview: {}", gif.display());
    println!("\nmetrics on the frame-0 pixels of a {GRID}-pixel grid (Sim(3)-aligned, visibility threshold 0.5):");
    println!("{:<26} {:>8} {:>8} {:>8}", "", "AJ", "APD3D", "OA");
    for r in &rows {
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

// ------------------------------------------------------------------ preview GIF

/// An animated GIF of the clip (scaled by `zoom`) with the tracks of frame-0 grid points
/// drawn as trails: each trail is the point's track projected into the current frame's
/// camera, up to the current frame, coloured by the point's frame-0 column and row; the
/// head is drawn only where the model says the point is visible.
pub fn preview_gif(tracks: &Tracks, zoom: usize) -> Result<Vec<u8>> {
    let (t, h, w) = (tracks.frames, tracks.height, tracks.width);
    let (gh, gw) = (h * zoom, w * zoom);
    if gw > u16::MAX as usize || gh > u16::MAX as usize || t == 0 {
        bail!("preview of {t} frames at {gw}x{gh} cannot be written as a GIF");
    }
    let step = 8;
    let pts: Vec<(usize, usize)> = (step / 2..h)
        .step_by(step)
        .flat_map(|v| (step / 2..w).step_by(step).map(move |u| (u, v)))
        .collect();
    let mut frames = Vec::with_capacity(t);
    for f in 0..t {
        let mut img = vec![0u8; gh * gw * 3];
        for y in 0..gh {
            for x in 0..gw {
                let s = ((f * h + y / zoom) * w + x / zoom) * 3;
                // dim the video so the trails stand out
                for c in 0..3 {
                    img[(y * gw + x) * 3 + c] = (tracks.rgb[s + c] as u32 * 3 / 5) as u8;
                }
            }
        }
        for &(u, v) in &pts {
            let col = trail_colour(u as f32 / w as f32, v as f32 / h as f32);
            let proj = |k: usize| -> Option<(f64, f64)> {
                let o = ((k * h + v) * w + u) * 3;
                let p = [tracks.track_map[o], tracks.track_map[o + 1], tracks.track_map[o + 2]];
                tracks.project(p, f).map(|q| {
                    (
                        q[0] * zoom as f64 + 0.5 * zoom as f64,
                        q[1] * zoom as f64 + 0.5 * zoom as f64,
                    )
                })
            };
            let mut prev = proj(0);
            for k in 1..=f {
                let cur = proj(k);
                if let (Some(a), Some(b)) = (prev, cur) {
                    draw_line(&mut img, gw, gh, a, b, col);
                }
                prev = cur;
            }
            if tracks.visibility[(f * h + v) * w + u] > 0.5 {
                if let Some((x, y)) = proj(f) {
                    draw_dot(&mut img, gw, gh, x, y, col);
                }
            }
        }
        frames.push(img);
    }
    Ok(encode_gif(gw as u16, gh as u16, &frames, 25))
}

fn trail_colour(a: f32, b: f32) -> [u8; 3] {
    let r = (255.0 * (0.3 + 0.7 * a)) as u8;
    let g = (255.0 * (0.3 + 0.7 * (1.0 - a) * (1.0 - b))) as u8;
    let bl = (255.0 * (0.3 + 0.7 * b)) as u8;
    [r, g, bl]
}

fn put(img: &mut [u8], w: usize, h: usize, x: i64, y: i64, c: [u8; 3]) {
    if x >= 0 && y >= 0 && (x as usize) < w && (y as usize) < h {
        let o = (y as usize * w + x as usize) * 3;
        img[o..o + 3].copy_from_slice(&c);
    }
}

fn draw_line(img: &mut [u8], w: usize, h: usize, a: (f64, f64), b: (f64, f64), c: [u8; 3]) {
    let n = ((b.0 - a.0).abs().max((b.1 - a.1).abs()).ceil() as usize).clamp(1, 4 * (w + h));
    for i in 0..=n {
        let s = i as f64 / n as f64;
        let (x, y) = (a.0 + (b.0 - a.0) * s, a.1 + (b.1 - a.1) * s);
        if x.is_finite() && y.is_finite() {
            put(img, w, h, x.floor() as i64, y.floor() as i64, c);
        }
    }
}

fn draw_dot(img: &mut [u8], w: usize, h: usize, x: f64, y: f64, c: [u8; 3]) {
    if !(x.is_finite() && y.is_finite()) {
        return;
    }
    let (cx, cy) = (x.floor() as i64, y.floor() as i64);
    for dy in -1..=1 {
        for dx in -1..=1 {
            put(img, w, h, cx + dx, cy + dy, c);
        }
    }
}

/// Index of `c` in the fixed 3-3-2 palette.
fn palette_index(c: &[u8]) -> u8 {
    (c[0] & 0xE0) | ((c[1] >> 3) & 0x1C) | (c[2] >> 6)
}

/// A looping GIF89a with a global 3-3-2 palette. The LZW stream sends a clear code before
/// the code table would grow past 9 bits, so every code is 9 bits wide (valid, simple,
/// about 9/8 of the raw size).
pub fn encode_gif(w: u16, h: u16, frames: &[Vec<u8>], delay_cs: u16) -> Vec<u8> {
    let mut out = Vec::new();
    out.extend_from_slice(b"GIF89a");
    out.extend_from_slice(&w.to_le_bytes());
    out.extend_from_slice(&h.to_le_bytes());
    out.extend_from_slice(&[0xF7, 0, 0]); // global table, 8 bits colour resolution, 256 entries
    for i in 0..256u32 {
        let r = (i >> 5) & 7;
        let g = (i >> 2) & 7;
        let b = i & 3;
        out.extend_from_slice(&[(r * 255 / 7) as u8, (g * 255 / 7) as u8, (b * 255 / 3) as u8]);
    }
    out.extend_from_slice(&[0x21, 0xFF, 11]);
    out.extend_from_slice(b"NETSCAPE2.0");
    out.extend_from_slice(&[3, 1, 0, 0, 0]);
    for f in frames {
        out.extend_from_slice(&[0x21, 0xF9, 4, 0]);
        out.extend_from_slice(&delay_cs.to_le_bytes());
        out.extend_from_slice(&[0, 0]);
        out.push(0x2C);
        out.extend_from_slice(&[0, 0, 0, 0]);
        out.extend_from_slice(&w.to_le_bytes());
        out.extend_from_slice(&h.to_le_bytes());
        out.push(0);
        out.push(8); // LZW minimum code size
        let data = lzw_9bit(f.chunks_exact(3).map(palette_index));
        for block in data.chunks(255) {
            out.push(block.len() as u8);
            out.extend_from_slice(block);
        }
        out.push(0);
    }
    out.push(0x3B);
    out
}

fn lzw_9bit(indices: impl Iterator<Item = u8>) -> Vec<u8> {
    const CLEAR: u32 = 256;
    const END: u32 = 257;
    let mut bytes = Vec::new();
    let (mut acc, mut nbits) = (0u32, 0u32);
    let mut emit = |code: u32, bytes: &mut Vec<u8>| {
        acc |= code << nbits;
        nbits += 9;
        while nbits >= 8 {
            bytes.push(acc as u8);
            acc >>= 8;
            nbits -= 8;
        }
    };
    emit(CLEAR, &mut bytes);
    // Each literal adds a table entry after the first; after 254 literals the next entry
    // would be 512 and need 10 bits, so clear before that.
    let mut since_clear = 0;
    for i in indices {
        if since_clear == 254 {
            emit(CLEAR, &mut bytes);
            since_clear = 0;
        }
        emit(i as u32, &mut bytes);
        since_clear += 1;
    }
    emit(END, &mut bytes);
    if nbits > 0 {
        bytes.push(acc as u8);
    }
    bytes
}
