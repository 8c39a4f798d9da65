//! Camera models: a pinhole projection with radial-tangential (OpenCV `plumb_bob`, Kalibr
//! `radtan`) or equidistant (Kannala–Brandt 4, OpenCV fisheye, Kalibr `equidistant`) distortion.
//!
//! Frames and units: a camera frame is OpenCV's (x right, y down, z forward), points in metres
//! (any unit works, only ratios matter). "Normalised" coordinates are `(X/Z, Y/Z)` of a point in
//! the camera frame, unitless. Pixels are `(column, row)` with `(0, 0)` the centre of the top-left
//! pixel, as OpenCV and ROS use them.

/// Largest number of Newton steps an undistortion takes before it reports
/// [`UndistortError::NotConverged`]. Newton converges quadratically; inside the field of view of
/// every calibration in `shared/data` it needs fewer than 8, so 50 leaves room for the corners.
const MAX_NEWTON_STEPS: usize = 50;

/// Residual (normalised units) an undistortion must reach to count as converged. 1e-12 is
/// 1e-9 px for a 1000 px focal length, far below the 1e-6 px round-trip budget of issue 4.
const CONVERGED_RESIDUAL: f64 = 1e-12;

/// Why a distorted point could not be undistorted. `Copy`, no allocation: it is produced per
/// pixel while a rectification table is built.
#[derive(Copy, Clone, Debug, PartialEq, thiserror::Error)]
pub enum UndistortError {
    /// Newton's method did not reach the residual bound; `residual` is the last one
    /// (normalised units).
    #[error("undistortion did not converge (residual {residual:e})")]
    NotConverged {
        /// Final `|distort(x) - x_d|` in normalised units.
        residual: f64,
    },
    /// The point has no preimage in front of the camera, or lies where the distortion function
    /// folds over (its Jacobian is not positive definite there), so any answer would be a
    /// different ray.
    #[error("point outside the domain where the distortion is invertible")]
    OutOfDomain,
}

/// Pinhole intrinsics in pixels: `u = fx·x + cx`, `v = fy·y + cy` for normalised `(x, y)`.
/// No skew.
#[derive(Copy, Clone, Debug, PartialEq)]
pub struct Pinhole {
    /// Horizontal focal length in pixels.
    pub fx: f64,
    /// Vertical focal length in pixels.
    pub fy: f64,
    /// Principal point column in pixels.
    pub cx: f64,
    /// Principal point row in pixels.
    pub cy: f64,
}

impl Pinhole {
    /// Pixel of normalised (already distorted) coordinates.
    #[inline]
    pub fn to_pixel(&self, xn: [f64; 2]) -> [f64; 2] {
        [self.fx * xn[0] + self.cx, self.fy * xn[1] + self.cy]
    }

    /// Normalised coordinates of a pixel (the inverse of [`Pinhole::to_pixel`]).
    #[inline]
    pub fn to_normalised(&self, px: [f64; 2]) -> [f64; 2] {
        [(px[0] - self.cx) / self.fx, (px[1] - self.cy) / self.fy]
    }

    /// The 3×3 matrix `K`, row-major.
    pub fn matrix(&self) -> [[f64; 3]; 3] {
        [
            [self.fx, 0.0, self.cx],
            [0.0, self.fy, self.cy],
            [0.0, 0.0, 1.0],
        ]
    }
}

/// Pinhole camera with radial-tangential distortion (OpenCV `plumb_bob`: k1 k2 p1 p2 k3).
///
/// `x_d = x·(1 + k1 r² + k2 r⁴ + k3 r⁶) + 2 p1 x y + p2 (r² + 2x²)`,
/// `y_d = y·(1 + k1 r² + k2 r⁴ + k3 r⁶) + p1 (r² + 2y²) + 2 p2 x y`, with `r² = x² + y²`.
#[derive(Copy, Clone, Debug, PartialEq)]
pub struct PinholeRadtan {
    /// Raw image width in pixels.
    pub width: u32,
    /// Raw image height in pixels.
    pub height: u32,
    /// Intrinsics.
    pub pinhole: Pinhole,
    /// `[k1, k2, p1, p2, k3]`; a 4-coefficient file has `k3 = 0`.
    pub coeffs: [f64; 5],
}

