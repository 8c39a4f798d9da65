//! Helpers of the command-line tests (`tests/cli*.rs`): run the built binary, a per-test-binary
//! temporary folder, and the combined output. Included with `#[path = "common/cli.rs"] mod cli;`.
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// Runs the `sdevo` binary of this build with `args`.
pub fn sdevo(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_sdevo"))
        .args(args)
        .output()
        .expect("run sdevo")
}

/// `NAME` in a temporary folder of this test binary and process (created).
pub fn tmp(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!(
        "sdevo-{}-{}",
        env!("CARGO_CRATE_NAME"),
        std::process::id()
    ));
    std::fs::create_dir_all(&dir).expect("temp dir");
    dir.join(name)
}

/// Standard output then standard error, as text.
pub fn text(o: &Output) -> String {
    format!(
        "{}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    )
}

/// A 0.3 s stereo DAVIS240 recording of `sim:room:davis240:7` (its calibration inside), written
/// by `sdevo record` to `tmp(name)`.
pub fn sim_recording(name: &str) -> PathBuf {
    let out = tmp(name);
    let o = sdevo(&[
        "record",
        "--from",
        "sim:room:davis240:7",
        "--duration",
        "0.3",
        "-o",
        out.to_str().expect("path"),
        "--quiet",
    ]);
    assert!(o.status.success(), "{}", text(&o));
    out
}

/// A TUM trajectory file: `[t, tx, ty, tz, qx, qy, qz, qw]` per non-comment line.
pub fn read_tum(p: &Path) -> Vec<[f64; 8]> {
    std::fs::read_to_string(p)
        .unwrap_or_else(|e| panic!("trajectory file {}: {e}", p.display()))
        .lines()
        .filter(|l| !l.starts_with('#') && !l.trim().is_empty())
        .map(|l| {
            let v: Vec<f64> = l
                .split_whitespace()
                .map(|x| x.parse().expect("number"))
                .collect();
            assert_eq!(v.len(), 8, "TUM line {l:?}");
            [v[0], v[1], v[2], v[3], v[4], v[5], v[6], v[7]]
        })
        .collect()
}
