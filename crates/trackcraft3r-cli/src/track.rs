//! `trackcraft3r track`: one clip through the model, written as the tracks NPZ and any of the
//! exporters. The clip is an NPZ, or a video or folder of frames with depth and camera files,
//! or without them: then Depth Anything 3 on the same runtime gives them, as the official
//! `preprocess_da3.py` + `build_user_npz.py` do (one process, decode to tracks).

use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::{bail, Context, Result};
use clap::Args;
use trackcraft3r::internals::io;
use trackcraft3r::internals::track::resize::ResizeMode;
use trackcraft3r::{Clip, TrackOptions, Tracker, Tracks};

use crate::args::{build_tracker, device_of, estimate_geometry, ClipArgs, Da3Args, ModelArgs, VideoArgs};

/// The arguments of `trackcraft3r track`.
#[derive(Args)]
pub(crate) struct TrackArgs {
    #[command(flatten)]
    model: ModelArgs,
    /// Input: a video (.mp4, .mov, .mkv, .webm, ...: every frame, in display order; see
    /// --start, --fps), a folder of frames (like --frames-dir), or an NPZ (`rgb` (T,H,W,3)
    /// uint8 or `images_jpeg_bytes`, plus `depth_map`, `fx_fy_cx_cy`, `extrinsics_w2c`). A
    /// video or folder given no --depth/--intrinsics/--extrinsics-file gets its depth and
    /// cameras from DA3 (--da3), built into the clip as the official build_user_npz.py does.
    #[arg(long)]
    input: Option<PathBuf>,
    /// A folder of PNG/JPEG frames, sorted by name (numbers compared as numbers).
    #[arg(long, conflicts_with = "input")]
    frames_dir: Option<PathBuf>,
    /// Depth: (T,H,W) .npy/.npz, or a folder of per-frame .exr (channel Z, else Y, else the
    /// first) or 16-bit .png (see --depth-scale). Replaces an NPZ's depth_map.
    #[arg(long)]
    depth: Option<PathBuf>,
    /// Metres per unit of 16-bit PNG depth.
    #[arg(long, default_value_t = 0.001)]
    depth_scale: f64,
    /// z (distance along the optical axis) or euclidean (distance along the ray).
    #[arg(long, default_value = "z")]
    depth_convention: String,
    /// Intrinsics: .json ({"fx","fy","cx","cy"} or a 3x3 list, optional "width"/"height"
    /// they refer to) or .npy (4,), (T,4), (3,3), (T,3,3).
    #[arg(long)]
    intrinsics: Option<PathBuf>,
    /// Extrinsics: (T,4,4) or (T,3,4) .npy/.npz, in the --extrinsics convention.
    #[arg(long)]
    extrinsics_file: Option<PathBuf>,
    /// Output NPZ (track_map, visibility, recon_map, rgb, intrinsics, extrinsics_w2c, frame_indices).
    #[arg(long)]
    output: Option<PathBuf>,
    /// Also write the TAPIP3D / SpatialTrackerV2 result NPZ (coords, visibs, extrinsics
    /// w2c, intrinsics, depths, video) for a grid of frame-0 points (--grid, default W/32).
    #[arg(long)]
    tapip3d: Option<PathBuf>,
    /// Also write one float EXR per frame: R,G,B = track x,y,z, A = visibility.
    #[arg(long)]
    exr_dir: Option<PathBuf>,
    /// Also write one PLY point cloud per frame: the visible frame-0 points, colored.
    #[arg(long)]
    ply_dir: Option<PathBuf>,
    /// Write the PLY files as ASCII instead of binary little-endian.
    #[arg(long)]
    ply_ascii: bool,
    /// Also write sparse query tracks as CSV (query,u,v,frame,x,y,z,visibility).
    #[arg(long)]
    csv: Option<PathBuf>,
    /// Query points for --csv: a text file with one `u v` frame-0 pixel of the input per line.
    #[arg(long)]
    queries: Option<PathBuf>,
    /// Grid step for --csv without --queries (input pixels) and for --tapip3d (model pixels).
    #[arg(long)]
    grid: Option<usize>,
    /// Also draw track trails over the video: an animated .gif, or a folder of PNG frames.
    #[arg(long)]
    preview: Option<PathBuf>,
    /// Preview: grid step between points in model pixels (default: a 16th of the width).
    #[arg(long, default_value_t = 0)]
    preview_step: usize,
    /// Preview: enlargement of the frames (default: about 640 pixels across).
    #[arg(long, default_value_t = 0)]
    preview_scale: u32,
    /// Also write an interactive 3D viewer: one self-contained HTML file (open it in a browser).
    #[arg(long)]
    viewer: Option<PathBuf>,
    /// Viewer: embed every N-th frame-0 pixel in u and v (0: as many as keep the file small,
    /// 50,000 points for 12 frames; 1: all).
    #[arg(long, default_value_t = 0)]
    viewer_step: usize,
    /// The convention of the input extrinsics (DA3 writes w2c, ViPE c2w).
    #[arg(long, default_value = "w2c")]
    extrinsics: String,
    #[command(flatten)]
    da3: Da3Args,
    /// Also keep DA3's outputs (depth.npy, extrinsics.npy, intrinsics.npy, conf.npy, as
    /// `geometry --output` writes them) in this folder, created or replaced atomically.
    #[arg(long)]
    save_geometry: Option<PathBuf>,
    #[command(flatten)]
    video: VideoArgs,
    #[command(flatten)]
    clip: ClipArgs,
    /// No progress bar, warnings or summary.
    #[arg(long)]
    quiet: bool,
}

