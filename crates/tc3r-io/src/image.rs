//! Image decode (JPEG, PNG, GIF) to RGB u8 and PNG encode.

use std::path::Path;

use image::ImageEncoder;

use crate::{atomic_write, IoError};

/// An 8-bit image in row-major, interleaved channel order.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RgbImage {
    pub width: u32,
    pub height: u32,
    /// `height * width * 3` bytes, R G B per pixel.
    pub data: Vec<u8>,
}

/// Decode JPEG / PNG / GIF bytes (format sniffed from the content) to RGB u8.
/// Gray and RGBA images are converted (alpha is dropped).
pub fn decode_rgb8(bytes: &[u8]) -> Result<RgbImage, IoError> {
    let img = image::load_from_memory(bytes).map_err(|e| IoError::Image(format!("decoding: {e}")))?;
    let rgb = img.to_rgb8();
    Ok(RgbImage {
        width: rgb.width(),
        height: rgb.height(),
        data: rgb.into_raw(),
    })
}

/// Read and decode an image file to RGB u8.
pub fn read_rgb8(path: impl AsRef<Path>) -> Result<RgbImage, IoError> {
    let path = path.as_ref();
    let bytes = std::fs::read(path).map_err(|e| IoError::io(path, e))?;
    decode_rgb8(&bytes).map_err(|e| e.in_file(path))
}

/// Encode 8-bit pixels as PNG. `channels`: 1 (gray), 2 (gray+alpha), 3 (RGB) or 4 (RGBA).
pub fn encode_png(width: u32, height: u32, channels: u8, data: &[u8]) -> Result<Vec<u8>, IoError> {
    let color = match channels {
        1 => image::ExtendedColorType::L8,
        2 => image::ExtendedColorType::La8,
        3 => image::ExtendedColorType::Rgb8,
        4 => image::ExtendedColorType::Rgba8,
        c => return Err(IoError::Image(format!("PNG with {c} channels (expected 1 to 4)"))),
    };
    let need = width as usize * height as usize * channels as usize;
    if data.len() != need {
        return Err(IoError::Image(format!(
            "{width}x{height}x{channels} image needs {need} bytes, got {}",
            data.len()
        )));
    }
    let mut out = Vec::new();
    image::codecs::png::PngEncoder::new(&mut out)
        .write_image(data, width, height, color)
        .map_err(|e| IoError::Image(format!("encoding PNG: {e}")))?;
    Ok(out)
}

/// Encode an RGB image as PNG.
pub fn encode_png_rgb8(img: &RgbImage) -> Result<Vec<u8>, IoError> {
    encode_png(img.width, img.height, 3, &img.data)
}

/// Write a PNG file atomically.
pub fn write_png(path: impl AsRef<Path>, width: u32, height: u32, channels: u8, data: &[u8]) -> Result<(), IoError> {
    let path = path.as_ref();
    let bytes = encode_png(width, height, channels, data).map_err(|e| e.in_file(path))?;
    atomic_write(path, |w| {
        use std::io::Write;
        w.write_all(&bytes)
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn png_roundtrip() {
        let data: Vec<u8> = (0..4 * 3 * 3).map(|i| (i * 7) as u8).collect();
        let png = encode_png(4, 3, 3, &data).unwrap();
        let img = decode_rgb8(&png).unwrap();
        assert_eq!((img.width, img.height), (4, 3));
        assert_eq!(img.data, data);
        let gray = encode_png(2, 1, 1, &[10, 200]).unwrap();
        assert_eq!(decode_rgb8(&gray).unwrap().data, vec![10, 10, 10, 200, 200, 200]);
    }

    #[test]
    fn bad_bytes_error() {
        assert!(decode_rgb8(b"not an image").is_err());
        assert!(encode_png(2, 2, 3, &[0; 5]).is_err());
        assert!(encode_png(1, 1, 5, &[0; 5]).is_err());
    }
}
