//! Tracker configuration: every key of tracker.md §4.1 with the reference defaults, the tunable
//! constants of §4.3, and the per-dataset presets of §4.2.
//!
//! Keys deserialise (serde) from snake_case names (`patches_per_frame`) or the reference's
//! upper-case names (`PATCHES_PER_FRAME`); unknown keys are an error. Parsing a file (TOML) is
//! the binary's job; this crate only derives `Deserialize` and `Serialize` (the binary merges a
//! file over a preset through a TOML table).

use serde::{Deserialize, Serialize};

use super::ba::{BaConfig, JacobianGate, StereoWeighting};

/// Motion model for the pose of a new frame (tracker.md §7 step 6).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "SCREAMING_SNAKE_CASE")]
pub enum MotionModel {
    /// `T_n = Exp(damping · Log(T_{n−1} T_{n−2}⁻¹)) · T_{n−1}` (every shipped config).
    DampedLinear,
    /// `T_n = T_{n−1}`.
    Static,
}

/// The named presets of tracker.md §4.2, and `sim` for the simulator's rigs.
pub const PRESET_NAMES: [&str; 7] = ["dsec", "rpg", "mvsec", "vector", "tumvie", "m3ed", "sim"];

/// An unknown preset name.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
#[error("unknown tracker preset {name:?}; allowed: dsec, rpg, mvsec, vector, tumvie, m3ed, sim")]
pub struct UnknownPreset {
    /// What was asked for.
    pub name: String,
}

/// A configuration value out of its allowed range.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[error("tracker config: {key} = {value} is not allowed; expected {allowed}")]
pub struct ConfigError {
    /// The key (snake_case).
    pub key: &'static str,
    /// The value given, as text.
    pub value: String,
    /// The allowed range, in words.
    pub allowed: &'static str,
}

/// All tracker settings. [`Default`] is `config.py`'s defaults (§4.1) and the constants of §4.3.
#[derive(Clone, Debug, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrackerConfig {
    /// `BUFFER_SIZE` (4096): the reference's keyframe capacity. Accepted for compatibility and
    /// ignored: this tracker keeps removed and old frames as compact poses and has no limit.
    #[serde(alias = "BUFFER_SIZE")]
    pub buffer_size: usize,
    /// `PATCHES_PER_FRAME` (M, 80): patches per frame; a positive multiple of 4. Any value works
    /// with any network size (a smaller shipped model included).
    #[serde(alias = "PATCHES_PER_FRAME")]
    pub patches_per_frame: usize,
    /// `REMOVAL_WINDOW` (20): edges whose patch frame is older than `n − RW` are dropped.
    #[serde(alias = "REMOVAL_WINDOW")]
    pub removal_window: usize,
    /// `OPTIMIZATION_WINDOW` (12): poses older than `n − OW` are fixed in BA.
    #[serde(alias = "OPTIMIZATION_WINDOW")]
    pub optimization_window: usize,
    /// `PATCH_LIFETIME` (r, 12): temporal edge span.
    #[serde(alias = "PATCH_LIFETIME")]
    pub patch_lifetime: usize,
    /// `SEARCH_RANGE` (180): stereo disparity candidates, ¼-px steps at ¼ resolution (1
    /// full-res px each).
    #[serde(alias = "SEARCH_RANGE")]
    pub search_range: usize,
    /// Sub-pixel block matching (true; not in the reference, `false` restores it): the
    /// reference's scores are bilinear between ¼-res pixels, so its argmax lands on whole ¼-res
    /// pixels (4 full-res px) and small disparities quantise coarsely (a DAVIS rig's 1–3 ¼-res
    /// px become depth errors of tens of %). With this on, a parabola through the scores one
    /// ¼-res px either side of the winner moves the disparity by at most ±½ of that pixel.
    pub stereo_subpixel: bool,
    /// `MIN_DEPTH` (0.1 m): stereo depth clamp.
    #[serde(alias = "MIN_DEPTH")]
    pub min_depth: f64,
    /// `MAX_DEPTH` (1000 m): stereo depth clamp.
    #[serde(alias = "MAX_DEPTH")]
    pub max_depth: f64,
    /// `KEYFRAME_INDEX` (4): the removal candidate is keyframe `n − 4`.
    #[serde(alias = "KEYFRAME_INDEX")]
    pub keyframe_index: usize,
    /// `KEYFRAME_THRESH` (12.5 ¼-res px): mean flow below which the candidate is removed.
    #[serde(alias = "KEYFRAME_THRESH")]
    pub keyframe_thresh: f64,
    /// `MOTION_MODEL` (`DAMPED_LINEAR`).
    #[serde(alias = "MOTION_MODEL")]
    pub motion_model: MotionModel,
    /// `MOTION_DAMPING` (0.5).
    #[serde(alias = "MOTION_DAMPING")]
    pub motion_damping: f64,
    /// `MIXED_PRECISION` (true): fp16 network in the reference. The CPU network runs f32; a GPU
    /// front end may honour it.
    #[serde(alias = "MIXED_PRECISION")]
    pub mixed_precision: bool,
    /// `PATCH_SELECTOR` ("scorer"; network.md §4).
    #[serde(alias = "PATCH_SELECTOR")]
    pub patch_selector: String,
    /// `SCORER_EVAL_MODE` ("multi").
    #[serde(alias = "SCORER_EVAL_MODE")]
    pub scorer_eval_mode: String,
    /// `SCORER_EVAL_USE_GRID` (true).
    #[serde(alias = "SCORER_EVAL_USE_GRID")]
    pub scorer_eval_use_grid: bool,
    /// `NORM` ("std"; network.md §1.2).
    #[serde(alias = "NORM")]
    pub norm: String,
    /// `GRADIENT_BIAS` (false): unused by the reference, accepted.
    #[serde(alias = "GRADIENT_BIAS")]
    pub gradient_bias: bool,

    // §4.3 constants that are meant to be tunable.
    /// First-frame rule: while no keyframe exists, frames whose raw left voxel has fewer than
    /// this fraction of non-zero entries are dropped (0.02).
    pub first_frame_min_nonzero: f64,
    /// Keyframes that must pass the motion probe before initialisation (8).
    pub init_frames: usize,
    /// `update()` calls at initialisation (1 + 4 = 5; DEVO/DPVO used 12; quirk 13 kept).
    pub init_updates: usize,
    /// Motion-probe threshold on the median delta (2.0 ¼-res px).
    pub motion_probe_thresh: f64,
    /// Gauss–Newton iterations per `update()` (2).
    pub ba_iterations: usize,
    /// `update()` calls per frame once initialised (1, as DPVO/DEVO; more give the update
    /// operator more recurrent steps on the newest edges at proportional cost).
    pub updates_per_frame: usize,
    /// β of the keyframe flow blend (0.5).
    pub keyframe_flow_beta: f64,
    /// Stereo row weighting (quirk 1): `doubled_y` (reference) or `per_axis`.
    pub stereo_weighting: StereoWeightingKey,
    /// Treatment of gated temporal rows (quirk 2): `whole_row` (fixed, default) or `reference`.
    pub jacobian_gate: JacobianGateKey,
    /// Seed of the stochastic patch selector (the reference seeds torch with 1234).
    pub seed: u64,
    /// Consecutive frames with fewer than `lost_min_valid_fraction` valid temporal BA rows after
    /// which the track is declared lost and the tracker re-initialises (3).
    pub lost_after_frames: usize,
    /// See `lost_after_frames` (0.05).
    pub lost_min_valid_fraction: f64,
}

