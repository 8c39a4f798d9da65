//! The simulated cameras: a pinhole with radial-tangential distortion per camera (the OpenCV
//! `plumb_bob` model that `calib` implements), sensor presets, and the unrectified stereo pair.
//!
//! Conventions (`calib`, `shared/spec/datasets.md` §0): OpenCV camera axes (x right, y down,
//! z forward); pixel `(0, 0)` is the centre of the top-left pixel.

use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};

use crate::SimError;
use crate::esim::EventConfig;

/// A raw (distorted) camera: pinhole intrinsics in pixels and radtan coefficients
/// `[k1, k2, p1, p2, k3]` (the layout of `calib::PinholeRadtan`).
#[derive(Copy, Clone, Debug, PartialEq)]
pub struct Lens {
    /// Image width in pixels.
    pub width: u32,
    /// Image height in pixels.
    pub height: u32,
    /// Focal length along x, pixels.
    pub fx: f64,
    /// Focal length along y, pixels.
    pub fy: f64,
    /// Principal point x, pixels.
    pub cx: f64,
    /// Principal point y, pixels.
    pub cy: f64,
    /// `[k1, k2, p1, p2, k3]`.
    pub coeffs: [f64; 5],
}

impl Lens {
    /// Distorts normalised coordinates (OpenCV radtan).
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

    /// The same camera as a `calib` model.
    pub fn to_calib(&self) -> calib::CameraModel {
        calib::CameraModel::PinholeRadtan(calib::PinholeRadtan {
            width: self.width,
            height: self.height,
            pinhole: calib::Pinhole {
                fx: self.fx,
                fy: self.fy,
                cx: self.cx,
                cy: self.cy,
            },
            coeffs: self.coeffs,
        })
    }

    /// Projects a point in this camera's frame (metres) to a raw pixel; `None` behind the camera
    /// (`z ≤ 1 mm`).
    #[inline]
    pub fn project(&self, p_in_cam: &Vector3<f64>) -> Option<[f64; 2]> {
        if p_in_cam.z <= 1e-3 {
            return None;
        }
        let [xd, yd] = self.distort([p_in_cam.x / p_in_cam.z, p_in_cam.y / p_in_cam.z]);
        Some([self.fx * xd + self.cx, self.fy * yd + self.cy])
    }

    /// Undistorts a raw pixel to normalised coordinates `(x/z, y/z)` by Gauss–Newton on the
    /// forward model (converges to 1e-12 for the distortion of the presets over the whole
    /// sensor). `None` when it does not converge.
    pub fn unproject(&self, px: [f64; 2]) -> Option<[f64; 2]> {
        let target = [(px[0] - self.cx) / self.fx, (px[1] - self.cy) / self.fy];
        let mut x = target;
        for _ in 0..30 {
            let d = self.distort(x);
            let r = [d[0] - target[0], d[1] - target[1]];
            if r[0].abs() < 1e-14 && r[1].abs() < 1e-14 {
                return Some(x);
            }
            // Numerical Jacobian is plenty here (called once per pixel at start-up).
            let h = 1e-7;
            let dx = self.distort([x[0] + h, x[1]]);
            let dy = self.distort([x[0], x[1] + h]);
            let j = [
                [(dx[0] - d[0]) / h, (dy[0] - d[0]) / h],
                [(dx[1] - d[1]) / h, (dy[1] - d[1]) / h],
            ];
            let det = j[0][0] * j[1][1] - j[0][1] * j[1][0];
            if det.abs() < 1e-12 {
                return None;
            }
            x[0] -= (j[1][1] * r[0] - j[0][1] * r[1]) / det;
            x[1] -= (-j[1][0] * r[0] + j[0][0] * r[1]) / det;
        }
        let d = self.distort(x);
        ((d[0] - target[0]).abs() < 1e-9 && (d[1] - target[1]).abs() < 1e-9).then_some(x)
    }
}

/// A named camera preset: sensor size, a typical lens and the event-sensor defaults.
#[derive(Clone, Debug, PartialEq)]
pub struct CameraPreset {
    /// Preset name as given on the command line.
    pub name: &'static str,
    /// Model name written into `CameraInfo::model`.
    pub model: &'static str,
    /// The left lens; the right one is perturbed from it per seed.
    pub lens: Lens,
    /// Default stereo baseline in metres.
    pub baseline_m: f64,
    /// Default event-sensor parameters.
    pub events: EventConfig,
}

/// Names accepted by [`CameraPreset::by_name`].
pub const PRESET_NAMES: [&str; 4] = ["davis240", "davis346", "gen3-vga", "imx636-hd"];

