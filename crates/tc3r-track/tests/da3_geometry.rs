//! The official `scripts/preprocess_da3.py` outputs (depth resized with
//! `scipy.ndimage.zoom(order=1)`, 4x4 W2C, rescaled intrinsics) against the goldens'
//! `official.*` arrays: bit for bit from the golden prediction `out.*`, and within the model
//! tolerance from the frames through the whole pipeline on the CPU reference; and the clip
//! `build_user_npz.py` would build from them.

use std::collections::BTreeMap;
use std::path::PathBuf;

use tc3r_gpu::cpu::CpuBackend;
use tc3r_model::da3::{Camera, Da3, Da3Output, Stages};
use tc3r_track::da3_geometry::{self, GeometryError};
use tc3r_track::da3_input::CubicFlavor;
use tc3r_weights::{DType, TensorFile};

fn dir(case: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../tests/golden/da3")
        .join(case)
}

type Tensors = BTreeMap<String, (Vec<usize>, Vec<f32>)>;

fn read(case: &str) -> Tensors {
    let f = TensorFile::open(dir(case).join("expected.safetensors")).unwrap();
    let names: Vec<String> = f.names().map(String::from).collect();
    names
        .into_iter()
        .filter_map(|n| {
            let t = f.tensor(&n).unwrap();
            let v = match t.dtype {
                DType::U8 => t.bytes.iter().map(|&b| b as f32).collect(),
                DType::F32 => t.to_f32_vec().unwrap(),
                _ => return None,
            };
            Some((n, (t.shape.clone(), v)))
        })
        .collect()
}

/// The golden prediction `out.*` as a [`Da3Output`].
fn golden_output(e: &Tensors) -> Da3Output {
    let (s, v) = &e["out.depth"];
    let ext = &e["out.extrinsics"].1;
    let k = &e["out.intrinsics"].1;
    let cameras = (0..s[0])
        .map(|i| Camera {
            extrinsics: std::array::from_fn(|r| std::array::from_fn(|c| ext[i * 12 + r * 4 + c])),
            intrinsics: std::array::from_fn(|r| std::array::from_fn(|c| k[i * 9 + r * 3 + c])),
        })
        .collect();
    Da3Output {
        views: s[0],
        height: s[1],
        width: s[2],
        depth: v.clone(),
        depth_conf: Some(e["out.depth_conf"].1.clone()),
        sky: None,
        cameras: Some(cameras),
        rays: None,
        ref_view: None,
        sky_depth: None,
        nested: None,
        stages: Stages::new(),
    }
}

fn frame_size(e: &Tensors) -> (usize, usize, usize) {
    let s = &e["input.frames"].0;
    (s[0], s[1], s[2])
}

fn flat4(m: &[[[f32; 4]; 4]]) -> Vec<f32> {
    m.iter().flat_map(|m| m.iter().flatten().copied()).collect()
}
fn flat3(m: &[[[f32; 3]; 3]]) -> Vec<f32> {
    m.iter().flat_map(|m| m.iter().flatten().copied()).collect()
}

fn max_rel(got: &[f32], want: &[f32]) -> f32 {
    assert_eq!(got.len(), want.len());
    let d = got.iter().zip(want).fold(0f32, |a, (x, y)| a.max((x - y).abs()));
    d / want.iter().fold(0f32, |a, b| a.max(b.abs())).max(1e-12)
}

#[test]
fn official_outputs_bit_for_bit_from_the_golden_prediction() {
    for case in ["anyview", "nested"] {
        let e = read(case);
        let (t, h, w) = frame_size(&e);
        let g = da3_geometry::official_outputs(&golden_output(&e), "golden", h, w).unwrap();
        assert_eq!((g.frames, g.height, g.width), (t, h, w));
        assert_eq!(e["official.depth"].0, vec![t, h, w]);
        let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        let want = &e["official.depth"].1;
        let differ = g
            .depth
            .iter()
            .zip(want)
            .filter(|(a, b)| a.to_bits() != b.to_bits())
            .count();
        assert_eq!(differ, 0, "{case}: {differ} depth pixels differ from scipy's zoom");
        assert_eq!(
            bits(&flat4(&g.extrinsics_w2c)),
            bits(&e["official.extrinsics"].1),
            "{case}: extrinsics"
        );
        assert_eq!(
            bits(&flat3(&g.intrinsics)),
            bits(&e["official.intrinsics"].1),
            "{case}: intrinsics"
        );
        assert_eq!(g.confidence.as_ref().map(Vec::len), Some(t * h * w));
    }
}

