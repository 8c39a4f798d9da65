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
    /// Row-major `raw_width · raw_height` entries plus one [`DROPPED`] sentinel for events
    /// outside the raw sensor; each entry is the rectified `(x, y)` as [`pack_xy`] packs it, or
    /// [`DROPPED`] for a dropped pixel.
    table: Vec<u64>,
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
                            pack_xy(e[0], e[1])
                        } else {
                            DROPPED
                        }
                    }
                    _ => DROPPED,
                };
                table.push(entry);
            }
        }
        table.push(DROPPED);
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
        (e != DROPPED).then(|| unpack_xy(e))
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
    ///
    /// The events go through in blocks of `BLOCK` (64): the table indices of the next block are
    /// computed (and, for tables of at least `PREFETCH_MIN_BYTES`, 512 KiB, their cache lines
    /// prefetched) before the current block's entries are read, so the table reads of events
    /// that land far apart are in flight together instead of waiting on each other.
    /// Every event is written (two 8-byte stores) and the output cursor advances only for kept
    /// ones: no data-dependent branch.
    pub fn rectify_events_into(&self, events: &[Event], out: &mut Vec<RectifiedEvent>) -> usize {
        if self.table.len() * std::mem::size_of::<u64>() >= PREFETCH_MIN_BYTES {
            self.rectify_blocks::<true>(events, out)
        } else {
            self.rectify_blocks::<false>(events, out)
        }
    }

    /// [`Self::rectify_events_into`] with the prefetch on or off (both paths are tested).
    #[doc(hidden)]
    pub fn rectify_blocks<const PREFETCH: bool>(
        &self,
        events: &[Event],
        out: &mut Vec<RectifiedEvent>,
    ) -> usize {
        out.reserve(events.len());
        let start = out.len();
        let dst = out.spare_capacity_mut()[..events.len()].as_mut_ptr();
        let table = self.table.as_slice();
        let (w, h) = (self.raw_width as usize, self.raw_height as usize);
        let sentinel = table.len() - 1;
        // Events off the sensor are rare (decoders already drop them): a predicted branch to a
        // cold path costs less than the select a combined bounds test compiles to.
        #[cold]
        #[inline(never)]
        fn off_sensor(sentinel: usize) -> usize {
            std::hint::black_box(sentinel)
        }
        let index = |ev: &Event| {
            let (x, y) = (ev.x as usize, ev.y as usize);
            if x >= w {
                return off_sensor(sentinel);
            }
            if y >= h {
                return off_sensor(sentinel);
            }
            y * w + x
        };
        let mut kept = 0usize;
        // Writes event `ev` with table entry `table[i]` at the cursor and advances it when kept.
        let mut emit = |ev: &Event, i: usize| {
            // SAFETY: `index` returns `y·w + x < w·h` or `sentinel = w·h`, both below
            // `table.len() = w·h + 1`.
            let e = unsafe { *table.get_unchecked(i) };
            let (x, y) = unpack_xy(e);
            // SAFETY: `kept` is at most the number of events emitted before this one, so it is
            // below `events.len()`, the length of the spare slice `dst` points into.
            unsafe {
                dst.add(kept).write(MaybeUninit::new(RectifiedEvent::new(
                    ev.t,
                    x,
                    y,
                    ev.polarity,
                )))
            };
            kept += usize::from(e != DROPPED);
        };
        // Two index blocks in turn: while block `b` is written from one, the indices of block
        // `b + 1` go into the other and their table lines are prefetched, so every prefetch is
        // 64 to 128 events ahead of its read.
        let blocks = events.chunks_exact(BLOCK);
        let rest = blocks.remainder();
        let mut idx = [[0u32; BLOCK]; 2];
        let fill = |slots: &mut [u32; BLOCK], block: &[Event]| {
            for (slot, ev) in slots.iter_mut().zip(block) {
                let i = index(ev);
                if PREFETCH {
                    // SAFETY: `i < table.len()` (see `emit`).
                    prefetch(unsafe { table.get_unchecked(i) });
                }
                // `i ≤ w·h < 2³²` (u16 width and height).
                *slot = i as u32;
            }
        };
        let mut pending: Option<&[Event]> = None;
        for (b, block) in blocks.enumerate() {
            fill(&mut idx[b & 1], block);
            if let Some(prev) = pending {
                for (ev, &i) in prev.iter().zip(&idx[(b + 1) & 1]) {
                    emit(ev, i as usize);
                }
            }
            pending = Some(block);
        }
        if let Some(prev) = pending {
            let last = (events.len() / BLOCK + 1) & 1;
            for (ev, &i) in prev.iter().zip(&idx[last]) {
                emit(ev, i as usize);
            }
        }
        for ev in rest {
            emit(ev, index(ev));
        }
        // SAFETY: the first `kept` slots of the spare capacity were initialised above (slot `k`
        // is written before `kept` moves past it), and `reserve` made room for them.
        unsafe { out.set_len(start + kept) };
        events.len() - kept
    }
}