/// [`StereoWeighting`] as a configuration value.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum StereoWeightingKey {
    /// `2 × weight_lr[1]` on both rows (reference, quirk 1).
    DoubledY,
    /// `weight_lr[0]` on x, `weight_lr[1]` on y.
    PerAxis,
}

/// [`JacobianGate`] as a configuration value.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum JacobianGateKey {
    /// Reference behaviour (quirk 2).
    Reference,
    /// Drop gated rows.
    WholeRow,
}

impl Default for TrackerConfig {
    fn default() -> TrackerConfig {
        TrackerConfig {
            buffer_size: 4096,
            patches_per_frame: 80,
            removal_window: 20,
            optimization_window: 12,
            patch_lifetime: 12,
            search_range: 180,
            stereo_subpixel: true,
            min_depth: 0.1,
            max_depth: 1000.0,
            keyframe_index: 4,
            keyframe_thresh: 12.5,
            motion_model: MotionModel::DampedLinear,
            motion_damping: 0.5,
            mixed_precision: true,
            patch_selector: "scorer".into(),
            scorer_eval_mode: "multi".into(),
            scorer_eval_use_grid: true,
            norm: "std".into(),
            gradient_bias: false,
            first_frame_min_nonzero: 0.02,
            init_frames: 8,
            init_updates: 5,
            motion_probe_thresh: 2.0,
            ba_iterations: 2,
            updates_per_frame: 1,
            keyframe_flow_beta: 0.5,
            stereo_weighting: StereoWeightingKey::DoubledY,
            jacobian_gate: JacobianGateKey::WholeRow,
            seed: 1234,
            lost_after_frames: 3,
            lost_min_valid_fraction: 0.05,
        }
    }
}

