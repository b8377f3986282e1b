//! Chunked DA3 geometry (tc3r_track::da3_chunks): the windows, the Sim(3) fit on exact and
//! down-weighted points, and the merge of chunks given in other worlds back into the first
//! chunk's (cameras and depth recovered within f32 rounding).

use glam::{DMat3, DQuat, DVec3};
use tc3r_model::da3::{Camera, Da3Output};
use tc3r_track::da3_chunks::{chunk_ranges, default_overlap, fit_sim3, merge, move_camera, ChunkError, Sim3};

struct Rng(u64);
impl Rng {
    fn next(&mut self) -> f64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        (self.0 >> 11) as f64 / (1u64 << 53) as f64
    }
    fn vec(&mut self, s: f64) -> DVec3 {
        DVec3::new(self.next() - 0.5, self.next() - 0.5, self.next() - 0.5) * 2.0 * s
    }
    fn rot(&mut self) -> DMat3 {
        let q = DQuat::from_xyzw(
            self.next() - 0.5,
            self.next() - 0.5,
            self.next() - 0.5,
            self.next() - 0.5,
        );
        DMat3::from_quat(q.normalize())
    }
}

#[test]
fn windows_cover_every_frame_with_their_overlap() {
    assert_eq!(chunk_ranges(10, 4, 1).unwrap(), vec![0..4, 3..7, 6..10]);
    assert_eq!(chunk_ranges(10, 4, 2).unwrap(), vec![0..4, 2..6, 4..8, 6..10]);
    // the last window ends at the last frame, overlapping more
    assert_eq!(chunk_ranges(9, 4, 1).unwrap(), vec![0..4, 3..7, 5..9]);
    assert_eq!(chunk_ranges(5, 8, 2).unwrap(), vec![0..5]);
    for (v, o) in [(1, 0), (4, 4), (4, 0), (3, 5)] {
        assert_eq!(chunk_ranges(10, v, o), Err(ChunkError::Size { views: v, overlap: o }));
    }
    assert_eq!(default_overlap(2), 1);
    assert_eq!(default_overlap(16), 4);
}

#[test]
fn sim3_fit_recovers_a_similarity() {
    let mut r = Rng(0x5eed);
    for case in 0..20 {
        let truth = Sim3 {
            scale: 0.2 + 3.0 * r.next(),
            rotation: r.rot(),
            translation: r.vec(5.0),
        };
        let src: Vec<DVec3> = (0..50).map(|_| r.vec(2.0)).collect();
        let mut dst: Vec<DVec3> = src.iter().map(|&p| truth.apply(p)).collect();
        let mut w = vec![1.0; src.len()];
        // outliers weighted out
        for i in 0..5 {
            dst[i] += r.vec(10.0);
            w[i] = 0.0;
        }
        let got = fit_sim3(&src, &dst, &w).unwrap();
        assert!(
            (got.scale - truth.scale).abs() < 1e-9 * truth.scale,
            "case {case}: scale {got:?} vs {truth:?}"
        );
        let dr = (got.rotation - truth.rotation)
            .to_cols_array()
            .iter()
            .fold(0f64, |m, x| m.max(x.abs()));
        assert!(dr < 1e-9, "case {case}: rotation off by {dr}");
        assert!(
            (got.translation - truth.translation).length() < 1e-8,
            "case {case}: translation"
        );
    }
    // coincident points or no weight: no fit
    assert!(fit_sim3(&[DVec3::ONE; 4], &[DVec3::ZERO; 4], &[1.0; 4]).is_none());
    assert!(fit_sim3(&[DVec3::X, DVec3::Y], &[DVec3::X, DVec3::Y], &[0.0; 2]).is_none());
}

fn camera(r: DMat3, t: DVec3, f: f32, (h, w): (usize, usize)) -> Camera {
    let mut e = [[0f32; 4]; 3];
    for (row, er) in e.iter_mut().enumerate() {
        *er = [
            r.col(0)[row] as f32,
            r.col(1)[row] as f32,
            r.col(2)[row] as f32,
            t[row] as f32,
        ];
    }
    Camera {
        extrinsics: e,
        intrinsics: [[f, 0.0, w as f32 / 2.0], [0.0, f, h as f32 / 2.0], [0.0, 0.0, 1.0]],
    }
}

