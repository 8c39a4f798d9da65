//! RPE as the TUM RGB-D benchmark's `evaluate_rpe.py` computes it (the copy in SDEVO's
//! `DEVO/scripts/`; datasets.md §6.5). With `--fixed_delta --delta 1 --delta_unit s` its
//! default output, "R: <mean rotation error, deg> - t: <mean translation error × 100>", is the
//! RPE in deg/s and cm/s that the Stereo-DEVO paper reports.

use super::EvalError;
use super::geom::Pose;
use super::pyrandom::PyRandom;
use super::stats::Stats;
use super::tum::Trajectory;

/// The unit of the script's `--delta_unit`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum TumDeltaUnit {
    /// Seconds (`s`, the script's default).
    #[default]
    Seconds,
    /// Metres of travelled path (`m`).
    Meters,
    /// Radians of accumulated rotation (`rad`).
    Radians,
    /// Degrees of accumulated rotation (`deg`).
    Degrees,
    /// Frames (`f`).
    Frames,
}

/// Options of [`tum_rpe`]; the default is what the paper's cm/s figure uses:
/// `--fixed_delta --delta 1 --delta_unit s`, 10000 pairs at most, seed 0, no offset, scale 1.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TumRpeOptions {
    /// `--fixed_delta`: pairs `delta` apart; without it every pair (or `max_pairs` random ones).
    pub fixed_delta: bool,
    /// `--delta`.
    pub delta: f64,
    /// `--delta_unit`.
    pub delta_unit: TumDeltaUnit,
    /// `--max_pairs` (0 = all): above it, a random subset as CPython's `random.sample` with
    /// seed [`TumRpeOptions::seed`] draws it.
    pub max_pairs: usize,
    /// `--offset` (s), added to the estimate's stamps.
    pub offset_s: f64,
    /// `--scale`, applied to the estimate's relative translations.
    pub scale: f64,
    /// The script's `random.seed(0)`.
    pub seed: u64,
}

impl Default for TumRpeOptions {
    fn default() -> TumRpeOptions {
        TumRpeOptions {
            fixed_delta: true,
            delta: 1.0,
            delta_unit: TumDeltaUnit::Seconds,
            max_pairs: 10_000,
            offset_s: 0.0,
            scale: 1.0,
            seed: 0,
        }
    }
}

/// One compared pair, as the script's `--save` file lists it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TumRpePair {
    /// Estimate stamps of the pair (s).
    pub stamp_est: [f64; 2],
    /// Ground-truth stamps used for them (s).
    pub stamp_gt: [f64; 2],
    /// Translation error (m).
    pub trans_m: f64,
    /// Rotation error (rad).
    pub rot_rad: f64,
}

/// The result of [`tum_rpe`].
#[derive(Clone, Debug, PartialEq)]
pub struct TumRpeResult {
    /// The compared pairs, in the script's order.
    pub pairs: Vec<TumRpePair>,
    /// Translation error statistics (m), as `--verbose` prints them.
    pub trans: Stats,
    /// Rotation error statistics (deg), as `--verbose` prints them.
    pub rot_deg: Stats,
}

impl TumRpeResult {
    /// The script's default "t:" figure: mean translation error × 100 (cm per `delta`; cm/s
    /// with the default options).
    pub fn t_mean_cm(&self) -> f64 {
        self.trans.mean * 100.0
    }

    /// The script's default "R:" figure: mean rotation error in degrees.
    pub fn r_mean_deg(&self) -> f64 {
        self.rot_deg.mean
    }
}

/// The script's reader keeps one pose per stamp (a Python dict: the later line wins) and
/// sorts by stamp.
fn dict_view(t: &Trajectory) -> (Vec<f64>, Vec<Pose>) {
    let mut stamps: Vec<f64> = Vec::with_capacity(t.len());
    let mut poses: Vec<Pose> = Vec::with_capacity(t.len());
    for (s, p) in t.stamps().iter().zip(t.poses()) {
        if stamps.last() == Some(s) {
            if let Some(last) = poses.last_mut() {
                *last = *p;
            }
        } else {
            stamps.push(*s);
            poses.push(*p);
        }
    }
    (stamps, poses)
}

