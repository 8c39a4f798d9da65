//! pipeline::eval on hand-made input: malformed TUM text, association rules, Umeyama on a
//! known transform, too few poses, no overlap.

use pipeline::eval::{
    AlignMode, AlignOptions, DeltaUnit, DuplicateStamps, EvalError, Pose, RpeOptions, Trajectory,
    TumOptions, TumRpeOptions, associate, ate, rpe, tum_rpe, umeyama,
};

fn quat_from_rotvec(r: [f64; 3]) -> [f64; 4] {
    let th = (r[0] * r[0] + r[1] * r[1] + r[2] * r[2]).sqrt();
    if th == 0.0 {
        return [0.0, 0.0, 0.0, 1.0];
    }
    let s = (th / 2.0).sin() / th;
    [r[0] * s, r[1] * s, r[2] * s, (th / 2.0).cos()]
}

/// A wiggly 3-D trajectory sampled at `hz` from `t0` for `secs`.
fn curve(t0: f64, hz: f64, secs: f64) -> Trajectory {
    let mut t = Trajectory::new();
    let n = (secs * hz) as usize;
    for k in 0..n {
        let s = k as f64 / hz;
        t.push(
            t0 + s,
            [s.sin(), (0.7 * s).cos() * 0.5, 0.3 * s],
            quat_from_rotvec([0.1 * s.sin(), 0.2 * s, 0.05]),
        )
        .unwrap();
    }
    t
}

/// `traj` mapped by `p ↦ s R p + t` (poses left-multiplied by the rigid part).
fn transformed(traj: &Trajectory, rotvec: [f64; 3], t: [f64; 3], s: f64) -> Trajectory {
    let a = Pose::from_tum(t, quat_from_rotvec(rotvec));
    let mut out = Trajectory::new();
    for (stamp, p) in traj.stamps().iter().zip(traj.poses()) {
        let scaled = Pose {
            rotation: p.rotation,
            translation: p.translation.map(|v| v * s),
        };
        let q = a.compose(&scaled);
        out.push(*stamp, q.translation, q.quat_xyzw()).unwrap();
    }
    out
}

fn err_line(text: &str) -> (usize, String) {
    match Trajectory::parse_tum(text) {
        Err(e @ EvalError::Malformed { line, .. }) => (line, e.to_string()),
        Err(e @ EvalError::Unsorted { line, .. }) => (line, e.to_string()),
        Err(e @ EvalError::DuplicateStamp { line, .. }) => (line, e.to_string()),
        other => panic!("expected a line error for {text:?}, got {other:?}"),
    }
}

#[test]
fn malformed_tum_lines_are_named() {
    let ok = "# header\n0 0 0 0 0 0 0 1\n";
    assert_eq!(Trajectory::parse_tum(ok).unwrap().len(), 1);
    let (l, m) = err_line("# c\n0 0 0 0 0 0 0 1\n1 0 0 0 0 0 1\n");
    assert_eq!(l, 3);
    assert!(
        m.contains("expected 8 fields") && m.contains("found 7"),
        "{m}"
    );
    let (l, m) = err_line("0 0 0 0 0 0 0 1 9\n");
    assert_eq!(l, 1);
    assert!(m.contains("found 9"), "{m}");
    let (l, m) = err_line("0 0 0 0 0 0 0 1\n\n1 0 x 0 0 0 0 1\n");
    assert_eq!(l, 3);
    assert!(m.contains("ty") && m.contains("\"x\""), "{m}");
    let (l, m) = err_line("0 0 0 nan 0 0 0 1\n");
    assert_eq!(l, 1);
    assert!(m.contains("not finite"), "{m}");
    let (l, m) = err_line("0 0 0 0 0 0 0 0\n");
    assert_eq!(l, 1);
    assert!(m.contains("zero norm"), "{m}");
    let (l, m) = err_line("1 0 0 0 0 0 0 1\n0.5 0 0 0 0 0 0 1\n");
    assert_eq!(l, 2);
    assert!(m.contains("sorted"), "{m}");
    let (l, m) = err_line("1 0 0 0 0 0 0 1\n1 0 0 0 0 0 0 1\n");
    assert_eq!(l, 2);
    assert!(m.contains("repeats"), "{m}");
    assert_eq!(
        Trajectory::parse_tum("# only a comment\n\n"),
        Err(EvalError::Empty)
    );
    assert!(matches!(
        Trajectory::parse_tum_bytes(b"0 0 0 0 0 0 0 1\n\xff\n", TumOptions::default()),
        Err(EvalError::Malformed { line: 2, .. })
    ));
    // Tabs, commas, a BOM and CRLF are accepted; duplicates only when asked for.
    let t = Trajectory::parse_tum("\u{feff}0\t1,2 3 0 0 0 1\r\n1 1 2 3 0 0 0 2\r\n").unwrap();
    assert_eq!(t.positions()[0], [1.0, 2.0, 3.0]);
    assert_eq!(t.poses()[1].rotation, Pose::IDENTITY.rotation);
    let keep = TumOptions {
        duplicate_stamps: DuplicateStamps::Keep,
    };
    let d = Trajectory::parse_tum_with("1 0 0 0 0 0 0 1\n1 1 0 0 0 0 0 1\n", keep).unwrap();
    assert_eq!(d.len(), 2);
}

