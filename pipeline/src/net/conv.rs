//! 2-D convolution, with the bias, ReLU and instance-norm statistics fused into the pass that
//! writes each output tile (while it is still in cache). Paths, picked per layer and CPU:
//!
//! - AVX-512, stride-1 3×3 with ≥ 16 output and ≥ 16 input channels: Winograd F(4×4, 3×3)
//!   (`winograd.rs`; off with `SDEVO_WINOGRAD=0` or [`super::set_winograd`]);
//! - AVX-512, other stride-1 convolutions and strided 1×1 ones with a multiple of 8 output
//!   channels (outputs ≥ 32 wide): a direct register-blocked kernel over the zero-padded input
//!   (`wide`); stride-2 convolutions with k ≥ 3 and ≥ 16 output channels run on it as stride-1
//!   ones over the input's 2×2 phases (space to depth);
//! - other convolutions with ≤ 8 output channels, without padding: direct row loops (`direct`,
//!   AVX2 or portable);
//! - everything else (and every CPU without AVX-512): cache-blocked im2col + faer GEMM.
//!
//! Layout everywhere: planar `[channel][row][col]` f32, batch 1.

use super::gemm::{Threads, gemm_rm};
use super::winograd;

/// Target size of one im2col tile in f32 values (512 KiB): small enough to stay in a core's L2
/// together with the GEMM's packed panels, large enough that faer's per-call overhead is noise.
/// Tuned on the 2-core AVX2 development machine (BENCHMARKS.md, "network").
const TILE_FLOATS: usize = 1 << 15;

/// One `Conv2d` layer with bias: weight `[cout][cin·k·k]` (PyTorch `[out, in, kh, kw]` flattened).
#[derive(Clone, Debug)]
pub struct Conv2d {
    /// Output channels.
    pub cout: usize,
    /// Input channels.
    pub cin: usize,
    /// Square kernel side.
    pub k: usize,
    /// Stride (both axes).
    pub stride: usize,
    /// Zero padding (both axes).
    pub pad: usize,
    pub(crate) weight: Vec<f32>,
    pub(crate) bias: Vec<f32>,
    /// For the direct kernel: weights as `[cin·k·k][lanes]` (`lanes` = `cout` rounded up to
    /// 1, 2, 4 or 8; extra lanes zero). Empty for convolutions that run as GEMMs.
    packed: Vec<f32>,
    /// For the AVX-512 kernel ([`Conv2d::is_wide`]): weights as `[cout/8][taps][8]`.
    packed8: Vec<f32>,
    /// The AVX-512 kernel's taps `(c, ky, kx)`: those whose weights are not zero for every
    /// output channel (all of them, except the zero padding of a space-to-depth kernel).
    taps: Vec<(u32, u32, u32)>,
    /// For the Winograd path ([`Conv2d::is_winograd`]): transformed weights `[36][cout/8][cin][8]`.
    pub(crate) wino: Vec<f32>,
    /// For stride-2 convolutions with large kernels ([`Conv2d::is_s2d`]): the same convolution
    /// as a stride-1 one over the four 2×2 phases of the padded input (space to depth): `4·cin`
    /// channels, kernel `⌈k/2⌉`, run by the AVX-512 kernel.
    s2d: Option<Box<Conv2d>>,
}

/// What the pass after each GEMM tile does besides adding the bias.
#[derive(Copy, Clone, Debug, PartialEq, Eq)]
pub(crate) enum Epilogue {
    /// Bias only.
    Bias,
    /// Bias, then ReLU.
    BiasRelu,
    /// Bias, and accumulate per-channel sum and sum of squares for an instance norm.
    BiasStats,
}

/// Per-channel sums gathered by [`Epilogue::BiasStats`].
#[derive(Clone, Debug, Default)]
pub(crate) struct ChannelStats {
    pub sum: Vec<f64>,
    pub sumsq: Vec<f64>,
}

impl ChannelStats {
    /// Sets the sums from the kernels' per-row partial sums `[2][c][rows]` (sums, then sums of
    /// squares), added in f64.
    pub(crate) fn add_rows(&mut self, rowstats: &[f32], c: usize, rows: usize) {
        let (sums, sqs) = rowstats[..2 * c * rows].split_at(c * rows);
        for o in 0..c {
            self.sum[o] = sums[o * rows..(o + 1) * rows]
                .iter()
                .map(|&v| v as f64)
                .sum();
            self.sumsq[o] = sqs[o * rows..(o + 1) * rows]
                .iter()
                .map(|&v| v as f64)
                .sum();
        }
    }

    pub(crate) fn reset(&mut self, c: usize) {
        self.sum.clear();
        self.sum.resize(c, 0.0);
        self.sumsq.clear();
        self.sumsq.resize(c, 0.0);
    }
}

/// Output-channel lanes of the direct kernel for `cout` ≤ 8.
fn direct_lanes(cout: usize) -> usize {
    cout.next_power_of_two()
}

impl Conv2d {
    /// A convolution from PyTorch-layout weights (`[cout][cin][k][k]`) and bias.
    ///
    /// # Panics
    /// If the lengths do not match the sizes (callers validate shapes first).
    pub(crate) fn new(
        cout: usize,
        cin: usize,
        k: usize,
        stride: usize,
        pad: usize,
        weight: Vec<f32>,
        bias: Vec<f32>,
    ) -> Conv2d {
        assert!(weight.len() == cout * cin * k * k && bias.len() == cout);
        let mut c = Conv2d {
            cout,
            cin,
            k,
            stride,
            pad,
            weight,
            bias,
            packed: Vec::new(),
            packed8: Vec::new(),
            taps: Vec::new(),
            wino: Vec::new(),
            s2d: None,
        };
        if c.is_direct() {
            let (kk, lanes) = (cin * k * k, direct_lanes(cout));
            c.packed = vec![0.0; kk * lanes];
            for o in 0..cout {
                for t in 0..kk {
                    c.packed[t * lanes + o] = c.weight[o * kk + t];
                }
            }
        }
        if c.is_wide() {
            let kk = cin * k * k;
            let live: Vec<usize> = (0..kk)
                .filter(|&t| (0..cout).any(|o| c.weight[o * kk + t] != 0.0))
                .collect();
            let nt = live.len();
            c.packed8 = vec![0.0; cout * nt];
            for o in 0..cout {
                for (i, &t) in live.iter().enumerate() {
                    c.packed8[((o / 8) * nt + i) * 8 + o % 8] = c.weight[o * kk + t];
                }
            }
            c.taps = live
                .iter()
                .map(|&t| ((t / (k * k)) as u32, ((t / k) % k) as u32, (t % k) as u32))
                .collect();
        }
        if c.is_winograd() {
            c.wino = winograd::transform_weights(&c.weight, cout, cin);
        }
        if c.is_s2d() {
            // Phase channel c·4 + 2a + b, tap (my, mx) is tap (2my + a, 2mx + b) of channel c.
            let k2 = k.div_ceil(2);
            let mut w2 = vec![0.0f32; cout * 4 * cin * k2 * k2];
            for o in 0..cout {
                for ci in 0..cin {
                    for ky in 0..k {
                        for kx in 0..k {
                            let c2 = ci * 4 + (ky % 2) * 2 + kx % 2;
                            w2[((o * 4 * cin + c2) * k2 + ky / 2) * k2 + kx / 2] =
                                c.weight[((o * cin + ci) * k + ky) * k + kx];
                        }
                    }
                }
            }
            let inner = Conv2d::new(cout, 4 * cin, k2, 1, 0, w2, c.bias.clone());
            c.s2d = Some(Box::new(inner));
        }
        c
    }

    /// Multiplies weights and bias by `s` (used to fold the encoders' ÷4).
    pub(crate) fn scale(&mut self, s: f32) {
        self.weight
            .iter_mut()
            .chain(self.bias.iter_mut())
            .chain(self.packed.iter_mut())
            .chain(self.packed8.iter_mut())
            .chain(self.wino.iter_mut())
            .for_each(|v| *v *= s);
        if let Some(inner) = &mut self.s2d {
            inner.scale(s);
        }
    }

    /// Output size for an `h × w` input: `floor((n + 2·pad − k)/stride) + 1` per axis
    /// (`None` when the input is smaller than the kernel).
    pub fn out_size(&self, h: usize, w: usize) -> Option<(usize, usize)> {
        let f = |n: usize| {
            (n + 2 * self.pad)
                .checked_sub(self.k)
                .map(|v| v / self.stride + 1)
        };
        Some((f(h)?, f(w)?))
    }

    /// Multiply-accumulates for an `h × w` input.
    pub fn macs(&self, h: usize, w: usize) -> u64 {
        let (ho, wo) = self.out_size(h, w).unwrap_or((0, 0));
        (ho * wo * self.cout * self.cin * self.k * self.k) as u64
    }

