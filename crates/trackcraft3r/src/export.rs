//! Tracks in other tools' formats: the TAPIP3D / SpatialTrackerV2 result NPZ, per-frame
//! EXR track maps, per-frame PLY point clouds, CSV query tracks, and a preview of track
//! trails drawn over the video (animated GIF or PNG frames). Every writer is atomic: files
//! go through a temporary file and a rename, folders are filled under a temporary name and
//! renamed into place.

use std::path::{Path, PathBuf};

use tc3r_io::image::RgbImage;
use tc3r_io::npy::{Array, ArrayData};
use tc3r_io::ply::{PlyFormat, PointCloud};
use tc3r_io::IoError;
use tc3r_track::preprocess::{mat4, DVec4};
use tc3r_track::resize::{self, ResizeMode};

use crate::{Clip, Error, Tracks};

fn io_err(path: &Path, source: std::io::Error) -> Error {
    Error::Io(IoError::Io {
        path: path.to_path_buf(),
        source,
    })
}

/// Fill a folder atomically: `fill` writes into a fresh temporary folder next to `dir`,
/// which then replaces `dir` (an existing folder of that name is removed after the swap).
pub fn write_dir_atomic(dir: &Path, fill: impl FnOnce(&Path) -> Result<(), Error>) -> Result<(), Error> {
    let name = dir
        .file_name()
        .ok_or_else(|| Error::Input(format!("output folder {} has no name", dir.display())))?
        .to_string_lossy()
        .into_owned();
    let parent = match dir.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    };
    if dir.is_file() {
        return Err(Error::Input(format!(
            "{} is a file, expected a folder (or a path that does not exist yet)",
            dir.display()
        )));
    }
    let pid = std::process::id();
    let tmp = parent.join(format!(".{name}.tmp-{pid}"));
    let _ = std::fs::remove_dir_all(&tmp);
    std::fs::create_dir(&tmp).map_err(|e| io_err(&tmp, e))?;
    if let Err(e) = fill(&tmp) {
        let _ = std::fs::remove_dir_all(&tmp);
        return Err(e);
    }
    let old = parent.join(format!(".{name}.old-{pid}"));
    let had_old = dir.exists();
    if had_old {
        std::fs::rename(dir, &old).map_err(|e| {
            let _ = std::fs::remove_dir_all(&tmp);
            io_err(dir, e)
        })?;
    }
    if let Err(e) = std::fs::rename(&tmp, dir) {
        if had_old {
            let _ = std::fs::rename(&old, dir);
        }
        let _ = std::fs::remove_dir_all(&tmp);
        return Err(io_err(dir, e));
    }
    if had_old {
        let _ = std::fs::remove_dir_all(&old);
    }
    Ok(())
}

fn frame_name(t: usize, ext: &str) -> String {
    format!("frame_{t:05}.{ext}")
}

/// The clip's depth at the model resolution, as the tracker resized it (`mode` must be the
/// resize mode of the run): Pillow nearest neighbour, 0 outside the image in pad mode.
pub fn model_depth(clip: &Clip, tracks: &Tracks, mode: ResizeMode) -> Vec<f32> {
    if (clip.height, clip.width) == (tracks.height, tracks.width) {
        return clip.depth.clone();
    }
    let p = resize::plan(clip.height, clip.width, tracks.height, tracks.width, mode);
    resize::resize_depth(&clip.depth, clip.frames, &p)
}

/// A regular grid of frame-0 pixels, `step` apart, centred in the image, row by row.
pub fn grid_pixels(width: usize, height: usize, step: usize) -> Vec<(usize, usize)> {
    let step = step.max(1);
    let off = |n: usize| (n - 1 - (n - 1) / step * step) / 2;
    let (ou, ov) = (off(width), off(height));
    (ov..height)
        .step_by(step)
        .flat_map(|v| (ou..width).step_by(step).map(move |u| (u, v)))
        .collect()
}

