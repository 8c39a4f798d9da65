//! A seeded virtual stereo event camera with ground truth.
//!
//! The simulator renders textured box-and-plane scenes ([`Scene`]) through two distorted,
//! unrectified cameras ([`Rig`], presets in [`CameraPreset`]) moving along a smooth trajectory
//! ([`Trajectory`]), and turns the log irradiance into events with an ESIM-style pixel model
//! ([`EventConfig`]). It knows the truth: poses at any rate, depth and optical flow at any pixel
//! and time ([`Simulator`]). [`SimSource`] serves it as an [`events::EventSource`].
//!
//! Frames: world is the scene frame (metres, z up); cameras use OpenCV axes; poses are
//! `world_from_cam_left`; times are microseconds from the start of the simulation on a clock
//! shared by both cameras. Everything is a pure function of [`SimConfig`] (seed included):
//! bit-identical output whatever the thread count.
//!
//! ```no_run
//! use events::CameraId;
//! use sim::{SimConfig, Simulator};
//!
//! let sim = Simulator::new(SimConfig { scene: "desk".into(), camera: "gen3-vga".into(), duration_s: 2.0, ..SimConfig::default() })?;
//! let mut left = sim.camera_sim(CameraId::Left, 1)?;
//! let mut events = Vec::new();
//! while let Some(watermark_us) = left.next_chunk(&mut events) {
//!     // `events` now holds every left event before `watermark_us`, time-ordered.
//!     let _ = watermark_us;
//! }
//! let depth_m = sim.depth(CameraId::Left, [320.0, 240.0], 1_000_000); // z-depth at t = 1 s
//! let flow_pxps = sim.flow(CameraId::Left, [320.0, 240.0], 1_000_000); // optical flow, px/s
//! let poses = sim.ground_truth(); // world_from_cam_left at 1 kHz
//! # let _ = (depth_m, flow_pxps, poses);
//! # Ok::<(), sim::SimError>(())
//! ```
//!
//! Tools: `examples/snapshot.rs` writes a rendered frame and an event image as PNG;
//! `examples/throughput.rs` and `benches/chunk.rs` measure simulated seconds per wall second.
#![warn(missing_docs)]

mod camera;
mod camsim;
mod esim;
mod render;
mod rng;
mod scene;
mod source;
mod texture;
mod trajectory;

use std::sync::Arc;

pub use camera::{CameraPreset, Lens, PRESET_NAMES, Rig};
pub use camsim::{CHUNK_US, CameraSim};
pub use esim::EventConfig;
pub use render::CameraRays;
pub use rng::Rng;
pub use scene::{
    Flicker, Hit, Lighting, Motion, Object, Quad, SCENE_NAMES, Scene, SceneOptions, Surface,
    Viewpoint, box_quads,
};
pub use source::{SimSource, SimStream};
pub use texture::{
    Texture, TextureId, TextureKind, generate as generate_texture, generate_with_contrast,
};
pub use trajectory::{TRAJECTORY_NAMES, Trajectory, TrajectoryKind};

use events::{CameraId, CameraInfo, Pose, SensorTime, StampedPose, SyncRole, Vendor};
use nalgebra::{Isometry3, Vector3};

/// Why the simulator cannot run as configured. Each variant names what is allowed.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    /// The scene name is not a preset.
    #[error("unknown scene {name:?}; allowed: {allowed}")]
    UnknownScene {
        /// What was asked for.
        name: String,
        /// The preset names.
        allowed: String,
    },
    /// The camera preset name is not known.
    #[error("unknown camera preset {name:?}; allowed: {allowed}")]
    UnknownPreset {
        /// What was asked for.
        name: String,
        /// The preset names.
        allowed: String,
    },
    /// The trajectory kind is not known.
    #[error("unknown trajectory {name:?}; allowed: {allowed}")]
    UnknownTrajectory {
        /// What was asked for.
        name: String,
        /// The kinds.
        allowed: String,
    },
    /// A numeric parameter is out of its physical range.
    #[error("{name} = {value} is not allowed; expected {allowed}")]
    BadParameter {
        /// Parameter name as in [`SimConfig`] / [`EventConfig`].
        name: &'static str,
        /// The value given.
        value: f64,
        /// The allowed range, in words.
        allowed: String,
    },
    /// The simulated pair could not be turned into a `calib` rig (rectification failed).
    #[error("calibration of the simulated rig: {0}")]
    Calibration(#[from] calib::CalibError),
    /// The lens model cannot be inverted over the sensor.
    #[error("camera model: {reason}")]
    BadLens {
        /// What went wrong.
        reason: String,
    },
}