    /// `out = ReLU(skip + ReLU(conv(input) + bias))` (the end of a residual block without
    /// normalisation) in one pass, when this convolution runs as Winograd for an `h × w` input;
    /// returns false (and does nothing) otherwise.
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn forward_residual(
        &self,
        input: &[f32],
        h: usize,
        w: usize,
        skip: &[f32],
        out: &mut [f32],
        scratch: &mut [f32],
        threads: Threads,
    ) -> bool {
        let Some(g) = self.winograd_geom_if(h, w, winograd::winograd_enabled()) else {
            return false;
        };
        winograd::forward(
            &self.wino,
            &self.bias,
            self.cin,
            self.cout,
            input,
            &g,
            None,
            out,
            scratch,
            true,
            None,
            Some(skip),
            threads,
        );
        true
    }

    /// Whether this convolution runs as Winograd without padding (with the switch as it is),
    /// so that [`Conv2d::winograd_band`] can compute it by bands of rows.
    pub(crate) fn bands_by_winograd(&self) -> bool {
        !self.wino.is_empty() && self.pad == 0 && winograd::winograd_enabled()
    }

    /// Whether [`Conv2d::wide_band`] runs this convolution by bands of rows for an `h × w`
    /// input.
    pub(crate) fn bands_on_wide(&self, h: usize, w: usize) -> bool {
        self.stride == 1 && self.pad == 0 && self.runs_wide(h, w) && self.wino.is_empty()
    }

    /// Scratch floats of [`Conv2d::winograd_band`] for bands of `rows` output rows of a
    /// `w`-wide input.
    pub(crate) fn band_scratch_len(&self, rows: usize, w: usize, threads: Threads) -> usize {
        winograd::Geom::new(rows + 2, w, 0).map_or(0, |g| {
            winograd::scratch_len(self.cin, self.cout, &g, winograd::slots(threads))
        })
    }

    /// `rows` output rows of this convolution (stride 1, 3×3, no padding; see
    /// [`Conv2d::bands_by_winograd`]) from the `rows + 2` input rows at the start of `input`,
    /// whose channels are `in_chan` floats apart (a band of a plane, or a band buffer), `conv +
    /// bias` (ReLU'd with `relu`), into `out` with its channels `out_chan` floats apart. A valid
    /// convolution's output row reads input rows `y .. y + 2` only, and the Winograd tiles start
    /// at the band's first row, so a band starting on a multiple of 4 rows of the whole layer
    /// gives the whole layer's bits. Returns false (and does nothing) when it does not run so
    /// or the buffers are too short.
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn winograd_band(
        &self,
        input: &[f32],
        in_chan: usize,
        w: usize,
        rows: usize,
        out: &mut [f32],
        out_chan: usize,
        scratch: &mut [f32],
        relu: bool,
        threads: Threads,
    ) -> bool {
        let Some(g) = winograd::Geom::new(rows + 2, w, 0) else {
            return false;
        };
        let fits = input.len() >= (self.cin - 1) * in_chan + (rows + 2) * w
            && in_chan >= (rows + 2) * w
            && out_chan >= rows * (w - 2)
            && out.len() >= (self.cout - 1) * out_chan + rows * (w - 2);
        if !self.bands_by_winograd() || rows == 0 || self.k != 3 || !fits {
            return false;
        }
        winograd::forward_strided(
            &self.wino, &self.bias, self.cin, self.cout, input, in_chan, &g, None, out, out_chan,
            scratch, relu, None, None, threads,
        );
        true
    }

    /// Output rows `y0 .. y0 + rows` of this convolution (stride 1, no padding, on the AVX-512
    /// kernel: [`Conv2d::runs_wide`]) of the `[cin][h][w]` plane `input`, read in place, `conv +
    /// bias` (ReLU'd with `relu`), into `out` with its channels `out_chan` floats apart: each
    /// output row is computed as the whole layer computes it (the same bits). Returns false
    /// (and does nothing) when it does not run so or the band leaves the input.
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn wide_band(
        &self,
        input: &[f32],
        h: usize,
        w: usize,
        y0: usize,
        rows: usize,
        out: &mut [f32],
        out_chan: usize,
        relu: bool,
        threads: Threads,
    ) -> bool {
        let Some((_, wo)) = self.out_size(h, w) else {
            return false;
        };
        let ok = self.bands_on_wide(h, w)
            && rows > 0
            && y0 + rows + self.k - 1 <= h
            && input.len() >= self.cin * h * w
            && out_chan >= rows * wo
            && out.len() >= (self.cout - 1) * out_chan + rows * wo;
        if !ok {
            return false;
        }
        // SAFETY: `runs_wide` checked AVX-512F. Rows 0 .. rows of the band read input rows
        // y0 .. y0 + rows + k − 1 ≤ h of every channel (channel stride h·w from the band's
        // start, so the last channel's last row ends inside `input`), columns < w; they write
        // rows 0 .. rows of `out` at stride `out_chan` (checked above). Its prefetches may
        // point past the band: they use wrapping arithmetic.
        unsafe {
            let (band, out_ptr) = (&input[y0 * w..], SendPtr(out.as_mut_ptr()));
            self.wide_rows(band, h, w, out_ptr, None, rows, wo, out_chan, relu, threads)
        };
        true
    }

    /// Floats of the phase planes a stride-2 convolution run by space to depth needs for an
    /// `h × w` input (0 when it does not run so).
    pub(crate) fn s2d_phase_len(&self, h: usize, w: usize) -> usize {
        match (self.s2d_geom(h, w), &self.s2d) {
            (Some((hq, wq)), Some(inner)) if inner.runs_wide(hq, wq) => 4 * self.cin * hq * wq,
            _ => 0,
        }
    }

