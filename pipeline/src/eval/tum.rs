//! TUM trajectory text: `timestamp tx ty tz qx qy qz qw` per line (datasets.md §6.1).

use std::fmt::Write as _;

use super::EvalError;
use super::geom::{Pose, QUAT_EPS, Vec3};

/// How [`Trajectory::parse_tum_with`] treats a stamp equal to the previous one.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum DuplicateStamps {
    /// An error naming both lines (the default).
    #[default]
    Reject,
    /// Keep both poses in file order, as evo does (its nearest-stamp search then picks one of
    /// them; the TUM RGB-D scripts, which read into a dictionary, keep the later one).
    Keep,
}

/// Options of the TUM reader.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct TumOptions {
    /// Repeated timestamps: rejected unless [`DuplicateStamps::Keep`].
    pub duplicate_stamps: DuplicateStamps,
}

/// A timed trajectory: poses `world_from_camera` with timestamps in seconds, sorted by time
/// (non-decreasing; strictly increasing unless built with [`DuplicateStamps::Keep`]).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Trajectory {
    stamps: Vec<f64>,
    positions: Vec<Vec3>,
    quats_xyzw: Vec<[f64; 4]>,
    poses: Vec<Pose>,
}

fn fields(line: &str) -> impl Iterator<Item = &str> {
    line.split(|c: char| c.is_ascii_whitespace() || c == ',')
        .filter(|s| !s.is_empty())
}

const COLUMNS: [&str; 8] = ["timestamp", "tx", "ty", "tz", "qx", "qy", "qz", "qw"];

impl Trajectory {
    /// An empty trajectory.
    pub fn new() -> Trajectory {
        Trajectory::default()
    }

    /// Appends a pose. The stamp must be finite and later than the last one (equal only with
    /// `allow_duplicate`), the position finite and the quaternion finite and non-zero (any norm;
    /// it is normalised as evo does).
    pub fn push(
        &mut self,
        stamp: f64,
        position: Vec3,
        quat_xyzw: [f64; 4],
    ) -> Result<(), EvalError> {
        self.push_checked(stamp, position, quat_xyzw, false, self.len() + 1)
    }

    fn push_checked(
        &mut self,
        stamp: f64,
        position: Vec3,
        quat_xyzw: [f64; 4],
        allow_duplicate: bool,
        line: usize,
    ) -> Result<(), EvalError> {
        let bad = |reason: String| EvalError::Malformed { line, reason };
        if !stamp.is_finite() {
            return Err(bad(format!("timestamp {stamp} is not finite")));
        }
        if position
            .iter()
            .chain(quat_xyzw.iter())
            .any(|v| !v.is_finite())
        {
            return Err(bad("position or quaternion is not finite".into()));
        }
        let n2: f64 = quat_xyzw.iter().map(|v| v * v).sum();
        if n2 < QUAT_EPS {
            return Err(bad(format!(
                "quaternion {quat_xyzw:?} has (near) zero norm; expected a unit quaternion qx qy qz qw"
            )));
        }
        if let Some(&prev) = self.stamps.last() {
            if stamp < prev {
                return Err(EvalError::Unsorted {
                    line,
                    stamp,
                    previous: prev,
                });
            }
            if stamp == prev && !allow_duplicate {
                return Err(EvalError::DuplicateStamp { line, stamp });
            }
        }
        self.stamps.push(stamp);
        self.positions.push(position);
        self.quats_xyzw.push(quat_xyzw);
        self.poses.push(Pose::from_tum(position, quat_xyzw));
        Ok(())
    }

    /// Parses TUM text, rejecting repeated stamps. See [`Trajectory::parse_tum_with`].
    pub fn parse_tum(text: &str) -> Result<Trajectory, EvalError> {
        Trajectory::parse_tum_with(text, TumOptions::default())
    }

