//! Synthetic stereo BA problems with a known truth, with the reference's patch graph (tracker.md
//! §6.4): a forward-moving, slowly turning camera, patches at random pixels and depths, temporal
//! and stereo targets from the true geometry plus optional Gaussian pixel noise. Used by the BA
//! tests and the `ba` benchmark; deterministic for a seed.

use std::ops::Range;

use super::ba::{BaProblem, PatchState, StereoEdge, TemporalEdge};
use super::project::{Intrinsics, reproject};
use super::se3::Se3;
use crate::net::{SplitMix64, Uniforms};

/// What to generate.
#[derive(Clone, Debug, PartialEq)]
pub struct SyntheticConfig {
    /// Keyframes appended in total (the graph keeps the newest `removal_window + 1`).
    pub frames: usize,
    /// Patches per frame `M`.
    pub patches_per_frame: usize,
    /// Temporal edge span `r` (`PATCH_LIFETIME`).
    pub patch_lifetime: usize,
    /// `REMOVAL_WINDOW`: patches older than `n − RW − 1` have no edges left.
    pub removal_window: usize,
    /// `OPTIMIZATION_WINDOW`: poses `max(n − OW, 1)..n` are optimised.
    pub optimisation_window: usize,
    /// Stereo baseline (m).
    pub baseline_m: f64,
    /// ¼-res intrinsics of the left camera.
    pub intrinsics: Intrinsics,
    /// Standard deviation of the Gaussian noise added to every target coordinate (¼-res px).
    pub pixel_noise_px: f64,
    /// Seed of the generator.
    pub seed: u64,
}

impl SyntheticConfig {
    /// The DSEC evaluation configuration (tracker.md §4.2: M = 96, RW = OW = r = 10; baseline
    /// 0.599 m as in the DSEC eval script, §12) on a 640×480 sensor at ¼ resolution.
    pub fn dsec(seed: u64) -> SyntheticConfig {
        SyntheticConfig {
            frames: 30,
            patches_per_frame: 96,
            patch_lifetime: 10,
            removal_window: 10,
            optimisation_window: 10,
            baseline_m: 0.599,
            intrinsics: Intrinsics {
                fx: 142.0,
                fy: 142.0,
                cx: 80.0,
                cy: 60.0,
            },
            pixel_noise_px: 0.0,
            seed,
        }
    }
}

/// A generated problem and its truth.
#[derive(Clone, Debug)]
pub struct SyntheticProblem {
    /// Intrinsics used for every edge.
    pub intrinsics: Intrinsics,
    /// The true stereo extrinsic `(−baseline_m, 0, 0)`.
    pub cam_right_from_cam_left: Se3,
    /// True world→left-camera poses, one per keyframe slot.
    pub true_cam_from_world: Vec<Se3>,
    /// True patches, indexed by global patch id `slot·M + p`.
    pub true_patches: Vec<PatchState>,
    /// Temporal edges of the live graph (forward block, then backward block per append).
    pub temporal: Vec<TemporalEdge>,
    /// One stereo edge per live patch.
    pub stereo: Vec<StereoEdge>,
    /// `max(n − OW, 1)..n`.
    pub optimised_poses: Range<usize>,
}

fn gaussian(rng: &mut SplitMix64) -> f64 {
    // Box–Muller; 1 − u keeps the logarithm finite.
    let u = 1.0 - rng.next_uniform();
    let v = rng.next_uniform();
    (-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * v).cos()
}

fn uniform(rng: &mut SplitMix64, lo: f64, hi: f64) -> f64 {
    lo + (hi - lo) * rng.next_uniform()
}

