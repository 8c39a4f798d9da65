//! Winograd F(4×4, 3×3) for the stride-1 3×3 convolutions with many channels (the encoders'
//! residual blocks, the scorer's 16→32 layer), on AVX-512.
//!
//! A 6×6 input tile `d` gives a 4×4 output tile `Y = Aᵀ [(G g Gᵀ) ⊙ (Bᵀ d B)] A` (Lavin & Gray,
//! points 0, ±1, ±2, ∞): 36 multiplies per input channel and output channel for 16 outputs
//! instead of 144. The 36 element-wise products over channels are 36 small GEMMs
//! `M_ξ[cout][tiles] = U_ξ[cout][cin] · V_ξ[cin][tiles]`, run by an 8-channel × 32-tile register
//! kernel over groups of 32 tiles of one tile row.
//!
//! Vectors run over 16 horizontally adjacent tiles, whose inputs are every 4th column: the copy
//! of one tile row's six input rows into a zero-padded, per-thread buffer (which also applies
//! the previous layer's instance norm and ReLU when asked) stores each padded row as four column
//! phases (`x mod 4`), so every tile input is one contiguous load, and it stays in L2. The output transform adds the bias, applies the ReLU, gathers the
//! instance-norm sums of the valid pixels and re-interleaves the phases into planar rows with
//! masked stores (partial tiles at the right and bottom edges compute on zeros and are not
//! stored).

// Index loops over the 6×6 tiles read like the transform formulas.
#![allow(clippy::needless_range_loop)]

use std::sync::atomic::{AtomicU8, Ordering};

use super::conv::ChannelStats;
use super::gemm::Threads;

/// 0: not read yet, 1: on, 2: off.
static MODE: AtomicU8 = AtomicU8::new(0);

/// Turns the Winograd path of the 3×3 convolutions on or off for the whole process (default:
/// on, unless the environment variable `SDEVO_WINOGRAD` is `0` or `off`), so benchmarks and
/// tests can run both paths in one process. Both give the same result within float rounding
/// (the Winograd transform's error bound is checked in the unit tests).
pub fn set_winograd(on: bool) {
    MODE.store(if on { 1 } else { 2 }, Ordering::Relaxed);
}

/// Whether the Winograd path is on (see [`set_winograd`]).
pub fn winograd_enabled() -> bool {
    match MODE.load(Ordering::Relaxed) {
        1 => true,
        2 => false,
        _ => {
            let on = !matches!(std::env::var("SDEVO_WINOGRAD").as_deref(), Ok("0" | "off"));
            // A concurrent `set_winograd` wins over the environment.
            let _ = MODE.compare_exchange(
                0,
                if on { 1 } else { 2 },
                Ordering::Relaxed,
                Ordering::Relaxed,
            );
            MODE.load(Ordering::Relaxed) == 1
        }
    }
}

/// Tiles per group (two zmm per tile-vector).
const NT: usize = 32;
/// Positions of the 6×6 transformed tile.
const XI: usize = 36;
/// Floats between the product matrices (`[8][NT]`) of two positions, one line more than dense
/// (see [`v_stride`]).
const MB_STRIDE: usize = 8 * NT + 16;

/// `G` of F(4, 3) (6×3).
const G: [[f64; 3]; 6] = [
    [0.25, 0.0, 0.0],
    [-1.0 / 6.0, -1.0 / 6.0, -1.0 / 6.0],
    [-1.0 / 6.0, 1.0 / 6.0, -1.0 / 6.0],
    [1.0 / 24.0, 1.0 / 12.0, 1.0 / 6.0],
    [1.0 / 24.0, -1.0 / 12.0, 1.0 / 6.0],
    [0.0, 0.0, 1.0],
];

/// `Bᵀ` of F(4, 3) (6×6), for the tests' reference and error bound (the kernel has it unrolled).
#[cfg(test)]
pub(crate) const BT: [[f64; 6]; 6] = [
    [4.0, 0.0, -5.0, 0.0, 1.0, 0.0],
    [0.0, -4.0, -4.0, 1.0, 1.0, 0.0],
    [0.0, 4.0, -4.0, -1.0, 1.0, 0.0],
    [0.0, -2.0, -1.0, 2.0, 1.0, 0.0],
    [0.0, 2.0, -1.0, -2.0, 1.0, 0.0],
    [0.0, 4.0, 0.0, -5.0, 0.0, 1.0],
];

/// `Aᵀ` of F(4, 3) (4×6).
#[cfg(test)]
pub(crate) const AT: [[f64; 6]; 4] = [
    [1.0, 1.0, 1.0, 1.0, 1.0, 0.0],
    [0.0, 1.0, -1.0, 2.0, -2.0, 0.0],
    [0.0, 1.0, 1.0, 4.0, 4.0, 0.0],
    [0.0, 1.0, -1.0, 8.0, -8.0, 1.0],
];

#[cfg(test)]
pub(crate) const G_T: [[f64; 3]; 6] = G;

/// Transformed weights `U[ξ][cout/8][cin][8]` (ξ = 6·i + k, i the vertical frequency) from
/// PyTorch-layout 3×3 weights `[cout][cin][3][3]`; computed in f64, rounded once.
pub(crate) fn transform_weights(weight: &[f32], cout: usize, cin: usize) -> Vec<f32> {
    assert!(weight.len() == cout * cin * 9 && cout.is_multiple_of(8));
    let nob = cout / 8;
    let mut u = vec![0.0f32; XI * cout * cin];
    for o in 0..cout {
        for c in 0..cin {
            let g = &weight[(o * cin + c) * 9..][..9];
            // t = G g (6×3), then U = t Gᵀ (6×6).
            let mut t = [[0.0f64; 3]; 6];
            for (i, ti) in t.iter_mut().enumerate() {
                for (b, tb) in ti.iter_mut().enumerate() {
                    *tb = (0..3).map(|a| G[i][a] * g[a * 3 + b] as f64).sum();
                }
            }
            for i in 0..6 {
                for k in 0..6 {
                    let v: f64 = (0..3).map(|b| t[i][b] * G[k][b]).sum();
                    u[(((i * 6 + k) * nob + o / 8) * cin + c) * 8 + o % 8] = v as f32;
                }
            }
        }
    }
    u
}

/// Sizes of one Winograd call.
#[derive(Copy, Clone, Debug)]
pub(crate) struct Geom {
    h: usize,
    w: usize,
    pad: usize,
    pub ho: usize,
    pub wo: usize,
    /// Tile rows.
    nty: usize,
    /// Tiles per row, rounded up to a multiple of 16.
    ntx: usize,
    /// Floats per column phase of a padded row (`ntx + 16`).
    q: usize,
}

impl Geom {
    /// `None` when the output would be empty.
    pub(crate) fn new(h: usize, w: usize, pad: usize) -> Option<Geom> {
        let ho = (h + 2 * pad).checked_sub(2).filter(|&v| v > 0)?;
        let wo = (w + 2 * pad).checked_sub(2).filter(|&v| v > 0)?;
        let nty = ho.div_ceil(4);
        let ntx = wo.div_ceil(4).div_ceil(16) * 16;
        Some(Geom {
            h,
            w,
            pad,
            ho,
            wo,
            nty,
            ntx,
            q: ntx + 16,
        })
    }

    /// Tiles computed (tile rows × tiles per row rounded up to 16).
    pub(crate) fn tiles(&self) -> usize {
        self.nty * self.ntx
    }

    /// Floats of the six padded, phase-split input rows of one tile row, per channel.
    fn band(&self) -> usize {
        6 * 4 * self.q
    }
}

/// Per-thread floats: the padded input rows of one tile row, the transformed input of one
/// group and the products of 8 channels (≤ ~0.7 MB for 64 channels at 160 wide: L2-resident).
fn slot_len(cin: usize, g: &Geom) -> usize {
    cin * g.band() + XI * v_stride(cin) + XI * MB_STRIDE
}

/// Floats between the transformed-input matrices of two positions ξ: `cin·NT` plus one cache
/// line, so the 36 stores of one tile's transform do not all map to one L1 set (`cin·NT` floats
/// is a multiple of 4 KiB).
fn v_stride(cin: usize) -> usize {
    cin * NT + 16
}

/// Scratch floats for one call with `slots` threads.
pub(crate) fn scratch_len(cin: usize, cout: usize, g: &Geom, slots: usize) -> usize {
    2 * cout * g.nty + slots.max(1) * slot_len(cin, g)
}

/// Threads the row split may use (one scratch slot each).
pub(crate) fn slots(threads: Threads) -> usize {
    faer::utils::thread::parallelism_degree(threads.par()).max(1)
}

/// Where row `y` of channel `c` of a plane lies: at `c·chan + (y mod ring)·width` floats. A whole
/// plane has `chan = height·width` and a `ring` beyond its height; the row rings of a fused chain
/// ([`forward_chain`]) hold the last `ring` rows of each channel.
#[derive(Copy, Clone, Debug)]
struct Layout {
    chan: usize,
    ring: usize,
}

impl Layout {
    fn plane(h: usize, w: usize) -> Layout {
        Layout {
            chan: h * w,
            ring: usize::MAX,
        }
    }

    #[inline]
    fn row(&self, c: usize, y: usize, w: usize) -> usize {
        c * self.chan + (y % self.ring) * w
    }
}

/// Raw pointers shared by the row-parallel calls; each call writes disjoint tile rows of `out`
/// and of the row stats, and its own scratch slot.
#[derive(Copy, Clone)]
struct Ptrs {
    out: *mut f32,
    out_lay: Layout,
    /// The residual input added before a last ReLU (null when none).
    skip: *const f32,
    skip_lay: Layout,
    rowstats: *mut f32,
    slots: *mut f32,
}
// SAFETY: see the type's documentation; the writes of different calls never overlap.
unsafe impl Send for Ptrs {}
// SAFETY: as above.
unsafe impl Sync for Ptrs {}

