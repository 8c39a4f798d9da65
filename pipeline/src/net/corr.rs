//! Patch extraction (`altcorr.patchify`, network.md §5) and the two-level correlation
//! (`altcorr.corr`, network.md §6), on channel-last copies of the feature maps so every tap is
//! one contiguous dot product.

/// Correlation window radius (network.md §6.2).
pub const CORR_RADIUS: usize = 3;
/// Window side `2R + 1`.
const WIN: usize = 2 * CORR_RADIUS + 1;
/// Integer taps per axis the bilinear blend needs (`2R + 2`).
const TAPS: usize = WIN + 1;
// The row kernel of the correlation computes exactly 8 taps.
const _: () = assert!(TAPS == 8);
/// Correlation features per edge: `2 levels · 7 · 7 · 3 · 3` (network.md §6.3).
pub const CORR_FEATURES: usize = 2 * WIN * WIN * 9;

/// A frame's two-level pyramid for the correlation, channel-last (`[row][col][channel]`).
/// Level 2 is the 4×4 average pool (stride 4, floor) of level 1 (network.md §6.1).
#[derive(Clone, Debug, Default)]
pub struct CorrPyramid {
    c: usize,
    h: usize,
    w: usize,
    l1: Vec<f32>,
    l2: Vec<f32>,
}

impl CorrPyramid {
    /// Empty pyramid for `[c][h][w]` feature maps (buffers allocated here, once).
    pub fn new(c: usize, h: usize, w: usize) -> CorrPyramid {
        CorrPyramid {
            c,
            h,
            w,
            l1: vec![0.0; c * h * w],
            l2: vec![0.0; c * (h / 4) * (w / 4)],
        }
    }

    /// Channels.
    pub fn channels(&self) -> usize {
        self.c
    }

    /// Refills from a planar `fmap` (`[c][h][w]`, the encoder output).
    ///
    /// # Panics
    /// If `fmap.len() != c·h·w`.
    pub fn build(&mut self, fmap: &[f32]) {
        let (c, h, w) = (self.c, self.h, self.w);
        assert_eq!(
            fmap.len(),
            c * h * w,
            "fmap does not match the pyramid's shape"
        );
        for ch in 0..c {
            let plane = &fmap[ch * h * w..(ch + 1) * h * w];
            for (p, &v) in plane.iter().enumerate() {
                self.l1[p * c + ch] = v;
            }
        }
        let (h2, w2) = (h / 4, w / 4);
        for y in 0..h2 {
            for x in 0..w2 {
                let dst = &mut self.l2[(y * w2 + x) * c..][..c];
                dst.fill(0.0);
                for dy in 0..4 {
                    for dx in 0..4 {
                        let src = &self.l1[((4 * y + dy) * w + 4 * x + dx) * c..][..c];
                        dst.iter_mut().zip(src).for_each(|(a, b)| *a += b);
                    }
                }
                dst.iter_mut().for_each(|a| *a *= 1.0 / 16.0);
            }
        }
    }

    fn level(&self, lvl: usize) -> (&[f32], usize, usize) {
        if lvl == 0 {
            (&self.l1, self.h, self.w)
        } else {
            (&self.l2, self.h / 4, self.w / 4)
        }
    }
}

