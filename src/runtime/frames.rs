//! Stereo windows → rectified events → raw voxel grids: the tracker's input frames
//! (tracker.md §2).
//!
//! One [`FrameBuilder`] owns, per camera, the calibration's per-pixel rectification table, a
//! reusable rectified-event buffer and a voxel grid, all allocated in [`FrameBuilder::new`]; a
//! frame is built with no allocation once the event buffers have grown to the largest window.
//!
//! Decisions against the reference voxel node (tracker.md §2.3, §2.6), kept or fixed:
//! - **kept**: each 100 ms tick builds its grid from the first `voxel_duration_us` (50 ms) of the
//!   tick, so half of the events are not used; the shipped configurations and the official
//!   weights' evaluation were run this way. `voxel_duration_us` is configurable (100 ms uses all).
//! - **kept**: the time origin of the bins is the window's first event, and the frame's stamp is
//!   that event's time plus half the voxel duration (the reference's `t₀ + D/2`), so trajectories
//!   line up with the published ones.
//! - **fixed**: both cameras use the same window grid (the synchroniser's, starting at the first
//!   left event) instead of each aligning windows to its own first event; the reference's
//!   left/right windows could be offset by the difference of the first event times.
//! - **fixed**: an empty window gives an all-zero grid flagged `empty` (the reference dereferences
//!   an empty range); the tracker decides what to do with it.

use anyhow::{Result, bail};
use calib::{RectifyMap, StereoMaps, StereoRig};
use events::{CameraId, Event, RectifiedEvent, StereoWindow};
use pipeline::voxel::VoxelGrid;

/// How frames are built.
#[derive(Copy, Clone, Debug, PartialEq)]
pub struct FrameOptions {
    /// Length of the voxel window at the start of each tick, µs (reference: 50 ms).
    pub voxel_duration_us: i64,
    /// Remove hot pixels (entries above μ + 10σ) before normalising (the reference does this for
    /// the TUM-VIE, M3ED and ESIO datasets only).
    pub remove_hot_pixels: bool,
    /// Uniform decimation above this many events per grid (reference: 2,000,000).
    pub max_events: usize,
}

impl Default for FrameOptions {
    fn default() -> FrameOptions {
        FrameOptions {
            voxel_duration_us: pipeline::voxel::DEFAULT_DURATION_US,
            remove_hot_pixels: false,
            max_events: 2_000_000,
        }
    }
}

/// What one camera's grid of a frame holds.
#[derive(Copy, Clone, Debug, Default, PartialEq)]
pub struct CameraFrameStats {
    /// Events of the tick inside the voxel window.
    pub events: usize,
    /// Of those, events whose rectified position fell outside the rectified image.
    pub dropped_outside: usize,
    /// Hot-pixel entries zeroed.
    pub hot_pixels: usize,
}

/// One stereo frame's metadata; the grids live in the builder ([`FrameBuilder::grid`]).
#[derive(Copy, Clone, Debug, PartialEq)]
pub struct FrameInfo {
    /// The synchroniser's window index.
    pub index: u64,
    /// Frame stamp in µs of sensor time (left camera clock): first voxel event + D/2, or the
    /// window start + D/2 when the left camera had no event.
    pub t_us: i64,
    /// Per camera (left, right).
    pub cameras: [CameraFrameStats; 2],
}

impl FrameInfo {
    /// True when either camera's grid has no event (the tracker cannot use such a frame).
    pub fn empty(&self) -> bool {
        self.cameras.iter().any(|c| c.events == c.dropped_outside)
    }
}

/// Builds the tracker's stereo frames.
pub struct FrameBuilder {
    maps: StereoMaps,
    options: FrameOptions,
    rectified: [Vec<RectifiedEvent>; 2],
    grids: [VoxelGrid; 2],
}

impl FrameBuilder {
    /// Builds the rectification tables and grids for `rig`.
    pub fn new(rig: &StereoRig, options: FrameOptions) -> Result<FrameBuilder> {
        if options.voxel_duration_us <= 0 {
            bail!(
                "the voxel duration must be positive, got {} µs",
                options.voxel_duration_us
            );
        }
        let (w, h) = rig.rectified_size();
        Ok(FrameBuilder {
            maps: StereoMaps::new(rig),
            options,
            rectified: [Vec::with_capacity(1 << 16), Vec::with_capacity(1 << 16)],
            grids: [
                VoxelGrid::new(w as usize, h as usize),
                VoxelGrid::new(w as usize, h as usize),
            ],
        })
    }

