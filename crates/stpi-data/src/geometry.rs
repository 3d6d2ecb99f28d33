//! The little rigid-body algebra the readers need: 3×3 rotations, 4×4 homogeneous transforms,
//! Euler angles in DROID's convention and the rotation-vector (log) map of SPEC §3.9.
//! f64 throughout: end-effector deltas are millimetres on poses of a metre, so f32 would lose
//! a visible fraction of each step.

pub type Vec3 = [f64; 3];
/// Row-major 3×3 matrix.
pub type Mat3 = [[f64; 3]; 3];
/// Row-major 4×4 homogeneous transform.
pub type Mat4 = [[f64; 4]; 4];

pub const IDENTITY4: Mat4 = [
    [1.0, 0.0, 0.0, 0.0],
    [0.0, 1.0, 0.0, 0.0],
    [0.0, 0.0, 1.0, 0.0],
    [0.0, 0.0, 0.0, 1.0],
];

pub fn mat3_mul(a: &Mat3, b: &Mat3) -> Mat3 {
    let mut out = [[0.0; 3]; 3];
    for (i, row) in out.iter_mut().enumerate() {
        for (j, v) in row.iter_mut().enumerate() {
            *v = (0..3).map(|k| a[i][k] * b[k][j]).sum();
        }
    }
    out
}

pub fn transpose3(a: &Mat3) -> Mat3 {
    let mut out = [[0.0; 3]; 3];
    for (i, row) in out.iter_mut().enumerate() {
        for (j, v) in row.iter_mut().enumerate() {
            *v = a[j][i];
        }
    }
    out
}

pub fn mat4_mul(a: &Mat4, b: &Mat4) -> Mat4 {
    let mut out = [[0.0; 4]; 4];
    for (i, row) in out.iter_mut().enumerate() {
        for (j, v) in row.iter_mut().enumerate() {
            *v = (0..4).map(|k| a[i][k] * b[k][j]).sum();
        }
    }
    out
}

/// `m · [p, 1]`, dropping the homogeneous coordinate (the transforms here are affine).
pub fn transform_point(m: &Mat4, p: Vec3) -> Vec3 {
    let mut out = [0.0; 3];
    for (i, v) in out.iter_mut().enumerate() {
        *v = m[i][0] * p[0] + m[i][1] * p[1] + m[i][2] * p[2] + m[i][3];
    }
    out
}

/// Inverse of a rigid transform [R | t]: [Rᵀ | −Rᵀt]. Camera poses are rigid, so this avoids a
/// general 4×4 inverse and its conditioning problems.
pub fn rigid_inverse(m: &Mat4) -> Mat4 {
    let r = [
        [m[0][0], m[0][1], m[0][2]],
        [m[1][0], m[1][1], m[1][2]],
        [m[2][0], m[2][1], m[2][2]],
    ];
    let rt = transpose3(&r);
    let t = [m[0][3], m[1][3], m[2][3]];
    let mut out = IDENTITY4;
    for i in 0..3 {
        for j in 0..3 {
            out[i][j] = rt[i][j];
        }
        out[i][3] = -(0..3).map(|k| rt[i][k] * t[k]).sum::<f64>();
    }
    out
}

/// Rotation from roll/pitch/yaw as DROID writes `cartesian_position`: scipy's
/// `Rotation.from_euler("xyz", …)` (lower case = extrinsic axes, see droid/misc/transformations.py),
/// so R = Rz(yaw) · Ry(pitch) · Rx(roll).
pub fn rotation_from_extrinsic_xyz(roll: f64, pitch: f64, yaw: f64) -> Mat3 {
    let (sr, cr) = roll.sin_cos();
    let (sp, cp) = pitch.sin_cos();
    let (sy, cy) = yaw.sin_cos();
    let rx = [[1.0, 0.0, 0.0], [0.0, cr, -sr], [0.0, sr, cr]];
    let ry = [[cp, 0.0, sp], [0.0, 1.0, 0.0], [-sp, 0.0, cp]];
    let rz = [[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]];
    mat3_mul(&rz, &mat3_mul(&ry, &rx))
}

