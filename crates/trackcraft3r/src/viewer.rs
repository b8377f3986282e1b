//! An interactive 3D viewer of a result in one self-contained HTML file: the frame-0 point
//! cloud coloured by the video, moving along its tracks with fading trails, occluded points
//! dimmed or hidden, the cameras as frusta; play/pause, a frame slider, orbit/pan/zoom,
//! point size, subsampling, trail and camera controls.
//!
//! The page needs no network: its WebGL renderer is hand-written (no library is inlined) and
//! the data is embedded in it. A grid of frame-0 pixels, every [`ViewerOptions::step`]-th in u
//! and v (by default the smallest step that keeps points x frames within
//! [`ViewerOptions::max_point_frames`], so a 480 x 832 x 12 result embeds every 3rd pixel and
//! opens in well under a second), is stored as: positions quantized to 16 bits per axis over
//! their range (delta-coded over frames), visibility in 8 bits (exact about 0.5), frame-0
//! colours in 8 bits, the whole zlib-compressed and base64-encoded; the page inflates it
//! with the browser's `DecompressionStream`. The page says on screen how many of the
//! frame-0 pixels it shows.
//!
//! For tests and automation the page exposes `window.viewerState` (`ready`, `frame`,
//! `frames`, `playing`, `pointsDrawn`, `pointsEmbedded`, `totalPixels`, `step`, `subsample`,
//! `occluded`, `grid`, ...), `window.viewerSetFrame(t)` and `window.viewerPoints([[u, v],
//! ...])`, which returns, for frame-0 pixels on the embedded grid, the decoded 3D position at
//! the current frame, the visibility, whether the point is drawn and where on the canvas
//! (CSS pixels).
//!
//! ```no_run
//! # fn main() -> Result<(), trackcraft3r::Error> {
//! # let tracks: trackcraft3r::Tracks = unimplemented!();
//! use trackcraft3r::viewer::{write_viewer, ViewerOptions};
//! write_viewer("tracks.html".as_ref(), &tracks, &ViewerOptions::default())?;
//! # Ok(()) }
//! ```

use std::io::Write;
use std::path::Path;

use tc3r_track::preprocess::{mat4, percentile};

use crate::{Error, Tracks};

/// The page: markup, style and the WebGL renderer; `/*TC3R_META*/` and `TC3R_DATA` are
/// replaced by the metadata JSON and the base64 data.
const TEMPLATE: &str = include_str!("viewer.html");

/// What to embed in the viewer page.
#[derive(Clone, Debug, PartialEq)]
pub struct ViewerOptions {
    /// Embed every `step`-th frame-0 pixel in u and v (1: all of them). `None`: the smallest
    /// step whose points x frames fit [`ViewerOptions::max_point_frames`].
    pub step: Option<usize>,
    /// Budget of embedded points x frames when `step` is `None` (default 600,000: 50,000
    /// points for a 12-frame clip). The file takes about 4 to 8 bytes per point and frame.
    pub max_point_frames: usize,
    /// The page title.
    pub title: String,
}

impl Default for ViewerOptions {
    fn default() -> Self {
        ViewerOptions {
            step: None,
            max_point_frames: 600_000,
            title: "trackcraft3r tracks".into(),
        }
    }
}

/// The arrays the viewer reads, borrowed (a [`Tracks`] converts with `From`; the Python
/// bindings build one from numpy arrays). Shapes as in [`Tracks`].
#[derive(Clone, Copy, Debug)]
pub struct ViewerInput<'a> {
    /// Number of frames T.
    pub frames: usize,
    /// Height H (model resolution).
    pub height: usize,
    /// Width W.
    pub width: usize,
    /// (T, H, W, 3) frame-0 camera coordinates.
    pub track_map: &'a [f32],
    /// (T, H, W) visibility probability.
    pub visibility: &'a [f32],
    /// (T, H, W, 3) uint8 frames; frame 0 colours the points.
    pub rgb: &'a [u8],
    /// fx, fy, cx, cy in pixels at (H, W).
    pub intrinsics: [f64; 4],
    /// (T) world-to-camera 4x4 matrices.
    pub w2c: &'a [[[f64; 4]; 4]],
}

