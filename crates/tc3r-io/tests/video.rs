//! Video decoding: a clip encoded here (openh264 + the mp4 writer) decodes to its frames,
//! agrees with ffmpeg, rotated and B-frame files come out upright and in display order, and
//! every bad file gives a typed error naming it.
//!
//! The ffmpeg comparisons run where `ffmpeg` is on PATH; under CI (`CI` set) it must be.

use std::path::{Path, PathBuf};
use std::process::Command;

use tc3r_io::video::{open_video, read_video, write_h264_mp4, Colour, Decoder, VideoError, VideoOptions};

fn data(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/data/video")
        .join(name)
}

/// A fresh folder under the system temp dir, removed on drop.
struct TempDir(PathBuf);
impl TempDir {
    fn new(tag: &str) -> TempDir {
        use std::sync::atomic::{AtomicUsize, Ordering};
        static N: AtomicUsize = AtomicUsize::new(0);
        let p = std::env::temp_dir().join(format!(
            "tc3r-video-{tag}-{}-{}",
            std::process::id(),
            N.fetch_add(1, Ordering::Relaxed)
        ));
        std::fs::create_dir_all(&p).unwrap();
        TempDir(p)
    }
}
impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// A smooth synthetic scene: drifting colour waves and a moving disc, (T, H, W, 3).
fn scene(t: usize, h: usize, w: usize) -> Vec<u8> {
    let mut v = Vec::with_capacity(t * h * w * 3);
    for i in 0..t {
        let (cx, cy) = (w as f64 * (0.3 + 0.04 * i as f64), h as f64 * 0.5);
        for y in 0..h {
            for x in 0..w {
                let (xf, yf, tf) = (x as f64, y as f64, i as f64);
                // A disc with a soft edge (4 pixels wide) over drifting waves.
                let d = ((xf - cx).powi(2) + (yf - cy).powi(2)).sqrt() - h as f64 * 0.25;
                let disc = (0.5 - d / 4.0).clamp(0.0, 1.0);
                let r = 128.0 + 90.0 * (xf * 0.07 + tf * 0.3).sin();
                let g = 40.0 + 170.0 * yf / h as f64;
                let b = disc * 220.0 + (1.0 - disc) * (60.0 + 50.0 * (yf * 0.05 - tf * 0.2).cos());
                v.extend([r as u8, g as u8, b as u8]);
            }
        }
    }
    v
}

fn psnr(a: &[u8], b: &[u8]) -> f64 {
    let mse = a
        .iter()
        .zip(b)
        .map(|(&x, &y)| (x as f64 - y as f64).powi(2))
        .sum::<f64>()
        / a.len() as f64;
    10.0 * (255.0f64 * 255.0 / mse.max(1e-12)).log10()
}

fn have_ffmpeg() -> bool {
    let ok = Command::new("ffmpeg")
        .arg("-version")
        .output()
        .is_ok_and(|o| o.status.success());
    if !ok {
        assert!(
            std::env::var_os("CI").is_none(),
            "CI must install ffmpeg for the comparisons"
        );
        eprintln!("ffmpeg is not on PATH: comparison skipped");
    }
    ok
}

/// ffmpeg's own decode (auto-rotated), as rgb24.
fn ffmpeg_rgb(path: &Path) -> Vec<u8> {
    let out = Command::new("ffmpeg")
        .args(["-v", "error", "-nostdin", "-i"])
        .arg(path)
        .args([
            "-map",
            "0:v:0",
            "-fps_mode",
            "passthrough",
            "-f",
            "rawvideo",
            "-pix_fmt",
            "rgb24",
            "-",
        ])
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    out.stdout
}

/// Our decode and ffmpeg's: same size, >= 99.9% of values within one code value.
fn assert_agrees_with_ffmpeg(path: &Path) {
    let (ours, shape) = read_video(path, &VideoOptions::default()).unwrap();
    let theirs = ffmpeg_rgb(path);
    assert_eq!(
        ours.len(),
        theirs.len(),
        "{}: {shape:?} vs ffmpeg's {} bytes",
        path.display(),
        theirs.len()
    );
    let close = ours.iter().zip(&theirs).filter(|(&a, &b)| a.abs_diff(b) <= 1).count();
    let frac = close as f64 / ours.len() as f64;
    eprintln!("{}: {:.4}% of values within 1 of ffmpeg", path.display(), 100.0 * frac);
    assert!(frac >= 0.999, "{}: only {:.3}% within 1", path.display(), 100.0 * frac);
}

