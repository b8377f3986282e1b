//! Any codec or container through an `ffmpeg` process: `ffprobe` lists the presentation
//! times (packets only, nothing decoded), `ffmpeg` streams the frames as PPM through a pipe,
//! rotated by ffmpeg itself.

use std::io::{BufReader, Read};
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStdout, Command, Stdio};
use std::sync::{Arc, Mutex};

use super::{VideoError, MAX_PIXELS};
use crate::image::RgbImage;

/// What ffprobe says of the first video stream.
pub(crate) struct ProbeInfo {
    pub(crate) codec: String,
    pub(crate) width: u32,
    pub(crate) height: u32,
    pub(crate) rotation: u32,
    /// Presentation times in display order, from the first frame's.
    pub(crate) times: Vec<f64>,
}

pub(crate) struct FfmpegDecoder {
    path: PathBuf,
    codec: String,
    child: Option<Child>,
    out: Option<BufReader<ChildStdout>>,
    stderr: Arc<Mutex<Vec<u8>>>,
    /// Display index of the next frame on the pipe.
    next: usize,
}

/// The last bytes of ffmpeg's standard error kept for messages.
const STDERR_KEEP: usize = 4096;

fn programs(ffmpeg: Option<&Path>) -> (PathBuf, PathBuf) {
    match ffmpeg {
        Some(p) => {
            let probe = p.with_file_name(match p.extension() {
                Some(e) => format!("ffprobe.{}", e.to_string_lossy()),
                None => "ffprobe".into(),
            });
            (p.to_path_buf(), probe)
        }
        None => ("ffmpeg".into(), "ffprobe".into()),
    }
}

fn missing(path: &Path, codec: &str, program: &Path, e: &std::io::Error) -> VideoError {
    VideoError::FfmpegMissing {
        path: path.to_path_buf(),
        codec: codec.to_string(),
        program: program.display().to_string(),
        reason: e.to_string(),
    }
}

fn tail(b: &[u8]) -> String {
    let s = String::from_utf8_lossy(&b[b.len().saturating_sub(600)..]);
    let s = s.trim();
    if s.is_empty() {
        "no message".into()
    } else {
        s.replace('\n', " | ")
    }
}

/// Run ffprobe on `path`: codec, size, rotation and the sorted packet times.
fn ffprobe(path: &Path, program: &Path, codec_hint: &str) -> Result<ProbeInfo, VideoError> {
    let out = Command::new(program)
        .args(["-v", "error", "-select_streams", "v:0", "-show_entries"])
        .arg("stream=codec_name,width,height:stream_side_data=rotation:stream_tags=rotate:packet=pts_time")
        .args(["-of", "default=noprint_wrappers=1"])
        .arg(path)
        .stdin(Stdio::null())
        .output()
        .map_err(|e| missing(path, codec_hint, program, &e))?;
    let fail = |detail: String| VideoError::Ffmpeg {
        path: path.to_path_buf(),
        codec: codec_hint.to_string(),
        detail,
    };
    if !out.status.success() {
        return Err(fail(format!("ffprobe failed ({}): {}", out.status, tail(&out.stderr))));
    }
    let text = String::from_utf8_lossy(&out.stdout);
    let (mut codec, mut w, mut h, mut rot) = (None, 0u64, 0u64, 0i64);
    let mut times = Vec::new();
    for line in text.lines() {
        let Some((k, v)) = line.split_once('=') else { continue };
        match k.trim() {
            "codec_name" => codec = Some(v.trim().to_string()),
            "width" => w = v.trim().parse().unwrap_or(0),
            "height" => h = v.trim().parse().unwrap_or(0),
            "rotation" | "TAG:rotate" => rot = v.trim().parse::<f64>().map_or(0, |r| r.round() as i64),
            "pts_time" => {
                if let Ok(t) = v.trim().parse::<f64>() {
                    if t.is_finite() {
                        times.push(t);
                    }
                }
            }
            _ => {}
        }
    }
    let Some(codec) = codec else {
        return Err(VideoError::NoVideoTrack {
            path: path.to_path_buf(),
            tracks: "ffprobe found no video stream".into(),
        });
    };
    if w == 0 || h == 0 || w * h > MAX_PIXELS {
        return Err(VideoError::FrameSize {
            path: path.to_path_buf(),
            width: w,
            height: h,
            detail: format!("must be between 1 and {MAX_PIXELS} pixels"),
        });
    }
    times.sort_by(f64::total_cmp);
    let t0 = times.first().copied().unwrap_or(0.0);
    times.iter_mut().for_each(|t| *t -= t0);
    // ffprobe's display matrix rotation is counter-clockwise; the tag is clockwise.
    let clockwise = if text.contains("rotation=") { -rot } else { rot };
    let rotation = clockwise.rem_euclid(360) as u32;
    let (width, height) = if rotation % 180 == 90 { (h, w) } else { (w, h) };
    Ok(ProbeInfo {
        codec,
        width: width as u32,
        height: height as u32,
        rotation: if rotation.is_multiple_of(90) { rotation } else { 0 },
        times,
    })
}