    /// This stride-2 convolution (`ReLU`'d with `relu`) as the first stage of a fused chain:
    /// copies the phases of `input` into `phases` ([`Conv2d::s2d_phase_len`] floats) and
    /// returns the head that computes its output by tile rows. `None` when it does not run by
    /// space to depth on this CPU.
    pub(crate) fn s2d_head<'a>(
        &'a self,
        input: &[f32],
        h: usize,
        w: usize,
        phases: &'a mut [f32],
        relu: bool,
    ) -> Option<S2dHead<'a>> {
        let n = self.s2d_phase_len(h, w);
        let ((hq, wq), inner) = (self.s2d_geom(h, w)?, self.s2d.as_deref()?);
        if n == 0 || phases.len() < n || input.len() < self.cin * h * w {
            return None;
        }
        let (ho, wo) = self.out_size(h, w)?;
        space_to_depth(input, self.cin, h, w, self.pad, hq, wq, &mut phases[..n]);
        Some(S2dHead {
            inner,
            phases: &phases[..n],
            hq,
            wq,
            ho,
            wo,
            relu,
            pad: self.pad,
            side: None,
        })
    }

    /// This convolution as a stage of a fused Winograd chain ([`winograd::forward_chain`]).
    pub(crate) fn stage<'a>(&'a self, skip: winograd::Skip<'a>) -> winograd::Stage<'a> {
        winograd::Stage {
            u: &self.wino,
            bias: &self.bias,
            cin: self.cin,
            cout: self.cout,
            skip,
            head: None,
            tail: None,
        }
    }

    /// The geometry of a fused chain of `convs` on an `h × w` input: `Some` when every one
    /// runs as Winograd there (the switch as it is) with padding 1, so each keeps the size.
    pub(crate) fn chain_geom(convs: &[&Conv2d], h: usize, w: usize) -> Option<winograd::Geom> {
        let allow = winograd::winograd_enabled();
        let ok = convs
            .iter()
            .all(|c| c.pad == 1 && c.winograd_geom_if(h, w, allow).is_some());
        if ok {
            winograd::Geom::new(h, w, 1)
        } else {
            None
        }
    }

    /// Scratch floats of the fused chain of `convs` (at most 6) on an `h × w` input, behind a
    /// head stage of `head_cout` channels when that is not 0 (0 when it would not run fused);
    /// with `side`, the first conv after the head reads the head's side output
    /// ([`winograd::Skip::Side`]); with `tail`, a tail stage follows them
    /// ([`winograd::ChainTail`]).
    pub(crate) fn chain_scratch_len(
        head_cout: usize,
        side: bool,
        tail: bool,
        convs: &[&Conv2d],
        h: usize,
        w: usize,
        threads: Threads,
    ) -> usize {
        let Some(g) = Self::chain_geom(convs, h, w) else {
            return 0;
        };
        let none = winograd::Skip::None;
        let mut stages = [winograd::Stage {
            u: &[],
            bias: &[],
            cin: 0,
            cout: 0,
            skip: none,
            head: None,
            tail: None,
        }; 8];
        let first = usize::from(head_cout > 0);
        stages[0].cout = head_cout;
        for (s, c) in stages[first..].iter_mut().zip(convs) {
            *s = c.stage(none);
        }
        if side && first == 1 {
            stages[1].skip = winograd::Skip::Side;
        }
        let mut n = (convs.len() + first).min(stages.len());
        if tail && n < stages.len() {
            // Sized as a plain stage: the scratch only counts channels (a ring for the stage
            // before it).
            stages[n].cin = stages[n - 1].cout;
            n += 1;
        }
        winograd::chain_scratch_len(&stages[..n], &g, winograd::slots(threads))
    }

    /// Multiplies the kernels execute for an `h × w` input on this CPU, with the Winograd
    /// switch as it is: Winograd layers count 36·cin·cout per 4×4 tile (the tiles of a row
    /// rounded up to 16), space-to-depth layers the non-zero taps of their phase kernels; the others
    /// [`Conv2d::macs`]. Transforms are not counted.
    pub fn executed_macs(&self, h: usize, w: usize) -> u64 {
        if let Some(g) = self.winograd_geom_if(h, w, winograd::winograd_enabled()) {
            return (g.tiles() * 36 * self.cin * self.cout) as u64;
        }
        if let (Some((hq, wq)), Some(inner)) = (self.s2d_geom(h, w), &self.s2d) {
            return inner.executed_macs(hq, wq);
        }
        if self.runs_wide(h, w) {
            let (ho, wo) = self.out_size(h, w).unwrap_or((0, 0));
            return (ho * wo * self.cout * self.taps.len()) as u64;
        }
        self.macs(h, w)
    }

    fn is_pointwise(&self) -> bool {
        self.k == 1 && self.stride == 1 && self.pad == 0
    }

    /// Few output channels, stride 1, no padding (the scorer's first and last layers): im2col
    /// would copy as many floats as the GEMM multiplies, so these run as direct row-axpy loops.
    fn is_direct(&self) -> bool {
        self.cout <= 8 && self.stride == 1 && self.pad == 0
    }

    /// Whether the direct row loops run this convolution for an `h × w` input: few output
    /// channels, where the AVX-512 kernel does not take it (8 output channels with outputs at
    /// least 32 wide go to the AVX-512 kernel: one pass of 8 channels × 32 pixels, with the
    /// bias and ReLU fused, ~2× the AVX2 loops on the scorer's first layer).
    fn runs_direct(&self, h: usize, w: usize) -> bool {
        self.is_direct() && !self.runs_wide(h, w)
    }

    /// Stride-1 convolutions with a multiple of 8 output channels on a CPU with AVX-512:
    /// a direct (implicit-GEMM) kernel on a zero-padded copy of the input. Reading input rows
    /// in place needs no im2col, and its 8-channel × 32-pixel register tile keeps both FMA
    /// ports busy (faer's GEMM reaches ~70 GFLOP/s on the 32-channel shapes, this ~100+).
    ///
    /// Pointwise convolutions (stride 1, or a strided 1×1 without padding, run on a subsampled
    /// copy of the input) use the same kernel with `k = 1`: faer's GEMM reaches only ~45 GFLOP/s
    /// on their short (`cin` = 32 or 64) reductions over strided pixel bands.
    fn is_wide(&self) -> bool {
        (self.stride == 1 || (self.k == 1 && self.pad == 0))
            && self.cout >= 8
            && self.cout.is_multiple_of(8)
            && has_avx512()
    }

    /// Stride-2 convolutions with kernels of 3 and more (the encoders' 7×7 input layer and the
    /// 3×3 of layer2.0) on a CPU with AVX-512: as stride-1 convolutions over the input's 2×2
    /// phases they run on the AVX-512 kernel (7×7: 4×4 taps over 4·cin channels, 1.31× the
    /// multiplies; 3×3: 2×2 taps, 1.78×), 2–3× faster than im2col + faer on the loaded VM for
    /// the 7×7, ~1.3–1.8× for the 3×3 (`encoder_layer_timing`).
    fn is_s2d(&self) -> bool {
        self.stride == 2
            && self.k >= 3
            && self.cout >= 16
            && self.cout.is_multiple_of(8)
            && has_avx512()
    }

    /// Size of the phase planes of an `h × w` input for [`Conv2d::is_s2d`] (output size plus
    /// `⌈k/2⌉ − 1`), when the AVX-512 kernel runs the inner convolution (output ≥ 32 wide).
    fn s2d_geom(&self, h: usize, w: usize) -> Option<(usize, usize)> {
        let inner = self.s2d.as_ref()?;
        let (ho, wo) = self.out_size(h, w)?;
        (wo >= 32).then_some((ho + inner.k - 1, wo + inner.k - 1))
    }

    /// 3×3 stride-1 convolutions the AVX-512 kernel would run, with ≥ 16 input and output
    /// channels: these can run as Winograd F(4×4, 3×3) (`winograd.rs`), 4× fewer multiplies.
    /// With 8 input channels (the scorer's second layer) the transforms outweigh the saving:
    /// the direct kernel ran it 1.4× faster (one thread, 478×638).
    fn is_winograd(&self) -> bool {
        self.is_wide() && self.k == 3 && self.cin >= 16 && self.cout >= 16
    }

    /// The Winograd geometry when this convolution runs as Winograd for an `h × w` input: it is
    /// eligible, `allow` (the switch [`winograd::set_winograd`]) is on and the output is not
    /// empty.
    fn winograd_geom_if(&self, h: usize, w: usize, allow: bool) -> Option<winograd::Geom> {
        if self.wino.is_empty() || !allow {
            return None;
        }
        winograd::Geom::new(h, w, self.pad)
    }

    /// Direct convolution without bias, register-blocked: a strip of output pixels of all
    /// (≤ 8) output channels stays in registers over the whole `cin·k·k` reduction.
    fn direct(&self, input: &[f32], h: usize, w: usize, out: &mut [f32], ho: usize, wo: usize) {
        assert!(input.len() >= self.cin * h * w && out.len() >= self.cout * ho * wo);
        #[cfg(target_arch = "x86_64")]
        if super::fastmath::simd() >= super::fastmath::Simd::Avx2 {
            // SAFETY: AVX2 and FMA are present (`simd` checks the CPU); the slice lengths were
            // asserted above and the kernels index only inside them.
            unsafe {
                match direct_lanes(self.cout) {
                    1 => direct::avx2::<1, 4>(self, input, h, w, out, ho, wo),
                    2 => direct::avx2::<2, 3>(self, input, h, w, out, ho, wo),
                    4 => direct::avx2::<4, 2>(self, input, h, w, out, ho, wo),
                    _ => direct::avx2::<8, 1>(self, input, h, w, out, ho, wo),
                }
            }
            return;
        }
        direct::scalar(self, input, h, w, out, ho, wo, 0, ho, 0);
    }

    /// The AVX-512 kernel over output rows, split between faer's threads by
    /// `faer::utils::thread::join_raw` (rayon inside faer; the pipeline spawns nothing). Writes
    /// `conv + bias` (and the ReLU when `relu`).
    #[allow(clippy::too_many_arguments)]
    fn wide(
        &self,
        padded: &[f32],
        hp: usize,
        wp: usize,
        out: &mut [f32],
        ho: usize,
        wo: usize,
        relu: bool,
        rowstats: Option<&mut [f32]>,
        threads: Threads,
    ) {
        assert!(padded.len() >= self.cin * hp * wp && out.len() >= self.cout * ho * wo && wo >= 32);
        assert!(hp >= ho + self.k - 1 && wp >= wo + self.k - 1);
        let out_ptr = SendPtr(out.as_mut_ptr());
        let stats_ptr = rowstats.map(|r| {
            assert!(r.len() >= 2 * self.cout * ho);
            SendPtr(r.as_mut_ptr())
        });
        // SAFETY: `is_wide` checked AVX-512F at construction; the asserts above bound every
        // index the kernel forms.
        unsafe {
            self.wide_rows(
                padded,
                hp,
                wp,
                out_ptr,
                stats_ptr,
                ho,
                wo,
                ho * wo,
                relu,
                threads,
            )
        };
    }

    /// The AVX-512 kernel over output rows `0..ho` into `out`, whose channels are `out_chan`
    /// floats apart (`ho·wo` for a whole plane), and the row sums behind `stats`; rows split
    /// over `threads`.
    ///
    /// # Safety
    /// As [`wide::avx512`]'s contract for every row range: AVX-512F present, every input row
    /// the kernel reads inside `padded` (its prefetches may point anywhere), `out` holding
    /// `(cout − 1)·out_chan + ho·wo` floats and `stats` (when given) `2·cout·ho`.
    #[allow(clippy::too_many_arguments)]
    unsafe fn wide_rows(
        &self,
        padded: &[f32],
        hp: usize,
        wp: usize,
        out: SendPtr,
        stats: Option<SendPtr>,
        ho: usize,
        wo: usize,
        out_chan: usize,
        relu: bool,
        threads: Threads,
    ) {
        let run = |y0: usize, y1: usize| {
            #[cfg(target_arch = "x86_64")]
            // SAFETY: the caller's contract; row ranges of different calls are disjoint, so
            // the writes through `out` and `stats` never overlap.
            unsafe {
                wide::avx512(
                    self,
                    padded,
                    hp,
                    wp,
                    out,
                    stats,
                    ho,
                    wo,
                    y0,
                    y1,
                    relu,
                    (out_chan, usize::MAX),
                )
            };
            #[cfg(not(target_arch = "x86_64"))]
            let _ = (y0, y1, relu, &out, &stats, padded, hp, wp, wo, out_chan);
        };
        par_rows(0, ho, threads.par(), &run);
    }

    /// Scratch (im2col) floats needed for an `h × w` input (0 for a pointwise conv) when run
    /// with `threads`.
    pub(crate) fn scratch_len(&self, h: usize, w: usize, threads: Threads) -> usize {
        self.scratch_len_if(h, w, threads, winograd::winograd_enabled())
    }

    /// [`Conv2d::scratch_len`] with the Winograd switch given.
    pub(crate) fn scratch_len_if(&self, h: usize, w: usize, threads: Threads, wino: bool) -> usize {
        if (self.is_pointwise() && !self.is_wide()) || self.runs_direct(h, w) {
            return 0;
        }
        if let Some(g) = self.winograd_geom_if(h, w, wino) {
            return winograd::scratch_len(self.cin, self.cout, &g, winograd::slots(threads));
        }
        if let (Some((hq, wq)), Some(inner)) = (self.s2d_geom(h, w), &self.s2d) {
            return 4 * self.cin * hq * wq + inner.scratch_len_if(hq, wq, threads, wino);
        }
        if self.is_wide() {
            let (ho, wo) = self.out_size(h, w).unwrap_or((0, 0));
            if self.stride > 1 {
                return self.cin * ho * wo + 2 * self.cout * ho;
            }
            return self.cin * (h + 2 * self.pad) * (w + 2 * self.pad) + 2 * self.cout * ho;
        }
        let (ho, wo) = self.out_size(h, w).unwrap_or((0, 0));
        let kk = self.cin * self.k * self.k;
        self.band_rows(kk, wo, ho) * wo * kk
    }

    fn band_rows(&self, kk: usize, wo: usize, ho: usize) -> usize {
        (TILE_FLOATS / (kk * wo).max(1)).clamp(1, ho.max(1))
    }

    /// Runs the convolution of `input` (`[cin][h][w]`) into `out` (`[cout][ho][wo]`).
    ///
    /// # Panics
    /// If `input`, `out` or `scratch` are shorter than the shapes require (the callers size them
    /// from [`Conv2d::out_size`] and [`Conv2d::scratch_len`]).
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn forward(
        &self,
        input: &[f32],
        h: usize,
        w: usize,
        out: &mut [f32],
        scratch: &mut [f32],
        epi: Epilogue,
        stats: &mut ChannelStats,
        threads: Threads,
    ) {
        self.forward_pre(input, h, w, None, out, scratch, epi, stats, threads)
    }

    /// Whether [`Conv2d::forward_pre`] can take an un-normalised input for an `h × w` input.
    pub(crate) fn fuses_input_norm(&self, h: usize, w: usize) -> bool {
        self.fuses_input_norm_if(h, w, winograd::winograd_enabled())
    }

    pub(crate) fn fuses_input_norm_if(&self, h: usize, w: usize, wino: bool) -> bool {
        self.winograd_geom_if(h, w, wino).is_some() || (self.stride == 1 && self.runs_wide(h, w))
    }

    /// Whether the AVX-512 kernel runs this convolution for an `h × w` input (not Winograd).
    fn runs_wide(&self, h: usize, w: usize) -> bool {
        self.is_wide() && self.out_size(h, w).is_some_and(|(_, wo)| wo >= 32)
    }

    /// [`Conv2d::forward`], where `pre = Some(stats)` means the input is a raw convolution output
    /// whose instance norm (from `stats`) and ReLU are applied while it is copied into the
    /// padded buffer, saving a pass over it.
    ///
    /// # Panics
    /// If `pre` is given but [`Conv2d::fuses_input_norm`] is false for this size.
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn forward_pre(
        &self,
        input: &[f32],
        h: usize,
        w: usize,
        pre: Option<&ChannelStats>,
        out: &mut [f32],
        scratch: &mut [f32],
        epi: Epilogue,
        stats: &mut ChannelStats,
        threads: Threads,
    ) {
        let wino = winograd::winograd_enabled();
        self.forward_if(input, h, w, pre, out, scratch, epi, stats, threads, wino)
    }

    /// [`Conv2d::forward_pre`] with the Winograd switch given (`wino`; tests and the per-layer
    /// timing run both paths side by side).
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn forward_if(
        &self,
        input: &[f32],
        h: usize,
        w: usize,
        pre: Option<&ChannelStats>,
        out: &mut [f32],
        scratch: &mut [f32],
        epi: Epilogue,
        stats: &mut ChannelStats,
        threads: Threads,
        wino: bool,
    ) {
        let (ho, wo) = self.out_size(h, w).expect("caller checked the input size");
        let plane = ho * wo;
        assert!(input.len() >= self.cin * h * w && out.len() >= self.cout * plane);
        assert!(
            pre.is_none() || self.fuses_input_norm_if(h, w, wino),
            "input norm fusion on a non-wide conv"
        );
        if epi == Epilogue::BiasStats {
            stats.reset(self.cout);
        }
        let kk = self.cin * self.k * self.k;
        if let Some(g) = self.winograd_geom_if(h, w, wino) {
            winograd::forward(
                &self.wino,
                &self.bias,
                self.cin,
                self.cout,
                input,
                &g,
                pre,
                out,
                scratch,
                epi == Epilogue::BiasRelu,
                (epi == Epilogue::BiasStats).then_some(stats),
                None,
                threads,
            );
            return;
        }
        if let (Some((hq, wq)), Some(inner)) = (self.s2d_geom(h, w), &self.s2d) {
            let (phases, rest) = scratch.split_at_mut(4 * self.cin * hq * wq);
            space_to_depth(input, self.cin, h, w, self.pad, hq, wq, phases);
            inner.forward_if(phases, hq, wq, None, out, rest, epi, stats, threads, wino);
            return;
        }
        if self.runs_direct(h, w) {
            self.direct(input, h, w, out, ho, wo);
            self.epilogue(out, plane, 0, plane, epi, stats);
            return;
        }
        if self.runs_wide(h, w) {
            let (hp, wp) = if self.stride > 1 {
                (ho, wo)
            } else {
                (h + 2 * self.pad, w + 2 * self.pad)
            };
            let (padded, rowstats) = scratch.split_at_mut(self.cin * hp * wp);
            let src: &[f32] = if self.stride > 1 {
                // A strided 1×1 without padding (`pre` is None: it does not fuse the norm).
                let s = self.stride;
                for c in 0..self.cin {
                    for oy in 0..ho {
                        let src = &input[(c * h + oy * s) * w..][..w];
                        let dst = &mut padded[(c * ho + oy) * wo..][..wo];
                        for (d, &v) in dst.iter_mut().zip(src.iter().step_by(s)) {
                            *d = v;
                        }
                    }
                }
                padded
            } else if self.pad == 0 && pre.is_none() {
                &input[..self.cin * h * w]
            } else {
                pad_planes(input, self.cin, h, w, self.pad, pre, padded);
                padded
            };
            let want_stats = epi == Epilogue::BiasStats;
            let rowstats = &mut rowstats[..2 * self.cout * ho];
            self.wide(
                src,
                hp,
                wp,
                out,
                ho,
                wo,
                epi == Epilogue::BiasRelu,
                want_stats.then_some(&mut *rowstats),
                threads,
            );
            if want_stats {
                stats.add_rows(rowstats, self.cout, ho);
            }
            return;
        }
        if self.is_pointwise() {
            // The input already is the GEMM's right-hand side; tile over pixels for the epilogue.
            let band = (TILE_FLOATS / self.cin.max(1)).clamp(1, plane.max(1));
            let mut p0 = 0;
            while p0 < plane {
                let n = band.min(plane - p0);
                gemm_rm(
                    &mut out[p0..],
                    plane,
                    &self.weight,
                    &input[p0..],
                    plane,
                    self.cout,
                    kk,
                    n,
                    threads,
                );
                self.epilogue(out, plane, p0, n, epi, stats);
                p0 += n;
            }
            return;
        }
        let rows = self.band_rows(kk, wo, ho);
        let mut oy0 = 0;
        while oy0 < ho {
            let nr = rows.min(ho - oy0);
            let n = nr * wo;
            let col = &mut scratch[..kk * n];
            self.im2col(input, h, w, wo, oy0, nr, col);
            gemm_rm(
                &mut out[oy0 * wo..],
                plane,
                &self.weight,
                col,
                n,
                self.cout,
                kk,
                n,
                threads,
            );
            self.epilogue(out, plane, oy0 * wo, n, epi, stats);
            oy0 += nr;
        }
    }

    /// Fills `col[(c·k + ky)·k + kx][(oy − oy0)·wo + ox]` for output rows `oy0 .. oy0 + nr`.
    #[allow(clippy::too_many_arguments)]
    fn im2col(
        &self,
        input: &[f32],
        h: usize,
        w: usize,
        wo: usize,
        oy0: usize,
        nr: usize,
        col: &mut [f32],
    ) {
        let (k, s, p) = (self.k, self.stride, self.pad as isize);
        let n = nr * wo;
        for c in 0..self.cin {
            let src = &input[c * h * w..(c + 1) * h * w];
            for ky in 0..k {
                for kx in 0..k {
                    let row = &mut col[((c * k + ky) * k + kx) * n..][..n];
                    // Valid output columns: 0 ≤ ox·s − p + kx < w.
                    let off = kx as isize - p;
                    let ox_lo = if off >= 0 {
                        0
                    } else {
                        ((-off) as usize).div_ceil(s)
                    };
                    let ox_hi = if (w as isize) - off <= 0 {
                        0
                    } else {
                        (((w as isize - off) as usize).div_ceil(s)).min(wo)
                    };
                    for r in 0..nr {
                        let dst = &mut row[r * wo..(r + 1) * wo];
                        let iy = ((oy0 + r) * s) as isize - p + ky as isize;
                        if iy < 0 || iy >= h as isize || ox_lo >= ox_hi {
                            dst.fill(0.0);
                            continue;
                        }
                        let line = &src[iy as usize * w..(iy as usize + 1) * w];
                        dst[..ox_lo].fill(0.0);
                        dst[ox_hi..].fill(0.0);
                        let ix0 = (ox_lo * s) as isize + off;
                        if s == 1 {
                            let a = ix0 as usize;
                            dst[ox_lo..ox_hi].copy_from_slice(&line[a..a + (ox_hi - ox_lo)]);
                        } else {
                            for (j, d) in dst[ox_lo..ox_hi].iter_mut().enumerate() {
                                *d = line[ix0 as usize + j * s];
                            }
                        }
                    }
                }
            }
        }
    }

    fn epilogue(
        &self,
        out: &mut [f32],
        plane: usize,
        p0: usize,
        n: usize,
        epi: Epilogue,
        stats: &mut ChannelStats,
    ) {
        for o in 0..self.cout {
            let b = self.bias[o];
            let seg = &mut out[o * plane + p0..o * plane + p0 + n];
            match epi {
                Epilogue::Bias => seg.iter_mut().for_each(|v| *v += b),
                Epilogue::BiasRelu => seg.iter_mut().for_each(|v| *v = (*v + b).max(0.0)),
                Epilogue::BiasStats => {
                    // 16 f32 partial sums per tile (one vector: a single running sum would be
                    // one serial chain of adds), folded into f64 (exact enough for tiles of up
                    // to ~10⁵ values of O(1)).
                    let (mut cs, mut cq) = ([0.0f32; 16], [0.0f32; 16]);
                    let mut chunks = seg.chunks_exact_mut(16);
                    for chunk in &mut chunks {
                        for l in 0..16 {
                            let v = chunk[l] + b;
                            chunk[l] = v;
                            cs[l] += v;
                            cq[l] += v * v;
                        }
                    }
                    let (mut s, mut q) = (0.0f64, 0.0f64);
                    for v in chunks.into_remainder() {
                        *v += b;
                        s += *v as f64;
                        q += *v as f64 * *v as f64;
                    }
                    s += cs.iter().map(|&v| v as f64).sum::<f64>();
                    q += cq.iter().map(|&v| v as f64).sum::<f64>();
                    stats.sum[o] += s;
                    stats.sumsq[o] += q;
                }
            }
        }
    }
}

