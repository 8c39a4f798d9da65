//! Small rigid-body helpers for the evaluator, written to follow evo's and the TUM RGB-D
//! scripts' arithmetic (4×4 matrices from quaternions, rigid inverses, products), so that our
//! numbers agree with theirs to rounding.

// Fixed-size matrix code reads best as explicit index loops.
#![allow(clippy::needless_range_loop)]

/// A 3-vector (metres).
pub type Vec3 = [f64; 3];
/// A 3×3 matrix, row-major.
pub type Mat3 = [[f64; 3]; 3];

/// A rigid transform `p ↦ R p + t` (a TUM pose is `world_from_camera`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Pose {
    /// `R`, row-major.
    pub rotation: Mat3,
    /// `t`, metres.
    pub translation: Vec3,
}

/// Below this squared norm a quaternion counts as zero (evo's `transformations._EPS`, 4·ε).
pub(crate) const QUAT_EPS: f64 = f64::EPSILON * 4.0;

impl Pose {
    /// The identity.
    pub const IDENTITY: Pose = Pose {
        rotation: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
        translation: [0.0; 3],
    };

    /// From a position and a Hamilton quaternion `[qx, qy, qz, qw]` of any non-zero norm,
    /// normalised as evo's `quaternion_matrix` does (scale by `sqrt(2/|q|²)`, then the outer
    /// product). A quaternion of squared norm below 4ε gives the identity rotation, as in evo.
    pub fn from_tum(position: Vec3, quat_xyzw: [f64; 4]) -> Pose {
        Pose {
            rotation: quat_to_matrix(quat_xyzw),
            translation: position,
        }
    }

    /// The inverse `(Rᵀ, −Rᵀ t)`.
    pub fn inverse(&self) -> Pose {
        let rt = transpose(&self.rotation);
        let t = mat_vec(&rt, self.translation);
        Pose {
            rotation: rt,
            translation: [-t[0], -t[1], -t[2]],
        }
    }

    /// `self · rhs` (apply `rhs` first).
    pub fn compose(&self, rhs: &Pose) -> Pose {
        let r = mat_mul(&self.rotation, &rhs.rotation);
        let rt = mat_vec(&self.rotation, rhs.translation);
        Pose {
            rotation: r,
            translation: [
                rt[0] + self.translation[0],
                rt[1] + self.translation[1],
                rt[2] + self.translation[2],
            ],
        }
    }

    /// `self⁻¹ · rhs`: the pose of `rhs` seen from `self` (evo's `relative_se3`, the TUM
    /// scripts' `ominus`).
    pub fn relative_to(&self, rhs: &Pose) -> Pose {
        self.inverse().compose(rhs)
    }

    /// Maps a point: `R p + t`.
    pub fn act(&self, p: Vec3) -> Vec3 {
        let r = mat_vec(&self.rotation, p);
        [
            r[0] + self.translation[0],
            r[1] + self.translation[1],
            r[2] + self.translation[2],
        ]
    }

    /// The rotation angle in radians, in `[0, π]`, computed through a quaternion as scipy's
    /// `Rotation.from_matrix(R).magnitude()` does (what evo's `so3_log_angle` calls): precise
    /// near zero, unlike `acos((tr R − 1)/2)`.
    pub fn rotation_angle(&self) -> f64 {
        rotation_angle(&self.rotation)
    }

    /// The rotation angle as the TUM RGB-D scripts compute it:
    /// `acos(clamp((tr R − 1)/2, −1, 1))` (radians).
    pub fn rotation_angle_acos(&self) -> f64 {
        let r = &self.rotation;
        let c = (r[0][0] + r[1][1] + r[2][2] - 1.0) / 2.0;
        c.clamp(-1.0, 1.0).acos()
    }

    /// The unit quaternion `[qx, qy, qz, qw]` of the rotation, with `qw ≥ 0`.
    pub fn quat_xyzw(&self) -> [f64; 4] {
        matrix_to_quat(&self.rotation)
    }
}

/// evo's `transformations.quaternion_matrix` on `[w, x, y, z]`, in the same operation order.
pub(crate) fn quat_to_matrix(q_xyzw: [f64; 4]) -> Mat3 {
    let q = [q_xyzw[3], q_xyzw[0], q_xyzw[1], q_xyzw[2]]; // w x y z
    let n = q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3];
    if n < QUAT_EPS {
        return Pose::IDENTITY.rotation;
    }
    let s = (2.0 / n).sqrt();
    let q = [q[0] * s, q[1] * s, q[2] * s, q[3] * s];
    let o = |i: usize, j: usize| q[i] * q[j];
    [
        [
            1.0 - o(2, 2) - o(3, 3),
            o(1, 2) - o(3, 0),
            o(1, 3) + o(2, 0),
        ],
        [
            o(1, 2) + o(3, 0),
            1.0 - o(1, 1) - o(3, 3),
            o(2, 3) - o(1, 0),
        ],
        [
            o(1, 3) - o(2, 0),
            o(2, 3) + o(1, 0),
            1.0 - o(1, 1) - o(2, 2),
        ],
    ]
}