/// Bilinear patch extraction of network.md §5 from a planar `[c][h][w]` map.
///
/// For each centre `(x, y)` writes a `(2r+1)²` patch; `channel_last = false` gives the reference
/// layout `[M][c][2r+1][2r+1]`, `true` gives `[M][2r+1][2r+1][c]` (what [`correlation`] reads).
/// Taps outside the map are zero.
///
/// # Panics
/// If `out` is shorter than `M·c·(2r+1)²`.
#[allow(clippy::too_many_arguments)]
pub fn patchify(
    fmap: &[f32],
    c: usize,
    h: usize,
    w: usize,
    centres: &[[f32; 2]],
    r: usize,
    channel_last: bool,
    out: &mut [f32],
) {
    let side = 2 * r + 1;
    let at = |ch: usize, y: i64, x: i64| -> f32 {
        if y < 0 || x < 0 || y >= h as i64 || x >= w as i64 {
            0.0
        } else {
            fmap[(ch * h + y as usize) * w + x as usize]
        }
    };
    for (m, &[cx, cy]) in centres.iter().enumerate() {
        let (x0, y0) = (cx.floor(), cy.floor());
        let (fx, fy) = (cx - x0, cy - y0);
        let (x0, y0) = (x0 as i64 - r as i64, y0 as i64 - r as i64);
        for ch in 0..c {
            for a in 0..side {
                for b in 0..side {
                    let (y, x) = (y0 + a as i64, x0 + b as i64);
                    let v = (1.0 - fy) * (1.0 - fx) * at(ch, y, x)
                        + (1.0 - fy) * fx * at(ch, y, x + 1)
                        + fy * (1.0 - fx) * at(ch, y + 1, x)
                        + fy * fx * at(ch, y + 1, x + 1);
                    let i = if channel_last {
                        ((m * side + a) * side + b) * c + ch
                    } else {
                        ((m * c + ch) * side + a) * side + b
                    };
                    out[i] = v;
                }
            }
        }
    }
}

#[inline]
fn dot_scalar(a: &[f32], b: &[f32]) -> f32 {
    let mut acc = [0.0f32; 8];
    let (ac, ar) = a.split_at(a.len() / 8 * 8);
    let (bc, br) = b.split_at(ac.len());
    for (x, y) in ac.chunks_exact(8).zip(bc.chunks_exact(8)) {
        for l in 0..8 {
            acc[l] += x[l] * y[l];
        }
    }
    let mut s = acc.iter().sum::<f32>();
    for (x, y) in ar.iter().zip(br) {
        s += x * y;
    }
    s
}

/// The sum of 16 lanes in the fixed tree order that [`row8_avx512`]'s shuffles give:
/// `q_j = (a[4j] + a[4j+2]) + (a[4j+1] + a[4j+3])`, then `(q_0 + q_2) + (q_1 + q_3)`.
#[inline(always)]
fn lane_tree(a: &[f32; 16]) -> f32 {
    let q = |j: usize| (a[4 * j] + a[4 * j + 2]) + (a[4 * j + 1] + a[4 * j + 3]);
    (q(0) + q(2)) + (q(1) + q(3))
}