#[test]
fn frames_to_official_outputs_on_the_cpu_reference() {
    let be = CpuBackend::new();
    for (case, res) in [("anyview", 84), ("nested", 84)] {
        let e = read(case);
        let (rgb, t, h, w) = da3_geometry::read_frames(&dir(case).join("frames")).unwrap();
        assert_eq!((t, h, w), frame_size(&e));
        let frames: Vec<u8> = e["input.frames"].1.iter().map(|&v| v as u8).collect();
        assert!(rgb == frames, "{case}: the frame PNGs are the golden frames");
        let input = da3_geometry::prepare_views(&rgb, t, h, w, res, CubicFlavor::OpenCv).unwrap();
        let model = Da3::open(&be, &dir(case)).unwrap();
        let out = model.forward(&be, &input).unwrap();
        let g = da3_geometry::official_outputs(&out, case, h, w).unwrap();
        for (name, got) in [
            ("depth", g.depth.clone()),
            ("extrinsics", flat4(&g.extrinsics_w2c)),
            ("intrinsics", flat3(&g.intrinsics)),
        ] {
            let err = max_rel(&got, &e[&format!("official.{name}")].1);
            println!("{case} official.{name}: max error {err:.2e} of the largest value");
            assert!(err <= 1e-5, "{case} official.{name}: error {err:e}");
        }
    }
}

#[test]
fn user_clip_as_build_user_npz_makes_it() {
    let e = read("anyview");
    let (t, h, w) = frame_size(&e);
    let g = da3_geometry::official_outputs(&golden_output(&e), "golden", h, w).unwrap();
    let rgb: Vec<u8> = e["input.frames"].1.iter().map(|&v| v as u8).collect();
    let clip = da3_geometry::user_clip(rgb, &g).unwrap();
    assert_eq!((clip.frames, clip.height, clip.width), (t, h, w));
    let k = &e["official.intrinsics"].1;
    assert_eq!(clip.intrinsics, [k[0] as f64, k[4] as f64, k[2] as f64, k[5] as f64]);
    // Frame 0 is the world: identity up to the f64 inverse's rounding, stored as f32.
    for r in 0..4 {
        for c in 0..4 {
            let want = if r == c { 1.0 } else { 0.0 };
            assert!(
                (clip.w2c[0][r][c] - want).abs() < 1e-6,
                "w2c[0][{r}][{c}] = {}",
                clip.w2c[0][r][c]
            );
        }
    }
    // Relative poses are kept: w2c_t = normalized_t · w2c_0.
    let e0 = g.extrinsics_w2c[0];
    #[allow(clippy::needless_range_loop)] // r, c index three matrices alike
    for f in 1..t {
        for r in 0..3 {
            for c in 0..4 {
                let v: f64 = (0..4).map(|j| clip.w2c[f][r][j] * e0[j][c] as f64).sum();
                let want = g.extrinsics_w2c[f][r][c] as f64;
                assert!((v - want).abs() < 1e-5, "frame {f} [{r}][{c}]: {v} vs {want}");
            }
        }
    }
    // Depth at the original resolution, as given (the clip masks nothing here: DA3 depth > 0).
    assert_eq!(clip.depth, g.depth);
}

#[test]
fn a_model_without_cameras_is_refused_by_name() {
    let e = read("anyview");
    let mut out = golden_output(&e);
    out.cameras = None;
    let err = da3_geometry::official_outputs(&out, "da3mono-large", 41, 63).unwrap_err();
    assert!(matches!(err, GeometryError::NoCameras { .. }));
    assert!(err.to_string().contains("da3mono-large"), "{err}");
}
