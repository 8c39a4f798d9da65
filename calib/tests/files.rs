//! Parsers on real calibration files: the committed fixtures in `tests/data/calib/` always, and
//! every camera_info pair in `../shared/data` when that folder is present.

use std::path::{Path, PathBuf};

use calib::{CameraModel, RectificationSource, StereoMaps, StereoRig};
use events::CameraId;

fn fixtures() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../tests/data/calib")
}

fn shared() -> Option<PathBuf> {
    let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../shared/data");
    if p.is_dir() {
        Some(p)
    } else {
        eprintln!("shared data absent ({}), skipping", p.display());
        None
    }
}

/// Every camera_info pair in the shared data: (set name, folder).
fn shared_pairs(root: &Path) -> Vec<(String, PathBuf)> {
    let mut out = Vec::new();
    for base in [
        "real/esvo2-calib",
        "sdevo-calib-gt/image_representation/calib",
    ] {
        let mut stack = vec![root.join(base)];
        while let Some(d) = stack.pop() {
            if d.join("left.yaml").is_file() && d.join("right.yaml").is_file() {
                out.push((
                    d.strip_prefix(root).unwrap().display().to_string(),
                    d.clone(),
                ));
            }
            for e in std::fs::read_dir(&d).unwrap() {
                let p = e.unwrap().path();
                if p.is_dir() {
                    stack.push(p);
                }
            }
        }
    }
    out.sort();
    out
}

fn close(a: f64, b: f64, tol: f64) -> bool {
    (a - b).abs() <= tol
}

#[test]
fn esvo2_rpg_pair_matches_the_spec_numbers() {
    let rig = calib::load(&fixtures().join("esvo2/rpg")).unwrap();
    assert_eq!(rig.rectification_source(), RectificationSource::File);
    assert!(
        close(rig.baseline_m(), 23.2327 / 156.925, 1e-12),
        "{}",
        rig.baseline_m()
    );
    let k = rig.rectified(CameraId::Left);
    assert_eq!(
        (k.fx, k.fy, k.cx, k.cy),
        (156.925, 156.925, 108.167, 78.4205)
    );
    assert_eq!(rig.rectified_size(), (240, 180));
    let CameraModel::PinholeRadtan(l) = rig.left() else {
        panic!("rpg is plumb_bob")
    };
    assert_eq!(
        l.coeffs,
        [-0.336733, 0.111789, -0.00140053, -0.000459594, 0.0]
    );
    // The file's T_right_left agrees with its R and P, so it is kept as given.
    assert_eq!(
        rig.cam_right_from_cam_left().translation_m.x,
        -0.1479883582369969
    );
}

#[test]
fn esvo2_dsec_pair_with_rotation_only_extrinsics() {
    let rig = calib::load_pair(
        &fixtures().join("esvo2/zurich_city_04_a/left.yaml"),
        &fixtures().join("esvo2/zurich_city_04_a/right.yaml"),
    )
    .unwrap();
    assert!(close(
        rig.baseline_m(),
        321.1164388243399 / 536.0578704071853,
        1e-12
    ));
    assert!(close(rig.baseline_m(), 0.59903, 1e-5));
    // Neither ESVO2 file has a translation, so the extrinsics come from R and P.
    assert!(
        rig.notes().iter().any(|n| n.contains("derived")),
        "{:?}",
        rig.notes()
    );
    let t = rig.cam_right_from_cam_left().translation_m;
    // R_r has 6 printed digits, so R_rᵀ·(B, 0, 0) keeps |t| = B only to about 1e-6.
    assert!(close(t.norm(), rig.baseline_m(), 1e-5 * rig.baseline_m()));
}

#[test]
fn load_arg_accepts_folder_file_and_pair() {
    let dir = fixtures().join("esvo2/rpg");
    let a = calib::load_arg(dir.to_str().unwrap()).unwrap();
    let pair = format!(
        "{},{}",
        dir.join("left.yaml").display(),
        dir.join("right.yaml").display()
    );
    let b = calib::load_arg(&pair).unwrap();
    assert_eq!(a.parts(), b.parts());
    let err = calib::load_arg(dir.join("left.yaml").to_str().unwrap())
        .unwrap_err()
        .to_string();
    assert!(err.contains("LEFT,RIGHT"), "{err}");
}