/// Positions (T, N) and visibilities (T, N) of the frame-0 pixels `uv`, frame-major.
fn gather(tracks: &Tracks, uv: &[(usize, usize)]) -> Result<(Vec<[f32; 3]>, Vec<f32>), Error> {
    let (h, w) = (tracks.height, tracks.width);
    if let Some(&(u, v)) = uv.iter().find(|&&(u, v)| u >= w || v >= h) {
        return Err(Error::Input(format!(
            "query pixel (u {u}, v {v}) lies outside the {w}x{h} model image"
        )));
    }
    let mut points = Vec::with_capacity(tracks.frames * uv.len());
    let mut vis = Vec::with_capacity(tracks.frames * uv.len());
    for t in 0..tracks.frames {
        for &(u, v) in uv {
            let i = (t * h + v) * w + u;
            points.push([
                tracks.track_map[i * 3],
                tracks.track_map[i * 3 + 1],
                tracks.track_map[i * 3 + 2],
            ]);
            vis.push(tracks.visibility[i]);
        }
    }
    Ok((points, vis))
}

fn to_world(tracks: &Tracks, p: [f32; 3]) -> [f32; 3] {
    let c2w0 = mat4(&tracks.w2c[0]).inverse();
    let q = c2w0 * DVec4::new(p[0] as f64, p[1] as f64, p[2] as f64, 1.0);
    [q.x as f32, q.y as f32, q.z as f32]
}

fn arr(shape: Vec<usize>, data: ArrayData) -> Array {
    Array { shape, data }
}

/// Write the TAPIP3D / SpatialTrackerV2 result layout for the frame-0 pixels `uv`:
/// `coords` (T,N,3) world positions (the world of the input extrinsics), `visibs` (T,N)
/// bool (visibility > 0.5), `confs` (T,N) the visibility probabilities, `extrinsics`
/// (T,4,4) **world-to-camera** (as TAPIP3D saves them: the inverse of its camera-to-world
/// trajectory), `intrinsics` (T,3,3), `depths` (T,H,W), `video` (T,3,H,W) float in `[0, 1]`,
/// plus `query_uv` (N,2). Everything at the model resolution; `depth` is
/// [`model_depth`].
pub fn write_tapip3d(path: &Path, tracks: &Tracks, depth: &[f32], uv: &[(usize, usize)]) -> Result<(), Error> {
    let (t, h, w) = (tracks.frames, tracks.height, tracks.width);
    if depth.len() != t * h * w {
        return Err(Error::Input(format!(
            "depth holds {} values, expected {t} x {h} x {w} (model resolution)",
            depth.len()
        )));
    }
    let (points, visibility) = gather(tracks, uv)?;
    let n = uv.len();
    let coords: Vec<f32> = points.iter().flat_map(|&p| to_world(tracks, p)).collect();
    let visibs: Vec<bool> = visibility.iter().map(|&v| v > 0.5).collect();
    let ext: Vec<f32> = tracks
        .w2c
        .iter()
        .flat_map(|m| m.iter().flatten().map(|&x| x as f32))
        .collect();
    let [fx, fy, cx, cy] = tracks.intrinsics.map(|x| x as f32);
    let k: Vec<f32> = (0..t).flat_map(|_| [fx, 0.0, cx, 0.0, fy, cy, 0.0, 0.0, 1.0]).collect();
    let hw = h * w;
    let mut video = vec![0f32; t * 3 * hw];
    for f in 0..t {
        for i in 0..hw {
            for c in 0..3 {
                video[(f * 3 + c) * hw + i] = tracks.rgb[(f * hw + i) * 3 + c] as f32 / 255.0;
            }
        }
    }
    let quv: Vec<i64> = uv.iter().flat_map(|&(u, v)| [u as i64, v as i64]).collect();
    let arrays = [
        ("coords", arr(vec![t, n, 3], ArrayData::F32(coords))),
        ("visibs", arr(vec![t, n], ArrayData::Bool(visibs))),
        ("confs", arr(vec![t, n], ArrayData::F32(visibility))),
        ("extrinsics", arr(vec![t, 4, 4], ArrayData::F32(ext))),
        ("intrinsics", arr(vec![t, 3, 3], ArrayData::F32(k))),
        ("depths", arr(vec![t, h, w], ArrayData::F32(depth.to_vec()))),
        ("video", arr(vec![t, 3, h, w], ArrayData::F32(video))),
        ("query_uv", arr(vec![n, 2], ArrayData::I64(quv))),
    ];
    let refs: Vec<(&str, &Array)> = arrays.iter().map(|(k, a)| (*k, a)).collect();
    tc3r_io::npz::write_npz(path, &refs, tc3r_io::npz::NpzCompression::Deflated)?;
    Ok(())
}

