//! [`StereoRig`]: two raw cameras, their extrinsics, and the rectification that makes epipolar
//! lines horizontal.
//!
//! Frames: `cam_left`, `cam_right` are the raw camera frames (OpenCV axes). `rect_left`,
//! `rect_right` are the rectified frames: `p_in_rect_left = R_l · p_in_cam_left`, and both
//! rectified frames share their axes, with `p_in_rect_right = p_in_rect_left − (B, 0, 0)`.
//! Rectified pixels are `P_l · [p_in_rect_left; 1]` (and `P_r` for the right camera), ROS
//! `projection_matrix` semantics.
//!
//! Baseline sign convention: `baseline_m = B = −P_r[0][3] / P_r[0][0] > 0` means the right
//! camera sits at `+x` of the left camera, as in every dataset SDEVO uses. A negative value
//! (cameras swapped) is an error.

use events::CameraId;
use nalgebra::{Matrix3, Matrix3x4, Vector3};

use crate::error::{CalibError, Result};
use crate::model::{CameraModel, Pinhole, UndistortError};
use crate::stereo_rectify::{RectifyOptions, stereo_rectify};

/// Largest `|RᵀR − I|` entry accepted for a rotation read from a file. Calibration files print
/// rotations with 6 significant digits (rounding error up to 5e-7 per entry, so up to about
/// 2e-6 in `RᵀR`); 1e-4 accepts those and rejects anything that is not a rotation.
pub const ROTATION_TOLERANCE: f64 = 1e-4;

/// A rigid transform `target_from_source`: `p_target = rotation · p_source + translation_m`.
#[derive(Copy, Clone, Debug, PartialEq)]
pub struct RigidTransform {
    /// Rotation (kept as the file gave it; not re-orthonormalised).
    pub rotation: Matrix3<f64>,
    /// Translation in metres.
    pub translation_m: Vector3<f64>,
}

impl RigidTransform {
    /// The identity.
    pub fn identity() -> RigidTransform {
        RigidTransform {
            rotation: Matrix3::identity(),
            translation_m: Vector3::zeros(),
        }
    }

    /// Applies the transform to a point.
    #[inline]
    pub fn transform_point(&self, p: &Vector3<f64>) -> Vector3<f64> {
        self.rotation * p + self.translation_m
    }

    /// The inverse, `source_from_target` (uses `Rᵀ`, exact for a rotation).
    pub fn inverse(&self) -> RigidTransform {
        let rt = self.rotation.transpose();
        RigidTransform {
            rotation: rt,
            translation_m: -(rt * self.translation_m),
        }
    }

    /// `self · other` (apply `other` first).
    pub fn compose(&self, other: &RigidTransform) -> RigidTransform {
        RigidTransform {
            rotation: self.rotation * other.rotation,
            translation_m: self.rotation * other.translation_m + self.translation_m,
        }
    }
}

/// How a rig's rectification was obtained.
#[derive(Copy, Clone, Debug, PartialEq)]
pub enum RectificationSource {
    /// The file gave the rectifying rotations and projections.
    File,
    /// Computed with Bouguet's method ([`crate::stereo_rectify`]) with this `alpha`.
    Bouguet {
        /// OpenCV's free-scaling parameter (0 = only valid pixels, 1 = all pixels kept,
        /// negative = no scaling).
        alpha: f64,
    },
}

/// Everything needed to build a [`StereoRig`] whose rectification is known.
#[derive(Clone, Debug, PartialEq)]
pub struct RigParts {
    /// Raw left camera.
    pub left: CameraModel,
    /// Raw right camera.
    pub right: CameraModel,
    /// `T_{right ← left}` between the raw camera frames, metres.
    pub cam_right_from_cam_left: RigidTransform,
    /// `R_l`: raw left camera frame → rectified left frame (ROS `rectification_matrix`).
    pub rect_left_from_cam_left: Matrix3<f64>,
    /// `R_r`: raw right camera frame → rectified right frame.
    pub rect_right_from_cam_right: Matrix3<f64>,
    /// `P_l`, 3×4, pixels (ROS `projection_matrix`, `Tx = 0`).
    pub projection_left: Matrix3x4<f64>,
    /// `P_r`, 3×4, pixels (`Tx = −fx·B`).
    pub projection_right: Matrix3x4<f64>,
    /// Size of the rectified images in pixels (width, height).
    pub rectified_size: (u32, u32),
}