impl CameraPreset {
    /// Looks a preset up by name (`davis240`, `davis346`, `gen3-vga`, `imx636-hd`).
    pub fn by_name(name: &str) -> Result<CameraPreset, SimError> {
        let ev = EventConfig::default();
        Ok(match name {
            // The rpg stereo DAVIS rig (datasets.md §5.1): 196.6 px focal length, strong
            // barrel distortion, 0.148 m baseline. DAVIS240C: 18.5 µm pixels, refractory about
            // 1 ms at default biases, ~0.1–0.2 Hz background activity.
            "davis240" => CameraPreset {
                name: "davis240",
                model: "DAVIS240C (simulated)",
                lens: Lens {
                    width: 240,
                    height: 180,
                    fx: 196.6,
                    fy: 196.7,
                    cx: 119.5,
                    cy: 89.5,
                    coeffs: [-0.3367, 0.1118, -0.0014, -0.00046, 0.0],
                },
                baseline_m: 0.148,
                events: EventConfig {
                    refractory_us: 1000.0,
                    background_rate_hz: 0.15,
                    ..ev
                },
            },
            // MVSEC indoor_flying left DAVIS346 (datasets.md §5.2): 226.4 px, 0.10 m baseline.
            "davis346" => CameraPreset {
                name: "davis346",
                model: "DAVIS346 (simulated)",
                lens: Lens {
                    width: 346,
                    height: 260,
                    fx: 226.4,
                    fy: 226.2,
                    cx: 172.5,
                    cy: 129.5,
                    coeffs: [-0.048, 0.011, 0.0003, -0.0002, 0.0],
                },
                baseline_m: 0.10,
                events: EventConfig {
                    refractory_us: 800.0,
                    background_rate_hz: 0.2,
                    ..ev
                },
            },
            // Prophesee Gen3 VGA (DSEC event cameras, 640×480, ~555 px with their 4 mm lens).
            // Gen3: pixel latency and refractory of a few hundred µs, BA about 0.1 Hz.
            "gen3-vga" => CameraPreset {
                name: "gen3-vga",
                model: "Prophesee Gen3 VGA (simulated)",
                lens: Lens {
                    width: 640,
                    height: 480,
                    fx: 555.0,
                    fy: 555.0,
                    cx: 319.5,
                    cy: 239.5,
                    coeffs: [-0.093, 0.19, 0.0001, 0.0002, 0.0],
                },
                baseline_m: 0.12,
                events: EventConfig {
                    refractory_us: 300.0,
                    background_rate_hz: 0.1,
                    ..ev
                },
            },
            // Sony IMX636 HD (EVK4, 4.86 µm pixels; ~1030 px as in M3ED's 1280×720 cameras).
            "imx636-hd" => CameraPreset {
                name: "imx636-hd",
                model: "Sony IMX636 HD (simulated)",
                lens: Lens {
                    width: 1280,
                    height: 720,
                    fx: 1030.0,
                    fy: 1030.0,
                    cx: 639.5,
                    cy: 359.5,
                    coeffs: [-0.05, 0.08, 0.0, 0.0, 0.0],
                },
                baseline_m: 0.12,
                events: EventConfig {
                    refractory_us: 100.0,
                    background_rate_hz: 0.05,
                    ..ev
                },
            },
            other => {
                return Err(SimError::UnknownPreset {
                    name: other.to_string(),
                    allowed: PRESET_NAMES.join(", "),
                });
            }
        })
    }
}

/// The simulated, unrectified stereo pair.
#[derive(Clone, Debug, PartialEq)]
pub struct Rig {
    /// Left (reference) lens.
    pub left: Lens,
    /// Right lens (slightly different intrinsics, like a real second unit).
    pub right: Lens,
    /// Extrinsics: `p_in_right = cam_right_from_cam_left · p_in_left`; translation ≈ (−B, 0, 0).
    pub cam_right_from_cam_left: Isometry3<f64>,
}

impl Rig {
    /// Builds the pair from a preset: the right lens differs by up to ±1 % in focal length and
    /// ±2 px in principal point, and the right camera is rotated by `rotation_deg` about a
    /// random axis, all drawn from `seed`.
    pub fn from_preset(
        preset: &CameraPreset,
        baseline_m: f64,
        rotation_deg: f64,
        seed: u64,
    ) -> Result<Rig, SimError> {
        if !(baseline_m > 0.0 && baseline_m.is_finite() && baseline_m <= 10.0) {
            return Err(SimError::BadParameter {
                name: "baseline_m",
                value: baseline_m,
                allowed: "a stereo baseline in (0, 10] metres".to_string(),
            });
        }
        if !(rotation_deg.is_finite() && (0.0..=10.0).contains(&rotation_deg)) {
            return Err(SimError::BadParameter {
                name: "rig_rotation_deg",
                value: rotation_deg,
                allowed: "a relative rotation in [0, 10] degrees".to_string(),
            });
        }
        let mut rng = crate::rng::Rng::derive(seed, 0x0052_4947);
        let left = preset.lens;
        let mut right = left;
        let scale = 1.0 + rng.range(-0.01, 0.01);
        right.fx *= scale;
        right.fy *= scale * (1.0 + rng.range(-0.001, 0.001));
        right.cx += rng.range(-2.0, 2.0);
        right.cy += rng.range(-2.0, 2.0);
        for c in right.coeffs.iter_mut().take(2) {
            *c *= 1.0 + rng.range(-0.05, 0.05);
        }
        let axis = Vector3::new(rng.normal(), rng.normal(), rng.normal());
        let rotation = if axis.norm() > 1e-9 {
            UnitQuaternion::from_scaled_axis(axis.normalize() * rotation_deg.to_radians())
        } else {
            UnitQuaternion::identity()
        };
        // Right camera centre sits at +B along the left x axis: t = −R·(B, 0, 0).
        let centre_in_left = Point3::new(baseline_m, 0.0, 0.0);
        let t = -(rotation * centre_in_left.coords);
        Ok(Rig {
            left,
            right,
            cam_right_from_cam_left: Isometry3::from_parts(Translation3::from(t), rotation),
        })
    }

