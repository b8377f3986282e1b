//! The built-in demo (cargo feature `demo`): a small trained TrackCraft3R and one clip with
//! exact ground truth, embedded in the library, as run by `trackcraft3r demo` and
//! `trackcraft3r.demo()` in Python.
//!
//! Both live in this crate's `assets/demo/`: a small TrackCraft3R (Wan-layout base DiT + LoRA checkpoint,
//! three VAEs) trained by `training/train.py` on procedural scenes from `training/scene.py`,
//! and one held-out clip of such a scene (8 frames, 64 x 96). [`run`] tracks the clip and
//! scores the tracks next to two trivial baselines; [`write_outputs`] writes the tracks NPZ,
//! an animated preview GIF and the 3D viewer page; [`run_into`] does both.
//!
//! ```no_run
//! # fn main() -> Result<(), trackcraft3r::Error> {
//! let out = std::path::Path::new("trackcraft3r-demo");
//! let (demo, files) = trackcraft3r::demo::run_into(out, trackcraft3r::Device::default())?;
//! for row in &demo.rows {
//!     println!("{}: AJ {:?}", row.name, row.metrics.get("average_jaccard_th05"));
//! }
//! println!("{} {}", files.tracks.display(), files.preview.display());
//! # Ok(()) }
//! ```
//!
//! The feature is off by default: it embeds about 7 MB of model and clip.

use std::collections::BTreeMap;
use std::io::Write;
use std::path::{Path, PathBuf};

use tc3r_io::npy::Array;
use tc3r_io::IoError;
use tc3r_track::metrics;

use crate::{Clip, Device, Error, Extrinsics, TrackOptions, Tracker, Tracks};

/// The shipped base DiT (`assets/demo/base_dit.safetensors`).
pub const BASE: &[u8] = include_bytes!("../assets/demo/base_dit.safetensors");
/// The shipped TrackCraft3R checkpoint (`assets/demo/trackcraft3r.safetensors`).
pub const CHECKPOINT: &[u8] = include_bytes!("../assets/demo/trackcraft3r.safetensors");
/// The shipped null text context (`assets/demo/null_context.safetensors`).
pub const NULL_CONTEXT: &[u8] = include_bytes!("../assets/demo/null_context.safetensors");
/// The shipped model's `config.json`.
pub const CONFIG: &str = include_str!("../assets/demo/config.json");
/// The shipped clip (`assets/demo/clip.npz`): `rgb`, `depth_map`, `fx_fy_cx_cy`,
/// `extrinsics_w2c` (world-to-camera), `gt_track_map` and `gt_visibility`.
pub const CLIP: &[u8] = include_bytes!("../assets/demo/clip.npz");

/// Grid step (pixels) of the frame-0 query points used for the metrics.
pub const GRID: usize = 4;

/// Magnification of the preview GIF [`write_outputs`] writes.
pub const PREVIEW_ZOOM: usize = 3;

/// Load the embedded model on `device`.
pub fn build_demo_tracker(device: Device) -> Result<Tracker, Error> {
    Tracker::builder()
        .base_bytes(BASE)
        .checkpoint_bytes(CHECKPOINT)
        .null_context_bytes(NULL_CONTEXT)
        .config_json(CONFIG)
        .device(device)
        .build()
}

/// The embedded clip's arrays (input layout plus `gt_track_map`, `gt_visibility`).
pub fn demo_arrays() -> Result<BTreeMap<String, Array>, Error> {
    let mut r = tc3r_io::npz::NpzReader::new(std::io::Cursor::new(CLIP))?;
    Ok(r.read_all()?)
}

/// One row of the metric table: a predictor and its TAPVid-3D metrics
/// (`average_jaccard_th05`, `average_pts_within_thresh_th05`, `occlusion_accuracy_th05`, ...).
#[derive(Clone, Debug)]
pub struct Row {
    /// `"TrackCraft3R (shipped)"`, `"nothing moves"` or `"copy recon_map[t, v, u]"`.
    pub name: &'static str,
    /// Metric name to value.
    pub metrics: BTreeMap<String, f64>,
}