/// A quaternion `[x, y, z, w]` (unit, `w ≥ 0`) from a rotation matrix, choosing the best-
/// conditioned of the four formulas (largest of `tr R` and the diagonal), as scipy does.
pub(crate) fn matrix_to_quat(m: &Mat3) -> [f64; 4] {
    let tr = m[0][0] + m[1][1] + m[2][2];
    let decision = [m[0][0], m[1][1], m[2][2], tr];
    let mut choice = 0;
    for k in 1..4 {
        if decision[k] > decision[choice] {
            choice = k;
        }
    }
    let mut q = [0.0; 4];
    if choice == 3 {
        q[0] = m[2][1] - m[1][2];
        q[1] = m[0][2] - m[2][0];
        q[2] = m[1][0] - m[0][1];
        q[3] = 1.0 + tr;
    } else {
        let i = choice;
        let j = (i + 1) % 3;
        let k = (j + 1) % 3;
        q[i] = 1.0 - tr + 2.0 * m[i][i];
        q[j] = m[j][i] + m[i][j];
        q[k] = m[k][i] + m[i][k];
        q[3] = m[k][j] - m[j][k];
    }
    let n = (q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]).sqrt();
    let sign = if q[3] < 0.0 { -1.0 } else { 1.0 };
    [
        sign * q[0] / n,
        sign * q[1] / n,
        sign * q[2] / n,
        sign * q[3] / n,
    ]
}

/// The rotation angle (rad, `[0, π]`) via the quaternion: `2·atan2(|q_v|, q_w)`.
pub(crate) fn rotation_angle(m: &Mat3) -> f64 {
    let q = matrix_to_quat(m);
    let v = (q[0] * q[0] + q[1] * q[1] + q[2] * q[2]).sqrt();
    2.0 * v.atan2(q[3])
}

pub(crate) fn transpose(m: &Mat3) -> Mat3 {
    let mut out = [[0.0; 3]; 3];
    for i in 0..3 {
        for j in 0..3 {
            out[i][j] = m[j][i];
        }
    }
    out
}

pub(crate) fn mat_mul(a: &Mat3, b: &Mat3) -> Mat3 {
    let mut out = [[0.0; 3]; 3];
    for i in 0..3 {
        for j in 0..3 {
            out[i][j] = a[i][0] * b[0][j] + a[i][1] * b[1][j] + a[i][2] * b[2][j];
        }
    }
    out
}

pub(crate) fn mat_vec(a: &Mat3, v: Vec3) -> Vec3 {
    [
        a[0][0] * v[0] + a[0][1] * v[1] + a[0][2] * v[2],
        a[1][0] * v[0] + a[1][1] * v[1] + a[1][2] * v[2],
        a[2][0] * v[0] + a[2][1] * v[1] + a[2][2] * v[2],
    ]
}

pub(crate) fn det3(m: &Mat3) -> f64 {
    m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1])
        - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
        + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0])
}

pub(crate) fn norm3(v: Vec3) -> f64 {
    (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt()
}

pub(crate) fn sub3(a: Vec3, b: Vec3) -> Vec3 {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quaternion_round_trip_and_angle() {
        let half = 0.3_f64;
        let axis = [0.6, 0.0, 0.8];
        let q = [
            axis[0] * half.sin(),
            axis[1] * half.sin(),
            axis[2] * half.sin(),
            half.cos(),
        ];
        let p = Pose::from_tum([1.0, 2.0, 3.0], q);
        let back = p.quat_xyzw();
        for k in 0..4 {
            assert!((back[k] - q[k]).abs() < 1e-15, "{back:?} vs {q:?}");
        }
        assert!((p.rotation_angle() - 0.6).abs() < 1e-15);
        assert!((p.rotation_angle_acos() - 0.6).abs() < 1e-12);
        let id = p.relative_to(&p);
        assert!(id.rotation_angle() < 1e-15);
        assert!(norm3(id.translation) < 1e-15);
        assert!((det3(&p.rotation) - 1.0).abs() < 1e-15);
    }

    #[test]
    fn unnormalised_and_zero_quaternions_follow_evo() {
        let a = Pose::from_tum([0.0; 3], [0.0, 0.0, 2.0, 2.0]);
        let b = Pose::from_tum([0.0; 3], [0.0, 0.0, 0.5, 0.5]);
        assert_eq!(a.rotation, b.rotation);
        let z = Pose::from_tum([0.0; 3], [0.0; 4]);
        assert_eq!(z.rotation, Pose::IDENTITY.rotation);
    }
}
