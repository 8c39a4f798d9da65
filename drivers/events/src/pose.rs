//! Rigid poses, kept dependency-free (the pipeline converts to its own Lie-group types).

/// A rigid transform `target_from_source`: `p_target = R · p_source + t`.
/// Quaternion in Hamilton convention, `(x, y, z, w)` order as in TUM files and ROS.
#[derive(Copy, Clone, Debug, PartialEq)]
pub struct Pose {
    /// Translation in metres.
    pub translation: [f64; 3],
    /// Unit quaternion `(x, y, z, w)`.
    pub rotation_xyzw: [f64; 4],
}

impl Pose {
    /// The identity transform.
    pub const IDENTITY: Pose = Pose {
        translation: [0.0; 3],
        rotation_xyzw: [0.0, 0.0, 0.0, 1.0],
    };
}

impl Default for Pose {
    fn default() -> Self {
        Pose::IDENTITY
    }
}

/// A pose at a sensor time: `world_from_cam_left` at `t` for trajectories.
#[derive(Copy, Clone, Debug, PartialEq)]
pub struct StampedPose {
    /// Sensor time in microseconds of the left camera.
    pub t: crate::SensorTime,
    /// `world_from_cam_left`.
    pub pose: Pose,
}
