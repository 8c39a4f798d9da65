//! A [`FrontEnd`] that answers from known geometry instead of a network: a camera trajectory
//! and a scene of planes. Its "update operator" returns the exact correction to the true
//! correspondence (plus optional seeded Gaussian noise) with a fixed confidence, and its block
//! matching scores are `−|x_candidate − x_true|`. It exercises the whole tracker — patch graph,
//! motion probe, stereo association, depth from disparity, BA, keyframes — without weights, and
//! measures the tracker's own overhead (the `track` benchmark). The simulator-driven oracle of the
//! root package's tests works the same way on rendered scenes.

use super::frontend::{EdgeRef, FeatureGrid, FrontEnd, FrontEndError, PatchRef, StateSet};
use super::project::Intrinsics;
use super::se3::Se3;
use crate::net::{SplitMix64, Uniforms};

/// A plane `n · p = offset` in world coordinates (`n` unit length).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Plane {
    /// Unit normal.
    pub normal: [f64; 3],
    /// Offset along the normal (m).
    pub offset: f64,
}

/// Settings of [`GeometricFrontEnd`].
#[derive(Clone, Debug, PartialEq)]
pub struct GeometricScene {
    /// Full-resolution rectified left intrinsics (the right camera shares them).
    pub intrinsics: Intrinsics,
    /// True baseline (m).
    pub baseline_m: f64,
    /// Planes; a ray hits the nearest one in front of the camera.
    pub planes: Vec<Plane>,
    /// `(t_us, cam_from_world)` of the left camera, sorted by time; poses between samples are
    /// interpolated (linear on the tangent of the relative pose).
    pub trajectory: Vec<(i64, Se3)>,
    /// Standard deviation of noise added to the temporal corrections (¼-res px).
    pub noise_px: f64,
    /// Confidence returned for valid correspondences.
    pub confidence: f32,
    /// Seed for patch placement and noise.
    pub seed: u64,
}

/// See the module docs.
pub struct GeometricFrontEnd {
    scene: GeometricScene,
    intr4: Intrinsics,
    grid: FeatureGrid,
    m: usize,
    rng: SplitMix64,
    /// Per slot: pose of the frame.
    slot_pose: Vec<Se3>,
    /// Per slot and patch: the world point seen by the patch centre (NaN if none).
    points: Vec<[f64; 3]>,
}

impl GeometricFrontEnd {
    /// A front end for `scene`.
    pub fn new(scene: GeometricScene) -> GeometricFrontEnd {
        let i = scene.intrinsics;
        let seed = scene.seed;
        GeometricFrontEnd {
            intr4: Intrinsics {
                fx: i.fx / 4.0,
                fy: i.fy / 4.0,
                cx: i.cx / 4.0,
                cy: i.cy / 4.0,
            },
            scene,
            grid: FeatureGrid {
                h: 0,
                w: 0,
                hidden_dim: 0,
            },
            m: 0,
            rng: SplitMix64(seed),
            slot_pose: Vec::new(),
            points: Vec::new(),
        }
    }

    /// The true `cam_from_world` at `t_us`.
    pub fn pose_at(&self, t_us: i64) -> Se3 {
        let tr = &self.scene.trajectory;
        let idx = tr.partition_point(|s| s.0 <= t_us);
        if idx == 0 {
            return tr[0].1;
        }
        if idx == tr.len() {
            return tr[tr.len() - 1].1;
        }
        let (a, b) = (tr[idx - 1], tr[idx]);
        let u = (t_us - a.0) as f64 / (b.0 - a.0) as f64;
        let mut xi = (b.1 * a.1.inverse()).log();
        xi.iter_mut().for_each(|v| *v *= u);
        Se3::exp(xi) * a.1
    }

    fn gaussian(&mut self) -> f64 {
        let u = 1.0 - self.rng.next_uniform();
        let v = self.rng.next_uniform();
        (-2.0 * u.ln()).sqrt() * (2.0 * std::f64::consts::PI * v).cos()
    }

    /// The world point seen at ¼-res pixel `px` from `cam_from_world`.
    fn cast(&self, cam_from_world: &Se3, px: [f64; 2]) -> Option<[f64; 3]> {
        let i = &self.intr4;
        let ray_c = [(px[0] - i.cx) / i.fx, (px[1] - i.cy) / i.fy, 1.0];
        let world_from_cam = cam_from_world.inverse();
        let o = world_from_cam.translation;
        let rot = world_from_cam.rotation;
        let d = rot.rotate(ray_c);
        let mut best: Option<f64> = None;
        for p in &self.scene.planes {
            let nd = dot(p.normal, d);
            if nd.abs() < 1e-9 {
                continue;
            }
            let s = (p.offset - dot(p.normal, o)) / nd;
            if s > 0.05 && best.is_none_or(|b| s < b) {
                best = Some(s);
            }
        }
        best.map(|s| [o[0] + s * d[0], o[1] + s * d[1], o[2] + s * d[2]])
    }

