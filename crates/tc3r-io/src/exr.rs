//! OpenEXR: read one float channel (depth maps) and write float32 channel sets (track maps).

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

fn exr_err(path: &Path, what: &str, e: impl std::fmt::Display) -> IoError {
    IoError::Image(format!("{}: {what} EXR: {e}", path.display()))
}

/// Every channel of the first valid layer of an EXR file, converted to f32 (the channels
/// are in the file's order, which EXR sorts by name).
pub fn read_exr_channels(path: impl AsRef<Path>) -> Result<Vec<ExrChannel>, IoError> {
    let path = path.as_ref();
    let bytes = std::fs::read(path).map_err(|e| IoError::io(path, e))?;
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
    let mut chans = read_exr_channels(path)?;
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