/// The dot products of `g` (`c` floats, `c` a multiple of 16) with the 8 consecutive
/// `c`-vectors of `m` (one row of correlation taps), each summed exactly as [`dot_avx2`] sums:
/// 16 lanes of fused multiply-adds over the chunks in order, then the lanes added in
/// [`lane_tree`]'s order. The 8 lane sums are independent chains instead of one out-of-line
/// call per tap, and the 8 reductions share their shuffles: 14 shuffles and 11 adds for the 8
/// taps, where adding each tap's lanes one by one took a transpose and a 16-add chain.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
fn row8_avx512(g: &[f32], m: &[f32], c: usize) -> [f32; 8] {
    use std::arch::x86_64::*;
    assert!(c.is_multiple_of(16) && g.len() >= c && m.len() >= 8 * c);
    let mut r = [_mm512_setzero_ps(); 8];
    for (t, acc) in r.iter_mut().enumerate() {
        for j in (0..c).step_by(16) {
            // SAFETY: j + 16 ≤ c ≤ g.len() and t·c + j + 16 ≤ 8c ≤ m.len() (asserted).
            unsafe {
                let x = _mm512_loadu_ps(g.as_ptr().add(j));
                let y = _mm512_loadu_ps(m.as_ptr().add(t * c + j));
                *acc = _mm512_fmadd_ps(x, y, *acc);
            }
        }
    }
    // Taps t and t + 1, in each 128-bit lane j: [a_t[4j] + a_t[4j+2], a_{t+1}[4j] +
    // a_{t+1}[4j+2], a_t[4j+1] + a_t[4j+3], a_{t+1}[4j+1] + a_{t+1}[4j+3]].
    let pair =
        |a: __m512, b: __m512| _mm512_add_ps(_mm512_unpacklo_ps(a, b), _mm512_unpackhi_ps(a, b));
    // Taps t .. t + 4, in each 128-bit lane j: their q_j.
    let quad = |p: __m512, q: __m512| {
        _mm512_add_ps(
            _mm512_shuffle_ps::<0x44>(p, q),
            _mm512_shuffle_ps::<0xEE>(p, q),
        )
    };
    let q03 = quad(pair(r[0], r[1]), pair(r[2], r[3]));
    let q47 = quad(pair(r[4], r[5]), pair(r[6], r[7]));
    // 128-bit lanes: [q_0 + q_2, q_1 + q_3] of taps 0–3, then the same of taps 4–7.
    let z = _mm512_add_ps(
        _mm512_shuffle_f32x4::<0x44>(q03, q47),
        _mm512_shuffle_f32x4::<0xEE>(q03, q47),
    );
    let lo = _mm_add_ps(
        _mm512_extractf32x4_ps::<0>(z),
        _mm512_extractf32x4_ps::<1>(z),
    );
    let hi = _mm_add_ps(
        _mm512_extractf32x4_ps::<2>(z),
        _mm512_extractf32x4_ps::<3>(z),
    );
    let mut out = [0.0f32; 8];
    // SAFETY: 4 + 4 floats into `out`.
    unsafe {
        _mm_storeu_ps(out.as_mut_ptr(), lo);
        _mm_storeu_ps(out.as_mut_ptr().add(4), hi);
    }
    out
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn dot_avx2(a: &[f32], b: &[f32]) -> f32 {
    let mut acc = [0.0f32; 16];
    let (ac, ar) = a.split_at(a.len() / 16 * 16);
    let (bc, br) = b.split_at(ac.len());
    for (x, y) in ac.chunks_exact(16).zip(bc.chunks_exact(16)) {
        for l in 0..16 {
            acc[l] = x[l].mul_add(y[l], acc[l]);
        }
    }
    let mut s = lane_tree(&acc);
    for (x, y) in ar.iter().zip(br) {
        s += x * y;
    }
    s
}

/// The bilinear blend of an 8×8 tap grid into the 7×7 window, written at `o[(ox·7 + oy)·18]`
/// (the layout of §6.3 seen from one patch pixel and level): `((w00·t + w01·t₊ₓ) + w10·t₊ᵧ)
/// + w11·t₊ₓ₊ᵧ`.
fn blend_scalar(w: [f32; 4], taps: &[f32; TAPS * TAPS + TAPS], o: &mut [f32]) {
    let [w00, w01, w10, w11] = w;
    for oyi in 0..WIN {
        for oxi in 0..WIN {
            let t = oyi * TAPS + oxi;
            let v =
                w00 * taps[t] + w01 * taps[t + 1] + w10 * taps[t + TAPS] + w11 * taps[t + TAPS + 1];
            o[(oxi * WIN + oyi) * 18] = v;
        }
    }
}

/// [`Dot::blend`] on AVX2: row `oy` of the window is `((w00·t[oy] + w01·t[oy]₊₁) + w10·t[oy+1])
/// + w11·t[oy+1]₊₁` over 8 lanes (`₊₁`: shifted by one tap), of which the first 7 are stored.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn blend_avx2(w: [f32; 4], taps: &[f32; TAPS * TAPS + TAPS], o: &mut [f32]) {
    use std::arch::x86_64::*;
    assert!(o.len() > (WIN * WIN - 1) * 18);
    let [w00, w01, w10, w11] = w.map(|v| _mm256_set1_ps(v));
    let t = taps.as_ptr();
    for oy in 0..WIN {
        // SAFETY: row oy + 1 ≤ 7 and its shifted load end at 8·8 + 1 + 8 ≤ taps.len() = 72.
        let v = unsafe {
            let r0 = _mm256_loadu_ps(t.add(oy * TAPS));
            let r0s = _mm256_loadu_ps(t.add(oy * TAPS + 1));
            let r1 = _mm256_loadu_ps(t.add((oy + 1) * TAPS));
            let r1s = _mm256_loadu_ps(t.add((oy + 1) * TAPS + 1));
            let a = _mm256_add_ps(_mm256_mul_ps(w00, r0), _mm256_mul_ps(w01, r0s));
            let b = _mm256_add_ps(a, _mm256_mul_ps(w10, r1));
            _mm256_add_ps(b, _mm256_mul_ps(w11, r1s))
        };
        let mut lanes = [0.0f32; 8];
        // SAFETY: 8 floats into `lanes`.
        unsafe { _mm256_storeu_ps(lanes.as_mut_ptr(), v) };
        for (ox, &l) in lanes[..WIN].iter().enumerate() {
            o[(ox * WIN + oy) * 18] = l;
        }
    }
}

