//! SO(3) and SE(3) in the conventions of the reference's lietorch (tracker.md §6.1), in f64.
//!
//! * Quaternions are Hamilton, stored `[qx, qy, qz, qw]` (vector part first, as lietorch and the
//!   reference's `poses_` buffer store them).
//! * Tangent vectors are `ξ = (τ, φ)`: translation first, rotation second.
//! * Poses in the tracker are `cam_from_world` (world → camera); an edge's relative transform is
//!   `cam_j_from_cam_i = cam_j_from_world · (cam_i_from_world)⁻¹`.
//! * Updates are left-multiplicative, `T ← Exp(ξ) · T`, as in the BA kernel (§9.4).

// Small fixed-size matrix code reads best as explicit index loops.
#![allow(clippy::needless_range_loop)]

use std::ops::Mul;

/// A 3-vector (metres for translations and points, radians for rotation vectors).
pub type Vec3 = [f64; 3];
/// A 3×3 matrix, row-major.
pub type Mat3 = [[f64; 3]; 3];
/// A 6×6 matrix, row-major, in the `(τ, φ)` tangent order.
pub type Mat6 = [[f64; 6]; 6];

// Below this angle (rad) the closed forms lose precision and their Taylor expansions take over.
// The reference uses 1e-6 (Python lietorch) and 1e-4 (the BA kernel, f32); in f64 the truncated
// series below are exact to rounding for θ < 1e-4, so one threshold serves every function.
const SMALL_ANGLE_RAD: f64 = 1e-4;
// Below this angle the coefficients that cancel catastrophically in closed form use their
// four-term Taylor series instead (truncation error < 3e-16 at 0.1 rad).
const SERIES_ANGLE_RAD: f64 = 0.1;

pub(crate) fn cross(a: Vec3, b: Vec3) -> Vec3 {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

pub(crate) fn dot(a: Vec3, b: Vec3) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

fn add(a: Vec3, b: Vec3) -> Vec3 {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}

fn scale(s: f64, a: Vec3) -> Vec3 {
    [s * a[0], s * a[1], s * a[2]]
}

fn norm(a: Vec3) -> f64 {
    dot(a, a).sqrt()
}

/// `v + a·(φ × v) + b·(φ × (φ × v))`: applies `I + a[φ]× + b[φ]×²` without forming it.
fn apply_series(phi: Vec3, a: f64, b: f64, v: Vec3) -> Vec3 {
    let pv = cross(phi, v);
    let ppv = cross(phi, pv);
    add(v, add(scale(a, pv), scale(b, ppv)))
}

/// A rotation as a Hamilton unit quaternion `[qx, qy, qz, qw]`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct So3 {
    /// `[qx, qy, qz, qw]`; unit norm (not re-checked).
    pub quat_xyzw: [f64; 4],
}

impl So3 {
    /// The identity rotation.
    pub const IDENTITY: So3 = So3 {
        quat_xyzw: [0.0, 0.0, 0.0, 1.0],
    };

