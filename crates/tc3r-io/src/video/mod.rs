//! Video files to RGB frames: H.264 in MP4/MOV decoded natively, anything else through `ffmpeg`.
//!
//! - **Native** (no system library): the container is parsed by the `mp4` crate (boxes only:
//!   the sample table is rebuilt here with checked arithmetic, and sample bytes are read one
//!   at a time, each bounded by the file's size), the stream decoded by `openh264` built from
//!   its bundled C source (a cargo build with a C++ compiler, nothing installed). That covers
//!   what phones, screen recorders and most exports write: H.264 (baseline, main, high;
//!   B-frames included) in an MP4 or QuickTime file that is not fragmented.
//! - **ffmpeg**: any other codec or container (HEVC, VP9, AV1, Matroska, WebM, fragmented
//!   MP4, ...) is decoded by an `ffmpeg` process ([`VideoOptions::ffmpeg`], else `ffmpeg` on
//!   `PATH`, with `ffprobe` beside it for the timestamps), streamed as PPM frames through a
//!   pipe (raw RGB24 with a few bytes of header that carry each frame's size, so ffmpeg's
//!   own rotation and size changes need no guessing). Without ffmpeg such a file gives
//!   [`VideoError::FfmpegMissing`], naming the file, the codec and the fix.
//!
//! Frames come in **display order** (presentation timestamps: B-frames are reordered) with
//! the container's **rotation** applied (the track header matrix's 90/180/270 degrees; other
//! matrices are ignored), as 8-bit RGB ([`crate::image::RgbImage`]). Colour: limited range,
//! BT.709 where the stream's SPS signals it (HD phone and camera video) and BT.601 otherwise,
//! each 2x2 block sharing its chroma sample, in the integer arithmetic of ffmpeg's default
//! `rgb24` conversion on x86, so the frames equal `ffmpeg -pix_fmt rgb24`'s there. Not read:
//! a full-range flag (`yuvj420p`: such frames come out with limited-range levels, a few code
//! values from ffmpeg's) and matrices other than BT.601/BT.709 (taken as BT.601).
//!
//! **Which frames** ([`VideoOptions`], see [`select_frames`]): optionally resample to a
//! target `fps` first (target times `t0 + k / fps` up to the last frame's time, each taking
//! the frame whose presentation time is nearest, the earlier one on a tie, so a target above
//! the video's rate repeats frames), then skip `start` frames of that sequence, take every
//! `stride`-th one, at most `max_frames`. Decoding streams: only the frames kept are held in
//! memory, and decoding stops after the last one.
//!
//! Why the decoder lives here, always built: `tc3r-io` is the crate of every input reader
//! (images, depth, NPZ), the openh264 C build adds about a minute to a clean build and
//! nothing to a warm one, and one always-present reader keeps the CLI, the library and the
//! wheel from disagreeing about which inputs exist.

mod encode;
mod ffmpeg;
mod native;

use std::path::{Path, PathBuf};

pub use encode::write_h264_mp4;
pub use native::read_mp4_bytes;

use crate::image::RgbImage;

/// The largest frame accepted, in pixels (a 16384 x 16384 frame; 768 MiB as RGB).
pub const MAX_PIXELS: u64 = 1 << 28;
/// The highest target `fps` accepted.
pub const MAX_FPS: f64 = 1000.0;

