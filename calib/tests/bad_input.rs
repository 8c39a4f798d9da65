//! Bad input gives an error that names file, key and expectation (issue 4).

use std::path::Path;

use events::CameraId;

fn rpg(side: &str) -> String {
    std::fs::read_to_string(
        Path::new(env!("CARGO_MANIFEST_DIR"))
            .join(format!("../tests/data/calib/esvo2/rpg/{side}.yaml")),
    )
    .unwrap()
}

fn pair_err(left: &str, right: &str) -> String {
    calib::parse_named(
        "rig.yaml",
        "camera_info",
        &format!("{left}\n---\n{right}"),
        &Default::default(),
    )
    .unwrap_err()
    .to_string()
}

fn has(msg: &str, parts: &[&str]) {
    for p in parts {
        assert!(msg.contains(p), "`{p}` missing from: {msg}");
    }
}

#[test]
fn missing_key() {
    let left = rpg("left").replace("image_width: 240\n", "");
    has(
        &pair_err(&left, &rpg("right")),
        &[
            "rig.yaml (left document)",
            "missing key `image_width`",
            "width",
        ],
    );
    let kalibr = std::fs::read_to_string(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../tests/data/calib/rpg_camchain.yaml"),
    )
    .unwrap();
    let no_t = kalibr.replace("  T_cn_cnm1:", "  T_removed:");
    let e = calib::parse_str("kalibr", &no_t).unwrap_err().to_string();
    has(&e, &["missing key `cam1.T_cn_cnm1`", "4x4"]);
}

#[test]
fn wrong_matrix_size() {
    let left = rpg("left").replace(
        "data: [196.639, 0, 105.064, 0, 196.733, 72.4717, 0.0, 0.0, 1.0]",
        "data: [196.639, 0, 105.064, 0, 196.733, 72.4717]",
    );
    has(
        &pair_err(&left, &rpg("right")),
        &[
            "camera_matrix.data",
            "expected 9 numbers",
            "found 6 numbers",
        ],
    );
    let right = rpg("right").replace("-23.2327, 0,", "-23.2327,");
    has(
        &pair_err(&rpg("left"), &right),
        &["(right document)", "projection_matrix.data", "12 numbers"],
    );
}

#[test]
fn non_positive_focal_length() {
    let left = rpg("left").replace("data: [196.639,", "data: [-196.639,");
    has(
        &pair_err(&left, &rpg("right")),
        &["camera_matrix.data", "positive focal length fx", "-196.639"],
    );
}

#[test]
fn non_orthonormal_rotation() {
    let left = rpg("left").replace("data: [0.999791, -0.018779,", "data: [0.9, -0.018779,");
    has(
        &pair_err(&left, &rpg("right")),
        &[
            "(left document)",
            "rectification_matrix.data",
            "orthonormal rotation",
        ],
    );
}

#[test]
fn swapped_left_and_right() {
    has(
        &pair_err(&rpg("right"), &rpg("left")),
        &[
            "(left document)",
            "projection_matrix",
            "baseline",
            "swapped",
        ],
    );
    let kalibr = std::fs::read_to_string(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../tests/data/calib/rpg_camchain.yaml"),
    )
    .unwrap();
    let flipped = kalibr.replace("-0.1479883582369969]", "0.1479883582369969]");
    has(
        &calib::parse_str("kalibr", &flipped)
            .unwrap_err()
            .to_string(),
        &["cam1.T_cn_cnm1 translation", "swapped"],
    );
}

#[test]
fn resolution_that_does_not_match_the_recording() {
    let rig =
        calib::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("../tests/data/calib/esvo2/rpg"))
            .unwrap();
    rig.check_resolution(CameraId::Left, 240, 180, "rec.mcap")
        .unwrap();
    let e = rig
        .check_resolution(CameraId::Right, 346, 260, "rec.mcap")
        .unwrap_err()
        .to_string();
    has(
        &e,
        &[
            "right.yaml",
            "right camera is 240x180",
            "346x260 in rec.mcap",
        ],
    );
}

#[test]
fn unknown_format_and_models() {
    has(
        &calib::parse_str("auto", "foo: 1\n")
            .unwrap_err()
            .to_string(),
        &["unknown calibration format", "cam0"],
    );
    let left = rpg("left").replace("plumb_bob", "rational_polynomial");
    has(
        &pair_err(&left, &rpg("right")),
        &["distortion_model", "rational_polynomial", "equidistant"],
    );
    let e = calib::load(Path::new("/nonexistent/calib.yaml"))
        .unwrap_err()
        .to_string();
    has(&e, &["/nonexistent/calib.yaml", "cannot read"]);
}