/// The convolution `out[cout][ho][wo] = conv(input) + bias` (ReLU'd with `relu`), where `input`
/// is `[cin][h][w]`, or its instance norm + ReLU from `pre`; `stats` (when given) receives the
/// per-channel sum and sum of squares of the output. With `skip` (`[cout][ho][wo]`, needs
/// `relu`), the output is `ReLU(skip + ReLU(conv + bias))`: a residual block's end without
/// normalisation, fused.
///
/// # Panics
/// If the buffers are shorter than the geometry needs or the CPU lacks AVX-512F (the caller
/// checks [`super::fastmath::simd`]).
#[allow(clippy::too_many_arguments)]
pub(crate) fn forward(
    u: &[f32],
    bias: &[f32],
    cin: usize,
    cout: usize,
    input: &[f32],
    g: &Geom,
    pre: Option<&ChannelStats>,
    out: &mut [f32],
    scratch: &mut [f32],
    relu: bool,
    stats: Option<&mut ChannelStats>,
    skip: Option<&[f32]>,
    threads: Threads,
) {
    let (in_chan, out_chan) = (g.h * g.w, g.ho * g.wo);
    forward_strided(
        u, bias, cin, cout, input, in_chan, g, pre, out, out_chan, scratch, relu, stats, skip,
        threads,
    );
}

/// [`forward`] with the channels of `input` `in_chan` floats apart and those of `out`
/// `out_chan` apart (each at least a plane: `h·w`, `ho·wo`), so that a band of rows of larger
/// planes can be read and written in place (the scorer's banded layers).
///
/// # Panics
/// As [`forward`], or if a stride is smaller than its plane.
#[allow(clippy::too_many_arguments)]
pub(crate) fn forward_strided(
    u: &[f32],
    bias: &[f32],
    cin: usize,
    cout: usize,
    input: &[f32],
    in_chan: usize,
    g: &Geom,
    pre: Option<&ChannelStats>,
    out: &mut [f32],
    out_chan: usize,
    scratch: &mut [f32],
    relu: bool,
    stats: Option<&mut ChannelStats>,
    skip: Option<&[f32]>,
    threads: Threads,
) {
    assert!(super::fastmath::simd() >= super::fastmath::Simd::Avx512);
    assert!(in_chan >= g.h * g.w && out_chan >= g.ho * g.wo && cin > 0 && cout > 0);
    assert!(skip.is_none_or(|s| relu && out_chan == g.ho * g.wo && s.len() >= cout * out_chan));
    assert!(u.len() == XI * cin * cout && bias.len() == cout && cout.is_multiple_of(8));
    assert!(input.len() >= (cin - 1) * in_chan + g.h * g.w);
    assert!(out.len() >= (cout - 1) * out_chan + g.ho * g.wo);
    assert!(pre.is_none_or(|s| s.sum.len() >= cin && s.sumsq.len() >= cin));
    let nslots = slots(threads);
    assert!(scratch.len() >= scratch_len(cin, cout, g, nslots));
    let (rowstats, slot_mem) = scratch.split_at_mut(2 * cout * g.nty);
    let out_lay = Layout {
        chan: out_chan,
        ring: usize::MAX,
    };
    let ptrs = Ptrs {
        out: out.as_mut_ptr(),
        out_lay,
        skip: skip.map_or(std::ptr::null(), |s| s.as_ptr()),
        skip_lay: out_lay,
        rowstats: rowstats.as_mut_ptr(),
        slots: slot_mem.as_mut_ptr(),
    };
    let lay = Layout {
        chan: in_chan,
        ring: usize::MAX,
    };
    let want_stats = stats.is_some();
    let run = |ty0: usize, ty1: usize, slot: usize| {
        #[cfg(target_arch = "x86_64")]
        // SAFETY: AVX-512F asserted; `slot < nslots`, so its scratch lies inside `slot_mem`;
        // tile rows `ty0..ty1` are this call's alone; the asserts above bound every buffer.
        unsafe {
            let padded = avx512::slot_padded(ptrs, slot, cin, g);
            for ty in ty0..ty1 {
                avx512::row(
                    u, bias, cin, cout, input, lay, pre, g, ptrs, padded, ty, relu, want_stats,
                );
            }
        };
        #[cfg(not(target_arch = "x86_64"))]
        let _ = (ty0, ty1, slot, &ptrs, relu, want_stats);
    };
    par_slots(0, g.nty, 0, nslots, threads.par(), &run);
    if let Some(st) = stats {
        let (sums, sqs) = rowstats.split_at(cout * g.nty);
        for o in 0..cout {
            st.sum[o] = sums[o * g.nty..(o + 1) * g.nty]
                .iter()
                .map(|&v| v as f64)
                .sum();
            st.sumsq[o] = sqs[o * g.nty..(o + 1) * g.nty]
                .iter()
                .map(|&v| v as f64)
                .sum();
        }
    }
}

/// What a stage of a fused chain ([`forward_chain`]) adds before its last ReLU.
#[derive(Copy, Clone, Debug)]
pub(crate) enum Skip<'a> {
    /// Nothing: the stage is `ReLU(conv + bias)`.
    None,
    /// The chain's input (which then has the stage's output shape).
    Input,
    /// A plane of the stage's output shape.
    Plane(&'a [f32]),
    /// The output of stage `j`, at most two stages before this one (it lives in a row ring).
    Stage(usize),
    /// The side output of the chain's head ([`ChainHead::side_cout`]), for a stage at most two
    /// after it (a row ring too).
    Side,
}

/// A first stage of a fused chain computed by other code (the encoders' stride-2 input layer).
pub(crate) trait ChainHead: Sync {
    /// Writes output rows `4t .. min(4t + 4, height)` of every channel, row `y` of channel `c`
    /// at `out + c·chan + (y mod ring)·width`.
    ///
    /// # Safety
    /// `out` must hold those rows at that layout, and no other call may access them meanwhile.
    /// When `side` is not null, writes the same rows of the head's side output
    /// ([`ChainHead::side_cout`] channels) there, at the same layout.
    unsafe fn tile_row(&self, t: usize, out: *mut f32, side: *mut f32, chan: usize, ring: usize);

    /// Channels of a second output computed with the head's rows (a residual block's shortcut
    /// read from the same input), 0 when there is none.
    fn side_cout(&self) -> usize {
        0
    }
}

/// A last stage of a fused chain computed by other code from the stage before it (the encoders'
/// pointwise output layer).
pub(crate) trait ChainTail: Sync {
    /// Writes output rows `4t .. min(4t + 4, height)` of every channel of the whole-plane
    /// output `out`, from the previous stage's rows, row `y` of channel `c` at
    /// `input + c·chan + (y mod ring)·width`.
    ///
    /// # Safety
    /// `input` must hold those rows at that layout and `out` the output plane, and no other
    /// call may write those output rows meanwhile.
    unsafe fn tile_row(&self, t: usize, input: *const f32, chan: usize, ring: usize, out: *mut f32);
}

/// One convolution of a fused chain: Winograd weights (`transform_weights`), bias, channels and
/// what it adds: the stage is `ReLU(conv + bias)`, or `ReLU(skip + ReLU(conv + bias))`. With
/// `head` (only as the first stage, then with `cin = 0`, no weights and no skip), the stage's
/// output comes from the head, and the chain's input is not read. With `tail` (only as the
/// last stage, no weights and no skip), the stage's output comes from the tail, which reads the
/// previous stage's row ring.
#[derive(Copy, Clone)]
pub(crate) struct Stage<'a> {
    pub u: &'a [f32],
    pub bias: &'a [f32],
    pub cin: usize,
    pub cout: usize,
    pub skip: Skip<'a>,
    pub head: Option<&'a dyn ChainHead>,
    pub tail: Option<&'a dyn ChainTail>,
}