/// Errors of video reading; each names the file.
#[derive(Debug, thiserror::Error)]
pub enum VideoError {
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// The container cannot be parsed: truncated, corrupt, or not a video file.
    #[error("{}: not a readable video file: {detail}", path.display())]
    Container { path: PathBuf, detail: String },
    /// The file ends before a sample the container points at.
    #[error("{}: truncated: {detail}", path.display())]
    Truncated { path: PathBuf, detail: String },
    /// The container has no video track.
    #[error("{}: no video track (tracks: {tracks})", path.display())]
    NoVideoTrack { path: PathBuf, tracks: String },
    /// The H.264 stream cannot be decoded.
    #[error("{}: corrupt H.264 stream at sample {sample} (decode order): {detail}", path.display())]
    Decode {
        path: PathBuf,
        sample: usize,
        detail: String,
    },
    /// A codec or container that needs ffmpeg, which is not installed.
    #[error(
        "{}: {codec} needs ffmpeg, which was not found ({program}: {reason}); install it (Debian/Ubuntu: apt-get install ffmpeg; macOS: brew install ffmpeg), or convert the file to H.264 MP4 elsewhere (ffmpeg -i INPUT -c:v libx264 -pix_fmt yuv420p OUTPUT.mp4)",
        path.display()
    )]
    FfmpegMissing {
        path: PathBuf,
        codec: String,
        program: String,
        reason: String,
    },
    /// ffmpeg ran but failed or its output was not what was asked for.
    #[error("{}: ffmpeg ({codec}): {detail}", path.display())]
    Ffmpeg {
        path: PathBuf,
        codec: String,
        detail: String,
    },
    /// A frame size beyond [`MAX_PIXELS`], or odd where it must be even.
    #[error("{}: frame size {width}x{height}: {detail}", path.display())]
    FrameSize {
        path: PathBuf,
        width: u64,
        height: u64,
        detail: String,
    },
    /// Frame selection options that select nothing or make no sense.
    #[error("{}: {detail}", path.display())]
    Selection { path: PathBuf, detail: String },
}

impl VideoError {
    fn io(path: &Path, source: std::io::Error) -> Self {
        VideoError::Io {
            path: path.to_path_buf(),
            source,
        }
    }
}

/// Which frames to read, and where ffmpeg is (see the [module docs](self)).
#[derive(Clone, Debug, PartialEq)]
pub struct VideoOptions {
    /// Frames of the (resampled) sequence to skip first.
    pub start: usize,
    /// At most this many frames (after `stride`); `None`: all.
    pub max_frames: Option<usize>,
    /// Take every `stride`-th frame (1: all).
    pub stride: usize,
    /// Resample to this many frames per second first (nearest presentation time).
    pub fps: Option<f64>,
    /// The ffmpeg program for codecs other than H.264 in MP4 (`ffprobe` is looked for in the
    /// same folder); `None`: `ffmpeg` and `ffprobe` on `PATH`.
    pub ffmpeg: Option<PathBuf>,
}

impl Default for VideoOptions {
    fn default() -> Self {
        VideoOptions {
            start: 0,
            max_frames: None,
            stride: 1,
            fps: None,
            ffmpeg: None,
        }
    }
}

/// Which decoder reads a file.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Decoder {
    /// openh264, in process.
    Native,
    /// An ffmpeg process.
    Ffmpeg,
}

/// The YUV to RGB matrix used (limited range either way).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Colour {
    /// BT.601: what the stream signals, or what unsignalled video is taken as.
    Bt601,
    /// BT.709: the stream's SPS says so (HD phone and camera video).
    Bt709,
}

/// What a video holds and what a [`VideoReader`] will give.
#[derive(Clone, Debug, PartialEq)]
pub struct VideoInfo {
    /// The codec (`h264`, `hevc`, `vp9`, ...).
    pub codec: String,
    pub decoder: Decoder,
    /// Frame width and height as given out (after rotation).
    pub width: u32,
    pub height: u32,
    /// Clockwise degrees applied (0, 90, 180, 270); by ffmpeg on its path.
    pub rotation: u32,
    /// The colour matrix of the native decoder's conversion (`None`: ffmpeg converts).
    pub colour: Option<Colour>,
    /// Frames in the file.
    pub frames: usize,
    /// Mean frame rate from the presentation timestamps (0 for a single frame).
    pub fps: f64,
    /// Presentation times (seconds) of the frames the reader gives, in order.
    pub times: Vec<f64>,
    /// Display-order indices (into the file's frames) of the frames the reader gives.
    pub indices: Vec<usize>,
}