mod direct {
    use super::{Conv2d, direct_lanes};

    /// Plain loops for pixels `x0..` of rows `y0..y1` (tails and non-x86 CPUs).
    #[allow(clippy::too_many_arguments)]
    pub(super) fn scalar(
        conv: &Conv2d,
        input: &[f32],
        h: usize,
        w: usize,
        out: &mut [f32],
        ho: usize,
        wo: usize,
        y0: usize,
        y1: usize,
        x0: usize,
    ) {
        let (k, cin, lanes) = (conv.k, conv.cin, direct_lanes(conv.cout));
        for o in 0..conv.cout {
            for oy in y0..y1 {
                for ox in x0..wo {
                    let mut acc = 0.0f32;
                    let mut t = 0;
                    for c in 0..cin {
                        for ky in 0..k {
                            let row = &input[(c * h + oy + ky) * w + ox..][..k];
                            for &x in row {
                                acc = x.mul_add(conv.packed[t * lanes + o], acc);
                                t += 1;
                            }
                        }
                    }
                    out[(o * ho + oy) * wo + ox] = acc;
                }
            }
        }
    }

    /// AVX2 kernel: `CO` output-channel lanes × `V` vectors of 8 pixels held in registers.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    pub(super) unsafe fn avx2<const CO: usize, const V: usize>(
        conv: &Conv2d,
        input: &[f32],
        h: usize,
        w: usize,
        out: &mut [f32],
        ho: usize,
        wo: usize,
    ) {
        use std::arch::x86_64::*;
        let (k, cin) = (conv.k, conv.cin);
        let xw = 8 * V;
        // The last strip is shifted left to end at `wo` (recomputing a few pixels, identically)
        // so only images narrower than one strip need the scalar loop.
        let full = if wo >= xw { wo } else { 0 };
        let wp = conv.packed.as_ptr();
        for oy in 0..ho {
            let mut x0 = 0;
            while x0 < full {
                x0 = x0.min(wo - xw);
                let mut acc = [[_mm256_setzero_ps(); V]; CO];
                let mut t = 0;
                for c in 0..cin {
                    for ky in 0..k {
                        // SAFETY: row (c, oy + ky) of the input, pixels x0 .. x0 + xw + k − 1
                        // ≤ wo + k − 1 = w: inside the asserted input slice.
                        let row = unsafe { input.as_ptr().add((c * h + oy + ky) * w + x0) };
                        for kx in 0..k {
                            // No closures here: they would not inherit `target_feature` and the
                            // intrinsics would become calls.
                            let mut xs = [_mm256_setzero_ps(); V];
                            for (v, x) in xs.iter_mut().enumerate() {
                                // SAFETY: as above.
                                *x = unsafe { _mm256_loadu_ps(row.add(kx + 8 * v)) };
                            }
                            for (o, a) in acc.iter_mut().enumerate() {
                                // SAFETY: t < cin·k·k and o < CO = lanes: inside `packed`.
                                let wv = unsafe { _mm256_broadcast_ss(&*wp.add(t * CO + o)) };
                                for v in 0..V {
                                    a[v] = _mm256_fmadd_ps(xs[v], wv, a[v]);
                                }
                            }
                            t += 1;
                        }
                    }
                }
                for (o, a) in acc.iter().enumerate().take(conv.cout) {
                    for (v, av) in a.iter().enumerate() {
                        // SAFETY: output row (o, oy), pixels x0 + 8v .. + 8 ≤ full ≤ wo.
                        unsafe {
                            _mm256_storeu_ps(
                                out.as_mut_ptr().add((o * ho + oy) * wo + x0 + 8 * v),
                                *av,
                            )
                        };
                    }
                }
                x0 += xw;
            }
            if full < wo {
                scalar(conv, input, h, w, out, ho, wo, oy, oy + 1, full);
            }
        }
    }
}

