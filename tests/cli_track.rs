//! End-to-end tests of tracking from the command line (`sdevo run`, `sdevo replay -o`): the
//! whole live path (source → rings → synchroniser → rectification → voxels → network → tracker
//! → outputs) on a simulated stereo source. The network here has random weights
//! (tests/data/net/small.safetensors), so these tests check the plumbing, the outputs and the
//! error paths, not accuracy (the oracle tests and the shipped-weights test do that).

use std::path::Path;

#[path = "common/cli.rs"]
mod cli;
use cli::{read_tum, sdevo, text, tmp};

fn data(rel: &str) -> String {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join(rel)
        .to_str()
        .expect("utf-8 path")
        .to_string()
}

fn weights() -> String {
    data("tests/data/net/small.safetensors")
}

#[test]
fn run_on_a_simulated_rig_writes_a_trajectory_stats_and_a_recording() {
    let est = tmp("est.tum");
    let stats = tmp("stats.json");
    let rec = tmp("run.mcap");
    let o = sdevo(&[
        "run",
        "sim:room:davis240:3",
        "--duration",
        "1.2",
        "--weights",
        &weights(),
        "--set",
        "patches_per_frame=16",
        "-o",
        est.to_str().expect("path"),
        "--stats-json",
        stats.to_str().expect("path"),
        "--record",
        rec.to_str().expect("path"),
        "--quiet",
    ]);
    assert!(o.status.success(), "{}", text(&o));
    let s: serde_json::Value =
        serde_json::from_slice(&std::fs::read(&stats).expect("stats")).expect("stats JSON");
    assert_eq!(s["windows"], 12, "{s}");
    assert_eq!(s["stepped"], 12, "replay is lossless: {s}");
    assert_eq!(s["overrun_dropped"], 0);
    assert_eq!(s["stages"]["step"]["count"], 12, "{s}");
    assert!(s["stages"]["encoders"]["mean_ms"].as_f64().unwrap_or(0.0) > 0.0);
    let poses = read_tum(&est);
    assert_eq!(poses.len() as u64, s["poses"].as_u64().unwrap_or(0), "{s}");
    assert!(poses.len() >= 8, "{} poses: {s}", poses.len());
    for w in poses.windows(2) {
        assert!(w[1][0] > w[0][0], "stamps increase");
    }
    for p in &poses {
        assert!(p.iter().all(|v| v.is_finite()));
        let qn = (p[4] * p[4] + p[5] * p[5] + p[6] * p[6] + p[7] * p[7]).sqrt();
        assert!((qn - 1.0).abs() < 1e-6, "unit quaternion {p:?}");
    }
    // The recording holds both event topics and one /pose per online pose.
    let o = sdevo(&["info", rec.to_str().expect("path"), "--json"]);
    assert!(o.status.success(), "{}", text(&o));
    let j: serde_json::Value = serde_json::from_slice(&o.stdout).expect("info JSON");
    assert_eq!(j["cameras"].as_array().map(Vec::len), Some(2), "{j}");
    let pose_msgs = j["topics"]
        .as_array()
        .and_then(|t| t.iter().find(|t| t["topic"] == "/pose").cloned())
        .and_then(|t| t["messages"].as_u64());
    assert_eq!(pose_msgs, s["online_poses"].as_u64(), "{j}");
}

#[test]
fn json_lines_carry_one_pose_per_frame_and_a_summary() {
    let o = sdevo(&[
        "run",
        "sim:desk:davis240:5",
        "--duration",
        "0.6",
        "--weights",
        &weights(),
        "--set",
        "patches_per_frame=16",
        "--json",
        "--quiet",
    ]);
    assert!(o.status.success(), "{}", text(&o));
    let lines: Vec<serde_json::Value> = String::from_utf8_lossy(&o.stdout)
        .lines()
        .map(|l| serde_json::from_str(l).expect("JSON line"))
        .collect();
    let (summary, poses) = lines.split_last().expect("lines");
    assert!(summary["summary"]["stepped"] == 6, "{summary}");
    assert_eq!(
        poses.len() as u64,
        summary["summary"]["online_poses"].as_u64().unwrap_or(0)
    );
    for p in poses {
        assert!(
            p["position"].as_array().is_some_and(|a| a.len() == 3),
            "{p}"
        );
        assert!(p["t"].as_f64().is_some());
    }
}

