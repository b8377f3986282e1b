//! RGB frames to an H.264 MP4 (openh264's encoder, the `mp4` crate's writer): for making
//! test clips and sharing decoded selections; high quality, every frame kept.

use std::path::Path;

use openh264::encoder::{EncoderConfig, FrameRate, FrameType, QpRange, RateControlMode};
use openh264::formats::{RgbSliceU8, YUVBuffer};
use openh264::OpenH264API;

use super::{VideoError, MAX_PIXELS};

/// Split Annex B bytes (start-code separated) into NAL units.
fn nal_units(b: &[u8]) -> Vec<&[u8]> {
    let mut starts = Vec::new();
    let mut i = 0;
    while i + 3 <= b.len() {
        if b[i] == 0 && b[i + 1] == 0 && b[i + 2] == 1 {
            starts.push(i + 3);
            i += 3;
        } else {
            i += 1;
        }
    }
    let mut out = Vec::new();
    for (j, &s) in starts.iter().enumerate() {
        let mut e = starts.get(j + 1).map_or(b.len(), |&n| n - 3);
        // A four-byte start code leaves a zero byte before the next three-byte one.
        while e > s && b[e - 1] == 0 && j + 1 < starts.len() {
            e -= 1;
        }
        out.push(&b[s..e]);
    }
    out
}

/// Encode `rgb` ((T, H, W, 3) uint8, row-major; `shape` = [T, H, W, 3], H and W even) as an
/// H.264 MP4 at `fps` frames per second, written atomically. Quantiser 8 to 20 (near
/// lossless for smooth content), an IDR frame every 30.
pub fn write_h264_mp4(path: impl AsRef<Path>, rgb: &[u8], shape: [usize; 4], fps: f64) -> Result<(), VideoError> {
    let path = path.as_ref();
    let [t, h, w, c] = shape;
    let bad = |detail: String| VideoError::FrameSize {
        path: path.to_path_buf(),
        width: w as u64,
        height: h as u64,
        detail,
    };
    if c != 3
        || t == 0
        || w == 0
        || h == 0
        || w % 2 == 1
        || h % 2 == 1
        || w > u16::MAX as usize
        || h > u16::MAX as usize
    {
        return Err(bad(format!(
            "{t} frames of {c} channels: need RGB, at least one frame, even sizes"
        )));
    }
    if (w as u64 * h as u64) > MAX_PIXELS || rgb.len() != t * h * w * 3 {
        return Err(bad(format!("{} bytes for {t} frames", rgb.len())));
    }
    if !(fps.is_finite() && fps > 0.0 && fps <= super::MAX_FPS) {
        return Err(VideoError::Selection {
            path: path.to_path_buf(),
            detail: format!("fps must be in (0, {}], got {fps}", super::MAX_FPS),
        });
    }
    let enc_err = |e: openh264::Error| VideoError::Decode {
        path: path.to_path_buf(),
        sample: 0,
        detail: format!("encoding: {e}"),
    };
    let cfg = EncoderConfig::new()
        .skip_frames(false)
        .rate_control_mode(RateControlMode::Off)
        .qp(QpRange::new(8, 20))
        .max_frame_rate(FrameRate::from_hz(fps as f32))
        .intra_frame_period(openh264::encoder::IntraFramePeriod::from_num_frames(30));
    let mut enc = openh264::encoder::Encoder::with_api_config(OpenH264API::from_source(), cfg).map_err(enc_err)?;
    // Timescale: 1000 ticks a frame keeps any rate exact enough.
    let timescale = ((fps * 1000.0).round() as u32).max(1);
    let mut samples: Vec<(Vec<u8>, bool)> = Vec::with_capacity(t);
    let (mut sps, mut pps) = (None, None);
    let frame = h * w * 3;
    for i in 0..t {
        let yuv = YUVBuffer::from_rgb8_source(RgbSliceU8::new(&rgb[i * frame..(i + 1) * frame], (w, h)));
        let bs = enc.encode(&yuv).map_err(enc_err)?;
        if bs.frame_type() == FrameType::Skip {
            return Err(enc_err(openh264::Error::msg("the encoder skipped a frame")));
        }
        let annexb = bs.to_vec();
        let mut sample = Vec::new();
        for nal in nal_units(&annexb) {
            match nal.first().map(|b| b & 0x1f) {
                Some(7) => sps = Some(nal.to_vec()),
                Some(8) => pps = Some(nal.to_vec()),
                Some(_) => {
                    sample.extend_from_slice(&(nal.len() as u32).to_be_bytes());
                    sample.extend_from_slice(nal);
                }
                None => {}
            }
        }
        samples.push((sample, bs.frame_type() == FrameType::IDR));
    }
    let (Some(sps), Some(pps)) = (sps, pps) else {
        return Err(enc_err(openh264::Error::msg("no SPS/PPS in the encoded stream")));
    };
    let mux_err = |e: mp4::Error| VideoError::Container {
        path: path.to_path_buf(),
        detail: format!("writing: {e}"),
    };
    let mut cur = std::io::Cursor::new(Vec::new());
    {
        let mut m = mp4::Mp4Writer::write_start(
            &mut cur,
            &mp4::Mp4Config {
                major_brand: (*b"isom").into(),
                minor_version: 512,
                compatible_brands: vec![
                    (*b"isom").into(),
                    (*b"iso2").into(),
                    (*b"avc1").into(),
                    (*b"mp41").into(),
                ],
                timescale,
            },
        )
        .map_err(mux_err)?;
        m.add_track(&mp4::TrackConfig {
            track_type: mp4::TrackType::Video,
            timescale,
            language: "und".into(),
            media_conf: mp4::MediaConfig::AvcConfig(mp4::AvcConfig {
                width: w as u16,
                height: h as u16,
                seq_param_set: sps,
                pic_param_set: pps,
            }),
        })
        .map_err(mux_err)?;
        for (i, (bytes, sync)) in samples.into_iter().enumerate() {
            m.write_sample(
                1,
                &mp4::Mp4Sample {
                    start_time: i as u64 * 1000,
                    duration: 1000,
                    rendering_offset: 0,
                    is_sync: sync,
                    bytes: bytes.into(),
                },
            )
            .map_err(mux_err)?;
        }
        m.write_end().map_err(mux_err)?;
    }
    let bytes = cur.into_inner();
    crate::atomic_write(path, |f| {
        use std::io::Write;
        f.write_all(&bytes)
    })
    .map_err(|e| match e {
        crate::IoError::Io { source, .. } => VideoError::io(path, source),
        e => VideoError::Container {
            path: path.to_path_buf(),
            detail: e.to_string(),
        },
    })
}