fn has_avx512() -> bool {
    super::fastmath::simd() >= super::fastmath::Simd::Avx512
}

/// A stride-2 convolution by space to depth as the head of a fused Winograd chain
/// ([`Conv2d::s2d_head`]): its phase planes are copied, and it computes output tile rows on
/// demand with the AVX-512 kernel.
pub(crate) struct S2dHead<'a> {
    inner: &'a Conv2d,
    phases: &'a [f32],
    hq: usize,
    wq: usize,
    ho: usize,
    wo: usize,
    relu: bool,
    /// The outer convolution's padding.
    pad: usize,
    /// The shortcut computed with each tile row as the side output ([`S2dHead::set_side`]).
    side: Option<&'a Conv2d>,
}

impl<'a> S2dHead<'a> {
    /// Output channels.
    pub(crate) fn cout(&self) -> usize {
        self.inner.cout
    }

    /// Runs `conv`, a strided 1×1 convolution without padding on the same input (a residual
    /// block's shortcut), into `out` (`[cout][ho][wo]`, bias only) straight from the head's
    /// phase planes: its input pixels `(2y, 2x)` are phase `(pad, pad)` of the padded input,
    /// so no subsampled copy is made. Returns false (and does nothing) when it does not apply:
    /// another geometry, or the AVX-512 kernel does not run `conv`.
    /// With `stats` (and `scratch` of `2·cout·ho` floats for the row sums), the output's
    /// per-channel sums for an instance norm are gathered too.
    pub(crate) fn shortcut(
        &self,
        conv: &Conv2d,
        out: &mut [f32],
        stats: Option<(&mut ChannelStats, &mut [f32])>,
        threads: Threads,
    ) -> bool {
        let fits = self.shortcut_fits(conv)
            && out.len() >= conv.cout * self.ho * self.wo
            && stats
                .as_ref()
                .is_none_or(|(_, r)| r.len() >= 2 * conv.cout * self.ho);
        if !fits {
            return false;
        }
        let (hq, wq, ho, wo) = (self.hq, self.wq, self.ho, self.wo);
        let phases = self.shortcut_input();
        assert!(phases.len() >= ((conv.cin - 1) * 4 * hq + ho) * wq && wq >= wo && hq > ho);
        let out_ptr = SendPtr(out.as_mut_ptr());
        let (stats, rows) = match stats {
            Some((st, r)) => (Some(st), Some(SendPtr(r.as_mut_ptr()))),
            None => (None, None),
        };
        // SAFETY: `is_wide` checked AVX-512F; the kernel reads rows c·4hq + oy (oy < ho, and
        // its prefetch row oy + 1 < hq) of `wq` floats, inside `phases` (asserted); `out` and
        // the row sums are sized (checked in `fits`).
        unsafe {
            conv.wide_rows(
                phases,
                4 * hq,
                wq,
                out_ptr,
                rows,
                ho,
                wo,
                ho * wo,
                false,
                threads,
            )
        };
        if let (Some(st), Some(r)) = (stats, rows) {
            st.reset(conv.cout);
            // SAFETY: the [2][cout][ho] row sums written above (length checked).
            let r = unsafe { std::slice::from_raw_parts(r.0.cast_const(), 2 * conv.cout * ho) };
            st.add_rows(r, conv.cout, ho);
        }
        true
    }