#[test]
fn a_config_file_sets_a_preset_and_overrides() {
    let cfg = tmp("tracker.toml");
    std::fs::write(&cfg, "preset = \"rpg\"\npatches_per_frame = 16\n").expect("write");
    let stats = tmp("cfg-stats.json");
    let o = sdevo(&[
        "run",
        "sim:room:davis240:4",
        "--duration",
        "0.3",
        "--weights",
        &weights(),
        "--config",
        cfg.to_str().expect("path"),
        "--stats-json",
        stats.to_str().expect("path"),
    ]);
    assert!(o.status.success(), "{}", text(&o));
    assert!(
        text(&o).contains("16 patches/frame"),
        "the override applies: {}",
        text(&o)
    );
    // An unknown key is an error that names it.
    std::fs::write(&cfg, "patches_per_frames = 16\n").expect("write");
    let o = sdevo(&[
        "run",
        "sim:room:davis240:4",
        "--weights",
        &weights(),
        "--config",
        cfg.to_str().expect("path"),
    ]);
    assert!(!o.status.success());
    assert!(
        text(&o).contains("patches_per_frames") && !text(&o).contains("panicked"),
        "{}",
        text(&o)
    );
}

#[test]
fn bad_inputs_give_clear_errors() {
    // A monocular recording cannot be tracked.
    let o = sdevo(&[
        "replay",
        &data("tests/data/evk_mono_2s.mcap"),
        "--weights",
        &weights(),
        "-o",
        tmp("mono.tum").to_str().expect("path"),
    ]);
    assert!(!o.status.success());
    assert!(text(&o).contains("stereo"), "{}", text(&o));
    // No weights: the built-in ones.
    let o = sdevo(&["run", "sim:room:davis240:1", "--duration", "0.3"]);
    assert!(o.status.success(), "{}", text(&o));
    assert!(text(&o).contains("built-in sdevo-lite"), "{}", text(&o));
    // A sim: spec with a fifth part.
    let o = sdevo(&["run", "sim:room:davis240:1:handheld:extra"]);
    assert!(!o.status.success());
    assert!(text(&o).contains("TRAJECTORY"), "{}", text(&o));
    // A trajectory that does not exist.
    let o = sdevo(&["run", "sim:room:davis240:1:teleport", "--duration", "0.2"]);
    assert!(!o.status.success());
    assert!(text(&o).contains("teleport"), "{}", text(&o));
    // Weights that are not weights.
    let junk = tmp("junk.pth");
    std::fs::write(&junk, b"definitely not a checkpoint").expect("write");
    let o = sdevo(&[
        "run",
        "sim:room:davis240:1",
        "--weights",
        junk.to_str().expect("path"),
    ]);
    assert!(!o.status.success());
    assert!(text(&o).contains("junk.pth"), "{}", text(&o));
    // A calibration for another sensor size.
    let o = sdevo(&[
        "run",
        "sim:room:davis240:1",
        "--duration",
        "0.2",
        "--weights",
        &weights(),
        "--calib",
        &data("tests/data/calib/dsec_cam_to_cam.yaml"),
    ]);
    assert!(!o.status.success());
    assert!(
        !text(&o).contains("panicked") && text(&o).contains("240"),
        "{}",
        text(&o)
    );
    // A bad override.
    let o = sdevo(&[
        "run",
        "sim:room:davis240:1",
        "--weights",
        &weights(),
        "--set",
        "patches_per_frame=7",
    ]);
    assert!(!o.status.success());
    assert!(text(&o).contains("patches_per_frame"), "{}", text(&o));
}

/// An rpg-layout folder (tests/data/datasets/rpg/rpg_fixture, written by
/// training/make_rpg_bag.py): events in a ROS 1 bag whose replay source carries no ground truth,
/// and the sequence's own ground truth on the bag's OptiTrack topic. `replay DIR --gt-out` and
/// `--eval` must use that ground truth, converted exactly as `info --write-gt` converts it.
#[test]
fn a_bag_sequence_evaluates_against_its_own_ground_truth() {
    let dir = data("tests/data/datasets/rpg/rpg_fixture");
    let via_info = tmp("rpg_info_gt.tum");
    let o = sdevo(&["info", &dir, "--write-gt", via_info.to_str().unwrap()]);
    assert!(o.status.success(), "{}", text(&o));
    let via_replay = tmp("rpg_replay_gt.tum");
    let o = sdevo(&[
        "replay",
        &dir,
        "--weights",
        &weights(),
        "--gt-out",
        via_replay.to_str().unwrap(),
        "-q",
    ]);
    assert!(o.status.success(), "{}", text(&o));
    let a = read_tum(&via_info);
    let b = read_tum(&via_replay);
    assert_eq!(a.len(), 41, "the fixture's 41 OptiTrack poses");
    assert_eq!(b.len(), a.len());
    for (p, q) in a.iter().zip(&b) {
        for (x, y) in p.iter().zip(q) {
            assert!((x - y).abs() < 1e-6, "{p:?} vs {q:?}");
        }
    }
    // --eval alone finds the same ground truth (whatever the tracker makes of 0.4 s of
    // synthetic events, the ground truth is never reported missing).
    let o = sdevo(&["replay", &dir, "--weights", &weights(), "--eval", "-q"]);
    assert!(
        !text(&o).contains("carries no ground truth"),
        "{}",
        text(&o)
    );
}