#[test]
fn kalibr_rpg_camchain_rectifies_like_the_esvo_files() {
    let rig = calib::load(&fixtures().join("rpg_camchain.yaml")).unwrap();
    assert_eq!(
        rig.rectification_source(),
        RectificationSource::Bouguet { alpha: 0.0 }
    );
    // Bouguet's rotations do not depend on alpha, so they must equal the 6-digit R of the ESVO
    // files, which were made from the same calibration.
    let esvo = calib::load(&fixtures().join("esvo2/rpg")).unwrap();
    for id in CameraId::BOTH {
        let d = (rig.rect_from_cam(id) - esvo.rect_from_cam(id)).abs().max();
        assert!(d < 2e-6, "{id}: rectifying rotation differs by {d}");
    }
    assert!(
        close(rig.baseline_m(), esvo.baseline_m(), 1e-4),
        "{} vs {}",
        rig.baseline_m(),
        esvo.baseline_m()
    );
    let k = rig.rectified(CameraId::Left);
    assert_eq!(
        k,
        rig.rectified(CameraId::Right),
        "zero disparity: one principal point"
    );
    // alpha = 0 crops to valid pixels, alpha = 1 keeps them all: the focal length shrinks.
    let opts = calib::LoadOptions {
        alpha: 1.0,
        ..Default::default()
    };
    let wide = calib::load_with(&fixtures().join("rpg_camchain.yaml"), &opts).unwrap();
    let f1 = wide.rectified(CameraId::Left).fx;
    assert!(
        f1 < k.fx && f1 > 0.5 * k.fx,
        "alpha 1: {f1}, alpha 0: {}",
        k.fx
    );
}

#[test]
fn dsec_cam_to_cam_gives_the_event_pair() {
    let rig = calib::load(&fixtures().join("dsec_cam_to_cam.yaml")).unwrap();
    assert!(
        close(rig.baseline_m(), 1.0 / 1.6687860862434196, 1e-6),
        "{}",
        rig.baseline_m()
    );
    assert!(close(
        rig.cam_right_from_cam_left().translation_m.x,
        -0.598918,
        1e-6
    ));
    let k = rig.rectified(CameraId::Right);
    assert_eq!(
        (k.fx, k.cx, k.cy),
        (583.3081203392971, 336.83414459228516, 220.91131019592285)
    );
    assert_eq!(rig.left().pinhole().fx, 556.7176612320709);
    assert_eq!(rig.right().pinhole().fx, 555.5677991069006);
    // R_rect3 · R_30 · R_rect0ᵀ = I (datasets.md §5.3).
    let r = rig.rect_from_cam(CameraId::Right)
        * rig.cam_right_from_cam_left().rotation
        * rig.rect_from_cam(CameraId::Left).transpose();
    assert!((r - nalgebra::Matrix3::identity()).abs().max() < 1e-6);
}

#[test]
fn sdevo_text_round_trips_exactly() {
    for rig in [
        calib::load(&fixtures().join("esvo2/rpg")).unwrap(),
        calib::load(&fixtures().join("esvo2/tum_DoF")).unwrap(),
        calib::load(&fixtures().join("rpg_camchain.yaml")).unwrap(),
        calib::load(&fixtures().join("dsec_cam_to_cam.yaml")).unwrap(),
    ] {
        let text = calib::to_sdevo_text(&rig);
        let back = calib::parse_str("sdevo", &text).unwrap();
        assert_eq!(back.parts(), rig.parts(), "{text}");
        assert_eq!(back.rectification_source(), rig.rectification_source());
        let emb = calib::to_embedded(&rig);
        assert_eq!(calib::parse_embedded(&emb).unwrap().parts(), rig.parts());
        // camera_info pair: left, `---`, right.
        let (l, r) = calib::to_camera_info_pair(&rig);
        let pair = calib::parse_str("camera_info", &format!("{l}---\n{r}")).unwrap();
        assert_eq!(pair.parts(), rig.parts());
        assert_eq!(
            calib::parse_str("auto", &format!("{l}---\n{r}"))
                .unwrap()
                .parts(),
            rig.parts()
        );
    }
}

