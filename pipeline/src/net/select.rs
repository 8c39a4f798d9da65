//! Patch selection at evaluation: pooled multinomial over a 2×2 grid of quadrants, then a
//! multinomial inside the chosen 4×4 cell (spec/network.md §4, `PatchSelector` mode `multi`,
//! `grid = True`).
//!
//! The reference draws with `torch.multinomial`; its random stream is not reproduced. Here every
//! draw consumes one uniform `u ∈ [0, 1)` from a [`Uniforms`] source and picks the first index whose
//! running weight sum exceeds `u · Σw` (f64), so a fixed uniform sequence gives a fixed selection
//! (the parity fixture replays this rule in Python). Uniforms are consumed in this order: stage 1
//! quadrant 0 draws 0..M/4, quadrant 1, 2, 3; then stage 2 one per patch in output order.

/// A source of uniforms in `[0, 1)`.
pub trait Uniforms {
    /// The next uniform.
    fn next_uniform(&mut self) -> f64;
}

/// SplitMix64: a small, fast, seedable generator (Steele, Lea & Flood 2014), deterministic across
/// platforms.
#[derive(Clone, Debug)]
pub struct SplitMix64(pub u64);

impl Uniforms for SplitMix64 {
    fn next_uniform(&mut self) -> f64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^= z >> 31;
        (z >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }
}

/// Replays a fixed list of uniforms (tests and fixtures); wraps around at the end.
#[derive(Clone, Debug)]
pub struct FixedUniforms<'a> {
    values: &'a [f64],
    next: usize,
}

impl<'a> FixedUniforms<'a> {
    /// Replays `values`.
    pub fn new(values: &'a [f64]) -> FixedUniforms<'a> {
        FixedUniforms { values, next: 0 }
    }
}

impl Uniforms for FixedUniforms<'_> {
    fn next_uniform(&mut self) -> f64 {
        let v = self
            .values
            .get(self.next % self.values.len().max(1))
            .copied()
            .unwrap_or(0.0);
        self.next += 1;
        v
    }
}

/// Weight added to every cell before drawing so all-zero regions stay drawable (network.md §4.2).
const EPS: f64 = 1e-7;
const KERNEL: usize = 4;
const GRID: usize = 2;

/// Errors of patch selection (bad sizes only; sampling itself cannot fail).
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum SelectError {
    /// `M` must be a positive multiple of 4 (one share per quadrant).
    #[error("patches per frame {0} is not a positive multiple of 4")]
    BadCount(usize),
    /// A quadrant has fewer cells than draws (drawing is without replacement).
    #[error("a quadrant of {cells} cells cannot give {draws} distinct cells")]
    TooFewCells {
        /// Cells per quadrant.
        cells: usize,
        /// Draws per quadrant.
        draws: usize,
    },
    /// `scores.len()` is not `hs·ws`.
    #[error("score map has {len} values, expected {hs}×{ws}")]
    Shape {
        /// Length given.
        len: usize,
        /// Rows.
        hs: usize,
        /// Columns.
        ws: usize,
    },
}

/// Reusable buffers for [`PatchSelector::select`].
#[derive(Clone, Debug, Default)]
pub struct PatchSelector {
    padded: Vec<f64>,
    pooled: Vec<f64>,
    quad: Vec<f64>,
    cells: Vec<usize>,
}

fn draw(weights: &mut [f64], u: f64, remove: bool) -> usize {
    let total: f64 = weights.iter().sum();
    let target = u * total;
    let mut acc = 0.0;
    let mut pick = None;
    for (i, &w) in weights.iter().enumerate() {
        if w <= 0.0 {
            continue;
        }
        acc += w;
        pick = Some(i);
        if acc > target {
            break;
        }
    }
    let i = pick.unwrap_or(0);
    if remove {
        weights[i] = 0.0;
    }
    i
}

impl PatchSelector {
    /// Empty selector (buffers grow on the first call, then are reused).
    pub fn new() -> PatchSelector {
        PatchSelector::default()
    }

