//! Five-bin voxel grids of rectified events (spec/tracker.md §2.4) and the per-grid `std`
//! normalisation the network expects (spec/network.md §1.2).
//!
//! The grid takes events whose coordinates are already rectified floats, so it does not depend on
//! how rectification is done (the `calib` crate's per-pixel table produces them).

/// Number of time bins of every voxel grid (hard-coded in the reference node, tracker.md §2).
pub const BINS: usize = 5;

/// Nominal window length of one voxel grid in µs (`duration_ms = 50` in every SDEVO config,
/// tracker.md §2).
pub const DEFAULT_DURATION_US: i64 = 50_000;

/// An event after rectification (the vocabulary crate's type, shared with `calib`).
pub use events::RectifiedEvent;

/// How many kept events ahead [`VoxelGrid::rebuild`] requests the grid's cache lines.
const AHEAD: usize = 12;

/// A read hint for the cache line holding `p`; no effect on other architectures.
#[inline(always)]
fn prefetch(p: &f32) {
    #[cfg(target_arch = "x86_64")]
    // SAFETY: a prefetch has no architectural effect (it cannot fault), and SSE, which
    // `_mm_prefetch` needs, is part of the x86_64 baseline.
    unsafe {
        std::arch::x86_64::_mm_prefetch::<{ std::arch::x86_64::_MM_HINT_T0 }>(
            (p as *const f32).cast::<i8>(),
        )
    };
    #[cfg(not(target_arch = "x86_64"))]
    let _ = p;
}

/// Statistics of one `std` normalisation (spec/network.md §1.2).
#[derive(Copy, Clone, Debug, PartialEq)]
pub struct NormStats {
    /// Number of exactly non-zero entries.
    pub nonzero: usize,
    /// Mean of the non-zero entries (0 when there are none).
    pub mean: f32,
    /// Population standard deviation of the non-zero entries (0 when there are none).
    pub std: f32,
}

/// A `[BINS][height][width]` f32 voxel grid, allocated once in [`VoxelGrid::new`].
#[derive(Clone, Debug)]
pub struct VoxelGrid {
    width: usize,
    height: usize,
    cells: Vec<f32>,
}

impl VoxelGrid {
    /// A zeroed grid for a `width × height` rectified image.
    pub fn new(width: usize, height: usize) -> VoxelGrid {
        VoxelGrid {
            width,
            height,
            cells: vec![0.0; BINS * width * height],
        }
    }

    /// Image width in pixels.
    pub fn width(&self) -> usize {
        self.width
    }

    /// Image height in pixels.
    pub fn height(&self) -> usize {
        self.height
    }

    /// The cells, layout `[bin][row][col]`.
    pub fn data(&self) -> &[f32] {
        &self.cells
    }

    /// Mutable cells, layout `[bin][row][col]`.
    pub fn data_mut(&mut self) -> &mut [f32] {
        &mut self.cells
    }

    /// Sum of all cells (the net polarity of the window when no splat fell off the image).
    pub fn sum(&self) -> f64 {
        self.cells.iter().map(|&v| v as f64).sum()
    }

    /// Clears the grid and splats `events` into it (tracker.md §2.4).
    ///
    /// `events` are the events of one window in time order; the time origin `t₀` is the **first
    /// event's** timestamp (not the window start) and `τ = (t − t₀)·4 / duration_us`. Each event adds
    /// `p·(1−|X−x|)(1−|Y−y|)(1−|B−τ|)` to its 2×2×2 trilinear neighbours, skipping neighbours outside
    /// the image or outside bins `0..5`. With more than `max_events` events only every
    /// `ceil(n / max_events)`-th is kept (the reference's uniform decimation). An empty slice leaves
    /// an all-zero grid. Never allocates.
    pub fn rebuild(&mut self, events: &[RectifiedEvent], duration_us: i64, max_events: usize) {
        self.cells.fill(0.0);
        let Some(first) = events.first() else { return };
        let t0 = first.t();
        let step = if max_events > 0 && events.len() > max_events {
            events.len().div_ceil(max_events)
        } else {
            1
        };
        let scale = 4.0 / duration_us.max(1) as f64;
        let tau_of = |ev: &RectifiedEvent| ((ev.t() - t0) as f64 * scale) as f32;
        // The splat's time goes in cache misses on the 6 MB grid (four lines per event), so the
        // lines of the event `AHEAD` kept events further on are requested first.
        let ahead = AHEAD * step;
        for (k, ev) in events.iter().enumerate().step_by(step) {
            if let Some(next) = events.get(k + ahead) {
                self.prefetch_splat(next.x, next.y, tau_of(next));
            }
            self.splat(ev.x, ev.y, tau_of(ev), ev.sign());
        }
    }

