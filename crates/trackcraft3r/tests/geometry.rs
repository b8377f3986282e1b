//! `Geometry` under a memory budget, on the wgpu backend (lavapipe in CI) with the golden
//! any-view DA3 model: the frames that fit one planned pass run as one; a budget between the
//! plans of 3 and 4 views runs 4 frames as two aligned chunks of 3, within the budget as
//! measured, the first chunk's frames bit for bit a 3-frame pass; budgets below the weights or
//! the smallest pass fail before any work, naming the bytes.

use std::path::PathBuf;

use trackcraft3r::geometry::{read_frames, Geometry, GeometryError};
use trackcraft3r::{Device, WeightsMode};

fn case() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../tests/golden/da3/anyview")
}

/// The model with resident blocks (the budget then chooses only the chunks).
fn build(budget: Option<u64>) -> Result<Geometry, GeometryError> {
    build_with(budget, Some(WeightsMode::Resident))
}

fn build_with(budget: Option<u64>, mode: Option<WeightsMode>) -> Result<Geometry, GeometryError> {
    let mut b = Geometry::builder()
        .da3(case())
        .device(Device::Gpu(Default::default()))
        .process_res(84);
    if let Some(m) = budget {
        b = b.memory_budget(m);
    }
    if let Some(m) = mode {
        b = b.weights(m);
    }
    b.build()
}

#[test]
fn budget_chooses_one_pass_or_aligned_chunks() {
    let (rgb, t, h, w) = read_frames(&case().join("frames")).unwrap();
    assert_eq!(t, 4);
    let free = build(None).unwrap();
    let (p3, p4) = (free.plan(3, h, w).unwrap(), free.plan(4, h, w).unwrap());
    assert!(p3.peak() < p4.peak() && p3.weights == p4.weights);
    let whole = free.estimate(&rgb, t, h, w).unwrap();
    assert_eq!(whole.passes.chunks, vec![0..4]);
    assert!(
        whole.peak_memory <= p4.peak(),
        "{} > plan {}",
        whole.peak_memory,
        p4.peak()
    );
    let per = 3 * h * w;
    let first3 = free.estimate(&rgb[..3 * per], 3, h, w).unwrap();
    drop(free);

    // a budget that holds 4 views: one pass, the same result
    let roomy = build(Some(p4.peak())).unwrap();
    let same = roomy.estimate(&rgb, t, h, w).unwrap();
    assert_eq!(same.passes.chunks, vec![0..4]);
    assert_eq!(same.depth, whole.depth);
    drop(roomy);

    // one byte less: chunks of 3 overlapping by 1
    let tight = build(Some(p4.peak() - 1)).unwrap();
    let out = tight.estimate(&rgb, t, h, w).unwrap();
    assert_eq!(out.passes.chunks, vec![0..3, 1..4]);
    assert_eq!(out.passes.plan, p3);
    assert!(
        out.peak_memory < p4.peak() && out.peak_memory <= p3.peak(),
        "measured {} above the plan {} or the budget",
        out.peak_memory,
        p3.peak()
    );
    assert_eq!((out.frames, out.extrinsics_w2c.len()), (4, 4));
    let plane = h * w;
    assert_eq!(
        out.depth[..3 * plane],
        first3.depth[..],
        "the first chunk is a 3-frame pass"
    );
    assert_eq!(out.extrinsics_w2c[..3], first3.extrinsics_w2c[..]);
    assert!(out.depth.iter().all(|d| d.is_finite() && *d > 0.0));
    assert!(out.extrinsics_w2c[3].iter().flatten().all(|v| v.is_finite()));
    drop(tight);

    // streamed backbone blocks: the same depth, within their own plan
    let streamed = build_with(None, Some(WeightsMode::Streamed)).unwrap();
    assert_eq!(streamed.weights_mode(), WeightsMode::Streamed);
    let s4 = streamed.plan(4, h, w).unwrap();
    assert!(s4.weights < p4.weights, "streamed blocks are not resident");
    let so = streamed.estimate(&rgb, t, h, w).unwrap();
    assert_eq!(
        so.depth, whole.depth,
        "streamed blocks give the resident depth bit for bit"
    );
    assert!(so.peak_memory <= s4.peak(), "{} > plan {}", so.peak_memory, s4.peak());
    drop(streamed);
    // a budget below a resident 2-view pass at the largest processing size (84 x 84) picks them
    let square = build(None).unwrap().plan(2, 84, 84).unwrap();
    let auto = build_with(Some(square.peak() - 1), None).unwrap();
    assert_eq!(auto.weights_mode(), WeightsMode::Streamed);
    assert_eq!(
        build_with(Some(square.peak()), None).unwrap().weights_mode(),
        WeightsMode::Resident
    );
}

#[test]
fn budgets_below_the_smallest_use_fail_naming_the_bytes() {
    let (rgb, t, h, w) = read_frames(&case().join("frames")).unwrap();
    let free = build(None).unwrap();
    let p2 = free.plan(2, h, w).unwrap();
    drop(free);
    match build(Some(p2.weights - 1)) {
        Err(e @ GeometryError::Budget { .. }) => {
            assert!(e.to_string().contains("its weights"), "{e}")
        }
        other => panic!("expected a budget error, got {other:?}"),
    }
    let g = build(Some(p2.peak() - 1)).unwrap();
    let e = g.estimate(&rgb, t, h, w).unwrap_err();
    assert!(
        matches!(&e, GeometryError::Budget { needed, .. } if *needed == p2.peak()),
        "{e}"
    );
    assert!(e.to_string().contains("a pass of 2 views at 84x56"), "{e}");
}