/// The script's `find_closest_index`: a binary search that keeps the closest value seen on
/// its path (strictly closer replaces; an exact hit returns at once).
fn find_closest_index(l: &[f64], t: f64) -> usize {
    let mut beginning = 0usize;
    let mut difference = (l[0] - t).abs();
    let mut best = 0usize;
    let mut end = l.len();
    while beginning < end {
        let middle = (end + beginning) / 2;
        if (l[middle] - t).abs() < difference {
            difference = (l[middle] - t).abs();
            best = middle;
        }
        if t == l[middle] {
            return middle;
        } else if l[middle] > t {
            end = middle;
        } else {
            beginning = middle + 1;
        }
    }
    best
}

fn median(mut v: Vec<f64>) -> f64 {
    if v.is_empty() {
        return f64::NAN; // numpy.median([]) is nan (and every "> nan" test is false)
    }
    v.sort_by(f64::total_cmp);
    let m = v.len() / 2;
    if v.len() % 2 == 1 {
        v[m]
    } else {
        (v[m - 1] + v[m]) / 2.0
    }
}

/// The script's `scale(a, s)`: the translation multiplied by `s`.
fn scaled(p: &Pose, s: f64) -> Pose {
    Pose {
        rotation: p.rotation,
        translation: [
            p.translation[0] * s,
            p.translation[1] * s,
            p.translation[2] * s,
        ],
    }
}

/// Cumulative distance (or rotation) along the estimate, as the script's
/// `distances_along_trajectory` / `rotations_along_trajectory` (motion `P_{k+1}⁻¹ P_k`).
fn along(poses: &[Pose], f: impl Fn(&Pose) -> f64) -> Vec<f64> {
    let mut out = Vec::with_capacity(poses.len());
    let mut sum = 0.0;
    out.push(0.0);
    for w in poses.windows(2) {
        sum += f(&w[1].relative_to(&w[0]));
        out.push(sum);
    }
    out
}

