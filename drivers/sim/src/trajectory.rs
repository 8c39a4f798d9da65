//! Camera trajectories: C²-smooth uniform cubic B-splines of position and viewing direction,
//! shaped per kind (smooth random, handheld, driving, aggressive drone), in the scene's
//! world frame. The body frame is the left camera (OpenCV axes: x right, y down, z forward).

use std::f64::consts::PI;

use nalgebra::{Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion, Vector3};

use crate::SimError;
use crate::rng::Rng;
use crate::scene::Viewpoint;

/// Names accepted by [`TrajectoryKind::by_name`].
pub const TRAJECTORY_NAMES: [&str; 4] = ["smooth", "handheld", "driving", "drone"];

/// The motion style.
#[derive(Copy, Clone, Debug, PartialEq, Eq)]
pub enum TrajectoryKind {
    /// Slow smooth random motion (control points every 1 s; ≈ 0.3 m/s, ≈ 0.3 rad/s).
    Smooth,
    /// A person walking and looking around with a hand-held rig (control points every 0.5 s,
    /// ≈ 0.5 m/s, ≈ 1 rad/s peaks) plus 5–12 Hz hand tremor of ≈ 0.1°.
    Handheld,
    /// A car along the scene's path at 6–12 m/s with small yaw changes and road vibration.
    Driving,
    /// Aggressive drone flight: control points every 0.25 s, up to ≈ 3 m/s and ≈ 4 rad/s.
    Drone,
}

impl TrajectoryKind {
    /// Parses one of [`TRAJECTORY_NAMES`].
    pub fn by_name(name: &str) -> Result<TrajectoryKind, SimError> {
        Ok(match name {
            "smooth" => TrajectoryKind::Smooth,
            "handheld" => TrajectoryKind::Handheld,
            "driving" => TrajectoryKind::Driving,
            "drone" => TrajectoryKind::Drone,
            other => {
                return Err(SimError::UnknownTrajectory {
                    name: other.to_string(),
                    allowed: TRAJECTORY_NAMES.join(", "),
                });
            }
        })
    }

    /// The name of the kind.
    pub fn name(self) -> &'static str {
        match self {
            TrajectoryKind::Smooth => "smooth",
            TrajectoryKind::Handheld => "handheld",
            TrajectoryKind::Driving => "driving",
            TrajectoryKind::Drone => "drone",
        }
    }
}

/// A uniform cubic B-spline of 3-vectors with knots every `dt_s` starting at `t = 0`.
#[derive(Clone, Debug)]
struct Spline3 {
    dt_s: f64,
    /// Control points; segment `i` uses `c[i..i + 4]`.
    c: Vec<Vector3<f64>>,
}

impl Spline3 {
    fn eval(&self, t_s: f64) -> Vector3<f64> {
        let x = (t_s / self.dt_s).max(0.0);
        let i = (x.floor() as usize).min(self.c.len() - 4);
        let u = (x - i as f64).min(1.0);
        let (u2, u3) = (u * u, u * u * u);
        let b0 = (1.0 - u).powi(3) / 6.0;
        let b1 = (3.0 * u3 - 6.0 * u2 + 4.0) / 6.0;
        let b2 = (-3.0 * u3 + 3.0 * u2 + 3.0 * u + 1.0) / 6.0;
        let b3 = u3 / 6.0;
        self.c[i] * b0 + self.c[i + 1] * b1 + self.c[i + 2] * b2 + self.c[i + 3] * b3
    }
}

/// A camera trajectory: `world_from_cam_left(t)` for `t ≥ 0`.
#[derive(Clone, Debug)]
pub struct Trajectory {
    kind: TrajectoryKind,
    /// Position of the left camera, world frame (metres).
    position: Spline3,
    /// Point looked at, world frame (metres).
    look_at: Spline3,
    /// Roll about the viewing axis, radians (x component only).
    roll: Spline3,
    /// Hand tremor: (amplitude rad, frequency Hz, phase) per rotation axis.
    tremor: Vec<[f64; 3]>,
    /// Driving: forward speed m/s along the scene path.
    forward: Option<(Vector3<f64>, f64)>,
}