    /// Read hints for the four cache lines a splat at `(x, y, τ)` starts in (any position:
    /// out-of-grid ones are clamped, and a hint cannot fault).
    #[inline(always)]
    fn prefetch_splat(&self, x: f32, y: f32, tau: f32) {
        let (w, plane) = (self.width, self.width * self.height);
        // `as usize` saturates (negative and NaN give 0).
        let (x0, y0, b0) = (x as usize, y as usize, tau as usize);
        let last = self.cells.len().saturating_sub(1);
        let i = (b0.min(BINS) * self.height + y0.min(self.height)) * w + x0.min(w);
        for j in [i, i + w, i + plane, i + plane + w] {
            prefetch(&self.cells[j.min(last)]);
        }
    }

    /// One event's trilinear splat. Events whose eight neighbours all lie inside the grid (nearly
    /// all) take a straight-line path: `floor` as a truncation (equal for the non-negative
    /// coordinates it admits, and no libm call), no per-neighbour test; the weights and the
    /// order of the additions are those of the general path, so the cells are bit-identical.
    #[inline]
    fn splat(&mut self, x: f32, y: f32, tau: f32, p: f32) {
        let (w, h) = (self.width, self.height);
        // `!(v < 0)` also rejects NaN; the upper bounds reject ±∞.
        if x >= 0.0
            && y >= 0.0
            && tau >= 0.0
            && x < (w - 1) as f32
            && y < (h - 1) as f32
            && tau < (BINS - 1) as f32
        {
            let (x0, y0, b0) = (x as usize, y as usize, tau as usize);
            if x0 + 1 < w && y0 + 1 < h && b0 + 1 < BINS {
                let (fx, fy, fb) = (x - x0 as f32, y - y0 as f32, tau - b0 as f32);
                let (wx, wy, wb) = ([1.0 - fx, fx], [1.0 - fy, fy], [1.0 - fb, fb]);
                let plane = w * h;
                let base = (b0 * h + y0) * w + x0;
                let cells = &mut self.cells[base..base + plane + w + 2];
                for (db, &wb) in wb.iter().enumerate() {
                    for (dy, &wy) in wy.iter().enumerate() {
                        let row = db * plane + dy * w;
                        cells[row] += p * wx[0] * wy * wb;
                        cells[row + 1] += p * wx[1] * wy * wb;
                    }
                }
                return;
            }
        }
        self.splat_general(x, y, tau, p);
    }

    /// The splat with every neighbour tested (events at the borders, off the grid, non-finite).
    #[inline(never)]
    fn splat_general(&mut self, x: f32, y: f32, tau: f32, p: f32) {
        if !(x.is_finite() && y.is_finite() && tau.is_finite()) {
            return;
        }
        let (w, h) = (self.width as i64, self.height as i64);
        let (x0, y0, b0) = (x.floor(), y.floor(), tau.floor());
        let (fx, fy, fb) = (x - x0, y - y0, tau - b0);
        let (x0, y0, b0) = (x0 as i64, y0 as i64, b0 as i64);
        for (db, wb) in [(0, 1.0 - fb), (1, fb)] {
            let b = b0 + db;
            if !(0..BINS as i64).contains(&b) {
                continue;
            }
            for (dy, wy) in [(0, 1.0 - fy), (1, fy)] {
                let yy = y0 + dy;
                if !(0..h).contains(&yy) {
                    continue;
                }
                for (dx, wx) in [(0, 1.0 - fx), (1, fx)] {
                    let xx = x0 + dx;
                    if !(0..w).contains(&xx) {
                        continue;
                    }
                    let i = (b * h + yy) as usize * self.width + xx as usize;
                    self.cells[i] += p * wx * wy * wb;
                }
            }
        }
    }