/// Dot product, with an AVX2/FMA version picked at run time (and an AVX-512 row of 8 taps).
#[derive(Copy, Clone)]
struct Dot(bool, bool);

impl Dot {
    fn detect() -> Dot {
        let simd = super::fastmath::simd();
        Dot(
            simd >= super::fastmath::Simd::Avx2,
            simd >= super::fastmath::Simd::Avx512,
        )
    }

    /// The 8 taps of one row, `m` holding their 8 consecutive `c`-vectors, into `out`: the
    /// same values as 8 calls of [`Dot::dot`]. Returns false (and does nothing) where there is
    /// no AVX-512 or `c` is not a multiple of 16.
    #[inline]
    fn row8(self, g: &[f32], m: &[f32], c: usize, out: &mut [f32]) -> bool {
        #[cfg(target_arch = "x86_64")]
        if self.1 && c.is_multiple_of(16) {
            // SAFETY: `detect` confirmed AVX-512F on this CPU.
            out[..8].copy_from_slice(&unsafe { row8_avx512(g, m, c) });
            return true;
        }
        let _ = (g, m, c, out);
        false
    }
    /// [`blend_scalar`] (the tap grid's rows of 8, one row of slack after them) 7 taps per
    /// vector: the same products and sums in the same order (no fused multiply-adds), so the
    /// same bits. Returns false (and does nothing) without AVX2.
    #[inline]
    fn blend(self, w: [f32; 4], taps: &[f32; TAPS * TAPS + TAPS], o: &mut [f32]) -> bool {
        #[cfg(target_arch = "x86_64")]
        if self.0 && o.len() > (WIN * WIN - 1) * 18 {
            // SAFETY: `detect` confirmed AVX2 on this CPU; `o` is long enough (checked).
            unsafe { blend_avx2(w, taps, o) };
            return true;
        }
        let _ = (w, taps, o);
        false
    }

    #[inline]
    fn dot(self, a: &[f32], b: &[f32]) -> f32 {
        #[cfg(target_arch = "x86_64")]
        if self.0 {
            // SAFETY: `detect` confirmed AVX2 and FMA on this CPU.
            return unsafe { dot_avx2(a, b) };
        }
        dot_scalar(a, b)
    }
}

/// One edge of a correlation call.
#[derive(Copy, Clone, Debug)]
pub struct CorrEdge {
    /// Row of the source patch in `gmap` (the tracker maps a global patch index to its ring slot).
    pub patch: usize,
    /// Index of the target frame's pyramid in the `pyramids` slice.
    pub frame: usize,
}