    /// Whether [`S2dHead::shortcut`] can run `conv` from the phases.
    fn shortcut_fits(&self, conv: &Conv2d) -> bool {
        conv.k == 1
            && conv.stride == 2
            && conv.pad == 0
            && conv.is_wide()
            && self.pad <= 1
            && 4 * conv.cin == self.inner.cin
            && self.wo >= 32
    }

    /// The shortcut's input rows: phase `(pad, pad)` of every channel (plane `4c + 3·pad`), as
    /// "rows" of `4·hq` per channel, so that the kernel's channel step is 4 planes.
    fn shortcut_input(&self) -> &[f32] {
        &self.phases[3 * self.pad * self.hq * self.wq..]
    }

    /// Makes `conv` (a strided 1×1 shortcut, as [`S2dHead::shortcut`] runs it) the head's side
    /// output in a fused chain ([`winograd::Skip::Side`]): its rows are computed with the head's
    /// own, so they are read from a row ring while in cache instead of from a whole plane.
    /// Returns false (and changes nothing) where `shortcut` would not apply.
    pub(crate) fn set_side(&mut self, conv: &'a Conv2d) -> bool {
        let fits = self.shortcut_fits(conv);
        if fits {
            self.side = Some(conv);
        }
        fits
    }

    /// The head's convolution over its whole output plane (`[cout][ho][wo]`), as
    /// [`Conv2d::forward`] would run it after its space-to-depth copy (`epi` and `stats` as
    /// there; `scratch` as the inner convolution needs).
    pub(crate) fn forward_plane(
        &self,
        out: &mut [f32],
        scratch: &mut [f32],
        epi: Epilogue,
        stats: &mut ChannelStats,
        threads: Threads,
    ) {
        let wino = winograd::winograd_enabled();
        self.inner.forward_if(
            self.phases,
            self.hq,
            self.wq,
            None,
            out,
            scratch,
            epi,
            stats,
            threads,
            wino,
        );
    }
}

impl winograd::ChainHead for S2dHead<'_> {
    unsafe fn tile_row(&self, t: usize, out: *mut f32, side: *mut f32, chan: usize, ring: usize) {
        let (y0, y1) = ((4 * t).min(self.ho), (4 * t + 4).min(self.ho));
        #[cfg(target_arch = "x86_64")]
        // SAFETY: the inner convolution runs wide (checked by `s2d_head`: AVX-512F, wo ≥ 32),
        // the phases hold `cin·hq·wq` floats with hq, wq = output + k − 1; the caller's
        // contract gives `out` (and `side`, when not null) the rows `y0..y1` at this layout.
        // The side convolution passed `shortcut_fits` (AVX-512F, 1×1, 4·cin phase channels),
        // so it reads rows c·4hq + y (y < ho < hq) of `wq ≥ wo` floats inside the phases.
        unsafe {
            wide::avx512(
                self.inner,
                self.phases,
                self.hq,
                self.wq,
                SendPtr(out),
                None,
                self.ho,
                self.wo,
                y0,
                y1,
                self.relu,
                (chan, ring),
            );
            if let (Some(conv), false) = (self.side, side.is_null()) {
                wide::avx512(
                    conv,
                    self.shortcut_input(),
                    4 * self.hq,
                    self.wq,
                    SendPtr(side),
                    None,
                    self.ho,
                    self.wo,
                    y0,
                    y1,
                    false,
                    (chan, ring),
                );
            }
        };
        #[cfg(not(target_arch = "x86_64"))]
        let _ = (y0, y1, out, side, chan, ring);
    }

    fn side_cout(&self) -> usize {
        self.side.map_or(0, |c| c.cout)
    }
}

/// A pointwise convolution (the encoders' output layer) as the last stage of a fused chain: it
/// computes its output tile rows from the previous stage's row ring with the AVX-512 kernel, so
/// that stage's output never becomes a plane.
pub(crate) struct PointwiseTail<'a> {
    conv: &'a Conv2d,
    h: usize,
    w: usize,
}

impl<'a> PointwiseTail<'a> {
    /// `conv` as a chain's tail on an `h × w` plane; `None` when the AVX-512 kernel would not
    /// run it there (not a stride-1 1×1 without padding, or narrower than 32).
    pub(crate) fn new(conv: &'a Conv2d, h: usize, w: usize) -> Option<PointwiseTail<'a>> {
        (conv.is_pointwise() && conv.is_wide() && w >= 32 && h > 0).then_some(PointwiseTail {
            conv,
            h,
            w,
        })
    }

    /// Output channels.
    pub(crate) fn cout(&self) -> usize {
        self.conv.cout
    }
}

impl winograd::ChainTail for PointwiseTail<'_> {
    unsafe fn tile_row(
        &self,
        t: usize,
        input: *const f32,
        chan: usize,
        ring: usize,
        out: *mut f32,
    ) {
        let (y0, y1) = ((4 * t).min(self.h), (4 * t + 4).min(self.h));
        if y0 == y1 {
            return;
        }
        // The ring holds whole tile rows (`ring` a multiple of 4), so rows y0 .. y1 lie in one
        // piece from ring row y0 mod ring: seen from there they are rows 0 .. y1 − y0 of
        // "planes" of `chan / w` rows.
        debug_assert!(ring.is_multiple_of(4) && chan.is_multiple_of(self.w));
        let (w, n) = (self.w, y1 - y0);
        #[cfg(target_arch = "x86_64")]
        // SAFETY: `new` checked that the AVX-512 kernel runs `conv` (1×1, AVX-512F, w ≥ 32);
        // the caller's contract gives the input rows at this layout (so `cin` channels of
        // `chan` floats from the ring's start, read here from row y0 mod ring on) and the
        // output plane, whose rows y0 .. y1 this call alone writes. With k = 1 the kernel reads
        // rows c·(chan/w) + y (y < n) of w floats from `rows`: all inside it (its prefetches
        // may point past it and have no effect).
        unsafe {
            let from = (y0 % ring) * w;
            let rows =
                std::slice::from_raw_parts(input.add(from), (self.conv.cin - 1) * chan + n * w);
            wide::avx512(
                self.conv,
                rows,
                chan / w,
                w,
                SendPtr(out.add(y0 * w)),
                None,
                n,
                w,
                0,
                n,
                false,
                (self.h * w, usize::MAX),
            );
        }
        #[cfg(not(target_arch = "x86_64"))]
        let _ = (input, chan, out, w, n);
    }
}

/// A raw output pointer shared by the row-parallel kernel calls (each writes disjoint rows).
#[derive(Copy, Clone)]
struct SendPtr(*mut f32);
// SAFETY: only used to write disjoint row ranges of one output buffer from `par_rows`.
unsafe impl Send for SendPtr {}
// SAFETY: as above.
unsafe impl Sync for SendPtr {}

