//! The update operator (spec/network.md §7) as batched GEMMs over all edges of one call.

use super::gemm::{Threads, linear_gemm};
use super::model::Take;
use super::rowops;
use super::{NetError, WeightsError};

/// LayerNorm epsilon of every LayerNorm in the update operator (network.md §7).
const LN_EPS: f32 = 1e-3;

/// A `Linear` layer: weight `[out][in]`, bias `[out]`.
#[derive(Clone, Debug)]
pub(crate) struct Linear {
    pub d_in: usize,
    pub d_out: usize,
    pub w: Vec<f32>,
    pub b: Vec<f32>,
}

impl Linear {
    fn take(
        t: &mut Take<'_>,
        key: &str,
        d_out: usize,
        d_in: usize,
    ) -> Result<Linear, WeightsError> {
        Ok(Linear {
            d_in,
            d_out,
            w: t.get(&format!("{key}.weight"), &[d_out, d_in])?,
            b: t.get(&format!("{key}.bias"), &[d_out])?,
        })
    }

    fn params(&self) -> usize {
        self.w.len() + self.b.len()
    }

    /// One layer computing `[a(x), b(x)]` (two layers on the same input as one GEMM).
    fn stack(a: &Linear, b: &Linear) -> Linear {
        assert_eq!(a.d_in, b.d_in);
        Linear {
            d_in: a.d_in,
            d_out: a.d_out + b.d_out,
            w: [a.w.as_slice(), b.w.as_slice()].concat(),
            b: [a.b.as_slice(), b.b.as_slice()].concat(),
        }
    }

    /// `y = x·Wᵀ` (no bias) over `rows` rows, or `y += x·Wᵀ` with `accumulate`.
    fn gemm(&self, x: &[f32], rows: usize, y: &mut [f32], accumulate: bool, th: Threads) {
        linear_gemm(y, x, &self.w, rows, self.d_in, self.d_out, accumulate, th);
    }

    /// `y = x·Wᵀ + b` (optionally ReLU) over `rows` rows.
    fn apply(&self, x: &[f32], rows: usize, y: &mut [f32], relu: bool, th: Threads) {
        self.gemm(x, rows, y, false, th);
        rowops::bias_act(&mut y[..rows * self.d_out], &self.b, relu);
    }

    /// `W·x + b` for one input vector, accumulated in f64.
    fn apply_one(&self, x: &[f32]) -> Vec<f32> {
        self.w
            .chunks_exact(self.d_in)
            .zip(&self.b)
            .map(|(w, &b)| {
                let s: f64 = w.iter().zip(x).map(|(&w, &x)| w as f64 * x as f64).sum();
                (s + b as f64) as f32
            })
            .collect()
    }
}

/// LayerNorm affine parameters.
#[derive(Clone, Debug)]
pub(crate) struct LayerNorm {
    pub w: Vec<f32>,
    pub b: Vec<f32>,
}

impl LayerNorm {
    fn take(t: &mut Take<'_>, key: &str, d: usize) -> Result<LayerNorm, WeightsError> {
        Ok(LayerNorm {
            w: t.get(&format!("{key}.weight"), &[d])?,
            b: t.get(&format!("{key}.bias"), &[d])?,
        })
    }

    /// In place over rows of `x` (after adding `pre_bias` to each row, when not empty); `relu`
    /// applies a ReLU after the affine. Two-pass (mean, then the variance of the centred row) in
    /// f32, which is what PyTorch's CPU kernel amounts to.
    fn apply(&self, x: &mut [f32], d: usize, pre_bias: &[f32], relu: bool) {
        rowops::layer_norm(x, d, pre_bias, &self.w, &self.b, LN_EPS, relu);
    }
}

#[derive(Clone, Debug)]
pub(crate) struct SoftAgg {
    /// `[g(x), f(x)]`: logits then values, one GEMM.
    gf: Linear,
    h: Linear,
}

