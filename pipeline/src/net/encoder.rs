//! `BasicEncoder4Evs` (fnet / inet) and the patch `Scorer` (spec/network.md §2, §3).

use super::buf::AlignedBuf;
use super::conv::{ChannelStats, Conv2d, Epilogue, PointwiseTail, instance_norm_apply};
use super::gemm::Threads;
use super::winograd::{self, Skip};

/// Normalisation of an encoder (network.md §2: fnet uses instance norm, inet none).
#[derive(Copy, Clone, Debug, PartialEq, Eq)]
pub enum Norm {
    /// `InstanceNorm2d` without affine parameters, eps 1e-5.
    Instance,
    /// Identity.
    None,
}

/// One `ResidualBlock` (network.md §2.1).
#[derive(Clone, Debug)]
pub struct ResBlock {
    pub(crate) conv1: Conv2d,
    pub(crate) conv2: Conv2d,
    pub(crate) down: Option<Conv2d>,
}

/// `BasicEncoder4Evs` weights. The output convolution's weights and bias are stored pre-multiplied
/// by 1/4, which folds the `fnet(V)/4` of network.md §2.2 into the GEMM bit-exactly (a power-of-two
/// scale commutes with rounding).
#[derive(Clone, Debug)]
pub struct Encoder {
    pub(crate) norm: Norm,
    pub(crate) conv1: Conv2d,
    pub(crate) layer1: [ResBlock; 2],
    pub(crate) layer2: [ResBlock; 2],
    pub(crate) conv2: Conv2d,
}

/// Reusable buffers for one encoder pass at one input size.
#[derive(Debug, Default)]
pub struct EncoderScratch {
    h: usize,
    w: usize,
    half: [AlignedBuf; 3],
    quarter: [AlignedBuf; 3],
    col: AlignedBuf,
    stats: ChannelStats,
    stats2: ChannelStats,
    stats3: ChannelStats,
}

impl Encoder {
    /// Feature-grid size for an `h × w` input (`None` if the input is too small).
    pub fn out_size(&self, h: usize, w: usize) -> Option<(usize, usize)> {
        let (h2, w2) = self.conv1.out_size(h, w)?;
        self.layer2[0].conv1.out_size(h2, w2)
    }

    /// Multiply-accumulates for an `h × w` input.
    pub fn macs(&self, h: usize, w: usize) -> u64 {
        self.count(h, w, Conv2d::macs)
    }

    /// Multiplies executed on this CPU ([`Conv2d::executed_macs`]).
    pub fn executed_macs(&self, h: usize, w: usize) -> u64 {
        self.count(h, w, Conv2d::executed_macs)
    }

    fn count(&self, h: usize, w: usize, f: impl Fn(&Conv2d, usize, usize) -> u64) -> u64 {
        let Some((h2, w2)) = self.conv1.out_size(h, w) else {
            return 0;
        };
        let (h4, w4) = self.out_size(h, w).unwrap_or((0, 0));
        let mut m = f(&self.conv1, h, w);
        for b in &self.layer1 {
            m += f(&b.conv1, h2, w2) + f(&b.conv2, h2, w2);
        }
        let b = &self.layer2[0];
        m += f(&b.conv1, h2, w2) + f(&b.conv2, h4, w4);
        m += b.down.as_ref().map_or(0, |d| f(d, h2, w2));
        let b = &self.layer2[1];
        m += f(&b.conv1, h4, w4) + f(&b.conv2, h4, w4) + f(&self.conv2, h4, w4);
        m
    }

    /// The four convolutions of layer1 (two stride-1 residual blocks).
    fn layer1_convs(&self) -> [&Conv2d; 4] {
        let [b0, b1] = &self.layer1;
        [&b0.conv1, &b0.conv2, &b1.conv1, &b1.conv2]
    }

    /// layer2.0's second convolution and layer2.1's two.
    fn layer2_convs(&self) -> [&Conv2d; 3] {
        let [b0, b1] = &self.layer2;
        [&b0.conv2, &b1.conv1, &b1.conv2]
    }