/// Pinhole camera with equidistant (Kannala–Brandt, OpenCV fisheye) distortion:
/// `θ_d = θ (1 + k1 θ² + k2 θ⁴ + k3 θ⁶ + k4 θ⁸)`, `θ = atan(r)`, and the normalised point is
/// scaled by `θ_d / r`.
#[derive(Copy, Clone, Debug, PartialEq)]
pub struct Equidistant {
    /// Raw image width in pixels.
    pub width: u32,
    /// Raw image height in pixels.
    pub height: u32,
    /// Intrinsics.
    pub pinhole: Pinhole,
    /// `[k1, k2, k3, k4]`.
    pub coeffs: [f64; 4],
}

/// One raw (distorted) camera.
#[derive(Copy, Clone, Debug, PartialEq)]
pub enum CameraModel {
    /// Radial-tangential distortion.
    PinholeRadtan(PinholeRadtan),
    /// Equidistant distortion.
    Equidistant(Equidistant),
}

/// 2×2 matrix, row-major: `m[row][col]`.
pub type Mat2 = [[f64; 2]; 2];
/// 2×3 matrix, row-major: `m[row][col]`.
pub type Mat2x3 = [[f64; 3]; 2];

#[inline]
fn solve2(j: &Mat2, r: [f64; 2]) -> Option<[f64; 2]> {
    let det = j[0][0] * j[1][1] - j[0][1] * j[1][0];
    if det <= 0.0 || !det.is_finite() {
        return None;
    }
    Some([
        (j[1][1] * r[0] - j[0][1] * r[1]) / det,
        (-j[1][0] * r[0] + j[0][0] * r[1]) / det,
    ])
}

impl PinholeRadtan {
    /// Distorts normalised coordinates.
    #[inline]
    pub fn distort(&self, xn: [f64; 2]) -> [f64; 2] {
        let [k1, k2, p1, p2, k3] = self.coeffs;
        let [x, y] = xn;
        let r2 = x * x + y * y;
        let radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3));
        [
            x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x),
            y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y,
        ]
    }

    /// Jacobian `∂distort / ∂(x, y)` at normalised `xn`.
    #[inline]
    pub fn distort_jacobian(&self, xn: [f64; 2]) -> Mat2 {
        let [k1, k2, p1, p2, k3] = self.coeffs;
        let [x, y] = xn;
        let r2 = x * x + y * y;
        let radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3));
        // d(radial)/d(r²)
        let dr = k1 + r2 * (2.0 * k2 + 3.0 * r2 * k3);
        [
            [
                radial + 2.0 * x * x * dr + 2.0 * p1 * y + 6.0 * p2 * x,
                2.0 * x * y * dr + 2.0 * p1 * x + 2.0 * p2 * y,
            ],
            [
                2.0 * x * y * dr + 2.0 * p1 * x + 2.0 * p2 * y,
                radial + 2.0 * y * y * dr + 6.0 * p1 * y + 2.0 * p2 * x,
            ],
        ]
    }

    /// Inverts [`PinholeRadtan::distort`] by Newton's method started at `xd`, with a step-halving
    /// guard. Converged means `|distort(x) − xd| < 1e-12`; the Jacobian at the answer must have a
    /// positive determinant (otherwise the answer is the fold's mirror image, not the ray).
    pub fn undistort(&self, xd: [f64; 2]) -> Result<[f64; 2], UndistortError> {
        newton_undistort(xd, |x| self.distort(x), |x| self.distort_jacobian(x))
    }
}

fn newton_undistort(
    xd: [f64; 2],
    f: impl Fn([f64; 2]) -> [f64; 2],
    jac: impl Fn([f64; 2]) -> Mat2,
) -> Result<[f64; 2], UndistortError> {
    if !(xd[0].is_finite() && xd[1].is_finite()) {
        return Err(UndistortError::OutOfDomain);
    }
    let resid = |x: [f64; 2]| {
        let d = f(x);
        [d[0] - xd[0], d[1] - xd[1]]
    };
    let norm = |r: [f64; 2]| r[0].hypot(r[1]);
    let mut x = xd;
    let mut r = resid(x);
    let mut rn = norm(r);
    for _ in 0..MAX_NEWTON_STEPS {
        if rn < CONVERGED_RESIDUAL * 1e-3 {
            break;
        }
        let Some(step) = solve2(&jac(x), r) else {
            return Err(UndistortError::OutOfDomain);
        };
        let mut lambda = 1.0;
        let mut accepted = false;
        for _ in 0..30 {
            let cand = [x[0] - lambda * step[0], x[1] - lambda * step[1]];
            let rc = resid(cand);
            let rcn = norm(rc);
            if rcn.is_finite() && rcn < rn {
                x = cand;
                r = rc;
                rn = rcn;
                accepted = true;
                break;
            }
            lambda *= 0.5;
        }
        if !accepted {
            break;
        }
    }
    if !(rn < CONVERGED_RESIDUAL) {
        return Err(UndistortError::NotConverged { residual: rn });
    }
    let j = jac(x);
    if j[0][0] * j[1][1] - j[0][1] * j[1][0] <= 0.0 {
        return Err(UndistortError::OutOfDomain);
    }
    Ok(x)
}