#[derive(Clone, Debug)]
pub(crate) struct GatedResidual {
    /// `[gate.0(x), res.0(x)]`, one GEMM.
    gate_res0: Linear,
    res2: Linear,
}

/// Weights of the update operator (`update.*` keys of network.md §8.2).
#[derive(Clone, Debug)]
pub struct UpdateWeights {
    dim: usize,
    corr_dim: usize,
    corr0: Linear,
    corr2: Linear,
    corr_ln: LayerNorm,
    corr5: Linear,
    norm: LayerNorm,
    c1: [Linear; 2],
    c2: [Linear; 2],
    /// `c1(0)` and `c2(0)`: the neighbour MLPs' output on a masked (zeroed) input row, which is
    /// what every edge without a temporal neighbour gets.
    c_zero: [Vec<f32>; 2],
    agg_kk: SoftAgg,
    agg_ij: SoftAgg,
    gru_ln: [LayerNorm; 2],
    gru: [GatedResidual; 2],
    d: Linear,
    w: Linear,
}

/// The edges of one update call: for edge `e`, patch `kk[e]` (global index) seen from its source
/// frame `ii[e]` in target frame `jj[e]`.
#[derive(Copy, Clone, Debug)]
pub struct Edges<'a> {
    /// Source frame per edge.
    pub ii: &'a [i64],
    /// Target frame per edge.
    pub jj: &'a [i64],
    /// Global patch index per edge.
    pub kk: &'a [i64],
}

impl Edges<'_> {
    /// Number of edges.
    pub fn len(&self) -> usize {
        self.kk.len()
    }

    /// Whether there are no edges.
    pub fn is_empty(&self) -> bool {
        self.kk.is_empty()
    }
}

/// Reusable buffers of the update operator, sized for a maximum edge count at construction and
/// grown (once) only if a call has more edges.
#[derive(Debug)]
pub struct UpdateScratch {
    threads: Threads,
    t: [Vec<f32>; 3],
    chan: Vec<f32>,
    groups: Vec<f32>,
    groups_h: Vec<f32>,
    order: Vec<u32>,
    group_of: Vec<u32>,
    ix: Vec<i32>,
    jx: Vec<i32>,
}

impl UpdateScratch {
    /// Buffers for up to `max_edges` edges of hidden size `dim`.
    pub fn new(max_edges: usize, dim: usize, threads: Threads) -> UpdateScratch {
        let mut s = UpdateScratch {
            threads,
            t: Default::default(),
            chan: Vec::new(),
            groups: Vec::new(),
            groups_h: Vec::new(),
            order: Vec::new(),
            group_of: Vec::new(),
            ix: Vec::new(),
            jx: Vec::new(),
        };
        s.reserve(max_edges, dim);
        s
    }

    fn reserve(&mut self, e: usize, dim: usize) {
        let n = e * dim;
        for t in self.t.iter_mut() {
            // Room for the fused `[g | f]` and `[gate | res0]` outputs (2·dim per edge).
            if t.len() < 2 * n {
                t.resize(2 * n, 0.0);
            }
        }
        if self.chan.len() < 2 * dim {
            self.chan.resize(2 * dim, 0.0);
        }
        for v in [&mut self.groups, &mut self.groups_h] {
            if v.len() < n {
                v.resize(n, 0.0);
            }
        }
        for v in [&mut self.order, &mut self.group_of] {
            if v.len() < e {
                v.resize(e, 0);
            }
        }
        for v in [&mut self.ix, &mut self.jx] {
            if v.len() < e {
                v.resize(e, -1);
            }
        }
    }
}

/// Outputs of one update call.
#[derive(Debug)]
pub struct UpdateOut<'a> {
    /// `(dx, dy)` per edge, `[E][2]`, level-1 pixels.
    pub delta: &'a mut [f32],
    /// `(wx, wy)` ∈ (0, 1) per edge, `[E][2]`.
    pub weight: &'a mut [f32],
}