impl<'a> Stage<'a> {
    /// A head stage of `cout` channels.
    pub(crate) fn head(head: &'a dyn ChainHead, cout: usize) -> Stage<'a> {
        Stage {
            u: &[],
            bias: &[],
            cin: 0,
            cout,
            skip: Skip::None,
            head: Some(head),
            tail: None,
        }
    }

    /// A tail stage of `cin` input and `cout` output channels.
    pub(crate) fn tail(tail: &'a dyn ChainTail, cin: usize, cout: usize) -> Stage<'a> {
        Stage {
            u: &[],
            bias: &[],
            cin,
            cout,
            skip: Skip::None,
            head: None,
            tail: Some(tail),
        }
    }
}

/// Tile rows a chain's row ring holds: stage `k + 1` reads three tile rows of stage `k`'s
/// output (rows `4t − 1 ..= 4t + 4`), and a skip two stages later reads the oldest of them.
const RING_TILES: usize = 3;

fn ring_layout(g: &Geom) -> Layout {
    Layout {
        chan: 4 * RING_TILES * g.w,
        ring: 4 * RING_TILES,
    }
}

/// Channels of the head's side output a chain reads ([`Skip::Side`]), 0 when none does.
fn side_cout(stages: &[Stage]) -> usize {
    stages
        .iter()
        .filter(|s| matches!(s.skip, Skip::Side))
        .map(|s| s.cout)
        .max()
        .unwrap_or(0)
}

/// Floats of one thread's scratch for a chain: one Winograd slot for the widest input, a row
/// ring for every stage but the last, and one for the head's side output when it is read.
fn chain_slot_len(stages: &[Stage], g: &Geom) -> usize {
    let cin = stages.iter().map(|s| s.cin).max().unwrap_or(0);
    let rings: usize = stages
        .iter()
        .take(stages.len().saturating_sub(1))
        .map(|s| s.cout * ring_layout(g).chan)
        .sum();
    slot_len(cin, g) + rings + side_cout(stages) * ring_layout(g).chan
}

/// Scratch floats for [`forward_chain`] with `slots` threads.
pub(crate) fn chain_scratch_len(stages: &[Stage], g: &Geom, slots: usize) -> usize {
    slots.max(1) * chain_slot_len(stages, g)
}

/// A chain of stride-1, padding-1 Winograd convolutions (`[cin][h][w]` → `[cout][h][w]` each),
/// every one ending in a ReLU and optionally a residual ([`Skip`]), fused by tile rows: stage
/// `k` computes tile row `t` right after stage `k − 1` computed tile row `t + 1`, into a row ring
/// of three tile rows per thread, so the intermediate activations stay in L2 instead of
/// streaming whole planes through memory between the layers (the encoders' residual layers
/// without normalisation: inet). Each output is computed by the same arithmetic as the stages
/// run one at a time ([`forward`]), so the result is bit for bit the same. Threads split the
/// last stage's tile rows; each recomputes the ≤ `stages − 1` tile rows of intermediate
/// outputs on its edges that its neighbour also computes.
///
/// # Panics
/// If the shapes do not chain, a buffer is too short, a skip reaches more than two stages back,
/// or the CPU lacks AVX-512F (the caller checks [`super::fastmath::simd`]).
pub(crate) fn forward_chain(
    stages: &[Stage],
    input: &[f32],
    g: &Geom,
    out: &mut [f32],
    scratch: &mut [f32],
    threads: Threads,
) {
    assert!(super::fastmath::simd() >= super::fastmath::Simd::Avx512);
    assert!(!stages.is_empty() && g.ho == g.h && g.wo == g.w && g.pad == 1);
    let plane = g.h * g.w;
    assert!(input.len() >= stages[0].cin * plane);
    for (k, st) in stages.iter().enumerate() {
        if st.head.is_some() {
            assert!(k == 0 && st.cin == 0 && matches!(st.skip, Skip::None) && stages.len() > 1);
        } else if st.tail.is_some() {
            assert!(k > 0 && k == stages.len() - 1 && matches!(st.skip, Skip::None));
        } else {
            assert!(st.u.len() == XI * st.cin * st.cout && st.bias.len() == st.cout);
        }
        assert!(st.cout.is_multiple_of(8) && (k == 0 || st.cin == stages[k - 1].cout));
        match st.skip {
            Skip::None => {}
            Skip::Input => assert!(stages[0].head.is_none() && stages[0].cin == st.cout),
            Skip::Plane(p) => assert!(p.len() >= st.cout * plane),
            Skip::Stage(j) => assert!(j < k && k - j <= 2 && stages[j].cout == st.cout),
            Skip::Side => assert!(
                (1..=2).contains(&k) && stages[0].head.is_some_and(|h| h.side_cout() == st.cout)
            ),
        }
    }
    let last = stages.len() - 1;
    assert!(out.len() >= stages[last].cout * plane);
    let nslots = slots(threads);
    let per_slot = chain_slot_len(stages, g);
    assert!(scratch.len() >= nslots * per_slot);
    let work_len = slot_len(stages.iter().map(|s| s.cin).max().unwrap_or(0), g);
    let ring = ring_layout(g);
    let whole = Layout::plane(g.h, g.w);
    let ptrs0 = Ptrs {
        out: out.as_mut_ptr(),
        out_lay: whole,
        skip: std::ptr::null(),
        skip_lay: whole,
        rowstats: std::ptr::null_mut(),
        slots: scratch.as_mut_ptr(),
    };
    let run = |t0: usize, t1: usize, slot: usize| {
        // The whole `Ptrs` (it is `Sync`), not its raw-pointer fields one by one.
        let ptrs0: Ptrs = ptrs0;
        #[cfg(target_arch = "x86_64")]
        // SAFETY: AVX-512F asserted. Slot `slot < nslots` owns `per_slot` floats of `scratch`:
        // its Winograd work area, then one ring per stage but the last, then the head's side
        // ring, all disjoint; this call writes only its own slot and tile rows `t0..t1` of
        // `out`. Each ring is read (as the next stage's input or a later skip) only for tile
        // rows this call wrote into it earlier, and never while the same stage writes it (the
        // rings of different stages are disjoint, and the input slice and the written ring
        // always belong to different stages; the side ring's reader runs one or two steps
        // behind the head, and the ring holds three tile rows).
        unsafe {
            let base = ptrs0.slots.add(slot * per_slot);
            let work = std::slice::from_raw_parts_mut(base, work_len);
            let mut rings = [std::ptr::null_mut::<f32>(); 8];
            assert!(stages.len() <= rings.len() + 1);
            let mut off = work_len;
            for (k, st) in stages.iter().take(last).enumerate() {
                rings[k] = base.add(off);
                off += st.cout * ring.chan;
            }
            // The head's side rows, when a stage reads them.
            let side = if side_cout(stages) > 0 {
                base.add(off)
            } else {
                std::ptr::null_mut()
            };
            let (t0, t1, nty) = (t0 as isize, t1 as isize, g.nty as isize);
            for i in t0 - last as isize..t1 + last as isize {
                for (k, st) in stages.iter().enumerate() {
                    let t = i - k as isize;
                    let ext = (last - k) as isize;
                    if t < (t0 - ext).max(0) || t >= (t1 + ext).min(nty) {
                        continue;
                    }
                    let (inp, lay): (&[f32], Layout) = if k == 0 {
                        (input, whole)
                    } else {
                        let r = rings[k - 1];
                        (std::slice::from_raw_parts(r, st.cin * ring.chan), ring)
                    };
                    let (o, out_lay) = if k == last {
                        (ptrs0.out, whole)
                    } else {
                        (rings[k], ring)
                    };
                    let (skip, skip_lay) = match st.skip {
                        Skip::None => (std::ptr::null(), whole),
                        Skip::Input => (input.as_ptr(), whole),
                        Skip::Plane(p) => (p.as_ptr(), whole),
                        Skip::Stage(j) => (rings[j].cast_const(), ring),
                        Skip::Side => (side.cast_const(), ring),
                    };
                    if let Some(head) = st.head {
                        // The head writes this tile row of ring 0 (k = 0 < last) and of the
                        // side ring only.
                        head.tile_row(t as usize, o, side, out_lay.chan, out_lay.ring);
                        continue;
                    }
                    if let Some(tail) = st.tail {
                        // The tail (k = last) reads this tile row of the previous ring and
                        // writes it of `out` only.
                        tail.tile_row(t as usize, inp.as_ptr(), lay.chan, lay.ring, o);
                        continue;
                    }
                    let ptrs = Ptrs {
                        out: o,
                        out_lay,
                        skip,
                        skip_lay,
                        ..ptrs0
                    };
                    avx512::row(
                        st.u, st.bias, st.cin, st.cout, inp, lay, None, g, ptrs, work, t as usize,
                        true, false,
                    );
                }
            }
        }
        #[cfg(not(target_arch = "x86_64"))]
        let _ = (t0, t1, slot, &ptrs0, work_len, ring, whole);
    };
    par_slots(0, g.nty, 0, nslots, threads.par(), &run);
}

/// Splits tile rows `y0..y1` and scratch slots `s0..s1` in halves while there are threads and
/// slots left; each leaf runs `f(y0, y1, slot)`.
fn par_slots(
    y0: usize,
    y1: usize,
    s0: usize,
    s1: usize,
    par: faer::Par,
    f: &(dyn Fn(usize, usize, usize) + Sync),
) {
    if s1 - s0 < 2 || y1 - y0 < 2 || faer::utils::thread::parallelism_degree(par) <= 1 {
        f(y0, y1, s0);
        return;
    }
    let sm = s0 + (s1 - s0) / 2;
    let mid = y0 + (y1 - y0) * (sm - s0) / (s1 - s0);
    faer::utils::thread::join_raw(
        |p| par_slots(y0, mid, s0, sm, p, f),
        |p| par_slots(mid, y1, sm, s1, p, f),
        par,
    );
}

#[cfg(target_arch = "x86_64")]
mod avx512 {
    use super::super::fastmath::prefetch_write;
    use super::{ChannelStats, Geom, Layout, MB_STRIDE, NT, Ptrs, XI, slot_len, v_stride};
    use std::arch::x86_64::*;

    /// `Bᵀ d` for one column of six vectors.
    #[inline]
    #[target_feature(enable = "avx512f")]
    fn bt(d: [__m512; 6]) -> [__m512; 6] {
        let (four, five, two) = (
            _mm512_set1_ps(4.0),
            _mm512_set1_ps(5.0),
            _mm512_set1_ps(2.0),
        );
        let s1 = _mm512_add_ps(d[1], d[2]);
        let s2 = _mm512_add_ps(d[3], d[4]);
        let m1 = _mm512_sub_ps(d[1], d[2]);
        let m2 = _mm512_sub_ps(d[4], d[3]);
        let e = _mm512_sub_ps(d[4], d[2]);
        let f = _mm512_sub_ps(d[3], d[1]);
        [
            _mm512_fmadd_ps(four, d[0], _mm512_fnmadd_ps(five, d[2], d[4])),
            _mm512_fnmadd_ps(four, s1, s2),
            _mm512_fmadd_ps(four, m1, m2),
            _mm512_fmadd_ps(two, f, e),
            _mm512_fnmadd_ps(two, f, e),
            _mm512_fmadd_ps(four, d[1], _mm512_fnmadd_ps(five, d[3], d[5])),
        ]
    }

    /// `Aᵀ m` for one column of six vectors.
    #[inline]
    #[target_feature(enable = "avx512f")]
    fn at(m: [__m512; 6]) -> [__m512; 4] {
        let a = _mm512_add_ps(m[1], m[2]);
        let b = _mm512_sub_ps(m[1], m[2]);
        let c = _mm512_add_ps(m[3], m[4]);
        let d = _mm512_sub_ps(m[3], m[4]);
        [
            _mm512_add_ps(_mm512_add_ps(m[0], a), c),
            _mm512_fmadd_ps(_mm512_set1_ps(2.0), d, b),
            _mm512_fmadd_ps(_mm512_set1_ps(4.0), c, a),
            _mm512_add_ps(_mm512_fmadd_ps(_mm512_set1_ps(8.0), d, b), m[5]),
        ]
    }

    /// Two rounds of two-source permutes over four vectors: `(f, g)` within the pairs (0, 1)
    /// and (2, 3), then `(s, t)` across them. The phase split of 64 input columns and the
    /// interleave of 4 output column phases back into rows are both this network.
    #[inline]
    #[target_feature(enable = "avx512f")]
    fn shuffle4(
        a: [__m512; 4],
        (f, g): (__m512i, __m512i),
        (s, t): (__m512i, __m512i),
    ) -> [__m512; 4] {
        let x0 = _mm512_permutex2var_ps(a[0], f, a[1]);
        let x1 = _mm512_permutex2var_ps(a[0], g, a[1]);
        let x2 = _mm512_permutex2var_ps(a[2], f, a[3]);
        let x3 = _mm512_permutex2var_ps(a[2], g, a[3]);
        [
            _mm512_permutex2var_ps(x0, s, x2),
            _mm512_permutex2var_ps(x0, t, x2),
            _mm512_permutex2var_ps(x1, s, x3),
            _mm512_permutex2var_ps(x1, t, x3),
        ]
    }

    /// Lanes `lo..hi` (clamped to 0..16) set.
    #[inline]
    fn lane_mask(lo: isize, hi: isize) -> __mmask16 {
        let (lo, hi) = (lo.clamp(0, 16), hi.clamp(0, 16));
        if hi <= lo {
            return 0;
        }
        let upto = |n: isize| -> u32 { if n >= 16 { 0xFFFF } else { (1u32 << n) - 1 } };
        (upto(hi) & !upto(lo)) as __mmask16
    }

    #[inline]
    #[target_feature(enable = "avx512f")]
    fn idx(v: [i32; 16]) -> __m512i {
        // SAFETY: plain 64-byte unaligned load of a local array.
        unsafe { _mm512_loadu_si512(v.as_ptr().cast()) }
    }

    /// Copies the six input rows of tile row `ty` (`[cin][h][w]` as `lay` places them) into the
    /// padded, phase-split buffer: padded row `Y = 4·ty + r`, column `X = 4q + p` (input row
    /// `Y − pad`, column `X − pad`) at `((c·6 + r)·4 + p)·q_len + q`; zero outside the input.
    /// With `pre`, values are instance-normalised and ReLU'd on the way.
    #[target_feature(enable = "avx512f")]
    fn pad_deinterleave(
        input: &[f32],
        lay: Layout,
        cin: usize,
        g: &Geom,
        pre: Option<&ChannelStats>,
        ty: usize,
        padded: &mut [f32],
    ) {
        assert!(cin > 0 && padded.len() >= cin * g.band());
        assert!(input.len() >= lay.row(cin - 1, g.h.min(lay.ring) - 1, g.w) + g.w);
        // Step 1 (within pairs of vectors): phases 0 | 1 and 2 | 3 of 32 columns.
        let e01 = idx([0, 4, 8, 12, 16, 20, 24, 28, 1, 5, 9, 13, 17, 21, 25, 29]);
        let e23 = idx([2, 6, 10, 14, 18, 22, 26, 30, 3, 7, 11, 15, 19, 23, 27, 31]);
        // Step 2: low halves of both, high halves of both.
        let lo = idx([0, 1, 2, 3, 4, 5, 6, 7, 16, 17, 18, 19, 20, 21, 22, 23]);
        let hi = idx([8, 9, 10, 11, 12, 13, 14, 15, 24, 25, 26, 27, 28, 29, 30, 31]);
        let (q, row_len) = (g.q, 4 * g.q);
        let plane = (g.h * g.w) as f64;
        let zero = _mm512_setzero_ps();
        for c in 0..cin {
            let (mean, rstd) = match pre {
                Some(st) => {
                    let mean = st.sum[c] / plane;
                    let var = (st.sumsq[c] / plane - mean * mean).max(0.0);
                    (mean as f32, (1.0 / (var + 1e-5).sqrt()) as f32)
                }
                None => (0.0, 1.0),
            };
            let (mv, rv) = (_mm512_set1_ps(mean), _mm512_set1_ps(rstd));
            // The next tile row's four new input rows of this channel, towards L2: 6·cin short
            // row streams are too many for the hardware prefetcher, and the input planes are
            // far larger than L2. (A row ring is in cache already, and its next rows are not
            // computed yet.)
            let y_next = (4 * ty + 6) as isize - g.pad as isize;
            let (y_lo, y_hi) = (y_next.max(0), (y_next + 4).min(g.h as isize));
            if y_lo < y_hi && lay.ring >= g.h {
                let rows = &input[lay.row(c, y_lo as usize, g.w)..lay.row(c, y_hi as usize, g.w)];
                for line in (0..rows.len()).step_by(16) {
                    // SAFETY: `line` indexes inside `rows`; a prefetch has no other effect.
                    unsafe { _mm_prefetch::<_MM_HINT_T1>(rows.as_ptr().add(line).cast()) };
                }
            }
            for r in 0..6 {
                let dst = &mut padded[(c * 6 + r) * row_len..][..row_len];
                let y = (4 * ty + r) as isize - g.pad as isize;
                if y < 0 || y >= g.h as isize {
                    dst.fill(0.0);
                    continue;
                }
                let src = &input[lay.row(c, y as usize, g.w)..][..g.w];
                let dst = dst.as_mut_ptr();
                for q0 in (0..q).step_by(16) {
                    let mut a = [zero; 4];
                    // Input columns x_lo .. x_lo + 64 of this block.
                    let x_lo = (4 * q0) as isize - g.pad as isize;
                    if x_lo >= g.w as isize {
                        // Right of the input: zeros.
                        for p in 0..4 {
                            // SAFETY: q0 + 16 ≤ q (q is a multiple of 16), inside this row.
                            unsafe { _mm512_storeu_ps(dst.add(p * q + q0), zero) };
                        }
                        continue;
                    }
                    let inside = x_lo >= 0 && x_lo + 64 <= g.w as isize;
                    for (z, az) in a.iter_mut().enumerate().filter(|_| inside) {
                        // SAFETY: columns x_lo + 16z .. + 16 lie inside `src` (`inside`).
                        let v =
                            unsafe { _mm512_loadu_ps(src.as_ptr().offset(x_lo + 16 * z as isize)) };
                        *az = if pre.is_some() {
                            _mm512_max_ps(_mm512_mul_ps(_mm512_sub_ps(v, mv), rv), zero)
                        } else {
                            v
                        };
                    }
                    for (z, az) in a.iter_mut().enumerate().filter(|_| !inside) {
                        // Input column of lane l: 4·q0 + 16z + l − pad.
                        let x0 = (4 * q0 + 16 * z) as isize - g.pad as isize;
                        let m = lane_mask(-x0, g.w as isize - x0);
                        if m == 0 {
                            continue;
                        }
                        // SAFETY: masked-off lanes are not read (no fault); the set lanes are
                        // inside `src`. `wrapping_offset` keeps the pointer arithmetic defined.
                        let v =
                            unsafe { _mm512_maskz_loadu_ps(m, src.as_ptr().wrapping_offset(x0)) };
                        *az = if pre.is_some() {
                            let n = _mm512_max_ps(_mm512_mul_ps(_mm512_sub_ps(v, mv), rv), zero);
                            _mm512_maskz_mov_ps(m, n)
                        } else {
                            v
                        };
                    }
                    let ph = shuffle4(a, (e01, e23), (lo, hi));
                    for (p, v) in ph.iter().enumerate() {
                        // SAFETY: q0 + 16 ≤ q (q is a multiple of 16), inside this row.
                        unsafe { _mm512_storeu_ps(dst.add(p * q + q0), *v) };
                    }
                }
            }
        }
    }

    /// Output rows of tile row `t` (of every channel of a whole-plane output) towards L1 for
    /// writing, one tile row ahead: the `4·cout` row streams of a plane far larger than L2 are
    /// too many for the hardware prefetcher, and the masked stores of the output transform
    /// would otherwise wait on each line's read for ownership (measured: 5–10 % of a
    /// full-plane layer at 16–64 channels).
    #[target_feature(enable = "avx512f")]
    fn prefetch_out_rows(ptrs: Ptrs, cout: usize, g: &Geom, t: usize) {
        let (y0, y1) = (4 * t, (4 * t + 4).min(g.ho));
        for c in 0..cout {
            for y in y0..y1 {
                let row = ptrs.out_lay.row(c, y, g.wo);
                for x in (0..g.wo).step_by(16) {
                    prefetch_write(ptrs.out.wrapping_add(row + x));
                }
            }
        }
    }

    /// The whole scratch slot `slot` (`slot_len(cin, g)` floats: the padded rows, then the
    /// transformed input, then the products).
    ///
    /// # Safety
    /// The slot memory behind `ptrs` must hold `slot + 1` slots of `slot_len(cin, g)` floats,
    /// and no other call may use this slot while the slice lives.
    pub(super) unsafe fn slot_padded<'a>(
        ptrs: Ptrs,
        slot: usize,
        cin: usize,
        g: &Geom,
    ) -> &'a mut [f32] {
        let n = slot_len(cin, g);
        // SAFETY: the caller's contract.
        unsafe { std::slice::from_raw_parts_mut(ptrs.slots.add(slot * n), n) }
    }