impl Equidistant {
    /// `θ_d(θ)` and its derivative.
    #[inline]
    fn theta_d(&self, theta: f64) -> (f64, f64) {
        let [k1, k2, k3, k4] = self.coeffs;
        let t2 = theta * theta;
        let poly = 1.0 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4)));
        let dpoly = 1.0 + t2 * (3.0 * k1 + t2 * (5.0 * k2 + t2 * (7.0 * k3 + t2 * 9.0 * k4)));
        (theta * poly, dpoly)
    }

    /// Distorts normalised coordinates (`θ = atan(r)`; rays must have z > 0).
    #[inline]
    pub fn distort(&self, xn: [f64; 2]) -> [f64; 2] {
        let r = xn[0].hypot(xn[1]);
        if r < 1e-12 {
            return xn;
        }
        let (td, _) = self.theta_d(r.atan());
        let s = td / r;
        [s * xn[0], s * xn[1]]
    }

    /// Jacobian `∂distort / ∂(x, y)` at normalised `xn`.
    pub fn distort_jacobian(&self, xn: [f64; 2]) -> Mat2 {
        let [x, y] = xn;
        let r = x.hypot(y);
        // Near the axis s(r) = θ_d/r = 1 + (k1 − 1/3) r² + O(r⁴), so s'(r)/r → 2 (k1 − 1/3).
        let (s, ds_over_r) = if r < 1e-7 {
            (1.0, 2.0 * (self.coeffs[0] - 1.0 / 3.0))
        } else {
            let theta = r.atan();
            let (td, dtd) = self.theta_d(theta);
            let s = td / r;
            let ds = (dtd / (1.0 + r * r) * r - td) / (r * r);
            (s, ds / r)
        };
        [
            [s + ds_over_r * x * x, ds_over_r * x * y],
            [ds_over_r * x * y, s + ds_over_r * y * y],
        ]
    }

    /// Inverts [`Equidistant::distort`]: Newton on θ for `θ_d = |xd|`, then scales by
    /// `tan θ / θ_d`. Fails when θ would reach 90° or the polynomial is not increasing there.
    pub fn undistort(&self, xd: [f64; 2]) -> Result<[f64; 2], UndistortError> {
        if !(xd[0].is_finite() && xd[1].is_finite()) {
            return Err(UndistortError::OutOfDomain);
        }
        let td = xd[0].hypot(xd[1]);
        if td < 1e-12 {
            return Ok(xd);
        }
        let mut theta = td.min(std::f64::consts::FRAC_PI_2);
        let mut resid = f64::INFINITY;
        for _ in 0..MAX_NEWTON_STEPS {
            let (f, df) = self.theta_d(theta);
            resid = f - td;
            if resid.abs() < CONVERGED_RESIDUAL * 1e-3 {
                break;
            }
            if df <= 0.0 || !df.is_finite() {
                return Err(UndistortError::OutOfDomain);
            }
            theta -= resid / df;
        }
        let (f, df) = self.theta_d(theta);
        resid = resid.abs().min((f - td).abs());
        if !(resid < CONVERGED_RESIDUAL) {
            return Err(UndistortError::NotConverged { residual: resid });
        }
        if !(0.0..std::f64::consts::FRAC_PI_2).contains(&theta) || df <= 0.0 {
            return Err(UndistortError::OutOfDomain);
        }
        let s = theta.tan() / td;
        Ok([s * xd[0], s * xd[1]])
    }
}