/// Splits `y0..y1` in halves while faer's parallelism has more than one thread.
fn par_rows(y0: usize, y1: usize, par: faer::Par, f: &(dyn Fn(usize, usize) + Sync)) {
    if faer::utils::thread::parallelism_degree(par) <= 1 || y1 - y0 < 2 {
        f(y0, y1);
        return;
    }
    let mid = (y0 + y1) / 2;
    faer::utils::thread::join_raw(
        |p| par_rows(y0, mid, p, f),
        |p| par_rows(mid, y1, p, f),
        par,
    );
}

/// The 2×2 phases of the `p`-padded input `[c][h][w]`: plane `c·4 + 2a + b` of `[4c][hq][wq]`
/// holds padded pixel `(2y + a, 2x + b)` at `(y, x)` (zero outside the input).
#[allow(clippy::too_many_arguments)]
fn space_to_depth(
    input: &[f32],
    c: usize,
    h: usize,
    w: usize,
    p: usize,
    hq: usize,
    wq: usize,
    out: &mut [f32],
) {
    // Output columns x whose input columns 2x − p and 2x + 1 − p are both inside the input.
    let x_lo = p.div_ceil(2).min(wq);
    let x_hi = ((w + p) / 2).clamp(x_lo, wq);
    for ch in 0..c {
        for a in 0..2 {
            for y in 0..hq {
                let (d0, d1) =
                    out[((ch * 4 + 2 * a) * hq + y) * wq..][..(hq + 1) * wq].split_at_mut(hq * wq);
                let (d0, d1) = (&mut d0[..wq], &mut d1[..wq]);
                let iy = (2 * y + a) as isize - p as isize;
                if iy < 0 || iy >= h as isize {
                    d0.fill(0.0);
                    d1.fill(0.0);
                    continue;
                }
                let src = &input[(ch * h + iy as usize) * w..][..w];
                let at = |ix: isize| {
                    if ix >= 0 && ix < w as isize {
                        src[ix as usize]
                    } else {
                        0.0
                    }
                };
                for x in (0..x_lo).chain(x_hi..wq) {
                    d0[x] = at((2 * x) as isize - p as isize);
                    d1[x] = at((2 * x + 1) as isize - p as isize);
                }
                if x_hi > x_lo {
                    let pairs = &src[2 * x_lo - p..2 * x_hi - p];
                    for ((e, o), pr) in d0[x_lo..x_hi]
                        .iter_mut()
                        .zip(&mut d1[x_lo..x_hi])
                        .zip(pairs.chunks_exact(2))
                    {
                        *e = pr[0];
                        *o = pr[1];
                    }
                }
            }
        }
    }
}

/// Copies `[c][h][w]` into `[c][h+2p][w+2p]` with a zero border; with `pre`, each value is
/// instance-normalised (stats of its channel) and passed through a ReLU on the way.
fn pad_planes(
    input: &[f32],
    c: usize,
    h: usize,
    w: usize,
    p: usize,
    pre: Option<&ChannelStats>,
    out: &mut [f32],
) {
    let (hp, wp) = (h + 2 * p, w + 2 * p);
    let plane = (h * w) as f64;
    for ch in 0..c {
        let dst = &mut out[ch * hp * wp..(ch + 1) * hp * wp];
        dst[..p * wp].fill(0.0);
        dst[(p + h) * wp..].fill(0.0);
        let (mean, rstd) = match pre {
            Some(st) => {
                let mean = st.sum[ch] / plane;
                let var = (st.sumsq[ch] / plane - mean * mean).max(0.0);
                (mean as f32, (1.0 / (var + 1e-5).sqrt()) as f32)
            }
            None => (0.0, 1.0),
        };
        for y in 0..h {
            let row = &mut dst[(y + p) * wp..(y + p + 1) * wp];
            row[..p].fill(0.0);
            row[p + w..].fill(0.0);
            let src = &input[(ch * h + y) * w..(ch * h + y + 1) * w];
            if pre.is_some() {
                for (d, &v) in row[p..p + w].iter_mut().zip(src) {
                    *d = ((v - mean) * rstd).max(0.0);
                }
            } else {
                row[p..p + w].copy_from_slice(src);
            }
        }
    }
}

mod wide {
    use super::{Conv2d, SendPtr};

    /// 8 output channels × 32 pixels (two zmm per channel) accumulate over `cin·k·k` taps read
    /// straight from the padded input rows. Strips of 32 pixels; the last strip is shifted left
    /// to end at `wo` (recomputing a few pixels identically).
    ///
    /// # Safety
    /// AVX-512F must be available; `padded` holds `cin·hp·wp` floats with `hp ≥ ho + k − 1`,
    /// `wp ≥ wo + k − 1`; `out` holds rows `y0..y1` of every channel at
    /// `c·out_chan + (y mod out_ring)·wo` (a whole plane: `out_chan = ho·wo`); `wo ≥ 32`;
    /// `y1 ≤ ho`.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f")]
    #[allow(clippy::too_many_arguments)]
    pub(super) unsafe fn avx512(
        conv: &Conv2d,
        padded: &[f32],
        hp: usize,
        wp: usize,
        out: SendPtr,
        rowstats: Option<SendPtr>,
        ho: usize,
        wo: usize,
        y0: usize,
        y1: usize,
        relu: bool,
        (out_chan, out_ring): (usize, usize),
    ) {
        use std::arch::x86_64::*;
        let kk = conv.taps.len();
        let inp = padded.as_ptr();
        let zero = _mm512_setzero_ps();
        // With a kernel wider than 1, each tap also asks L1 for its rows' next strip: the taps
        // read `cin·k` short row pieces per strip, too many streams for the hardware prefetcher
        // (the stride-2 3×3 by space to depth reads 128 phase channels).
        let ahead = conv.k > 1;
        // Rows outermost: the `cin·k` input rows of one output row (≤ ~130 KB) stay in L2
        // while all channel passes read them.
        for oy in y0..y1 {
            // The next output row's new input row of every channel, towards L2: with many
            // channels (the 128 phase channels of a stride-2 3×3) these are too many short
            // streams for the hardware prefetcher.
            if oy + conv.k < hp {
                for c in 0..conv.cin {
                    let row = (c * hp + oy + conv.k) * wp;
                    for x in (0..wp).step_by(16) {
                        // A prefetch has no other effect, and wrapping arithmetic makes any
                        // address defined (a band of a plane ends before its last row).
                        _mm_prefetch::<_MM_HINT_T1>(inp.wrapping_add(row + x).cast());
                    }
                }
            }
            for pass in 0..conv.cout / 8 {
                let wts = conv.packed8[pass * kk * 8..(pass + 1) * kk * 8].as_ptr();
                let bias = &conv.bias[pass * 8..pass * 8 + 8];
                let (mut rsum, mut rsq) = ([0.0f32; 8], [0.0f32; 8]);
                let mut x0 = 0;
                while x0 < wo {
                    // A shifted last strip repeats `dup` pixels; the stats must not count them.
                    let dup = x0 - x0.min(wo - 32);
                    x0 -= dup;
                    let keep_a: __mmask16 = if dup >= 16 { 0 } else { !0u16 << dup };
                    let keep_b: __mmask16 = if dup <= 16 { !0 } else { !0u16 << (dup - 16) };
                    let mut acc = [[zero; 2]; 8];
                    for (t, &(c, ky, kx)) in conv.taps.iter().enumerate() {
                        let (c, ky, kx) = (c as usize, ky as usize, kx as usize);
                        // SAFETY: row c·hp + oy + ky < cin·hp; columns x0 + kx .. x0 + kx + 32
                        // ≤ wo + k − 1 ≤ wp (caller's contract).
                        let (a, b) = unsafe {
                            let px = inp.add((c * hp + oy + ky) * wp + x0 + kx);
                            if ahead {
                                // A prefetch has no other effect; wrapping arithmetic keeps
                                // the address defined past the row's end.
                                _mm_prefetch::<_MM_HINT_T0>(px.wrapping_add(32).cast());
                                _mm_prefetch::<_MM_HINT_T0>(px.wrapping_add(48).cast());
                            }
                            (_mm512_loadu_ps(px), _mm512_loadu_ps(px.add(16)))
                        };
                        for (o, ac) in acc.iter_mut().enumerate() {
                            // SAFETY: t < taps, o < 8: inside this pass's packed weights.
                            let wv = _mm512_set1_ps(unsafe { *wts.add(t * 8 + o) });
                            ac[0] = _mm512_fmadd_ps(a, wv, ac[0]);
                            ac[1] = _mm512_fmadd_ps(b, wv, ac[1]);
                        }
                    }
                    for (o, ac) in acc.iter().enumerate() {
                        let bv = _mm512_set1_ps(bias[o]);
                        let (mut a, mut b) = (_mm512_add_ps(ac[0], bv), _mm512_add_ps(ac[1], bv));
                        if relu {
                            a = _mm512_max_ps(a, zero);
                            b = _mm512_max_ps(b, zero);
                        }
                        if rowstats.is_some() {
                            let (ma, mb) = (
                                _mm512_maskz_mov_ps(keep_a, a),
                                _mm512_maskz_mov_ps(keep_b, b),
                            );
                            rsum[o] += _mm512_reduce_add_ps(_mm512_add_ps(ma, mb));
                            rsq[o] += _mm512_reduce_add_ps(_mm512_fmadd_ps(
                                ma,
                                ma,
                                _mm512_mul_ps(mb, mb),
                            ));
                        }
                        // SAFETY: channel pass·8 + o < cout, row oy < ho, pixels x0 .. x0 + 32 ≤ wo.
                        unsafe {
                            let dst = out
                                .0
                                .add((pass * 8 + o) * out_chan + (oy % out_ring) * wo + x0);
                            _mm512_storeu_ps(dst, a);
                            _mm512_storeu_ps(dst.add(16), b);
                        }
                    }
                    x0 += 32;
                }
                if let Some(st) = rowstats {
                    for o in 0..8 {
                        let ch = pass * 8 + o;
                        // SAFETY: `rowstats` holds [2][cout][ho]; (ch, oy) is written by this
                        // call only (row ranges are disjoint).
                        unsafe {
                            *st.0.add(ch * ho + oy) = rsum[o];
                            *st.0.add((conv.cout + ch) * ho + oy) = rsq[o];
                        }
                    }
                }
            }
        }
    }
}