    /// Rectified image size (width, height).
    pub fn size(&self) -> (usize, usize) {
        (self.grids[0].width(), self.grids[0].height())
    }

    /// Both grids (left, right).
    pub fn grids(&self) -> (&VoxelGrid, &VoxelGrid) {
        (&self.grids[0], &self.grids[1])
    }

    /// Builds the raw (not yet normalised: the tracker applies the network's normalisation)
    /// grids of `window`'s first `voxel_duration_us`; with `parallel` the two cameras side by
    /// side on two cores (the network's thread pool), else one after the other (the grids are
    /// the same either way).
    pub fn build_with(&mut self, window: &StereoWindow, parallel: bool) -> FrameInfo {
        let d = self.options.voxel_duration_us;
        let start = window.window.start.0;
        let end = start.saturating_add(d);
        let options = &self.options;
        let [rect_l, rect_r] = &mut self.rectified;
        let [grid_l, grid_r] = &mut self.grids;
        let (map_l, map_r) = (
            self.maps.get(CameraId::Left),
            self.maps.get(CameraId::Right),
        );
        let (evs_l, evs_r) = (
            window.camera(CameraId::Left),
            window.camera(CameraId::Right),
        );
        let (mut left, mut right) = Default::default();
        pipeline::join(
            parallel,
            || left = build_camera(map_l, evs_l, start, end, options, rect_l, grid_l),
            || right = build_camera(map_r, evs_r, start, end, options, rect_r, grid_r),
        );
        let ((cam_l, t0_left), (cam_r, _)) = (left, right);
        FrameInfo {
            index: window.index,
            t_us: t0_left.unwrap_or(start) + d / 2,
            cameras: [cam_l, cam_r],
        }
    }
}