/// A calibrated, rectified stereo pair. Built by the file parsers, by
/// [`StereoRig::from_parts`] or by [`StereoRig::from_bouguet`]; immutable afterwards, so its
/// invariants (rotations orthonormal, focal lengths positive, baseline positive, rectified rows
/// aligned) hold for its lifetime.
#[derive(Clone, Debug, PartialEq)]
pub struct StereoRig {
    name: String,
    parts: RigParts,
    baseline_m: f64,
    source: RectificationSource,
    notes: Vec<String>,
    /// `P[:, :3] · R` per camera: raw normalised ray → homogeneous rectified pixel.
    rect_pixel_from_ray: [Matrix3<f64>; 2],
    /// Inverse of `rect_pixel_from_ray`: rectified pixel → raw ray.
    ray_from_rect_pixel: [Matrix3<f64>; 2],
}

pub(crate) fn rotation_check(file: &str, key: &str, r: &Matrix3<f64>) -> Result<()> {
    let e = (r.transpose() * r - Matrix3::identity()).abs().max();
    let det = r.determinant();
    if !(e <= ROTATION_TOLERANCE) || !(det > 0.0) {
        return Err(CalibError::NotARotation {
            file: file.to_string(),
            key: key.to_string(),
            orthonormality_error: e,
            det,
        });
    }
    Ok(())
}

pub(crate) fn pinhole_check(file: &str, key: &str, k: &Pinhole) -> Result<()> {
    for (name, f) in [("fx", k.fx), ("fy", k.fy)] {
        if !(f > 0.0 && f.is_finite()) {
            return Err(CalibError::BadValue {
                file: file.to_string(),
                key: key.to_string(),
                expected: format!("a positive focal length {name} in pixels"),
                found: format!("{f}"),
            });
        }
    }
    for (name, c) in [("cx", k.cx), ("cy", k.cy)] {
        if !c.is_finite() {
            return Err(CalibError::BadValue {
                file: file.to_string(),
                key: key.to_string(),
                expected: format!("a finite principal point {name}"),
                found: format!("{c}"),
            });
        }
    }
    Ok(())
}

fn projection_pinhole(p: &Matrix3x4<f64>) -> Pinhole {
    Pinhole {
        fx: p[(0, 0)],
        fy: p[(1, 1)],
        cx: p[(0, 2)],
        cy: p[(1, 2)],
    }
}

fn projection_check(file: &str, key: &str, p: &Matrix3x4<f64>) -> Result<()> {
    let shape_ok = p[(0, 1)] == 0.0
        && p[(1, 0)] == 0.0
        && p[(2, 0)] == 0.0
        && p[(2, 1)] == 0.0
        && p[(2, 2)] == 1.0
        && p[(1, 3)] == 0.0
        && p[(2, 3)] == 0.0
        && p.iter().all(|v| v.is_finite());
    if !shape_ok {
        return Err(CalibError::BadValue {
            file: file.to_string(),
            key: key.to_string(),
            expected: "a rectified projection [[fx, 0, cx, Tx], [0, fy, cy, 0], [0, 0, 1, 0]]"
                .to_string(),
            found: format!("{:?}", p.transpose().as_slice()),
        });
    }
    pinhole_check(file, key, &projection_pinhole(p))
}