/// One float32 EXR per frame, `frame_00000.exr`, ...: channels R, G, B = the track's x, y, z
/// (frame-0 camera coordinates) of every frame-0 pixel and A = its visibility.
pub fn write_exr_dir(dir: &Path, tracks: &Tracks) -> Result<(), Error> {
    let (h, w) = (tracks.height, tracks.width);
    let hw = h * w;
    write_dir_atomic(dir, |tmp| {
        for t in 0..tracks.frames {
            let m = &tracks.track_map[t * hw * 3..(t + 1) * hw * 3];
            let ch = |c: usize| -> Vec<f32> { m.chunks_exact(3).map(|p| p[c]).collect() };
            let (x, y, z) = (ch(0), ch(1), ch(2));
            let vis = &tracks.visibility[t * hw..(t + 1) * hw];
            tc3r_io::exr::write_exr_f32(
                tmp.join(frame_name(t, "exr")),
                w,
                h,
                &[("R", &x), ("G", &y), ("B", &z), ("A", vis)],
            )?;
        }
        Ok(())
    })
}

/// One PLY per frame, `frame_00000.ply`, ...: the tracked positions (frame-0 camera
/// coordinates) of the frame-0 pixels visible in that frame (visibility > `threshold`),
/// colored with their frame-0 color.
pub fn write_ply_dir(dir: &Path, tracks: &Tracks, format: PlyFormat, threshold: f32) -> Result<(), Error> {
    let hw = tracks.height * tracks.width;
    write_dir_atomic(dir, |tmp| {
        for t in 0..tracks.frames {
            let mut cloud = PointCloud::default();
            for i in 0..hw {
                if tracks.visibility[t * hw + i] > threshold {
                    let p = &tracks.track_map[(t * hw + i) * 3..][..3];
                    cloud.points.push([p[0], p[1], p[2]]);
                    let c = &tracks.rgb[i * 3..][..3];
                    cloud.colors.push([c[0], c[1], c[2]]);
                }
            }
            tc3r_io::ply::write_ply(tmp.join(frame_name(t, "ply")), &cloud, format)?;
        }
        Ok(())
    })
}

/// A sparse query: the point as the user gave it (`u`, `v` in input-image pixels) and the
/// frame-0 model pixel whose track answers it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Query {
    /// Column in the input image.
    pub u: f64,
    /// Row in the input image.
    pub v: f64,
    /// (u, v) at model resolution.
    pub pixel: (usize, usize),
}

/// Map input-image pixels to the nearest model pixels, with the resize the tracker applied
/// (`input_hw` the clip's (height, width), `mode` the run's resize mode). A point outside
/// the image is an error that names it.
pub fn map_queries(
    uv: &[(f64, f64)],
    input_hw: (usize, usize),
    tracks: &Tracks,
    mode: ResizeMode,
) -> Result<Vec<Query>, Error> {
    let (ih, iw) = input_hw;
    let p = resize::plan(ih.max(1), iw.max(1), tracks.height, tracks.width, mode);
    let (sx, sy) = (p.content_w as f64 / iw as f64, p.content_h as f64 / ih as f64);
    uv.iter()
        .enumerate()
        .map(|(i, &(u, v))| {
            if !(u.is_finite() && v.is_finite() && u > -0.5 && v > -0.5 && u < iw as f64 - 0.5 && v < ih as f64 - 0.5) {
                return Err(Error::Input(format!(
                    "query {i} (u {u}, v {v}) lies outside the {iw}x{ih} input image"
                )));
            }
            let mu = ((u * sx + p.left as f64).round().max(0.0) as usize).min(tracks.width - 1);
            let mv = ((v * sy + p.top as f64).round().max(0.0) as usize).min(tracks.height - 1);
            Ok(Query { u, v, pixel: (mu, mv) })
        })
        .collect()
}