impl TrackerConfig {
    /// The per-dataset overrides of tracker.md §4.2 on top of the defaults:
    /// `dsec`, `rpg`, `mvsec`, `vector`, `tumvie`, `m3ed`; and `sim`, ours, for the simulator's
    /// DAVIS/Prophesee-like rigs (`sim:` sources use it unless another preset is given): the
    /// defaults with `SEARCH_RANGE` 32. Their baselines of 5–20 cm and fx ≈ 185–225 px give
    /// disparities under 7 ¼-res px (28 full-res px) beyond 1 m; the default 180 candidates
    /// reach 45 ¼-res px, where a wrong match reads as a patch a few decimetres away, and the
    /// metric scale collapses (measured: the estimate travelled 6 % of the true path). The
    /// reference tunes SEARCH_RANGE per sequence the same way (MVSEC, a DAVIS346 rig with a
    /// 10 cm baseline, uses 30).
    pub fn preset(name: &str) -> Result<TrackerConfig, UnknownPreset> {
        if name == "sim" {
            return Ok(TrackerConfig {
                search_range: 32,
                ..TrackerConfig::default()
            });
        }
        // (M, RW, OW, r, SR, KF_THRESH, MAX_DEPTH)
        let (m, rw, ow, r, sr, kf, max_depth) = match name {
            "dsec" => (96, 10, 10, 10, 100, 15.0, 100.0),
            "rpg" => (96, 12, 10, 13, 150, 5.0, 1000.0),
            "mvsec" => (96, 22, 13, 15, 30, 5.0, 1000.0),
            "vector" => (96, 10, 10, 10, 100, 15.0, 1000.0),
            "tumvie" => (96, 10, 10, 10, 300, 15.0, 1000.0),
            "m3ed" => (144, 10, 10, 10, 25, 15.0, 1000.0),
            _ => {
                return Err(UnknownPreset {
                    name: name.to_string(),
                });
            }
        };
        Ok(TrackerConfig {
            patches_per_frame: m,
            removal_window: rw,
            optimization_window: ow,
            patch_lifetime: r,
            search_range: sr,
            keyframe_thresh: kf,
            min_depth: 0.1,
            max_depth,
            ..TrackerConfig::default()
        })
    }

    /// Checks ranges (called by the tracker's constructor).
    pub fn validate(&self) -> Result<(), ConfigError> {
        let bad = |key, value: String, allowed| {
            Err(ConfigError {
                key,
                value,
                allowed,
            })
        };
        let m = self.patches_per_frame;
        if m == 0 || !m.is_multiple_of(4) || m > 4096 {
            return bad(
                "patches_per_frame",
                m.to_string(),
                "a multiple of 4 in 4..=4096",
            );
        }
        if self.patch_lifetime == 0 || self.patch_lifetime > 64 {
            return bad(
                "patch_lifetime",
                self.patch_lifetime.to_string(),
                "1..=64 frames",
            );
        }
        if self.removal_window == 0 || self.removal_window > 64 {
            return bad(
                "removal_window",
                self.removal_window.to_string(),
                "1..=64 frames",
            );
        }
        if self.optimization_window == 0 || self.optimization_window > 64 {
            return bad(
                "optimization_window",
                self.optimization_window.to_string(),
                "1..=64 frames",
            );
        }
        if self.search_range == 0 || self.search_range > 4096 {
            return bad(
                "search_range",
                self.search_range.to_string(),
                "1..=4096 candidates",
            );
        }
        if !(self.min_depth > 0.0 && self.max_depth > self.min_depth && self.max_depth.is_finite())
        {
            return bad(
                "min_depth/max_depth",
                format!("{}/{}", self.min_depth, self.max_depth),
                "0 < min_depth < max_depth < ∞",
            );
        }
        if self.keyframe_index < 2 || self.keyframe_index > 32 {
            return bad("keyframe_index", self.keyframe_index.to_string(), "2..=32");
        }
        if !(self.keyframe_thresh.is_finite() && self.keyframe_thresh >= 0.0) {
            return bad(
                "keyframe_thresh",
                self.keyframe_thresh.to_string(),
                "a finite flow ≥ 0",
            );
        }
        if !(0.0..=1.0).contains(&self.motion_damping) {
            return bad(
                "motion_damping",
                self.motion_damping.to_string(),
                "a factor in [0, 1]",
            );
        }
        if self.init_frames < 2 || self.init_frames > 64 {
            return bad(
                "init_frames",
                self.init_frames.to_string(),
                "2..=64 keyframes",
            );
        }
        if self.init_updates == 0 {
            return bad("init_updates", "0".into(), "at least 1");
        }
        if !(1..=16).contains(&self.updates_per_frame) {
            return bad(
                "updates_per_frame",
                self.updates_per_frame.to_string(),
                "1..=16",
            );
        }
        if !(0.0..=1.0).contains(&self.first_frame_min_nonzero) {
            return bad(
                "first_frame_min_nonzero",
                self.first_frame_min_nonzero.to_string(),
                "a fraction in [0, 1]",
            );
        }
        if !(0.0..=1.0).contains(&self.keyframe_flow_beta) {
            return bad(
                "keyframe_flow_beta",
                self.keyframe_flow_beta.to_string(),
                "a fraction in [0, 1]",
            );
        }
        if self.patch_selector != "scorer" && self.patch_selector != "random" {
            return bad(
                "patch_selector",
                self.patch_selector.clone(),
                "\"scorer\" or \"random\"",
            );
        }
        if self.norm != "std" && self.norm != "none" {
            return bad("norm", self.norm.clone(), "\"std\" or \"none\"");
        }
        Ok(())
    }