impl FfmpegDecoder {
    /// Probe `path` and start decoding it; `codec_hint` names the codec in errors until
    /// ffprobe has named it.
    pub(crate) fn start(path: &Path, ffmpeg: Option<&Path>, codec_hint: &str) -> Result<(Self, ProbeInfo), VideoError> {
        let (ffmpeg, ffprobe_prog) = programs(ffmpeg);
        // Fail on a missing ffmpeg before looking for ffprobe, so the message names ffmpeg.
        if let Err(e) = Command::new(&ffmpeg)
            .arg("-version")
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .status()
        {
            return Err(missing(path, codec_hint, &ffmpeg, &e));
        }
        let info = ffprobe(path, &ffprobe_prog, codec_hint)?;
        let mut child = Command::new(&ffmpeg)
            .args(["-v", "error", "-nostdin", "-i"])
            .arg(path)
            .args([
                "-map",
                "0:v:0",
                "-fps_mode",
                "passthrough",
                "-f",
                "image2pipe",
                "-c:v",
                "ppm",
            ])
            .args(["-pix_fmt", "rgb24", "-"])
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .map_err(|e| missing(path, &info.codec, &ffmpeg, &e))?;
        let stderr = Arc::new(Mutex::new(Vec::new()));
        if let Some(mut err) = child.stderr.take() {
            let keep = stderr.clone();
            std::thread::spawn(move || {
                let mut b = [0u8; 1024];
                while let Ok(n) = err.read(&mut b) {
                    if n == 0 {
                        break;
                    }
                    let mut k = keep.lock().unwrap_or_else(|p| p.into_inner());
                    k.extend_from_slice(&b[..n]);
                    if k.len() > 2 * STDERR_KEEP {
                        let cut = k.len() - STDERR_KEEP;
                        k.drain(..cut);
                    }
                }
            });
        }
        let out = child.stdout.take().map(BufReader::new);
        Ok((
            FfmpegDecoder {
                path: path.to_path_buf(),
                codec: info.codec.clone(),
                child: Some(child),
                out,
                stderr,
                next: 0,
            },
            info,
        ))
    }

    fn fail(&mut self, what: String) -> VideoError {
        let status = self.child.take().and_then(|mut c| c.wait().ok());
        let err = tail(&self.stderr.lock().unwrap_or_else(|p| p.into_inner()));
        VideoError::Ffmpeg {
            path: self.path.clone(),
            codec: self.codec.clone(),
            detail: format!(
                "{what}{}: {err}",
                status.map_or(String::new(), |s| format!(" (ffmpeg {s})"))
            ),
        }
    }

    /// Read one PPM frame from the pipe; `None` at the end of the stream.
    fn read_ppm(&mut self) -> Result<Option<RgbImage>, VideoError> {
        let Some(out) = self.out.as_mut() else { return Ok(None) };
        // Header: "P6", width, height, maxval, each separated by whitespace, then one byte.
        let mut fields: Vec<String> = Vec::new();
        let mut cur = String::new();
        while fields.len() < 4 {
            let mut b = [0u8];
            match out.read(&mut b) {
                Ok(0) if fields.is_empty() && cur.is_empty() => return Ok(None),
                Ok(0) => return Err(self.fail("ffmpeg's output ended inside a frame header".into())),
                Ok(_) if b[0].is_ascii_whitespace() => {
                    if !cur.is_empty() {
                        fields.push(std::mem::take(&mut cur));
                    }
                }
                Ok(_) if cur.len() < 12 => cur.push(b[0] as char),
                Ok(_) => return Err(self.fail("ffmpeg's output is not PPM".into())),
                Err(e) => return Err(VideoError::io(&self.path, e)),
            }
        }
        let num = |s: &str| s.parse::<u64>().ok();
        let (w, h) = match (fields[0].as_str(), num(&fields[1]), num(&fields[2]), fields[3].as_str()) {
            ("P6", Some(w), Some(h), "255") if w > 0 && h > 0 && w * h <= MAX_PIXELS => (w, h),
            _ => return Err(self.fail(format!("unexpected frame header {fields:?}"))),
        };
        let mut data = vec![0u8; (w * h * 3) as usize];
        if let Err(e) = out.read_exact(&mut data) {
            return Err(self.fail(format!("ffmpeg's output ended inside a frame ({e})")));
        }
        Ok(Some(RgbImage {
            width: w as u32,
            height: h as u32,
            data,
        }))
    }

    /// The frame at display index `want`; calls ask for non-decreasing indices.
    pub(crate) fn frame(&mut self, want: usize) -> Result<RgbImage, VideoError> {
        loop {
            let Some(img) = self.read_ppm()? else {
                let n = self.next;
                let ok = self
                    .child
                    .as_mut()
                    .and_then(|c| c.wait().ok())
                    .is_some_and(|s| s.success());
                return Err(if ok {
                    let codec = self.codec.clone();
                    VideoError::Ffmpeg {
                        path: self.path.clone(),
                        codec,
                        detail: format!("ffmpeg gave {n} frames, fewer than the {} asked for", want + 1),
                    }
                } else {
                    self.fail(format!("decoding stopped after {n} frames"))
                });
            };
            let i = self.next;
            self.next += 1;
            if i == want {
                return Ok(img);
            }
        }
    }

    /// End the ffmpeg process (after the last frame wanted).
    pub(crate) fn stop(&mut self) {
        self.out = None;
        if let Some(mut c) = self.child.take() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

impl Drop for FfmpegDecoder {
    fn drop(&mut self) {
        self.stop();
    }
}