/// Parse a query file: one `u v` (or `u,v`) frame-0 pixel per line; blank lines and lines
/// starting with `#` are skipped, as is a first line that is not numbers (a CSV header).
pub fn read_queries(path: &Path) -> Result<Vec<(f64, f64)>, Error> {
    let text = std::fs::read_to_string(path)
        .map_err(|e| Error::Input(format!("cannot read queries {}: {e}", path.display())))?;
    let mut out = Vec::new();
    for (ln, line) in text.lines().enumerate() {
        let l = line.trim();
        if l.is_empty() || l.starts_with('#') {
            continue;
        }
        let parts: Vec<&str> = l
            .split(|c: char| c == ',' || c.is_whitespace())
            .filter(|s| !s.is_empty())
            .collect();
        let nums: Option<Vec<f64>> = parts.iter().map(|s| s.parse().ok()).collect();
        match nums {
            Some(n) if n.len() == 2 => out.push((n[0], n[1])),
            None if out.is_empty() && ln == 0 => continue,
            _ => {
                return Err(Error::Input(format!(
                    "{} line {}: `{l}`: expected two numbers, u (column) and v (row)",
                    path.display(),
                    ln + 1
                )))
            }
        }
    }
    if out.is_empty() {
        return Err(Error::Input(format!("{} holds no query points", path.display())));
    }
    Ok(out)
}

/// Write query tracks as CSV: `query,u,v,frame,x,y,z,visibility`, one row per query and
/// frame, positions in frame-0 camera coordinates.
pub fn write_csv(path: &Path, tracks: &Tracks, queries: &[Query]) -> Result<(), Error> {
    let uv: Vec<(usize, usize)> = queries.iter().map(|q| q.pixel).collect();
    let (points, visibility) = gather(tracks, &uv)?;
    let mut s = String::from("query,u,v,frame,x,y,z,visibility\n");
    use std::fmt::Write;
    for (i, q) in queries.iter().enumerate() {
        for t in 0..tracks.frames {
            let p = points[t * uv.len() + i];
            let vis = visibility[t * uv.len() + i];
            writeln!(s, "{i},{},{},{t},{},{},{},{}", q.u, q.v, p[0], p[1], p[2], vis).expect("write to a String");
        }
    }
    tc3r_io::atomic_write(path, |w| std::io::Write::write_all(w, s.as_bytes()))?;
    Ok(())
}

/// How to draw the preview.
#[derive(Clone, Debug)]
pub struct PreviewOptions {
    /// Grid step between tracked points in model pixels (0: a 16th of the width).
    pub step: usize,
    /// Frames of trail behind each point.
    pub tail: usize,
    /// Enlargement of the frames (0: enough for about 640 pixels across, at most 8).
    pub scale: u32,
    /// Points with visibility below this are hidden.
    pub threshold: f32,
}

impl Default for PreviewOptions {
    fn default() -> Self {
        PreviewOptions {
            step: 0,
            tail: 8,
            scale: 0,
            threshold: 0.5,
        }
    }
}