/// The rotation vector (axis · angle, angle in [0, π]) of a rotation matrix.
///
/// Near 0 the axis comes from the skew part (sin θ ≈ θ); near π the skew part vanishes, so the
/// axis is read from the symmetric part R + I = 2aaᵀ (its largest column), with the sign fixed by
/// the remaining skew part. Deltas between consecutive frames are tiny, but a 180° wrist flip in
/// a dataset must not produce NaN.
pub fn rotation_vector(r: &Mat3) -> Vec3 {
    let trace = r[0][0] + r[1][1] + r[2][2];
    let cos = ((trace - 1.0) / 2.0).clamp(-1.0, 1.0);
    let angle = cos.acos();
    let skew = [r[2][1] - r[1][2], r[0][2] - r[2][0], r[1][0] - r[0][1]];
    if angle < 1e-6 {
        // First-order: R ≈ I + [ω]×, so ω = skew / 2.
        return [skew[0] / 2.0, skew[1] / 2.0, skew[2] / 2.0];
    }
    if std::f64::consts::PI - angle > 1e-4 {
        let k = angle / (2.0 * angle.sin());
        return [skew[0] * k, skew[1] * k, skew[2] * k];
    }
    let sym = |i: usize, j: usize| (r[i][j] + r[j][i]) / 2.0 + if i == j { 1.0 } else { 0.0 };
    let col = (0..3)
        .max_by(|&a, &b| sym(a, a).total_cmp(&sym(b, b)))
        .unwrap_or(0);
    let mut axis = [sym(0, col), sym(1, col), sym(2, col)];
    let norm = axis.iter().map(|v| v * v).sum::<f64>().sqrt();
    for v in &mut axis {
        *v /= norm;
    }
    // Make the axis agree with the (small) skew part so that angles just below π keep their sign.
    if axis.iter().zip(skew).map(|(a, s)| a * s).sum::<f64>() < 0.0 {
        for v in &mut axis {
            *v = -*v;
        }
    }
    [axis[0] * angle, axis[1] * angle, axis[2] * angle]
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::{FRAC_PI_2, PI};

    /// Rodrigues' formula, the inverse of [`rotation_vector`].
    fn rotation_from_vector(w: Vec3) -> Mat3 {
        let angle = (w[0] * w[0] + w[1] * w[1] + w[2] * w[2]).sqrt();
        if angle < 1e-12 {
            return [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
        }
        let [x, y, z] = [w[0] / angle, w[1] / angle, w[2] / angle];
        let (s, c) = angle.sin_cos();
        let t = 1.0 - c;
        [
            [t * x * x + c, t * x * y - s * z, t * x * z + s * y],
            [t * x * y + s * z, t * y * y + c, t * y * z - s * x],
            [t * x * z - s * y, t * y * z + s * x, t * z * z + c],
        ]
    }

    fn close(a: &[f64], b: &[f64], tol: f64) -> bool {
        a.iter().zip(b).all(|(x, y)| (x - y).abs() < tol)
    }

    #[test]
    fn extrinsic_xyz_is_z_after_y_after_x() {
        // roll 90° then yaw 90° about the fixed axes: x̂ → x̂ (roll) → ŷ (yaw);
        // ŷ → ẑ (roll) → ẑ (yaw). Worked by hand.
        let r = rotation_from_extrinsic_xyz(FRAC_PI_2, 0.0, FRAC_PI_2);
        let col = |j: usize| [r[0][j], r[1][j], r[2][j]];
        assert!(close(&col(0), &[0.0, 1.0, 0.0], 1e-12));
        assert!(close(&col(1), &[0.0, 0.0, 1.0], 1e-12));
    }

    #[test]
    fn rotation_vector_round_trips_including_near_pi() {
        for w in [
            [0.0, 0.0, 0.0],
            [1e-8, -2e-8, 3e-9],
            [0.1, -0.2, 0.3],
            [0.0, 0.0, PI - 1e-6],
            [0.6, -0.6, 0.6].map(|v| v * (PI - 5e-5) / (3.0 * 0.36f64).sqrt()),
            [-2.0, 1.0, 0.5],
        ] {
            let back = rotation_vector(&rotation_from_vector(w));
            assert!(close(&back, &w, 1e-6), "{w:?} -> {back:?}");
        }
    }

    #[test]
    fn rigid_inverse_undoes_the_transform() {
        let r = rotation_from_extrinsic_xyz(0.3, -0.2, 1.1);
        let mut m = IDENTITY4;
        for i in 0..3 {
            m[i][..3].copy_from_slice(&r[i]);
        }
        m[0][3] = 1.0;
        m[1][3] = -2.0;
        m[2][3] = 0.5;
        let p = [0.2, 0.4, -0.7];
        let back = transform_point(&rigid_inverse(&m), transform_point(&m, p));
        assert!(close(&back, &p, 1e-12));
    }
}