/// Which display-order frames `opts` selects from frames at presentation times `pts`
/// (seconds, sorted): see the [module docs](self). Errors name `path`.
pub fn select_frames(pts: &[f64], opts: &VideoOptions, path: &Path) -> Result<Vec<usize>, VideoError> {
    let err = |detail: String| VideoError::Selection {
        path: path.to_path_buf(),
        detail,
    };
    if opts.stride == 0 {
        return Err(err("stride must be at least 1".into()));
    }
    if opts.max_frames == Some(0) {
        return Err(err("max_frames must be at least 1 (or none for all)".into()));
    }
    let n = pts.len();
    if n == 0 {
        return Err(err("the video has no frames".into()));
    }
    // The sequence before start/stride: every frame, or one per target time.
    let (len, nearest): (usize, Box<dyn Fn(usize) -> usize + '_>) = match opts.fps {
        None => (n, Box::new(|k| k)),
        Some(f) => {
            if !(f.is_finite() && f > 0.0 && f <= MAX_FPS) {
                return Err(err(format!("fps must be a number in (0, {MAX_FPS}], got {f}")));
            }
            let (t0, last) = (pts[0], pts[n - 1]);
            let k = ((last - t0).max(0.0) * f + 1e-6).floor();
            // Bounded by the frames there are: a target rate far above the video's is refused.
            let cap = 64.0 * n as f64 + 1024.0;
            if !(k.is_finite() && k < cap) {
                return Err(err(format!(
                    "fps {f} asks for more than 64 copies of each of the video's {n} frames"
                )));
            }
            let near = move |k: usize| {
                let t = t0 + k as f64 / f;
                let i = pts.partition_point(|&p| p < t);
                if i == 0 {
                    0
                } else if i == n || (t - pts[i - 1]) <= (pts[i] - t) + 1e-9 {
                    // A tie (within rounding) takes the earlier frame.
                    i - 1
                } else {
                    i
                }
            };
            (k as usize + 1, Box::new(near))
        }
    };
    if opts.start >= len {
        return Err(err(format!(
            "start {} is past the end: the video gives {len} frames{}",
            opts.start,
            opts.fps.map_or(String::new(), |f| format!(" at {f} fps"))
        )));
    }
    let take = opts.max_frames.unwrap_or(usize::MAX);
    Ok((opts.start..len).step_by(opts.stride).take(take).map(nearest).collect())
}

/// File extensions taken for videos by the CLI and the bindings (case-insensitive).
pub const VIDEO_EXTENSIONS: [&str; 10] = ["mp4", "m4v", "mov", "mkv", "webm", "avi", "3gp", "mts", "ts", "mpg"];

/// Whether `path` names a video by its extension ([`VIDEO_EXTENSIONS`]).
pub fn is_video_path(path: &Path) -> bool {
    path.extension()
        .is_some_and(|e| VIDEO_EXTENSIONS.contains(&e.to_string_lossy().to_ascii_lowercase().as_str()))
}

/// Bytes 4..8 of an ISO base media file (MP4, MOV, M4V, 3GP).
fn is_iso_bmff(head: &[u8]) -> bool {
    head.len() >= 8
        && matches!(
            &head[4..8],
            b"ftyp" | b"moov" | b"mdat" | b"free" | b"wide" | b"skip" | b"pnot"
        )
}

/// What the first bytes say the container is, for messages.
fn container_name(head: &[u8]) -> &'static str {
    if is_iso_bmff(head) {
        "MP4/MOV"
    } else if head.starts_with(&[0x1a, 0x45, 0xdf, 0xa3]) {
        "Matroska/WebM"
    } else if head.starts_with(b"RIFF") {
        "AVI"
    } else if head.starts_with(&[0x47]) {
        "MPEG-TS"
    } else {
        "unrecognised"
    }
}

enum Source {
    Native(Box<native::Mp4Decoder>),
    Ffmpeg(ffmpeg::FfmpegDecoder),
}

