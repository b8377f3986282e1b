//! Headless drawing for previews (lines, discs, alpha blending on [`RgbImage`]s) and
//! animated GIF encode / decode.

use std::path::Path;

use image::codecs::gif::{GifDecoder, GifEncoder, Repeat};
use image::{AnimationDecoder, Delay, Frame, RgbaImage};

use crate::image::RgbImage;
use crate::{atomic_write, IoError};

/// A color from hue (degrees), saturation and value in [0, 1].
pub fn hsv_to_rgb(h: f64, s: f64, v: f64) -> [u8; 3] {
    let h = h.rem_euclid(360.0) / 60.0;
    let c = v * s;
    let x = c * (1.0 - (h % 2.0 - 1.0).abs());
    let (r, g, b) = match h as u32 {
        0 => (c, x, 0.0),
        1 => (x, c, 0.0),
        2 => (0.0, c, x),
        3 => (0.0, x, c),
        4 => (x, 0.0, c),
        _ => (c, 0.0, x),
    };
    let m = v - c;
    let q = |t: f64| ((t + m) * 255.0).round().clamp(0.0, 255.0) as u8;
    [q(r), q(g), q(b)]
}

/// Enlarge an image `k` times with nearest neighbour (sharp pixels for tiny clips).
pub fn upscale_nearest(img: &RgbImage, k: u32) -> RgbImage {
    if k <= 1 {
        return img.clone();
    }
    let (w, h) = (img.width * k, img.height * k);
    let mut data = Vec::with_capacity(w as usize * h as usize * 3);
    for y in 0..h {
        let sy = (y / k) as usize;
        for x in 0..w {
            let i = (sy * img.width as usize + (x / k) as usize) * 3;
            data.extend_from_slice(&img.data[i..i + 3]);
        }
    }
    RgbImage {
        width: w,
        height: h,
        data,
    }
}

/// Blend `color` over pixel (x, y) with opacity `alpha` in [0, 1]; outside pixels are ignored.
pub fn blend_pixel(img: &mut RgbImage, x: i64, y: i64, color: [u8; 3], alpha: f32) {
    if x < 0 || y < 0 || x >= img.width as i64 || y >= img.height as i64 {
        return;
    }
    let a = alpha.clamp(0.0, 1.0);
    let i = (y as usize * img.width as usize + x as usize) * 3;
    for (d, &c) in img.data[i..i + 3].iter_mut().zip(&color) {
        let v = *d as f32 * (1.0 - a) + c as f32 * a;
        *d = v.round().clamp(0.0, 255.0) as u8;
    }
}

/// A filled disc of radius `r` pixels centred at (cx, cy) (sub-pixel centre).
pub fn draw_disc(img: &mut RgbImage, cx: f64, cy: f64, r: f64, color: [u8; 3], alpha: f32) {
    if !(cx.is_finite() && cy.is_finite() && r.is_finite()) {
        return;
    }
    let r = r.max(0.5);
    let (x0, x1) = ((cx - r).floor() as i64, (cx + r).ceil() as i64);
    let (y0, y1) = ((cy - r).floor() as i64, (cy + r).ceil() as i64);
    // Skip discs far outside the image (also bounds the loop for huge coordinates).
    if x1 < 0 || y1 < 0 || x0 > img.width as i64 || y0 > img.height as i64 {
        return;
    }
    for y in y0..=y1 {
        for x in x0..=x1 {
            let (dx, dy) = (x as f64 + 0.5 - cx, y as f64 + 0.5 - cy);
            if dx * dx + dy * dy <= r * r {
                blend_pixel(img, x, y, color, alpha);
            }
        }
    }
}

/// A line `width` pixels wide from (x0, y0) to (x1, y1); each pixel is blended once.
pub fn draw_line(img: &mut RgbImage, p0: [f64; 2], p1: [f64; 2], width: f64, color: [u8; 3], alpha: f32) {
    if p0.iter().chain(&p1).any(|v| !v.is_finite()) {
        return;
    }
    let (w, h) = (img.width as f64, img.height as f64);
    // Lines entirely off one side of the image draw nothing.
    let off = |a: f64, b: f64, hi: f64| (a < -width && b < -width) || (a > hi + width && b > hi + width);
    if off(p0[0], p1[0], w) || off(p0[1], p1[1], h) {
        return;
    }
    let r = (width / 2.0).max(0.5);
    let (dx, dy) = (p1[0] - p0[0], p1[1] - p0[1]);
    let len2 = dx * dx + dy * dy;
    let x0 = (p0[0].min(p1[0]) - r).floor().max(-1.0) as i64;
    let x1 = (p0[0].max(p1[0]) + r).ceil().min(w + 1.0) as i64;
    let y0 = (p0[1].min(p1[1]) - r).floor().max(-1.0) as i64;
    let y1 = (p0[1].max(p1[1]) + r).ceil().min(h + 1.0) as i64;
    for y in y0..=y1 {
        for x in x0..=x1 {
            let (px, py) = (x as f64 + 0.5 - p0[0], y as f64 + 0.5 - p0[1]);
            let t = if len2 > 0.0 {
                ((px * dx + py * dy) / len2).clamp(0.0, 1.0)
            } else {
                0.0
            };
            let (ex, ey) = (px - t * dx, py - t * dy);
            if ex * ex + ey * ey <= r * r {
                blend_pixel(img, x, y, color, alpha);
            }
        }
    }
}

