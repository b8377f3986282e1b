//! The alignments of the metric sweep: closed-form Sim(3) (Umeyama, with its 3x3 SVD),
//! RANSAC Sim(3), and the TAPVid-3D median scaling.

use super::TrackSet;

/// A similarity transform `x -> scale * rotation * x + translation`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sim3 {
    pub scale: f64,
    /// Row-major 3x3.
    pub rotation: [[f64; 3]; 3],
    pub translation: [f64; 3],
}

impl Sim3 {
    pub const IDENTITY: Sim3 = Sim3 {
        scale: 1.0,
        rotation: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
        translation: [0.0; 3],
    };
    pub fn apply(&self, p: [f64; 3]) -> [f64; 3] {
        let r = &self.rotation;
        let mut o = [0.0; 3];
        for (i, oi) in o.iter_mut().enumerate() {
            *oi = self.scale * (r[i][0] * p[0] + r[i][1] * p[1] + r[i][2] * p[2]) + self.translation[i];
        }
        o
    }
}

/// TAPVid-3D median scaling over points visible in both GT and prediction.
/// Norms are `sqrt(max(x² + y² + z², 1e-12))` with NaN kept NaN (`np.maximum`
/// propagates it) and then skipped, as numpy's `nanmedian` does, each array separately.
/// With no point visible in both (or no finite norm) the scale is undefined: NaN, as the
/// reference's median of nothing, so no prediction is within any threshold
/// (`pts_within` = 0, as in the reference); a warning says so.
pub(super) fn median_scale(
    input: &TrackSet<'_>,
    pred_visible: &[bool],
    suffix: &str,
    warnings: &mut Vec<String>,
) -> Sim3 {
    let norm = |a: &[f64], i: usize| {
        let sq = a[3 * i] * a[3 * i] + a[3 * i + 1] * a[3 * i + 1] + a[3 * i + 2] * a[3 * i + 2];
        // f64::max would turn NaN into 1e-12: keep NaN so that it is skipped below.
        if sq.is_nan() {
            f64::NAN
        } else {
            sq.max(1e-12).sqrt()
        }
    };
    let mut g = Vec::new();
    let mut p = Vec::new();
    for (i, &pv) in pred_visible.iter().enumerate() {
        if input.gt_visible[i] && pv {
            let (gn, pn) = (norm(input.gt_tracks, i), norm(input.pred_tracks, i));
            // nanmedian: NaNs are skipped (each array separately, as numpy does)
            if !gn.is_nan() {
                g.push(gn);
            }
            if !pn.is_nan() {
                p.push(pn);
            }
        }
    }
    let scale = match (median(&mut g), median(&mut p)) {
        (Some(a), Some(b)) if b > 0.0 && (a / b).is_finite() => a / b,
        _ => {
            warnings.push(format!(
                "median scaling{suffix}: no point visible in both GT and prediction; the scale is undefined (NaN), so pts_within and jaccard are 0"
            ));
            f64::NAN
        }
    };
    Sim3 {
        scale,
        ..Sim3::IDENTITY
    }
}

/// numpy's median (mean of the two middle values for an even count).
fn median(v: &mut [f64]) -> Option<f64> {
    if v.is_empty() {
        return None;
    }
    v.sort_by(|a, b| a.total_cmp(b));
    let m = v.len() / 2;
    Some(if v.len() % 2 == 1 {
        v[m]
    } else {
        0.5 * (v[m - 1] + v[m])
    })
}

// ---------------------------------------------------------------- Sim(3)

type M3 = [[f64; 3]; 3];

fn det3(m: &M3) -> f64 {
    m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1]) - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
        + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0])
}

fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

fn normalize(a: [f64; 3]) -> [f64; 3] {
    let l = dot(a, a).sqrt();
    [a[0] / l, a[1] / l, a[2] / l]
}