    /// Tile row `ty`: input transform, GEMMs and output transform per group of tiles, with
    /// `slot` (from [`slot_padded`]) as scratch.
    ///
    /// # Safety
    /// AVX-512F must be available; `out` and `skip` behind `ptrs` hold tile row `ty` as their
    /// layouts place it, and no other call writes that tile row of `out` or of the row stats.
    #[target_feature(enable = "avx512f")]
    #[allow(clippy::too_many_arguments)]
    pub(super) unsafe fn row(
        u: &[f32],
        bias: &[f32],
        cin: usize,
        cout: usize,
        input: &[f32],
        lay: Layout,
        pre: Option<&ChannelStats>,
        g: &Geom,
        ptrs: Ptrs,
        slot: &mut [f32],
        ty: usize,
        relu: bool,
        stats: bool,
    ) {
        assert!(slot.len() >= slot_len(cin, g));
        let (padded, rest) = slot.split_at_mut(cin * g.band());
        let v = rest.as_mut_ptr();
        // SAFETY: `rest` holds the transformed input (XI·v_stride) and then the products.
        let mb = unsafe { v.add(XI * v_stride(cin)) };
        {
            pad_deinterleave(input, lay, cin, g, pre, ty, padded);
            if ptrs.out_lay.ring >= g.ho {
                prefetch_out_rows(ptrs, cout, g, ty + 1);
            }
            if stats {
                for o in 0..cout {
                    // SAFETY: row stats are [2][cout][nty]; tile row `ty` is this call's.
                    unsafe {
                        *ptrs.rowstats.add(o * g.nty + ty) = 0.0;
                        *ptrs.rowstats.add((cout + o) * g.nty + ty) = 0.0;
                    }
                }
            }
            let mut t0 = 0;
            while t0 < g.ntx {
                // SAFETY: forwarded contract; t0 + 16·NV ≤ ntx.
                unsafe {
                    if g.ntx - t0 >= 32 {
                        group::<2>(
                            u, bias, cin, cout, padded, g, ptrs, v, mb, ty, t0, relu, stats,
                        );
                        t0 += 32;
                    } else {
                        group::<1>(
                            u, bias, cin, cout, padded, g, ptrs, v, mb, ty, t0, relu, stats,
                        );
                        t0 += 16;
                    }
                }
            }
        }
    }

