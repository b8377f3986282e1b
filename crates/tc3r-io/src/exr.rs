//! OpenEXR: read one float channel (depth maps) and write float32 channel sets (track maps).
//!
//! # Resource limits
//! The decoder sizes its sample buffers from the header's data window before it reads a
//! pixel, so the header is checked first, with checked arithmetic: every layer's chunk
//! offset table (8 bytes per chunk) must lie in the file, the uncompressed pixel bytes may
//! be at most [`MAX_EXR_COMPRESSION_RATIO`] times the file length (no EXR compression the
//! decoder supports gets near that), and the layer may hold at most
//! [`DEFAULT_MAX_EXR_SAMPLES`] samples (pixels times channels; a different ceiling with
//! [`read_exr_channels_from_bytes`]). Anything else is an [`IoError::Image`] before
//! allocating.

use std::io::Cursor;
use std::path::Path;

use exr::prelude::*;
use std::result::Result;

use crate::{atomic_write, IoError};

/// One channel of an EXR image as f32, row-major `height * width`.
#[derive(Debug, Clone, PartialEq)]
pub struct ExrChannel {
    /// The channel name as stored (e.g. `Z`, `R`, `depth.V`).
    pub name: String,
    /// Image width in pixels.
    pub width: usize,
    /// Image height in pixels.
    pub height: usize,
    /// `height * width` samples, converted to f32.
    pub data: Vec<f32>,
}

/// Default ceiling on the samples (pixels times channels) of one EXR layer: 2^27,
/// 512 MiB as f32 (a 4-channel 8K image, or a 16K x 8K depth map).
pub const DEFAULT_MAX_EXR_SAMPLES: usize = 1 << 27;

/// Uncompressed pixel bytes may be at most this many times the file length. The
/// strongest supported codec, PXR24 (24-bit floats, then zlib), reaches about 1376.
pub const MAX_EXR_COMPRESSION_RATIO: u64 = 2048;

fn exr_err(path: &Path, what: &str, e: impl std::fmt::Display) -> IoError {
    IoError::Image(format!("{}: {what} EXR: {e}", path.display()))
}

/// Check every header's declared sizes against the file length and `max_samples`
/// (module docs: resource limits) before the decoder allocates anything.
fn check_exr_header(bytes: &[u8], path: &Path, max_samples: usize) -> Result<(), IoError> {
    let bad = |e: String| exr_err(path, "reading", e);
    let meta = exr::meta::MetaData::read_from_buffered(bytes, false).map_err(|e| bad(e.to_string()))?;
    let file_len = bytes.len() as u64;
    let mut chunks = 0u64;
    for h in meta.headers.iter() {
        chunks = chunks.saturating_add(h.chunk_count as u64);
        if chunks.saturating_mul(8) > file_len {
            return Err(bad(format!(
                "the header declares {chunks} chunks, whose offset table alone needs more than the {file_len}-byte file; the file is truncated or corrupt"
            )));
        }
        let (w, hh) = (h.layer_size.width() as u64, h.layer_size.height() as u64);
        let px = w.saturating_mul(hh);
        let samples = px.saturating_mul(h.channels.list.len() as u64);
        let sample_bytes: u64 = h
            .channels
            .list
            .iter()
            .map(|c| px.saturating_mul(c.sample_type.bytes_per_sample() as u64))
            .fold(0, u64::saturating_add);
        if samples > max_samples as u64 {
            return Err(bad(format!(
                "a {w}x{hh} layer with {} channels holds {samples} samples, more than the ceiling of {max_samples}",
                h.channels.list.len()
            )));
        }
        if !h.deep && sample_bytes > file_len.saturating_mul(MAX_EXR_COMPRESSION_RATIO) {
            return Err(bad(format!(
                "a {w}x{hh} layer needs {sample_bytes} bytes of pixels, which a {file_len}-byte file cannot hold; the file is truncated or corrupt"
            )));
        }
    }
    Ok(())
}

/// Every channel of the first valid layer of an EXR file, converted to f32 (the channels
/// are in the file's order, which EXR sorts by name). Limits: [`DEFAULT_MAX_EXR_SAMPLES`].
pub fn read_exr_channels(path: impl AsRef<Path>) -> Result<Vec<ExrChannel>, IoError> {
    let path = path.as_ref();
    let bytes = std::fs::read(path).map_err(|e| IoError::io(path, e))?;
    read_exr_channels_from_bytes(&bytes, path, DEFAULT_MAX_EXR_SAMPLES)
}