impl StereoRig {
    /// Builds a rig whose rectification is known (from a file, or from a simulator that chose
    /// it). `name` identifies the origin in errors and `calib show` (a file name, `sim:room`).
    ///
    /// Checks: focal lengths positive; rotations orthonormal within [`ROTATION_TOLERANCE`];
    /// projections of the rectified form with `Tx_l = 0`; baseline `−P_r[0][3]/P_r[0][0] > 0`;
    /// the two rectified cameras share `fy` and `cy` (otherwise rows do not align). The
    /// extrinsics are not checked against the rectification here; the parsers do that.
    pub fn from_parts(
        name: &str,
        parts: RigParts,
        source: RectificationSource,
    ) -> Result<StereoRig> {
        pinhole_check(name, "left camera_matrix", parts.left.pinhole())?;
        pinhole_check(name, "right camera_matrix", parts.right.pinhole())?;
        rotation_check(
            name,
            "left rectification_matrix",
            &parts.rect_left_from_cam_left,
        )?;
        rotation_check(
            name,
            "right rectification_matrix",
            &parts.rect_right_from_cam_right,
        )?;
        rotation_check(
            name,
            "T_right_left rotation",
            &parts.cam_right_from_cam_left.rotation,
        )?;
        projection_check(name, "left projection_matrix", &parts.projection_left)?;
        projection_check(name, "right projection_matrix", &parts.projection_right)?;
        let (pl, pr) = (&parts.projection_left, &parts.projection_right);
        if pl[(0, 3)] != 0.0 {
            return Err(CalibError::BadValue {
                file: name.to_string(),
                key: "left projection_matrix[0][3]".to_string(),
                expected: "0 (the left camera is the reference)".to_string(),
                found: format!("{}", pl[(0, 3)]),
            });
        }
        let baseline_m = -pr[(0, 3)] / pr[(0, 0)];
        if !(baseline_m > 0.0 && baseline_m.is_finite()) {
            return Err(CalibError::BadBaseline {
                file: name.to_string(),
                key: "right projection_matrix[0][3]".to_string(),
                baseline_m,
            });
        }
        let rel = |a: f64, b: f64| (a - b).abs() / a.abs().max(b.abs());
        if rel(pl[(1, 1)], pr[(1, 1)]) > 1e-9 || (pl[(1, 2)] - pr[(1, 2)]).abs() > 1e-6 {
            return Err(CalibError::Geometry {
                file: name.to_string(),
                what: format!(
                    "left and right projection_matrix must share fy and cy so rectified rows \
                     align; found fy {} / {}, cy {} / {}",
                    pl[(1, 1)],
                    pr[(1, 1)],
                    pl[(1, 2)],
                    pr[(1, 2)]
                ),
            });
        }
        let (w, h) = parts.rectified_size;
        for (cam, m) in [("left", &parts.left), ("right", &parts.right)] {
            if m.width() == 0 || m.height() == 0 {
                return Err(CalibError::BadValue {
                    file: name.to_string(),
                    key: format!("{cam} image size"),
                    expected: "a positive width and height".to_string(),
                    found: format!("{}x{}", m.width(), m.height()),
                });
            }
        }
        if w == 0 || h == 0 {
            return Err(CalibError::BadValue {
                file: name.to_string(),
                key: "rectified image size".to_string(),
                expected: "a positive width and height".to_string(),
                found: format!("{w}x{h}"),
            });
        }
        let m_l = pl.fixed_view::<3, 3>(0, 0) * parts.rect_left_from_cam_left;
        let m_r = pr.fixed_view::<3, 3>(0, 0) * parts.rect_right_from_cam_right;
        // Invertible: a rotation times an upper-triangular matrix with positive diagonal
        // (fx, fy, 1), both checked above.
        let inv = |m: &Matrix3<f64>| m.try_inverse().expect("P·R is invertible (checked above)");
        let rect_pixel_from_ray = [m_l, m_r];
        let ray_from_rect_pixel = [inv(&m_l), inv(&m_r)];
        Ok(StereoRig {
            name: name.to_string(),
            parts,
            baseline_m,
            source,
            notes: Vec::new(),
            rect_pixel_from_ray,
            ray_from_rect_pixel,
        })
    }