    /// The BA settings this configuration implies.
    pub fn ba_config(&self) -> BaConfig {
        BaConfig {
            iterations: self.ba_iterations,
            gate: match self.jacobian_gate {
                JacobianGateKey::Reference => JacobianGate::Reference,
                JacobianGateKey::WholeRow => JacobianGate::WholeRow,
            },
            stereo_weighting: match self.stereo_weighting {
                StereoWeightingKey::DoubledY => StereoWeighting::DoubledY,
                StereoWeightingKey::PerAxis => StereoWeighting::PerAxis,
            },
            ..BaConfig::reference()
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_match_config_py() {
        let c = TrackerConfig::default();
        assert_eq!(
            (
                c.buffer_size,
                c.patches_per_frame,
                c.removal_window,
                c.optimization_window,
                c.patch_lifetime,
                c.search_range
            ),
            (4096, 80, 20, 12, 12, 180)
        );
        assert_eq!((c.min_depth, c.max_depth), (0.1, 1000.0));
        assert_eq!((c.keyframe_index, c.keyframe_thresh), (4, 12.5));
        assert_eq!(
            (c.motion_model, c.motion_damping),
            (MotionModel::DampedLinear, 0.5)
        );
        assert_eq!(
            (c.init_frames, c.init_updates, c.motion_probe_thresh),
            (8, 5, 2.0)
        );
        c.validate().unwrap();
    }

    #[test]
    fn presets_match_the_evaluation_yamls() {
        let d = TrackerConfig::preset("dsec").unwrap();
        assert_eq!(
            (
                d.patches_per_frame,
                d.removal_window,
                d.optimization_window,
                d.patch_lifetime,
                d.search_range,
                d.keyframe_thresh,
                d.max_depth
            ),
            (96, 10, 10, 10, 100, 15.0, 100.0)
        );
        let m = TrackerConfig::preset("mvsec").unwrap();
        assert_eq!(
            (
                m.removal_window,
                m.optimization_window,
                m.patch_lifetime,
                m.search_range
            ),
            (22, 13, 15, 30)
        );
        assert_eq!(
            TrackerConfig::preset("m3ed").unwrap().patches_per_frame,
            144
        );
        assert_eq!(TrackerConfig::preset("tumvie").unwrap().search_range, 300);
        assert_eq!(TrackerConfig::preset("rpg").unwrap().keyframe_thresh, 5.0);
        for name in PRESET_NAMES {
            TrackerConfig::preset(name).unwrap().validate().unwrap();
        }
        let e = TrackerConfig::preset("kitti").unwrap_err();
        assert!(e.to_string().contains("kitti") && e.to_string().contains("dsec"));
    }

    #[test]
    fn deserialises_both_key_styles_and_rejects_unknown_keys() {
        let c: TrackerConfig = serde_json::from_str(
            r#"{"PATCHES_PER_FRAME": 48, "search_range": 30, "MOTION_MODEL": "STATIC",
                "stereo_weighting": "per_axis"}"#,
        )
        .unwrap();
        assert_eq!(c.patches_per_frame, 48);
        assert_eq!(c.search_range, 30);
        assert_eq!(c.motion_model, MotionModel::Static);
        assert_eq!(c.stereo_weighting, StereoWeightingKey::PerAxis);
        assert_eq!(c.removal_window, 20);
        let e = serde_json::from_str::<TrackerConfig>(r#"{"PATCHES_PER_FRAM": 48}"#).unwrap_err();
        assert!(e.to_string().contains("PATCHES_PER_FRAM"), "{e}");
        let bad = TrackerConfig {
            patches_per_frame: 10,
            ..TrackerConfig::default()
        };
        assert_eq!(bad.validate().unwrap_err().key, "patches_per_frame");
        for n in [0, 17] {
            let bad = TrackerConfig {
                updates_per_frame: n,
                ..TrackerConfig::default()
            };
            assert_eq!(bad.validate().unwrap_err().key, "updates_per_frame");
        }
    }
}