impl<'a> From<&'a Tracks> for ViewerInput<'a> {
    fn from(t: &'a Tracks) -> Self {
        ViewerInput {
            frames: t.frames,
            height: t.height,
            width: t.width,
            track_map: &t.track_map,
            visibility: &t.visibility,
            rgb: &t.rgb,
            intrinsics: t.intrinsics,
            w2c: &t.w2c,
        }
    }
}

/// The viewer page of `tracks` as HTML text.
pub fn viewer_html(tracks: &Tracks, opts: &ViewerOptions) -> Result<String, Error> {
    ViewerInput::from(tracks).html(opts)
}

/// Write the viewer page of `tracks` to `path` (atomically: a temporary file renamed into
/// place). One call per result: `batch` writes one page per clip this way.
pub fn write_viewer(path: &Path, tracks: &Tracks, opts: &ViewerOptions) -> Result<(), Error> {
    ViewerInput::from(tracks).write(path, opts)
}

/// The grid step [`ViewerOptions::step`]` = None` picks: the smallest whose points x frames
/// fit `max_point_frames` (at least 1).
pub fn auto_step(frames: usize, height: usize, width: usize, max_point_frames: usize) -> usize {
    let budget = max_point_frames.max(1);
    (1..=height.max(width).max(1))
        .find(|&s| height.div_ceil(s) * width.div_ceil(s) * frames.max(1) <= budget)
        .unwrap_or(height.max(width).max(1))
}

/// Visibility in one byte, exact about the 0.5 threshold the page uses: 0..=127 for
/// v < 0.5, 128..=254 for v >= 0.5; 255 marks a point without a finite position.
pub const VIS_INVALID: u8 = 255;

fn vis_byte(v: f32) -> u8 {
    if v >= 0.5 {
        128 + (((v.min(1.0) - 0.5) / 0.5) * 126.0).round() as u8
    } else {
        (((v.max(0.0)) / 0.5) * 127.0).round().min(127.0) as u8
    }
}

/// The decoded visibility of a byte (the page's `visOf`), the inverse of the encoding up to
/// its quantization (1/254).
pub fn vis_of_byte(b: u8) -> f32 {
    if b >= 128 {
        0.5 + (b.min(254) - 128) as f32 / 126.0 * 0.5
    } else {
        b as f32 / 127.0 * 0.5
    }
}

fn base64(bytes: &[u8]) -> String {
    const A: &[u8; 64] = b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
    let mut s = String::with_capacity(bytes.len().div_ceil(3) * 4);
    for c in bytes.chunks(3) {
        let n = (c[0] as u32) << 16 | (*c.get(1).unwrap_or(&0) as u32) << 8 | *c.get(2).unwrap_or(&0) as u32;
        s.push(A[(n >> 18) as usize & 63] as char);
        s.push(A[(n >> 12) as usize & 63] as char);
        s.push(if c.len() > 1 {
            A[(n >> 6) as usize & 63] as char
        } else {
            '='
        });
        s.push(if c.len() > 2 { A[n as usize & 63] as char } else { '=' });
    }
    s
}

fn deflate(bytes: &[u8]) -> Vec<u8> {
    let mut e = flate2::write::ZlibEncoder::new(Vec::new(), flate2::Compression::new(6));
    // Writing into a Vec cannot fail.
    e.write_all(bytes).expect("in-memory deflate");
    e.finish().expect("in-memory deflate")
}

