//! Helpers of the command-line tests (`tests/cli*.rs`): run the built binary, a per-test-binary
//! temporary folder, and the combined output. Included with `#[path = "common/cli.rs"] mod cli;`.
#![allow(dead_code)]

use std::path::PathBuf;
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