/// Frames of a video, decoded as they are asked for (an iterator of [`VideoFrame`]s).
pub struct VideoReader {
    info: VideoInfo,
    source: Source,
    /// Next position in `info.indices`.
    next: usize,
    /// The last decoded frame, kept while the selection repeats it.
    held: Option<(usize, RgbImage)>,
}

/// One frame: its image, display-order index in the file and presentation time (seconds).
#[derive(Clone, Debug, PartialEq)]
pub struct VideoFrame {
    pub image: RgbImage,
    pub index: usize,
    pub time: f64,
}

/// Open a video file for reading the frames `opts` selects (nothing is decoded yet).
pub fn open_video(path: impl AsRef<Path>, opts: &VideoOptions) -> Result<VideoReader, VideoError> {
    let path = path.as_ref();
    let file = std::fs::File::open(path).map_err(|e| VideoError::io(path, e))?;
    let len = file.metadata().map_err(|e| VideoError::io(path, e))?.len();
    let mut head = [0u8; 12];
    let got = {
        use std::io::Read;
        let mut f = &file;
        let mut got = 0;
        while got < head.len() {
            match f.read(&mut head[got..]) {
                Ok(0) => break,
                Ok(k) => got += k,
                Err(e) => return Err(VideoError::io(path, e)),
            }
        }
        got
    };
    let head = &head[..got];
    let ffmpeg_codec = if is_iso_bmff(head) {
        match native::probe(std::io::BufReader::new(file), len, path)? {
            native::Probe::H264(dec) => {
                let (pts, width, height, rotation) = (dec.times(), dec.width(), dec.height(), dec.rotation());
                let colour = Some(dec.colour());
                let indices = select_frames(&pts, opts, path)?;
                let info = VideoInfo {
                    codec: "h264".into(),
                    decoder: Decoder::Native,
                    width,
                    height,
                    rotation,
                    colour,
                    frames: pts.len(),
                    fps: mean_fps(&pts),
                    times: indices.iter().map(|&i| pts[i]).collect(),
                    indices,
                };
                return Ok(VideoReader {
                    info,
                    source: Source::Native(dec),
                    next: 0,
                    held: None,
                });
            }
            native::Probe::Other(codec) => codec,
        }
    } else {
        format!("unknown codec ({} container)", container_name(head))
    };
    let (dec, probe) = ffmpeg::FfmpegDecoder::start(path, opts.ffmpeg.as_deref(), &ffmpeg_codec)?;
    let indices = select_frames(&probe.times, opts, path)?;
    let info = VideoInfo {
        codec: probe.codec,
        decoder: Decoder::Ffmpeg,
        width: probe.width,
        height: probe.height,
        rotation: probe.rotation,
        colour: None,
        frames: probe.times.len(),
        fps: mean_fps(&probe.times),
        times: indices.iter().map(|&i| probe.times[i]).collect(),
        indices,
    };
    Ok(VideoReader {
        info,
        source: Source::Ffmpeg(dec),
        next: 0,
        held: None,
    })
}

fn mean_fps(pts: &[f64]) -> f64 {
    match (pts.first(), pts.last()) {
        (Some(a), Some(b)) if pts.len() > 1 && b > a => (pts.len() - 1) as f64 / (b - a),
        _ => 0.0,
    }
}

impl VideoReader {
    /// The video's codec, size, frame count and the frames this reader gives.
    pub fn info(&self) -> &VideoInfo {
        &self.info
    }

    /// Decode the next selected frame; `None` after the last.
    pub fn next_frame(&mut self) -> Result<Option<VideoFrame>, VideoError> {
        let Some(&want) = self.info.indices.get(self.next) else {
            self.finish();
            return Ok(None);
        };
        let time = self.info.times[self.next];
        self.next += 1;
        if let Some((i, img)) = &self.held {
            if *i == want {
                return Ok(Some(VideoFrame {
                    image: img.clone(),
                    index: want,
                    time,
                }));
            }
        }
        let img = match &mut self.source {
            Source::Native(d) => d.frame(want)?,
            Source::Ffmpeg(d) => d.frame(want)?,
        };
        // Keep a copy only when the next selection repeats this frame.
        self.held = (self.info.indices.get(self.next) == Some(&want)).then(|| (want, img.clone()));
        if self.next == self.info.indices.len() {
            self.finish();
        }
        Ok(Some(VideoFrame {
            image: img,
            index: want,
            time,
        }))
    }

