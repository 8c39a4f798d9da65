//! Patch reprojection (tracker.md §6.2, §9.2, §9.3) with analytic Jacobians.
//!
//! A patch pixel `(x, y)` with inverse depth `d` on frame `i` is the homogeneous point
//! `X_i = ((x − cx)/fx, (y − cy)/fy, 1, d)` (scaled so that its third coordinate is 1). It maps to
//! camera `j` as `(X, Y, Z, W) = cam_j_from_cam_i · X_i`, i.e. `(R X_i[0:3] + t d, d)`, and projects
//! to `(fx X/Z + cx, fy Y/Z + cy)`; `Z = z_j / z_i` is the depth ratio. All pixel quantities are in
//! the network's ¼-resolution pixels, inverse depths in 1/m (the scale of the stereo baseline).
//!
//! The stereo case (§9.3) is the same map with `cam_right_from_cam_left` composed on the left.

// Small fixed-size matrix code reads best as explicit index loops.
#![allow(clippy::needless_range_loop)]

use super::se3::{Se3, row_times_adjoint};

/// Pinhole intrinsics of the (rectified) left camera, in ¼-resolution pixels (`K / 4`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Intrinsics {
    /// Focal length along x (px).
    pub fx: f64,
    /// Focal length along y (px).
    pub fy: f64,
    /// Principal point x (px).
    pub cx: f64,
    /// Principal point y (px).
    pub cy: f64,
}

impl Intrinsics {
    /// The homogeneous point `((x − cx)/fx, (y − cy)/fy, 1, d)` of pixel `pixel` with inverse
    /// depth `inv_depth` (1/m).
    pub fn unproject(&self, pixel: [f64; 2], inv_depth: f64) -> [f64; 4] {
        [
            (pixel[0] - self.cx) / self.fx,
            (pixel[1] - self.cy) / self.fy,
            1.0,
            inv_depth,
        ]
    }
}

/// One reprojected pixel.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Reprojection {
    /// Pixel in the target camera (¼-res px).
    pub pixel: [f64; 2],
    /// The homogeneous point `(X, Y, Z, W)` in the target camera (`Z` = depth ratio, `W` = the
    /// source inverse depth).
    pub point: [f64; 4],
}

/// Reprojects `pixel_i` with inverse depth `inv_depth` through `cam_j_from_cam_i`, without a depth
/// clamp (the BA form, §9.2). `Z ≤ 0` gives a meaningless (possibly infinite) pixel; callers mask.
pub fn reproject(
    intrinsics: &Intrinsics,
    cam_j_from_cam_i: &Se3,
    pixel_i: [f64; 2],
    inv_depth: f64,
) -> Reprojection {
    let point = cam_j_from_cam_i.act_homogeneous(intrinsics.unproject(pixel_i, inv_depth));
    let pixel = [
        intrinsics.fx * point[0] / point[2] + intrinsics.cx,
        intrinsics.fy * point[1] / point[2] + intrinsics.cy,
    ];
    Reprojection { pixel, point }
}

/// Reprojects with the network-side depth clamp `Z' = max(Z, 0.1)` (§6.2: network input, flow of
/// the keyframe test).
pub fn reproject_clamped(
    intrinsics: &Intrinsics,
    cam_j_from_cam_i: &Se3,
    pixel_i: [f64; 2],
    inv_depth: f64,
) -> [f64; 2] {
    // §4.3: "projection depth clamp (network-side reprojection) Z ≥ 0.1".
    let point = cam_j_from_cam_i.act_homogeneous(intrinsics.unproject(pixel_i, inv_depth));
    let z = point[2].max(0.1);
    [
        intrinsics.fx * point[0] / z + intrinsics.cx,
        intrinsics.fy * point[1] / z + intrinsics.cy,
    ]
}