/// How often the renderer samples the scene: adaptively, so that the log irradiance of all but
/// the `1 − change_quantile` fastest-changing pixels changes by no more than `max_log_change`
/// between renders, within `[min, max]` intervals.
#[derive(Copy, Clone, Debug, PartialEq)]
pub struct RenderConfig {
    /// Target bound of the per-pixel log change between renders (log units, > 0). Smaller is
    /// more accurate (events are timed by linear interpolation between renders) and slower.
    pub max_log_change: f64,
    /// Which pixels the bound applies to: the `change_quantile` quantile of the per-pixel log
    /// change over the sensor (in `(0, 1]`; 1 = the maximum, as in ESIM). Below 1 a few pixels
    /// on a fast edge or a silhouette may exceed the bound instead of forcing every render to
    /// the shortest interval; their events are still timed by per-pixel linear interpolation.
    pub change_quantile: f64,
    /// Shortest render interval, µs (≥ 50): caps the cost of fast motion.
    pub min_interval_us: i64,
    /// Longest render interval, µs (≤ [`CHUNK_US`]).
    pub max_interval_us: i64,
}

impl Default for RenderConfig {
    /// Interval between 2.5 ms and 5 ms (render rate 200–400 Hz), bounded by a log change of
    /// 0.5 (two thresholds) at the 95th percentile of the pixels. The bounds are cost caps
    /// (see BENCHMARKS.md): linear interpolation times events to within one render interval,
    /// at most 5 ms, half of one bin of the tracker's 50 ms / 5-bin voxel grid. With the
    /// maximum instead of a quantile, the few pixels on a silhouette kept every interval at
    /// the 2.5 ms floor in hand-held scenes, which doubled the cost.
    fn default() -> Self {
        RenderConfig {
            max_log_change: 0.5,
            change_quantile: 0.95,
            min_interval_us: 2500,
            max_interval_us: 5000,
        }
    }
}

impl RenderConfig {
    fn validate(&self) -> Result<(), SimError> {
        if !(self.max_log_change > 0.0 && self.max_log_change <= 10.0) {
            return Err(SimError::BadParameter {
                name: "max_log_change",
                value: self.max_log_change,
                allowed: "a log change in (0, 10]".into(),
            });
        }
        if !(self.change_quantile > 0.0 && self.change_quantile <= 1.0) {
            return Err(SimError::BadParameter {
                name: "change_quantile",
                value: self.change_quantile,
                allowed: "a quantile in (0, 1]".into(),
            });
        }
        if !(50..=CHUNK_US).contains(&self.min_interval_us) {
            return Err(SimError::BadParameter {
                name: "min_interval_us",
                value: self.min_interval_us as f64,
                allowed: format!("an interval in [50, {CHUNK_US}] µs"),
            });
        }
        if !(self.min_interval_us..=CHUNK_US).contains(&self.max_interval_us) {
            return Err(SimError::BadParameter {
                name: "max_interval_us",
                value: self.max_interval_us as f64,
                allowed: format!("an interval in [min_interval_us, {CHUNK_US}] µs"),
            });
        }
        Ok(())
    }
}

/// Everything that defines a simulation. The output is a pure function of it.
#[derive(Clone, Debug, PartialEq)]
pub struct SimConfig {
    /// Scene preset: one of [`SCENE_NAMES`].
    pub scene: String,
    /// Seed for the scene, trajectory, rig and sensor noise.
    pub seed: u64,
    /// Simulated duration, seconds (> 0, ≤ 1 day).
    pub duration_s: f64,
    /// Camera preset: one of [`PRESET_NAMES`].
    pub camera: String,
    /// Trajectory kind ([`TRAJECTORY_NAMES`]); `None` picks the scene's natural one (room and
    /// desk: handheld, street: driving, random: one of smooth/handheld/drone by seed).
    pub trajectory: Option<String>,
    /// Stereo baseline, metres; `None` for the preset's.
    pub baseline_m: Option<f64>,
    /// Rotation of the right camera relative to the left, degrees (random axis by seed).
    pub rig_rotation_deg: f64,
    /// Event-sensor parameters; `None` for the preset's.
    pub events: Option<EventConfig>,
    /// Render-rate control.
    pub render: RenderConfig,
    /// Scene options (moving objects, night, texture size).
    pub scene_options: SceneOptions,
    /// Rate of the ground-truth pose list, Hz (≥ 200).
    pub gt_rate_hz: f64,
    /// Threads per camera (row bands); the output does not depend on it.
    pub threads: usize,
}

