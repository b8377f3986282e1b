//! Camera maths of clip validation, in f64 with glam: rigid-transform checks, rigid
//! inversion and the w2c/c2w mix-up check.

use glam::{DMat3, DMat4, DVec3, DVec4};

/// A row-major 4x4 (as the clip stores extrinsics) as a glam matrix.
pub fn mat4(m: &[[f64; 4]; 4]) -> DMat4 {
    DMat4::from_cols_array_2d(m).transpose()
}

/// A glam matrix as row-major 4x4.
pub fn rows(m: &DMat4) -> [[f64; 4]; 4] {
    m.transpose().to_cols_array_2d()
}

/// Why `m` (row-major) is not a rigid transform (finite, last row [0, 0, 0, 1], an
/// orthonormal rotation with determinant +1 within 1e-3), or `None` if it is one.
pub fn rigid_error(m: &[[f64; 4]; 4]) -> Option<String> {
    if m.iter().flatten().any(|v| !v.is_finite()) {
        return Some("has non-finite entries".into());
    }
    let last = m[3];
    if (last[0].abs() + last[1].abs() + last[2].abs() + (last[3] - 1.0).abs()) > 1e-6 {
        return Some(format!("last row is {last:?}, expected [0, 0, 0, 1]"));
    }
    let r = DMat3::from_mat4(mat4(m));
    let gram = r * r.transpose() - DMat3::IDENTITY;
    let worst = gram.to_cols_array().iter().fold(0f64, |a, v| a.max(v.abs()));
    let det = r.determinant();
    if worst > 1e-3 || det < 0.0 {
        return Some(format!(
            "rotation is not orthonormal (R R^T deviates by {worst:.2e}, det {det:.3})"
        ));
    }
    None
}

/// The inverse of a rigid transform [R | t]: [R^T | -R^T t].
pub fn invert_rigid(m: &DMat4) -> DMat4 {
    let rt = DMat3::from_mat4(*m).transpose();
    let t = -(rt * m.w_axis.truncate());
    DMat4::from_cols(
        rt.x_axis.extend(0.0),
        rt.y_axis.extend(0.0),
        rt.z_axis.extend(0.0),
        t.extend(1.0),
    )
}

/// Median relative depth error of frame `j`'s points re-projected into frame 0 when mapped
/// with `m` (frame-j camera to frame-0 camera), over a pixel grid; `None` if too few land.
fn reprojection_error(depth: &[f32], m: &DMat4, j: usize, k: [f64; 4], h: usize, w: usize) -> Option<f64> {
    let [fx, fy, cx, cy] = k;
    let step = (h.min(w) / 16).max(1);
    let mut errs = Vec::new();
    for v in (0..h).step_by(step) {
        for u in (0..w).step_by(step) {
            let z = depth[(j * h + v) * w + u] as f64;
            if !(z.is_finite() && z > 0.0) {
                continue;
            }
            let p = DVec3::new((u as f64 - cx) / fx * z, (v as f64 - cy) / fy * z, z);
            let q = (*m * DVec4::from((p, 1.0))).truncate();
            if q.z <= 1e-6 {
                continue;
            }
            let (pu, pv) = (fx * q.x / q.z + cx, fy * q.y / q.z + cy);
            if pu < 0.0 || pv < 0.0 || pu >= w as f64 || pv >= h as f64 {
                continue;
            }
            let z0 = depth[pv as usize * w + pu as usize] as f64;
            if z0.is_finite() && z0 > 0.0 {
                errs.push((q.z - z0).abs() / z0);
            }
        }
    }
    if errs.len() < 8 {
        return None;
    }
    errs.sort_by(f64::total_cmp);
    Some(errs[errs.len() / 2])
}

/// Detect a likely w2c/c2w mix-up: with the right convention the depth of a later frame,
/// moved into frame 0's camera, agrees with frame 0's depth (static parts of the scene).
pub fn convention_check(
    depth: &[f32],
    w2c: &[[[f64; 4]; 4]],
    k: [f64; 4],
    t: usize,
    h: usize,
    w: usize,
) -> Option<String> {
    if t < 2 {
        return None;
    }
    let j = (t / 2).max(1);
    let (m0, mj) = (mat4(&w2c[0]), mat4(&w2c[j]));
    let as_given = m0 * invert_rigid(&mj);
    let flipped = invert_rigid(&m0) * mj;
    let (a, b) = (
        reprojection_error(depth, &as_given, j, k, h, w)?,
        reprojection_error(depth, &flipped, j, k, h, w)?,
    );
    (b < 0.5 * a && a > 0.02).then(|| {
        format!(
            "frame {j}'s depth agrees with frame 0 far better with the extrinsics inverted (median depth error {:.1}% vs {:.1}%): they are probably camera-to-world; pass the c2w convention",
            100.0 * b,
            100.0 * a
        )
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rigid_inverse_is_exact_for_a_rotation_and_translation() {
        let (s, c) = (0.6f64, 0.8f64);
        let m = [
            [c, -s, 0.0, 1.5],
            [s, c, 0.0, -2.0],
            [0.0, 0.0, 1.0, 0.25],
            [0.0, 0.0, 0.0, 1.0],
        ];
        assert!(rigid_error(&m).is_none());
        let inv = rows(&invert_rigid(&mat4(&m)));
        // R^T and -R^T t, element by element as the row-major formula gives them.
        for i in 0..3 {
            for j in 0..3 {
                assert_eq!(inv[i][j], m[j][i]);
            }
            let t: f64 = -(m[0][i] * m[0][3] + m[1][i] * m[1][3] + m[2][i] * m[2][3]);
            assert_eq!(inv[i][3], t);
        }
        assert_eq!(inv[3], [0.0, 0.0, 0.0, 1.0]);
        let id = rows(&(mat4(&m) * mat4(&inv)));
        for (i, row) in id.iter().enumerate() {
            for (j, v) in row.iter().enumerate() {
                assert!((v - if i == j { 1.0 } else { 0.0 }).abs() < 1e-12, "{id:?}");
            }
        }
    }

    #[test]
    fn non_rigid_matrices_are_named() {
        let mut m = [
            [1.0, 0.0, 0.0, 0.0],
            [0.0, 1.0, 0.0, 0.0],
            [0.0, 0.0, 1.0, 0.0],
            [0.0, 0.0, 0.0, 1.0],
        ];
        m[2][2] = -1.0;
        assert!(rigid_error(&m).unwrap().contains("det -1.000"));
        m[2][2] = 2.0;
        assert!(rigid_error(&m).unwrap().contains("not orthonormal"));
        m[2][2] = 1.0;
        m[3][0] = 0.5;
        assert!(rigid_error(&m).unwrap().contains("last row"));
    }
}