    /// Whether the residual layers run as fused Winograd chains ([`winograd::forward_chain`]):
    /// without normalisation (inet), where no layer waits for a whole plane's statistics.
    fn fuses_layer(&self, convs: &[&Conv2d], h: usize, w: usize) -> bool {
        self.norm == Norm::None && Conv2d::chain_geom(convs, h, w).is_some()
    }

    /// Scratch of layer1's chain, with the input layer's phases in front when it heads it.
    fn layer1_chain_scratch(&self, h: usize, w: usize, threads: Threads) -> usize {
        let (h2, w2) = self.conv1.out_size(h, w).unwrap_or((0, 0));
        let convs = self.layer1_convs();
        if !self.fuses_layer(&convs, h2, w2) {
            return 0;
        }
        let ph = lines(self.conv1.s2d_phase_len(h, w));
        if ph > 0 {
            return ph
                + Conv2d::chain_scratch_len(
                    self.conv1.cout,
                    false,
                    false,
                    &convs,
                    h2,
                    w2,
                    threads,
                );
        }
        Conv2d::chain_scratch_len(0, false, false, &convs, h2, w2, threads)
    }

    /// Scratch of layer2's chain, with layer2.0's stride-2 conv1's phases in front when it
    /// heads it.
    fn layer2_chain_scratch(&self, h2: usize, w2: usize, threads: Threads) -> usize {
        let c1 = &self.layer2[0].conv1;
        let Some((h4, w4)) = c1.out_size(h2, w2) else {
            return 0;
        };
        let convs = self.layer2_convs();
        if !self.fuses_layer(&convs, h4, w4) {
            return 0;
        }
        let ph = lines(c1.s2d_phase_len(h2, w2));
        let head = if ph > 0 { c1.cout } else { 0 };
        // Behind the phases, the shortcut may need its own scratch before the chain runs.
        let down = self.layer2[0]
            .down
            .as_ref()
            .map_or(0, |d| d.scratch_len(h2, w2, threads));
        ph + Conv2d::chain_scratch_len(head, ph > 0, ph > 0, &convs, h4, w4, threads).max(down)
    }

    /// Sizes `s` for an `h × w` input (no-op if it already is).
    pub(crate) fn prepare(&self, s: &mut EncoderScratch, h: usize, w: usize, threads: Threads) {
        let (h2, w2) = self.conv1.out_size(h, w).unwrap_or((0, 0));
        let (h4, w4) = self.out_size(h, w).unwrap_or((0, 0));
        let c1 = self.conv1.cout;
        let c2 = self.layer2[0].conv1.cout.max(self.conv2.cout);
        let need_half = c1 * h2 * w2;
        let need_q = c2 * h4 * w4;
        let col = [
            self.conv1.scratch_len(h, w, threads),
            self.layer1[0].conv1.scratch_len(h2, w2, threads),
            self.layer2[0].conv1.scratch_len(h2, w2, threads),
            self.layer2[0]
                .down
                .as_ref()
                .map_or(0, |d| d.scratch_len(h2, w2, threads)),
            self.layer2[0].conv2.scratch_len(h4, w4, threads),
            self.layer1_chain_scratch(h, w, threads),
            // layer2.0's shared phase planes, then the shortcut's own scratch if it cannot read
            // them.
            lines(self.layer2[0].conv1.s2d_phase_len(h2, w2))
                + self.layer2[0]
                    .down
                    .as_ref()
                    .map_or(0, |d| d.scratch_len(h2, w2, threads)),
            self.layer2_chain_scratch(h2, w2, threads),
        ]
        .into_iter()
        .max()
        .unwrap_or(0);
        for b in &mut s.half {
            b.grow(need_half);
        }
        for b in &mut s.quarter {
            b.grow(need_q);
        }
        s.col.grow(col);
        s.h = h;
        s.w = w;
    }