    /// Builds a rig from two raw cameras and their extrinsics, computing the rectification with
    /// Bouguet's method ([`crate::stereo_rectify`], OpenCV `stereoRectify` semantics). The
    /// rectified image size is the left raw size. Errors when the right camera is not at +x of
    /// the left one (`cam_right_from_cam_left.translation_m.x` must be negative), when the
    /// rotation is not one, or when the pair cannot be rectified side by side.
    pub fn from_bouguet(
        name: &str,
        left: CameraModel,
        right: CameraModel,
        cam_right_from_cam_left: RigidTransform,
        opts: &RectifyOptions,
    ) -> Result<StereoRig> {
        Self::bouguet_keyed(
            name,
            "cam_right_from_cam_left",
            left,
            right,
            cam_right_from_cam_left,
            opts,
        )
    }

    /// [`StereoRig::from_bouguet`] with the file key of the extrinsics, for error messages.
    pub(crate) fn bouguet_keyed(
        name: &str,
        key: &str,
        left: CameraModel,
        right: CameraModel,
        cam_right_from_cam_left: RigidTransform,
        opts: &RectifyOptions,
    ) -> Result<StereoRig> {
        pinhole_check(name, "left intrinsics", left.pinhole())?;
        pinhole_check(name, "right intrinsics", right.pinhole())?;
        rotation_check(
            name,
            &format!("{key} rotation"),
            &cam_right_from_cam_left.rotation,
        )?;
        let t = cam_right_from_cam_left.translation_m;
        // The left camera centre seen from the right camera is t; it must be at −x.
        let baseline_m = -t.x;
        if !(baseline_m > 0.0) {
            return Err(CalibError::BadBaseline {
                file: name.to_string(),
                key: format!("{key} translation"),
                baseline_m,
            });
        }
        let rect = stereo_rectify(&left, &right, &cam_right_from_cam_left, opts).map_err(|e| {
            CalibError::Geometry {
                file: name.to_string(),
                what: format!("{key}: {e}"),
            }
        })?;
        let rectified_size = (left.width(), left.height());
        StereoRig::from_parts(
            name,
            RigParts {
                left,
                right,
                cam_right_from_cam_left,
                rect_left_from_cam_left: rect.rect_left_from_cam_left,
                rect_right_from_cam_right: rect.rect_right_from_cam_right,
                projection_left: rect.projection_left,
                projection_right: rect.projection_right,
                rectified_size,
            },
            RectificationSource::Bouguet { alpha: opts.alpha },
        )
    }

    /// Adds a remark shown by `calib show` (which key a value came from, a quirk worked
    /// around).
    pub fn with_note(mut self, note: impl Into<String>) -> StereoRig {
        self.notes.push(note.into());
        self
    }

    /// Where the rig came from (file name or a program's label).
    pub fn name(&self) -> &str {
        &self.name
    }

    /// Remarks recorded while the rig was built.
    pub fn notes(&self) -> &[String] {
        &self.notes
    }

    /// All parts, as given.
    pub fn parts(&self) -> &RigParts {
        &self.parts
    }

    /// Raw left camera.
    pub fn left(&self) -> &CameraModel {
        &self.parts.left
    }

    /// Raw right camera.
    pub fn right(&self) -> &CameraModel {
        &self.parts.right
    }

    /// The raw camera `id`.
    pub fn camera(&self, id: CameraId) -> &CameraModel {
        match id {
            CameraId::Left => &self.parts.left,
            CameraId::Right => &self.parts.right,
        }
    }

    /// `T_{right ← left}` between the raw camera frames, metres.
    pub fn cam_right_from_cam_left(&self) -> &RigidTransform {
        &self.parts.cam_right_from_cam_left
    }