/// Encode frames (all the same size) as an animated, looping GIF, `delay_ms` per frame.
pub fn encode_gif(frames: &[RgbImage], delay_ms: u32) -> Result<Vec<u8>, IoError> {
    let first = frames
        .first()
        .ok_or_else(|| IoError::Image("GIF with no frames".into()))?;
    let mut out = Vec::new();
    {
        let mut enc = GifEncoder::new_with_speed(&mut out, 10);
        enc.set_repeat(Repeat::Infinite)
            .map_err(|e| IoError::Image(format!("encoding GIF: {e}")))?;
        for (i, f) in frames.iter().enumerate() {
            if (f.width, f.height) != (first.width, first.height) || f.data.len() != (f.width * f.height * 3) as usize {
                return Err(IoError::Image(format!(
                    "GIF frame {i} is {}x{} ({} bytes), frame 0 is {}x{}",
                    f.width,
                    f.height,
                    f.data.len(),
                    first.width,
                    first.height
                )));
            }
            let rgba: Vec<u8> = f.data.chunks_exact(3).flat_map(|p| [p[0], p[1], p[2], 255]).collect();
            let img = RgbaImage::from_raw(f.width, f.height, rgba)
                .ok_or_else(|| IoError::Image("GIF frame buffer size".into()))?;
            let frame = Frame::from_parts(img, 0, 0, Delay::from_numer_denom_ms(delay_ms, 1));
            enc.encode_frame(frame)
                .map_err(|e| IoError::Image(format!("encoding GIF frame {i}: {e}")))?;
        }
    }
    Ok(out)
}

/// Write an animated GIF atomically (temp file + rename).
pub fn write_gif(path: impl AsRef<Path>, frames: &[RgbImage], delay_ms: u32) -> Result<(), IoError> {
    let path = path.as_ref();
    let bytes = encode_gif(frames, delay_ms).map_err(|e| e.in_file(path))?;
    atomic_write(path, |w| {
        use std::io::Write;
        w.write_all(&bytes)
    })
}

/// Decode every frame of an animated GIF to RGB (composited, alpha dropped).
pub fn decode_gif(bytes: &[u8]) -> Result<Vec<RgbImage>, IoError> {
    let dec = GifDecoder::new(std::io::Cursor::new(bytes)).map_err(|e| IoError::Image(format!("decoding GIF: {e}")))?;
    let frames = dec
        .into_frames()
        .collect_frames()
        .map_err(|e| IoError::Image(format!("decoding GIF: {e}")))?;
    Ok(frames
        .into_iter()
        .map(|f| {
            let b = f.into_buffer();
            RgbImage {
                width: b.width(),
                height: b.height(),
                data: b.into_raw().chunks_exact(4).flat_map(|p| [p[0], p[1], p[2]]).collect(),
            }
        })
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn blank(w: u32, h: u32, v: u8) -> RgbImage {
        RgbImage {
            width: w,
            height: h,
            data: vec![v; (w * h * 3) as usize],
        }
    }

    #[test]
    fn hsv_primaries() {
        assert_eq!(hsv_to_rgb(0.0, 1.0, 1.0), [255, 0, 0]);
        assert_eq!(hsv_to_rgb(120.0, 1.0, 1.0), [0, 255, 0]);
        assert_eq!(hsv_to_rgb(240.0, 1.0, 1.0), [0, 0, 255]);
        assert_eq!(hsv_to_rgb(360.0 + 60.0, 1.0, 1.0), [255, 255, 0]);
        assert_eq!(hsv_to_rgb(10.0, 0.0, 0.5), [128, 128, 128]);
    }

    #[test]
    fn drawing_stays_in_bounds_and_blends() {
        let mut img = blank(10, 8, 0);
        draw_line(&mut img, [-5.0, 4.0], [20.0, 4.0], 1.0, [200, 100, 0], 1.0);
        // The row the line crosses is painted across the image, others are untouched.
        assert!((0..10).all(|x| img.data[(4 * 10 + x) * 3] == 200));
        assert!(img.data[..3 * 10 * 2].iter().all(|&v| v == 0));
        draw_disc(&mut img, 1e30, -1e30, 3.0, [255; 3], 1.0);
        draw_line(&mut img, [f64::NAN, 0.0], [1.0, 1.0], 2.0, [255; 3], 1.0);
        let mut half = blank(1, 1, 100);
        blend_pixel(&mut half, 0, 0, [200, 0, 100], 0.5);
        assert_eq!(half.data, [150, 50, 100]);
        let up = upscale_nearest(&half, 3);
        assert_eq!((up.width, up.height), (3, 3));
        assert!(up.data.chunks(3).all(|p| p == [150, 50, 100]));
    }

    #[test]
    fn gif_roundtrip() {
        let mut frames = vec![blank(16, 12, 30), blank(16, 12, 30), blank(16, 12, 30)];
        draw_disc(&mut frames[1], 8.0, 6.0, 3.0, [255, 0, 0], 1.0);
        let gif = encode_gif(&frames, 100).unwrap();
        let back = decode_gif(&gif).unwrap();
        assert_eq!(back.len(), 3);
        assert!(back.iter().all(|f| (f.width, f.height) == (16, 12)));
        let px = |f: &RgbImage, x: usize, y: usize| f.data[(y * 16 + x) * 3..][..3].to_vec();
        assert!(px(&back[1], 8, 6)[0] > 200 && px(&back[0], 8, 6)[0] < 60);
        assert!(encode_gif(&[], 100).is_err());
        assert!(encode_gif(&[blank(2, 2, 0), blank(3, 2, 0)], 100).is_err());
        assert!(decode_gif(b"GIF89a garbage").is_err());
    }
}