impl Trajectory {
    /// A trajectory of `kind` that stays inside `viewpoint`'s free region for `duration_s`,
    /// drawn from `seed`.
    pub fn new(
        kind: TrajectoryKind,
        viewpoint: &Viewpoint,
        duration_s: f64,
        seed: u64,
    ) -> Trajectory {
        let mut rng = Rng::derive(seed, 0x5452_414A);
        let r = viewpoint.free_radius_m;
        let target_dist = (viewpoint.target - viewpoint.anchor).norm().max(0.3);
        // (knot spacing s, position amplitude as fraction of the free radius, look-at amplitude
        // as fraction of the target distance, roll amplitude rad)
        let (dt, pos_amp, look_amp, roll_amp) = match kind {
            TrajectoryKind::Smooth => (1.0, 0.5, 0.25, 0.05),
            TrajectoryKind::Handheld => (0.5, 0.3, 0.15, 0.06),
            TrajectoryKind::Driving => (1.0, 0.15, 0.05, 0.02),
            TrajectoryKind::Drone => (0.25, 0.7, 0.8, 0.4),
        };
        let n = (duration_s / dt).ceil() as usize + 4;
        let ctrl = |amp: Vector3<f64>, rng: &mut Rng| Spline3 {
            dt_s: dt,
            c: (0..n)
                .map(|_| {
                    Vector3::new(
                        rng.range(-1.0, 1.0) * amp.x,
                        rng.range(-1.0, 1.0) * amp.y,
                        rng.range(-1.0, 1.0) * amp.z,
                    )
                })
                .collect(),
        };
        // A B-spline's curve stays within the convex hull of its control points, so a control
        // box inside the free ball keeps the camera inside it.
        let box_half = pos_amp * r / 3f64.sqrt();
        let vertical = if kind == TrajectoryKind::Driving {
            0.1
        } else {
            1.0
        };
        let mut position = ctrl(
            Vector3::new(box_half, box_half, box_half * vertical),
            &mut rng,
        );
        for c in position.c.iter_mut() {
            *c += viewpoint.anchor;
        }
        let la = look_amp * target_dist;
        let mut look_at = ctrl(Vector3::new(la, la * 0.5, la * 0.6), &mut rng);
        for c in look_at.c.iter_mut() {
            *c += viewpoint.target;
        }
        let roll = ctrl(Vector3::new(roll_amp, 0.0, 0.0), &mut rng);
        let tremor = if matches!(kind, TrajectoryKind::Handheld | TrajectoryKind::Driving) {
            let amp = if kind == TrajectoryKind::Handheld {
                0.0015
            } else {
                0.003
            };
            (0..3)
                .map(|_| {
                    [
                        amp * rng.range(0.5, 1.0),
                        rng.range(5.0, 12.0),
                        rng.range(0.0, 2.0 * PI),
                    ]
                })
                .collect()
        } else {
            Vec::new()
        };
        let forward = match (kind, viewpoint.path) {
            (TrajectoryKind::Driving, Some((dir, length))) => {
                let speed = rng.range(6.0, 12.0).min(length / duration_s.max(1e-3));
                Some((dir.normalize(), speed))
            }
            _ => None,
        };
        Trajectory {
            kind,
            position,
            look_at,
            roll,
            tremor,
            forward,
        }
    }

    /// The motion style.
    pub fn kind(&self) -> TrajectoryKind {
        self.kind
    }

    /// `world_from_cam_left` at `t_s` seconds (clamped to `t ≥ 0`).
    pub fn world_from_cam_left(&self, t_s: f64) -> Isometry3<f64> {
        let t_s = t_s.max(0.0);
        let mut p = self.position.eval(t_s);
        let mut target = self.look_at.eval(t_s);
        if let Some((dir, speed)) = self.forward {
            p += dir * speed * t_s;
            target += dir * speed * t_s;
        }
        let z = (target - p).normalize();
        // Keep away from looking straight up or down, where "right" is undefined.
        let up = Vector3::z();
        let mut x = z.cross(&up);
        if x.norm() < 1e-3 {
            x = Vector3::x();
        }
        let x = x.normalize();
        let y = z.cross(&x);
        let look = Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[x, y, z]));
        let roll = self.roll.eval(t_s).x;
        let mut r = UnitQuaternion::from_rotation_matrix(&look)
            * UnitQuaternion::from_axis_angle(&Vector3::z_axis(), roll);
        if !self.tremor.is_empty() {
            let w = |k: usize| {
                let [a, f, ph] = self.tremor[k];
                a * (2.0 * PI * f * t_s + ph).sin()
            };
            r *= UnitQuaternion::from_euler_angles(w(0), w(1), w(2));
        }
        Isometry3::from_parts(Translation3::from(p), r)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn vp() -> Viewpoint {
        Viewpoint {
            anchor: Vector3::new(0.0, 0.0, 1.5),
            target: Vector3::new(0.0, 3.0, 1.0),
            free_radius_m: 1.0,
            path: Some((Vector3::y(), 200.0)),
        }
    }

    #[test]
    fn every_kind_stays_in_the_free_region_and_is_smooth() {
        for name in TRAJECTORY_NAMES {
            let kind = TrajectoryKind::by_name(name).unwrap();
            let tr = Trajectory::new(kind, &vp(), 5.0, 9);
            let mut prev = tr.world_from_cam_left(0.0);
            let dt = 0.001;
            let mut max_v: f64 = 0.0;
            let mut max_w: f64 = 0.0;
            for k in 1..5000 {
                let t = k as f64 * dt;
                let cur = tr.world_from_cam_left(t);
                let v = (cur.translation.vector - prev.translation.vector).norm() / dt;
                let w = (prev.rotation.inverse() * cur.rotation).angle() / dt;
                max_v = max_v.max(v);
                max_w = max_w.max(w);
                if kind != TrajectoryKind::Driving {
                    assert!(
                        (cur.translation.vector - vp().anchor).norm() <= 1.0 + 1e-9,
                        "{name} left the free ball"
                    );
                }
                prev = cur;
            }
            let (v_lim, w_lim) = match kind {
                TrajectoryKind::Smooth => (1.5, 1.5),
                TrajectoryKind::Handheld => (3.0, 4.0),
                TrajectoryKind::Driving => (13.0, 1.5),
                TrajectoryKind::Drone => (10.0, 12.0),
            };
            assert!(
                max_v < v_lim && max_w < w_lim,
                "{name}: v {max_v} m/s, w {max_w} rad/s"
            );
            assert!(max_v > 0.05, "{name} does not move");
        }
        assert!(
            TrajectoryKind::by_name("teleport")
                .unwrap_err()
                .to_string()
                .contains("smooth, handheld, driving, drone")
        );
    }
}