impl Default for SimConfig {
    fn default() -> Self {
        SimConfig {
            scene: "room".into(),
            seed: 0,
            duration_s: 10.0,
            camera: "davis346".into(),
            trajectory: None,
            baseline_m: None,
            rig_rotation_deg: 0.5,
            events: None,
            render: RenderConfig::default(),
            scene_options: SceneOptions::default(),
            gt_rate_hz: 1000.0,
            threads: 1,
        }
    }
}

/// A configured simulation: scene, trajectory, rig, and the ground-truth queries.
#[derive(Debug, Clone)]
pub struct Simulator {
    config: SimConfig,
    preset: CameraPreset,
    events: EventConfig,
    scene: Arc<Scene>,
    trajectory: Arc<Trajectory>,
    rig: Rig,
    stereo: calib::StereoRig,
    rays: [Arc<CameraRays>; 2],
}

impl Simulator {
    /// Validates `config` and builds the scene preset, trajectory and rig.
    pub fn new(config: SimConfig) -> Result<Simulator, SimError> {
        // Validate the cheap things before generating textures.
        CameraPreset::by_name(&config.camera)?;
        if let Some(t) = &config.trajectory {
            TrajectoryKind::by_name(t)?;
        }
        let scene = Scene::by_name(&config.scene, config.seed, config.scene_options)?;
        Simulator::with_scene(config, scene)
    }

    /// Like [`Simulator::new`] with a scene of your own (`config.scene` is then only a label).
    pub fn with_scene(config: SimConfig, scene: Scene) -> Result<Simulator, SimError> {
        if !(config.duration_s > 0.0 && config.duration_s <= 86_400.0) {
            return Err(SimError::BadParameter {
                name: "duration_s",
                value: config.duration_s,
                allowed: "a duration in (0, 86400] s".into(),
            });
        }
        if !(config.gt_rate_hz >= 200.0 && config.gt_rate_hz <= 1e6) {
            return Err(SimError::BadParameter {
                name: "gt_rate_hz",
                value: config.gt_rate_hz,
                allowed: "a pose rate in [200, 1e6] Hz".into(),
            });
        }
        if config.threads == 0 || config.threads > 256 {
            return Err(SimError::BadParameter {
                name: "threads",
                value: config.threads as f64,
                allowed: "1..=256 threads per camera".into(),
            });
        }
        config.render.validate()?;
        let preset = CameraPreset::by_name(&config.camera)?;
        let events = config.events.unwrap_or(preset.events);
        events.validate()?;
        let kind = match &config.trajectory {
            Some(t) => TrajectoryKind::by_name(t)?,
            None => match scene.name.as_str() {
                "street" => TrajectoryKind::Driving,
                "random" => [
                    TrajectoryKind::Smooth,
                    TrajectoryKind::Handheld,
                    TrajectoryKind::Drone,
                ][(rng::hash2(config.seed, 77) % 3) as usize],
                _ => TrajectoryKind::Handheld,
            },
        };
        let baseline_m = config.baseline_m.unwrap_or(preset.baseline_m);
        let rig = Rig::from_preset(&preset, baseline_m, config.rig_rotation_deg, config.seed)?;
        let trajectory = Trajectory::new(kind, &scene.viewpoint, config.duration_s, config.seed);
        let stereo = rig.to_calib(&format!("sim:{}", scene.name))?;
        let rays = [
            Arc::new(CameraRays::new(&rig.left)?),
            Arc::new(CameraRays::new(&rig.right)?),
        ];
        Ok(Simulator {
            config,
            preset,
            events,
            scene: Arc::new(scene),
            trajectory: Arc::new(trajectory),
            rig,
            stereo,
            rays,
        })
    }

    /// The configuration.
    pub fn config(&self) -> &SimConfig {
        &self.config
    }

    /// The event-sensor parameters in use.
    pub fn event_config(&self) -> &EventConfig {
        &self.events
    }

    /// The camera preset in use.
    pub fn preset(&self) -> &CameraPreset {
        &self.preset
    }

    /// The scene.
    pub fn scene(&self) -> &Scene {
        &self.scene
    }

    /// The trajectory.
    pub fn trajectory(&self) -> &Trajectory {
        &self.trajectory
    }

    /// The stereo rig.
    pub fn rig(&self) -> &Rig {
        &self.rig
    }