/// Metrics of the model and of the two trivial baselines against the clip's ground truth
/// (`gt_track` (T, H, W, 3), `gt_vis` (T, H, W)), on the frame-0 pixels of a [`GRID`] grid
/// that are visible in frame 0 (Sim(3)-aligned, the official sweep). The baselines are
/// "nothing moves" (every point stays where frame 0's depth puts it) and
/// "copy recon_map[t, v, u]" (the point is whatever frame t's depth shows at the same pixel),
/// both always visible.
pub fn demo_metrics(tracks: &Tracks, gt_track: &[f32], gt_vis: &[f32]) -> Result<Vec<Row>, Error> {
    let (t, h, w) = (tracks.frames, tracks.height, tracks.width);
    if gt_track.len() != t * h * w * 3 || gt_vis.len() != t * h * w {
        return Err(Error::Input(format!(
            "the demo clip's ground truth does not match the {t}x{h}x{w} tracks"
        )));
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
    let opts = metrics::MetricOptions::default();
    preds
        .iter()
        .map(|(name, pred, vis)| {
            let set = metrics::TrackSet {
                num_frames: t,
                num_points: n,
                gt_tracks: &gt,
                pred_tracks: pred,
                gt_visible: &gt_visible,
                pred_visibility: vis,
            };
            let r =
                metrics::compute_metrics(&set, &opts).map_err(|e| Error::Input(format!("metrics of {name}: {e}")))?;
            Ok(Row {
                name,
                metrics: r.metrics,
            })
        })
        .collect()
}

/// What [`run`] returns.
#[derive(Clone, Debug)]
pub struct DemoRun {
    /// The model's tracks of the embedded clip.
    pub tracks: Tracks,
    /// The metric table ([`demo_metrics`]): the model, then the two baselines.
    pub rows: Vec<Row>,
    /// The backend / adapter name the model ran on.
    pub device: String,
}

/// Load the embedded model on `device`, track the embedded clip with the default
/// [`TrackOptions`] and score the tracks ([`demo_metrics`]).
pub fn run(device: Device) -> Result<DemoRun, Error> {
    let arrays = demo_arrays()?;
    let clip = Clip::from_arrays(&arrays, Extrinsics::WorldToCamera)?;
    let gt = |name: &str| -> Result<Vec<f32>, Error> {
        let a = arrays
            .get(name)
            .ok_or_else(|| Error::Input(format!("the demo clip has no {name}")))?;
        Ok(a.to_f32()?)
    };
    let (gt_track, gt_vis) = (gt("gt_track_map")?, gt("gt_visibility")?);
    let tracker = build_demo_tracker(device)?;
    let tracks = tracker.track(&clip, &TrackOptions::default())?;
    let rows = demo_metrics(&tracks, &gt_track, &gt_vis)?;
    let (device, _, _) = tracker.device_info();
    Ok(DemoRun { tracks, rows, device })
}

/// The files [`write_outputs`] wrote.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct DemoFiles {
    /// `<output>/tracks.npz` ([`crate::export::write_tracks_npz`]).
    pub tracks: PathBuf,
    /// `<output>/preview.gif` ([`preview_gif`] at [`PREVIEW_ZOOM`]).
    pub preview: PathBuf,
    /// The 3D viewer page ([`crate::viewer::write_viewer`]): `<output>/viewer.html` unless
    /// [`run_into_with`] was given another path.
    pub viewer: PathBuf,
}

/// [`run`], then [`write_outputs`]; the output folder is created first, so that a bad
/// `output` fails before any tracking.
pub fn run_into(output: &Path, device: Device) -> Result<(DemoRun, DemoFiles), Error> {
    run_into_with(output, device, None)
}

/// [`run_into`], writing the viewer page to `viewer` (default `<output>/viewer.html`); its
/// folder must exist, which is checked before any tracking.
pub fn run_into_with(output: &Path, device: Device, viewer: Option<&Path>) -> Result<(DemoRun, DemoFiles), Error> {
    create_output(output)?;
    if let Some(v) = viewer {
        let parent = v
            .parent()
            .filter(|p| !p.as_os_str().is_empty())
            .unwrap_or(Path::new("."));
        if !parent.is_dir() || v.is_dir() {
            return Err(Error::Input(format!(
                "viewer page {}: give a file path in a folder that exists",
                v.display()
            )));
        }
    }
    let run = run(device)?;
    let files = write_outputs_with(output, &run.tracks, viewer)?;
    Ok((run, files))
}

fn create_output(output: &Path) -> Result<(), Error> {
    if output.is_file() {
        return Err(Error::Input(format!(
            "{} is a file, expected a folder (or a path that does not exist yet)",
            output.display()
        )));
    }
    std::fs::create_dir_all(output).map_err(|source| {
        Error::Io(IoError::Io {
            path: output.to_path_buf(),
            source,
        })
    })
}