    /// From a quaternion `[qx, qy, qz, qw]`, normalised here (a zero quaternion gives NaNs).
    pub fn from_quat_xyzw(q: [f64; 4]) -> So3 {
        let n = (q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]).sqrt();
        So3 {
            quat_xyzw: [q[0] / n, q[1] / n, q[2] / n, q[3] / n],
        }
    }

    fn vec(&self) -> Vec3 {
        [self.quat_xyzw[0], self.quat_xyzw[1], self.quat_xyzw[2]]
    }

    /// `Exp(φ)`: rotation by `|φ|` radians about `φ/|φ|`; `q = (sin(θ/2)/θ · φ, cos(θ/2))`.
    pub fn exp(phi: Vec3) -> So3 {
        let theta2 = dot(phi, phi);
        let theta = theta2.sqrt();
        let (imag, real) = if theta < SMALL_ANGLE_RAD {
            (0.5 - theta2 / 48.0, 1.0 - theta2 / 8.0)
        } else {
            ((0.5 * theta).sin() / theta, (0.5 * theta).cos())
        };
        So3 {
            quat_xyzw: [imag * phi[0], imag * phi[1], imag * phi[2], real],
        }
    }

    /// `Log`: the rotation vector `φ` with `|φ| ≤ π` (rad), via `2·atan(|q_v|/w)/|q_v| · q_v`
    /// (a negative `w` yields the short way round, so `q` and `−q` give the same `φ`).
    pub fn log(&self) -> Vec3 {
        let v = self.vec();
        let w = self.quat_xyzw[3];
        let n = norm(v);
        let factor = if n < 1e-12 {
            // atan(n/w)/n → 1/w − n²/(3w³) as n → 0.
            2.0 / w - 2.0 / 3.0 * n * n / (w * w * w)
        } else if w.abs() < 1e-12 {
            (if w >= 0.0 {
                std::f64::consts::PI
            } else {
                -std::f64::consts::PI
            }) / n
        } else {
            2.0 * (n / w).atan() / n
        };
        scale(factor, v)
    }

    /// The inverse (conjugate) rotation.
    pub fn inverse(&self) -> So3 {
        let q = self.quat_xyzw;
        So3 {
            quat_xyzw: [-q[0], -q[1], -q[2], q[3]],
        }
    }

    /// Rotates `v`: `v + 2w(q_v × v) + 2 q_v × (q_v × v)`.
    pub fn rotate(&self, v: Vec3) -> Vec3 {
        let qv = self.vec();
        let w = self.quat_xyzw[3];
        let c = cross(qv, v);
        let cc = cross(qv, c);
        [
            v[0] + 2.0 * (w * c[0] + cc[0]),
            v[1] + 2.0 * (w * c[1] + cc[1]),
            v[2] + 2.0 * (w * c[2] + cc[2]),
        ]
    }

    /// The rotation matrix `R` (row-major) with `R v = self.rotate(v)`.
    pub fn matrix(&self) -> Mat3 {
        let [x, y, z, w] = self.quat_xyzw;
        [
            [
                1.0 - 2.0 * (y * y + z * z),
                2.0 * (x * y - z * w),
                2.0 * (x * z + y * w),
            ],
            [
                2.0 * (x * y + z * w),
                1.0 - 2.0 * (x * x + z * z),
                2.0 * (y * z - x * w),
            ],
            [
                2.0 * (x * z - y * w),
                2.0 * (y * z + x * w),
                1.0 - 2.0 * (x * x + y * y),
            ],
        ]
    }
}

impl Mul for So3 {
    type Output = So3;
    /// Hamilton product `self ⊗ rhs` (apply `rhs` first).
    fn mul(self, rhs: So3) -> So3 {
        let [ax, ay, az, aw] = self.quat_xyzw;
        let [bx, by, bz, bw] = rhs.quat_xyzw;
        So3 {
            quat_xyzw: [
                aw * bx + ax * bw + ay * bz - az * by,
                aw * by - ax * bz + ay * bw + az * bx,
                aw * bz + ax * by - ay * bx + az * bw,
                aw * bw - ax * bx - ay * by - az * bz,
            ],
        }
    }
}

/// The left Jacobian of SO(3), `J_l(φ) v = v + (1−cos θ)/θ² φ×v + (θ−sin θ)/θ³ φ×(φ×v)`.
fn left_jacobian_apply(phi: Vec3, v: Vec3) -> Vec3 {
    let theta2 = dot(phi, phi);
    let theta = theta2.sqrt();
    // (1 − cos θ)/θ² as 2 sin²(θ/2)/θ² has no cancellation; (θ − sin θ)/θ³ cancels badly for
    // small θ, so below 0.1 rad its Taylor series (error < θ⁸/4e7 ≈ 3e-16) is used.
    let a = if theta < SMALL_ANGLE_RAD {
        0.5 - theta2 / 24.0
    } else {
        let s = (0.5 * theta).sin();
        2.0 * s * s / theta2
    };
    let b = if theta < SERIES_ANGLE_RAD {
        1.0 / 6.0 - theta2 / 120.0 + theta2 * theta2 / 5040.0 - theta2 * theta2 * theta2 / 362_880.0
    } else {
        (theta - theta.sin()) / (theta2 * theta)
    };
    apply_series(phi, a, b, v)
}

/// `J_l(φ)⁻¹ v = v − ½ φ×v + (1 − θ cos(θ/2) / (2 sin(θ/2)))/θ² · φ×(φ×v)`.
fn left_jacobian_inverse_apply(phi: Vec3, v: Vec3) -> Vec3 {
    let theta2 = dot(phi, phi);
    let theta = theta2.sqrt();
    // 1 − (θ/2) cot(θ/2) cancels for small θ: Taylor series below 0.1 rad.
    let b = if theta < SERIES_ANGLE_RAD {
        1.0 / 12.0
            + theta2 / 720.0
            + theta2 * theta2 / 30_240.0
            + theta2 * theta2 * theta2 / 1_209_600.0
    } else {
        (1.0 - theta * (0.5 * theta).cos() / (2.0 * (0.5 * theta).sin())) / theta2
    };
    apply_series(phi, -0.5, b, v)
}