fn output(cams: Vec<Camera>, depth: Vec<f32>, conf: Vec<f32>, (h, w): (usize, usize)) -> Da3Output {
    Da3Output {
        views: cams.len(),
        height: h,
        width: w,
        depth,
        depth_conf: Some(conf),
        sky: None,
        cameras: Some(cams),
        rays: None,
        ref_view: Some(0),
        sky_depth: None,
        nested: None,
        stages: Default::default(),
    }
}

#[test]
fn merged_chunks_recover_one_world() {
    let (h, w, frames) = (12, 16, 7);
    let mut r = Rng(2026);
    let cams: Vec<Camera> = (0..frames).map(|_| camera(r.rot(), r.vec(1.0), 14.0, (h, w))).collect();
    let depth: Vec<f32> = (0..frames * h * w).map(|_| (1.0 + 4.0 * r.next()) as f32).collect();
    let conf: Vec<f32> = (0..frames * h * w).map(|_| (1.0 + r.next()) as f32).collect();
    let ranges = chunk_ranges(frames, 4, 2).unwrap();
    assert_eq!(ranges, vec![0..4, 2..6, 3..7]);
    let plane = h * w;
    let mut parts = Vec::new();
    for (i, rg) in ranges.iter().enumerate() {
        // every chunk after the first in a world of its own, at a scale of its own
        let g = if i == 0 {
            Sim3::IDENTITY
        } else {
            Sim3 {
                scale: 0.5 + r.next(),
                rotation: r.rot(),
                translation: r.vec(3.0),
            }
        };
        let c: Vec<Camera> = cams[rg.clone()].iter().map(|c| move_camera(c, &g)).collect();
        let d: Vec<f32> = depth[rg.start * plane..rg.end * plane]
            .iter()
            .map(|z| z * g.scale as f32)
            .collect();
        parts.push((
            rg.clone(),
            output(c, d, conf[rg.start * plane..rg.end * plane].to_vec(), (h, w)),
        ));
    }
    let (m, sims) = merge(parts, frames).unwrap();
    assert_eq!((m.views, sims.len()), (frames, 3));
    let rel = m
        .depth
        .iter()
        .zip(&depth)
        .fold(0f32, |a, (x, y)| a.max((x - y).abs() / y));
    assert!(rel < 1e-4, "depth recovered within {rel}");
    for (t, (a, b)) in m.cameras.unwrap().iter().zip(&cams).enumerate() {
        for row in 0..3 {
            for col in 0..4 {
                let d = (a.extrinsics[row][col] - b.extrinsics[row][col]).abs();
                assert!(d < 1e-4, "frame {t}: extrinsics [{row}][{col}] off by {d}");
            }
        }
        assert_eq!(a.intrinsics, b.intrinsics);
    }
    assert_eq!(m.depth_conf.unwrap(), conf);
}

#[test]
fn merge_refuses_chunks_that_do_not_tile() {
    let (h, w) = (4, 4);
    let one = |n: usize| {
        output(
            vec![camera(DMat3::IDENTITY, DVec3::ZERO, 4.0, (h, w)); n],
            vec![1.0; n * 16],
            vec![1.0; n * 16],
            (h, w),
        )
    };
    assert!(matches!(
        merge(vec![(0..2, one(2)), (2..4, one(2))], 4),
        Err(ChunkError::Layout(_))
    ));
    assert!(matches!(merge(vec![(0..3, one(3))], 4), Err(ChunkError::Layout(_))));
    let mut mono = one(3);
    mono.cameras = None;
    assert_eq!(
        merge(vec![(0..3, mono)], 3).unwrap_err(),
        ChunkError::NoCameras { chunk: 0 }
    );
    let mut bad = one(3);
    bad.depth = vec![f32::NAN; 48];
    assert!(matches!(
        merge(vec![(0..3, one(3)), (1..4, bad)], 4),
        Err(ChunkError::Degenerate { chunk: 1, .. })
    ));
}