    /// Rectifying rotation of camera `id`: raw camera frame → rectified frame.
    pub fn rect_from_cam(&self, id: CameraId) -> &Matrix3<f64> {
        match id {
            CameraId::Left => &self.parts.rect_left_from_cam_left,
            CameraId::Right => &self.parts.rect_right_from_cam_right,
        }
    }

    /// Rectified 3×4 projection of camera `id` (ROS `projection_matrix`).
    pub fn projection(&self, id: CameraId) -> &Matrix3x4<f64> {
        match id {
            CameraId::Left => &self.parts.projection_left,
            CameraId::Right => &self.parts.projection_right,
        }
    }

    /// Rectified intrinsics of camera `id` (`fx = P[0][0]`, `fy = P[1][1]`, `cx = P[0][2]`,
    /// `cy = P[1][2]`). The two cameras share `fy` and `cy`; `cx` may differ when the
    /// rectification is not zero-disparity (TUM-VIE, M3ED files).
    pub fn rectified(&self, id: CameraId) -> Pinhole {
        projection_pinhole(self.projection(id))
    }

    /// Rectified image size in pixels (width, height), the same for both cameras.
    pub fn rectified_size(&self) -> (u32, u32) {
        self.parts.rectified_size
    }

    /// Stereo baseline in metres, positive: the right camera's rectified centre is at
    /// `(+B, 0, 0)` in the rectified left frame. SDEVO's `−P_r[0][3] / P_r[0][0]`.
    pub fn baseline_m(&self) -> f64 {
        self.baseline_m
    }

    /// How the rectification was obtained.
    pub fn rectification_source(&self) -> RectificationSource {
        self.source
    }

    /// `P[:, :3] · R` of camera `id`: maps a raw normalised ray `[x, y, 1]` to a homogeneous
    /// rectified pixel.
    pub fn rect_pixel_from_ray(&self, id: CameraId) -> &Matrix3<f64> {
        &self.rect_pixel_from_ray[id.index()]
    }

    /// Rectified sub-pixel position of a raw pixel, computed exactly (no table): undistort,
    /// rotate by `R`, project with `P`. The result may lie outside the rectified image.
    pub fn rectify_point(
        &self,
        id: CameraId,
        px_raw: [f64; 2],
    ) -> Result<[f64; 2], UndistortError> {
        let ray = self.camera(id).unproject(px_raw)?;
        let q = self.rect_pixel_from_ray[id.index()] * Vector3::new(ray[0], ray[1], ray[2]);
        if !(q.z > 0.0) {
            return Err(UndistortError::OutOfDomain);
        }
        Ok([q.x / q.z, q.y / q.z])
    }

    /// Raw pixel of a rectified pixel (the inverse of [`StereoRig::rectify_point`]); `None`
    /// when the rectified pixel's ray points behind the raw camera.
    pub fn unrectify_point(&self, id: CameraId, px_rect: [f64; 2]) -> Option<[f64; 2]> {
        let ray = self.ray_from_rect_pixel[id.index()] * Vector3::new(px_rect[0], px_rect[1], 1.0);
        self.camera(id).project([ray.x, ray.y, ray.z])
    }

    /// Errors when the calibration's raw size for `camera` differs from an event source's
    /// sensor size (`source_name` names that source in the message).
    pub fn check_resolution(
        &self,
        camera: CameraId,
        width: u32,
        height: u32,
        source_name: &str,
    ) -> Result<()> {
        let m = self.camera(camera);
        if (m.width(), m.height()) != (width, height) {
            return Err(CalibError::ResolutionMismatch {
                file: self.name.clone(),
                camera,
                file_width: m.width(),
                file_height: m.height(),
                source_width: width,
                source_height: height,
                source_name: source_name.to_string(),
            });
        }
        Ok(())
    }
}