#[test]
fn flip_xy_conjugates_by_diag_minus1_minus1_1() {
    let t = curve(0.0, 10.0, 2.0);
    let f = t.flipped_xy();
    let d = [-1.0, -1.0, 1.0];
    for (a, b) in t.poses().iter().zip(f.poses()) {
        for i in 0..3 {
            assert_eq!(b.translation[i], d[i] * a.translation[i]);
            for j in 0..3 {
                assert!((b.rotation[i][j] - d[i] * a.rotation[i][j] * d[j]).abs() < 1e-15);
            }
        }
    }
    assert_eq!(f.flipped_xy(), t);
}

#[test]
fn tum_text_round_trips_exactly() {
    let t = curve(1_700_000_000.123456, 30.0, 2.0);
    let back = Trajectory::parse_tum(&t.to_tum_string()).unwrap();
    assert_eq!(back, t);
}

#[test]
fn association_follows_evo_nearest_rule() {
    let mk = |stamps: &[f64]| {
        let mut t = Trajectory::new();
        for &s in stamps {
            t.push(s, [s, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]).unwrap();
        }
        t
    };
    // The reference is longer: every estimate stamp looks for its nearest reference stamp.
    let reference = mk(&[0.0, 0.1, 0.2, 0.3, 0.4]);
    let estimate = mk(&[0.004, 0.105, 0.35, 0.5]);
    let a = associate(&reference, &estimate, 0.01, 0.0).unwrap();
    assert_eq!(a.pairs, vec![(0, 0), (1, 1)]); // 0.35 is 0.05 away, 0.5 beyond the end
    // A tie at exactly equal distance goes to the earlier stamp (0.25 and 0.5 around 0.375).
    let quarters = mk(&[0.0, 0.25, 0.5, 0.75]);
    let a = associate(&quarters, &mk(&[0.375]), 0.2, 0.0).unwrap();
    assert_eq!(a.pairs, vec![(1, 0)]);
    // The offset is added to the estimate's stamps.
    let a = associate(&reference, &mk(&[1.0, 1.1]), 0.01, -0.9).unwrap();
    assert_eq!(a.pairs, vec![(1, 0), (2, 1)]);
    // Equal lengths: evo starts from the estimate; a reference pose can be used twice.
    let a = associate(&mk(&[0.0, 1.0]), &mk(&[0.001, 0.002]), 0.01, 0.0).unwrap();
    assert_eq!(a.pairs, vec![(0, 0), (0, 1)]);
}

#[test]
fn no_overlapping_stamps_is_an_error() {
    let gt = curve(100.0, 20.0, 3.0);
    let est = curve(200.0, 20.0, 3.0);
    let e = ate(&gt, &est, &AlignOptions::default()).unwrap_err();
    assert!(matches!(e, EvalError::NoOverlap { .. }), "{e:?}");
    let msg = e.to_string();
    assert!(
        msg.contains("no matching timestamps") && msg.contains("0.01 s"),
        "{msg}"
    );
    assert!(matches!(
        rpe(&gt, &est, &RpeOptions::default()),
        Err(EvalError::NoOverlap { .. })
    ));
    assert!(matches!(
        tum_rpe(&gt, &est, &TumRpeOptions::default()),
        Err(EvalError::NoOverlap { .. })
    ));
}

#[test]
fn too_few_poses_are_errors() {
    let one = Trajectory::parse_tum("5 1 2 3 0 0 0 1\n").unwrap();
    let gt = curve(4.0, 10.0, 3.0);
    // One matched pair: ATE without alignment works, Umeyama needs two.
    let r = ate(
        &gt,
        &one,
        &AlignOptions {
            align: AlignMode::None,
            ..AlignOptions::default()
        },
    )
    .unwrap();
    assert_eq!(r.matched_poses(), 1);
    assert!(matches!(
        ate(&gt, &one, &AlignOptions::default()),
        Err(EvalError::TooFewPoses {
            need: 2,
            got: 1,
            ..
        })
    ));
    assert!(matches!(
        rpe(&gt, &one, &RpeOptions::default()),
        Err(EvalError::TooFewPoses { .. })
    ));
    assert!(matches!(
        tum_rpe(&gt, &one, &TumRpeOptions::default()),
        Err(EvalError::TooFewPoses { .. })
    ));
    // Poses that do not move: the alignment is degenerate.
    let still =
        Trajectory::parse_tum("0 1 1 1 0 0 0 1\n1 1 1 1 0 0 0 1\n2 1 1 1 0 0 0 1\n").unwrap();
    let gt = curve(0.0, 1.0, 3.0);
    assert!(matches!(
        ate(&gt, &still, &AlignOptions::default()),
        Err(EvalError::DegenerateAlignment { .. })
    ));
    assert!(matches!(
        rpe(
            &gt,
            &gt,
            &RpeOptions {
                delta: 1.5,
                ..RpeOptions::default()
            }
        ),
        Err(EvalError::InvalidOption(_))
    ));
}