/// The correlation of network.md §6 for a batch of edges.
///
/// * `gmap`: source patches, channel-last `[patches][3][3][c]` (see [`patchify`]).
/// * `coords`: per edge the target coordinates `[2][3][3]` (x plane, then y plane; level-1 px).
/// * `out`: `[E][882]` in the layout of §6.3 (`[ox][oy][pr][pc][lvl]`, last fastest).
///
/// Bilinear sampling with zero padding per tap; level 2 samples at `coords / 4` (inherited quirk,
/// §6.1). Returns an error-free result for any coordinates (non-finite ones give zeros).
///
/// # Panics
/// If a slice is too short for `edges.len()` or an edge indexes past `gmap` or `pyramids`.
pub fn correlation(
    gmap: &[f32],
    pyramids: &[&CorrPyramid],
    edges: &[CorrEdge],
    coords: &[f32],
    out: &mut [f32],
) {
    let dot = Dot::detect();
    assert!(coords.len() >= edges.len() * 18 && out.len() >= edges.len() * CORR_FEATURES);
    // One row of slack: the vector blend reads one tap past the last row (into lanes it drops).
    let mut taps = [0.0f32; TAPS * TAPS + TAPS];
    for (e, edge) in edges.iter().enumerate() {
        if let Some(next) = edges.get(e + 1) {
            prefetch_edge(
                gmap,
                pyramids[next.frame],
                next,
                &coords[(e + 1) * 18..][..18],
            );
        }
        let pyr = pyramids[edge.frame];
        let c = pyr.c;
        let g = &gmap[edge.patch * 9 * c..][..9 * c];
        let xy = &coords[e * 18..][..18];
        let o = &mut out[e * CORR_FEATURES..][..CORR_FEATURES];
        for lvl in 0..2 {
            let (map, h, w) = pyr.level(lvl);
            let scale = if lvl == 0 { 1.0 } else { 0.25 };
            for p in 0..9 {
                let (x, y) = (xy[p] * scale, xy[9 + p] * scale);
                let gv = &g[p * c..][..c];
                if !(x.is_finite() && y.is_finite()) {
                    for oxi in 0..WIN {
                        for oyi in 0..WIN {
                            o[((oxi * WIN + oyi) * 9 + p) * 2 + lvl] = 0.0;
                        }
                    }
                    continue;
                }
                let (x0, y0) = (x.floor(), y.floor());
                let (fx, fy) = (x - x0, y - y0);
                let (bx, by) = (
                    x0 as i64 - CORR_RADIUS as i64,
                    y0 as i64 - CORR_RADIUS as i64,
                );
                for ty in 0..TAPS {
                    let yy = by + ty as i64;
                    // (No `bx + TAPS`: far-off coordinates saturate to i64::MAX.)
                    let inside =
                        yy >= 0 && yy < h as i64 && bx >= 0 && bx <= w as i64 - TAPS as i64;
                    if inside {
                        let m = &map[(yy as usize * w + bx as usize) * c..][..TAPS * c];
                        if dot.row8(gv, m, c, &mut taps[ty * TAPS..(ty + 1) * TAPS]) {
                            continue;
                        }
                    }
                    for tx in 0..TAPS {
                        let xx = bx + tx as i64;
                        taps[ty * TAPS + tx] =
                            if yy < 0 || xx < 0 || yy >= h as i64 || xx >= w as i64 {
                                0.0
                            } else {
                                dot.dot(gv, &map[(yy as usize * w + xx as usize) * c..][..c])
                            };
                    }
                }
                let (w00, w01, w10, w11) = (
                    (1.0 - fy) * (1.0 - fx),
                    (1.0 - fy) * fx,
                    fy * (1.0 - fx),
                    fy * fx,
                );
                let w = [w00, w01, w10, w11];
                if !dot.blend(w, &taps, &mut o[p * 2 + lvl..]) {
                    blend_scalar(w, &taps, &mut o[p * 2 + lvl..]);
                }
            }
        }
    }
}