/// Draw the tracks of a grid of frame-0 points over the frames the model saw (dimmed):
/// each point projected into each frame with the cameras, a color per point (hue by its
/// frame-0 column, saturation by its row), a trail over the last `tail` frames that fades
/// out, hidden where the point is not visible.
pub fn render_preview(tracks: &Tracks, opts: &PreviewOptions) -> Vec<RgbImage> {
    let (t, h, w) = (tracks.frames, tracks.height, tracks.width);
    let step = if opts.step == 0 { (w / 16).max(1) } else { opts.step };
    let scale = if opts.scale == 0 {
        (640 / w.max(1)).clamp(1, 8) as u32
    } else {
        opts.scale
    };
    let k = scale as f64;
    let pts = grid_pixels(w, h, step);
    let hw = h * w;
    // Screen position of every point in every frame, None where hidden or behind the camera.
    let pos: Vec<Vec<Option<[f64; 2]>>> = pts
        .iter()
        .map(|&(u, v)| {
            (0..t)
                .map(|f| {
                    let i = f * hw + v * w + u;
                    if tracks.visibility[i] < opts.threshold {
                        return None;
                    }
                    let p = [
                        tracks.track_map[i * 3],
                        tracks.track_map[i * 3 + 1],
                        tracks.track_map[i * 3 + 2],
                    ];
                    tracks.project(p, f).map(|q| [(q[0] + 0.5) * k, (q[1] + 0.5) * k])
                })
                .collect()
        })
        .collect();
    let colors: Vec<[u8; 3]> = pts
        .iter()
        .map(|&(u, v)| {
            tc3r_io::preview::hsv_to_rgb(
                330.0 * u as f64 / w as f64,
                0.55 + 0.45 * v as f64 / h.max(2) as f64,
                1.0,
            )
        })
        .collect();
    let line_w = (0.35 * k).max(1.0);
    let radius = (0.6 * k).max(1.5);
    (0..t)
        .map(|f| {
            let frame = RgbImage {
                width: w as u32,
                height: h as u32,
                data: tracks.rgb[f * hw * 3..(f + 1) * hw * 3].to_vec(),
            };
            let mut img = tc3r_io::preview::upscale_nearest(&frame, scale);
            // Dim and desaturate the video a little so that the trails stand out.
            for px in img.data.chunks_exact_mut(3) {
                let g = (px[0] as f32 * 0.3 + px[1] as f32 * 0.59 + px[2] as f32 * 0.11) * 0.3;
                for c in px.iter_mut() {
                    *c = (*c as f32 * 0.4 + g).round().min(255.0) as u8;
                }
            }
            // Trails first (all dark outlines, then the colors), heads on top.
            let start = f.saturating_sub(opts.tail);
            let fade = |s: usize| 1.0 - (f - s - 1) as f32 / opts.tail.max(1) as f32;
            for outline in [true, false] {
                for (p, &c) in pos.iter().zip(&colors) {
                    for s in start..f {
                        if let (Some(a), Some(b)) = (p[s], p[s + 1]) {
                            if outline {
                                tc3r_io::preview::draw_line(&mut img, a, b, line_w + 2.0, [0, 0, 0], 0.6 * fade(s));
                            } else {
                                tc3r_io::preview::draw_line(&mut img, a, b, line_w, c, fade(s));
                            }
                        }
                    }
                }
            }
            for a in pos.iter().filter_map(|p| p[f]) {
                tc3r_io::preview::draw_disc(&mut img, a[0], a[1], radius + 1.0, [0, 0, 0], 1.0);
            }
            for (p, &c) in pos.iter().zip(&colors) {
                if let Some(a) = p[f] {
                    tc3r_io::preview::draw_disc(&mut img, a[0], a[1], radius, c, 1.0);
                }
            }
            img
        })
        .collect()
}

/// Write preview frames: an animated GIF when `path` ends in `.gif`, else a folder of PNG
/// frames (`frame_00000.png`, ...).
pub fn write_preview(path: &Path, frames: &[RgbImage], delay_ms: u32) -> Result<(), Error> {
    let is_gif = path.extension().is_some_and(|e| e.eq_ignore_ascii_case("gif"));
    if is_gif {
        tc3r_io::preview::write_gif(path, frames, delay_ms)?;
        return Ok(());
    }
    write_dir_atomic(path, |tmp| {
        for (t, f) in frames.iter().enumerate() {
            tc3r_io::image::write_png(tmp.join(frame_name(t, "png")), f.width, f.height, 3, &f.data)?;
        }
        Ok(())
    })
}

fn f32_array(shape: Vec<usize>, v: &[f32]) -> Array {
    Array {
        shape,
        data: ArrayData::F32(v.to_vec()),
    }
}

