//! Where poses go: a TUM trajectory file, JSON lines on stdout, `/pose` in an MCAP recording.

use std::io::Write;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use events::StampedPose;
use serde_json::{Value, json};

/// One TUM line: `t tx ty tz qx qy qz qw`, time in seconds.
pub fn tum_line(p: &StampedPose) -> String {
    let t = &p.pose.translation;
    let q = &p.pose.rotation_xyzw;
    format!(
        "{:.6} {:.9} {:.9} {:.9} {:.9} {:.9} {:.9} {:.9}",
        p.t.0 as f64 * 1e-6,
        t[0],
        t[1],
        t[2],
        q[0],
        q[1],
        q[2],
        q[3]
    )
}

/// A TUM trajectory file that is always complete on disk: each [`TrajectoryFile::write`]
/// writes the whole trajectory to a sibling temporary file and renames it over the target, so a
/// crash or a kill leaves the previous complete version (poses already written stay valid).
pub struct TrajectoryFile {
    path: PathBuf,
    tmp: PathBuf,
}

impl TrajectoryFile {
    /// Checks that the file can be created (and creates it empty, with a header comment).
    pub fn create(path: &Path) -> Result<TrajectoryFile> {
        let mut tmp = path.as_os_str().to_owned();
        tmp.push(".tmp");
        let f = TrajectoryFile {
            path: path.to_path_buf(),
            tmp: PathBuf::from(tmp),
        };
        f.write(&[])?;
        Ok(f)
    }

    /// Replaces the file's contents with `poses` (atomically).
    pub fn write(&self, poses: &[StampedPose]) -> Result<()> {
        let mut text = String::with_capacity(64 + poses.len() * 96);
        text.push_str("# timestamp tx ty tz qx qy qz qw (world_from_left-camera, sdevo)\n");
        for p in poses {
            text.push_str(&tum_line(p));
            text.push('\n');
        }
        self.replace_with(&text)
    }

    fn replace_with(&self, text: &str) -> Result<()> {
        let write = || -> std::io::Result<()> {
            let mut f = std::fs::File::create(&self.tmp)?;
            f.write_all(text.as_bytes())?;
            f.sync_data()?;
            std::fs::rename(&self.tmp, &self.path)
        };
        write().with_context(|| format!("writing the trajectory {}", self.path.display()))
    }
}

/// The JSON object of one pose line on stdout.
pub fn pose_json(frame: u64, p: &StampedPose, initialised: bool) -> Value {
    json!({"frame": frame, "t": p.t.0 as f64 * 1e-6,
           "position": p.pose.translation, "quaternion_xyzw": p.pose.rotation_xyzw,
           "initialised": initialised})
}

#[cfg(test)]
mod tests {
    use super::*;
    use events::{Pose, SensorTime};

    #[test]
    fn file_is_replaced_atomically_and_reads_back() {
        let dir = std::env::temp_dir().join(format!("sdevo-sinks-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("est.tum");
        let f = TrajectoryFile::create(&path).unwrap();
        assert!(
            std::fs::read_to_string(&path)
                .unwrap()
                .starts_with("# timestamp")
        );
        let p = StampedPose {
            t: SensorTime(1_500_000),
            pose: Pose {
                translation: [1.0, -2.0, 0.5],
                rotation_xyzw: [0.0, 0.0, 0.0, 1.0],
            },
        };
        f.write(&[p, p]).unwrap();
        let text = std::fs::read_to_string(&path).unwrap();
        let lines: Vec<&str> = text.lines().filter(|l| !l.starts_with('#')).collect();
        assert_eq!(lines.len(), 2);
        assert_eq!(
            lines[0],
            "1.500000 1.000000000 -2.000000000 0.500000000 0.000000000 0.000000000 0.000000000 1.000000000"
        );
        assert!(!dir.join("est.tum.tmp").exists());
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn unwritable_path_names_the_file() {
        let e = TrajectoryFile::create(Path::new("/nonexistent-dir-sdevo/est.tum"))
            .err()
            .unwrap();
        assert!(format!("{e:#}").contains("nonexistent-dir-sdevo/est.tum"));
    }
}