/// Jacobians of the projected pixel of a target-camera point `(X, Y, Z, W)`:
/// `d_transform` with respect to a left perturbation `Exp(ξ) · cam_j_from_cam_i` (rows x, y;
/// columns `(τ, φ)`), and `d_inv_depth` with respect to the source inverse depth, where
/// `translation` is `t` of `cam_j_from_cam_i`. `g` stands for `1/Z` (the BA's gate may pass 0).
#[inline(always)]
pub(crate) fn point_jacobians(
    intrinsics: &Intrinsics,
    point: &[f64; 4],
    translation: &[f64; 3],
    g: f64,
) -> ([[f64; 6]; 2], [f64; 2]) {
    let [x, y, _, w] = *point;
    let (fx, fy) = (intrinsics.fx, intrinsics.fy);
    let g2 = g * g;
    let jx = [
        fx * w * g,
        0.0,
        -fx * x * w * g2,
        -fx * x * y * g2,
        fx * (1.0 + x * x * g2),
        -fx * y * g,
    ];
    let jy = [
        0.0,
        fy * w * g,
        -fy * y * w * g2,
        -fy * (1.0 + y * y * g2),
        fy * x * y * g2,
        fy * x * g,
    ];
    let t = translation;
    let jz = [
        fx * (t[0] * g - t[2] * x * g2),
        fy * (t[1] * g - t[2] * y * g2),
    ];
    ([jx, jy], jz)
}

/// Jacobians of one reprojected pixel (rows x, y) with respect to left perturbations
/// `Exp(ξ) · T` of the two world→camera poses and to the source inverse depth.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ReprojectionJacobians {
    /// ∂pixel/∂ξ_i for `cam_i_from_world ← Exp(ξ_i) · cam_i_from_world` (px per m, px per rad).
    pub d_pose_i: [[f64; 6]; 2],
    /// ∂pixel/∂ξ_j for `cam_j_from_world ← Exp(ξ_j) · cam_j_from_world`.
    pub d_pose_j: [[f64; 6]; 2],
    /// ∂pixel/∂d (px · m).
    pub d_inv_depth: [f64; 2],
}