/// Write tracks as the NPZ `trackcraft3r track --output` writes (atomically, uncompressed):
/// the official output keys `track_map` (T, H, W, 3), `visibility` (T, H, W), `recon_map`
/// (T, H, W, 3) float32 and `rgb` (T, H, W, 3) uint8, plus the cameras `fx_fy_cx_cy` (4,)
/// and `extrinsics_w2c` (T, 4, 4) float64 and `frame_indices` (T,) int64.
pub fn write_tracks_npz(path: &Path, t: &Tracks) -> Result<(), Error> {
    let (n, h, w) = (t.frames, t.height, t.width);
    let ext: Vec<f64> = t.w2c.iter().flat_map(|m| m.iter().flatten().copied()).collect();
    let arrays = [
        ("track_map", f32_array(vec![n, h, w, 3], &t.track_map)),
        ("visibility", f32_array(vec![n, h, w], &t.visibility)),
        ("recon_map", f32_array(vec![n, h, w, 3], &t.recon_map)),
        (
            "rgb",
            Array {
                shape: vec![n, h, w, 3],
                data: ArrayData::U8(t.rgb.clone()),
            },
        ),
        (
            "fx_fy_cx_cy",
            Array {
                shape: vec![4],
                data: ArrayData::F64(t.intrinsics.to_vec()),
            },
        ),
        (
            "extrinsics_w2c",
            Array {
                shape: vec![n, 4, 4],
                data: ArrayData::F64(ext),
            },
        ),
        (
            "frame_indices",
            Array {
                shape: vec![n],
                data: ArrayData::I64((0..n as i64).collect()),
            },
        ),
    ];
    let refs: Vec<(&str, &Array)> = arrays.iter().map(|(k, a)| (*k, a)).collect();
    tc3r_io::npz::write_npz(path, &refs, tc3r_io::npz::NpzCompression::Stored)?;
    Ok(())
}

/// Write a clip as the input NPZ of TrackCraft3R's official `scripts/build_user_npz.py`
/// ([`Clip::to_arrays`]: `rgb`, `depth_map`, `fx_fy_cx_cy`, `extrinsics_w2c`; atomically,
/// uncompressed), which `trackcraft3r track --input` and the official inference read.
pub fn write_clip_npz(path: &Path, clip: &Clip) -> Result<(), Error> {
    let arrays = clip.to_arrays();
    let named: Vec<(&str, &Array)> = arrays.iter().map(|(n, a)| (*n, a)).collect();
    tc3r_io::npz::write_npz(path, &named, tc3r_io::npz::NpzCompression::Stored)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn grid_is_centred_and_in_bounds() {
        let g = grid_pixels(96, 64, 6);
        assert_eq!(g.len(), 16 * 11);
        assert!(g.iter().all(|&(u, v)| u < 96 && v < 64));
        assert_eq!(g[0], (2, 1));
        assert_eq!(grid_pixels(5, 5, 1).len(), 25);
        assert_eq!(grid_pixels(1, 1, 100), vec![(0, 0)]);
    }

    #[test]
    fn atomic_dir_replaces_and_cleans_up() {
        let root = std::env::temp_dir().join(format!("tc3r-export-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&root);
        std::fs::create_dir_all(&root).unwrap();
        let d = root.join("out");
        write_dir_atomic(&d, |t| std::fs::write(t.join("a"), b"1").map_err(|e| io_err(t, e))).unwrap();
        write_dir_atomic(&d, |t| std::fs::write(t.join("b"), b"2").map_err(|e| io_err(t, e))).unwrap();
        assert!(!d.join("a").exists() && d.join("b").exists());
        let r = write_dir_atomic(&d, |_| Err(Error::Input("boom".into())));
        assert!(r.is_err() && d.join("b").exists());
        let left: Vec<_> = std::fs::read_dir(&root).unwrap().collect();
        assert_eq!(left.len(), 1, "temporary folders left behind");
        std::fs::write(root.join("file"), b"").unwrap();
        assert!(write_dir_atomic(&root.join("file"), |_| Ok(())).is_err());
        std::fs::remove_dir_all(&root).unwrap();
    }
}