/// SVD of a 3x3 matrix by one-sided Jacobi (Hestenes): `a = u * diag(s) * v^T`,
/// singular values descending, `u` and `v` orthogonal (columns stored as
/// `u[row][col]`). Accurate to a few ulps of the largest singular value.
pub fn svd3(a: &M3) -> (M3, [f64; 3], M3) {
    let mut w = *a; // columns get orthogonalized
    let mut v: M3 = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
    for _sweep in 0..64 {
        let mut rotated = false;
        for (p, q) in [(0usize, 1usize), (0, 2), (1, 2)] {
            let (mut alpha, mut beta, mut gamma) = (0.0, 0.0, 0.0);
            for row in &w {
                alpha += row[p] * row[p];
                beta += row[q] * row[q];
                gamma += row[p] * row[q];
            }
            if gamma == 0.0 || gamma.abs() <= 1e-15 * (alpha * beta).sqrt() {
                continue;
            }
            rotated = true;
            let zeta = (beta - alpha) / (2.0 * gamma);
            let t = zeta.signum() / (zeta.abs() + (1.0 + zeta * zeta).sqrt());
            let c = 1.0 / (1.0 + t * t).sqrt();
            let s = c * t;
            for m in [&mut w, &mut v] {
                for row in m.iter_mut() {
                    let (x, y) = (row[p], row[q]);
                    row[p] = c * x - s * y;
                    row[q] = s * x + c * y;
                }
            }
        }
        if !rotated {
            break;
        }
    }
    let col = |m: &M3, j: usize| [m[0][j], m[1][j], m[2][j]];
    let mut sv: [f64; 3] = [0, 1, 2].map(|j| dot(col(&w, j), col(&w, j)).sqrt());
    // sort descending, permuting columns of w and v together
    let mut order = [0usize, 1, 2];
    order.sort_by(|&i, &j| sv[j].total_cmp(&sv[i]));
    let perm = |m: &M3| -> M3 {
        let mut o = [[0.0; 3]; 3];
        for (r, row) in o.iter_mut().enumerate() {
            for (k, &j) in order.iter().enumerate() {
                row[k] = m[r][j];
            }
        }
        o
    };
    let (w, v) = (perm(&w), perm(&v));
    sv = order.map(|j| sv[j]);
    // u columns: normalized w columns; complete rank-deficient ones orthonormally
    let tiny = sv[0] * 1e-13;
    let mut u_cols: [[f64; 3]; 3] = [[0.0; 3]; 3];
    let mut have = 0;
    for j in 0..3 {
        if sv[j] > tiny && sv[j] > 0.0 {
            u_cols[j] = normalize(col(&w, j));
            have = j + 1;
        } else {
            break;
        }
    }
    if have == 0 {
        u_cols[0] = [1.0, 0.0, 0.0];
        have = 1;
    }
    if have == 1 {
        // any unit vector orthogonal to u0
        let u0 = u_cols[0];
        let e = if u0[0].abs() < 0.6 {
            [1.0, 0.0, 0.0]
        } else if u0[1].abs() < 0.6 {
            [0.0, 1.0, 0.0]
        } else {
            [0.0, 0.0, 1.0]
        };
        u_cols[1] = normalize(cross(u0, e));
        have = 2;
    }
    if have == 2 {
        u_cols[2] = cross(u_cols[0], u_cols[1]);
    }
    let mut u = [[0.0; 3]; 3];
    for (j, c) in u_cols.iter().enumerate() {
        for r in 0..3 {
            u[r][j] = c[r];
        }
    }
    (u, sv, v)
}

/// Closed-form Sim(3) (Umeyama) mapping `src` onto `dst`, with fallbacks for
/// degenerate sets (see the module docs).
pub fn fit_sim3(src: &[[f64; 3]], dst: &[[f64; 3]], warnings: &mut Vec<String>) -> Sim3 {
    let n = src.len().min(dst.len());
    if n == 0 {
        warnings.push("alignment: no usable point (GT-visible with finite values); identity used".into());
        return Sim3::IDENTITY;
    }
    let mean = |p: &[[f64; 3]]| {
        let mut m = [0.0; 3];
        for q in &p[..n] {
            for k in 0..3 {
                m[k] += q[k];
            }
        }
        m.map(|x| x / n as f64)
    };
    let (ms, md) = (mean(src), mean(dst));
    let translation_only = |warnings: &mut Vec<String>, why: &str| {
        warnings.push(format!("alignment: {why}; translation-only alignment used"));
        Sim3 {
            translation: [md[0] - ms[0], md[1] - ms[1], md[2] - ms[2]],
            ..Sim3::IDENTITY
        }
    };
    if n < 3 {
        return translation_only(warnings, &format!("only {n} usable point(s) (< 3)"));
    }
    // H = sum (s - ms)(d - md)^T, var = sum |s - ms|^2
    let mut h = [[0.0; 3]; 3];
    let mut var = 0.0;
    for (s, d) in src[..n].iter().zip(&dst[..n]) {
        let a = [s[0] - ms[0], s[1] - ms[1], s[2] - ms[2]];
        let b = [d[0] - md[0], d[1] - md[1], d[2] - md[2]];
        for i in 0..3 {
            var += a[i] * a[i];
            for j in 0..3 {
                h[i][j] += a[i] * b[j];
            }
        }
    }
    if var <= 1e-24 * n as f64 {
        return translation_only(warnings, "all predicted points coincide (zero variance)");
    }
    let (u, sv, mut v) = svd3(&h);
    if sv[1] <= 1e-12 * sv[0] {
        warnings.push(
            "alignment: points are collinear (or the GT is a single point); the rotation about their line is arbitrary"
                .into(),
        );
    }
    // R = V U^T; reflection fix: flip V's last column, and the last singular value's sign
    let vut = |v: &M3| {
        let mut r = [[0.0; 3]; 3];
        for i in 0..3 {
            for j in 0..3 {
                r[i][j] = (0..3).map(|k| v[i][k] * u[j][k]).sum();
            }
        }
        r
    };
    let mut r = vut(&v);
    let mut d = 1.0;
    if det3(&r) < 0.0 {
        for row in v.iter_mut() {
            row[2] = -row[2];
        }
        r = vut(&v);
        d = -1.0;
    }
    let scale = (sv[0] + sv[1] + d * sv[2]) / (var + 1e-12);
    let rs = Sim3 {
        scale,
        rotation: r,
        translation: [0.0; 3],
    }
    .apply(ms);
    Sim3 {
        scale,
        rotation: r,
        translation: [md[0] - rs[0], md[1] - rs[1], md[2] - rs[2]],
    }
}