/// Asks the cache for what the correlation of `edge` will read, while the edge before it is
/// computed: its source patch and, at both levels, the rows of the target pyramid around the
/// patch centre's window (`R + 2` pixels either side, which covers the 3×3 patch's other
/// pixels unless the patch is stretched by more than a pixel). The pyramids of the ring are far
/// larger than the caches and each edge reads a few hundred lines in short row pieces, which
/// the hardware prefetcher does not guess; without this the correlation waits on memory.
/// Prefetches have no other effect, so the result is the same bits.
#[inline]
fn prefetch_edge(gmap: &[f32], pyr: &CorrPyramid, edge: &CorrEdge, xy: &[f32]) {
    #[cfg(target_arch = "x86_64")]
    {
        use std::arch::x86_64::{_MM_HINT_T1, _mm_prefetch};
        let line = |s: &[f32]| {
            for i in (0..s.len()).step_by(16) {
                // SAFETY: `i` indexes inside `s`; a prefetch has no other effect.
                unsafe { _mm_prefetch::<_MM_HINT_T1>(s.as_ptr().add(i).cast()) };
            }
        };
        let c = pyr.c;
        if let Some(g) = gmap.get(edge.patch * 9 * c..(edge.patch + 1) * 9 * c) {
            line(g);
        }
        let (x, y) = (xy[4], xy[13]);
        if !(x.is_finite() && y.is_finite()) {
            return;
        }
        let reach = CORR_RADIUS as f32 + 2.0;
        for lvl in 0..2 {
            let (map, h, w) = pyr.level(lvl);
            let scale = if lvl == 0 { 1.0 } else { 0.25 };
            let (x, y) = (x * scale, y * scale);
            // Float bounds first (any finite value), then clamped into the map.
            let clamp = |v: f32, n: usize| v.clamp(0.0, n as f32) as usize;
            let (x0, x1) = (
                clamp((x - reach).floor(), w),
                clamp((x + reach + 1.0).floor(), w),
            );
            let (y0, y1) = (
                clamp((y - reach).floor(), h),
                clamp((y + reach + 1.0).floor(), h),
            );
            if x0 >= x1 {
                continue;
            }
            for yy in y0..y1 {
                line(&map[(yy * w + x0) * c..(yy * w + x1) * c]);
            }
        }
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = (gmap, pyr, edge, xy);
}

/// [`correlation`] with its edges split between the threads of `threads` (halves, recursively,
/// on faer's rayon pool; the pipeline spawns nothing). The output is identical to the serial
/// call's, bit for bit: each edge is computed the same way, only by another thread.
///
/// # Panics
/// As [`correlation`].
pub fn correlation_par(
    gmap: &[f32],
    pyramids: &[&CorrPyramid],
    edges: &[CorrEdge],
    coords: &[f32],
    out: &mut [f32],
    threads: super::Threads,
) {
    assert!(coords.len() >= edges.len() * 18 && out.len() >= edges.len() * CORR_FEATURES);
    split_edges(
        gmap,
        pyramids,
        edges,
        &coords[..edges.len() * 18],
        &mut out[..edges.len() * CORR_FEATURES],
        threads.par(),
    );
}

/// Below this many edges a half is not worth a thread hop.
const PAR_MIN_EDGES: usize = 64;

fn split_edges(
    gmap: &[f32],
    pyramids: &[&CorrPyramid],
    edges: &[CorrEdge],
    coords: &[f32],
    out: &mut [f32],
    par: faer::Par,
) {
    if faer::utils::thread::parallelism_degree(par) <= 1 || edges.len() < 2 * PAR_MIN_EDGES {
        correlation(gmap, pyramids, edges, coords, out);
        return;
    }
    let mid = edges.len() / 2;
    let (ea, eb) = edges.split_at(mid);
    let (ca, cb) = coords.split_at(mid * 18);
    let (oa, ob) = out.split_at_mut(mid * CORR_FEATURES);
    faer::utils::thread::join_raw(
        |p| split_edges(gmap, pyramids, ea, ca, oa, p),
        |p| split_edges(gmap, pyramids, eb, cb, ob, p),
        par,
    );
}

/// The radius-0 correlation of network.md §6.5 on level 1: per edge and patch pixel, the bilinear
/// sample of `<g, F>` at the target coordinate; `out` is `[E][3][3]` (block matching reads the
/// centre `(1, 1)`).
///
/// # Panics
/// As [`correlation`].
pub fn correlation_r0(
    gmap: &[f32],
    pyramids: &[&CorrPyramid],
    edges: &[CorrEdge],
    coords: &[f32],
    out: &mut [f32],
) {
    let dot = Dot::detect();
    assert!(coords.len() >= edges.len() * 18 && out.len() >= edges.len() * 9);
    for (e, edge) in edges.iter().enumerate() {
        let pyr = pyramids[edge.frame];
        let c = pyr.c;
        let (map, h, w) = pyr.level(0);
        let g = &gmap[edge.patch * 9 * c..][..9 * c];
        for p in 0..9 {
            let (x, y) = (coords[e * 18 + p], coords[e * 18 + 9 + p]);
            if !(x.is_finite() && y.is_finite()) {
                out[e * 9 + p] = 0.0;
                continue;
            }
            let (x0, y0) = (x.floor(), y.floor());
            let (fx, fy) = (x - x0, y - y0);
            let (x0, y0) = (x0 as i64, y0 as i64);
            let gv = &g[p * c..][..c];
            let tap = |yy: i64, xx: i64| {
                if yy < 0 || xx < 0 || yy >= h as i64 || xx >= w as i64 {
                    0.0
                } else {
                    dot.dot(gv, &map[(yy as usize * w + xx as usize) * c..][..c])
                }
            };
            out[e * 9 + p] = (1.0 - fy) * (1.0 - fx) * tap(y0, x0)
                + (1.0 - fy) * fx * tap(y0, x0 + 1)
                + fy * (1.0 - fx) * tap(y0 + 1, x0)
                + fy * fx * tap(y0 + 1, x0 + 1);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn dot_versions_agree() {
        let a: Vec<f32> = (0..131).map(|i| (i as f32 * 0.3).sin()).collect();
        let b: Vec<f32> = (0..131).map(|i| (i as f32 * 0.7).cos()).collect();
        let r: f64 = a.iter().zip(&b).map(|(x, y)| *x as f64 * *y as f64).sum();
        assert!((Dot::detect().dot(&a, &b) as f64 - r).abs() < 1e-4);
        assert!((dot_scalar(&a, &b) as f64 - r).abs() < 1e-4);
    }

    /// The AVX-512 row of 8 taps gives each tap's [`dot_avx2`] value bit for bit (so the
    /// correlation is the same with and without it), at the lite and official widths.
    #[test]
    fn row_of_taps_is_the_per_tap_dot_bit_for_bit() {
        let dot = Dot::detect();
        if !dot.1 {
            eprintln!("no AVX-512 on this CPU (or SDEVO_SIMD): row test skipped");
            return;
        }
        for (n, c) in [16usize, 32, 128].into_iter().enumerate() {
            let g: Vec<f32> = (0..c).map(|i| ((i * 7 + n) as f32 * 0.37).sin()).collect();
            let m: Vec<f32> = (0..8 * c)
                .map(|i| ((i * 3 + n) as f32 * 0.11).cos())
                .collect();
            let mut row = [f32::NAN; 8];
            assert!(dot.row8(&g, &m, c, &mut row));
            for t in 0..8 {
                let want = dot.dot(&g, &m[t * c..][..c]);
                assert_eq!(row[t].to_bits(), want.to_bits(), "c {c}, tap {t}");
            }
        }
        // A signed zero: every product −0 sums to −0 on both paths.
        let g = vec![-0.0f32; 16];
        let m = vec![1.0f32; 8 * 16];
        let mut row = [f32::NAN; 8];
        assert!(dot.row8(&g, &m, 16, &mut row));
        assert_eq!(row[0].to_bits(), dot.dot(&g, &m[..16]).to_bits());
    }

    /// The vector blend gives the scalar blend's bits, and writes nothing else.
    #[test]
    fn vector_blend_is_the_scalar_blend_bit_for_bit() {
        let dot = Dot::detect();
        if !dot.0 {
            eprintln!("no AVX2 on this CPU (or SDEVO_SIMD): blend test skipped");
            return;
        }
        let mut taps = [0.0f32; TAPS * TAPS + TAPS];
        for (i, t) in taps.iter_mut().enumerate() {
            *t = ((i * 37 % 101) as f32 * 0.173).sin() * 3.0;
        }
        for (fx, fy) in [(0.0f32, 0.0f32), (0.3, 0.7), (0.999, 0.001), (0.5, 0.25)] {
            let w = [
                (1.0 - fy) * (1.0 - fx),
                (1.0 - fy) * fx,
                fy * (1.0 - fx),
                fy * fx,
            ];
            let (mut a, mut b) = (vec![f32::NAN; CORR_FEATURES], vec![f32::NAN; CORR_FEATURES]);
            assert!(dot.blend(w, &taps, &mut a[5..]));
            blend_scalar(w, &taps, &mut b[5..]);
            for (i, (x, y)) in a.iter().zip(&b).enumerate() {
                assert_eq!(x.to_bits(), y.to_bits(), "feature {i} at ({fx}, {fy})");
            }
        }
    }

    /// Far-off finite coordinates (whose integer parts saturate) sample nothing: all zeros, no
    /// panic, on the row kernel's width too.
    #[test]
    fn far_off_coordinates_give_zeros() {
        let (c, h, w) = (16, 12, 20);
        let fmap: Vec<f32> = (0..c * h * w).map(|i| (i % 13) as f32 - 6.0).collect();
        let mut pyr = CorrPyramid::new(c, h, w);
        pyr.build(&fmap);
        let g = vec![1.0f32; 9 * c];
        for v in [1e30f32, -1e30, 3e9, -3e9, f32::MAX, f32::MIN] {
            for (cx, cy) in [(v, 5.0), (5.0, v), (v, v)] {
                let mut coords = [0.0f32; 18];
                coords[..9].fill(cx);
                coords[9..].fill(cy);
                let mut out = vec![f32::NAN; CORR_FEATURES];
                let e = [CorrEdge { patch: 0, frame: 0 }];
                correlation(&g, &[&pyr], &e, &coords, &mut out);
                assert!(out.iter().all(|&x| x == 0.0), "({cx}, {cy})");
            }
        }
    }

    #[test]
    fn integer_coordinates_give_plain_dot_products() {
        let (c, h, w) = (4, 6, 9);
        let fmap: Vec<f32> = (0..c * h * w)
            .map(|i| ((i * 31) % 17) as f32 - 8.0)
            .collect();
        let mut pyr = CorrPyramid::new(c, h, w);
        pyr.build(&fmap);
        let mut g = vec![0.0; 9 * c];
        patchify(&fmap, c, h, w, &[[4.0, 2.0]], 1, true, &mut g);
        // Target = the same patch pixels: the window centre is <g, g>.
        let mut coords = [0.0f32; 18];
        for p in 0..9 {
            coords[p] = 4.0 + (p % 3) as f32 - 1.0;
            coords[9 + p] = 2.0 + (p / 3) as f32 - 1.0;
        }
        let mut out = vec![0.0; CORR_FEATURES];
        correlation(
            &g,
            &[&pyr],
            &[CorrEdge { patch: 0, frame: 0 }],
            &coords,
            &mut out,
        );
        for p in 0..9 {
            let gv = &g[p * c..][..c];
            let centre = out[((3 * WIN + 3) * 9 + p) * 2];
            assert_eq!(centre, gv.iter().map(|v| v * v).sum::<f32>());
        }
        let mut r0 = vec![0.0; 9];
        correlation_r0(
            &g,
            &[&pyr],
            &[CorrEdge { patch: 0, frame: 0 }],
            &coords,
            &mut r0,
        );
        assert_eq!(r0[4], g[4 * c..5 * c].iter().map(|v| v * v).sum::<f32>());
    }
}