/// [`read_exr_channels`] on bytes in memory, with a ceiling of `max_samples` samples
/// (pixels times channels); `path` only names the file in messages.
pub fn read_exr_channels_from_bytes(bytes: &[u8], path: &Path, max_samples: usize) -> Result<Vec<ExrChannel>, IoError> {
    check_exr_header(bytes, path, max_samples)?;
    let image = read()
        .no_deep_data()
        .largest_resolution_level()
        .all_channels()
        .first_valid_layer()
        .all_attributes()
        .from_buffered(Cursor::new(bytes))
        .map_err(|e| exr_err(path, "reading", e))?;
    let layer = image.layer_data;
    let (width, height) = (layer.size.width(), layer.size.height());
    Ok(layer
        .channel_data
        .list
        .iter()
        .map(|c| ExrChannel {
            name: c.name.to_string(),
            width,
            height,
            data: c.sample_data.values_as_f32().collect(),
        })
        .collect())
}

/// The depth channel of an EXR depth map: `Z` if present, else `Y` (luminance), else a
/// channel whose name ends in `.Z`/`.V`/`depth`, else the first channel.
pub fn read_exr_depth(path: impl AsRef<Path>) -> Result<ExrChannel, IoError> {
    let path = path.as_ref();
    let bytes = std::fs::read(path).map_err(|e| IoError::io(path, e))?;
    read_exr_depth_from_bytes(&bytes, path, DEFAULT_MAX_EXR_SAMPLES)
}

/// [`read_exr_depth`] on bytes in memory, with a ceiling of `max_samples` samples;
/// `path` only names the file in messages.
pub fn read_exr_depth_from_bytes(bytes: &[u8], path: &Path, max_samples: usize) -> Result<ExrChannel, IoError> {
    let mut chans = read_exr_channels_from_bytes(bytes, path, max_samples)?;
    if chans.is_empty() {
        return Err(exr_err(path, "reading", "the image has no channels"));
    }
    let pick = |chans: &[ExrChannel]| {
        let by = |f: &dyn Fn(&str) -> bool| chans.iter().position(|c| f(&c.name));
        by(&|n| n == "Z")
            .or_else(|| by(&|n| n == "Y"))
            .or_else(|| by(&|n| n.ends_with(".Z") || n.ends_with(".V") || n.to_ascii_lowercase().ends_with("depth")))
            .unwrap_or(0)
    };
    let i = pick(&chans);
    Ok(chans.swap_remove(i))
}

/// Write a single-layer float32 EXR (ZIP compressed) with the given named channels, each
/// `height * width` row-major samples; atomically (temp file + rename).
pub fn write_exr_f32(
    path: impl AsRef<Path>,
    width: usize,
    height: usize,
    channels: &[(&str, &[f32])],
) -> Result<(), IoError> {
    let path = path.as_ref();
    if width == 0 || height == 0 || channels.is_empty() {
        return Err(exr_err(
            path,
            "writing",
            format!("{width}x{height} image with {} channels", channels.len()),
        ));
    }
    for (name, data) in channels {
        if data.len() != width * height {
            return Err(exr_err(
                path,
                "writing",
                format!("channel `{name}` has {} samples, expected {width}x{height}", data.len()),
            ));
        }
    }
    let list: SmallVec<[AnyChannel<FlatSamples>; 4]> = channels
        .iter()
        .map(|(name, data)| AnyChannel::new(*name, FlatSamples::F32(data.to_vec())))
        .collect();
    let layer = Layer::new(
        (width, height),
        LayerAttributes::default(),
        Encoding::SMALL_LOSSLESS,
        AnyChannels::sort(list),
    );
    let mut buf = Cursor::new(Vec::new());
    Image::from_layer(layer)
        .write()
        .to_buffered(&mut buf)
        .map_err(|e| exr_err(path, "writing", e))?;
    let bytes = buf.into_inner();
    atomic_write(path, |w| {
        use std::io::Write;
        w.write_all(&bytes)
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn roundtrip_named_channels_and_depth_pick() {
        let dir = std::env::temp_dir().join(format!("tc3r-exr-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("a.exr");
        let (w, h) = (5, 3);
        let r: Vec<f32> = (0..15).map(|i| i as f32 * 0.5).collect();
        let z: Vec<f32> = (0..15).map(|i| 100.0 + i as f32).collect();
        write_exr_f32(&p, w, h, &[("R", &r), ("Z", &z)]).unwrap();
        let ch = read_exr_channels(&p).unwrap();
        assert_eq!(ch.iter().map(|c| c.name.as_str()).collect::<Vec<_>>(), ["R", "Z"]);
        assert_eq!((ch[0].width, ch[0].height), (5, 3));
        assert_eq!(ch[0].data, r);
        let d = read_exr_depth(&p).unwrap();
        assert_eq!((d.name.as_str(), &d.data), ("Z", &z));
        // Without Z or Y the first channel is the depth.
        write_exr_f32(&p, w, h, &[("G", &z), ("R", &r)]).unwrap();
        assert_eq!(read_exr_depth(&p).unwrap().name, "G");
        // Mismatched sizes and garbage files are errors, not panics.
        assert!(write_exr_f32(&p, w, h, &[("R", &r[..4])]).is_err());
        std::fs::write(dir.join("bad.exr"), b"not an exr").unwrap();
        assert!(read_exr_depth(dir.join("bad.exr")).is_err());
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