/// Reprojects a left-camera pixel of frame `i` into frame `j`'s left camera (`rig = None`) or
/// right camera (`rig = Some(cam_right_from_cam_left)`), with exact Jacobians (no gate).
/// Poses are `cam_from_world` of the left camera. For the reference's static stereo edge
/// (§9.3) pass the same pose twice: the pose Jacobians then cancel.
pub fn reproject_with_jacobians(
    intrinsics: &Intrinsics,
    cam_i_from_world: &Se3,
    cam_j_from_world: &Se3,
    rig: Option<&Se3>,
    pixel_i: [f64; 2],
    inv_depth: f64,
) -> (Reprojection, ReprojectionJacobians) {
    let j_from_i = *cam_j_from_world * cam_i_from_world.inverse();
    let full = match rig {
        Some(right_from_left) => *right_from_left * j_from_i,
        None => j_from_i,
    };
    let proj = reproject(intrinsics, &full, pixel_i, inv_depth);
    let (d_full, d_inv_depth) = point_jacobians(
        intrinsics,
        &proj.point,
        &full.translation,
        1.0 / proj.point[2],
    );
    // Exp(ξ_j)·T_j: full = rig · Exp(ξ_j) · T_ij = Exp(Adj(rig) ξ_j) · full.
    // Exp(ξ_i)·T_i: full = full · Exp(−ξ_i) = Exp(−Adj(full) ξ_i) · full.
    let full_r = full.rotation.matrix();
    let mut d_pose_i = [[0.0; 6]; 2];
    let mut d_pose_j = d_full;
    for row in 0..2 {
        d_pose_i[row] = row_times_adjoint(&full_r, full.translation, &d_full[row]).map(|v| -v);
        if let Some(right_from_left) = rig {
            d_pose_j[row] = row_times_adjoint(
                &right_from_left.rotation.matrix(),
                right_from_left.translation,
                &d_full[row],
            );
        }
    }
    (
        proj,
        ReprojectionJacobians {
            d_pose_i,
            d_pose_j,
            d_inv_depth,
        },
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::track::se3::tests::arb_xi;
    use proptest::prelude::*;

    pub(crate) const DSEC_QUARTER: Intrinsics = Intrinsics {
        fx: 139.0,
        fy: 139.5,
        cx: 80.3,
        cy: 60.1,
    };

    /// A random state whose point lies in front of both cameras with a depth ratio in (0.3, 3).
    fn arb_state() -> impl Strategy<Value = (Se3, Se3, [f64; 2], f64, Se3)> {
        (
            arb_xi(0.6),
            arb_xi(0.3),
            prop::array::uniform2(0.0..160.0f64),
            0.1..1.0f64,
            arb_xi(0.05),
        )
            .prop_map(|(xi, dxi, pixel, d, rig_noise)| {
                let scaled = |v: [f64; 6], s: f64| [v[0] * s, v[1] * s, v[2] * s, v[3], v[4], v[5]];
                let ti = Se3::exp(scaled(xi, 0.3));
                let tj = Se3::exp(scaled(dxi, 0.1)) * ti;
                let rig =
                    Se3::exp(scaled(rig_noise, 0.01)) * Se3::from_translation([-0.6, 0.0, 0.0]);
                (ti, tj, pixel, d, rig)
            })
            .prop_filter(
                "point in front of both cameras",
                |(ti, tj, pixel, d, rig)| {
                    let j_from_i = *tj * ti.inverse();
                    let z = reproject(&DSEC_QUARTER, &j_from_i, *pixel, *d).point[2];
                    let zr = reproject(&DSEC_QUARTER, &(*rig * j_from_i), *pixel, *d).point[2];
                    (0.3..3.0).contains(&z) && (0.3..3.0).contains(&zr)
                },
            )
    }

    fn pixel_of(ti: &Se3, tj: &Se3, rig: Option<&Se3>, pixel: [f64; 2], d: f64) -> [f64; 2] {
        reproject_with_jacobians(&DSEC_QUARTER, ti, tj, rig, pixel, d)
            .0
            .pixel
    }

    /// Max |analytic − central difference| relative to max(1, |analytic|), over all entries.
    fn check(ti: Se3, tj: Se3, rig: Option<&Se3>, pixel: [f64; 2], d: f64) -> f64 {
        let (_, jac) = reproject_with_jacobians(&DSEC_QUARTER, &ti, &tj, rig, pixel, d);
        let h = 1e-6;
        let mut worst: f64 = 0.0;
        let mut cmp = |analytic: f64, numeric: f64| {
            worst = worst.max((analytic - numeric).abs() / analytic.abs().max(1.0));
        };
        for k in 0..6 {
            let mut e = [0.0; 6];
            e[k] = h;
            let mut m = [0.0; 6];
            m[k] = -h;
            let pi = pixel_of(&ti.retract_left(e), &tj, rig, pixel, d);
            let mi = pixel_of(&ti.retract_left(m), &tj, rig, pixel, d);
            let pj = pixel_of(&ti, &tj.retract_left(e), rig, pixel, d);
            let mj = pixel_of(&ti, &tj.retract_left(m), rig, pixel, d);
            for r in 0..2 {
                cmp(jac.d_pose_i[r][k], (pi[r] - mi[r]) / (2.0 * h));
                cmp(jac.d_pose_j[r][k], (pj[r] - mj[r]) / (2.0 * h));
            }
        }
        let pd = pixel_of(&ti, &tj, rig, pixel, d + h);
        let md = pixel_of(&ti, &tj, rig, pixel, d - h);
        for r in 0..2 {
            cmp(jac.d_inv_depth[r], (pd[r] - md[r]) / (2.0 * h));
        }
        worst
    }

    // Central differences with h = 1e-6 on pixels of magnitude ~1e2 carry about 1e-8 of rounding
    // and 1e-10 of truncation error, so 1e-6 relative is a tight bound.
    const JACOBIAN_TOL: f64 = 1e-6;

    proptest! {
        #[test]
        fn temporal_jacobians_match_central_differences((ti, tj, pixel, d, _) in arb_state()) {
            let worst = check(ti, tj, None, pixel, d);
            prop_assert!(worst < JACOBIAN_TOL, "worst {worst}");
        }

        #[test]
        fn stereo_jacobians_match_central_differences((ti, tj, pixel, d, rig) in arb_state()) {
            let worst = check(ti, tj, Some(&rig), pixel, d);
            prop_assert!(worst < JACOBIAN_TOL, "worst {worst}");
            // The static stereo edge (same frame): pose Jacobians cancel, depth Jacobian remains.
            let worst_static = check(ti, ti, Some(&rig), pixel, d);
            prop_assert!(worst_static < JACOBIAN_TOL, "worst {worst_static}");
        }

        #[test]
        fn gauge_motion_is_in_the_nullspace((ti, tj, pixel, d, _) in arb_state(), xi in arb_xi(1.0)) {
            // Moving the world frame, T ← T · Exp(−ξ) for every pose, leaves every relative
            // transform unchanged; as left perturbations that is δ_t = −Adj(T_t) ξ.
            let (_, jac) = reproject_with_jacobians(&DSEC_QUARTER, &ti, &tj, None, pixel, d);
            let (ai, aj) = (ti.adjoint(), tj.adjoint());
            for r in 0..2 {
                let mut total = 0.0;
                for c in 0..6 {
                    let (mut di, mut dj) = (0.0, 0.0);
                    for k in 0..6 {
                        di -= ai[c][k] * xi[k];
                        dj -= aj[c][k] * xi[k];
                    }
                    total += jac.d_pose_i[r][c] * di + jac.d_pose_j[r][c] * dj;
                }
                prop_assert!(total.abs() < 1e-8, "gauge leak {total}");
            }
        }
    }

    #[test]
    fn reference_stereo_edge_is_a_pure_disparity() {
        // §9.3: T_lr = (−b, 0, 0), same frame: x̂ = x − fx·b·d, ŷ = y, ∂x̂/∂d = −fx·b.
        let b = 0.599;
        let rig = Se3::from_translation([-b, 0.0, 0.0]);
        let pose = Se3::exp([0.1, 0.2, 0.3, 0.1, -0.2, 0.05]);
        let (p, jac) =
            reproject_with_jacobians(&DSEC_QUARTER, &pose, &pose, Some(&rig), [40.0, 70.0], 0.25);
        assert!((p.pixel[0] - (40.0 - DSEC_QUARTER.fx * b * 0.25)).abs() < 1e-12);
        assert!((p.pixel[1] - 70.0).abs() < 1e-12);
        assert!((jac.d_inv_depth[0] + DSEC_QUARTER.fx * b).abs() < 1e-12);
        assert!(jac.d_inv_depth[1].abs() < 1e-12);
        for r in 0..2 {
            for c in 0..6 {
                assert!((jac.d_pose_i[r][c] + jac.d_pose_j[r][c]).abs() < 1e-9);
            }
        }
    }

    #[test]
    fn clamp_only_changes_points_nearer_than_a_tenth() {
        let far = Se3::from_translation([0.0, 0.0, 0.0]);
        let a = reproject_clamped(&DSEC_QUARTER, &far, [10.0, 20.0], 0.5);
        assert!((a[0] - 10.0).abs() < 1e-12 && (a[1] - 20.0).abs() < 1e-12);
        // Z = 1 − 0.95·1 = 0.05 < 0.1: the clamp halves the offset from the principal point.
        let near = Se3::from_translation([0.0, 0.0, -0.95]);
        let b = reproject_clamped(&DSEC_QUARTER, &near, [10.0, 20.0], 1.0);
        let exact = reproject(&DSEC_QUARTER, &near, [10.0, 20.0], 1.0).pixel;
        let half = |v: f64, c: f64| (v - c) * 0.5 + c;
        assert!((b[0] - half(exact[0], DSEC_QUARTER.cx)).abs() < 1e-9);
        assert!((b[1] - half(exact[1], DSEC_QUARTER.cy)).abs() < 1e-9);
    }
}
