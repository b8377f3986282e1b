//! `trackcraft3r frames`: a video's selected frames as PNGs, the same pixels the library
//! decodes; failures leave nothing behind.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use tc3r_io::video::{read_video, VideoOptions};

fn video(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../tc3r-io/tests/data/video")
        .join(name)
}

fn run(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_trackcraft3r"))
        .arg("frames")
        .args(args)
        .output()
        .expect("run trackcraft3r")
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

#[test]
fn writes_the_selected_frames_as_pngs() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("frames");
    let v = video("bframes.mp4");
    let o = run(&[
        "--input",
        s(&v),
        "--output",
        s(&out),
        "--start",
        "1",
        "--stride",
        "2",
        "--max-frames",
        "5",
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let mut names: Vec<String> = std::fs::read_dir(&out)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    assert_eq!(names, ["00000.png", "00001.png", "00002.png", "00003.png", "00004.png"]);
    let opts = VideoOptions {
        start: 1,
        stride: 2,
        max_frames: Some(5),
        ..Default::default()
    };
    let (want, shape) = read_video(&v, &opts).unwrap();
    let frame = shape[1] * shape[2] * 3;
    for (i, n) in names.iter().enumerate() {
        let img = tc3r_io::image::read_rgb8(out.join(n)).unwrap();
        assert_eq!((img.height as usize, img.width as usize), (shape[1], shape[2]));
        assert!(img.data == want[i * frame..(i + 1) * frame], "frame {i}");
    }
    // Only the output folder is left beside it.
    assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1);

    // An existing folder is kept unless --force.
    let o = run(&["--input", s(&v), "--output", s(&out), "--max-frames", "2"]);
    assert_eq!(o.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&o.stderr).contains("--force"));
    assert_eq!(std::fs::read_dir(&out).unwrap().count(), 5);
    let o = run(&["--input", s(&v), "--output", s(&out), "--max-frames", "2", "--force"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert_eq!(std::fs::read_dir(&out).unwrap().count(), 2);
    assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1);
}

#[test]
fn bad_videos_fail_cleanly_and_write_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let cut = dir.path().join("cut.mp4");
    std::fs::write(&cut, &std::fs::read(video("bframes.mp4")).unwrap()[..1200]).unwrap();
    let no_ffmpeg = dir.path().join("no-such-ffmpeg");
    for (input, extra, needle) in [
        (video("audio_only.m4a"), vec![], "no video track"),
        (cut.clone(), vec![], "cut.mp4"),
        (video("hevc.mp4"), vec!["--ffmpeg", s(&no_ffmpeg)], "hevc"),
    ] {
        let out = dir.path().join("frames");
        let mut args = vec!["--input", s(&input), "--output", s(&out)];
        args.extend(extra);
        let o = run(&args);
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(1), "{err}");
        assert!(!err.contains("panicked"), "{err}");
        let name = input.file_name().unwrap().to_string_lossy();
        assert!(err.contains(&*name) && err.contains(needle), "{err}");
        assert!(!out.exists(), "{} was written", out.display());
        // Nothing else either: only the inputs made here remain.
        let left: Vec<_> = std::fs::read_dir(dir.path())
            .unwrap()
            .map(|e| e.unwrap().file_name())
            .filter(|n| n != "cut.mp4")
            .collect();
        assert!(left.is_empty(), "{left:?}");
    }
}