/// One camera's grid of the events in `[start, end)`: rectify into `out`, splat into `grid`,
/// hot pixels; returns its statistics and the first rectified event's time.
fn build_camera(
    map: &RectifyMap,
    evs: &[Event],
    start: i64,
    end: i64,
    options: &FrameOptions,
    out: &mut Vec<RectifiedEvent>,
    grid: &mut VoxelGrid,
) -> (CameraFrameStats, Option<i64>) {
    // Window events are in time order (the synchroniser drops out-of-order ones).
    let lo = evs.partition_point(|e| e.t < start);
    let hi = evs.partition_point(|e| e.t < end);
    let evs = &evs[lo..hi];
    out.clear();
    let dropped = map.rectify_events_into(evs, out);
    grid.rebuild(out, options.voxel_duration_us, options.max_events);
    let hot = if options.remove_hot_pixels {
        grid.remove_hot_pixels()
    } else {
        0
    };
    let stats = CameraFrameStats {
        events: evs.len(),
        dropped_outside: dropped,
        hot_pixels: hot,
    };
    (stats, out.first().map(|e| e.t()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use events::{Event, Polarity, SensorTime, TickWindow};

    /// A 64×48 pinhole pair with a 0.1 m baseline, as ROS camera_info files.
    fn rig() -> StereoRig {
        let text = "\
%YAML:1.0
image_width: 64
image_height: 48
camera_name: left
camera_matrix: {rows: 3, cols: 3, data: [50, 0, 32, 0, 50, 24, 0, 0, 1]}
distortion_model: plumb_bob
distortion_coefficients: {rows: 1, cols: 5, data: [0, 0, 0, 0, 0]}
rectification_matrix: {rows: 3, cols: 3, data: [1, 0, 0, 0, 1, 0, 0, 0, 1]}
projection_matrix: {rows: 3, cols: 4, data: [50, 0, 32, 0, 0, 50, 24, 0, 0, 0, 1, 0]}
";
        let right = text
            .replace("left", "right")
            .replace("[50, 0, 32, 0, 0, 50", "[50, 0, 32, -5, 0, 50");
        static N: std::sync::atomic::AtomicUsize = std::sync::atomic::AtomicUsize::new(0);
        let n = N.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        let dir = std::env::temp_dir().join(format!("sdevo-frames-{}-{n}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let (l, r) = (dir.join("left.yaml"), dir.join("right.yaml"));
        std::fs::write(&l, text).unwrap();
        std::fs::write(&r, right).unwrap();
        let rig = calib::load_pair(&l, &r).unwrap();
        let _ = std::fs::remove_dir_all(&dir);
        rig
    }

    fn window(left: Vec<Event>, right: Vec<Event>) -> StereoWindow {
        let mut w = StereoWindow::with_capacity(16);
        w.index = 3;
        w.window = TickWindow {
            start: SensorTime(1_000_000),
            end: SensorTime(1_100_000),
        };
        w.events = [left, right];
        w
    }

    #[test]
    fn uses_the_first_voxel_duration_and_stamps_t0_plus_half() {
        let rig = rig();
        assert!((rig.baseline_m() - 0.1).abs() < 1e-9);
        let mut b = FrameBuilder::new(&rig, FrameOptions::default()).unwrap();
        let ev = |t, x, y| Event::new(t, x, y, Polarity::On);
        let left = vec![
            ev(1_010_000, 10, 10),
            ev(1_020_000, 11, 10),
            ev(1_060_000, 12, 10),
        ];
        let right = vec![ev(1_000_500, 5, 5)];
        let f = b.build_with(&window(left, right), false);
        assert_eq!(f.index, 3);
        assert_eq!(f.t_us, 1_010_000 + 25_000);
        assert_eq!(
            f.cameras[0].events, 2,
            "the event at +60 ms is outside the 50 ms voxel"
        );
        assert_eq!(f.cameras[1].events, 1);
        assert!(!f.empty());
        // Raw splats: the two ON events inside the image add up to +2.
        assert!((b.grids().0.sum() - 2.0).abs() < 1e-5);
        assert!((b.grids().1.sum() - 1.0).abs() < 1e-5);
    }

    #[test]
    fn empty_window_is_flagged_and_stamped_from_the_window() {
        let mut b = FrameBuilder::new(&rig(), FrameOptions::default()).unwrap();
        let f = b.build_with(
            &window(vec![], vec![Event::new(1_000_100, 1, 1, Polarity::Off)]),
            false,
        );
        assert!(f.empty());
        assert_eq!(f.t_us, 1_000_000 + 25_000);
        assert!(b.grids().0.data().iter().all(|v| *v == 0.0));
    }

    #[test]
    fn parallel_build_gives_the_serial_grids() {
        let rig = rig();
        let opts = FrameOptions {
            remove_hot_pixels: true,
            ..FrameOptions::default()
        };
        let (mut serial, mut par) = (
            FrameBuilder::new(&rig, opts).unwrap(),
            FrameBuilder::new(&rig, opts).unwrap(),
        );
        // Sub-pixel positions through the rectification table, both polarities, both cameras,
        // some events past the 50 ms voxel window.
        let evs = |seed: u64| -> Vec<Event> {
            let mut r = pipeline::net::SplitMix64(seed);
            use pipeline::net::Uniforms;
            (0..4000i64)
                .map(|k| {
                    let x = (r.next_uniform() * 64.0) as u16;
                    let y = (r.next_uniform() * 48.0) as u16;
                    let p = if r.next_uniform() < 0.5 {
                        Polarity::On
                    } else {
                        Polarity::Off
                    };
                    Event::new(1_000_000 + k * 20, x, y, p)
                })
                .collect()
        };
        let w = window(evs(1), evs(2));
        let a = serial.build_with(&w, false);
        let b = par.build_with(&w, true);
        assert_eq!(a, b);
        assert_eq!(a.cameras[0].events, 2500);
        for (g, h) in [
            (serial.grids().0, par.grids().0),
            (serial.grids().1, par.grids().1),
        ] {
            assert!(g.sum() != 0.0);
            let same = g
                .data()
                .iter()
                .zip(h.data())
                .all(|(x, y)| x.to_bits() == y.to_bits());
            assert!(same, "grids differ");
        }
    }

    #[test]
    fn rejects_a_non_positive_duration() {
        let opts = FrameOptions {
            voxel_duration_us: 0,
            ..FrameOptions::default()
        };
        assert!(FrameBuilder::new(&rig(), opts).is_err());
    }
}