/// Fail before any GPU work when an output cannot be written where it was asked for.
pub(crate) fn check_output(p: &Path, what: &str, folder: bool) -> Result<()> {
    let parent = match p.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    };
    if !parent.is_dir() {
        bail!(
            "{what} {}: the folder {} does not exist; create it first",
            p.display(),
            parent.display()
        );
    }
    if folder && p.is_file() {
        bail!("{what} {} is a file; give a folder path", p.display());
    }
    if !folder && p.is_dir() {
        bail!("{what} {} is a folder; give a file path", p.display());
    }
    Ok(())
}

/// Whether the input gets its depth and cameras from DA3: a video or frame folder given none
/// of --depth, --intrinsics, --extrinsics-file. Giving --da3 or --save-geometry with such
/// files, or with an NPZ, is refused.
fn wants_geometry(a: &TrackArgs) -> Result<bool> {
    let given = a.depth.is_some() || a.intrinsics.is_some() || a.extrinsics_file.is_some();
    let frames = a.frames_dir.is_some()
        || a.input
            .as_deref()
            .is_some_and(|p| p.is_dir() || io::video::is_video_path(p));
    let asked = a.da3.da3.is_some() || a.save_geometry.is_some();
    if asked && given {
        bail!(
            "--da3/--save-geometry estimate depth and cameras with DA3; drop them, or drop --depth/--intrinsics/--extrinsics-file"
        );
    }
    if asked && !frames {
        bail!(
            "--da3/--save-geometry need a video or a frame folder as input (an NPZ carries its own depth and cameras)"
        );
    }
    Ok(frames && !given)
}

/// The clip of a video or frame folder with DA3's depth and cameras (the frames chosen by
/// --start/--fps/--stride/--frames before DA3 sees them); DA3 leaves the device before the
/// tracker loads.
fn geometry_clip(a: &TrackArgs) -> Result<Clip> {
    let Some(input) = a.frames_dir.as_ref().or(a.input.as_ref()) else {
        bail!("no input: give --input clip.mp4 or --frames-dir DIR");
    };
    if !input.exists() {
        bail!("input {} does not exist", input.display());
    }
    let frames = crate::geometry::read_selected_frames(input, &a.video, a.clip.frames, a.clip.stride)?;
    let m = &a.model;
    let device = device_of(m.device, m.adapter.clone(), m.precision);
    let reference = m.da3(a.da3.da3.as_deref());
    let (rgb, t, h, w) = frames;
    let (model, geometry) = estimate_geometry(
        &a.da3,
        &reference,
        device,
        m.offline,
        (&rgb, t, h, w),
        a.clip.max_memory,
        a.quiet,
    )?;
    drop(model);
    if let Some(dir) = &a.save_geometry {
        geometry
            .save(dir)
            .with_context(|| format!("writing {}", dir.display()))?;
    }
    geometry
        .to_clip(rgb)
        .context("building the tracker's clip from DA3's geometry")
}

fn load_clip(a: &TrackArgs) -> Result<Clip> {
    let files = trackcraft3r::ClipFiles {
        depth: a.depth.clone(),
        intrinsics: a.intrinsics.clone(),
        extrinsics: a.extrinsics_file.clone(),
        convention: a.extrinsics.parse()?,
        depth_convention: a.depth_convention.parse()?,
        depth_scale: a.depth_scale,
    };
    if !(files.depth_scale.is_finite() && files.depth_scale > 0.0) {
        bail!("--depth-scale must be a positive number of metres per unit");
    }
    let (path, dir) = match (&a.input, &a.frames_dir) {
        (_, Some(d)) => (d, true),
        (Some(p), None) => (p, p.is_dir()),
        (None, None) => bail!("no input: give --input clip.npz, or --frames-dir DIR with --depth and --intrinsics"),
    };
    if !path.exists() {
        bail!("input {} does not exist", path.display());
    }
    Ok(if dir {
        Clip::from_frames_dir(path, &files).with_context(|| format!("input frames {}", path.display()))?
    } else if io::video::is_video_path(path) {
        let video = a.video.options(None, None)?;
        Clip::from_video(path, &video, &files).with_context(|| format!("input video {}", path.display()))?
    } else {
        Clip::from_npz_with(path, &files).with_context(|| format!("input {}", path.display()))?
    })
}

