//! Our ATE/RPE against evo 1.38.1 and the TUM RGB-D `evaluate_rpe.py`, on the numbers
//! committed in `tests/data/eval/evo_reference.json` (written by `training/eval_fixtures.py`):
//! the synthetic pair committed beside it always, the published trajectories of
//! `../shared/data` when that folder is present.

use std::path::{Path, PathBuf};

use pipeline::eval::{
    AlignMode, AlignOptions, DeltaUnit, DuplicateStamps, EvalError, RpeOptions, Stats, Trajectory,
    TumOptions, TumRpeOptions, ate, rpe, tum_rpe,
};
use serde_json::Value;

/// Agreement required with evo (metres, degrees, and the scale factor).
const TOL: f64 = 1e-6;

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn fixtures() -> Value {
    let p = repo().join("tests/data/eval/evo_reference.json");
    let text = std::fs::read_to_string(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
    serde_json::from_str(&text).expect("evo_reference.json is JSON")
}

fn load(path: &Path) -> Trajectory {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    // evo keeps repeated stamps (one SDEVO estimate has one), so the comparison does too.
    let opts = TumOptions {
        duplicate_stamps: DuplicateStamps::Keep,
    };
    Trajectory::parse_tum_with(&text, opts).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// Largest differences seen, for the report printed at the end.
#[derive(Default)]
struct Worst {
    abs: f64,
    what: String,
    /// The same for evo's values only (the TUM script's acos angles are noisier).
    abs_evo: f64,
    what_evo: String,
    checked: usize,
}

impl Worst {
    fn check(&mut self, case: &str, what: &str, ours: f64, theirs: &Value) {
        let theirs = theirs
            .as_f64()
            .unwrap_or_else(|| panic!("{case}: {what}: fixture value missing"));
        // The sum of squares grows with the count; compare it relative to its size.
        let scale = if what.ends_with(".sse") || what.ends_with("stamps_sum") {
            theirs.abs().max(1.0)
        } else {
            1.0
        };
        let d = (ours - theirs).abs() / scale;
        assert!(
            d <= TOL,
            "{case}: {what}: ours {ours:.12} vs reference {theirs:.12} (diff {d:.3e})"
        );
        self.checked += 1;
        if d > self.abs {
            self.abs = d;
            self.what = format!("{case}: {what}");
        }
        if !what.starts_with("tum_") && d > self.abs_evo {
            self.abs_evo = d;
            self.what_evo = format!("{case}: {what}");
        }
    }

    fn stats(&mut self, case: &str, what: &str, s: &Stats, v: &Value, with_sse: bool) {
        for (k, x) in [
            ("rmse", s.rmse),
            ("mean", s.mean),
            ("median", s.median),
            ("std", s.std),
            ("min", s.min),
            ("max", s.max),
        ] {
            self.check(case, &format!("{what}.{k}"), x, &v[k]);
        }
        if with_sse {
            self.check(case, &format!("{what}.sse"), s.sse, &v["sse"]);
        }
    }
}

fn check_case(case: &Value, reference: &Trajectory, estimate: &Trajectory, worst: &mut Worst) {
    let name = case["name"].as_str().unwrap();
    if let Some(err) = case.get("error") {
        // evo found no stamp pair within 0.01 s: so must we.
        let r = ate(reference, estimate, &AlignOptions::default());
        assert!(
            matches!(r, Err(EvalError::NoOverlap { .. })),
            "{name}: evo says {err}, we got {r:?}"
        );
    } else {
        let matched = case["matched_poses"].as_u64().unwrap() as usize;
        for (mode, key) in [
            (AlignMode::None, "none"),
            (AlignMode::Se3, "se3"),
            (AlignMode::Sim3, "sim3"),
        ] {
            let want = &case["ape"][key];
            let opts = AlignOptions {
                align: mode,
                ..AlignOptions::default()
            };
            let got =
                ate(reference, estimate, &opts).unwrap_or_else(|e| panic!("{name} {key}: {e}"));
            assert_eq!(got.matched_poses(), matched, "{name}: matched poses");
            worst.stats(name, &format!("ape.{key}"), &got.stats, want, true);
            if mode != AlignMode::None {
                let a = got.aligned.alignment;
                worst.check(name, &format!("ape.{key}.scale"), a.scale, &want["scale"]);
                for i in 0..3 {
                    worst.check(
                        name,
                        &format!("ape.{key}.t{i}"),
                        a.translation[i],
                        &want["translation"][i],
                    );
                    for j in 0..3 {
                        worst.check(
                            name,
                            &format!("ape.{key}.R{i}{j}"),
                            a.rotation[i][j],
                            &want["rotation"][i][j],
                        );
                    }
                }
            }
        }
        for (unit, key) in [
            (DeltaUnit::Frames, "trans_part"),
            (DeltaUnit::Meters, "trans_part_1m"),
        ] {
            let want = &case["rpe"][key];
            let opts = RpeOptions {
                delta_unit: unit,
                ..RpeOptions::default()
            };
            match rpe(reference, estimate, &opts) {
                Ok(got) => {
                    assert!(
                        want.get("error").is_none(),
                        "{name}: rpe {key}: evo failed, we did not"
                    );
                    assert_eq!(
                        got.pairs.len() as u64,
                        want["pairs"].as_u64().unwrap(),
                        "{name}: rpe {key} pairs"
                    );
                    worst.stats(name, &format!("rpe.{key}"), &got.trans, want, true);
                    if unit == DeltaUnit::Frames {
                        let rot = &case["rpe"]["angle_deg"];
                        worst.stats(name, "rpe.angle_deg", &got.rot_deg, rot, true);
                    }
                }
                Err(e) => assert!(want.get("error").is_some(), "{name}: rpe {key}: {e}"),
            }
        }
    }
    let Some(tum) = case.get("tum_rpe") else {
        return;
    };
    let mut variants = vec![("tum_rpe".to_string(), tum, TumRpeOptions::default())];
    if let Some(s) = case.get("tum_rpe_sampled") {
        for k in ["100", "1000"] {
            let opts = TumRpeOptions {
                max_pairs: k.parse().unwrap(),
                ..TumRpeOptions::default()
            };
            variants.push((format!("tum_rpe_sampled.{k}"), &s[k], opts));
        }
    }
    if let Some(r) = case.get("tum_rpe_random") {
        let opts = TumRpeOptions {
            fixed_delta: false,
            max_pairs: 500,
            ..TumRpeOptions::default()
        };
        variants.push(("tum_rpe_random".to_string(), r, opts));
    }
    for (key, want, opts) in variants {
        match tum_rpe(reference, estimate, &opts) {
            Ok(got) => {
                assert_eq!(
                    got.pairs.len() as u64,
                    want["pairs"].as_u64().unwrap(),
                    "{name}: {key} pairs"
                );
                worst.stats(
                    name,
                    &format!("{key}.trans_m"),
                    &got.trans,
                    &want["trans_m"],
                    false,
                );
                worst.stats(
                    name,
                    &format!("{key}.rot_deg"),
                    &got.rot_deg,
                    &want["rot_deg"],
                    false,
                );
                worst.check(
                    name,
                    &format!("{key}.t_mean_cm"),
                    got.t_mean_cm(),
                    &want["t_mean_cm"],
                );
                worst.check(
                    name,
                    &format!("{key}.r_mean_deg"),
                    got.r_mean_deg(),
                    &want["r_mean_deg"],
                );
                let sum: f64 = got
                    .pairs
                    .iter()
                    .map(|p| p.stamp_est[0] + p.stamp_est[1])
                    .sum();
                worst.check(
                    name,
                    &format!("{key}.pair_stamps_sum"),
                    sum,
                    &want["pair_stamps_sum"],
                );
            }
            Err(e) => assert!(want.get("error").is_some(), "{name}: {key}: {e}"),
        }
    }
}

#[test]
fn synthetic_pair_matches_evo_and_the_tum_script() {
    let doc = fixtures();
    let case = doc["cases"]
        .as_array()
        .unwrap()
        .iter()
        .find(|c| c["name"] == "synthetic/pair")
        .expect("synthetic case in the fixture");
    let dir = repo();
    let reference = load(&dir.join(case["reference"].as_str().unwrap()));
    let estimate = load(&dir.join(case["estimate"].as_str().unwrap()));
    let mut worst = Worst::default();
    check_case(case, &reference, &estimate, &mut worst);
    assert!(
        worst.checked > 100,
        "only {} values compared",
        worst.checked
    );
    println!(
        "synthetic: {} values, largest difference {:.3e} ({}); evo only {:.3e} ({})",
        worst.checked, worst.abs, worst.what, worst.abs_evo, worst.what_evo
    );
}

#[test]
fn published_trajectories_match_evo_and_the_tum_script() {
    let data = repo().join("../shared/data");
    if !data.is_dir() {
        println!("../shared/data absent, skipped (published-trajectory comparison with evo)");
        return;
    }
    let doc = fixtures();
    let mut worst = Worst::default();
    let (mut done, mut absent) = (0, 0);
    for case in doc["cases"].as_array().unwrap() {
        if case["name"] == "synthetic/pair" {
            continue;
        }
        let r = data.join(case["reference"].as_str().unwrap());
        let e = data.join(case["estimate"].as_str().unwrap());
        if !(r.is_file() && e.is_file()) {
            println!("{}: data absent, skipped", case["name"]);
            absent += 1;
            continue;
        }
        check_case(case, &load(&r), &load(&e), &mut worst);
        done += 1;
    }
    println!(
        "{done} published cases ({absent} absent): {} values, largest difference {:.3e} ({}); \
         evo only {:.3e} ({})",
        worst.checked, worst.abs, worst.what, worst.abs_evo, worst.what_evo
    );
    assert!(done > 0 || absent > 0, "no case in the fixture");
}