    /// Runs the encoder on `x` (`[bins][h][w]`) and writes `out` (`[out_dim][h/4][w/4]`, already
    /// divided by 4).
    ///
    /// # Panics
    /// If `x` or `out` are shorter than the shapes require (checked by the callers).
    pub(crate) fn forward(
        &self,
        x: &[f32],
        h: usize,
        w: usize,
        out: &mut [f32],
        s: &mut EncoderScratch,
        threads: Threads,
    ) {
        self.prepare(s, h, w, threads);
        let (h2, w2) = self
            .conv1
            .out_size(h, w)
            .expect("caller checked the input size");
        let (h4, w4) = self.out_size(h, w).expect("caller checked the input size");
        let EncoderScratch {
            half,
            quarter,
            col,
            stats,
            stats2,
            stats3,
            ..
        } = s;
        let inst = self.norm == Norm::Instance;
        let (epi_relu, epi_plain) = if inst {
            (Epilogue::BiasStats, Epilogue::BiasStats)
        } else {
            (Epilogue::BiasRelu, Epilogue::Bias)
        };
        // The second conv of a block reads ReLU(N1(conv1)): with instance norm, N1 is applied
        // while the conv copies its input into the padded buffer when it can, else in place.
        let second = |conv: &Conv2d,
                      y: &mut [f32],
                      hh: usize,
                      ww: usize,
                      st1: &ChannelStats,
                      out: &mut [f32],
                      col: &mut [f32],
                      st2: &mut ChannelStats| {
            if inst && conv.fuses_input_norm(hh, ww) {
                conv.forward_pre(y, hh, ww, Some(st1), out, col, epi_plain, st2, threads);
            } else {
                if inst {
                    instance_norm_apply(y, hh * ww, st1, true);
                }
                conv.forward(y, hh, ww, out, col, epi_plain, st2, threads);
            }
        };
        let [a, b, c] = half;
        let l1 = self.layer1_convs();
        let fused1 = self.fuses_layer(&l1, h2, w2);
        let g1 = Conv2d::chain_geom(&l1, h2, w2);
        let mut a_raw = false;
        let ph = lines(self.conv1.s2d_phase_len(h, w));
        if let (true, Some(g), true) = (fused1, g1, ph > 0) {
            // Without norm: conv1 (by space to depth) heads layer1's fused chain x → a, so its
            // output never leaves the row rings either.
            let (phases, rest) = col.split_at_mut(ph);
            let head = self
                .conv1
                .s2d_head(x, h, w, phases, true)
                .expect("s2d_phase_len > 0: conv1 runs by space to depth");
            let stages = [
                winograd::Stage::head(&head, head.cout()),
                l1[0].stage(Skip::None),
                l1[1].stage(Skip::Stage(0)),
                l1[2].stage(Skip::None),
                l1[3].stage(Skip::Stage(2)),
            ];
            winograd::forward_chain(&stages, &[], &g, a, rest, threads);
        } else {
            // conv1 → norm1 → ReLU into a. With instance norm, norm1 + ReLU are left to a's
            // two readers (layer1.0's first conv while it pads its input, its residual end)
            // when the conv can fuse it, saving a pass over a; conv1's stats wait in `stats3`
            // meanwhile.
            self.conv1
                .forward(x, h, w, a, col, epi_relu, stats3, threads);
            a_raw = inst && self.layer1[0].conv1.fuses_input_norm(h2, w2);
            if inst && !a_raw {
                instance_norm_apply(a, h2 * w2, stats3, true);
            }
            // layer1: two stride-1 blocks, a → a (via b, c). Without norm, the four
            // convolutions run as one fused Winograd chain a → b when they can; else the
            // block's end ReLU(a + ReLU(conv2)) is fused into conv2 when it runs as Winograd.
            if let (true, Some(g)) = (fused1, g1) {
                let stages = [
                    l1[0].stage(Skip::None),
                    l1[1].stage(Skip::Input),
                    l1[2].stage(Skip::None),
                    l1[3].stage(Skip::Stage(1)),
                ];
                winograd::forward_chain(&stages, a, &g, b, col, threads);
                std::mem::swap(a, b);
            }
        }
        for blk in self.layer1.iter().filter(|_| !fused1) {
            if a_raw {
                blk.conv1
                    .forward_pre(a, h2, w2, Some(stats3), b, col, epi_relu, stats, threads);
            } else {
                blk.conv1
                    .forward(a, h2, w2, b, col, epi_relu, stats, threads);
            }
            let n = blk.conv2.cout * h2 * w2;
            if inst
                || !blk
                    .conv2
                    .forward_residual(b, h2, w2, &a[..n], c, col, threads)
            {
                second(&blk.conv2, b, h2, w2, stats, c, col, stats2);
                residual_finish(
                    &mut c[..n],
                    &a[..n],
                    h2 * w2,
                    inst.then_some(&*stats2),
                    a_raw.then_some(&*stats3),
                    a_raw,
                );
            }
            a_raw = false;
            std::mem::swap(a, c);
        }
        // layer2.0: stride-2 block with a 1×1 stride-2 shortcut.
        let [p, q, r] = quarter;
        let blk = &self.layer2[0];
        let plane = h4 * w4;
        let n = blk.conv2.cout * plane;
        let down = blk
            .down
            .as_ref()
            .expect("layer2.0 always has a downsample (checked at load)");
        let l2 = self.layer2_convs();
        let g2 = Conv2d::chain_geom(&l2, h4, w4);
        let ph = lines(blk.conv1.s2d_phase_len(h2, w2));
        if let (true, Some(g), true) = (self.fuses_layer(&l2, h4, w4), g2, ph > 0) {
            // Without norm: layer2.0's stride-2 conv1 (by space to depth) heads the fused chain
            // of its block's end and layer2.1, a → q (shortcut r), or a → out with the output
            // conv as its tail.
            let (phases, rest) = col.split_at_mut(ph);
            let mut head = blk
                .conv1
                .s2d_head(a, h2, w2, phases, true)
                .expect("s2d_phase_len > 0: it runs by space to depth");
            // The shortcut reads its pixels from the head's phases when it can, computed with
            // the head's rows into a row ring of the chain; else it is a plane.
            let skip = if head.set_side(down) {
                Skip::Side
            } else {
                down.forward(a, h2, w2, r, rest, epi_plain, stats3, threads);
                Skip::Plane(&r[..n])
            };
            let stages = [
                winograd::Stage::head(&head, head.cout()),
                l2[0].stage(skip),
                l2[1].stage(Skip::None),
                l2[2].stage(Skip::Stage(1)),
            ];
            // The output conv as the chain's tail where it can: layer2's output then never
            // becomes a plane either.
            if let Some(tail) = PointwiseTail::new(&self.conv2, h4, w4) {
                let [s0, s1, s2, s3] = stages;
                let with_tail = [
                    s0,
                    s1,
                    s2,
                    s3,
                    winograd::Stage::tail(&tail, l2[2].cout, tail.cout()),
                ];
                winograd::forward_chain(&with_tail, &[], &g, out, rest, threads);
                return;
            }
            winograd::forward_chain(&stages, &[], &g, q, rest, threads);
            self.conv2
                .forward(q, h4, w4, out, col, Epilogue::Bias, stats, threads);
            return;
        }
        if ph > 0 {
            // One space-to-depth copy for both: the shortcut reads its pixels from conv1's
            // phase planes.
            let (phases, rest) = col.split_at_mut(ph);
            let head = blk
                .conv1
                .s2d_head(a, h2, w2, phases, false)
                .expect("s2d_phase_len > 0: it runs by space to depth");
            head.forward_plane(p, rest, epi_relu, stats, threads);
            let st = (epi_plain == Epilogue::BiasStats).then_some((&mut *stats3, &mut *rest));
            if !head.shortcut(down, &mut r[..n], st, threads) {
                down.forward(a, h2, w2, r, rest, epi_plain, stats3, threads);
            }
        } else {
            blk.conv1
                .forward(a, h2, w2, p, col, epi_relu, stats, threads);
            down.forward(a, h2, w2, r, col, epi_plain, stats3, threads);
        }
        if let (true, Some(g)) = (self.fuses_layer(&l2, h4, w4), g2) {
            // layer2.0's end and layer2.1 as one fused chain p → q (shortcut r).
            let stages = [
                l2[0].stage(Skip::Plane(&r[..n])),
                l2[1].stage(Skip::None),
                l2[2].stage(Skip::Stage(0)),
            ];
            winograd::forward_chain(&stages, p, &g, q, col, threads);
            self.conv2
                .forward(q, h4, w4, out, col, Epilogue::Bias, stats, threads);
            return;
        }
        if inst
            || !blk
                .conv2
                .forward_residual(p, h4, w4, &r[..n], q, col, threads)
        {
            second(&blk.conv2, p, h4, w4, stats, q, col, stats2);
            residual_finish(
                &mut q[..n],
                &r[..n],
                plane,
                inst.then_some(&*stats2),
                inst.then_some(&*stats3),
                false,
            );
        }
        // layer2.1: q → p.
        let blk = &self.layer2[1];
        blk.conv1
            .forward(q, h4, w4, r, col, epi_relu, stats, threads);
        if inst
            || !blk
                .conv2
                .forward_residual(r, h4, w4, &q[..n], p, col, threads)
        {
            second(&blk.conv2, r, h4, w4, stats, p, col, stats2);
            residual_finish(
                &mut p[..n],
                &q[..n],
                plane,
                inst.then_some(&*stats2),
                None,
                false,
            );
        }
        // conv2 (pre-scaled by 1/4), no norm, no activation.
        self.conv2
            .forward(p, h4, w4, out, col, Epilogue::Bias, stats, threads);
    }
}