/// `trackcraft3r track`: check the outputs and the input, load the model, track, write.
pub(crate) fn run(a: TrackArgs) -> Result<()> {
    let t_start = Instant::now();
    let o = a.clip.options()?;
    check_outputs(&a)?;
    let queries = a
        .queries
        .as_deref()
        .map(trackcraft3r::export::read_queries)
        .transpose()?;
    let clip = if wants_geometry(&a)? {
        // the frames were chosen before DA3 saw them
        geometry_clip(&a)?
    } else {
        o.select_frames(load_clip(&a)?)?
    };
    let query_uv = query_pixels(&a, queries, &clip)?;
    if !a.quiet {
        for w in &clip.warnings {
            eprintln!("warning: {w}");
        }
    }
    let t_input = t_start.elapsed();
    let tracker = build_tracker(&a.model, o.max_memory, a.quiet)?;
    let mode = o.resize_mode(tracker.settings());
    let bar = (!a.quiet && std::io::stderr().is_terminal()).then(|| {
        let b = indicatif::ProgressBar::new(1);
        b.set_style(
            indicatif::ProgressStyle::with_template("{spinner} clips {pos}/{len} [{elapsed}] {msg}")
                .unwrap_or_else(|_| indicatif::ProgressStyle::default_spinner()),
        );
        b
    });
    let progress: Option<trackcraft3r::ProgressFn> = bar.clone().map(|b| {
        Arc::new(move |done: usize, total: usize| {
            b.set_length(total as u64);
            b.set_position(done as u64);
        }) as _
    });
    let opts = TrackOptions {
        resize: Some(mode),
        progress,
        ..o.track_options()
    };
    let tracks = tracker.track(&clip, &opts)?;
    if let Some(b) = bar {
        b.finish_and_clear();
    }

    let t_write = Instant::now();
    let written = write_outputs(&a, &clip, &tracks, mode, query_uv.as_deref())?;
    if !a.quiet {
        print_summary(&tracker, &clip, &tracks, [t_input, t_write.elapsed()], &written);
    }
    Ok(())
}

/// Fail before any work when nothing is asked for or an output cannot be written.
fn check_outputs(a: &TrackArgs) -> Result<()> {
    let outputs = [
        (&a.output, "--output", false),
        (&a.tapip3d, "--tapip3d", false),
        (&a.exr_dir, "--exr-dir", true),
        (&a.ply_dir, "--ply-dir", true),
        (&a.csv, "--csv", false),
        (&a.viewer, "--viewer", false),
    ];
    if outputs.iter().all(|(p, ..)| p.is_none()) && a.preview.is_none() {
        bail!(
            "nothing to write: give --output tracks.npz and/or --tapip3d, --exr-dir, --ply-dir, --csv, --preview, --viewer"
        );
    }
    for (p, what, folder) in outputs {
        if let Some(p) = p {
            check_output(p, what, folder)?;
        }
    }
    if let Some(p) = &a.preview {
        let gif = p.extension().is_some_and(|e| e.eq_ignore_ascii_case("gif"));
        check_output(p, "--preview", !gif)?;
    }
    if let Some(p) = &a.save_geometry {
        check_output(p, "--save-geometry", true)?;
    }
    if a.csv.is_some() && a.queries.is_none() && a.grid.is_none() {
        bail!("--csv needs query points: --queries FILE (one `u v` per line) or --grid STEP");
    }
    if a.grid == Some(0) {
        bail!("--grid must be at least 1 pixel");
    }
    Ok(())
}

/// The query pixels of `--csv` (the `--queries` file's, else a `--grid`), checked against
/// the input frames.
fn query_pixels(a: &TrackArgs, queries: Option<Vec<(f64, f64)>>, clip: &Clip) -> Result<Option<Vec<(f64, f64)>>> {
    let query_uv: Option<Vec<(f64, f64)>> = match (queries, a.grid) {
        (Some(q), _) => Some(q),
        (None, Some(s)) if a.csv.is_some() => Some(
            trackcraft3r::export::grid_pixels(clip.width, clip.height, s)
                .into_iter()
                .map(|(u, v)| (u as f64, v as f64))
                .collect(),
        ),
        _ => None,
    };
    if let Some(q) = &query_uv {
        let (w, h) = (clip.width as f64, clip.height as f64);
        if let Some((i, (u, v))) = q
            .iter()
            .enumerate()
            .find(|(_, &(u, v))| !(u > -0.5 && v > -0.5 && u < w - 0.5 && v < h - 0.5))
        {
            bail!(
                "query {i} (u {u}, v {v}) lies outside the {}x{} input frames",
                clip.width,
                clip.height
            );
        }
    }
    Ok(query_uv)
}