/// Create the folder `output` (if needed) and write `tracks.npz`, `preview.gif` and
/// `viewer.html` (the 3D viewer) into it, each atomically (a temporary file renamed into
/// place); other files there are left alone.
pub fn write_outputs(output: &Path, tracks: &Tracks) -> Result<DemoFiles, Error> {
    write_outputs_with(output, tracks, None)
}

/// [`write_outputs`] with the viewer page at `viewer` instead of `<output>/viewer.html`.
pub fn write_outputs_with(output: &Path, tracks: &Tracks, viewer: Option<&Path>) -> Result<DemoFiles, Error> {
    create_output(output)?;
    let files = DemoFiles {
        tracks: output.join("tracks.npz"),
        preview: output.join("preview.gif"),
        viewer: viewer.map_or_else(|| output.join("viewer.html"), Path::to_path_buf),
    };
    crate::export::write_tracks_npz(&files.tracks, tracks)?;
    let bytes = preview_gif(tracks, PREVIEW_ZOOM)?;
    tc3r_io::atomic_write(&files.preview, |f| f.write_all(&bytes))?;
    let opts = crate::viewer::ViewerOptions {
        title: "trackcraft3r demo: the built-in model on the built-in clip".into(),
        ..Default::default()
    };
    crate::viewer::write_viewer(&files.viewer, tracks, &opts)?;
    Ok(files)
}

// ------------------------------------------------------------------ preview GIF

/// An animated GIF of the clip (scaled by `zoom`) with the tracks of frame-0 grid points
/// drawn as trails: each trail is the point's track projected into the current frame's
/// camera, up to the current frame, coloured by the point's frame-0 column and row; the
/// head is drawn only where the model says the point is visible.
pub fn preview_gif(tracks: &Tracks, zoom: usize) -> Result<Vec<u8>, Error> {
    let (t, h, w) = (tracks.frames, tracks.height, tracks.width);
    let (gh, gw) = (h * zoom, w * zoom);
    if gw > u16::MAX as usize || gh > u16::MAX as usize || t == 0 || gw == 0 || gh == 0 {
        return Err(Error::Input(format!(
            "preview of {t} frames at {gw}x{gh} cannot be written as a GIF"
        )));
    }
    if tracks.rgb.len() != t * h * w * 3
        || tracks.track_map.len() != t * h * w * 3
        || tracks.visibility.len() != t * h * w
    {
        return Err(Error::Input(format!(
            "the tracks' arrays do not match their {t}x{h}x{w} size"
        )));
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

/// A looping GIF89a of `frames` (each `w * h` interleaved RGB pixels, `delay_cs`
/// hundredths of a second apart) with a global 3-3-2 palette. The LZW stream sends a clear
/// code before the code table would grow past 9 bits, so every code is 9 bits wide (valid,
/// simple, about 9/8 of the raw size). Pixels missing from a short frame are black.
pub fn encode_gif(w: u16, h: u16, frames: &[Vec<u8>], delay_cs: u16) -> Vec<u8> {
    let npx = w as usize * h as usize;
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
        let indices = f
            .chunks_exact(3)
            .map(palette_index)
            .chain(std::iter::repeat(0))
            .take(npx);
        let data = lzw_9bit(indices);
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gif_is_well_formed_and_pads_short_frames() {
        let full = vec![255u8; 4 * 3 * 3];
        let g = encode_gif(4, 3, &[full.clone(), vec![]], 10);
        assert_eq!(&g[..6], b"GIF89a");
        assert_eq!(*g.last().unwrap(), 0x3B);
        // A frame with too few pixels encodes like a black frame of the right size.
        let black = encode_gif(4, 3, &[full, vec![0; 4 * 3 * 3]], 10);
        assert_eq!(g, black);
    }

    #[test]
    fn embedded_clip_has_ground_truth() {
        let a = demo_arrays().unwrap();
        for k in [
            "rgb",
            "depth_map",
            "fx_fy_cx_cy",
            "extrinsics_w2c",
            "gt_track_map",
            "gt_visibility",
        ] {
            assert!(a.contains_key(k), "no {k}");
        }
        assert!(Clip::from_arrays(&a, Extrinsics::WorldToCamera).is_ok());
    }
}