    /// The lens of camera `id`.
    pub fn lens(&self, id: events::CameraId) -> &Lens {
        match id {
            events::CameraId::Left => &self.left,
            events::CameraId::Right => &self.right,
        }
    }

    /// `cam_from_cam_left` of camera `id` (identity for the left camera).
    pub fn cam_from_cam_left(&self, id: events::CameraId) -> Isometry3<f64> {
        match id {
            events::CameraId::Left => Isometry3::identity(),
            events::CameraId::Right => self.cam_right_from_cam_left,
        }
    }

    /// The pair as a `calib::StereoRig`, rectified with Bouguet's method (OpenCV
    /// `stereoRectify` semantics, `alpha = 0`, zero disparity at infinity).
    pub fn to_calib(&self, name: &str) -> Result<calib::StereoRig, SimError> {
        let m = self.cam_right_from_cam_left.to_homogeneous();
        let extrinsics = calib::RigidTransform {
            rotation: m.fixed_view::<3, 3>(0, 0).into_owned(),
            translation_m: m.fixed_view::<3, 1>(0, 3).into_owned(),
        };
        Ok(calib::StereoRig::from_bouguet(
            name,
            self.left.to_calib(),
            self.right.to_calib(),
            extrinsics,
            &calib::RectifyOptions::default(),
        )?)
    }

    /// Distance between the camera centres in metres.
    pub fn baseline_m(&self) -> f64 {
        self.cam_right_from_cam_left
            .inverse()
            .translation
            .vector
            .norm()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn unproject_inverts_project_over_every_preset() {
        for name in PRESET_NAMES {
            let lens = CameraPreset::by_name(name).unwrap().lens;
            for &(u, v) in &[
                (0.0, 0.0),
                (lens.width as f64 - 1.0, lens.height as f64 - 1.0),
                (lens.cx, lens.cy),
                (3.0, 170.0),
            ] {
                let xn = lens.unproject([u, v]).expect("converges");
                let p = lens
                    .project(&Vector3::new(xn[0] * 2.0, xn[1] * 2.0, 2.0))
                    .unwrap();
                assert!(
                    (p[0] - u).abs() < 1e-6 && (p[1] - v).abs() < 1e-6,
                    "{name}: {p:?} vs {u},{v}"
                );
            }
        }
    }

    #[test]
    fn lens_agrees_with_calib_and_the_rig_rectifies() {
        for name in PRESET_NAMES {
            let p = CameraPreset::by_name(name).unwrap();
            let rig = Rig::from_preset(&p, p.baseline_m, 0.5, 11).unwrap();
            let model = rig.right.to_calib();
            for &pt in &[[0.3, -0.2, 1.5], [-0.5, 0.4, 2.0], [0.0, 0.0, 3.0]] {
                let a = rig.right.project(&Vector3::from(pt)).unwrap();
                let b = model.project(pt).unwrap();
                assert!(
                    (a[0] - b[0]).abs() < 1e-9 && (a[1] - b[1]).abs() < 1e-9,
                    "{name}: {a:?} vs {b:?}"
                );
            }
            let stereo = rig.to_calib("test").unwrap();
            assert!((stereo.baseline_m() - p.baseline_m).abs() < 1e-9, "{name}");
        }
    }

    #[test]
    fn rig_has_the_requested_baseline_and_rejects_bad_ones() {
        let p = CameraPreset::by_name("davis240").unwrap();
        let rig = Rig::from_preset(&p, 0.2, 1.0, 3).unwrap();
        assert!((rig.baseline_m() - 0.2).abs() < 1e-12);
        let angle = rig.cam_right_from_cam_left.rotation.angle().to_degrees();
        assert!((angle - 1.0).abs() < 1e-9);
        let err = Rig::from_preset(&p, 0.0, 1.0, 3).unwrap_err().to_string();
        assert!(err.contains("baseline") && err.contains("(0, 10]"), "{err}");
        assert!(
            CameraPreset::by_name("kinect")
                .unwrap_err()
                .to_string()
                .contains("davis240, davis346")
        );
    }
}