#[test]
fn umeyama_recovers_a_known_similarity() {
    let gt = curve(10.0, 50.0, 6.0);
    let rotvec = [0.3, -1.1, 0.7];
    let est = transformed(&gt, rotvec, [4.0, -2.0, 1.5], 0.8);
    // Direct: x = estimate positions, y = ground truth.
    let sim = umeyama(est.positions(), gt.positions(), true).unwrap();
    assert!((sim.scale - 1.25).abs() < 1e-12, "scale {}", sim.scale);
    let r_true = Pose::from_tum([0.0; 3], quat_from_rotvec(rotvec)).rotation;
    for (i, row) in sim.rotation.iter().enumerate() {
        for (j, v) in row.iter().enumerate() {
            // the inverse rotation maps the estimate back: R = R_trueᵀ
            assert!((v - r_true[j][i]).abs() < 1e-12);
        }
    }
    // Through ate: Sim(3) brings the error to rounding; SE(3) cannot absorb the scale.
    let sim3 = ate(
        &gt,
        &est,
        &AlignOptions {
            align: AlignMode::Sim3,
            ..AlignOptions::default()
        },
    )
    .unwrap();
    assert_eq!(sim3.matched_poses(), gt.len());
    assert!(sim3.stats.rmse < 1e-12, "{:?}", sim3.stats);
    let se3 = ate(&gt, &est, &AlignOptions::default()).unwrap();
    assert!(se3.stats.rmse > 0.01, "{:?}", se3.stats);
    // A rigid transform is recovered by SE(3) exactly, and RPE does not see it.
    let rigid = transformed(&gt, rotvec, [4.0, -2.0, 1.5], 1.0);
    let se3 = ate(&gt, &rigid, &AlignOptions::default()).unwrap();
    assert!(se3.stats.rmse < 1e-12, "{:?}", se3.stats);
    let origin = ate(
        &gt,
        &rigid,
        &AlignOptions {
            align: AlignMode::Origin,
            ..AlignOptions::default()
        },
    )
    .unwrap();
    assert!(origin.stats.rmse < 1e-12, "{:?}", origin.stats);
    let r = rpe(&gt, &rigid, &RpeOptions::default()).unwrap();
    assert_eq!(r.pairs.len(), gt.len() - 1);
    assert!(r.trans.max < 1e-12 && r.rot_deg.max < 1e-9, "{:?}", r.trans);
    let none = ate(
        &gt,
        &rigid,
        &AlignOptions {
            align: AlignMode::None,
            ..AlignOptions::default()
        },
    )
    .unwrap();
    assert!(none.stats.rmse > 1.0);
}

#[test]
fn rpe_measures_a_known_drift() {
    // The estimate moves 10 % faster along x: every 1 s pair is 0.1 m too long.
    let mut gt = Trajectory::new();
    let mut est = Trajectory::new();
    for k in 0..=100 {
        let t = k as f64 * 0.1;
        gt.push(t, [t, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]).unwrap();
        est.push(t, [1.1 * t, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0])
            .unwrap();
    }
    let r = rpe(
        &gt,
        &est,
        &RpeOptions {
            delta: 10.0,
            ..RpeOptions::default()
        },
    )
    .unwrap();
    assert_eq!(r.pairs.len(), 10);
    assert!((r.trans.mean - 0.1).abs() < 1e-12 && r.trans.std < 1e-12);
    let m = rpe(
        &gt,
        &est,
        &RpeOptions {
            delta: 1.0,
            delta_unit: DeltaUnit::Meters,
            ..RpeOptions::default()
        },
    )
    .unwrap();
    assert!(m.pairs.iter().all(|(i, j)| j > i));
    let t = tum_rpe(&gt, &est, &TumRpeOptions::default()).unwrap();
    // Pairs 1 s apart, the one ending on the last pose dropped: starts 0 .. 8.9 s.
    assert_eq!(t.pairs.len(), 90);
    assert!((t.t_mean_cm() - 10.0).abs() < 1e-9, "{}", t.t_mean_cm());
    assert!(t.r_mean_deg().abs() < 1e-6);
}