/// `n` floats rounded up to whole 64-byte lines: the phase planes at the front of the scratch
/// end there, so what follows them starts on a line too ([`AlignedBuf`]).
fn lines(n: usize) -> usize {
    n.div_ceil(16) * 16
}

/// `y ← ReLU(s' + ReLU(N(y)))` with `s' = N3(s)` when shortcut stats are given, else `s`;
/// with `skip_relu`, `s' = ReLU(N3(s))`.
fn residual_finish(
    y: &mut [f32],
    s: &[f32],
    plane: usize,
    ystats: Option<&ChannelStats>,
    sstats: Option<&ChannelStats>,
    skip_relu: bool,
) {
    let ms = |st: Option<&ChannelStats>, o: usize| match st {
        Some(st) => {
            let mean = st.sum[o] / plane as f64;
            let var = (st.sumsq[o] / plane as f64 - mean * mean).max(0.0);
            (mean as f32, (1.0 / (var + 1e-5).sqrt()) as f32)
        }
        None => (0.0, 1.0),
    };
    for (o, (yc, sc)) in y.chunks_mut(plane).zip(s.chunks(plane)).enumerate() {
        let (ym, yr) = ms(ystats, o);
        let (sm, sr) = ms(sstats, o);
        if skip_relu {
            for (v, &sv) in yc.iter_mut().zip(sc) {
                *v = (((sv - sm) * sr).max(0.0) + ((*v - ym) * yr).max(0.0)).max(0.0);
            }
        } else {
            for (v, &sv) in yc.iter_mut().zip(sc) {
                *v = ((sv - sm) * sr + ((*v - ym) * yr).max(0.0)).max(0.0);
            }
        }
    }
}

