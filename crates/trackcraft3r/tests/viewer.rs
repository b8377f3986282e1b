//! The viewer page's embedded data decodes (the way its script does) to the tracks within
//! the stated quantization, for a full-size 480 x 832 x 12 result and a small one, and the
//! page stays small enough to open fast.

use std::io::Read;
use std::time::Duration;

use trackcraft3r::viewer::{auto_step, viewer_html, vis_of_byte, ViewerOptions, VIS_INVALID};
use trackcraft3r::Tracks;

/// A synthetic result: a wall at depth 4 whose right half slides right (occluded in the odd
/// frames), a slowly moving camera, a non-finite point, and per-point noise of about 0.2% of
/// the depth in every frame, as a model's output has (it makes the data compress like real
/// tracks rather than like a smooth plane).
fn synthetic(t: usize, h: usize, w: usize) -> Tracks {
    let mut seed = 0x2545_f491_4f6c_dd1du64;
    let mut noise = move || {
        seed ^= seed << 13;
        seed ^= seed >> 7;
        seed ^= seed << 17;
        (seed >> 11) as f64 / (1u64 << 53) as f64 - 0.5
    };
    let (fx, fy, cx, cy) = (
        0.8 * w as f64,
        0.8 * w as f64,
        (w - 1) as f64 / 2.0,
        (h - 1) as f64 / 2.0,
    );
    let mut track_map = vec![0f32; t * h * w * 3];
    let mut visibility = vec![0f32; t * h * w];
    let mut rgb = vec![0u8; t * h * w * 3];
    for f in 0..t {
        for v in 0..h {
            for u in 0..w {
                let i = (f * h + v) * w + u;
                let z = 4.0 + 0.5 * (u as f64 / w as f64);
                let moving = u > w / 2;
                let dx = if moving { 0.05 * f as f64 } else { 0.0 };
                let e = 0.004 * z;
                track_map[i * 3] = ((u as f64 - cx) / fx * z + dx + e * noise()) as f32;
                track_map[i * 3 + 1] = ((v as f64 - cy) / fy * z + e * noise()) as f32;
                track_map[i * 3 + 2] = (z + e * noise()) as f32;
                visibility[i] = if moving && f % 2 == 1 { 0.2 } else { 0.9 };
                rgb[i * 3] = (u * 255 / w) as u8;
                rgb[i * 3 + 1] = (v * 255 / h) as u8;
                rgb[i * 3 + 2] = (f * 20) as u8;
            }
        }
    }
    // A point without a position in frame 1.
    let bad = h * w * 3; // pixel (0, 0) of frame 1
    track_map[bad] = f32::NAN;
    let w2c = (0..t)
        .map(|f| {
            let mut m = [[0.0; 4]; 4];
            for (k, row) in m.iter_mut().enumerate() {
                row[k] = 1.0;
            }
            m[0][3] = -0.02 * f as f64;
            m
        })
        .collect();
    Tracks {
        track_map,
        visibility,
        recon_map: vec![0.0; t * h * w * 3],
        rgb,
        frames: t,
        height: h,
        width: w,
        frame_indices: (0..t).collect(),
        intrinsics: [fx, fy, cx, cy],
        w2c,
        runs: vec![(0..t).collect()],
        elapsed: Duration::ZERO,
        peak_memory: 0,
    }
}

fn between<'a>(s: &'a str, start: &str, end: &str) -> &'a str {
    let a = s.find(start).expect("start marker") + start.len();
    let b = a + s[a..].find(end).expect("end marker");
    &s[a..b]
}

fn unbase64(s: &str) -> Vec<u8> {
    let val = |c: u8| match c {
        b'A'..=b'Z' => c - b'A',
        b'a'..=b'z' => c - b'a' + 26,
        b'0'..=b'9' => c - b'0' + 52,
        b'+' => 62,
        b'/' => 63,
        _ => panic!("not base64: {c}"),
    } as u32;
    let s = s.trim().as_bytes();
    let mut out = Vec::new();
    for c in s.chunks(4) {
        let n = c.iter().enumerate().fold(0u32, |n, (k, &ch)| {
            n | if ch == b'=' { 0 } else { val(ch) << (18 - 6 * k) }
        });
        out.push((n >> 16) as u8);
        if c[2] != b'=' {
            out.push((n >> 8) as u8);
        }
        if c[3] != b'=' {
            out.push(n as u8);
        }
    }
    out
}

struct Decoded {
    meta: serde_json::Value,
    colors: Vec<u8>,
    vis: Vec<u8>,
    /// [t][n][axis]
    pos: Vec<f64>,
}

/// The page script's `decode`, in Rust.
fn decode(html: &str) -> Decoded {
    let meta: serde_json::Value = serde_json::from_str(between(
        html,
        "<script type=\"application/json\" id=\"tc3r-meta\">",
        "</script>",
    ))
    .unwrap();
    let packed = unbase64(between(
        html,
        "<script type=\"text/plain\" id=\"tc3r-data\">",
        "</script>",
    ));
    let mut raw = Vec::new();
    flate2::read::ZlibDecoder::new(&packed[..])
        .read_to_end(&mut raw)
        .unwrap();
    let n = meta["n"].as_u64().unwrap() as usize;
    let t = meta["frames"].as_u64().unwrap() as usize;
    assert_eq!(raw.len(), n * 3 + t * n + t * n * 6);
    let lo: Vec<f64> = (0..3).map(|a| meta["lo"][a].as_f64().unwrap()).collect();
    let sc: Vec<f64> = (0..3).map(|a| meta["scale"][a].as_f64().unwrap()).collect();
    let (lo_b, hi_b) = (n * 3 + t * n, n * 3 + t * n + t * n * 3);
    let mut q = vec![0u16; 3 * n];
    let mut pos = vec![0f64; t * n * 3];
    let mut k = 0;
    for f in 0..t {
        for a in 0..3 {
            for i in 0..n {
                let d = raw[lo_b + k] as u16 | (raw[hi_b + k] as u16) << 8;
                q[a * n + i] = q[a * n + i].wrapping_add(d);
                pos[(f * n + i) * 3 + a] = lo[a] + q[a * n + i] as f64 * sc[a];
                k += 1;
            }
        }
    }
    Decoded {
        colors: raw[..n * 3].to_vec(),
        vis: raw[n * 3..n * 3 + t * n].to_vec(),
        pos,
        meta,
    }
}

