//! Per-frame depth images: OpenEXR (float) and 16-bit PNG (integer units times a scale).

use std::path::Path;

use crate::IoError;

/// A depth map read from an image file, row-major `height * width`, in the file's units
/// times the scale given to [`read_depth_image`] (EXR values are taken as they are).
#[derive(Debug, Clone, PartialEq)]
pub struct DepthImage {
    /// Width in pixels.
    pub width: usize,
    /// Height in pixels.
    pub height: usize,
    /// Depth values (0 where a PNG stores 0: no measurement).
    pub data: Vec<f32>,
}

/// Read a 16-bit grayscale PNG depth map; each value is multiplied by `scale` (metres per
/// unit: 0.001 for millimetre PNGs). 8-bit and color PNGs are refused: they cannot hold depth.
pub fn read_depth_png16(path: impl AsRef<Path>, scale: f64) -> Result<DepthImage, IoError> {
    let path = path.as_ref();
    let bytes = std::fs::read(path).map_err(|e| IoError::io(path, e))?;
    decode_depth_png16(&bytes, path, scale)
}

/// [`read_depth_png16`] on bytes in memory; `path` only names the file in messages.
/// The decoder's default limits apply (at most 512 MiB decoded).
pub fn decode_depth_png16(bytes: &[u8], path: &Path, scale: f64) -> Result<DepthImage, IoError> {
    let img = image::load_from_memory_with_format(bytes, image::ImageFormat::Png)
        .map_err(|e| IoError::Image(format!("{}: decoding PNG depth: {e}", path.display())))?;
    let (width, height) = (img.width() as usize, img.height() as usize);
    let g = match img {
        image::DynamicImage::ImageLuma16(g) => g,
        other => {
            return Err(IoError::Image(format!(
                "{}: depth PNG must be 16-bit grayscale, this one is {:?}; save depth as 16-bit PNG (e.g. millimetres) or EXR",
                path.display(),
                other.color()
            )))
        }
    };
    let data = g.into_raw().into_iter().map(|v| (v as f64 * scale) as f32).collect();
    Ok(DepthImage { width, height, data })
}

/// Read a depth image by extension: `.exr` (channel `Z`, else `Y`, else the first) or
/// `.png` (16-bit, times `png_scale`).
pub fn read_depth_image(path: impl AsRef<Path>, png_scale: f64) -> Result<DepthImage, IoError> {
    let path = path.as_ref();
    let ext = path
        .extension()
        .map(|e| e.to_string_lossy().to_ascii_lowercase())
        .unwrap_or_default();
    match ext.as_str() {
        "exr" => {
            let c = crate::exr::read_exr_depth(path)?;
            Ok(DepthImage {
                width: c.width,
                height: c.height,
                data: c.data,
            })
        }
        "png" => read_depth_png16(path, png_scale),
        _ => Err(IoError::Image(format!(
            "{}: depth images must be .exr or 16-bit .png",
            path.display()
        ))),
    }
}

/// Encode a 16-bit grayscale PNG (e.g. depth in millimetres), for tests and tools.
pub fn encode_png16(width: u32, height: u32, data: &[u16]) -> Result<Vec<u8>, IoError> {
    let img = image::ImageBuffer::<image::Luma<u16>, Vec<u16>>::from_raw(width, height, data.to_vec())
        .ok_or_else(|| IoError::Image(format!("{width}x{height} image needs {} values", width * height)))?;
    let mut out = std::io::Cursor::new(Vec::new());
    image::DynamicImage::ImageLuma16(img)
        .write_to(&mut out, image::ImageFormat::Png)
        .map_err(|e| IoError::Image(format!("encoding PNG: {e}")))?;
    Ok(out.into_inner())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn png16_and_exr_depth() {
        let dir = std::env::temp_dir().join(format!("tc3r-depth-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let mm: Vec<u16> = vec![0, 1000, 2500, 65535, 7, 1];
        std::fs::write(dir.join("d.png"), encode_png16(3, 2, &mm).unwrap()).unwrap();
        let d = read_depth_image(dir.join("d.png"), 0.001).unwrap();
        assert_eq!((d.width, d.height), (3, 2));
        assert_eq!(d.data[1], 1.0);
        assert!((d.data[3] - 65.535).abs() < 1e-5);
        crate::exr::write_exr_f32(dir.join("d.exr"), 3, 2, &[("Z", &[1.0, 2.0, 3.0, 4.0, 5.0, 6.0])]).unwrap();
        assert_eq!(read_depth_image(dir.join("d.exr"), 0.001).unwrap().data[5], 6.0);
        // An 8-bit PNG is refused with a message that says what to use.
        std::fs::write(
            dir.join("rgb.png"),
            crate::image::encode_png(1, 1, 3, &[1, 2, 3]).unwrap(),
        )
        .unwrap();
        let e = read_depth_image(dir.join("rgb.png"), 0.001).unwrap_err().to_string();
        assert!(e.contains("16-bit"), "{e}");
        assert!(read_depth_image(dir.join("d.tiff"), 1.0).is_err());
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
