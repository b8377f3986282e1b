//! OpenCV's resize and Depth Anything 3's input processor against outputs of
//! `opencv-python-headless` and of the `depth-anything-3` package
//! (`tests/golden/da3/resize/`, made by `tests/golden/da3/make_resize_cases.py`).

use std::path::PathBuf;
use tc3r_track::cv_resize::{resize_u8, CvInterpolation, CvResizeError};
use tc3r_track::da3_input::{self, CubicFlavor, ProcessResMethod};
use tc3r_weights::{DType, TensorFile};

fn data_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../tests/golden/da3/resize")
}

fn cases() -> (TensorFile, serde_json::Value) {
    let dir = data_dir();
    let f = TensorFile::open(dir.join("cases.safetensors")).expect("cases.safetensors");
    let meta: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("cases.json")).expect("cases.json")).unwrap();
    (f, meta)
}

fn u8_tensor(f: &TensorFile, key: &str) -> Option<(Vec<u8>, Vec<usize>)> {
    let info = f.info(key)?;
    assert_eq!(info.dtype, DType::U8, "{key}");
    Some((f.bytes(key).unwrap().to_vec(), info.shape.clone()))
}

fn dims(v: &serde_json::Value) -> Vec<usize> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|d| d.as_u64().unwrap() as usize)
        .collect()
}

/// Mismatching bytes and the largest difference.
fn diff(a: &[u8], b: &[u8]) -> (usize, u8) {
    assert_eq!(a.len(), b.len());
    a.iter()
        .zip(b)
        .filter(|(x, y)| x != y)
        .fold((0, 0), |(n, m), (x, y)| (n + 1, m.max(x.abs_diff(*y))))
}

#[test]
fn cubic_and_area_are_bit_exact_with_opencv() {
    let (f, meta) = cases();
    let mut checked = 0;
    for case in meta["cases"].as_array().unwrap() {
        let key = case["key"].as_str().unwrap();
        let [h, w, cn] = dims(&case["in"])[..] else { panic!() };
        let [oh, ow] = dims(&case["out"])[..] else { panic!() };
        let (src, _) = u8_tensor(&f, &format!("{key}.src")).unwrap();
        for (suffix, interp) in [("cubic", CvInterpolation::Cubic), ("area", CvInterpolation::Area)] {
            let Some((want, shape)) = u8_tensor(&f, &format!("{key}.{suffix}")) else {
                continue;
            };
            assert_eq!(shape, [oh, ow, cn], "{key}.{suffix}");
            let got = resize_u8(&src, h, w, cn, oh, ow, interp).unwrap();
            let (n, m) = diff(&got, &want);
            assert_eq!(
                n, 0,
                "{key} {suffix} {h}x{w}x{cn} -> {oh}x{ow}: {n} bytes differ (max {m})"
            );
            checked += 1;
        }
    }
    assert!(checked >= 40, "only {checked} comparisons");
}

#[test]
fn cubic_ipp_model_stays_within_one_level() {
    // Intel IPP's cubic is closed; the model matches it up to a rare one-level difference on
    // ordinary images (measured: 12 bytes in about 150 000, all at most one level). Sources
    // under 4 pixels along an axis differ more often (still by one level) and are left out.
    let (f, meta) = cases();
    let (mut total, mut bad) = (0usize, 0usize);
    for case in meta["cases"].as_array().unwrap() {
        let key = case["key"].as_str().unwrap();
        let [h, w, cn] = dims(&case["in"])[..] else { panic!() };
        let [oh, ow] = dims(&case["out"])[..] else { panic!() };
        let Some((want, _)) = u8_tensor(&f, &format!("{key}.cubic_ipp")) else {
            continue;
        };
        if h.min(w) < 4 {
            continue;
        }
        let (src, _) = u8_tensor(&f, &format!("{key}.src")).unwrap();
        let got = resize_u8(&src, h, w, cn, oh, ow, CvInterpolation::CubicIpp).unwrap();
        let (n, m) = diff(&got, &want);
        assert!(m <= 1, "{key}: IPP model off by {m}");
        total += got.len();
        bad += n;
    }
    assert!(total > 50_000);
    assert!(bad * 5_000 <= total, "{bad} of {total} bytes differ from IPP");
}