/// Checks that hold for every calibration: rows align after rectification, and the map keeps
/// most of the sensor.
fn check_rig(name: &str, rig: &StereoRig) {
    let b = rig.baseline_m();
    assert!(b > 0.01 && b < 1.0, "{name}: baseline {b}");
    // A point 3 m ahead projects onto the same rectified row in both cameras, with the
    // disparity f·B/Z.
    let p_rect_left = nalgebra::Vector3::new(0.2, -0.1, 3.0);
    let p_left = rig.rect_from_cam(CameraId::Left).transpose() * p_rect_left;
    let e = rig.cam_right_from_cam_left();
    let p_right = e.rotation * p_left + e.translation_m;
    let raw_l = rig.left().project(p_left.into()).unwrap();
    let raw_r = rig.right().project(p_right.into()).unwrap();
    let rl = rig.rectify_point(CameraId::Left, raw_l).unwrap();
    let rr = rig.rectify_point(CameraId::Right, raw_r).unwrap();
    // Files print R and P with 6 digits and their T_right_left comes from another solve, so
    // allow 0.05 px of row mismatch; exact rigs are checked to 1e-6 px in roundtrip.rs.
    assert!(
        (rl[1] - rr[1]).abs() < 0.05,
        "{name}: rows {rl:?} vs {rr:?}"
    );
    let f = rig.rectified(CameraId::Left).fx;
    let (cl, cr) = (
        rig.rectified(CameraId::Left).cx,
        rig.rectified(CameraId::Right).cx,
    );
    let disparity = (rl[0] - cl) - (rr[0] - cr);
    assert!(
        (disparity - f * b / 3.0).abs() < 0.05,
        "{name}: disparity {disparity} vs {}",
        f * b / 3.0
    );
    let maps = StereoMaps::new(rig);
    for id in CameraId::BOTH {
        let m = maps.get(id);
        let (w, h) = m.raw_size();
        let frac = m.valid_pixels() as f64 / (w as f64 * h as f64);
        assert!(
            frac > 0.5,
            "{name} {id}: only {frac} of the pixels are kept"
        );
    }
}

#[test]
fn every_shared_camera_info_pair_loads() {
    let Some(root) = shared() else { return };
    let pairs = shared_pairs(&root);
    assert!(pairs.len() >= 17, "found only {} pairs", pairs.len());
    for (name, dir) in pairs {
        let rig = calib::load(&dir).unwrap_or_else(|e| panic!("{name}: {e}"));
        let left = std::fs::read_to_string(dir.join("right.yaml")).unwrap();
        assert!(left.contains("projection_matrix"));
        check_rig(&name, &rig);
        if name.ends_with("tum_desk") {
            // left.yaml's T_right_left is a stale copy; the right file's is the consistent one.
            assert!(
                rig.notes()
                    .iter()
                    .any(|n| n.contains("left.yaml disagrees")),
                "{name}: {:?}",
                rig.notes()
            );
            assert!(
                rig.notes()
                    .iter()
                    .any(|n| n.contains("from T_right_left of") && n.contains("right.yaml")),
                "{:?}",
                rig.notes()
            );
        }
    }
}

#[test]
fn committed_fixtures_pass_the_rig_checks() {
    for f in [
        "esvo2/rpg",
        "esvo2/zurich_city_04_a",
        "esvo2/tum_DoF",
        "rpg_camchain.yaml",
        "dsec_cam_to_cam.yaml",
    ] {
        let rig = calib::load(&fixtures().join(f)).unwrap();
        check_rig(f, &rig);
    }
}