/// `fastba.neighbors(kk, jj)` (network.md §7.1): per patch, edges ordered by target frame (ties in
/// edge order); `ix` is the previous edge in that order, `jx` the next, −1 where none.
pub fn neighbors(kk: &[i64], jj: &[i64], ix: &mut [i32], jx: &mut [i32], order: &mut [u32]) {
    let e = kk.len();
    let order = &mut order[..e];
    for (i, o) in order.iter_mut().enumerate() {
        *o = i as u32;
    }
    // Sorting by (kk, jj, edge) is a stable sort by (kk, jj) without a stable sort's buffer.
    order.sort_unstable_by_key(|&i| (kk[i as usize], jj[i as usize], i));
    for t in 0..e {
        let cur = order[t] as usize;
        let same = |u: usize| kk[order[u] as usize] == kk[cur];
        ix[cur] = if t > 0 && same(t - 1) {
            order[t - 1] as i32
        } else {
            -1
        };
        jx[cur] = if t + 1 < e && same(t + 1) {
            order[t + 1] as i32
        } else {
            -1
        };
    }
}

impl UpdateWeights {
    pub(crate) fn take(
        t: &mut Take<'_>,
        dim: usize,
        corr_dim: usize,
    ) -> Result<UpdateWeights, WeightsError> {
        let lin = |t: &mut Take<'_>, k: &str, o: usize, i: usize| Linear::take(t, k, o, i);
        let agg = |t: &mut Take<'_>, k: &str| -> Result<SoftAgg, WeightsError> {
            let f = lin(t, &format!("{k}.f"), dim, dim)?;
            let g = lin(t, &format!("{k}.g"), dim, dim)?;
            Ok(SoftAgg {
                gf: Linear::stack(&g, &f),
                h: lin(t, &format!("{k}.h"), dim, dim)?,
            })
        };
        let gr = |t: &mut Take<'_>, k: &str| -> Result<GatedResidual, WeightsError> {
            let gate = lin(t, &format!("{k}.gate.0"), dim, dim)?;
            let res0 = lin(t, &format!("{k}.res.0"), dim, dim)?;
            Ok(GatedResidual {
                gate_res0: Linear::stack(&gate, &res0),
                res2: lin(t, &format!("{k}.res.2"), dim, dim)?,
            })
        };
        let c1 = [
            lin(t, "update.c1.0", dim, dim)?,
            lin(t, "update.c1.2", dim, dim)?,
        ];
        let c2 = [
            lin(t, "update.c2.0", dim, dim)?,
            lin(t, "update.c2.2", dim, dim)?,
        ];
        let zero_out = |m: &[Linear; 2]| {
            let h: Vec<f32> = m[0].b.iter().map(|&b| b.max(0.0)).collect();
            m[1].apply_one(&h)
        };
        let c_zero = [zero_out(&c1), zero_out(&c2)];
        Ok(UpdateWeights {
            dim,
            corr_dim,
            corr0: lin(t, "update.corr.0", dim, corr_dim)?,
            corr2: lin(t, "update.corr.2", dim, dim)?,
            corr_ln: LayerNorm::take(t, "update.corr.3", dim)?,
            corr5: lin(t, "update.corr.5", dim, dim)?,
            norm: LayerNorm::take(t, "update.norm", dim)?,
            c1,
            c2,
            c_zero,
            agg_kk: agg(t, "update.agg_kk")?,
            agg_ij: agg(t, "update.agg_ij")?,
            gru_ln: [
                LayerNorm::take(t, "update.gru.0", dim)?,
                LayerNorm::take(t, "update.gru.2", dim)?,
            ],
            gru: [gr(t, "update.gru.1")?, gr(t, "update.gru.3")?],
            d: lin(t, "update.d.1", 2, dim)?,
            w: lin(t, "update.w.1", 2, dim)?,
        })
    }

    /// Hidden-state size.
    pub fn dim(&self) -> usize {
        self.dim
    }

    /// Correlation features per edge.
    pub fn corr_dim(&self) -> usize {
        self.corr_dim
    }

    pub(crate) fn param_count(&self) -> usize {
        let ln = |l: &LayerNorm| l.w.len() + l.b.len();
        let ag = |a: &SoftAgg| a.gf.params() + a.h.params();
        let gr = |g: &GatedResidual| g.gate_res0.params() + g.res2.params();
        self.corr0.params()
            + self.corr2.params()
            + ln(&self.corr_ln)
            + self.corr5.params()
            + ln(&self.norm)
            + self
                .c1
                .iter()
                .chain(&self.c2)
                .map(Linear::params)
                .sum::<usize>()
            + ag(&self.agg_kk)
            + ag(&self.agg_ij)
            + self.gru_ln.iter().map(ln).sum::<usize>()
            + self.gru.iter().map(gr).sum::<usize>()
            + self.d.params()
            + self.w.params()
    }

    /// Multiply-accumulates of one call on `edges` edges with `groups` distinct `kk` plus distinct
    /// `(ii, jj)` groups (network.md §10.2).
    pub fn macs(&self, edges: usize, groups: usize) -> u64 {
        let d = self.dim as u64;
        let e = edges as u64;
        e * (self.corr_dim as u64 * d + 2 * d * d)
            + e * 4 * d * d
            + e * 4 * d * d
            + e * 6 * d * d
            + e * 4 * d
            + groups as u64 * d * d
    }

    /// One update step, in place on the hidden state `net` (`[E][dim]`), with context `inp`
    /// (`[E][dim]`) and correlation features `corr` (`[E][corr_dim]`, layout of network.md §6.3).
    /// Writes `delta` and `weight` (`[E][2]` each). An empty edge set is a no-op.
    pub fn forward(
        &self,
        net: &mut [f32],
        inp: &[f32],
        corr: &[f32],
        edges: Edges<'_>,
        out: UpdateOut<'_>,
        s: &mut UpdateScratch,
    ) -> Result<(), NetError> {
        let e = edges.len();
        let d = self.dim;
        let check = |what: &'static str, len: usize, per: usize| {
            if len != e * per {
                Err(NetError::EdgeShape {
                    what,
                    len,
                    edges: e,
                    per_edge: per,
                })
            } else {
                Ok(())
            }
        };
        check("net", net.len(), d)?;
        check("inp", inp.len(), d)?;
        check("corr", corr.len(), self.corr_dim)?;
        check("ii", edges.ii.len(), 1)?;
        check("jj", edges.jj.len(), 1)?;
        check("delta", out.delta.len(), 2)?;
        check("weight", out.weight.len(), 2)?;
        if e == 0 {
            return Ok(());
        }
        s.reserve(e, d);
        let th = s.threads;
        let n = e * d;
        let UpdateScratch {
            t,
            groups,
            groups_h,
            order,
            group_of,
            ix,
            jx,
            chan,
            ..
        } = s;
        let [t1, t2, t3] = t;
        let (t1, t2, t3) = (&mut t1[..2 * n], &mut t2[..2 * n], &mut t3[..2 * n]);

        // 1. net += inp + CorrMLP(corr); corr.2's bias joins its LayerNorm's pass, corr.5's the
        // `inp` pass, and corr.5 accumulates straight into `net`.
        self.corr0.apply(corr, e, t1, true, th);
        self.corr2.gemm(t1, e, t2, false, th);
        self.corr_ln.apply(&mut t2[..n], d, &self.corr2.b, true);
        rowops::add_rows(net, inp, &self.corr5.b);
        self.corr5.gemm(t2, e, net, true, th);
        // 2. LayerNorm.
        self.norm.apply(net, d, &[], false);
        // 3–4. Temporal neighbours; the mask zeroes the MLP input (network.md §7 step 4), so
        // masked edges all get the constant `c(0)` and only the others go through the GEMMs.
        neighbors(edges.kk, edges.jj, ix, jx, order);
        for ((nb, mlp), zero) in [(&*ix, &self.c1), (&*jx, &self.c2)]
            .into_iter()
            .zip(&self.c_zero)
        {
            let mut rows = 0;
            for &src in &nb[..e] {
                if src >= 0 {
                    t1[rows * d..][..d].copy_from_slice(&net[src as usize * d..][..d]);
                    rows += 1;
                }
            }
            if rows > 0 {
                mlp[0].apply(t1, rows, t2, true, th);
                mlp[1].apply(t2, rows, t1, false, th);
            }
            let mut k = 0;
            for (row, &src) in net.chunks_exact_mut(d).zip(&nb[..e]) {
                let add = if src >= 0 {
                    k += 1;
                    &t1[(k - 1) * d..][..d]
                } else {
                    zero.as_slice()
                };
                row.iter_mut().zip(add).for_each(|(v, a)| *v += a);
            }
        }
        // 5–6. SoftAgg over patches, then over (source, target) frame pairs.
        for (agg, by_pair) in [(&self.agg_kk, false), (&self.agg_ij, true)] {
            let order = &mut order[..e];
            for (i, o) in order.iter_mut().enumerate() {
                *o = i as u32;
            }
            let key = |i: usize| {
                if by_pair {
                    (edges.ii[i], edges.jj[i])
                } else {
                    (edges.kk[i], 0)
                }
            };
            order.sort_unstable_by_key(|&i| (key(i as usize), i));
            let mut g = 0u32;
            for t in 0..e {
                if t > 0 && key(order[t] as usize) != key(order[t - 1] as usize) {
                    g += 1;
                }
                group_of[order[t] as usize] = g;
            }
            let ng = g as usize + 1;
            // Row e of t1: [logits (d) | values (d)].
            agg.gf.apply(net, e, t1, false, th);
            let gs = &mut groups[..ng * d];
            rowops::softagg(t1, d, order, &group_of[..e], chan, gs);
            let gh = &mut groups_h[..ng * d];
            agg.h.apply(gs, ng, gh, false, th);
            for (row, &g) in net.chunks_exact_mut(d).zip(&group_of[..e]) {
                row.iter_mut()
                    .zip(&gh[g as usize * d..][..d])
                    .for_each(|(v, a)| *v += a);
            }
        }
        // 7. gru = LN, GatedResidual, LN, GatedResidual.
        for (ln, gr) in self.gru_ln.iter().zip(&self.gru) {
            ln.apply(net, d, &[], false);
            // Row e of t1: [gate logits (d) | res.0 pre-activation (d)], biases still to add.
            gr.gate_res0.gemm(net, e, t1, false, th);
            let (bg, bh) = gr.gate_res0.b.split_at(d);
            rowops::gate_split(t1, &mut t2[..n], bg, bh);
            gr.res2.gemm(t2, e, t3, false, th);
            rowops::gated_add(net, t1, &t3[..n], &gr.res2.b);
        }
        // 8. Heads on ReLU(net); the hidden state itself stays pre-ReLU.
        rowops::heads(
            net, d, &self.d.w, &self.d.b, &self.w.w, &self.w.b, out.delta, out.weight,
        );
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn neighbors_follow_target_order_with_stable_ties() {
        // Patch 7 seen in frames 3, 1, 2, 1 (edges 0..4); patch 9 once.
        let kk = [7, 7, 9, 7, 7];
        let jj = [3, 1, 5, 2, 1];
        let (mut ix, mut jx, mut ord) = ([0; 5], [0; 5], [0; 5]);
        neighbors(&kk, &jj, &mut ix, &mut jx, &mut ord);
        // Order within patch 7: e1 (j1), e4 (j1), e3 (j2), e0 (j3).
        assert_eq!(ix, [3, -1, -1, 4, 1]);
        assert_eq!(jx, [-1, 4, -1, 0, 3]);
    }
}