/// The table entry of a dropped pixel (and of the off-sensor sentinel): all bits set, NaN in
/// both halves and never the packing of a kept position (those are finite).
const DROPPED: u64 = u64::MAX;

/// A rectified position as one table entry: `x`'s bits low, `y`'s high.
#[inline(always)]
fn pack_xy(x: f32, y: f32) -> u64 {
    u64::from(x.to_bits()) | (u64::from(y.to_bits()) << 32)
}

/// The inverse of [`pack_xy`].
#[inline(always)]
fn unpack_xy(e: u64) -> (f32, f32) {
    (f32::from_bits(e as u32), f32::from_bits((e >> 32) as u32))
}

/// Events per block of `RectifyMap::rectify_events_into` (64 measured ahead of 16 and 32 on
/// the bench machine, most on moving-edge and real events; the indices stay in L1).
const BLOCK: usize = 64;

/// Tables at least this large (bytes) are read with software prefetch: they do not fit a
/// typical per-core L2 and random events miss it. Smaller tables stay cache-resident and the
/// prefetch only costs an instruction per event.
const PREFETCH_MIN_BYTES: usize = 512 * 1024;

/// A read hint for the cache line holding `p`; no effect on other architectures.
#[inline(always)]
fn prefetch<T>(p: &T) {
    #[cfg(target_arch = "x86_64")]
    // SAFETY: a prefetch has no architectural effect (it cannot fault), and SSE, which
    // `_mm_prefetch` needs, is part of the x86_64 baseline.
    unsafe {
        std::arch::x86_64::_mm_prefetch::<{ std::arch::x86_64::_MM_HINT_T0 }>(
            (p as *const T).cast::<i8>(),
        )
    };
    #[cfg(not(target_arch = "x86_64"))]
    let _ = p;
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

#[cfg(test)]
mod tests {
    use std::path::Path;

    use events::Polarity;

    use super::*;

    /// The block kernel (with and without prefetch) gives exactly what a one-event-at-a-time
    /// lookup gives, for lengths around the block size and events outside the sensor.
    #[test]
    fn block_kernel_matches_per_event_lookup() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../tests/data/calib/esvo2/zurich_city_04_a");
        let rig = crate::load(&dir).unwrap();
        let map = RectifyMap::new(&rig, CameraId::Left);
        let mut s = 0x2545_F491_4F6C_DD1Du64;
        let events: Vec<Event> = (0..1000)
            .map(|i| {
                s ^= s << 13;
                s ^= s >> 7;
                s ^= s << 17;
                // Up to 700 x 520 on a 640 x 480 sensor: some events are off the sensor.
                Event::new(
                    i,
                    (s % 700) as u16,
                    ((s >> 32) % 520) as u16,
                    Polarity::from_bit((s >> 20) as u32 & 1),
                )
            })
            .collect();
        for n in [
            0, 1, 31, 32, 33, 63, 64, 65, 127, 128, 129, 191, 192, 193, 1000,
        ] {
            let evs = &events[..n];
            let want: Vec<RectifiedEvent> = evs
                .iter()
                .filter_map(|e| {
                    map.rectify(e.x, e.y)
                        .map(|(x, y)| RectifiedEvent::new(e.t, x, y, e.polarity))
                })
                .collect();
            let marker = RectifiedEvent::new(-1, 0.0, 0.0, Polarity::Off);
            for prefetch in [false, true] {
                // `out` keeps what it held: the results are appended.
                let mut out = vec![marker];
                let dropped = if prefetch {
                    map.rectify_blocks::<true>(evs, &mut out)
                } else {
                    map.rectify_blocks::<false>(evs, &mut out)
                };
                assert_eq!(out[0], marker);
                assert_eq!(&out[1..], &want[..], "n = {n}, prefetch {prefetch}");
                assert_eq!(dropped, n - want.len());
            }
        }
        let dropped = map.rectify_events_into(&events, &mut Vec::new());
        assert!(
            (50..950).contains(&dropped),
            "the sample must both keep and drop events; it dropped {dropped} of 1000"
        );
    }
}