/// The patch `Scorer`: four valid 3×3 convs (ReLU between), 4×4 max-pool; the sigmoid of the
/// Patchifier is applied too, so the output is the score map `S` of network.md §3.
#[derive(Clone, Debug)]
pub struct Scorer {
    pub(crate) convs: [Conv2d; 4],
}

/// Reusable buffers for one scorer pass.
#[derive(Debug, Default)]
pub struct ScorerScratch {
    bufs: [AlignedBuf; 4],
    col: AlignedBuf,
    stats: ChannelStats,
    /// The banded second and third layers' rows ([`SCORER_BAND`] + 2 per channel each) and the
    /// fourth layer's output of one band.
    band2: AlignedBuf,
    band: AlignedBuf,
    band_out: AlignedBuf,
}

/// Rows per band when the scorer's second to fourth layers run by bands ([`Scorer::forward`]):
/// their 16- and 32-channel outputs then live in `18 × width` row buffers per channel (0.7 and
/// 1.5 MB at 640 wide) instead of 19 and 38 MB planes.
const SCORER_BAND: usize = 16;
// Bands start on a Winograd tile row (4 rows), or the values would differ in the last bits.
const _: () = assert!(SCORER_BAND.is_multiple_of(4));

impl Scorer {
    /// Score-map size `floor((H−8)/4) × floor((W−8)/4)` (`None` if the input is too small).
    pub fn out_size(&self, h: usize, w: usize) -> Option<(usize, usize)> {
        let (mut hh, mut ww) = (h, w);
        for c in &self.convs {
            (hh, ww) = c.out_size(hh, ww)?;
        }
        let r = (hh / 4, ww / 4);
        (r.0 > 0 && r.1 > 0).then_some(r)
    }