    /// One group of `16·NV` tiles starting at tile `t0` of tile row `ty`.
    #[target_feature(enable = "avx512f")]
    #[allow(clippy::too_many_arguments)]
    unsafe fn group<const NV: usize>(
        u: &[f32],
        bias: &[f32],
        cin: usize,
        cout: usize,
        padded: &[f32],
        g: &Geom,
        ptrs: Ptrs,
        v: *mut f32,
        mb: *mut f32,
        ty: usize,
        t0: usize,
        relu: bool,
        stats: bool,
    ) {
        let (q, row_len) = (g.q, 4 * g.q);
        let zero = _mm512_setzero_ps();
        let vs = v_stride(cin);
        // Input transform: V[ξ][c][n].
        for c in 0..cin {
            let base = &padded[c * 6 * row_len..][..6 * row_len];
            for s in 0..NV {
                let q0 = t0 + 16 * s;
                let mut t = [[zero; 6]; 6];
                for j in 0..6 {
                    let off = (j % 4) * q + q0 + j / 4;
                    let mut d = [zero; 6];
                    for (r, dr) in d.iter_mut().enumerate() {
                        // SAFETY: off + 16 ≤ 3q + ntx + 1 + 16 ≤ 4q: inside padded row r.
                        *dr = unsafe { _mm512_loadu_ps(base.as_ptr().add(r * row_len + off)) };
                    }
                    for (i, x) in bt(d).into_iter().enumerate() {
                        t[i][j] = x;
                    }
                }
                for (i, ti) in t.iter().enumerate() {
                    for (k, x) in bt(*ti).into_iter().enumerate() {
                        // SAFETY: ξ < 36, c < cin, n + 16 ≤ NT: inside the slot's V.
                        unsafe { _mm512_storeu_ps(v.add((i * 6 + k) * vs + c * NT + 16 * s), x) };
                    }
                }
            }
        }
        let nob = cout / 8;
        let (ho, wo) = (g.ho, g.wo);
        // Interleave indices (the inverse of `pad_deinterleave`'s).
        let i01lo = idx([0, 16, 1, 17, 2, 18, 3, 19, 4, 20, 5, 21, 6, 22, 7, 23]);
        let i01hi = idx([8, 24, 9, 25, 10, 26, 11, 27, 12, 28, 13, 29, 14, 30, 15, 31]);
        let r_lo = idx([0, 1, 16, 17, 2, 3, 18, 19, 4, 5, 20, 21, 6, 7, 22, 23]);
        let r_hi = idx([8, 9, 24, 25, 10, 11, 26, 27, 12, 13, 28, 29, 14, 15, 30, 31]);
        // One group of 16 tiles (NV = 1) keeps 16 accumulators busy by multiplying two blocks of
        // 8 output channels at once (their products take the places of a second group of
        // tiles); each output's sum over `c` runs in the same order either way.
        let pair = NV == 1 && nob.is_multiple_of(2);
        let step = if pair { 2 } else { 1 };
        for ob0 in (0..nob).step_by(step) {
            // GEMMs: Mb[ξ][o][n] = Σ_c U[ξ][ob][c][o] · V[ξ][c][n].
            for xi in 0..XI {
                // SAFETY: inside the slot's V (ξ < 36).
                let vp = unsafe { v.add(xi * vs) };
                if pair {
                    let up0 = u[(xi * nob + ob0) * cin * 8..][..cin * 8].as_ptr();
                    let up1 = u[(xi * nob + ob0 + 1) * cin * 8..][..cin * 8].as_ptr();
                    let mut acc = [[zero; 2]; 8];
                    for c in 0..cin {
                        // SAFETY: c < cin, 16 ≤ NT.
                        let x = unsafe { _mm512_loadu_ps(vp.add(c * NT)) };
                        for (o, ac) in acc.iter_mut().enumerate() {
                            // SAFETY: c·8 + o < cin·8 in both blocks.
                            let (w0, w1) = unsafe { (*up0.add(c * 8 + o), *up1.add(c * 8 + o)) };
                            ac[0] = _mm512_fmadd_ps(x, _mm512_set1_ps(w0), ac[0]);
                            ac[1] = _mm512_fmadd_ps(x, _mm512_set1_ps(w1), ac[1]);
                        }
                    }
                    for (o, ac) in acc.iter().enumerate() {
                        for (h, a) in ac.iter().enumerate() {
                            // SAFETY: inside the slot's products [36][8][NT] (16h + 16 ≤ NT).
                            unsafe {
                                _mm512_storeu_ps(mb.add(xi * MB_STRIDE + o * NT + 16 * h), *a)
                            };
                        }
                    }
                    continue;
                }
                let up = u[(xi * nob + ob0) * cin * 8..][..cin * 8].as_ptr();
                let mut acc = [[zero; NV]; 8];
                for c in 0..cin {
                    let mut x = [zero; NV];
                    for (s, xs) in x.iter_mut().enumerate() {
                        // SAFETY: c < cin, 16s + 16 ≤ NT.
                        *xs = unsafe { _mm512_loadu_ps(vp.add(c * NT + 16 * s)) };
                    }
                    for (o, ac) in acc.iter_mut().enumerate() {
                        // SAFETY: c·8 + o < cin·8.
                        let wv = _mm512_set1_ps(unsafe { *up.add(c * 8 + o) });
                        for s in 0..NV {
                            ac[s] = _mm512_fmadd_ps(x[s], wv, ac[s]);
                        }
                    }
                }
                for (o, ac) in acc.iter().enumerate() {
                    for (s, a) in ac.iter().enumerate() {
                        // SAFETY: inside the slot's products [36][8][NT].
                        unsafe { _mm512_storeu_ps(mb.add(xi * MB_STRIDE + o * NT + 16 * s), *a) };
                    }
                }
            }
            for ob in ob0..ob0 + step {
                // Output transform of these 8 channels (block `ob`: its products are at lane
                // block `s + ob − ob0`).
                for o in 0..8 {
                    let ch = ob * 8 + o;
                    let bv = _mm512_set1_ps(bias[ch]);
                    let (mut vsum, mut vsq) = (zero, zero);
                    for s in 0..NV {
                        let xbase = 4 * (t0 + 16 * s);
                        if xbase >= wo {
                            break;
                        }
                        let mut sv = [[zero; 6]; 4];
                        for k in 0..6 {
                            let mut m = [zero; 6];
                            for (i, mi) in m.iter_mut().enumerate() {
                                // SAFETY: inside the slot's products.
                                *mi = unsafe {
                                    _mm512_loadu_ps(mb.add(
                                        (i * 6 + k) * MB_STRIDE + o * NT + 16 * (s + ob - ob0),
                                    ))
                                };
                            }
                            for (y, x) in at(m).into_iter().enumerate() {
                                sv[y][k] = x;
                            }
                        }
                        for (y, svy) in sv.iter().enumerate() {
                            let oy = 4 * ty + y;
                            if oy >= ho {
                                break;
                            }
                            let mut p = at(*svy);
                            for pv in &mut p {
                                *pv = _mm512_add_ps(*pv, bv);
                                if relu {
                                    *pv = _mm512_max_ps(*pv, zero);
                                }
                            }
                            let row = shuffle4(p, (i01lo, i01hi), (r_lo, r_hi));
                            // SAFETY: row (ch, oy) of `out` ([cout][ho][wo]); only lanes with
                            // x < wo are stored.
                            let dst = unsafe { ptrs.out.add(ptrs.out_lay.row(ch, oy, wo)) };
                            for (z, r) in row.iter().enumerate() {
                                let x0 = xbase + 16 * z;
                                if x0 >= wo {
                                    break;
                                }
                                let m = lane_mask(0, (wo - x0) as isize);
                                let mut r = *r;
                                if !ptrs.skip.is_null() {
                                    // SAFETY: `skip` has the output's shape; masked lanes are not
                                    // read.
                                    let sk = unsafe {
                                        _mm512_maskz_loadu_ps(
                                            m,
                                            ptrs.skip.add(ptrs.skip_lay.row(ch, oy, wo) + x0),
                                        )
                                    };
                                    r = _mm512_max_ps(_mm512_add_ps(r, sk), zero);
                                }
                                // SAFETY: as above (masked lanes are not written).
                                unsafe { _mm512_mask_storeu_ps(dst.add(x0), m, r) };
                                if stats {
                                    let mv = _mm512_maskz_mov_ps(m, r);
                                    vsum = _mm512_add_ps(vsum, mv);
                                    vsq = _mm512_fmadd_ps(mv, mv, vsq);
                                }
                            }
                        }
                    }
                    if stats {
                        // SAFETY: row stats (ch, ty) belong to this call.
                        unsafe {
                            *ptrs.rowstats.add(ch * g.nty + ty) += _mm512_reduce_add_ps(vsum);
                            *ptrs.rowstats.add((cout + ch) * g.nty + ty) +=
                                _mm512_reduce_add_ps(vsq);
                        }
                    }
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::super::conv::tests::{naive, random_conv};
    use super::super::conv::{ChannelStats, Conv2d, Epilogue, instance_norm_apply};
    use super::super::gemm::Threads;
    use super::{AT, BT, G_T};

    /// First-order bound of the Winograd path's rounding error per output, from its dataflow:
    /// every stage (input transform, weight transform, the `cin`-term sums, output transform,
    /// bias) only adds, subtracts and multiplies, so `|ŷ − y| ≤ γ_n · Ŷ` with `Ŷ` the same
    /// computation on absolute values (`|Aᵀ| [(|G| |g| |Gᵀ|) ⊙ (|Bᵀ| |d| |B|)] |A| + |bias|`),
    /// `γ_n = n·u / (1 − n·u)`, `u = 2⁻²⁴` and `n` the longest chain of roundings an output sees:
    /// 4 in the input transform (two 1-D passes of depth 2), 1 for rounding `U`, `cin` in the
    /// fused multiply-add sum, 6 in the output transform (two passes of depth 3) and 1 for the
    /// bias. The abs-value computation grows with the transforms' norms (‖Bᵀ‖∞ = 10, ‖Aᵀ‖∞ = 19):
    /// the price of F(4, 3) against the direct sum's `Σ|w||x|`.
    fn bound(conv: &Conv2d, x: &[f32], h: usize, w: usize) -> Vec<f64> {
        let (ho, wo) = conv.out_size(h, w).unwrap();
        let (cin, p) = (conv.cin, conv.pad as isize);
        let n = (cin + 12) as f64;
        let u = (2.0f64).powi(-24);
        let gamma = n * u / (1.0 - n * u);
        let xa = |c: usize, y: isize, xx: isize| -> f64 {
            if y < 0 || xx < 0 || y >= h as isize || xx >= w as isize {
                0.0
            } else {
                x[(c * h + y as usize) * w + xx as usize].abs() as f64
            }
        };
        let mut out = vec![0.0; conv.cout * ho * wo];
        for o in 0..conv.cout {
            for ty in 0..ho.div_ceil(4) {
                for tx in 0..wo.div_ceil(4) {
                    let mut m = [[0.0f64; 6]; 6];
                    for c in 0..cin {
                        let g = &conv.weight[(o * cin + c) * 9..][..9];
                        for i in 0..6 {
                            for k in 0..6 {
                                let mut ug = 0.0;
                                let mut vd = 0.0;
                                for a in 0..3 {
                                    for b in 0..3 {
                                        ug += G_T[i][a].abs()
                                            * (g[a * 3 + b] as f64).abs()
                                            * G_T[k][b].abs();
                                    }
                                }
                                for r in 0..6 {
                                    for j in 0..6 {
                                        let d = xa(
                                            c,
                                            (4 * ty + r) as isize - p,
                                            (4 * tx + j) as isize - p,
                                        );
                                        vd += BT[i][r].abs() * d * BT[k][j].abs();
                                    }
                                }
                                m[i][k] += ug * vd;
                            }
                        }
                    }
                    for y in 0..4 {
                        for xx in 0..4 {
                            let (oy, ox) = (4 * ty + y, 4 * tx + xx);
                            if oy >= ho || ox >= wo {
                                continue;
                            }
                            let mut v = conv.bias[o].abs() as f64;
                            for i in 0..6 {
                                for k in 0..6 {
                                    v += AT[y][i].abs() * m[i][k] * AT[xx][k].abs();
                                }
                            }
                            out[(o * ho + oy) * wo + ox] = gamma * v;
                        }
                    }
                }
            }
        }
        out
    }

    /// One layer on its own, one thread, with the Winograd switch as it is: `epi` of
    /// `conv(x)` into a fresh output.
    fn run_layer(conv: &Conv2d, x: &[f32], h: usize, w: usize, epi: Epilogue) -> Vec<f32> {
        let th = Threads::Single;
        let mut scratch = vec![0.0; conv.scratch_len_if(h, w, th, true)];
        let (ho, wo) = conv.out_size(h, w).unwrap();
        let mut y = vec![f32::NAN; conv.cout * ho * wo];
        let mut st = ChannelStats::default();
        conv.forward_if(x, h, w, None, &mut y, &mut scratch, epi, &mut st, th, true);
        y
    }

    fn values(n: usize, seed: u64) -> Vec<f32> {
        use super::super::Uniforms;
        let mut r = super::super::SplitMix64(seed);
        (0..n)
            .map(|_| (r.next_uniform() as f32 - 0.5) * 4.0)
            .collect()
    }

    /// Random layers with odd sizes (partial tiles at the right and bottom, groups of 16 and 32
    /// tiles, pad 0 and 1, one output row), with and without the fused input norm, on one and
    /// on all threads: the Winograd output is within [`bound`] of the exact (f64) convolution,
    /// and within that bound plus the direct sum's own (`γ_{9·cin+1} Σ|w||x|`) of the direct
    /// kernel; the instance-norm sums match the exact ones.
    #[test]
    fn winograd_matches_exact_and_direct_within_the_derived_bound() {
        if super::super::fastmath::simd() < super::super::fastmath::Simd::Avx512 {
            eprintln!("winograd test skipped: this CPU (or SDEVO_SIMD) has no AVX-512");
            return;
        }
        let mut worst = 0.0f64;
        for (n, &(cout, cin, h, w, pad, pre)) in [
            (16, 16, 5, 7, 1, false),
            (24, 16, 13, 37, 1, true),
            (32, 32, 9, 70, 0, false),
            (16, 20, 4, 3, 1, false),
            (64, 32, 10, 161, 1, true),
            (16, 16, 3, 200, 0, false),
            (32, 16, 17, 129, 1, true),
            // The last tile reads padded column 64: the first of a block right of the input.
            (16, 16, 6, 63, 1, false),
        ]
        .iter()
        .enumerate()
        {
            let conv = random_conv(cout, cin, 3, 1, pad, 40 + n as u32);
            let raw = values(cin * h * w, n as u64);
            let (ho, wo) = conv.out_size(h, w).unwrap();
            // The input the convolution sees: with `pre`, ReLU(instance norm(raw)).
            let mut pst = ChannelStats::default();
            pst.reset(cin);
            for c in 0..cin {
                for &v in &raw[c * h * w..(c + 1) * h * w] {
                    pst.sum[c] += v as f64;
                    pst.sumsq[c] += v as f64 * v as f64;
                }
            }
            let mut seen = raw.clone();
            if pre {
                instance_norm_apply(&mut seen, h * w, &pst, true);
            }
            let exact = naive(&conv, &seen, h, w);
            let b = bound(&conv, &seen, h, w);
            for threads in [Threads::Single, Threads::All] {
                for epi in [Epilogue::BiasStats, Epilogue::BiasRelu] {
                    let len = conv
                        .scratch_len_if(h, w, threads, true)
                        .max(conv.scratch_len_if(h, w, threads, false));
                    let mut scratch = vec![0.0; len];
                    let mut y = vec![f32::NAN; cout * ho * wo];
                    let mut st = ChannelStats::default();
                    let p = pre.then_some(&pst);
                    conv.forward_if(
                        &raw,
                        h,
                        w,
                        p,
                        &mut y,
                        &mut scratch,
                        epi,
                        &mut st,
                        threads,
                        true,
                    );
                    let mut yd = vec![f32::NAN; cout * ho * wo];
                    let mut std_ = ChannelStats::default();
                    let direct_in: &[f32] = if pre && !conv.fuses_input_norm_if(h, w, false) {
                        &seen
                    } else {
                        &raw
                    };
                    let pd = (pre && conv.fuses_input_norm_if(h, w, false)).then_some(&pst);
                    conv.forward_if(
                        direct_in,
                        h,
                        w,
                        pd,
                        &mut yd,
                        &mut scratch,
                        epi,
                        &mut std_,
                        threads,
                        false,
                    );
                    let relu = epi == Epilogue::BiasRelu;
                    for i in 0..y.len() {
                        let o = i / (ho * wo);
                        let want = if relu { exact[i].max(0.0) } else { exact[i] };
                        let err = (y[i] as f64 - want as f64).abs();
                        assert!(
                            err <= b[i] + 1e-30,
                            "case {n} ({cout}x{cin}, {h}x{w}, pad {pad}) out {i}: {} vs {want}, \
                             error {err:e} > bound {:e}",
                            y[i],
                            b[i]
                        );
                        worst = worst.max(err / b[i].max(1e-30));
                        let mut dsum = conv.bias[o].abs() as f64;
                        let (oy, ox) = ((i % (ho * wo)) / wo, i % wo);
                        for c in 0..cin {
                            for ky in 0..3 {
                                for kx in 0..3 {
                                    let (iy, ix) = (
                                        (oy + ky) as isize - pad as isize,
                                        (ox + kx) as isize - pad as isize,
                                    );
                                    if iy >= 0 && ix >= 0 && (iy as usize) < h && (ix as usize) < w
                                    {
                                        dsum += (conv.weight[(o * cin + c) * 9 + ky * 3 + kx]
                                            as f64
                                            * seen[(c * h + iy as usize) * w + ix as usize] as f64)
                                            .abs();
                                    }
                                }
                            }
                        }
                        let nd = (9 * cin + 1) as f64 * (2.0f64).powi(-24);
                        let dbound = b[i] + nd / (1.0 - nd) * dsum;
                        assert!(
                            (y[i] as f64 - yd[i] as f64).abs() <= dbound,
                            "case {n}: Winograd {} vs direct {}",
                            y[i],
                            yd[i]
                        );
                    }
                    if epi == Epilogue::BiasStats {
                        for o in 0..cout {
                            let seg = &exact[o * ho * wo..(o + 1) * ho * wo];
                            let s0: f64 = seg.iter().map(|&v| v as f64).sum();
                            let q0: f64 = seg.iter().map(|&v| v as f64 * v as f64).sum();
                            let bs: f64 = b[o * ho * wo..(o + 1) * ho * wo].iter().sum();
                            assert!(
                                (st.sum[o] - s0).abs() <= 2.0 * bs + 1e-5 * q0.max(1.0),
                                "case {n}: sum of channel {o}: {} vs {s0}",
                                st.sum[o]
                            );
                            assert!(
                                (st.sumsq[o] - q0).abs() <= 1e-4 * q0.max(1.0),
                                "case {n}: sum of squares of channel {o}: {} vs {q0}",
                                st.sumsq[o]
                            );
                        }
                    }
                }
            }
        }
        eprintln!("worst Winograd error / derived bound: {worst:.3e}");
    }

    /// The fused residual end `ReLU(skip + ReLU(conv + bias))` is within the same bound of
    /// the exact value (ReLU and the exact addition of `skip` do not enlarge the error beyond
    /// one more rounding, covered by the bound's margin for `cin + 12` roundings).
    #[test]
    fn winograd_residual_end_matches_exact() {
        if super::super::fastmath::simd() < super::super::fastmath::Simd::Avx512 {
            eprintln!("winograd test skipped: this CPU (or SDEVO_SIMD) has no AVX-512");
            return;
        }
        for (n, &(c, h, w)) in [(16, 9, 37), (32, 13, 70)].iter().enumerate() {
            let conv = random_conv(c, c, 3, 1, 1, 90 + n as u32);
            let x = values(c * h * w, 7 + n as u64);
            let skip = values(c * h * w, 17 + n as u64);
            let exact = naive(&conv, &x, h, w);
            let b = bound(&conv, &x, h, w);
            for threads in [Threads::Single, Threads::All] {
                let mut scratch = vec![0.0; conv.scratch_len_if(h, w, threads, true)];
                let mut y = vec![f32::NAN; c * h * w];
                if !conv.forward_residual(&x, h, w, &skip, &mut y, &mut scratch, threads) {
                    eprintln!("winograd switched off (SDEVO_WINOGRAD): residual test skipped");
                    return;
                }
                for i in 0..y.len() {
                    let want = (skip[i] as f64 + (exact[i] as f64).max(0.0)).max(0.0);
                    let tol = b[i] + (2.0f64).powi(-24) * want.abs();
                    assert!(
                        (y[i] as f64 - want).abs() <= tol,
                        "case {n} out {i}: {} vs {want} (bound {tol:e})",
                        y[i]
                    );
                }
            }
        }
    }

    /// The fused chains of the encoders without norm (layer1: four convolutions with two
    /// residual ends; layer2's three with a shortcut plane) give the layer-by-layer Winograd
    /// result bit for bit, on one thread and split across threads (whose edges recompute the
    /// intermediate tile rows), with tile remainders in both directions.
    /// A tile gives the same bits in a group of 16 tiles (NV = 1, two blocks of output channels
    /// per GEMM pass when their count is even) as in a group of 32 (NV = 2): the left 64
    /// columns of a 128-wide input run as one group of 16, the whole input as one of 32.
    #[test]
    fn a_tile_has_the_same_bits_in_groups_of_16_and_32() {
        if super::super::fastmath::simd() < super::super::fastmath::Simd::Avx512 {
            eprintln!("winograd test skipped: this CPU (or SDEVO_SIMD) has no AVX-512");
            return;
        }
        if !super::winograd_enabled() {
            eprintln!("winograd switched off (SDEVO_WINOGRAD): test skipped");
            return;
        }
        let (h, w) = (9, 128);
        for (n, &(cout, cin)) in [(32, 16), (24, 16), (16, 32)].iter().enumerate() {
            let conv = random_conv(cout, cin, 3, 1, 1, 900 + n as u32);
            let x = values(cin * h * w, 910 + n as u64);
            let half: Vec<f32> = x
                .chunks(w)
                .flat_map(|row| row[..w / 2].iter().copied())
                .collect();
            let run = |inp: &[f32], ww: usize| run_layer(&conv, inp, h, ww, Epilogue::BiasRelu);
            let (whole, left) = (run(&x, w), run(&half, w / 2));
            // Output columns 0..60: their tiles (0..15) read no column the halves differ in.
            for o in 0..cout {
                for y in 0..h {
                    for xo in 0..60 {
                        let (a, b) = (
                            whole[(o * h + y) * w + xo],
                            left[(o * h + y) * (w / 2) + xo],
                        );
                        assert_eq!(a.to_bits(), b.to_bits(), "{cout}x{cin}: ({o}, {y}, {xo})");
                    }
                }
            }
        }
    }

    #[test]
    fn fused_chain_is_the_layer_by_layer_winograd_bit_for_bit() {
        use super::{Geom, Skip, chain_scratch_len, forward_chain, slots};
        if super::super::fastmath::simd() < super::super::fastmath::Simd::Avx512 {
            eprintln!("winograd test skipped: this CPU (or SDEVO_SIMD) has no AVX-512");
            return;
        }
        for (n, &(c, h, w)) in [(16, 9, 37), (32, 26, 70), (64, 30, 160), (16, 3, 18)]
            .iter()
            .enumerate()
        {
            let convs: Vec<Conv2d> = (0..4)
                .map(|k| random_conv(c, c, 3, 1, 1, 300 + 10 * n as u32 + k))
                .collect();
            let x = values(c * h * w, 70 + n as u64);
            let shortcut = values(c * h * w, 80 + n as u64);
            let plane = c * h * w;
            let g = Geom::new(h, w, 1).unwrap();
            let layer = |conv: &Conv2d, inp: &[f32], skip: Option<&[f32]>| {
                let Some(s) = skip else {
                    return run_layer(conv, inp, h, w, Epilogue::BiasRelu);
                };
                let th = Threads::Single;
                let mut scratch = vec![0.0; conv.scratch_len_if(h, w, th, true)];
                let mut y = vec![f32::NAN; plane];
                assert!(conv.forward_residual(inp, h, w, s, &mut y, &mut scratch, th));
                y
            };
            if !super::winograd_enabled() {
                eprintln!("winograd switched off (SDEVO_WINOGRAD): chain test skipped");
                return;
            }
            // layer1: x → a → b = ReLU(x + ReLU(conv(a))) → c → ReLU(b + ReLU(conv(c))).
            let a = layer(&convs[0], &x, None);
            let b = layer(&convs[1], &a, Some(&x));
            let cc = layer(&convs[2], &b, None);
            let want1 = layer(&convs[3], &cc, Some(&b));
            // layer2: x → ReLU(shortcut + ReLU(conv(x))) = a2 → b2 → ReLU(a2 + ReLU(conv(b2))).
            let a2 = layer(&convs[0], &x, Some(&shortcut));
            let b2 = layer(&convs[1], &a2, None);
            let want2 = layer(&convs[2], &b2, Some(&a2));
            // A stride-2 7×7 input layer by space to depth heading layer1 (the encoders' conv1,
            // whose output then is the first block's shortcut): x7 → x → layer1.
            let conv7 = random_conv(c, 5, 7, 2, 3, 400 + n as u32);
            let x7 = values(5 * 2 * h * 2 * w, 90 + n as u64);
            let head_case = conv7.s2d_phase_len(2 * h, 2 * w) > 0;
            // layer2.0's stride-2 3×3 heading its block's end and layer2.1.
            let conv3 = random_conv(c, c, 3, 2, 1, 500 + n as u32);
            let x3 = values(c * 2 * h * 2 * w, 95 + n as u64);
            let head3_case = conv3.s2d_phase_len(2 * h, 2 * w) > 0;
            let want_h3 = if head3_case {
                let p0 = run_layer(&conv3, &x3, 2 * h, 2 * w, Epilogue::BiasRelu);
                let a = layer(&convs[0], &p0, Some(&shortcut));
                let b = layer(&convs[1], &a, None);
                layer(&convs[2], &b, Some(&a))
            } else {
                Vec::new()
            };
            let want_h = if head_case {
                let x0 = run_layer(&conv7, &x7, 2 * h, 2 * w, Epilogue::BiasRelu);
                let a = layer(&convs[0], &x0, None);
                let b = layer(&convs[1], &a, Some(&x0));
                let cc = layer(&convs[2], &b, None);
                layer(&convs[3], &cc, Some(&b))
            } else {
                Vec::new()
            };
            // Runs a chain on `input` and wants `want` bit for bit.
            let run_chain = |stages: &[super::Stage],
                             input: &[f32],
                             want: &[f32],
                             threads: Threads,
                             what: &str| {
                let mut scratch = vec![f32::NAN; chain_scratch_len(stages, &g, slots(threads))];
                let mut y = vec![f32::NAN; plane];
                forward_chain(stages, input, &g, &mut y, &mut scratch, threads);
                for i in 0..plane {
                    assert!(
                        y[i].to_bits() == want[i].to_bits(),
                        "case {n}, {what}, {threads:?}: out {i}: {} vs {}",
                        y[i],
                        want[i]
                    );
                }
            };
            for threads in [Threads::Single, Threads::All] {
                if head_case {
                    let mut phases = vec![f32::NAN; conv7.s2d_phase_len(2 * h, 2 * w)];
                    let head = conv7
                        .s2d_head(&x7, 2 * h, 2 * w, &mut phases, true)
                        .unwrap();
                    let stages = [
                        super::Stage::head(&head, c),
                        convs[0].stage(Skip::None),
                        convs[1].stage(Skip::Stage(0)),
                        convs[2].stage(Skip::None),
                        convs[3].stage(Skip::Stage(2)),
                    ];
                    run_chain(&stages, &[], &want_h, threads, "headed chain");
                }
                if head3_case {
                    let mut phases = vec![f32::NAN; conv3.s2d_phase_len(2 * h, 2 * w)];
                    let head = conv3
                        .s2d_head(&x3, 2 * h, 2 * w, &mut phases, true)
                        .unwrap();
                    // The block's strided 1×1 shortcut read from the head's phases is the one
                    // run on the input.
                    let down = random_conv(2 * c, c, 1, 2, 0, 600 + n as u32);
                    let mut want_d = vec![f32::NAN; 2 * plane];
                    let th = Threads::Single;
                    let mut scratch = vec![0.0; down.scratch_len_if(2 * h, 2 * w, th, true)];
                    let mut std = ChannelStats::default();
                    down.forward_if(
                        &x3,
                        2 * h,
                        2 * w,
                        None,
                        &mut want_d,
                        &mut scratch,
                        Epilogue::BiasStats,
                        &mut std,
                        th,
                        true,
                    );
                    for with_stats in [false, true] {
                        let mut got_d = vec![f32::NAN; 2 * plane];
                        let mut gst = ChannelStats::default();
                        let mut rows = vec![f32::NAN; 2 * 2 * c * h];
                        let st = with_stats.then_some((&mut gst, &mut rows[..]));
                        assert!(head.shortcut(&down, &mut got_d, st, threads));
                        assert!(
                            got_d
                                .iter()
                                .zip(&want_d)
                                .all(|(a, b)| a.to_bits() == b.to_bits()),
                            "case {n}: the shortcut from the phases differs"
                        );
                        if with_stats {
                            assert_eq!((&gst.sum, &gst.sumsq), (&std.sum, &std.sumsq));
                        }
                    }
                    let stages = [
                        super::Stage::head(&head, c),
                        convs[0].stage(Skip::Plane(&shortcut)),
                        convs[1].stage(Skip::None),
                        convs[2].stage(Skip::Stage(1)),
                    ];
                    run_chain(&stages, &[], &want_h3, threads, "3x3/2-headed chain");
                    // The same chain with a shortcut of `c` channels as the head's side output,
                    // read from a row ring: the values of the chain with its plane.
                    let down_c = random_conv(c, c, 1, 2, 0, 700 + n as u32);
                    let mut side_plane = vec![f32::NAN; plane];
                    assert!(head.shortcut(&down_c, &mut side_plane, None, threads));
                    let mut want_side = vec![f32::NAN; plane];
                    let mut with_plane = stages;
                    with_plane[1] = convs[0].stage(Skip::Plane(&side_plane));
                    let mut scratch =
                        vec![f32::NAN; chain_scratch_len(&with_plane, &g, slots(threads))];
                    forward_chain(&with_plane, &[], &g, &mut want_side, &mut scratch, threads);
                    let mut phases2 = vec![f32::NAN; phases.len()];
                    let mut sided = conv3
                        .s2d_head(&x3, 2 * h, 2 * w, &mut phases2, true)
                        .unwrap();

                    assert!(sided.set_side(&down_c));
                    let stages = [
                        super::Stage::head(&sided, c),
                        convs[0].stage(Skip::Side),
                        convs[1].stage(Skip::None),
                        convs[2].stage(Skip::Stage(1)),
                    ];
                    run_chain(
                        &stages,
                        &[],
                        &want_side,
                        threads,
                        "chain with a side shortcut",
                    );
                    // The encoders' pointwise output layer as the chain's tail: the values of
                    // the layer run on the chain's output plane.
                    let pw = random_conv(2 * c, c, 1, 1, 0, 800 + n as u32);
                    if let Some(tail) = super::super::conv::PointwiseTail::new(&pw, h, w) {
                        let want_t = run_layer(&pw, &want_side, h, w, Epilogue::Bias);
                        let tailed = [
                            stages[0],
                            stages[1],
                            stages[2],
                            stages[3],
                            super::Stage::tail(&tail, c, 2 * c),
                        ];
                        let mut scratch =
                            vec![f32::NAN; chain_scratch_len(&tailed, &g, slots(threads))];
                        let mut y = vec![f32::NAN; 2 * plane];
                        forward_chain(&tailed, &[], &g, &mut y, &mut scratch, threads);
                        for i in 0..2 * plane {
                            assert!(
                                y[i].to_bits() == want_t[i].to_bits(),
                                "case {n}, chain with a tail, {threads:?}: out {i}: {} vs {}",
                                y[i],
                                want_t[i]
                            );
                        }
                    } else {
                        assert!(w < 32, "case {n}: the tail runs from 32 wide");
                    }
                }
                let l1 = [
                    convs[0].stage(Skip::None),
                    convs[1].stage(Skip::Input),
                    convs[2].stage(Skip::None),
                    convs[3].stage(Skip::Stage(1)),
                ];
                let l2 = [
                    convs[0].stage(Skip::Plane(&shortcut)),
                    convs[1].stage(Skip::None),
                    convs[2].stage(Skip::Stage(0)),
                ];
                run_chain(&l1, &x, &want1, threads, "layer1 chain");
                run_chain(&l2, &x, &want2, threads, "layer2 chain");
            }
        }
    }
}

/// Per-layer timing of the official encoders' convolutions at 640×480, each layer run directly
/// and (for the stride-1 3×3 ones) as Winograd, one thread, best of 12; a profile, not a test:
///
///     cargo test --release -p pipeline --lib encoder_layer_timing -- --ignored --nocapture
#[cfg(test)]
mod timing {
    use super::super::conv::tests::random_conv;
    use super::super::conv::{ChannelStats, Epilogue};
    use super::super::gemm::Threads;

    #[test]
    #[ignore = "a profile; run by hand"]
    fn encoder_layer_timing() {
        // (name, count per fnet pass, cout, cin, k, stride, pad, input h, w)
        let layers = [
            ("conv1 7x7/2 5->32", 1, 32, 5, 7, 2, 3, 480, 640),
            ("layer1 3x3 32->32", 4, 32, 32, 3, 1, 1, 240, 320),
            ("layer2.0.conv1 3x3/2 32->64", 1, 64, 32, 3, 2, 1, 240, 320),
            ("layer2 3x3 64->64", 3, 64, 64, 3, 1, 1, 120, 160),
            ("layer2.0.down 1x1/2 32->64", 1, 64, 32, 1, 2, 0, 240, 320),
            ("conv2 1x1 64->128 (fnet)", 1, 128, 64, 1, 1, 0, 120, 160),
            ("conv2 1x1 64->384 (inet)", 1, 384, 64, 1, 1, 0, 120, 160),
            ("lite layer1 3x3 16->16", 4, 16, 16, 3, 1, 1, 240, 320),
            ("lite layer2 3x3 32->32", 3, 32, 32, 3, 1, 1, 120, 160),
        ];
        for (name, count, cout, cin, k, s, p, h, w) in layers {
            let conv = random_conv(cout, cin, k, s, p, 3);
            let x: Vec<f32> = (0..cin * h * w)
                .map(|i| ((i * 7919) % 101) as f32 / 50.0 - 1.0)
                .collect();
            let (ho, wo) = conv.out_size(h, w).unwrap();
            let mut y = vec![0.0; cout * ho * wo];
            let th = Threads::Single;
            let len = conv
                .scratch_len_if(h, w, th, true)
                .max(conv.scratch_len_if(h, w, th, false));
            let mut scratch = vec![0.0; len];
            let mut st = ChannelStats::default();
            let has_wino = !conv.wino.is_empty();
            let mut time = |wino: bool| {
                let t = std::time::Instant::now();
                conv.forward_if(
                    &x,
                    h,
                    w,
                    None,
                    &mut y,
                    &mut scratch,
                    Epilogue::BiasStats,
                    &mut st,
                    th,
                    wino,
                );
                t.elapsed().as_secs_f64()
            };
            // Alternating, best of 12 after a warm-up (the machine is shared).
            let (mut d, mut t) = (f64::MAX, f64::MAX);
            for i in 0..13 {
                let di = time(false);
                let ti = if has_wino { time(true) } else { 0.0 };
                if i > 0 {
                    (d, t) = (d.min(di), t.min(ti));
                }
            }
            let gflop = 2.0 * conv.macs(h, w) as f64 / 1e9;
            let mut line = format!(
                "{name:30} x{count}: direct {:7.2} ms ({:5.1} GFLOP/s)",
                d * 1e3,
                gflop / d
            );
            if has_wino {
                line += &format!(
                    ", Winograd {:7.2} ms ({:5.1} direct-equivalent GFLOP/s, {:5.1} executed), {:.2}x",
                    t * 1e3,
                    gflop / t,
                    gflop / 4.0 * (ho.div_ceil(4) * 4 * wo.div_ceil(4) * 4) as f64
                        / (ho * wo) as f64
                        / t,
                    d / t
                );
            }
            eprintln!("{line}");
        }
        fused_chains();
    }

    /// inet's two fused chains (official widths, 640×480 input) against the same layers run one
    /// by one (Winograd, the shortcut on its own), alternated, best of 12.
    fn fused_chains() {
        use super::{Geom, Skip, Stage, chain_scratch_len, forward_chain, slots};
        let th = Threads::Single;
        let values = |n: usize| -> Vec<f32> {
            (0..n)
                .map(|i| ((i * 7919) % 101) as f32 / 50.0 - 1.0)
                .collect()
        };
        let mut st = ChannelStats::default();
        // One layer into a preallocated output (no page faults in the timed loop).
        let mut one = |conv: &super::super::conv::Conv2d,
                       x: &[f32],
                       h: usize,
                       w: usize,
                       skip: Option<&[f32]>,
                       y: &mut [f32],
                       scratch: &mut [f32]| {
            match skip {
                Some(s) => assert!(conv.forward_residual(x, h, w, s, y, scratch, th)),
                None => conv.forward_if(
                    x,
                    h,
                    w,
                    None,
                    y,
                    scratch,
                    Epilogue::BiasRelu,
                    &mut st,
                    th,
                    true,
                ),
            }
        };
        let best = |f: &mut dyn FnMut()| {
            (0..13)
                .map(|_| {
                    let t = std::time::Instant::now();
                    f();
                    t.elapsed().as_secs_f64()
                })
                .skip(1)
                .fold(f64::MAX, f64::min)
        };
        // layer1: conv1 7×7/2 5→32 on 480×640, then four 3×3 32→32 on 240×320.
        let c1 = random_conv(32, 5, 7, 2, 3, 11);
        let l1: Vec<_> = (0..4)
            .map(|k| random_conv(32, 32, 3, 1, 1, 12 + k))
            .collect();
        let x = values(5 * 480 * 640);
        let (h2, w2) = (240, 320);
        let g = Geom::new(h2, w2, 1).unwrap();
        let n = 32 * h2 * w2;
        let mut bufs = vec![0.0f32; 5 * n];
        let mut sc = vec![
            0.0;
            c1.scratch_len_if(480, 640, th, true)
                .max(l1[0].scratch_len_if(h2, w2, th, true))
        ];
        let mut sep = || {
            let (a, rest) = bufs.split_at_mut(n);
            let (b, rest) = rest.split_at_mut(n);
            let (c, rest) = rest.split_at_mut(n);
            let (d, e) = rest.split_at_mut(n);
            one(&c1, &x, 480, 640, None, a, &mut sc);
            one(&l1[0], a, h2, w2, None, b, &mut sc);
            one(&l1[1], b, h2, w2, Some(a), c, &mut sc);
            one(&l1[2], c, h2, w2, None, d, &mut sc);
            one(&l1[3], d, h2, w2, Some(c), e, &mut sc);
            std::hint::black_box(&e[0]);
        };
        let mut phases = vec![0.0; c1.s2d_phase_len(480, 640)];
        let probe = [
            Stage::head(&NoHead, 32),
            l1[0].stage(Skip::None),
            l1[1].stage(Skip::Stage(0)),
            l1[2].stage(Skip::None),
            l1[3].stage(Skip::Stage(2)),
        ];
        let mut scratch = vec![0.0; chain_scratch_len(&probe, &g, slots(th))];
        let mut y = vec![0.0; 32 * h2 * w2];
        let mut fused = || {
            let head = c1.s2d_head(&x, 480, 640, &mut phases, true).unwrap();
            let stages = [
                Stage::head(&head, 32),
                l1[0].stage(Skip::None),
                l1[1].stage(Skip::Stage(0)),
                l1[2].stage(Skip::None),
                l1[3].stage(Skip::Stage(2)),
            ];
            forward_chain(&stages, &[], &g, &mut y, &mut scratch, th);
        };
        let (mut ts, mut tf) = (f64::MAX, f64::MAX);
        for _ in 0..3 {
            ts = ts.min(best(&mut sep));
            tf = tf.min(best(&mut fused));
        }
        eprintln!(
            "inet conv1 + layer1: layer by layer {:7.2} ms, fused chain {:7.2} ms, {:.2}x",
            ts * 1e3,
            tf * 1e3,
            ts / tf
        );
    }

    /// A head that is never run (sizes the scratch of a headed chain).
    struct NoHead;

    impl super::ChainHead for NoHead {
        unsafe fn tile_row(&self, _: usize, _: *mut f32, _: *mut f32, _: usize, _: usize) {
            unreachable!("only sizes scratch")
        }
    }
}