    /// The rig as `calib` sees it: the raw models, the extrinsics and a Bouguet rectification
    /// (what is embedded in recordings and what the pipeline rectifies with).
    pub fn stereo_rig(&self) -> &calib::StereoRig {
        &self.stereo
    }

    /// Simulated duration in µs.
    pub fn duration_us(&self) -> i64 {
        (self.config.duration_s * 1e6).round() as i64
    }

    /// The metadata of camera `id`.
    pub fn camera_info(&self, id: CameraId) -> CameraInfo {
        let lens = self.rig.lens(id);
        CameraInfo {
            id,
            vendor: Vendor::Simulator,
            model: self.preset.model.to_string(),
            serial: format!("sim-{}-{}", self.config.seed, id.name()),
            width: lens.width as u16,
            height: lens.height as u16,
            sync_role: if id == CameraId::Left {
                SyncRole::Master
            } else {
                SyncRole::Slave
            },
            origin: format!("sim:{}", self.scene.name),
        }
    }

    /// The event generator of camera `id`, starting at time 0 (`threads` row bands).
    pub fn camera_sim(&self, id: CameraId, threads: usize) -> Result<CameraSim, SimError> {
        CameraSim::new(
            id,
            self.scene.clone(),
            self.trajectory.clone(),
            self.rays[id.index()].clone(),
            self.rig.cam_from_cam_left(id).inverse(),
            self.events,
            self.config.render,
            self.config.seed,
            self.duration_us(),
            threads,
        )
    }

    /// `world_from_cam` of camera `id` at `t_us`.
    pub fn world_from_cam(&self, id: CameraId, t_us: i64) -> Isometry3<f64> {
        self.trajectory.world_from_cam_left(t_us as f64 * 1e-6)
            * self.rig.cam_from_cam_left(id).inverse()
    }

    /// Ground-truth `world_from_cam_left` poses from 0 to the end at `config.gt_rate_hz`.
    pub fn ground_truth(&self) -> Vec<StampedPose> {
        let step = 1e6 / self.config.gt_rate_hz;
        let n = (self.duration_us() as f64 / step).floor() as usize + 1;
        (0..n)
            .map(|k| {
                let t_us = (k as f64 * step).round() as i64;
                StampedPose {
                    t: SensorTime(t_us),
                    pose: to_pose(&self.world_from_cam(CameraId::Left, t_us)),
                }
            })
            .collect()
    }

    /// The surface point seen through pixel `px` (raw, distorted pixel coordinates) of camera
    /// `id` at `t_us`: `(object index, point in the object's frame, z-depth in metres)`.
    fn seen(&self, id: CameraId, px: [f64; 2], t_us: i64) -> Option<(usize, Vector3<f64>, f64)> {
        let xn = self.rig.lens(id).unproject(px)?;
        let world_from_cam = self.world_from_cam(id, t_us);
        let ray_cam = Vector3::new(xn[0], xn[1], 1.0);
        let dir = world_from_cam.rotation * ray_cam.normalize();
        let hit = self.scene.cast(
            &world_from_cam.translation.vector,
            &dir,
            t_us as f64 * 1e-6,
            0.01,
        )?;
        Some((hit.object, hit.p_in_object, hit.distance_m / ray_cam.norm()))
    }

    /// Ground-truth z-depth (metres along the camera's optical axis) of the surface seen at raw
    /// pixel `px` of camera `id` at `t_us`; `None` for the sky or outside the lens model.
    pub fn depth(&self, id: CameraId, px: [f64; 2], t_us: i64) -> Option<f64> {
        self.seen(id, px, t_us).map(|s| s.2)
    }

    /// Where the surface point seen at raw pixel `px` at `t0_us` appears at `t1_us` (raw pixel
    /// coordinates of camera `id`), following camera and object motion. No occlusion test: the
    /// point may be hidden at `t1_us`. `None` for the sky or when it leaves the front of the
    /// camera.
    pub fn track(&self, id: CameraId, px: [f64; 2], t0_us: i64, t1_us: i64) -> Option<[f64; 2]> {
        let (object, p_obj, _) = self.seen(id, px, t0_us)?;
        let p_world = self
            .scene
            .world_from_object(object, t1_us as f64 * 1e-6)
            .transform_point(&p_obj.into());
        let p_cam = self
            .world_from_cam(id, t1_us)
            .inverse_transform_point(&p_world);
        self.rig.lens(id).project(&p_cam.coords)
    }