    /// Multiply-accumulates for an `h × w` input.
    pub fn macs(&self, h: usize, w: usize) -> u64 {
        self.count(h, w, Conv2d::macs)
    }

    /// Multiplies executed on this CPU ([`Conv2d::executed_macs`]).
    pub fn executed_macs(&self, h: usize, w: usize) -> u64 {
        self.count(h, w, Conv2d::executed_macs)
    }

    fn count(&self, h: usize, w: usize, f: impl Fn(&Conv2d, usize, usize) -> u64) -> u64 {
        let (mut hh, mut ww, mut m) = (h, w, 0);
        for c in &self.convs {
            m += f(c, hh, ww);
            (hh, ww) = c.out_size(hh, ww).unwrap_or((0, 0));
        }
        m
    }

    /// The second to fourth layers by bands of [`SCORER_BAND`] rows of the third layer's output,
    /// from the first layer's plane `bufs[0]`. For the band of third-layer rows `k0 .. k0 + n`
    /// (`k0` a multiple of the band, so the Winograd tiles lie where the whole layer puts
    /// them: the same bits):
    /// - the second layer's rows `k0 .. k0 + n + 2` are in `band2` (the previous band's last
    ///   two moved to its front, the others computed from `bufs[0]`);
    /// - the third layer's rows go to rows 2.. of `band`, behind the previous band's last two;
    /// - the fourth layer runs on `band` into `band_out`, whose rows with all their inputs in
    ///   the band (output rows `k0 − 2 ..`) are copied into `bufs[3]`.
    #[allow(clippy::too_many_arguments)]
    fn banded_tail(
        &self,
        bufs: &mut [AlignedBuf; 4],
        [band2, band, band_out]: [&mut AlignedBuf; 3],
        col: &mut [f32],
        stats: &mut ChannelStats,
        sizes: [(usize, usize); 4],
        threads: Threads,
    ) {
        let [(h1, w1), (_, w2), (h3, w3), (h4, w4)] = sizes;
        let (c2, c3, c4) = (self.convs[1].cout, self.convs[2].cout, self.convs[3].cout);
        let cs = SCORER_BAND + 2;
        let (chan2, chan) = (cs * w2, cs * w3);
        // Moves rows `from .. from + 2` of every channel of a band buffer to its front.
        let carry = |buf: &mut [f32], c: usize, chan: usize, w: usize, from: usize| {
            for ch in 0..c {
                let at = ch * chan + from * w;
                buf.copy_within(at..at + 2 * w, ch * chan);
            }
        };
        let [b1, _, _, b4] = bufs;
        let mut k0 = 0;
        while k0 < h3 {
            let n = SCORER_BAND.min(h3 - k0);
            // Second-layer rows k0 .. k0 + n + 2 into band2 (k0, k0 + 1 carried after the first).
            let first = if k0 == 0 {
                0
            } else {
                carry(band2, c2, chan2, w2, SCORER_BAND);
                2
            };
            let ok = self.convs[1].wide_band(
                b1,
                h1,
                w1,
                k0 + first,
                n + 2 - first,
                &mut band2[first * w2..],
                chan2,
                true,
                threads,
            );
            assert!(ok, "bands_on_wide was checked");
            if k0 > 0 {
                // The third layer's rows k0 − 2, k0 − 1 (the previous band's last two).
                carry(band, c3, chan, w3, SCORER_BAND);
            }
            let ok = self.convs[2].winograd_band(
                band2,
                chan2,
                w2,
                n,
                &mut band[2 * w3..],
                chan,
                col,
                true,
                threads,
            );
            assert!(ok, "bands_by_winograd was checked");
            // The fourth layer on all `cs` rows: band row j of its output is output row
            // k0 − 2 + j. Rows whose inputs are not all in the band (the first band's first
            // two, a short last band's tail) are not kept.
            self.convs[3].forward(
                &band[..c3 * chan],
                cs,
                w3,
                band_out,
                col,
                Epilogue::Bias,
                stats,
                threads,
            );
            let (y0, y1) = (k0.saturating_sub(2), (k0 + n - 2).min(h4));
            for c in 0..c4 {
                let src = &band_out[(c * SCORER_BAND + y0 + 2 - k0) * w4..][..(y1 - y0) * w4];
                b4[(c * h4 + y0) * w4..][..(y1 - y0) * w4].copy_from_slice(src);
            }
            k0 += n;
        }
    }

