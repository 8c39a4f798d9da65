//! `sdevo eval` end to end: the committed synthetic pair against evo's numbers, bad input,
//! and the plot.

use std::path::{Path, PathBuf};

use serde_json::Value;

#[path = "common/cli.rs"]
mod cli;
use cli::{sdevo, text, tmp};

fn data(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/data/eval")
        .join(name)
}

fn s(p: &Path) -> &str {
    p.to_str().expect("utf-8 path")
}

fn synthetic_case() -> Value {
    let text = std::fs::read_to_string(data("evo_reference.json")).expect("fixture");
    let doc: Value = serde_json::from_str(&text).expect("JSON");
    doc["cases"]
        .as_array()
        .unwrap()
        .iter()
        .find(|c| c["name"] == "synthetic/pair")
        .expect("synthetic case")
        .clone()
}

fn close(ours: &Value, theirs: &Value, what: &str) {
    let (a, b) = (ours.as_f64().unwrap(), theirs.as_f64().unwrap());
    assert!((a - b).abs() <= 1e-6, "{what}: sdevo {a} vs evo {b}");
}

#[test]
fn eval_json_matches_evo_on_the_synthetic_pair() {
    let case = synthetic_case();
    let (est, gt) = (data("synthetic_est.tum"), data("synthetic_gt.tum"));
    for (align, key) in [("se3", "se3"), ("sim3", "sim3"), ("none", "none")] {
        let o = sdevo(&["eval", s(&est), s(&gt), "--align", align, "--json"]);
        assert!(o.status.success(), "{}", text(&o));
        let v: Value = serde_json::from_slice(&o.stdout).expect("one JSON object");
        assert_eq!(v["matched_poses"], case["matched_poses"]);
        close(&v["ate_rmse_m"], &case["ape"][key]["rmse"], "ate rmse");
        for k in ["mean", "median", "std", "min", "max", "sse"] {
            close(&v["ate_m"][k], &case["ape"][key][k], k);
        }
        if align == "none" {
            close(
                &v["rpe_trans_m"],
                &case["rpe"]["trans_part"]["rmse"],
                "rpe trans",
            );
            close(
                &v["rpe_rot_deg"],
                &case["rpe"]["angle_deg"]["rmse"],
                "rpe rot",
            );
        }
        close(
            &v["tum_rpe_t_cm_per_s"],
            &case["tum_rpe"]["t_mean_cm"],
            "tum rpe cm/s",
        );
    }
    let o = sdevo(&["eval", s(&est), s(&gt)]);
    assert!(o.status.success(), "{}", text(&o));
    let out = text(&o);
    assert!(
        out.contains("matched poses: 330") && out.contains("ATE [m]") && out.contains("cm/s"),
        "{out}"
    );
}

#[test]
fn eval_plot_writes_a_png() {
    let out = tmp("synthetic.png");
    let o = sdevo(&[
        "eval",
        s(&data("synthetic_est.tum")),
        s(&data("synthetic_gt.tum")),
        "--plot",
        s(&out),
        "-q",
    ]);
    assert!(o.status.success(), "{}", text(&o));
    let bytes = std::fs::read(&out).expect("plot written");
    assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n");
    assert!(bytes.len() > 10_000, "{} bytes", bytes.len());
    let _ = std::fs::remove_file(&out);
}

#[test]
fn eval_bad_input_is_a_clear_error() {
    let gt = data("synthetic_gt.tum");
    let bad = tmp("bad.tum");
    std::fs::write(
        &bad,
        "# t x y z qx qy qz qw\n0 0 0 0 0 0 0 1\n0.1 0 0 0 0 0 1\n",
    )
    .unwrap();
    let o = sdevo(&["eval", s(&bad), s(&gt)]);
    assert!(!o.status.success());
    let msg = text(&o);
    assert!(
        msg.contains("estimate") && msg.contains("line 3") && msg.contains("8 fields"),
        "{msg}"
    );

    let dup = tmp("dup.tum");
    std::fs::write(&dup, "0 0 0 0 0 0 0 1\n0 1 0 0 0 0 0 1\n").unwrap();
    let msg = text(&sdevo(&["eval", s(&dup), s(&gt)]));
    assert!(
        msg.contains("line 2") && msg.contains("--allow-duplicate-stamps"),
        "{msg}"
    );

    let far = tmp("far.tum");
    std::fs::write(&far, "5 0 0 0 0 0 0 1\n6 1 0 0 0 0 0 1\n7 1 1 0 0 0 0 1\n").unwrap();
    let o = sdevo(&["eval", s(&far), s(&gt)]);
    assert!(!o.status.success());
    let msg = text(&o);
    assert!(msg.contains("no matching timestamps"), "{msg}");

    let o = sdevo(&["eval", s(&tmp("missing.tum")), s(&gt)]);
    assert!(!o.status.success());
    assert!(text(&o).contains("reading estimate"), "{}", text(&o));
    for p in [bad, dup, far] {
        let _ = std::fs::remove_file(p);
    }
}