/// PyTorch `InstanceNorm2d` (no affine, eps 1e-5, biased variance) from gathered stats, then an
/// optional ReLU, in place over `[c][plane]`.
pub(crate) fn instance_norm_apply(x: &mut [f32], plane: usize, stats: &ChannelStats, relu: bool) {
    for (o, seg) in x.chunks_mut(plane).take(stats.sum.len()).enumerate() {
        let mean = stats.sum[o] / plane as f64;
        let var = (stats.sumsq[o] / plane as f64 - mean * mean).max(0.0);
        let rstd = (1.0 / (var + 1e-5).sqrt()) as f32;
        let mean = mean as f32;
        if relu {
            seg.iter_mut()
                .for_each(|v| *v = ((*v - mean) * rstd).max(0.0));
        } else {
            seg.iter_mut().for_each(|v| *v = (*v - mean) * rstd);
        }
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// Direct convolution, the obvious way, for checking the GEMM path.
    pub(crate) fn naive(conv: &Conv2d, x: &[f32], h: usize, w: usize) -> Vec<f32> {
        let (ho, wo) = conv.out_size(h, w).unwrap();
        let mut y = vec![0.0f32; conv.cout * ho * wo];
        for o in 0..conv.cout {
            for oy in 0..ho {
                for ox in 0..wo {
                    let mut acc = conv.bias[o] as f64;
                    for c in 0..conv.cin {
                        for ky in 0..conv.k {
                            for kx in 0..conv.k {
                                let iy = (oy * conv.stride + ky) as isize - conv.pad as isize;
                                let ix = (ox * conv.stride + kx) as isize - conv.pad as isize;
                                if iy >= 0 && ix >= 0 && (iy as usize) < h && (ix as usize) < w {
                                    acc += conv.weight
                                        [((o * conv.cin + c) * conv.k + ky) * conv.k + kx]
                                        as f64
                                        * x[(c * h + iy as usize) * w + ix as usize] as f64;
                                }
                            }
                        }
                    }
                    y[(o * ho + oy) * wo + ox] = acc as f32;
                }
            }
        }
        y
    }

    #[test]
    fn fused_input_norm_equals_norm_then_conv() {
        let (h, w) = (11, 70);
        let first = random_conv(16, 3, 3, 1, 1, 5);
        let second = random_conv(16, 16, 3, 1, 1, 6);
        assert!(second.fuses_input_norm(h, w) || !has_avx512());
        let x: Vec<f32> = (0..3 * h * w)
            .map(|i| ((i * 13) % 29) as f32 / 7.0 - 2.0)
            .collect();
        let mut y = vec![0.0; 16 * h * w];
        let mut scratch = vec![
            0.0;
            first
                .scratch_len(h, w, Threads::All)
                .max(second.scratch_len(h, w, Threads::All))
                .max(1)
        ];
        let (mut s1, mut s2) = (ChannelStats::default(), ChannelStats::default());
        first.forward(
            &x,
            h,
            w,
            &mut y,
            &mut scratch,
            Epilogue::BiasStats,
            &mut s1,
            Threads::All,
        );
        let mut z_ref = vec![0.0; 16 * h * w];
        let mut yn = y.clone();
        instance_norm_apply(&mut yn, h * w, &s1, true);
        second.forward(
            &yn,
            h,
            w,
            &mut z_ref,
            &mut scratch,
            Epilogue::Bias,
            &mut s2,
            Threads::All,
        );
        if second.fuses_input_norm(h, w) {
            let mut z = vec![0.0; 16 * h * w];
            second.forward_pre(
                &y,
                h,
                w,
                Some(&s1),
                &mut z,
                &mut scratch,
                Epilogue::Bias,
                &mut s2,
                Threads::All,
            );
            for (a, b) in z.iter().zip(&z_ref) {
                assert!((a - b).abs() < 1e-4 * b.abs().max(1.0), "{a} vs {b}");
            }
        }
    }

    pub(crate) fn random_conv(
        cout: usize,
        cin: usize,
        k: usize,
        stride: usize,
        pad: usize,
        seed: u32,
    ) -> Conv2d {
        let mut s = seed;
        let mut r = move || {
            s = s.wrapping_mul(1664525).wrapping_add(1013904223);
            (s >> 8) as f32 / (1u32 << 24) as f32 - 0.5
        };
        let weight = (0..cout * cin * k * k).map(|_| r()).collect();
        let bias = (0..cout).map(|_| r()).collect();
        Conv2d::new(cout, cin, k, stride, pad, weight, bias)
    }

    #[test]
    fn gemm_conv_matches_direct_conv() {
        for &(cout, cin, k, s, p, h, w) in &[
            (8, 5, 7, 2, 3, 19, 23),
            // Space to depth (stride 2, k ≥ 5, ≥ 32 output columns), odd and even sizes.
            (32, 5, 7, 2, 3, 21, 77),
            (16, 5, 7, 2, 3, 20, 66),
            (16, 3, 5, 2, 2, 15, 70),
            (32, 16, 3, 2, 1, 13, 70),
            // The AVX-512 kernel on 1×1s, stride 1 and 2, with a shifted last strip.
            (32, 16, 1, 1, 0, 9, 45),
            (16, 8, 1, 2, 0, 10, 90),
            (6, 4, 3, 1, 1, 17, 30),
            (6, 4, 3, 2, 1, 17, 30),
            (5, 4, 1, 2, 0, 9, 11),
            (5, 4, 1, 1, 0, 9, 11),
            (3, 2, 3, 1, 0, 9, 12),
            (1, 6, 3, 1, 0, 7, 45),
            (8, 5, 3, 1, 0, 10, 41),
            // The scorer's first layer (8 outputs, valid) on the AVX-512 kernel, shifted strip.
            (8, 5, 3, 1, 0, 9, 70),
            (2, 3, 3, 1, 0, 5, 30),
            (16, 8, 3, 1, 0, 12, 45),
            (32, 16, 3, 1, 1, 9, 40),
            (24, 5, 3, 1, 1, 6, 33),
        ] {
            let conv = random_conv(cout, cin, k, s, p, 7 + k as u32);
            let x: Vec<f32> = (0..cin * h * w)
                .map(|i| ((i * 7919) % 101) as f32 / 50.0 - 1.0)
                .collect();
            let (ho, wo) = conv.out_size(h, w).unwrap();
            let mut y = vec![0.0; cout * ho * wo];
            let mut scratch = vec![0.0; conv.scratch_len(h, w, Threads::All)];
            let mut st = ChannelStats::default();
            conv.forward(
                &x,
                h,
                w,
                &mut y,
                &mut scratch,
                Epilogue::BiasStats,
                &mut st,
                Threads::All,
            );
            let r = naive(&conv, &x, h, w);
            for (a, b) in y.iter().zip(&r) {
                assert!((a - b).abs() < 1e-4, "{a} vs {b} for k{k} s{s} p{p}");
            }
            for o in 0..cout {
                let seg = &r[o * ho * wo..(o + 1) * ho * wo];
                let s0: f64 = seg.iter().map(|&v| v as f64).sum();
                let q0: f64 = seg.iter().map(|&v| v as f64 * v as f64).sum();
                assert!(
                    (st.sum[o] - s0).abs() < 1e-3,
                    "sum of channel {o}, k{k} s{s} p{p}"
                );
                assert!(
                    (st.sumsq[o] - q0).abs() < 1e-3 * q0.max(1.0),
                    "sumsq of channel {o}"
                );
            }
        }
    }
}