    /// Stop decoding (ends an ffmpeg process early).
    fn finish(&mut self) {
        if let Source::Ffmpeg(d) = &mut self.source {
            d.stop();
        }
    }
}

impl Iterator for VideoReader {
    type Item = Result<VideoFrame, VideoError>;
    fn next(&mut self) -> Option<Self::Item> {
        self.next_frame().transpose()
    }
}

/// Read the frames `opts` selects as one (T, H, W, 3) uint8 array, row-major, with its
/// shape (the layout of the clip's `rgb`).
pub fn read_video(path: impl AsRef<Path>, opts: &VideoOptions) -> Result<(Vec<u8>, [usize; 4]), VideoError> {
    read_video_with(path, opts, |_, _| {})
}

/// [`read_video`], calling `progress(done, total)` after each frame.
pub fn read_video_with(
    path: impl AsRef<Path>,
    opts: &VideoOptions,
    mut progress: impl FnMut(usize, usize),
) -> Result<(Vec<u8>, [usize; 4]), VideoError> {
    let path = path.as_ref();
    let mut r = open_video(path, opts)?;
    let (t, h, w) = (r.info.indices.len(), r.info.height as usize, r.info.width as usize);
    let mut rgb = Vec::new();
    rgb.try_reserve_exact(t.saturating_mul(h).saturating_mul(w).saturating_mul(3))
        .map_err(|e| VideoError::Selection {
            path: path.to_path_buf(),
            detail: format!("{t} frames of {w}x{h} do not fit in memory: {e}"),
        })?;
    let mut done = 0;
    while let Some(f) = r.next_frame()? {
        if (f.image.width as usize, f.image.height as usize) != (w, h) {
            return Err(VideoError::FrameSize {
                path: path.to_path_buf(),
                width: f.image.width as u64,
                height: f.image.height as u64,
                detail: format!("frame {} differs from the video's {w}x{h}", f.index),
            });
        }
        rgb.extend_from_slice(&f.image.data);
        done += 1;
        progress(done, t);
    }
    Ok((rgb, [t, h, w, 3]))
}