impl SyntheticProblem {
    /// Generates the problem of `cfg`.
    ///
    /// # Panics
    /// If `cfg.frames` or `cfg.patch_lifetime` is 0.
    pub fn generate(cfg: &SyntheticConfig) -> SyntheticProblem {
        assert!(cfg.frames > 0 && cfg.patch_lifetime > 0);
        let mut rng = SplitMix64(cfg.seed);
        let intr = cfg.intrinsics;
        let (n, m, r) = (cfg.frames, cfg.patches_per_frame, cfg.patch_lifetime);

        // Camera centre moves ≈ 0.15 m forward per frame with some sideways drift; the heading
        // turns by up to ±0.02 rad per frame.
        let mut world_from_cam = Se3::IDENTITY;
        let mut true_cam_from_world = Vec::with_capacity(n);
        for f in 0..n {
            if f > 0 {
                let step = [
                    uniform(&mut rng, -0.05, 0.05),
                    uniform(&mut rng, -0.02, 0.02),
                    uniform(&mut rng, 0.10, 0.20),
                    uniform(&mut rng, -0.01, 0.01),
                    uniform(&mut rng, -0.02, 0.02),
                    uniform(&mut rng, -0.01, 0.01),
                ];
                world_from_cam = world_from_cam * Se3::exp(step);
            }
            true_cam_from_world.push(world_from_cam.inverse());
        }

        let true_patches: Vec<PatchState> = (0..n * m)
            .map(|_| PatchState {
                centre_px: [
                    uniform(&mut rng, 4.0, 2.0 * intr.cx - 4.0),
                    uniform(&mut rng, 4.0, 2.0 * intr.cy - 4.0),
                ],
                inv_depth: 1.0 / uniform(&mut rng, 4.0, 20.0),
            })
            .collect();

        let oldest_live = n.saturating_sub(cfg.removal_window + 1);
        let mut temporal = Vec::new();
        let mut push = |rng: &mut SplitMix64, i: usize, j: usize, p: usize| {
            if i < oldest_live {
                return;
            }
            let k = i * m + p;
            let patch = &true_patches[k];
            let j_from_i = true_cam_from_world[j] * true_cam_from_world[i].inverse();
            let px = reproject(&intr, &j_from_i, patch.centre_px, patch.inv_depth).pixel;
            temporal.push(TemporalEdge {
                source_frame: i as u32,
                target_frame: j as u32,
                patch: k as u32,
                target_px: [
                    px[0] + cfg.pixel_noise_px * gaussian(rng),
                    px[1] + cfg.pixel_noise_px * gaussian(rng),
                ],
                weight: [uniform(rng, 0.2, 1.0), uniform(rng, 0.2, 1.0)],
            });
        };
        for appended in 1..=n {
            let first = appended.saturating_sub(r);
            let newest = appended - 1;
            for i in first..newest {
                for p in 0..m {
                    push(&mut rng, i, newest, p);
                }
            }
            for p in 0..m {
                for j in first..=newest {
                    push(&mut rng, newest, j, p);
                }
            }
        }

        let mut stereo = Vec::new();
        for (k, patch) in true_patches.iter().enumerate().skip(oldest_live * m) {
            let disparity_px = intr.fx * cfg.baseline_m * patch.inv_depth;
            stereo.push(StereoEdge {
                patch: k as u32,
                target_px: [
                    patch.centre_px[0] - disparity_px + cfg.pixel_noise_px * gaussian(&mut rng),
                    patch.centre_px[1],
                ],
                weight: [uniform(&mut rng, 0.2, 1.0), uniform(&mut rng, 0.2, 1.0)],
            });
        }

        SyntheticProblem {
            intrinsics: intr,
            cam_right_from_cam_left: BaProblem::rectified_rig(cfg.baseline_m),
            true_cam_from_world,
            true_patches,
            temporal,
            stereo,
            optimised_poses: n.saturating_sub(cfg.optimisation_window).max(1)..n,
        }
    }

    /// The BA problem over this graph with the true rig and window.
    pub fn problem(&self) -> BaProblem<'_> {
        BaProblem {
            intrinsics: self.intrinsics,
            cam_right_from_cam_left: self.cam_right_from_cam_left,
            temporal: &self.temporal,
            stereo: &self.stereo,
            optimised_poses: self.optimised_poses.clone(),
        }
    }

    /// A start state: optimised poses perturbed by `Exp(ξ)` with ξ ~ N(0, σ²) per component
    /// (`pose_sigma_m` for τ, `pose_sigma_rad` for φ), live inverse depths scaled by
    /// `1 + N(0, inv_depth_rel²)` (clamped to ≥ 0.2×). Fixed poses stay true.
    pub fn perturbed_state(
        &self,
        seed: u64,
        pose_sigma_m: f64,
        pose_sigma_rad: f64,
        inv_depth_rel: f64,
    ) -> (Vec<Se3>, Vec<PatchState>) {
        let mut rng = SplitMix64(seed);
        let mut poses = self.true_cam_from_world.clone();
        for t in self.optimised_poses.clone() {
            let mut xi = [0.0; 6];
            for (c, v) in xi.iter_mut().enumerate() {
                let sigma = if c < 3 { pose_sigma_m } else { pose_sigma_rad };
                *v = sigma * gaussian(&mut rng);
            }
            poses[t] = poses[t].retract_left(xi);
        }
        let mut patches = self.true_patches.clone();
        for e in &self.stereo {
            let p = &mut patches[e.patch as usize];
            p.inv_depth *= (1.0 + inv_depth_rel * gaussian(&mut rng)).max(0.2);
        }
        (poses, patches)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn dsec_graph_has_the_spec_edge_count() {
        // tracker.md §6.4: E = M · Σ_{a=0..RW} (r + min(a, r−1)) = 15,744 for DSEC.
        let p = SyntheticProblem::generate(&SyntheticConfig::dsec(1));
        assert_eq!(p.temporal.len(), 15_744);
        assert_eq!(p.stereo.len(), 11 * 96);
        assert_eq!(p.optimised_poses, 20..30);
    }
}