    /// Hot-pixel removal of the TUM-style launch files (tracker.md §2.5): over all cells (zeros
    /// included) take the mean `μ` and population standard deviation `σ` and zero every cell with
    /// `|v| > μ + 10σ`. Returns the number of cells zeroed.
    pub fn remove_hot_pixels(&mut self) -> usize {
        // Welford in f64, as the reference does (tracker.md §2.5).
        let (mut mean, mut m2, mut n) = (0.0f64, 0.0f64, 0.0f64);
        for &v in &self.cells {
            n += 1.0;
            let d = v as f64 - mean;
            mean += d / n;
            m2 += d * (v as f64 - mean);
        }
        if n == 0.0 {
            return 0;
        }
        let limit = mean + 10.0 * (m2 / n).sqrt();
        let mut zeroed = 0;
        for v in &mut self.cells {
            if (*v as f64).abs() > limit {
                *v = 0.0;
                zeroed += 1;
            }
        }
        zeroed
    }

    /// The `std` normalisation of network.md §1.2, in place.
    pub fn normalize_std(&mut self) -> NormStats {
        normalize_std(&mut self.cells)
    }
}

/// The `std` normalisation of network.md §1.2 over one whole grid, in place: non-zero entries
/// become `(v − μ)/σ` with `μ, σ` the mean and population standard deviation of the non-zero entries
/// (f32 accumulators, as the reference); zeros stay zero. An all-zero grid is left unchanged. When
/// `σ` is 0 (all non-zero entries equal) the division gives non-finite values exactly as the
/// reference would; callers that care check [`NormStats::std`].
pub fn normalize_std(cells: &mut [f32]) -> NormStats {
    // Without a branch: adding a zero entry (+0 or −0, and its square) leaves the f32 sums as
    // they are (a sum of non-zero terms is never −0), so the sums are the non-zero entries' ones,
    // in the same order, bit for bit; the unpredictable branch on a sparse grid cost more.
    let (mut sum, mut sq, mut n) = (0.0f32, 0.0f32, 0usize);
    for &v in cells.iter() {
        sum += v;
        sq += v * v;
        n += usize::from(v != 0.0);
    }
    if n == 0 {
        return NormStats {
            nonzero: 0,
            mean: 0.0,
            std: 0.0,
        };
    }
    let mean = sum / n as f32;
    let var = sq / n as f32 - mean * mean;
    let std = var.max(0.0).sqrt();
    // A select instead of a branch (vectorises); zeros keep their bits.
    for v in cells.iter_mut() {
        let z = (*v - mean) / std;
        *v = if *v != 0.0 { z } else { *v };
    }
    NormStats {
        nonzero: n,
        mean,
        std,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use events::Polarity;
    use proptest::prelude::*;

    fn ev(t: i64, x: f32, y: f32, on: bool) -> RectifiedEvent {
        RectifiedEvent::new(t, x, y, if on { Polarity::On } else { Polarity::Off })
    }

    #[test]
    fn integer_event_at_time_origin_lands_in_one_cell() {
        let mut g = VoxelGrid::new(8, 6);
        g.rebuild(&[ev(1000, 3.0, 2.0, true)], DEFAULT_DURATION_US, 0);
        let i = 2 * 8 + 3;
        assert_eq!(g.data()[i], 1.0);
        assert_eq!(g.sum(), 1.0);
    }

    #[test]
    fn trilinear_weights_split_in_space_and_time() {
        let mut g = VoxelGrid::new(8, 6);
        // τ = 4·12500/50000 = 1.0 for the second event; the first sets t₀.
        g.rebuild(
            &[ev(0, 0.0, 0.0, true), ev(6250, 1.25, 2.5, false)],
            DEFAULT_DURATION_US,
            0,
        );
        // Second event: τ = 0.5 → bins 0 and 1 with 0.5 each; x 1.25 → 0.75/0.25; y 2.5 → 0.5/0.5.
        let at = |b: usize, y: usize, x: usize| g.data()[(b * 6 + y) * 8 + x];
        assert!((at(0, 2, 1) + 0.5 * 0.75 * 0.5).abs() < 1e-7);
        assert!((at(1, 3, 2) + 0.5 * 0.25 * 0.5).abs() < 1e-7);
        assert_eq!(at(0, 0, 0), 1.0);
        assert!((g.sum() - 0.0).abs() < 1e-6);
    }

    #[test]
    fn out_of_image_and_last_bin_neighbours_are_skipped() {
        let mut g = VoxelGrid::new(4, 4);
        // τ = 4·49999/50000 ≈ 3.99992 → bins 3 and 4; x = 3.5 loses its right neighbour.
        g.rebuild(
            &[ev(0, -5.0, -5.0, true), ev(49_999, 3.5, 1.0, true)],
            50_000,
            0,
        );
        assert!((g.sum() - 0.5).abs() < 1e-5, "sum {}", g.sum());
    }

    #[test]
    fn empty_window_gives_zero_grid() {
        let mut g = VoxelGrid::new(4, 4);
        g.data_mut()[3] = 7.0;
        g.rebuild(&[], 50_000, 0);
        assert!(g.data().iter().all(|&v| v == 0.0));
        assert_eq!(g.normalize_std().nonzero, 0);
        assert!(g.data().iter().all(|&v| v == 0.0));
    }

    #[test]
    fn decimation_keeps_every_kth_event() {
        let mut g = VoxelGrid::new(4, 4);
        let evs: Vec<_> = (0..10).map(|i| ev(0, (i % 4) as f32, 0.0, true)).collect();
        g.rebuild(&evs, 50_000, 5); // step 2: events 0,2,4,6,8
        assert_eq!(g.sum(), 5.0);
    }

    #[test]
    fn std_normalisation_matches_definition() {
        let mut v = vec![0.0, 1.0, 0.0, 3.0, -2.0, 0.0];
        let s = normalize_std(&mut v);
        let nz = [1.0f32, 3.0, -2.0];
        let mean = nz.iter().sum::<f32>() / 3.0;
        let var = nz.iter().map(|x| x * x).sum::<f32>() / 3.0 - mean * mean;
        assert_eq!(s.nonzero, 3);
        assert!((s.mean - mean).abs() < 1e-6 && (s.std - var.sqrt()).abs() < 1e-6);
        assert_eq!(v[0], 0.0);
        assert!((v[1] - (1.0 - mean) / var.sqrt()).abs() < 1e-6);
        let m: f32 = [v[1], v[3], v[4]].iter().sum::<f32>() / 3.0;
        assert!(m.abs() < 1e-6);
    }

    #[test]
    fn hot_pixel_is_removed() {
        let mut g = VoxelGrid::new(20, 20);
        for (i, c) in g.data_mut().iter_mut().enumerate() {
            *c = if i % 7 == 0 { 1.0 } else { 0.0 };
        }
        g.data_mut()[5] = 1000.0;
        assert_eq!(g.remove_hot_pixels(), 1);
        assert_eq!(g.data()[5], 0.0);
    }

    /// The splat and normalisation as first written (a test every neighbour, branches on zero):
    /// the reference the fast paths must match bit for bit.
    fn reference_grid(events: &[RectifiedEvent], w: usize, h: usize, duration_us: i64) -> Vec<f32> {
        let mut cells = vec![0.0f32; BINS * w * h];
        let Some(first) = events.first() else {
            return cells;
        };
        let scale = 4.0 / duration_us.max(1) as f64;
        for ev in events {
            let tau = ((ev.t() - first.t()) as f64 * scale) as f32;
            let (x, y, p) = (ev.x, ev.y, ev.sign());
            if !(x.is_finite() && y.is_finite() && tau.is_finite()) {
                continue;
            }
            let (x0, y0, b0) = (x.floor(), y.floor(), tau.floor());
            let (fx, fy, fb) = (x - x0, y - y0, tau - b0);
            let (x0, y0, b0) = (x0 as i64, y0 as i64, b0 as i64);
            for (db, wb) in [(0, 1.0 - fb), (1, fb)] {
                for (dy, wy) in [(0, 1.0 - fy), (1, fy)] {
                    for (dx, wx) in [(0, 1.0 - fx), (1, fx)] {
                        let (b, yy, xx) = (b0 + db, y0 + dy, x0 + dx);
                        if (0..BINS as i64).contains(&b)
                            && (0..h as i64).contains(&yy)
                            && (0..w as i64).contains(&xx)
                        {
                            cells[(b as usize * h + yy as usize) * w + xx as usize] +=
                                p * wx * wy * wb;
                        }
                    }
                }
            }
        }
        cells
    }

    fn reference_normalize(cells: &mut [f32]) -> (usize, f32, f32) {
        let (mut sum, mut sq, mut n) = (0.0f32, 0.0f32, 0usize);
        for &v in cells.iter() {
            if v != 0.0 {
                sum += v;
                sq += v * v;
                n += 1;
            }
        }
        if n == 0 {
            return (0, 0.0, 0.0);
        }
        let mean = sum / n as f32;
        let std = (sq / n as f32 - mean * mean).max(0.0).sqrt();
        for v in cells.iter_mut() {
            if *v != 0.0 {
                *v = (*v - mean) / std;
            }
        }
        (n, mean, std)
    }

    fn bits(v: &[f32]) -> Vec<u32> {
        v.iter().map(|x| x.to_bits()).collect()
    }

    proptest! {
        /// Events inside, on the borders of and outside the grid (and non-finite ones), times
        /// past the last bin: the fast splat and the branch-free normalisation give the reference's
        /// cells bit for bit.
        #[test]
        fn fast_splat_and_normalisation_match_the_reference_bit_for_bit(
            evs in proptest::collection::vec(
                (0i64..60_000, -2.0f32..34.0, -2.0f32..26.0, any::<bool>(), 0u8..40), 1..400)
        ) {
            let mut evs: Vec<_> = evs
                .into_iter()
                .map(|(t, x, y, p, k)| match k {
                    0 => ev(t, f32::NAN, y, p),
                    1 => ev(t, f32::INFINITY, y, p),
                    2 => ev(t, x.round(), y.round(), p),
                    3 => ev(t, 31.0, 23.0, p),
                    4 => ev(t, -0.0, 0.0, p),
                    _ => ev(t, x, y, p),
                })
                .collect();
            evs.sort_by_key(|e| e.t());
            let (w, h) = (32, 24);
            let mut g = VoxelGrid::new(w, h);
            g.rebuild(&evs, 50_000, 0);
            let mut want = reference_grid(&evs, w, h, 50_000);
            prop_assert_eq!(bits(g.data()), bits(&want));
            let s = g.normalize_std();
            let (n, mean, std) = reference_normalize(&mut want);
            prop_assert_eq!((s.nonzero, s.mean.to_bits(), s.std.to_bits()),
                (n, mean.to_bits(), std.to_bits()));
            prop_assert_eq!(bits(g.data()), bits(&want));
        }

        #[test]
        fn voxel_sum_is_net_polarity_inside_the_image(
            evs in proptest::collection::vec((0i64..49_000, 1.0f32..30.0, 1.0f32..20.0, any::<bool>()), 0..300)
        ) {
            let mut evs: Vec<_> = evs.into_iter().map(|(t, x, y, p)| ev(t, x, y, p)).collect();
            evs.sort_by_key(|e| e.t());
            let mut g = VoxelGrid::new(32, 24);
            g.rebuild(&evs, 50_000, 0);
            let net: f64 = evs.iter().map(|e| e.polarity().sign() as f64).sum();
            prop_assert!((g.sum() - net).abs() < 1e-3);
        }
    }
}