/// A rigid transform `p ↦ R p + t`. Named by what it maps, e.g. `cam_from_world`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Se3 {
    /// `t` (metres), expressed in the destination frame.
    pub translation: Vec3,
    /// `R`.
    pub rotation: So3,
}

impl Se3 {
    /// The identity transform.
    pub const IDENTITY: Se3 = Se3 {
        translation: [0.0; 3],
        rotation: So3::IDENTITY,
    };

    /// From the reference's 7-vector `[tx, ty, tz, qx, qy, qz, qw]` (quaternion normalised here).
    pub fn from_array(v: [f64; 7]) -> Se3 {
        Se3 {
            translation: [v[0], v[1], v[2]],
            rotation: So3::from_quat_xyzw([v[3], v[4], v[5], v[6]]),
        }
    }

    /// The reference's 7-vector `[tx, ty, tz, qx, qy, qz, qw]`.
    pub fn to_array(&self) -> [f64; 7] {
        let t = self.translation;
        let q = self.rotation.quat_xyzw;
        [t[0], t[1], t[2], q[0], q[1], q[2], q[3]]
    }

    /// A pure translation (metres).
    pub fn from_translation(t: Vec3) -> Se3 {
        Se3 {
            translation: t,
            rotation: So3::IDENTITY,
        }
    }

    /// `Exp(τ, φ) = (Exp_SO3(φ), J_l(φ) τ)`; `xi = [τx, τy, τz, φx, φy, φz]` (m, rad).
    pub fn exp(xi: [f64; 6]) -> Se3 {
        let tau = [xi[0], xi[1], xi[2]];
        let phi = [xi[3], xi[4], xi[5]];
        Se3 {
            translation: left_jacobian_apply(phi, tau),
            rotation: So3::exp(phi),
        }
    }

    /// `Log`, the inverse of [`Se3::exp`] for `|φ| < π`: `[τ, φ]` with `τ = J_l(φ)⁻¹ t`.
    pub fn log(&self) -> [f64; 6] {
        let phi = self.rotation.log();
        let tau = left_jacobian_inverse_apply(phi, self.translation);
        [tau[0], tau[1], tau[2], phi[0], phi[1], phi[2]]
    }

    /// The inverse transform `(R⁻¹, −R⁻¹ t)`.
    pub fn inverse(&self) -> Se3 {
        let r_inv = self.rotation.inverse();
        Se3 {
            translation: scale(-1.0, r_inv.rotate(self.translation)),
            rotation: r_inv,
        }
    }

    /// Maps a point: `R p + t`.
    pub fn act(&self, p: Vec3) -> Vec3 {
        add(self.rotation.rotate(p), self.translation)
    }

    /// Maps a homogeneous point `(X, Y, Z, W)`: `(R [X Y Z] + t W, W)`.
    pub fn act_homogeneous(&self, p: [f64; 4]) -> [f64; 4] {
        let r = self.rotation.rotate([p[0], p[1], p[2]]);
        let t = self.translation;
        [
            r[0] + t[0] * p[3],
            r[1] + t[1] * p[3],
            r[2] + t[2] * p[3],
            p[3],
        ]
    }

    /// The adjoint in `(τ, φ)` order, `[[R, [t]×R], [0, R]]`, so that
    /// `T · Exp(ξ) · T⁻¹ = Exp(Adj(T) ξ)`.
    pub fn adjoint(&self) -> Mat6 {
        let r = self.rotation.matrix();
        let t = self.translation;
        let mut adj = [[0.0; 6]; 6];
        for row in 0..3 {
            for col in 0..3 {
                adj[row][col] = r[row][col];
                adj[row + 3][col + 3] = r[row][col];
                // ([t]× R)[row][col] = (t × R e_col)[row]
                let r_col = [r[0][col], r[1][col], r[2][col]];
                adj[row][col + 3] = cross(t, r_col)[row];
            }
        }
        adj
    }

    /// The left-multiplicative retraction of the BA (§9.4): `Exp(ξ) · self`. The quaternion is
    /// re-normalised afterwards (the f32 reference never does, quirk 12; drift is a bug with no
    /// trained dependency, so we fix it).
    pub fn retract_left(&self, xi: [f64; 6]) -> Se3 {
        let mut out = Se3::exp(xi) * *self;
        out.rotation = So3::from_quat_xyzw(out.rotation.quat_xyzw);
        out
    }
}