/// SplitMix64: a small, well-mixed, seedable generator.
struct SplitMix64(u64);

impl SplitMix64 {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    }
    /// Uniform in 0..n (n > 0), by rejection.
    fn below(&mut self, n: usize) -> usize {
        let n = n as u64;
        let zone = u64::MAX - u64::MAX % n;
        loop {
            let x = self.next();
            if x < zone {
                return (x % n) as usize;
            }
        }
    }
}

/// RANSAC Sim(3): random 3-point closed-form fits, most inliers
/// (`distance < inlier_threshold`) wins, then a refit on its inliers (if >= 3).
pub fn fit_sim3_ransac(
    src: &[[f64; 3]],
    dst: &[[f64; 3]],
    iterations: usize,
    inlier_threshold: f64,
    seed: u64,
    warnings: &mut Vec<String>,
) -> Sim3 {
    let n = src.len().min(dst.len());
    if n < 3 {
        return fit_sim3(src, dst, warnings);
    }
    let mut rng = SplitMix64(seed);
    let thr_sq = inlier_threshold * inlier_threshold;
    let mut best: Option<(usize, Sim3, Vec<bool>)> = None;
    let mut scratch = Vec::new();
    for _ in 0..iterations {
        let i = rng.below(n);
        let mut j = rng.below(n - 1);
        if j >= i {
            j += 1;
        }
        let mut k = rng.below(n - 2);
        let (lo, hi) = if i < j { (i, j) } else { (j, i) };
        if k >= lo {
            k += 1;
        }
        if k >= hi {
            k += 1;
        }
        let s = [src[i], src[j], src[k]];
        let d = [dst[i], dst[j], dst[k]];
        scratch.clear();
        let m = fit_sim3(&s, &d, &mut scratch);
        if !scratch.is_empty() || !m.scale.is_finite() {
            continue; // degenerate sample
        }
        let mask: Vec<bool> = src[..n]
            .iter()
            .zip(&dst[..n])
            .map(|(p, q)| {
                let a = m.apply(*p);
                (0..3).map(|c| (a[c] - q[c]) * (a[c] - q[c])).sum::<f64>() < thr_sq
            })
            .collect();
        let count = mask.iter().filter(|&&b| b).count();
        let better = match &best {
            None => true,
            Some((c, _, _)) => count > *c,
        };
        if better {
            best = Some((count, m, mask));
        }
    }
    match best {
        None => {
            warnings.push("RANSAC: every sample was degenerate; closed-form fit on all points used".into());
            fit_sim3(src, dst, warnings)
        }
        Some((count, m, mask)) => {
            if count >= 3 {
                let (s, d): (Vec<_>, Vec<_>) = src[..n]
                    .iter()
                    .zip(&dst[..n])
                    .zip(&mask)
                    .filter(|(_, &b)| b)
                    .map(|((a, b), _)| (*a, *b))
                    .unzip();
                fit_sim3(&s, &d, warnings)
            } else {
                warnings.push(format!("RANSAC: best model has only {count} inlier(s); not refitted"));
                m
            }
        }
    }
}

#[cfg(test)]
#[allow(clippy::needless_range_loop)]
mod tests {
    use super::*;