    /// ¼-res pixel of world point `p` in the left (`right = false`) or right camera.
    fn project(&self, cam_from_world: &Se3, p: [f64; 3], right: bool) -> Option<[f64; 2]> {
        let mut c = cam_from_world.act(p);
        if right {
            c[0] -= self.scene.baseline_m;
        }
        if c[2] < 0.05 {
            return None;
        }
        let i = &self.intr4;
        let px = [i.fx * c[0] / c[2] + i.cx, i.fy * c[1] / c[2] + i.cy];
        let inside = px[0] > -0.5
            && px[1] > -0.5
            && px[0] < self.grid.w as f64 - 0.5
            && px[1] < self.grid.h as f64 - 0.5;
        inside.then_some(px)
    }
}

fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

impl FrontEnd for GeometricFrontEnd {
    fn prepare(
        &mut self,
        width: usize,
        height: usize,
        patches_per_frame: usize,
        slots: usize,
    ) -> Result<FeatureGrid, FrontEndError> {
        self.grid = FeatureGrid {
            h: height.div_ceil(4),
            w: width.div_ceil(4),
            hidden_dim: 0,
        };
        self.m = patches_per_frame;
        self.slot_pose = vec![Se3::IDENTITY; slots];
        self.points = vec![[f64::NAN; 3]; slots * patches_per_frame];
        Ok(self.grid)
    }

    fn encode_left(
        &mut self,
        slot: u32,
        t_us: i64,
        _voxels: &[f32],
        centres: &mut [[f32; 2]],
    ) -> Result<(), FrontEndError> {
        let s = slot as usize;
        let pose = self.pose_at(t_us);
        self.slot_pose[s] = pose;
        let (w, h) = (self.grid.w as f64, self.grid.h as f64);
        for (p, c) in centres.iter_mut().enumerate().take(self.m) {
            // Integer centres in [1, w−2] × [1, h−2] (network.md §4.4).
            let x = 1.0 + (self.rng.next_uniform() * (w - 2.0)).floor().min(w - 3.0);
            let y = 1.0 + (self.rng.next_uniform() * (h - 2.0)).floor().min(h - 3.0);
            *c = [x as f32, y as f32];
            self.points[s * self.m + p] = self.cast(&pose, [x, y]).unwrap_or([f64::NAN; 3]);
        }
        Ok(())
    }

    fn encode_right(&mut self, _slot: u32, _voxels: &[f32]) -> Result<(), FrontEndError> {
        Ok(())
    }

    fn remap_states(&mut self, _set: StateSet, _map: &[u32]) -> Result<(), FrontEndError> {
        Ok(()) // No recurrent state (hidden_dim 0).
    }

    fn update(
        &mut self,
        _set: StateSet,
        edges: &[EdgeRef],
        coords: &[f32],
        delta: &mut [f32],
        weight: &mut [f32],
    ) -> Result<(), FrontEndError> {
        for (e, edge) in edges.iter().enumerate() {
            let p = self.points[edge.source_slot as usize * self.m + edge.patch as usize];
            let target = self.slot_pose[edge.target_slot as usize];
            let c = [coords[e * 18 + 4] as f64, coords[e * 18 + 13] as f64];
            match self.project(&target, p, false) {
                Some(gt) if p[0].is_finite() => {
                    let (nx, ny) = if self.scene.noise_px > 0.0 {
                        (
                            self.gaussian() * self.scene.noise_px,
                            self.gaussian() * self.scene.noise_px,
                        )
                    } else {
                        (0.0, 0.0)
                    };
                    delta[2 * e] = (gt[0] - c[0] + nx) as f32;
                    delta[2 * e + 1] = (gt[1] - c[1] + ny) as f32;
                    weight[2 * e] = self.scene.confidence;
                    weight[2 * e + 1] = self.scene.confidence;
                }
                _ => {
                    delta[2 * e..2 * e + 2].fill(0.0);
                    weight[2 * e..2 * e + 2].fill(0.0);
                }
            }
        }
        Ok(())
    }

    fn stereo_scores(
        &mut self,
        patches: &[PatchRef],
        offsets: &[f32],
        scores: &mut [f32],
    ) -> Result<(), FrontEndError> {
        let n = offsets.len();
        for (q, pr) in patches.iter().enumerate() {
            let p = self.points[pr.slot as usize * self.m + pr.patch as usize];
            let gt = self.project(&self.slot_pose[pr.slot as usize], p, true);
            for (s, &o) in offsets.iter().enumerate() {
                scores[q * n + s] = match gt {
                    Some(g) if p[0].is_finite() => -((pr.centre[0] - o) as f64 - g[0]).abs() as f32,
                    _ => 0.0,
                };
            }
        }
        Ok(())
    }

    fn stereo_refine(
        &mut self,
        patches: &[PatchRef],
        _first_row: usize,
        _coords: &[f32],
        weight: &mut [f32],
    ) -> Result<(), FrontEndError> {
        for (q, pr) in patches.iter().enumerate() {
            let p = self.points[pr.slot as usize * self.m + pr.patch as usize];
            let ok = p[0].is_finite()
                && self
                    .project(&self.slot_pose[pr.slot as usize], p, true)
                    .is_some();
            let w = if ok { self.scene.confidence } else { 0.0 };
            weight[2 * q] = w;
            weight[2 * q + 1] = w;
        }
        Ok(())
    }
}