/// Write every output asked for; returns what was written, for the summary.
fn write_outputs(
    a: &TrackArgs,
    clip: &Clip,
    tracks: &Tracks,
    mode: ResizeMode,
    query_uv: Option<&[(f64, f64)]>,
) -> Result<Vec<String>> {
    use trackcraft3r::export;
    let mut written: Vec<String> = Vec::new();
    let ctx = |p: &Path| format!("writing {}", p.display());
    if let Some(p) = &a.output {
        export::write_tracks_npz(p, tracks).with_context(|| ctx(p))?;
        written.push(p.display().to_string());
    }
    if let Some(p) = &a.tapip3d {
        let step = a.grid.unwrap_or((tracks.width / 32).max(1));
        let uv = export::grid_pixels(tracks.width, tracks.height, step);
        let depth = export::model_depth(clip, tracks, mode);
        export::write_tapip3d(p, tracks, &depth, &uv).with_context(|| ctx(p))?;
        written.push(p.display().to_string());
    }
    if let Some(p) = &a.exr_dir {
        export::write_exr_dir(p, tracks).with_context(|| ctx(p))?;
        written.push(format!("{}/", p.display()));
    }
    if let Some(p) = &a.ply_dir {
        let f = if a.ply_ascii {
            io::ply::PlyFormat::Ascii
        } else {
            io::ply::PlyFormat::BinaryLittleEndian
        };
        export::write_ply_dir(p, tracks, f, 0.5).with_context(|| ctx(p))?;
        written.push(format!("{}/", p.display()));
    }
    if let (Some(p), Some(q)) = (&a.csv, query_uv) {
        let q = export::map_queries(q, (clip.height, clip.width), tracks, mode)?;
        export::write_csv(p, tracks, &q).with_context(|| ctx(p))?;
        written.push(p.display().to_string());
    }
    if let Some(p) = &a.preview {
        let frames = export::render_preview(
            tracks,
            &export::PreviewOptions {
                step: a.preview_step,
                scale: a.preview_scale,
                ..Default::default()
            },
        );
        export::write_preview(p, &frames, 100).with_context(|| ctx(p))?;
        written.push(p.display().to_string());
    }
    if let Some(p) = &a.viewer {
        let opts = trackcraft3r::viewer::ViewerOptions {
            step: (a.viewer_step > 0).then_some(a.viewer_step),
            title: format!("trackcraft3r: {}", input_name(a)),
            ..Default::default()
        };
        trackcraft3r::viewer::write_viewer(p, tracks, &opts).with_context(|| ctx(p))?;
        written.push(p.display().to_string());
    }
    Ok(written)
}

/// What was tracked, on what, how long each part took, and what was written.
fn print_summary(
    tracker: &Tracker,
    clip: &Clip,
    tracks: &Tracks,
    [t_input, t_write]: [Duration; 2],
    written: &[String],
) {
    let (mut dev, _, _) = tracker.device_info();
    if let Some((family, precision)) = tracker.kernels() {
        dev = format!("{dev} ({family:?} kernels, {precision:?})");
    }
    dev = format!("{dev}, {} DiT activations", tracker.activations());
    eprintln!(
        "tracked {} frames ({}x{} -> model {}x{}) in {} clip(s) on {dev}\n  load: input {:.2}s, model {:.2}s | preprocess+track {:.2}s | write {:.2}s | peak device memory {:.1} MiB\n  wrote {}",
        tracks.frames,
        clip.width,
        clip.height,
        tracks.width,
        tracks.height,
        tracks.runs.len(),
        t_input.as_secs_f64(),
        tracker.load_time().as_secs_f64(),
        tracks.elapsed.as_secs_f64(),
        t_write.as_secs_f64(),
        tracks.peak_memory as f64 / (1 << 20) as f64,
        written.join(", ")
    );
}

/// The input's file or folder name, for titles.
fn input_name(a: &TrackArgs) -> String {
    a.frames_dir
        .as_ref()
        .or(a.input.as_ref())
        .and_then(|p| p.file_name())
        .map_or_else(|| "tracks".into(), |n| n.to_string_lossy().into_owned())
}
