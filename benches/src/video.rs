//! `--video`: decode throughput of `tc3r_io::video` (openh264, one thread, RGB out) beside
//! ffmpeg on the same files in the same run: ffmpeg decoding to nothing (`-f null`, its
//! default threads and one thread) and converting to RGB like we do. The files are H.264
//! High profile with B-frames (libx264 `veryfast`, ffmpeg's `testsrc2`), made in a temporary
//! folder; needs ffmpeg on PATH. Writes `<out>/video.json` and `.md`.

use std::path::Path;
use std::process::Command;
use std::time::Instant;

use anyhow::{bail, Context, Result};
use serde_json::{json, Value};
use tc3r_io::video::{open_video, Decoder, VideoOptions};

fn ffmpeg(args: &[&str]) -> Result<()> {
    let out = Command::new("ffmpeg")
        .args(["-hide_banner", "-v", "error", "-nostdin", "-y"])
        .args(args)
        .output()
        .context("running ffmpeg (the video bench needs it on PATH)")?;
    if !out.status.success() {
        bail!("ffmpeg {args:?}: {}", String::from_utf8_lossy(&out.stderr));
    }
    Ok(())
}

/// Best of `reps` wall-clock seconds of `f`.
fn best(reps: usize, mut f: impl FnMut() -> Result<()>) -> Result<f64> {
    let mut b = f64::INFINITY;
    for _ in 0..reps {
        let t = Instant::now();
        f()?;
        b = b.min(t.elapsed().as_secs_f64());
    }
    Ok(b)
}

pub(crate) fn run(out_dir: &Path, machine: &Value, quick: bool) -> Result<()> {
    let dir = std::env::temp_dir().join(format!("tc3r-video-bench-{}", std::process::id()));
    std::fs::create_dir_all(&dir)?;
    let reps = if quick { 1 } else { 3 };
    let mut runs = Vec::new();
    let mut md = String::from(
        "| video | frames | ours (openh264, 1 thread, RGB) fps | ffmpeg -f null fps | ffmpeg -threads 1 -f null fps | ffmpeg -threads 1 to RGB fps | ours / ffmpeg 1-thread RGB |\n| --- | ---: | ---: | ---: | ---: | ---: | ---: |\n",
    );
    for (name, size, frames) in [("480p", "854x480", 120), ("1080p", "1920x1080", 60)] {
        let frames = if quick { frames / 4 } else { frames };
        let file = dir.join(format!("{name}.mp4"));
        let f = file.to_string_lossy().into_owned();
        eprintln!("video bench: encoding {name} ({frames} frames)");
        ffmpeg(&[
            "-f",
            "lavfi",
            "-i",
            &format!("testsrc2=size={size}:rate=30"),
            "-frames:v",
            &frames.to_string(),
            "-c:v",
            "libx264",
            "-preset",
            "veryfast",
            "-pix_fmt",
            "yuv420p",
            "-bf",
            "3",
            &f,
        ])?;
        let ours = best(reps, || {
            let mut r = open_video(&file, &VideoOptions::default())?;
            if r.info().decoder != Decoder::Native {
                bail!("{name} was not decoded natively");
            }
            let mut n = 0;
            while r.next_frame()?.is_some() {
                n += 1;
            }
            if n != frames {
                bail!("{name}: decoded {n} of {frames} frames");
            }
            Ok(())
        })?;
        let null = best(reps, || ffmpeg(&["-i", &f, "-f", "null", "-"]))?;
        let null1 = best(reps, || ffmpeg(&["-threads", "1", "-i", &f, "-f", "null", "-"]))?;
        let rgb1 = best(reps, || {
            ffmpeg(&["-threads", "1", "-i", &f, "-pix_fmt", "rgb24", "-f", "null", "-"])
        })?;
        let fps = |s: f64| frames as f64 / s;
        eprintln!(
            "{name}: ours {:.1} fps, ffmpeg {:.1} fps (1 thread {:.1}, to RGB {:.1})",
            fps(ours),
            fps(null),
            fps(null1),
            fps(rgb1)
        );
        md += &format!(
            "| {name} ({size}) | {frames} | {:.1} | {:.1} | {:.1} | {:.1} | {:.2}x |\n",
            fps(ours),
            fps(null),
            fps(null1),
            fps(rgb1),
            rgb1 / ours
        );
        runs.push(json!({"video": name, "size": size, "frames": frames, "seconds": {
            "ours": ours, "ffmpeg_null": null, "ffmpeg_null_1thread": null1, "ffmpeg_rgb_1thread": rgb1}}));
    }
    let _ = std::fs::remove_dir_all(&dir);
    let ver = Command::new("ffmpeg")
        .arg("-version")
        .output()
        .ok()
        .and_then(|o| String::from_utf8_lossy(&o.stdout).lines().next().map(str::to_string))
        .unwrap_or_default();
    let head = format!(
        "Machine: CPU {} x {} cores; {ver}. Best of {reps} runs each, one process, files of libx264 `veryfast` High profile with B-frames (ffmpeg's testsrc2).\n\n",
        machine["cpu"].as_str().unwrap_or("?"),
        machine["cores"]
    );
    print!("{head}{md}");
    std::fs::create_dir_all(out_dir).with_context(|| format!("creating {}", out_dir.display()))?;
    let report = json!({"machine": machine, "ffmpeg": ver, "runs": runs, "table": md,
                        "command": std::env::args().collect::<Vec<_>>().join(" ")});
    let js = serde_json::to_string_pretty(&report)?;
    tc3r_io::atomic_write(&out_dir.join("video.json"), |f| {
        std::io::Write::write_all(f, js.as_bytes())
    })?;
    let page = format!("{head}{md}");
    tc3r_io::atomic_write(&out_dir.join("video.md"), |f| {
        std::io::Write::write_all(f, page.as_bytes())
    })?;
    Ok(())
}