impl ViewerInput<'_> {
    fn check(&self, opts: &ViewerOptions) -> Result<(), Error> {
        let (t, h, w) = (self.frames, self.height, self.width);
        let bad = |what: &str, got: usize, want: usize| {
            Error::Input(format!(
                "viewer: {what} holds {got} values, expected {want} for {t} frames of {w}x{h}"
            ))
        };
        if t == 0 || h == 0 || w == 0 {
            return Err(Error::Input(format!(
                "viewer: the result is empty ({t} frames of {w}x{h})"
            )));
        }
        let n = t * h * w;
        if self.track_map.len() != n * 3 {
            return Err(bad("track_map", self.track_map.len(), n * 3));
        }
        if self.visibility.len() != n {
            return Err(bad("visibility", self.visibility.len(), n));
        }
        if self.rgb.len() != n * 3 {
            return Err(bad("rgb", self.rgb.len(), n * 3));
        }
        if self.w2c.len() != t {
            return Err(Error::Input(format!(
                "viewer: {} camera matrices for {t} frames",
                self.w2c.len()
            )));
        }
        if self.w2c.iter().flatten().flatten().any(|x| !x.is_finite()) || self.intrinsics.iter().any(|x| !x.is_finite())
        {
            return Err(Error::Input("viewer: the cameras hold non-finite values".into()));
        }
        if self.intrinsics[0] <= 0.0 || self.intrinsics[1] <= 0.0 {
            return Err(Error::Input(format!(
                "viewer: focal lengths fx {}, fy {} must be positive",
                self.intrinsics[0], self.intrinsics[1]
            )));
        }
        if opts.step == Some(0) {
            return Err(Error::Input("viewer: the grid step must be at least 1 pixel".into()));
        }
        if mat4(&self.w2c[0]).determinant().abs() < 1e-12 {
            return Err(Error::Input("viewer: frame 0's camera matrix is singular".into()));
        }
        Ok(())
    }

    /// The viewer page as HTML text.
    pub fn html(&self, opts: &ViewerOptions) -> Result<String, Error> {
        self.check(opts)?;
        let (t, h, w) = (self.frames, self.height, self.width);
        let hw = h * w;
        let step = opts
            .step
            .unwrap_or_else(|| auto_step(t, h, w, opts.max_point_frames))
            .min(h.max(w));
        let grid = crate::export::grid_pixels(w, h, step);
        let (ou, ov) = grid[0];
        let gw = grid.iter().filter(|&&(_, v)| v == ov).count();
        let gh = grid.len() / gw;
        let n = grid.len();

        // Positions of the embedded points, frame-major, and which are finite.
        let pos = |f: usize, (u, v): (usize, usize)| -> Option<[f32; 3]> {
            let o = ((f * h + v) * w + u) * 3;
            let p = [self.track_map[o], self.track_map[o + 1], self.track_map[o + 2]];
            p.iter().all(|x| x.is_finite()).then_some(p)
        };
        let mut lo = [f64::INFINITY; 3];
        let mut hi = [f64::NEG_INFINITY; 3];
        for f in 0..t {
            for &uv in &grid {
                if let Some(p) = pos(f, uv) {
                    for a in 0..3 {
                        lo[a] = lo[a].min(p[a] as f64);
                        hi[a] = hi[a].max(p[a] as f64);
                    }
                }
            }
        }
        if !lo[0].is_finite() {
            lo = [0.0; 3];
            hi = [1.0; 3];
        }
        let scale: Vec<f64> = (0..3).map(|a| (hi[a] - lo[a]).max(1e-9) / 65535.0).collect();
        let quant = |x: f32, a: usize| -> u16 { ((x as f64 - lo[a]) / scale[a]).round().clamp(0.0, 65535.0) as u16 };

        // colours (N x 3), visibility (T x N), positions: per frame and axis, the low bytes of
        // the 16-bit codes (delta to the previous frame), then the high bytes.
        let mut blob = Vec::with_capacity(n * 3 + t * n + t * n * 6);
        for &(u, v) in &grid {
            blob.extend_from_slice(&self.rgb[(v * w + u) * 3..(v * w + u) * 3 + 3]);
        }
        for f in 0..t {
            for &(u, v) in &grid {
                let vis = self.visibility[f * hw + v * w + u];
                blob.push(if pos(f, (u, v)).is_some() && vis.is_finite() {
                    vis_byte(vis)
                } else {
                    VIS_INVALID
                });
            }
        }
        let mut lo_bytes = Vec::with_capacity(t * n * 3);
        let mut hi_bytes = Vec::with_capacity(t * n * 3);
        let mut prev = vec![0u16; 3 * n];
        for f in 0..t {
            for a in 0..3 {
                for (i, &uv) in grid.iter().enumerate() {
                    // A point without a position keeps its previous code (it is not drawn).
                    let q = pos(f, uv).map_or(prev[a * n + i], |p| quant(p[a], a));
                    let d = q.wrapping_sub(prev[a * n + i]);
                    prev[a * n + i] = q;
                    lo_bytes.push(d as u8);
                    hi_bytes.push((d >> 8) as u8);
                }
            }
        }
        blob.extend_from_slice(&lo_bytes);
        blob.extend_from_slice(&hi_bytes);
        let data = base64(&deflate(&blob));

        // Where to look first: the median frame-0 point, and the scene's size around it.
        let first: Vec<[f32; 3]> = grid.iter().filter_map(|&uv| pos(0, uv)).collect();
        let median = |a: usize| {
            let mut v: Vec<f64> = first.iter().map(|p| p[a] as f64).collect();
            if v.is_empty() {
                0.0
            } else {
                percentile(&mut v, 50.0)
            }
        };
        let center = [median(0), median(1), median(2).max(1e-3)];
        let mut dist: Vec<f64> = first
            .iter()
            .map(|p| {
                let d = [
                    p[0] as f64 - center[0],
                    p[1] as f64 - center[1],
                    p[2] as f64 - center[2],
                ];
                (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt()
            })
            .collect();
        let radius = if dist.is_empty() {
            1.0
        } else {
            percentile(&mut dist, 90.0).max(1e-3)
        };
        // Frame t's camera in frame-0 camera coordinates (the tracks' space), row-major.
        let w2c0 = mat4(&self.w2c[0]);
        let cams: Vec<Vec<f64>> = self
            .w2c
            .iter()
            .map(|m| {
                let c2w = w2c0 * mat4(m).inverse();
                let r = c2w.transpose().to_cols_array();
                r.to_vec()
            })
            .collect();
        let meta = serde_json::json!({
            "version": 1,
            "title": opts.title,
            "frames": t,
            "height": h,
            "width": w,
            "step": step,
            "ou": ou,
            "ov": ov,
            "gw": gw,
            "gh": gh,
            "n": n,
            "lo": lo,
            "scale": scale,
            "intrinsics": self.intrinsics,
            "cams": cams,
            "center": center,
            "radius": radius,
        });
        // JSON inside a <script> element: no `<` may start a closing tag.
        let meta = meta.to_string().replace('<', "\\u003c");
        Ok(TEMPLATE
            .replacen("/*TC3R_META*/", &meta, 1)
            .replacen("TC3R_DATA", &data, 1))
    }

    /// Write the viewer page to `path` atomically.
    pub fn write(&self, path: &Path, opts: &ViewerOptions) -> Result<(), Error> {
        let html = self.html(opts)?;
        tc3r_io::atomic_write(path, |f| f.write_all(html.as_bytes()))?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn visibility_bytes_are_exact_about_one_half() {
        for v in [0.0f32, 0.1, 0.4999, 0.5, 0.50001, 0.77, 1.0, 1.5, -0.2] {
            let b = vis_byte(v);
            assert_ne!(b, VIS_INVALID);
            assert_eq!(b >= 128, v >= 0.5, "{v} -> {b}");
            assert!(
                (vis_of_byte(b) - v.clamp(0.0, 1.0)).abs() <= 0.5 / 126.0 + 1e-6,
                "{v} -> {b}"
            );
        }
    }

    #[test]
    fn base64_matches_the_standard_alphabet() {
        assert_eq!(base64(b""), "");
        assert_eq!(base64(b"f"), "Zg==");
        assert_eq!(base64(b"fo"), "Zm8=");
        assert_eq!(base64(b"foobar"), "Zm9vYmFy");
        assert_eq!(base64(&[0xfb, 0xff]), "+/8=");
    }

    #[test]
    fn auto_step_fits_the_budget() {
        assert_eq!(auto_step(12, 480, 832, 600_000), 3);
        assert_eq!(auto_step(8, 64, 96, 600_000), 1);
        let s = auto_step(120, 480, 832, 600_000);
        assert!(480usize.div_ceil(s) * 832usize.div_ceil(s) * 120 <= 600_000);
        assert!(480usize.div_ceil(s - 1) * 832usize.div_ceil(s - 1) * 120 > 600_000);
        assert_eq!(auto_step(1, 1, 1, 0), 1);
    }
}