/// Frames of a (T, H, W, 3) array.
fn frames(v: &[u8], shape: [usize; 4]) -> Vec<&[u8]> {
    v.chunks(shape[1] * shape[2] * 3).collect()
}

fn mean(f: &[u8]) -> f64 {
    f.iter().map(|&x| x as f64).sum::<f64>() / f.len() as f64
}

/// 88 x 56 is not a multiple of 16: the stream's cropping is exercised too.
const T: usize = 10;
const H: usize = 56;
const W: usize = 88;

fn encoded(dir: &TempDir) -> (PathBuf, Vec<u8>) {
    let src = scene(T, H, W);
    let p = dir.0.join("clip.mp4");
    write_h264_mp4(&p, &src, [T, H, W, 3], 10.0).unwrap();
    (p, src)
}

#[test]
fn encoded_clip_decodes_within_psnr_in_order() {
    let dir = TempDir::new("psnr");
    let (p, src) = encoded(&dir);
    let r = open_video(&p, &VideoOptions::default()).unwrap();
    let info = r.info().clone();
    assert_eq!(
        (info.decoder, info.codec.as_str(), info.frames, info.width, info.height),
        (Decoder::Native, "h264", T, W as u32, H as u32)
    );
    assert!((info.fps - 10.0).abs() < 1e-6, "{}", info.fps);
    let (rgb, shape) = read_video(&p, &VideoOptions::default()).unwrap();
    assert_eq!(shape, [T, H, W, 3]);
    let (ours, theirs) = (frames(&rgb, shape), frames(&src, shape));
    for (i, f) in ours.iter().enumerate() {
        let own = psnr(f, theirs[i]);
        // Stated bound: 32 dB (openh264's encoder at quantiser 8..20 with its truncating RGB
        // to YUV, 4:2:0 chroma, and the floors of the YUV to RGB conversion; measured
        // 33.0 to 34.0 dB).
        assert!(own >= 32.0, "frame {i}: PSNR {own:.2} dB");
        // Order: each frame matches its own source better than any other.
        for (j, g) in theirs.iter().enumerate() {
            if j != i {
                assert!(psnr(f, g) < own, "frame {i} looks like source frame {j}");
            }
        }
    }
}

#[test]
fn selection_picks_the_same_frames_as_slicing() {
    let dir = TempDir::new("sel");
    let (p, _) = encoded(&dir);
    let (all, shape) = read_video(&p, &VideoOptions::default()).unwrap();
    let all = frames(&all, shape);
    let check = |o: VideoOptions, want: &[usize]| {
        let (v, s) = read_video(&p, &o).unwrap();
        assert_eq!(s, [want.len(), H, W, 3], "{o:?}");
        for (f, &i) in frames(&v, s).iter().zip(want) {
            assert!(*f == all[i], "{o:?}: frame {i}");
        }
    };
    let d = VideoOptions::default;
    check(VideoOptions { start: 3, ..d() }, &[3, 4, 5, 6, 7, 8, 9]);
    check(VideoOptions { stride: 4, ..d() }, &[0, 4, 8]);
    check(
        VideoOptions {
            start: 1,
            stride: 2,
            max_frames: Some(3),
            ..d()
        },
        &[1, 3, 5],
    );
    // 10 fps resampled to 5: every other frame; to 20: each frame twice.
    check(VideoOptions { fps: Some(5.0), ..d() }, &[0, 2, 4, 6, 8]);
    check(
        VideoOptions {
            fps: Some(20.0),
            max_frames: Some(5),
            ..d()
        },
        &[0, 0, 1, 1, 2],
    );
    let r = open_video(
        &p,
        &VideoOptions {
            fps: Some(5.0),
            start: 1,
            ..d()
        },
    )
    .unwrap();
    assert_eq!(r.info().indices, vec![2, 4, 6, 8]);
    assert_eq!(r.info().times, vec![0.2, 0.4, 0.6, 0.8]);
}

#[test]
fn agrees_with_ffmpeg() {
    if !have_ffmpeg() {
        return;
    }
    let dir = TempDir::new("ff");
    let (p, _) = encoded(&dir);
    assert_agrees_with_ffmpeg(&p);
    assert_agrees_with_ffmpeg(&data("bframes.mp4"));
    assert_agrees_with_ffmpeg(&data("rotated90.mp4"));
    assert_agrees_with_ffmpeg(&data("bt709.mp4"));
}