    /// Instantaneous optical flow at raw pixel `px` of camera `id` at `t_us`, pixels per second
    /// (central difference over ±50 µs of [`Simulator::track`]).
    pub fn flow(&self, id: CameraId, px: [f64; 2], t_us: i64) -> Option<[f64; 2]> {
        let h = 50;
        let a = self.track(id, px, t_us, t_us - h)?;
        let b = self.track(id, px, t_us, t_us + h)?;
        let s = 1e6 / (2 * h) as f64;
        Some([(b[0] - a[0]) * s, (b[1] - a[1]) * s])
    }

    /// `world_from_rect_left` at `t_us`: the pose of the **rectified** left camera (the frame the
    /// tracker estimates; it shares the raw left camera's centre and differs by the rectifying
    /// rotation of [`calib::StereoRig::rect_from_cam`]).
    pub fn world_from_rect_left(&self, t_us: i64) -> Isometry3<f64> {
        let r = self.stereo.rect_from_cam(CameraId::Left).transpose(); // cam_from_rect
        let cam_from_rect = nalgebra::UnitQuaternion::from_matrix(&r);
        self.world_from_cam(CameraId::Left, t_us)
            * Isometry3::from_parts(nalgebra::Translation3::identity(), cam_from_rect)
    }

    /// Dense ground-truth z-depth of the **rectified** left image at `t_us`, sampled every
    /// `step` rectified pixels: entry `(v, u)` (row-major, `ceil(H/step) × ceil(W/step)`) is the
    /// depth, metres along the rectified optical axis, of the surface seen through rectified
    /// pixel `(step·u, step·v)`; `0.0` where the ray hits nothing (sky). Returns
    /// `(columns, rows, depths)`. With `step = 4` this is the tracker's ¼-resolution grid under
    /// its convention that feature pixel `f` sits at full-resolution coordinate `4f`.
    pub fn rectified_depth(&self, t_us: i64, step: usize) -> (usize, usize, Vec<f32>) {
        let step = step.max(1);
        let (w, h) = self.stereo.rectified_size();
        let (cols, rows) = ((w as usize).div_ceil(step), (h as usize).div_ceil(step));
        let k = self.stereo.rectified(CameraId::Left);
        let cam_from_rect = self.stereo.rect_from_cam(CameraId::Left).transpose();
        let world_from_cam = self.world_from_cam(CameraId::Left, t_us);
        let origin = world_from_cam.translation.vector;
        let t_s = t_us as f64 * 1e-6;
        let mut out = Vec::with_capacity(cols * rows);
        for v in 0..rows {
            for u in 0..cols {
                let ray_rect = Vector3::new(
                    ((u * step) as f64 - k.cx) / k.fx,
                    ((v * step) as f64 - k.cy) / k.fy,
                    1.0,
                );
                let dir = world_from_cam.rotation * (cam_from_rect * ray_rect).normalize();
                let z = self
                    .scene
                    .cast(&origin, &dir, t_s, 0.01)
                    .map_or(0.0, |hit| hit.distance_m / ray_rect.norm());
                out.push(z as f32);
            }
        }
        (cols, rows, out)
    }

    /// Log irradiance `ln(E + log_eps)` of camera `id` rendered at `t_us` (row-major, W×H).
    pub fn render_log(&self, id: CameraId, t_us: i64) -> Vec<f32> {
        let rays = &self.rays[id.index()];
        let mut geom = render::FrameGeometry::default();
        let t_s = t_us as f64 * 1e-6;
        let flicker = self.scene.lighting.flicker.map_or(1.0, |f| {
            (1.0 + f.amplitude * (2.0 * std::f64::consts::PI * f.frequency_hz * t_s).sin()) as f32
        });
        geom.prepare(
            &self.scene,
            rays,
            &self.world_from_cam(id, t_us),
            t_s,
            flicker,
            0..rays.height(),
        );
        let mut out = vec![0.0; rays.width() * rays.height()];
        let (mut e, mut sid, mut hit) = (Vec::new(), Vec::new(), Vec::new());
        render::render_rows(
            &geom,
            &self.scene,
            rays,
            0,
            rays.height(),
            self.events.log_eps as f32,
            &mut out,
            &mut e,
            &mut sid,
            &mut hit,
            render::simd_enabled(),
        );
        out
    }
}

/// Converts an isometry to the dependency-free pose type.
pub fn to_pose(iso: &Isometry3<f64>) -> Pose {
    let q = iso.rotation.quaternion();
    let t = iso.translation.vector;
    Pose {
        translation: [t.x, t.y, t.z],
        rotation_xyzw: [q.i, q.j, q.k, q.w],
    }
}