/// RPE of `estimate` against `ground_truth` as the TUM RGB-D `evaluate_rpe.py` computes it
/// (see [`TumRpeOptions`]): pairs `(i, j)` on the estimate with `j` the pose closest to
/// `t_i + delta` (dropped when `j` is the last pose); for each, the ground-truth poses nearest to
/// `t_i + offset` and `t_j + offset`, skipped when either is farther than twice the median
/// ground-truth interval; error `(scale(E_j⁻¹ E_i))⁻¹ (G_j⁻¹ G_i)`, translation `‖t‖` (m) and
/// rotation `acos((tr R − 1)/2)`. No alignment.
///
/// Errors as the script's: [`EvalError::NoOverlap`] when fewer than 2 estimate stamps
/// overlap ("Number of overlap in the timestamps is too small"), [`EvalError::TooFewPoses`]
/// when fewer than 2 pairs are compared.
pub fn tum_rpe(
    ground_truth: &Trajectory,
    estimate: &Trajectory,
    options: &TumRpeOptions,
) -> Result<TumRpeResult, EvalError> {
    if !(options.delta.is_finite() && options.offset_s.is_finite() && options.scale.is_finite()) {
        return Err(EvalError::InvalidOption(
            "TUM RPE delta, offset and scale must be finite".into(),
        ));
    }
    let (stamps_gt, gt) = dict_view(ground_truth);
    let (stamps_est, est) = dict_view(estimate);
    if stamps_gt.is_empty() || stamps_est.len() < 2 {
        return Err(EvalError::TooFewPoses {
            what: "TUM RPE",
            need: 2,
            got: stamps_est.len().min(stamps_gt.len()),
        });
    }
    let offset = options.offset_s;
    // The script's overlap check: distinct estimate stamps reached by a round trip through the
    // nearest ground-truth stamp.
    let mut returned: Vec<usize> = Vec::new();
    for &t_est in &stamps_est {
        let t_gt = stamps_gt[find_closest_index(&stamps_gt, t_est + offset)];
        let back = find_closest_index(&stamps_est, t_gt - offset);
        if !returned.contains(&back) {
            returned.push(back);
            if returned.len() >= 2 {
                break;
            }
        }
    }
    if returned.len() < 2 {
        return Err(EvalError::NoOverlap {
            reference: super::Span {
                poses: stamps_gt.len(),
                start_s: stamps_gt[0],
                end_s: stamps_gt[stamps_gt.len() - 1],
            },
            estimate: super::Span {
                poses: stamps_est.len(),
                start_s: stamps_est[0],
                end_s: stamps_est[stamps_est.len() - 1],
            },
            max_diff: f64::INFINITY,
            offset,
        });
    }
    let n = stamps_est.len();
    let index_est: Vec<f64> = match options.delta_unit {
        TumDeltaUnit::Seconds => stamps_est.clone(),
        TumDeltaUnit::Meters => along(&est, |m| super::geom::norm3(m.translation)),
        TumDeltaUnit::Radians => along(&est, Pose::rotation_angle_acos),
        TumDeltaUnit::Degrees => along(&est, |m| {
            m.rotation_angle_acos() * 180.0 / std::f64::consts::PI
        }),
        TumDeltaUnit::Frames => (0..n).map(|i| i as f64).collect(),
    };
    let mut rng = PyRandom::seeded(options.seed);
    if n > u32::MAX as usize {
        return Err(EvalError::InvalidOption("too many poses".into()));
    }
    let pairs: Vec<(usize, usize)> = if !options.fixed_delta {
        if options.max_pairs == 0 || (n as f64) < (options.max_pairs as f64).sqrt() {
            (0..n).flat_map(|i| (0..n).map(move |j| (i, j))).collect()
        } else {
            (0..options.max_pairs)
                .map(|_| {
                    let i = rng.randint_below(n as u32) as usize;
                    let j = rng.randint_below(n as u32) as usize;
                    (i, j)
                })
                .collect()
        }
    } else {
        let mut pairs = Vec::new();
        for i in 0..n {
            let j = find_closest_index(&index_est, index_est[i] + options.delta);
            if j != n - 1 {
                pairs.push((i, j));
            }
        }
        if options.max_pairs != 0 && pairs.len() > options.max_pairs {
            if pairs.len() > u32::MAX as usize {
                return Err(EvalError::InvalidOption("too many pose pairs".into()));
            }
            rng.sample_indices(pairs.len() as u32, options.max_pairs)
                .into_iter()
                .map(|k| pairs[k])
                .collect()
        } else {
            pairs
        }
    };
    let gt_max = 2.0 * median(stamps_gt.windows(2).map(|w| w[1] - w[0]).collect());
    let mut out = Vec::with_capacity(pairs.len());
    for (i, j) in pairs {
        let (s0, s1) = (stamps_est[i], stamps_est[j]);
        let g0 = find_closest_index(&stamps_gt, s0 + offset);
        let g1 = find_closest_index(&stamps_gt, s1 + offset);
        if (stamps_gt[g0] - (s0 + offset)).abs() > gt_max
            || (stamps_gt[g1] - (s1 + offset)).abs() > gt_max
        {
            continue;
        }
        let a = scaled(&est[j].relative_to(&est[i]), options.scale);
        let b = gt[g1].relative_to(&gt[g0]);
        let e = a.relative_to(&b);
        out.push(TumRpePair {
            stamp_est: [s0, s1],
            stamp_gt: [stamps_gt[g0], stamps_gt[g1]],
            trans_m: super::geom::norm3(e.translation),
            rot_rad: e.rotation_angle_acos(),
        });
    }
    if out.len() < 2 {
        return Err(EvalError::TooFewPoses {
            what: "TUM RPE (compared pose pairs)",
            need: 2,
            got: out.len(),
        });
    }
    let trans: Vec<f64> = out.iter().map(|p| p.trans_m).collect();
    let rot: Vec<f64> = out
        .iter()
        .map(|p| p.rot_rad * 180.0 / std::f64::consts::PI)
        .collect();
    let too_few = EvalError::TooFewPoses {
        what: "TUM RPE",
        need: 2,
        got: 0,
    };
    Ok(TumRpeResult {
        trans: Stats::of(&trans).ok_or(too_few.clone())?,
        rot_deg: Stats::of(&rot).ok_or(too_few)?,
        pairs: out,
    })
}