/// Convert a decoded I420 picture (planes with their strides) to RGB, rotating by
/// `rotation` clockwise degrees. BT.601 limited range, chroma shared by each 2x2 block, in
/// the integer arithmetic of ffmpeg's default `yuv420p` to `rgb24` conversion (libswscale on
/// x86: 16-bit fixed point, each product floored on its own), which it reproduces exactly.
pub(crate) fn i420_to_rgb(
    (y, u, v): (&[u8], &[u8], &[u8]),
    (sy, su, sv): (usize, usize, usize),
    w: usize,
    h: usize,
    rotation: u32,
    colour: Colour,
) -> RgbImage {
    let (ow, oh) = if rotation % 180 == 90 { (h, w) } else { (w, h) };
    let mut out = vec![0u8; ow * oh * 3];
    // The coefficients (BT.601: 1.164, 1.596, -0.391, -0.813, 2.018) as 13-bit fixed point,
    // applied to values scaled by 8 and floored (`pmulhw`).
    let [v2r, u2g, v2g, u2b] = match colour {
        Colour::Bt601 => [13075, -3209, -6660, 16525],
        Colour::Bt709 => [14686, -1747, -4366, 17305],
    };
    let mul = |x: i32, k: i32| (x * 8 * k) >> 16;
    let clamp = |x: i32| x.clamp(0, 255) as u8;
    for r in 0..h {
        let (yr, ur, vr) = (&y[r * sy..], &u[(r / 2) * su..], &v[(r / 2) * sv..]);
        for c in 0..w {
            let yy = mul(yr[c] as i32 - 16, 9539);
            let (cb, cr) = (ur[c / 2] as i32 - 128, vr[c / 2] as i32 - 128);
            let px = [
                clamp(yy + mul(cr, v2r)),
                clamp(yy + mul(cb, u2g) + mul(cr, v2g)),
                clamp(yy + mul(cb, u2b)),
            ];
            let (orow, ocol) = match rotation {
                90 => (c, h - 1 - r),
                180 => (h - 1 - r, w - 1 - c),
                270 => (w - 1 - c, r),
                _ => (r, c),
            };
            let o = (orow * ow + ocol) * 3;
            out[o..o + 3].copy_from_slice(&px);
        }
    }
    RgbImage {
        width: ow as u32,
        height: oh as u32,
        data: out,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sel(pts: &[f64], o: VideoOptions) -> Vec<usize> {
        select_frames(pts, &o, Path::new("v.mp4")).unwrap()
    }

    #[test]
    fn selection() {
        let pts: Vec<f64> = (0..30).map(|i| i as f64 / 30.0).collect();
        let d = VideoOptions::default;
        assert_eq!(sel(&pts, d()), (0..30).collect::<Vec<_>>());
        let o = VideoOptions {
            start: 2,
            stride: 3,
            max_frames: Some(4),
            ..d()
        };
        assert_eq!(sel(&pts, o), vec![2, 5, 8, 11]);
        let o = VideoOptions { fps: Some(10.0), ..d() };
        assert_eq!(sel(&pts, o), (0..10).map(|i| 3 * i).collect::<Vec<_>>());
        // Above the video's rate, frames repeat (nearest time, earlier on a tie).
        let o = VideoOptions {
            fps: Some(60.0),
            max_frames: Some(5),
            ..d()
        };
        assert_eq!(sel(&pts, o), vec![0, 0, 1, 1, 2]);
        let bad = |o: VideoOptions| select_frames(&pts, &o, Path::new("v.mp4")).unwrap_err().to_string();
        assert!(bad(VideoOptions { stride: 0, ..d() }).contains("stride"));
        assert!(bad(VideoOptions { start: 30, ..d() }).contains("past the end"));
        assert!(bad(VideoOptions { fps: Some(0.0), ..d() }).contains("fps"));
        // Two frames ten seconds apart at 1000 fps: far more targets than frames, refused.
        let o = VideoOptions {
            fps: Some(1000.0),
            ..d()
        };
        let e = select_frames(&[0.0, 10.0], &o, Path::new("v.mp4")).unwrap_err();
        assert!(e.to_string().contains("copies"), "{e}");
    }

    #[test]
    fn rotation_moves_corners() {
        // A 4x2 luma ramp with neutral chroma: rotated, the first pixel moves as a clockwise turn does.
        let y = [16u8, 50, 90, 130, 170, 200, 220, 235];
        let (u, v) = ([128u8; 2], [128u8; 2]);
        let img = |r| i420_to_rgb((&y, &u, &v), (4, 2, 2), 4, 2, r, Colour::Bt601);
        let px = |im: &RgbImage, row: usize, col: usize| im.data[(row * im.width as usize + col) * 3];
        let i0 = img(0);
        assert_eq!((i0.width, i0.height, px(&i0, 0, 0), px(&i0, 1, 3)), (4, 2, 0, 255));
        let i90 = img(90);
        // Clockwise: the bottom-left pixel (row 1, col 0) becomes the top-left.
        assert_eq!((i90.width, i90.height), (2, 4));
        assert_eq!(px(&i90, 0, 0), px(&i0, 1, 0));
        assert_eq!(px(&i90, 0, 1), px(&i0, 0, 0));
        let i180 = img(180);
        assert_eq!(px(&i180, 0, 0), px(&i0, 1, 3));
        let i270 = img(270);
        assert_eq!(px(&i270, 0, 0), px(&i0, 0, 3));
    }
}