#[test]
fn input_processor_matches_the_package() {
    let (f, meta) = cases();
    for case in meta["inputs"].as_array().unwrap() {
        let key = case["key"].as_str().unwrap();
        let [h, w] = dims(&case["in"])[..] else { panic!() };
        let res = case["process_res"].as_u64().unwrap() as usize;
        let method = ProcessResMethod::from_name(case["method"].as_str().unwrap()).unwrap();
        let (src, _) = u8_tensor(&f, &format!("{key}.src")).unwrap();
        let (want, shape) = u8_tensor(&f, &format!("{key}.resized")).unwrap();
        let (got, plan) = da3_input::resize_frame(&src, h, w, res, method, CubicFlavor::OpenCv).unwrap();
        assert_eq!([plan.h, plan.w, 3], shape[..], "{key} size");
        assert_eq!(diff(&got, &want).0, 0, "{key} resized");
        if h.min(w) >= 4 {
            // the IPP model (see cubic_ipp_model_stays_within_one_level)
            let (ipp, _) = u8_tensor(&f, &format!("{key}.resized_ipp")).unwrap();
            let (got_ipp, _) = da3_input::resize_frame(&src, h, w, res, method, CubicFlavor::Ipp).unwrap();
            let (n, m) = diff(&got_ipp, &ipp);
            assert!(m <= 1 && n * 1000 <= ipp.len(), "{key} IPP: {n} differ, max {m}");
        }
        if let Some(info) = f.info(&format!("{key}.normalized")) {
            assert_eq!(info.shape, [3, plan.h, plan.w]);
            let want: Vec<f32> = f
                .bytes(&format!("{key}.normalized"))
                .unwrap()
                .chunks_exact(4)
                .map(|b| f32::from_le_bytes(b.try_into().unwrap()))
                .collect();
            let got = da3_input::normalize(&got, plan.h, plan.w);
            assert!(
                got.iter().zip(&want).all(|(a, b)| a.to_bits() == b.to_bits()),
                "{key} normalization"
            );
        }
    }
}

#[test]
fn plan_follows_the_package_rules() {
    use da3_input::{plan, Step};
    // 1920x1080 at 504: 504x284 by area, then 504x280 by area.
    let p = plan(1080, 1920, 504, ProcessResMethod::UpperBoundResize).unwrap();
    assert_eq!(
        p.steps,
        [
            Step::Resize {
                h: 284,
                w: 504,
                cubic: false
            },
            Step::Resize {
                h: 280,
                w: 504,
                cubic: false
            }
        ]
    );
    // Already at the bound and divisible: nothing to do.
    assert!(plan(378, 504, 504, ProcessResMethod::UpperBoundResize)
        .unwrap()
        .steps
        .is_empty());
    // Python's round is half to even: 5 * 1.5 = 7.5 -> 8, 7 * 1.5 = 10.5 -> 10.
    let p = plan(5, 28, 42, ProcessResMethod::UpperBoundResize).unwrap();
    assert_eq!(
        p.steps[0],
        Step::Resize {
            h: 8,
            w: 42,
            cubic: true
        }
    );
    assert_eq!((p.h, p.w), (14, 42));
    let p = plan(7, 28, 42, ProcessResMethod::UpperBoundResize).unwrap();
    assert_eq!(
        p.steps[0],
        Step::Resize {
            h: 10,
            w: 42,
            cubic: true
        }
    );
    // A side that rounds to no patch at all is refused.
    assert!(matches!(
        plan(3, 28, 42, ProcessResMethod::UpperBoundResize),
        Err(da3_input::Da3InputError::TooSmall { .. })
    ));
    let p = plan(4, 7, 28, ProcessResMethod::UpperBoundResize).unwrap();
    assert_eq!(
        p.steps[0],
        Step::Resize {
            h: 16,
            w: 28,
            cubic: true
        }
    );
    assert_eq!((p.h, p.w), (14, 28));
    let k = da3_input::plan_intrinsics([100.0, 100.0, 3.5, 2.0], 4, 7, &p);
    assert_eq!(k, [400.0, 350.0, 14.0, 7.0]);
}

#[test]
fn bad_input_is_a_typed_error() {
    assert!(matches!(
        resize_u8(&[0; 5], 1, 2, 3, 2, 2, CvInterpolation::Cubic),
        Err(CvResizeError::Length { .. })
    ));
    assert!(matches!(
        resize_u8(&[], 0, 2, 3, 2, 2, CvInterpolation::Cubic),
        Err(CvResizeError::Size { .. })
    ));
    assert!(matches!(
        resize_u8(&[0; 12], 2, 2, 3, 3, 2, CvInterpolation::Area),
        Err(CvResizeError::AreaEnlarges { .. })
    ));
    assert!(matches!(
        resize_u8(&[0; 3], 1, 1, 3, usize::MAX, 2, CvInterpolation::Area),
        Err(CvResizeError::Size { .. })
    ));
    assert_eq!(
        da3_input::plan(0, 3, 504, ProcessResMethod::UpperBoundResize),
        Err(da3_input::Da3InputError::Empty { h: 0, w: 3 })
    );
    assert!(da3_input::resize_frame(
        &[0; 7],
        2,
        2,
        14,
        ProcessResMethod::UpperBoundResize,
        CubicFlavor::OpenCv
    )
    .is_err());
}