    /// Runs the scorer on `x` (`[bins][h][w]`) into `out` (`[hs][ws]`, after the sigmoid).
    ///
    /// # Panics
    /// If `x` or `out` are shorter than the shapes require (checked by the callers).
    pub(crate) fn forward(
        &self,
        x: &[f32],
        h: usize,
        w: usize,
        out: &mut [f32],
        s: &mut ScorerScratch,
        threads: Threads,
    ) {
        self.forward_if(x, h, w, out, s, threads, true);
    }

    /// [`Scorer::forward`], with the banded third layer allowed or not (the tests compare both).
    #[allow(clippy::too_many_arguments)]
    fn forward_if(
        &self,
        x: &[f32],
        h: usize,
        w: usize,
        out: &mut [f32],
        s: &mut ScorerScratch,
        threads: Threads,
        bands: bool,
    ) {
        let (mut hh, mut ww) = (h, w);
        let mut sizes = [(0, 0); 4];
        let mut col = 0;
        // The second to fourth layers by bands of rows when the second runs on the AVX-512
        // kernel and the third as Winograd: their outputs never become planes (each layer reads
        // its input band while it is in cache).
        let cs = SCORER_BAND + 2;
        let (h1, w1) = self.convs[0].out_size(h, w).unwrap_or((0, 0));
        let banded =
            bands && self.convs[2].bands_by_winograd() && self.convs[1].bands_on_wide(h1, w1);
        for (i, c) in self.convs.iter().enumerate() {
            let (ih, iw) = (hh, ww);
            (hh, ww) = c.out_size(hh, ww).expect("caller checked the input size");
            sizes[i] = (hh, ww);
            if banded && i == 1 {
                s.band2.grow(c.cout * cs * ww);
                continue;
            }
            if banded && i == 2 {
                col = col.max(c.band_scratch_len(cs, iw, threads));
                s.band.grow(c.cout * cs * ww);
                continue;
            }
            if banded && i == 3 {
                col = col.max(c.scratch_len(cs, iw, threads));
                s.band_out.grow(c.cout * SCORER_BAND * ww);
            } else {
                col = col.max(c.scratch_len(ih, iw, threads));
            }
            s.bufs[i].grow(c.cout * hh * ww);
        }
        s.col.grow(col);
        let ScorerScratch {
            bufs,
            col,
            stats,
            band2,
            band,
            band_out,
        } = s;
        let (mut ih, mut iw) = (h, w);
        for i in 0..4 {
            if banded && i == 1 {
                self.banded_tail(bufs, [band2, band, band_out], col, stats, sizes, threads);
                break;
            }
            let epi = if i < 3 {
                Epilogue::BiasRelu
            } else {
                Epilogue::Bias
            };
            let (done, rest) = bufs.split_at_mut(i);
            let input: &[f32] = if i == 0 { x } else { &done[i - 1] };
            self.convs[i].forward(input, ih, iw, &mut rest[0], col, epi, stats, threads);
            (ih, iw) = sizes[i];
        }
        let (ih, iw) = sizes[3];
        let (ph, pw) = (ih / 4, iw / 4);
        let m = &bufs[3];
        for r in 0..ph {
            for c in 0..pw {
                let mut best = f32::NEG_INFINITY;
                for dy in 0..4 {
                    let row = &m[(4 * r + dy) * iw + 4 * c..][..4];
                    for &v in row {
                        best = best.max(v);
                    }
                }
                out[r * pw + c] = 1.0 / (1.0 + (-best).exp());
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::super::conv::tests::random_conv;
    use super::*;

    /// The scorer with its third layer by bands gives the bits of the layer-by-layer scorer:
    /// several bands, a short last band (of 1 and of 9 rows), one band only; one thread and all.
    #[test]
    fn banded_scorer_is_the_layer_by_layer_scorer_bit_for_bit() {
        if !random_conv(32, 16, 3, 1, 0, 1).bands_by_winograd() {
            eprintln!("no Winograd on this CPU (or SDEVO_SIMD / SDEVO_WINOGRAD): test skipped");
            return;
        }
        let scorer = Scorer {
            convs: [
                random_conv(8, 5, 3, 1, 0, 21),
                random_conv(16, 8, 3, 1, 0, 22),
                random_conv(32, 16, 3, 1, 0, 23),
                random_conv(1, 32, 3, 1, 0, 24),
            ],
        };
        // Third-layer heights 42 (16 + 16 + 10), 49 (… + 1), 14 (one band), 73.
        for (n, &(h, w)) in [(48, 70), (55, 41), (20, 90), (79, 37)].iter().enumerate() {
            let x: Vec<f32> = (0..5 * h * w)
                .map(|i| (((i * 7919 + n) % 211) as f32 / 60.0 - 1.5).max(0.0) - 0.3)
                .collect();
            let (sh, sw) = scorer.out_size(h, w).unwrap();
            for threads in [Threads::Single, Threads::All] {
                let mut want = vec![f32::NAN; sh * sw];
                let mut got = vec![f32::NAN; sh * sw];
                let (mut s1, mut s2) = (ScorerScratch::default(), ScorerScratch::default());
                scorer.forward_if(&x, h, w, &mut want, &mut s1, threads, false);
                // Twice: the second run starts from the first one's stale band rows.
                for _ in 0..2 {
                    scorer.forward_if(&x, h, w, &mut got, &mut s2, threads, true);
                    for (i, (a, b)) in got.iter().zip(&want).enumerate() {
                        assert_eq!(a.to_bits(), b.to_bits(), "{h}x{w} {threads:?}: score {i}");
                    }
                    // The fourth layer's whole output, not only the pooled maxima.
                    assert_eq!(s1.bufs[3].len(), s2.bufs[3].len());
                    for (i, (a, b)) in s2.bufs[3].iter().zip(s1.bufs[3].iter()).enumerate() {
                        assert_eq!(a.to_bits(), b.to_bits(), "{h}x{w}: conv4 value {i}");
                    }
                }
                assert!(
                    s2.bufs[1].is_empty() && s2.bufs[2].is_empty(),
                    "banded: no planes"
                );
            }
        }
    }
}