#[test]
fn the_streams_colour_matrix_is_used() {
    let info = |n: &str| open_video(data(n), &VideoOptions::default()).unwrap().info().colour;
    assert_eq!(info("bt709.mp4"), Some(Colour::Bt709));
    assert_eq!(info("bframes.mp4"), Some(Colour::Bt601));
    // The values themselves: agrees_with_ffmpeg compares bt709.mp4 with ffmpeg, which reads
    // the same SPS field.
}

#[test]
fn rotated_file_comes_out_rotated() {
    // 48 x 32 source: red top-left, green top-right, blue bottom-left, white bottom-right,
    // with a 90-degree clockwise display matrix.
    let p = data("rotated90.mp4");
    let r = open_video(&p, &VideoOptions::default()).unwrap();
    assert_eq!((r.info().rotation, r.info().width, r.info().height), (90, 32, 48));
    let (v, shape) = read_video(&p, &VideoOptions::default()).unwrap();
    assert_eq!(shape, [4, 48, 32, 3]);
    let px = |r: usize, c: usize| {
        let o = (r * 32 + c) * 3;
        [v[o], v[o + 1], v[o + 2]]
    };
    let near = |a: [u8; 3], b: [u8; 3]| a.iter().zip(b).all(|(&x, y)| x.abs_diff(y) < 24);
    assert!(
        near(px(2, 2), [30, 30, 220]),
        "top-left {:?} (blue, was bottom-left)",
        px(2, 2)
    );
    assert!(near(px(2, 29), [220, 30, 30]), "top-right {:?} (red)", px(2, 29));
    assert!(near(px(45, 2), [235, 235, 235]), "bottom-left {:?} (white)", px(45, 2));
    assert!(near(px(45, 29), [30, 200, 30]), "bottom-right {:?} (green)", px(45, 29));
}

#[test]
fn b_frames_come_out_in_display_order() {
    let p = data("bframes.mp4");
    // The fixture really reorders: some sample is presented later than it is decoded.
    let f = std::fs::File::open(&p).unwrap();
    let len = f.metadata().unwrap().len();
    let mut m = mp4::Mp4Reader::read_header(std::io::BufReader::new(f), len).unwrap();
    let id = *m.tracks().keys().next().unwrap();
    let offsets: Vec<i32> = (1..=m.sample_count(id).unwrap())
        .map(|s| m.read_sample(id, s).unwrap().unwrap().rendering_offset)
        .collect();
    let first = offsets[0];
    assert!(
        offsets.iter().any(|&o| o != first),
        "no B-frames in the fixture: {offsets:?}"
    );
    // Frame i's brightness grows with i.
    let (v, shape) = read_video(&p, &VideoOptions::default()).unwrap();
    assert_eq!(shape, [16, 48, 64, 3]);
    let means: Vec<f64> = frames(&v, shape).iter().map(|f| mean(f)).collect();
    assert!(
        means.windows(2).all(|w| w[1] > w[0] + 5.0),
        "not in display order: {means:?}"
    );
}

#[test]
fn other_codecs_go_through_ffmpeg() {
    if !have_ffmpeg() {
        return;
    }
    for (name, codec) in [("hevc.mp4", "hevc"), ("vp9.webm", "vp9")] {
        let p = data(name);
        let r = open_video(&p, &VideoOptions::default()).unwrap();
        assert_eq!(
            (r.info().decoder, r.info().codec.as_str(), r.info().frames),
            (Decoder::Ffmpeg, codec, 4)
        );
        let (v, shape) = read_video(
            &p,
            &VideoOptions {
                start: 1,
                ..Default::default()
            },
        )
        .unwrap();
        assert_eq!(shape, [3, 48, 64, 3]);
        let means: Vec<f64> = frames(&v, shape).iter().map(|f| mean(f)).collect();
        assert!(means.windows(2).all(|w| w[1] > w[0] + 5.0), "{name}: {means:?}");
        assert_eq!(ffmpeg_rgb(&p)[48 * 64 * 3..], v[..], "{name}");
    }
}

fn err_of(p: &Path, o: &VideoOptions) -> VideoError {
    match read_video(p, o) {
        Ok((_, s)) => panic!("{} decoded to {s:?}", p.display()),
        Err(e) => {
            let name = p.file_name().unwrap().to_string_lossy().into_owned();
            assert!(e.to_string().contains(&name), "error does not name the file: {e}");
            e
        }
    }
}