    /// Parses TUM text: one pose per line, `timestamp tx ty tz qx qy qz qw` (seconds, metres,
    /// Hamilton quaternion scalar last). Fields are separated by spaces, tabs or commas; lines
    /// whose first non-blank character is `#` and blank lines are skipped; a UTF-8 byte-order
    /// mark is skipped. Errors name the 1-based line: a field count other than 8, a field that
    /// is not a number, non-finite values, a zero quaternion, a stamp earlier than the one
    /// before (unsorted) or, unless allowed, equal to it; an input with no pose is
    /// [`EvalError::Empty`].
    pub fn parse_tum_with(text: &str, options: TumOptions) -> Result<Trajectory, EvalError> {
        let text = text.strip_prefix('\u{feff}').unwrap_or(text);
        let mut traj = Trajectory::new();
        for (index, raw) in text.lines().enumerate() {
            let line = index + 1;
            let trimmed = raw.trim();
            if trimmed.is_empty() || trimmed.starts_with('#') {
                continue;
            }
            let mut v = [0.0f64; 8];
            let mut count = 0;
            for field in fields(trimmed) {
                if count < 8 {
                    v[count] = field.parse::<f64>().map_err(|_| EvalError::Malformed {
                        line,
                        reason: format!("{} {field:?} is not a number", COLUMNS[count]),
                    })?;
                }
                count += 1;
            }
            if count != 8 {
                return Err(EvalError::Malformed {
                    line,
                    reason: format!(
                        "expected 8 fields (timestamp tx ty tz qx qy qz qw), found {count}"
                    ),
                });
            }
            traj.push_checked(
                v[0],
                [v[1], v[2], v[3]],
                [v[4], v[5], v[6], v[7]],
                options.duplicate_stamps == DuplicateStamps::Keep,
                line,
            )?;
        }
        if traj.is_empty() {
            return Err(EvalError::Empty);
        }
        Ok(traj)
    }

    /// Parses TUM bytes (UTF-8). See [`Trajectory::parse_tum_with`].
    pub fn parse_tum_bytes(bytes: &[u8], options: TumOptions) -> Result<Trajectory, EvalError> {
        let text = std::str::from_utf8(bytes).map_err(|e| {
            let line = bytes[..e.valid_up_to()]
                .iter()
                .filter(|&&b| b == b'\n')
                .count()
                + 1;
            EvalError::Malformed {
                line,
                reason: "not UTF-8 text".into(),
            }
        })?;
        Trajectory::parse_tum_with(text, options)
    }

    /// The trajectory as TUM text, one line per pose, every number in Rust's shortest
    /// round-trip form (parsing the text back gives the same values bit for bit).
    pub fn to_tum_string(&self) -> String {
        let mut s = String::with_capacity(self.len() * 96);
        for i in 0..self.len() {
            let p = self.positions[i];
            let q = self.quats_xyzw[i];
            let _ = writeln!(
                s,
                "{} {} {} {} {} {} {} {}",
                self.stamps[i], p[0], p[1], p[2], q[0], q[1], q[2], q[3]
            );
        }
        s
    }

    /// Number of poses.
    pub fn len(&self) -> usize {
        self.stamps.len()
    }

    /// True when there is no pose.
    pub fn is_empty(&self) -> bool {
        self.stamps.is_empty()
    }

    /// Timestamps (s), non-decreasing.
    pub fn stamps(&self) -> &[f64] {
        &self.stamps
    }

    /// Positions (m): the translation of each pose.
    pub fn positions(&self) -> &[Vec3] {
        &self.positions
    }

    /// Quaternions `[qx, qy, qz, qw]` as given (not normalised).
    pub fn quats_xyzw(&self) -> &[[f64; 4]] {
        &self.quats_xyzw
    }

    /// The poses as rotation matrices and translations (quaternions normalised as evo does).
    pub fn poses(&self) -> &[Pose] {
        &self.poses
    }

    /// The travelled path length (m): sum of distances between consecutive positions.
    pub fn path_length(&self) -> f64 {
        self.positions
            .windows(2)
            .map(|w| super::geom::norm3(super::geom::sub3(w[0], w[1])))
            .sum()
    }

    /// Every pose conjugated by `D = diag(−1, −1, 1)`: `T ↦ D T D`, i.e. positions
    /// `(−x, −y, z)` and quaternions `(−qx, −qy, qz, qw)`. datasets.md §6.8: the DSEC 04a–04f
    /// ground truth shipped by SDEVO/ESVO2 is in an x-left, y-up camera convention and needs this
    /// before RPE against a left-camera (x-right, y-down) estimate.
    pub fn flipped_xy(&self) -> Trajectory {
        let mut out = self.clone();
        for i in 0..out.len() {
            let p = out.positions[i];
            let q = out.quats_xyzw[i];
            out.positions[i] = [-p[0], -p[1], p[2]];
            out.quats_xyzw[i] = [-q[0], -q[1], q[2], q[3]];
            out.poses[i] = Pose::from_tum(out.positions[i], out.quats_xyzw[i]);
        }
        out
    }

    /// The poses at `indices`, in that order (an index may repeat).
    pub fn select(&self, indices: &[usize]) -> Trajectory {
        Trajectory {
            stamps: indices.iter().map(|&i| self.stamps[i]).collect(),
            positions: indices.iter().map(|&i| self.positions[i]).collect(),
            quats_xyzw: indices.iter().map(|&i| self.quats_xyzw[i]).collect(),
            poses: indices.iter().map(|&i| self.poses[i]).collect(),
        }
    }
}
