//! Per-pixel event rectification tables: raw sensor pixel → rectified sub-pixel position, built
//! once per rig and applied per event without allocating (SDEVO builds the same table at start,
//! `shared/spec/tracker.md` §2.1).

use std::mem::MaybeUninit;

use events::{CameraId, Event};

use crate::rig::StereoRig;

pub use events::RectifiedEvent;

/// The rectification table of one camera.
///
/// A raw pixel is kept when its rectified position lands inside the rectified image, that is
/// in the area of one of its pixels: `−0.5 ≤ x < W − 0.5` and `−0.5 ≤ y < H − 0.5` (rounding
/// gives a valid pixel index). Raw pixels outside that, outside the raw sensor, or whose
/// undistortion fails (see [`crate::UndistortError`]) are dropped.
#[derive(Clone, Debug)]
pub struct RectifyMap {
    camera: CameraId,
    raw_width: u32,
    raw_height: u32,
    rect_width: u32,
    rect_height: u32,
    /// Row-major `raw_width · raw_height` entries plus one NaN sentinel for events outside the
    /// raw sensor; NaN `x` marks a dropped pixel.
    table: Vec<[f32; 2]>,
    valid_pixels: usize,
}

impl RectifyMap {
    /// Builds the table of camera `id` of `rig` (one exact undistortion per raw pixel:
    /// about 0.1 s for 1280×720).
    pub fn new(rig: &StereoRig, id: CameraId) -> RectifyMap {
        let cam = rig.camera(id);
        let (w, h) = (cam.width(), cam.height());
        let (rw, rh) = rig.rectified_size();
        let (x_max, y_max) = (rw as f64 - 0.5, rh as f64 - 0.5);
        let mut table = Vec::with_capacity(w as usize * h as usize + 1);
        let mut valid_pixels = 0;
        for v in 0..h {
            for u in 0..w {
                let entry = match rig.rectify_point(id, [u as f64, v as f64]) {
                    Ok([x, y]) if (-0.5..x_max).contains(&x) && (-0.5..y_max).contains(&y) => {
                        // f32 resolves 6e-5 px at x = 1280, far below the 1e-3 px parity
                        // budget of issue 4.
                        let e = [x as f32, y as f32];
                        // A position within half an f32 ulp of the upper bound could round up
                        // onto it; keep the half-open interval exact after rounding.
                        if (e[0] as f64) < x_max && (e[1] as f64) < y_max {
                            valid_pixels += 1;
                            e
                        } else {
                            [f32::NAN; 2]
                        }
                    }
                    _ => [f32::NAN; 2],
                };
                table.push(entry);
            }
        }
        table.push([f32::NAN; 2]);
        RectifyMap {
            camera: id,
            raw_width: w,
            raw_height: h,
            rect_width: rw,
            rect_height: rh,
            table,
            valid_pixels,
        }
    }

    /// Which camera this table belongs to.
    pub fn camera(&self) -> CameraId {
        self.camera
    }

    /// Raw sensor size (width, height) in pixels.
    pub fn raw_size(&self) -> (u32, u32) {
        (self.raw_width, self.raw_height)
    }

    /// Rectified image size (width, height) in pixels.
    pub fn rectified_size(&self) -> (u32, u32) {
        (self.rect_width, self.rect_height)
    }

    /// Number of raw pixels whose events are kept.
    pub fn valid_pixels(&self) -> usize {
        self.valid_pixels
    }

    /// Rectified position of raw pixel `(x, y)`, or `None` if events there are dropped.
    #[inline]
    pub fn rectify(&self, x: u16, y: u16) -> Option<(f32, f32)> {
        let e = self.table[self.index(x, y)];
        if e[0].is_nan() {
            None
        } else {
            Some((e[0], e[1]))
        }
    }

    #[inline(always)]
    fn index(&self, x: u16, y: u16) -> usize {
        let (x, y, w) = (x as usize, y as usize, self.raw_width as usize);
        if x < w && y < self.raw_height as usize {
            y * w + x
        } else {
            self.table.len() - 1
        }
    }

    /// Appends the rectified version of every kept event to `out`, in input order, and returns
    /// how many were dropped. Does not clear `out`. Allocates only when `out` has less spare
    /// capacity than `events.len()` (reuse one `Vec` and the steady state allocates nothing).
    pub fn rectify_events_into(&self, events: &[Event], out: &mut Vec<RectifiedEvent>) -> usize {
        out.reserve(events.len());
        let start = out.len();
        let spare: &mut [MaybeUninit<RectifiedEvent>] =
            &mut out.spare_capacity_mut()[..events.len()];
        let mut kept = 0;
        for ev in events {
            let e = self.table[self.index(ev.x, ev.y)];
            // Write unconditionally and advance only for kept events: no data-dependent branch.
            // `kept` never exceeds the index of the current event, so it is in bounds. (Unchecked
            // indexing measured no faster on the bench machine, so the bounds checks stay.)
            spare[kept] = MaybeUninit::new(RectifiedEvent {
                t: ev.t,
                x: e[0],
                y: e[1],
                polarity: ev.polarity,
            });
            kept += usize::from(!e[0].is_nan());
        }
        // SAFETY: the first `kept` slots of the spare capacity were initialised in the loop
        // above (slot `k` is written before `kept` moves past it), and `reserve` made room.
        unsafe { out.set_len(start + kept) };
        events.len() - kept
    }
}

/// The tables of both cameras.
#[derive(Clone, Debug)]
pub struct StereoMaps {
    /// Left camera table.
    pub left: RectifyMap,
    /// Right camera table.
    pub right: RectifyMap,
}

impl StereoMaps {
    /// Builds both tables.
    pub fn new(rig: &StereoRig) -> StereoMaps {
        StereoMaps {
            left: RectifyMap::new(rig, CameraId::Left),
            right: RectifyMap::new(rig, CameraId::Right),
        }
    }

    /// The table of camera `id`.
    pub fn get(&self, id: CameraId) -> &RectifyMap {
        match id {
            CameraId::Left => &self.left,
            CameraId::Right => &self.right,
        }
    }
}