fn check_roundtrip(tr: &Tracks, html: &str) -> Decoded {
    let d = decode(html);
    let m = &d.meta;
    let get = |k: &str| m[k].as_u64().unwrap() as usize;
    let (n, step, ou, ov, gw, gh) = (get("n"), get("step"), get("ou"), get("ov"), get("gw"), get("gh"));
    assert_eq!(n, gw * gh);
    assert_eq!(
        (get("width"), get("height"), get("frames")),
        (tr.width, tr.height, tr.frames)
    );
    let (h, w) = (tr.height, tr.width);
    for f in 0..tr.frames {
        for j in 0..gh {
            for i in 0..gw {
                let (u, v) = (ou + i * step, ov + j * step);
                let idx = j * gw + i;
                let src = (f * h + v) * w + u;
                let p = &tr.track_map[src * 3..src * 3 + 3];
                let b = d.vis[f * n + idx];
                if p.iter().any(|x| !x.is_finite()) {
                    assert_eq!(b, VIS_INVALID, "non-finite point ({u}, {v}) frame {f}");
                    continue;
                }
                assert_ne!(b, VIS_INVALID);
                assert_eq!(b >= 128, tr.visibility[src] >= 0.5);
                assert!((vis_of_byte(b) - tr.visibility[src]).abs() < 0.005);
                for a in 0..3 {
                    let tol = m["scale"][a].as_f64().unwrap() * 0.5 + 1e-6;
                    let got = d.pos[(f * n + idx) * 3 + a];
                    assert!(
                        (got - p[a] as f64).abs() <= tol,
                        "({u}, {v}) frame {f} axis {a}: {got} vs {}",
                        p[a]
                    );
                }
                if f == 0 {
                    assert_eq!(
                        &d.colors[idx * 3..idx * 3 + 3],
                        &tr.rgb[(v * w + u) * 3..(v * w + u) * 3 + 3]
                    );
                }
            }
        }
    }
    d
}

#[test]
fn full_size_result_embeds_a_subsampled_grid_and_stays_small() {
    let tr = synthetic(12, 480, 832);
    let html = viewer_html(&tr, &ViewerOptions::default()).unwrap();
    let d = check_roundtrip(&tr, &html);
    assert_eq!(d.meta["step"], 3);
    assert_eq!(d.meta["n"], 160 * 278);
    assert_eq!(auto_step(12, 480, 832, 600_000), 3);
    let cams = d.meta["cams"].as_array().unwrap();
    assert_eq!(cams.len(), 12);
    // Frame 5's camera sits at x = +0.1 in frame 0's camera coordinates (w2c moved it by -0.1).
    assert!((cams[5][3].as_f64().unwrap() - 0.1).abs() < 1e-12);
    eprintln!("viewer page of a 12 x 480 x 832 result: {} bytes", html.len());
    // At most the raw 7 bytes per point and frame, x 4/3 for base64 (5.0 MB); deflate takes
    // off about a third for these noisy tracks.
    assert!(html.len() < 5_000_000, "{} bytes", html.len());
    if let Some(p) = std::env::var_os("TC3R_VIEWER_SAMPLE") {
        // For looking at (and timing) the full-size page in a browser.
        std::fs::write(p, &html).unwrap();
    }
}

#[test]
fn every_pixel_with_step_one_and_the_page_is_self_contained() {
    let tr = synthetic(5, 48, 64);
    let opts = ViewerOptions {
        step: Some(1),
        title: "a </script> title".into(),
        ..Default::default()
    };
    let html = viewer_html(&tr, &opts).unwrap();
    let d = check_roundtrip(&tr, &html);
    assert_eq!(d.meta["n"], 48 * 64);
    assert_eq!(d.meta["title"], "a </script> title");
    // The title cannot close the script element early, and nothing is loaded from elsewhere.
    assert_eq!(html.matches("</script>").count(), 3);
    for needle in ["http://", "https://", "src=", "@import", "fetch("] {
        assert!(!html.contains(needle), "the page refers to {needle}");
    }
}

#[test]
fn bad_results_are_refused() {
    let mut tr = synthetic(2, 16, 16);
    tr.visibility.pop();
    let e = viewer_html(&tr, &ViewerOptions::default()).unwrap_err().to_string();
    assert!(e.contains("visibility"), "{e}");
    let mut tr = synthetic(2, 16, 16);
    tr.w2c.pop();
    assert!(viewer_html(&tr, &ViewerOptions::default()).is_err());
    let tr = synthetic(2, 16, 16);
    let zero = ViewerOptions {
        step: Some(0),
        ..Default::default()
    };
    assert!(viewer_html(&tr, &zero).is_err());
}