    /// Selects `m` patch centres on the feature grid from the sigmoid score map `scores`
    /// (`[hs][ws]`), writing `(x, y)` into `out[..m]`: integers in `[1, ws] × [1, hs]` stored as
    /// floats (network.md §4.4, including the +1 of the Patchifier and the stage-2 quirk of §4.3).
    pub fn select(
        &mut self,
        scores: &[f32],
        hs: usize,
        ws: usize,
        m: usize,
        rng: &mut impl Uniforms,
        out: &mut [[f32; 2]],
    ) -> Result<(), SelectError> {
        if m == 0 || !m.is_multiple_of(4) || out.len() < m {
            return Err(SelectError::BadCount(m));
        }
        if scores.len() != hs * ws {
            return Err(SelectError::Shape {
                len: scores.len(),
                hs,
                ws,
            });
        }
        let f = GRID * KERNEL;
        let (pad_h, pad_w) = ((f - hs % f) % f, (f - ws % f) % f);
        let (top, left) = (pad_h / 2, pad_w / 2);
        let (hp, wp) = (hs + pad_h, ws + pad_w);
        self.padded.clear();
        self.padded.resize(hp * wp, 0.0);
        for r in 0..hs {
            for c in 0..ws {
                self.padded[(r + top) * wp + c + left] = scores[r * ws + c] as f64;
            }
        }
        // Stage 1: 4×4 average pool, then draws without replacement per quadrant.
        let (h1, w1) = (hp / KERNEL, wp / KERNEL);
        let (h2, w2) = (h1 / GRID, w1 / GRID);
        let per = m / 4;
        if h2 * w2 < per {
            return Err(SelectError::TooFewCells {
                cells: h2 * w2,
                draws: per,
            });
        }
        self.pooled.clear();
        self.pooled.resize(h1 * w1, 0.0);
        for cy in 0..h1 {
            for cx in 0..w1 {
                let mut s = 0.0;
                for dy in 0..KERNEL {
                    for dx in 0..KERNEL {
                        s += self.padded[(cy * KERNEL + dy) * wp + cx * KERNEL + dx];
                    }
                }
                self.pooled[cy * w1 + cx] = s / 16.0;
            }
        }
        self.cells.clear();
        self.cells.resize(m, 0);
        for q in 0..4 {
            let (oy, ox) = ((q / 2) * h2, (q % 2) * w2);
            self.quad.clear();
            for y in 0..h2 {
                for x in 0..w2 {
                    self.quad.push(self.pooled[(oy + y) * w1 + ox + x] + EPS);
                }
            }
            for d in 0..per {
                let idx = draw(&mut self.quad, rng.next_uniform(), true);
                let (cy, cx) = (idx / w2 + oy, idx % w2 + ox);
                // Draw-major, quadrant-minor order (§4.2 step 5).
                self.cells[d * 4 + q] = cy * w1 + cx;
            }
        }
        // Stage 2: one element of the 4×4 window at Sp rows 4cy−1.., cols 4cx−1.. (§4.3 quirk).
        let mut win = [0.0f64; 16];
        for (i, o) in out[..m].iter_mut().enumerate() {
            let (cy, cx) = (self.cells[i] / w1, self.cells[i] % w1);
            for (k, wv) in win.iter_mut().enumerate() {
                let (r, c) = ((4 * cy + k / 4) as isize - 1, (4 * cx + k % 4) as isize - 1);
                let inside = r >= 0 && c >= 0 && (r as usize) < hp && (c as usize) < wp;
                *wv = if inside {
                    self.padded[r as usize * wp + c as usize]
                } else {
                    0.0
                } + EPS;
            }
            let k = draw(&mut win, rng.next_uniform(), false);
            let (yp, xp) = (4 * cy + k / 4, 4 * cx + k % 4);
            let x = (xp as isize - left as isize).clamp(0, ws as isize - 1);
            let y = (yp as isize - top as isize).clamp(0, hs as isize - 1);
            *o = [(x + 1) as f32, (y + 1) as f32];
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn selection_is_deterministic_in_range_and_prefers_high_scores() {
        let (hs, ws) = (30, 38);
        let mut scores = vec![0.01f32; hs * ws];
        // One hot region in the top-left quadrant.
        for r in 4..8 {
            for c in 4..8 {
                scores[r * ws + c] = 0.99;
            }
        }
        let mut sel = PatchSelector::new();
        let mut a = vec![[0.0; 2]; 16];
        let mut b = vec![[0.0; 2]; 16];
        sel.select(&scores, hs, ws, 16, &mut SplitMix64(1234), &mut a)
            .unwrap();
        sel.select(&scores, hs, ws, 16, &mut SplitMix64(1234), &mut b)
            .unwrap();
        assert_eq!(a, b);
        for &[x, y] in &a {
            assert!((1.0..=ws as f32).contains(&x) && (1.0..=hs as f32).contains(&y));
        }
        // Patch 0 is draw 0 of quadrant 0, which should land in the hot region (near 4..8, +1).
        let [x, y] = a[0];
        assert!(
            (4.0..=10.0).contains(&x) && (4.0..=10.0).contains(&y),
            "{x},{y}"
        );
        assert!(
            sel.select(&scores, hs, ws, 6, &mut SplitMix64(1), &mut a)
                .is_err()
        );
    }

    #[test]
    fn draw_without_replacement_never_repeats() {
        let mut w = vec![1.0, 0.0, 5.0, 2.0];
        let mut seen = vec![];
        for u in [0.99, 0.99, 0.99] {
            seen.push(draw(&mut w, u, true));
        }
        seen.sort();
        assert_eq!(seen, vec![0, 2, 3]);
    }
}