impl CameraModel {
    /// Raw image width in pixels.
    pub fn width(&self) -> u32 {
        match self {
            CameraModel::PinholeRadtan(m) => m.width,
            CameraModel::Equidistant(m) => m.width,
        }
    }

    /// Raw image height in pixels.
    pub fn height(&self) -> u32 {
        match self {
            CameraModel::PinholeRadtan(m) => m.height,
            CameraModel::Equidistant(m) => m.height,
        }
    }

    /// The pinhole intrinsics (raw camera).
    pub fn pinhole(&self) -> &Pinhole {
        match self {
            CameraModel::PinholeRadtan(m) => &m.pinhole,
            CameraModel::Equidistant(m) => &m.pinhole,
        }
    }

    /// Distortion model name as ROS camera_info spells it: `plumb_bob` or `equidistant`.
    pub fn distortion_name(&self) -> &'static str {
        match self {
            CameraModel::PinholeRadtan(_) => "plumb_bob",
            CameraModel::Equidistant(_) => "equidistant",
        }
    }

    /// Distortion coefficients in file order (radtan: k1 k2 p1 p2 k3; equidistant: k1..k4).
    pub fn coeffs(&self) -> &[f64] {
        match self {
            CameraModel::PinholeRadtan(m) => &m.coeffs,
            CameraModel::Equidistant(m) => &m.coeffs,
        }
    }

    /// Distorts normalised coordinates.
    #[inline]
    pub fn distort(&self, xn: [f64; 2]) -> [f64; 2] {
        match self {
            CameraModel::PinholeRadtan(m) => m.distort(xn),
            CameraModel::Equidistant(m) => m.distort(xn),
        }
    }

    /// Jacobian of [`CameraModel::distort`] with respect to the normalised coordinates.
    #[inline]
    pub fn distort_jacobian(&self, xn: [f64; 2]) -> Mat2 {
        match self {
            CameraModel::PinholeRadtan(m) => m.distort_jacobian(xn),
            CameraModel::Equidistant(m) => m.distort_jacobian(xn),
        }
    }

    /// Undistorts normalised coordinates (iterative, with a convergence check).
    #[inline]
    pub fn undistort(&self, xd: [f64; 2]) -> Result<[f64; 2], UndistortError> {
        match self {
            CameraModel::PinholeRadtan(m) => m.undistort(xd),
            CameraModel::Equidistant(m) => m.undistort(xd),
        }
    }

    /// Raw pixel of a point in the camera frame; `None` when the point is not in front of the
    /// camera (`z ≤ 0`). The pixel may lie outside the image.
    #[inline]
    pub fn project(&self, p_in_cam: [f64; 3]) -> Option<[f64; 2]> {
        let [x, y, z] = p_in_cam;
        if !(z > 0.0) {
            return None;
        }
        Some(self.pinhole().to_pixel(self.distort([x / z, y / z])))
    }

    /// [`CameraModel::project`] and its Jacobian `∂pixel / ∂p_in_cam` (2×3, pixels per unit of
    /// `p_in_cam`).
    pub fn project_jacobian(&self, p_in_cam: [f64; 3]) -> Option<([f64; 2], Mat2x3)> {
        let [x, y, z] = p_in_cam;
        if !(z > 0.0) {
            return None;
        }
        let iz = 1.0 / z;
        let xn = [x * iz, y * iz];
        let px = self.pinhole().to_pixel(self.distort(xn));
        let jd = self.distort_jacobian(xn);
        let k = self.pinhole();
        // ∂xn/∂p = [[1/z, 0, −x/z²], [0, 1/z, −y/z²]]
        let dn = [[iz, 0.0, -xn[0] * iz], [0.0, iz, -xn[1] * iz]];
        let mut j = [[0.0; 3]; 2];
        let f = [k.fx, k.fy];
        for r in 0..2 {
            for c in 0..3 {
                j[r][c] = f[r] * (jd[r][0] * dn[0][c] + jd[r][1] * dn[1][c]);
            }
        }
        Some((px, j))
    }

    /// The ray `[x, y, 1]` (normalised, z = 1) seen by a raw pixel.
    #[inline]
    pub fn unproject(&self, px: [f64; 2]) -> Result<[f64; 3], UndistortError> {
        let xn = self.undistort(self.pinhole().to_normalised(px))?;
        Ok([xn[0], xn[1], 1.0])
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rpg_left() -> CameraModel {
        CameraModel::PinholeRadtan(PinholeRadtan {
            width: 240,
            height: 180,
            pinhole: Pinhole {
                fx: 196.639,
                fy: 196.733,
                cx: 105.064,
                cy: 72.4717,
            },
            coeffs: [-0.336733, 0.111789, -0.00140053, -0.000459594, 0.0],
        })
    }

    fn fisheye() -> CameraModel {
        CameraModel::Equidistant(Equidistant {
            width: 1280,
            height: 720,
            pinhole: Pinhole {
                fx: 1046.0,
                fy: 1046.2,
                cx: 640.3,
                cy: 362.1,
            },
            coeffs: [-0.0156, 0.0232, -0.0317, 0.0131],
        })
    }

    fn check_jacobians(m: &CameraModel, p: [f64; 3]) {
        let (_, j) = m.project_jacobian(p).unwrap();
        let h = 1e-6;
        for c in 0..3 {
            let (mut a, mut b) = (p, p);
            a[c] += h;
            b[c] -= h;
            let (pa, pb) = (m.project(a).unwrap(), m.project(b).unwrap());
            for r in 0..2 {
                let num = (pa[r] - pb[r]) / (2.0 * h);
                assert!(
                    (num - j[r][c]).abs() < 1e-4 * (1.0 + num.abs()),
                    "{r},{c}: {num} vs {}",
                    j[r][c]
                );
            }
        }
        let xn = [p[0] / p[2], p[1] / p[2]];
        let jd = m.distort_jacobian(xn);
        for c in 0..2 {
            let (mut a, mut b) = (xn, xn);
            a[c] += h;
            b[c] -= h;
            let (da, db) = (m.distort(a), m.distort(b));
            for r in 0..2 {
                let num = (da[r] - db[r]) / (2.0 * h);
                assert!(
                    (num - jd[r][c]).abs() < 1e-6,
                    "distort {r},{c}: {num} vs {}",
                    jd[r][c]
                );
            }
        }
    }

    #[test]
    fn jacobians_match_central_differences() {
        for m in [rpg_left(), fisheye()] {
            for p in [
                [0.3, -0.2, 1.5],
                [-0.1, 0.05, 0.7],
                [1e-9, -2e-9, 2.0],
                [0.0, 0.0, 1.0],
            ] {
                check_jacobians(&m, p);
            }
        }
    }

    #[test]
    fn unproject_inverts_project_over_the_image() {
        for m in [rpg_left(), fisheye()] {
            let (w, h) = (m.width() as f64, m.height() as f64);
            for i in 0..=10 {
                for j in 0..=10 {
                    let px = [w * i as f64 / 10.0 - 0.5, h * j as f64 / 10.0 - 0.5];
                    let ray = m.unproject(px).unwrap();
                    let back = m.project(ray).unwrap();
                    assert!(
                        (back[0] - px[0]).abs() < 1e-9 && (back[1] - px[1]).abs() < 1e-9,
                        "{px:?} -> {back:?}"
                    );
                }
            }
        }
    }

    #[test]
    fn points_behind_the_camera_do_not_project() {
        assert!(rpg_left().project([0.0, 0.0, -1.0]).is_none());
        assert!(fisheye().project([0.1, 0.0, 0.0]).is_none());
        assert!(rpg_left().project([f64::NAN, 0.0, 1.0]).unwrap()[0].is_nan());
    }

    #[test]
    fn undistort_beyond_the_fold_is_an_error() {
        // With k1 = −0.5 and nothing else, r_d = r (1 − 0.5 r²) peaks at r_d = 0.544 (r = 0.816):
        // larger distorted radii have no preimage.
        let m = PinholeRadtan {
            width: 100,
            height: 100,
            pinhole: Pinhole {
                fx: 100.0,
                fy: 100.0,
                cx: 50.0,
                cy: 50.0,
            },
            coeffs: [-0.5, 0.0, 0.0, 0.0, 0.0],
        };
        assert!(m.undistort([0.6, 0.0]).is_err());
        let ok = m.undistort([0.5, 0.0]).unwrap();
        assert!((m.distort(ok)[0] - 0.5).abs() < 1e-12);
        assert!(m.undistort([f64::NAN, 0.0]).is_err());
    }
}