impl Mul for Se3 {
    type Output = Se3;
    /// `(T1·T2) = (q1⊗q2, R1 t2 + t1)`: apply `rhs` first, e.g.
    /// `cam_from_world = cam_from_body * body_from_world`.
    fn mul(self, rhs: Se3) -> Se3 {
        Se3 {
            translation: self.act(rhs.translation),
            rotation: self.rotation * rhs.rotation,
        }
    }
}

/// `row · Adj(T)` for a 1×6 row (the transpose of `Adj(T)ᵀ rowᵀ`), with `T = (R, t)` given as
/// its rotation matrix and translation: `(Rᵀ a ; Rᵀ b − Rᵀ (t × a))` for `row = (a ; b)`.
pub(crate) fn row_times_adjoint(r: &Mat3, t: Vec3, row: &[f64; 6]) -> [f64; 6] {
    let a = [row[0], row[1], row[2]];
    let ta = cross(t, a);
    let b = [row[3] - ta[0], row[4] - ta[1], row[5] - ta[2]];
    let mut out = [0.0; 6];
    for c in 0..3 {
        out[c] = r[0][c] * a[0] + r[1][c] * a[1] + r[2][c] * a[2];
        out[c + 3] = r[0][c] * b[0] + r[1][c] * b[1] + r[2][c] * b[2];
    }
    out
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use proptest::prelude::*;

    pub(crate) fn arb_xi(max_angle: f64) -> impl Strategy<Value = [f64; 6]> {
        (
            prop::array::uniform3(-3.0..3.0f64),
            prop::array::uniform3(-1.0..1.0f64),
            0.0..max_angle,
        )
            .prop_map(|(tau, axis, angle)| {
                let n = norm(axis).max(1e-9);
                let phi = scale(angle / n, axis);
                [tau[0], tau[1], tau[2], phi[0], phi[1], phi[2]]
            })
    }

    pub(crate) fn arb_se3() -> impl Strategy<Value = Se3> {
        (
            prop::array::uniform3(-3.0..3.0f64),
            prop::array::uniform4(-1.0..1.0f64),
        )
            .prop_filter("non-zero quaternion", |(_, q)| {
                q.iter().map(|v| v * v).sum::<f64>() > 1e-3
            })
            .prop_map(|(t, q)| Se3 {
                translation: t,
                rotation: So3::from_quat_xyzw(q),
            })
    }

    /// Max difference of rotation matrices and translations (sign-free in the quaternion).
    pub(crate) fn se3_distance(a: &Se3, b: &Se3) -> f64 {
        let (ra, rb) = (a.rotation.matrix(), b.rotation.matrix());
        let mut d: f64 = 0.0;
        for i in 0..3 {
            d = d.max((a.translation[i] - b.translation[i]).abs());
            for j in 0..3 {
                d = d.max((ra[i][j] - rb[i][j]).abs());
            }
        }
        d
    }

    fn mat6_vec(m: &Mat6, v: &[f64; 6]) -> [f64; 6] {
        let mut out = [0.0; 6];
        for (o, row) in out.iter_mut().zip(m) {
            *o = row.iter().zip(v).map(|(a, b)| a * b).sum();
        }
        out
    }

    proptest! {
        #[test]
        fn exp_of_log_is_identity(t in arb_se3()) {
            prop_assert!(se3_distance(&Se3::exp(t.log()), &t) < 1e-9);
        }

        #[test]
        fn log_of_exp_is_identity(xi in arb_xi(3.1)) {
            let back = Se3::exp(xi).log();
            for k in 0..6 {
                prop_assert!((back[k] - xi[k]).abs() < 1e-8, "{xi:?} → {back:?}");
            }
        }

        #[test]
        fn log_of_exp_small_angles(xi in arb_xi(1e-3)) {
            let back = Se3::exp(xi).log();
            for k in 0..6 {
                prop_assert!((back[k] - xi[k]).abs() < 1e-12);
            }
        }

        #[test]
        fn inverse_composes_to_identity(t in arb_se3(), p in prop::array::uniform3(-5.0..5.0f64)) {
            prop_assert!(se3_distance(&(t * t.inverse()), &Se3::IDENTITY) < 1e-12);
            prop_assert!(se3_distance(&(t.inverse() * t), &Se3::IDENTITY) < 1e-12);
            let back = t.inverse().act(t.act(p));
            for k in 0..3 {
                prop_assert!((back[k] - p[k]).abs() < 1e-12);
            }
        }

        #[test]
        fn composition_is_associative_and_acts_in_order(
            a in arb_se3(), b in arb_se3(), c in arb_se3(), p in prop::array::uniform3(-5.0..5.0f64)
        ) {
            prop_assert!(se3_distance(&((a * b) * c), &(a * (b * c))) < 1e-12);
            let direct = (a * b).act(p);
            let stepwise = a.act(b.act(p));
            for k in 0..3 {
                prop_assert!((direct[k] - stepwise[k]).abs() < 1e-12);
            }
        }

        #[test]
        fn rotate_matches_matrix(t in arb_se3(), p in prop::array::uniform3(-5.0..5.0f64)) {
            let r = t.rotation.matrix();
            let q = t.rotation.rotate(p);
            for i in 0..3 {
                prop_assert!((q[i] - dot(r[i], p)).abs() < 1e-12);
            }
        }

        #[test]
        fn adjoint_conjugates_exp(t in arb_se3(), xi in arb_xi(3.0)) {
            let lhs = t * Se3::exp(xi) * t.inverse();
            let rhs = Se3::exp(mat6_vec(&t.adjoint(), &xi));
            prop_assert!(se3_distance(&lhs, &rhs) < 1e-9);
        }

        #[test]
        fn row_times_adjoint_matches_matrix(t in arb_se3(), row in prop::array::uniform6(-2.0..2.0f64)) {
            let adj = t.adjoint();
            let fast = row_times_adjoint(&t.rotation.matrix(), t.translation, &row);
            for c in 0..6 {
                let slow: f64 = (0..6).map(|r| row[r] * adj[r][c]).sum();
                prop_assert!((fast[c] - slow).abs() < 1e-12);
            }
        }

        #[test]
        fn retraction_is_left_multiplicative(t in arb_se3(), xi in arb_xi(1.0)) {
            let r = t.retract_left(xi);
            prop_assert!(se3_distance(&r, &(Se3::exp(xi) * t)) < 1e-12);
            // Left: the perturbation is expressed in the destination frame of `t`.
            prop_assert!(se3_distance(&(r * t.inverse()), &Se3::exp(xi)) < 1e-9);
        }
    }

    #[test]
    fn quaternion_convention_is_hamilton_xyzw() {
        // 90° about z maps x to y; the quaternion is (0, 0, sin 45°, cos 45°).
        let q = So3::exp([0.0, 0.0, std::f64::consts::FRAC_PI_2]);
        let s = std::f64::consts::FRAC_1_SQRT_2;
        for (a, b) in q.quat_xyzw.iter().zip([0.0, 0.0, s, s]) {
            assert!((a - b).abs() < 1e-15);
        }
        let y = q.rotate([1.0, 0.0, 0.0]);
        assert!((y[0]).abs() < 1e-15 && (y[1] - 1.0).abs() < 1e-15);
        // Translation first in the tangent: a pure-τ Exp is a pure translation.
        let t = Se3::exp([1.0, 2.0, 3.0, 0.0, 0.0, 0.0]);
        assert_eq!(t.translation, [1.0, 2.0, 3.0]);
        assert_eq!(t.to_array(), [1.0, 2.0, 3.0, 0.0, 0.0, 0.0, 1.0]);
    }

    #[test]
    fn log_of_exp_is_exact_across_the_series_thresholds() {
        // Just above 1e-4 rad the closed-form (θ − sin θ)/θ³ lost 1e-8 relative precision before
        // the 0.1 rad series branch existed (a proptest found it).
        for theta in [
            0.0, 1e-9, 9.9e-5, 1.01e-4, 7.6e-5, 1e-3, 0.0999, 0.1001, 0.5,
        ] {
            let xi = [2.7558119374462797, 0.0, -2.205959846527204, theta, 0.0, 0.0];
            let back = Se3::exp(xi).log();
            for k in 0..6 {
                assert!((back[k] - xi[k]).abs() < 1e-13, "θ = {theta}: {back:?}");
            }
        }
    }

    #[test]
    fn log_takes_the_short_way_for_negative_w() {
        let q = So3::exp([0.3, -0.2, 0.1]);
        let neg = So3 {
            quat_xyzw: q.quat_xyzw.map(|v| -v),
        };
        let (a, b) = (q.log(), neg.log());
        for k in 0..3 {
            assert!((a[k] - b[k]).abs() < 1e-12);
        }
    }
}
