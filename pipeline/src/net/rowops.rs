//! Row kernels of the update operator (LayerNorm, bias + activation, the gated residual's
//! elementwise part, the two 2-wide heads), written so they vectorise: reductions run over 16
//! independent partial sums (a plain `iter().sum()` of f32 is one serial dependency chain), and
//! each kernel is compiled a second time with AVX2 + FMA, picked at run time like
//! `fastmath::exp_inplace`.

use super::fastmath::{Simd, exp1, simd};

/// Defines `pub(crate) fn $name(args)` that runs `$generic` through an AVX2 + FMA build where the
/// CPU has it (and `SDEVO_SIMD` does not cap it), and the plain build otherwise.
macro_rules! dispatch {
    ($(#[$m:meta])* fn $name:ident / $avx:ident ( $($a:ident : $t:ty),* ) => $generic:ident) => {
        #[cfg(target_arch = "x86_64")]
        #[target_feature(enable = "avx2,fma")]
        #[allow(clippy::too_many_arguments)]
        fn $avx($($a: $t),*) {
            $generic($($a),*)
        }

        $(#[$m])*
        #[allow(clippy::too_many_arguments)]
        pub(crate) fn $name($($a: $t),*) {
            #[cfg(target_arch = "x86_64")]
            if simd() >= Simd::Avx2 {
                // SAFETY: AVX2 and FMA are present (`simd` checks the CPU).
                return unsafe { $avx($($a),*) };
            }
            $generic($($a),*)
        }
    };
}

const LANES: usize = 16;

#[inline(always)]
fn reduce(acc: [f32; LANES], tail: f32) -> f32 {
    let mut h = [0.0f32; LANES / 2];
    for i in 0..LANES / 2 {
        h[i] = acc[i] + acc[i + LANES / 2];
    }
    let q = [h[0] + h[4], h[1] + h[5], h[2] + h[6], h[3] + h[7]];
    (q[0] + q[2]) + (q[1] + q[3]) + tail
}

#[inline(always)]
fn sum(x: &[f32]) -> f32 {
    let mut acc = [0.0f32; LANES];
    let mut c = x.chunks_exact(LANES);
    for ch in &mut c {
        for i in 0..LANES {
            acc[i] += ch[i];
        }
    }
    reduce(acc, c.remainder().iter().sum())
}

/// `Σ (x − m)²`.
#[inline(always)]
fn sum_sq_dev(x: &[f32], m: f32) -> f32 {
    let mut acc = [0.0f32; LANES];
    let mut c = x.chunks_exact(LANES);
    for ch in &mut c {
        for i in 0..LANES {
            let v = ch[i] - m;
            acc[i] += v * v;
        }
    }
    reduce(acc, c.remainder().iter().map(|&v| (v - m) * (v - m)).sum())
}

#[inline(always)]
fn layer_norm_generic(
    x: &mut [f32],
    d: usize,
    pre_bias: &[f32],
    w: &[f32],
    b: &[f32],
    eps: f32,
    relu: bool,
) {
    for row in x.chunks_exact_mut(d) {
        if !pre_bias.is_empty() {
            row.iter_mut().zip(pre_bias).for_each(|(v, &p)| *v += p);
        }
        let mean = sum(row) / d as f32;
        let var = sum_sq_dev(row, mean) / d as f32;
        let r = 1.0 / (var + eps).sqrt();
        for ((v, &w), &b) in row.iter_mut().zip(w).zip(b) {
            let y = (*v - mean) * r * w + b;
            *v = if relu { y.max(0.0) } else { y };
        }
    }
}

dispatch! {
    /// LayerNorm over each `d`-long row of `x`, in place: `x ← LN(x + pre_bias)·w + b` (no
    /// pre-bias when `pre_bias` is empty), then ReLU when `relu`. Two-pass statistics (mean, then
    /// the variance of the centred row), as PyTorch's CPU kernel computes them.
    fn layer_norm / layer_norm_avx2(
        x: &mut [f32], d: usize, pre_bias: &[f32], w: &[f32], b: &[f32], eps: f32, relu: bool
    ) => layer_norm_generic
}

#[inline(always)]
fn bias_act_generic(y: &mut [f32], b: &[f32], relu: bool) {
    for row in y.chunks_exact_mut(b.len()) {
        if relu {
            row.iter_mut()
                .zip(b)
                .for_each(|(v, &b)| *v = (*v + b).max(0.0));
        } else {
            row.iter_mut().zip(b).for_each(|(v, &b)| *v += b);
        }
    }
}

dispatch! {
    /// `y ← y + b` per row (`b.len()` columns), then ReLU when `relu`.
    fn bias_act / bias_act_avx2(y: &mut [f32], b: &[f32], relu: bool) => bias_act_generic
}

#[inline(always)]
fn add_rows_generic(dst: &mut [f32], a: &[f32], b: &[f32]) {
    let d = b.len();
    for (r, x) in dst.chunks_exact_mut(d).zip(a.chunks_exact(d)) {
        r.iter_mut()
            .zip(x)
            .zip(b)
            .for_each(|((v, &x), &b)| *v += x + b);
    }
}

dispatch! {
    /// `dst ← dst + a + b` with `a` as long as `dst` and `b` one row repeated.
    fn add_rows / add_rows_avx2(dst: &mut [f32], a: &[f32], b: &[f32]) => add_rows_generic
}

#[inline(always)]
fn gate_split_generic(gr: &mut [f32], r: &mut [f32], bg: &[f32], bh: &[f32]) {
    let d = bg.len();
    for (row, r) in gr.chunks_exact_mut(2 * d).zip(r.chunks_exact_mut(d)) {
        let (g, h) = row.split_at_mut(d);
        for ((r, &h), &b) in r.iter_mut().zip(h.iter()).zip(bh) {
            *r = (h + b).max(0.0);
        }
        for (g, &b) in g.iter_mut().zip(bg) {
            *g = 1.0 / (1.0 + exp1(-(*g + b)));
        }
    }
}

dispatch! {
    /// The elementwise middle of a gated residual: `gr` rows are `[gate logits | res.0]` before
    /// their biases `bg`, `bh`; the gate half becomes `σ(logits + bg)` in place and `r` gets
    /// `ReLU(res.0 + bh)`.
    fn gate_split / gate_split_avx2(gr: &mut [f32], r: &mut [f32], bg: &[f32], bh: &[f32])
        => gate_split_generic
}

#[inline(always)]
fn gated_add_generic(net: &mut [f32], gr: &[f32], res: &[f32], b: &[f32]) {
    let d = b.len();
    for ((v, g), r) in net
        .chunks_exact_mut(d)
        .zip(gr.chunks_exact(2 * d))
        .zip(res.chunks_exact(d))
    {
        for (((x, &g), &r), &b) in v.iter_mut().zip(&g[..d]).zip(r).zip(b) {
            *x += (r + b) * g;
        }
    }
}

dispatch! {
    /// `net ← net + (res + b)·gate`, with the gate in the first half of each `gr` row.
    fn gated_add / gated_add_avx2(net: &mut [f32], gr: &[f32], res: &[f32], b: &[f32])
        => gated_add_generic
}

#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn heads_generic(
    net: &[f32],
    d: usize,
    wd: &[f32],
    bd: &[f32],
    ww: &[f32],
    bw: &[f32],
    delta: &mut [f32],
    weight: &mut [f32],
) {
    for (i, row) in net.chunks_exact(d).enumerate() {
        let mut acc = [[0.0f32; LANES]; 4];
        let ws = [&wd[..d], &wd[d..2 * d], &ww[..d], &ww[d..2 * d]];
        let full = d / LANES * LANES;
        for c in (0..full).step_by(LANES) {
            for l in 0..LANES {
                let r = row[c + l].max(0.0);
                for (a, w) in acc.iter_mut().zip(&ws) {
                    a[l] += r * w[c + l];
                }
            }
        }
        let mut out = [0.0f32; 4];
        for ((o, a), w) in out.iter_mut().zip(acc).zip(&ws) {
            let tail: f32 = row[full..]
                .iter()
                .zip(&w[full..])
                .map(|(&x, &w)| x.max(0.0) * w)
                .sum();
            *o = reduce(a, tail);
        }
        delta[2 * i] = out[0] + bd[0];
        delta[2 * i + 1] = out[1] + bd[1];
        weight[2 * i] = 1.0 / (1.0 + exp1(-(out[2] + bw[0])));
        weight[2 * i + 1] = 1.0 / (1.0 + exp1(-(out[3] + bw[1])));
    }
}

dispatch! {
    /// The `d` and `w` heads on `ReLU(net)`: `delta = ReLU(net)·wdᵀ + bd`,
    /// `weight = σ(ReLU(net)·wwᵀ + bw)` (both weights `[2][d]`).
    fn heads / heads_avx2(
        net: &[f32], d: usize, wd: &[f32], bd: &[f32], ww: &[f32], bw: &[f32],
        delta: &mut [f32], weight: &mut [f32]
    ) => heads_generic
}

#[inline(always)]
fn softagg_generic(
    lv: &mut [f32],
    d: usize,
    order: &[u32],
    group_of: &[u32],
    chan: &mut [f32],
    out: &mut [f32],
) {
    let e = order.len();
    let (mx, den) = chan[..2 * d].split_at_mut(d);
    let mut t = 0;
    for (gi, acc) in out.chunks_exact_mut(d).enumerate() {
        let start = t;
        while t < e && group_of[order[t] as usize] == gi as u32 {
            t += 1;
        }
        let members = &order[start..t];
        if let [m] = members {
            // One edge: its softmax weight is exactly e⁰ / e⁰ = 1.
            acc.copy_from_slice(&lv[*m as usize * 2 * d + d..][..d]);
            continue;
        }
        mx.fill(f32::NEG_INFINITY);
        for &m in members {
            let row = &lv[m as usize * 2 * d..][..d];
            mx.iter_mut().zip(row).for_each(|(a, &b)| *a = a.max(b));
        }
        den.fill(0.0);
        for &m in members {
            let row = &mut lv[m as usize * 2 * d..][..d];
            for ((l, &x), z) in row.iter_mut().zip(mx.iter()).zip(den.iter_mut()) {
                *l = exp1(*l - x);
                *z += *l;
            }
        }
        den.iter_mut().for_each(|z| *z = 1.0 / *z);
        acc.fill(0.0);
        for &m in members {
            let (lrow, vrow) = lv[m as usize * 2 * d..][..2 * d].split_at(d);
            for (((a, &w), &v), &z) in acc.iter_mut().zip(lrow).zip(vrow).zip(den.iter()) {
                *a += w * z * v;
            }
        }
    }
}

dispatch! {
    /// SoftAgg's grouped softmax-weighted sum: rows of `lv` are `[logits (d) | values (d)]` per
    /// edge, `order` lists the edges group by group (`group_of` maps edge → group); per group and
    /// channel, the softmax of the logits over the group's edges (max-shifted, as torch_scatter
    /// does) weights the sum of the values written to the group's row of `out`. `chan` holds
    /// 2·d scratch values; the logits are overwritten.
    fn softagg / softagg_avx2(
        lv: &mut [f32], d: usize, order: &[u32], group_of: &[u32], chan: &mut [f32],
        out: &mut [f32]
    ) => softagg_generic
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn layer_norm_matches_f64() {
        let d = 37;
        let x: Vec<f32> = (0..3 * d).map(|i| (i as f32 * 0.71).sin() * 3.0).collect();
        let w: Vec<f32> = (0..d).map(|i| 1.0 + i as f32 * 0.01).collect();
        let b: Vec<f32> = (0..d).map(|i| i as f32 * -0.02).collect();
        let pb: Vec<f32> = (0..d).map(|i| (i % 5) as f32 * 0.1).collect();
        let mut y = x.clone();
        layer_norm(&mut y, d, &pb, &w, &b, 1e-3, true);
        for (row, yr) in x.chunks(d).zip(y.chunks(d)) {
            let v: Vec<f64> = row.iter().zip(&pb).map(|(&a, &p)| (a + p) as f64).collect();
            let m = v.iter().sum::<f64>() / d as f64;
            let var = v.iter().map(|a| (a - m) * (a - m)).sum::<f64>() / d as f64;
            for (j, (&a, &got)) in v.iter().zip(yr).enumerate() {
                let r = (((a - m) / (var + 1e-3).sqrt()) * w[j] as f64 + b[j] as f64).max(0.0);
                assert!((r - got as f64).abs() < 1e-5, "{r} vs {got}");
            }
        }
    }

    #[test]
    fn heads_match_naive() {
        let d = 40;
        let net: Vec<f32> = (0..2 * d).map(|i| (i as f32 * 0.3).cos()).collect();
        let w: Vec<f32> = (0..4 * d).map(|i| (i as f32 * 0.17).sin()).collect();
        let (mut de, mut we) = ([0.0; 4], [0.0; 4]);
        heads(
            &net,
            d,
            &w[..2 * d],
            &[0.1, 0.2],
            &w[2 * d..],
            &[0.3, -0.4],
            &mut de,
            &mut we,
        );
        for i in 0..2 {
            for o in 0..2 {
                let dot = |w: &[f32]| -> f32 {
                    (0..d).map(|c| net[i * d + c].max(0.0) * w[o * d + c]).sum()
                };
                assert!((de[2 * i + o] - dot(&w[..2 * d]) - [0.1, 0.2][o]).abs() < 1e-5);
                let s = 1.0 / (1.0 + (-(dot(&w[2 * d..]) + [0.3, -0.4][o])).exp());
                assert!((we[2 * i + o] - s).abs() < 1e-6);
            }
        }
    }
}