    fn matmul(a: &M3, b: &M3) -> M3 {
        let mut o = [[0.0; 3]; 3];
        for i in 0..3 {
            for j in 0..3 {
                o[i][j] = (0..3).map(|k| a[i][k] * b[k][j]).sum();
            }
        }
        o
    }

    #[test]
    fn svd_reconstructs() {
        let cases: [M3; 4] = [
            [[1.0, 2.0, 3.0], [4.0, 5.0, 6.0], [7.0, 8.0, 10.0]],
            [[1.0, 2.0, 3.0], [2.0, 4.0, 6.0], [0.0, 0.0, 0.0]], // rank 1
            [[0.0; 3]; 3],
            [[3.0, 0.0, 0.0], [0.0, -2.0, 0.0], [0.0, 0.0, 1e-9]],
        ];
        for a in cases {
            let (u, s, v) = svd3(&a);
            let mut us = u;
            for row in us.iter_mut() {
                for j in 0..3 {
                    row[j] *= s[j];
                }
            }
            let mut vt = [[0.0; 3]; 3];
            for i in 0..3 {
                for j in 0..3 {
                    vt[i][j] = v[j][i];
                }
            }
            let r = matmul(&us, &vt);
            for i in 0..3 {
                for j in 0..3 {
                    assert!((r[i][j] - a[i][j]).abs() < 1e-12, "{a:?} -> {r:?}");
                }
            }
            assert!(s[0] >= s[1] && s[1] >= s[2] && s[2] >= 0.0);
            let utu = matmul(
                &{
                    let mut t = [[0.0; 3]; 3];
                    for i in 0..3 {
                        for j in 0..3 {
                            t[i][j] = u[j][i];
                        }
                    }
                    t
                },
                &u,
            );
            for i in 0..3 {
                for j in 0..3 {
                    let e = if i == j { 1.0 } else { 0.0 };
                    assert!((utu[i][j] - e).abs() < 1e-12);
                }
            }
        }
    }

    #[test]
    fn sim3_recovers_transform_and_handles_reflection() {
        let (c, s) = (0.6f64.cos(), 0.6f64.sin());
        let truth = Sim3 {
            scale: 2.5,
            rotation: [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]],
            translation: [1.0, -2.0, 0.5],
        };
        let src: Vec<[f64; 3]> = (0..20)
            .map(|i| {
                let x = i as f64;
                [x.sin(), (1.7 * x).cos(), 0.3 * x - 2.0]
            })
            .collect();
        let dst: Vec<[f64; 3]> = src.iter().map(|p| truth.apply(*p)).collect();
        let mut w = Vec::new();
        let fit = fit_sim3(&src, &dst, &mut w);
        assert!(w.is_empty());
        assert!((fit.scale - 2.5).abs() < 1e-9);
        for (p, q) in src.iter().zip(&dst) {
            let a = fit.apply(*p);
            for k in 0..3 {
                assert!((a[k] - q[k]).abs() < 1e-9);
            }
        }
        // mirrored target: result must still be a rotation
        let mirrored: Vec<[f64; 3]> = dst.iter().map(|q| [q[0], q[1], -q[2]]).collect();
        let fit = fit_sim3(&src, &mirrored, &mut w);
        assert!((det3(&fit.rotation) - 1.0).abs() < 1e-9);
    }

    #[test]
    fn ransac_ignores_outliers_and_is_deterministic() {
        let truth = Sim3 {
            scale: 0.7,
            translation: [0.2, 0.0, -1.0],
            ..Sim3::IDENTITY
        };
        let mut src: Vec<[f64; 3]> = (0..50)
            .map(|i| {
                let x = i as f64;
                [(0.3 * x).sin(), (0.7 * x).cos(), 0.05 * x]
            })
            .collect();
        let mut dst: Vec<[f64; 3]> = src.iter().map(|p| truth.apply(*p)).collect();
        for i in 0..10 {
            dst[i * 5] = [10.0 + i as f64, -5.0, 3.0];
        }
        src.push([0.0; 3]);
        dst.push(truth.apply([0.0; 3]));
        let mut w = Vec::new();
        let a = fit_sim3_ransac(&src, &dst, 200, 0.05, 7, &mut w);
        let b = fit_sim3_ransac(&src, &dst, 200, 0.05, 7, &mut w);
        assert_eq!(a, b);
        assert!((a.scale - 0.7).abs() < 1e-9, "{a:?}");
        let plain = fit_sim3(&src, &dst, &mut w);
        assert!((plain.scale - 0.7).abs() > 1e-3);
    }
}