#[test]
fn truncated_and_corrupt_files_give_typed_errors() {
    let dir = TempDir::new("bad");
    let (p, _) = encoded(&dir);
    let bytes = std::fs::read(&p).unwrap();
    let o = VideoOptions::default();

    let cut = dir.0.join("truncated.mp4");
    std::fs::write(&cut, &bytes[..bytes.len() * 6 / 10]).unwrap();
    let e = err_of(&cut, &o);
    assert!(matches!(e, VideoError::Truncated { .. }), "{e}");

    // The first sample's first NAL length made far too long.
    let m = mp4::Mp4Reader::read_header(std::io::Cursor::new(&bytes), bytes.len() as u64).unwrap();
    let first = m.moov.traks[0].mdia.minf.stbl.stco.as_ref().unwrap().entries[0] as usize;
    let mut bad = bytes.clone();
    bad[first..first + 4].copy_from_slice(&0x7fff_0000u32.to_be_bytes());
    let corrupt = dir.0.join("corrupt.mp4");
    std::fs::write(&corrupt, &bad).unwrap();
    let e = err_of(&corrupt, &o);
    assert!(matches!(e, VideoError::Decode { sample: 0, .. }), "{e}");

    // A sample size pointing past the end of the file.
    let stsz = bytes.windows(4).position(|w| w == b"stsz").unwrap() + 4;
    let mut bad = bytes.clone();
    bad[stsz + 12..stsz + 16].copy_from_slice(&u32::MAX.to_be_bytes());
    let corrupt = dir.0.join("bad_table.mp4");
    std::fs::write(&corrupt, &bad).unwrap();
    let e = err_of(&corrupt, &o);
    assert!(
        matches!(e, VideoError::Truncated { .. } | VideoError::Container { .. }),
        "{e}"
    );

    let e = err_of(&data("audio_only.m4a"), &o);
    assert!(matches!(e, VideoError::NoVideoTrack { .. }), "{e}");
    assert!(e.to_string().contains("soun"), "{e}");

    let missing = dir.0.join("missing.mp4");
    let e = err_of(&missing, &o);
    assert!(
        matches!(&e, VideoError::Io { source, .. } if source.kind() == std::io::ErrorKind::NotFound),
        "{e}"
    );
}

#[test]
fn other_codecs_without_ffmpeg_name_the_codec_and_the_fix() {
    let no = VideoOptions {
        ffmpeg: Some(PathBuf::from("/nonexistent/ffmpeg")),
        ..Default::default()
    };
    for (name, codec) in [("hevc.mp4", "hevc"), ("vp9.webm", "Matroska/WebM")] {
        let e = err_of(&data(name), &no);
        assert!(matches!(e, VideoError::FfmpegMissing { .. }), "{e}");
        let m = e.to_string();
        assert!(m.contains(codec) && m.contains("install"), "{m}");
    }
    // H.264 in MP4 needs no ffmpeg.
    assert_eq!(read_video(data("bframes.mp4"), &no).unwrap().1[0], 16);
}

#[test]
fn selection_errors_name_the_file() {
    let p = data("bframes.mp4");
    for o in [
        VideoOptions {
            stride: 0,
            ..Default::default()
        },
        VideoOptions {
            start: 16,
            ..Default::default()
        },
        VideoOptions {
            max_frames: Some(0),
            ..Default::default()
        },
        VideoOptions {
            fps: Some(-1.0),
            ..Default::default()
        },
    ] {
        let e = err_of(&p, &o);
        assert!(matches!(e, VideoError::Selection { .. }), "{e}");
    }
}

/// A child box of size 0 inside `moov`: the `mp4` crate, left alone, seeks back to the box and
/// reads it again forever. It is a corrupt container, named, and the call returns.
#[test]
fn a_box_of_size_zero_is_a_corrupt_file_not_a_hang() {
    let mut f = Vec::new();
    for (size, name) in [(20u32, b"ftyp"), (16, b"moov")] {
        f.extend_from_slice(&size.to_be_bytes());
        f.extend_from_slice(name);
        if name == b"ftyp" {
            f.extend_from_slice(b"isom\0\0\0\0isom");
        }
    }
    f.extend_from_slice(&0u32.to_be_bytes());
    f.extend_from_slice(b"free");
    let e = tc3r_io::video::read_mp4_bytes(f, &VideoOptions::default(), Path::new("zero-box.mp4"))
        .expect_err("a corrupt file");
    assert!(matches!(e, VideoError::Container { .. }), "{e:?}");
    assert!(e.to_string().contains("zero-box.mp4"), "{e}");
}
