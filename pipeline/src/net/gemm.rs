//! Thin wrappers over faer's f32 GEMM for the two shapes the network needs.

use faer::linalg::matmul::matmul;
use faer::{Accum, MatMut, MatRef, Par};

/// How many threads one GEMM may use. faer splits a GEMM over rayon's global pool; the pipeline
/// never spawns threads itself.
#[derive(Copy, Clone, Debug, PartialEq, Eq)]
pub enum Threads {
    /// One thread (deterministic-test mode, and the mode for tiny GEMMs).
    Single,
    /// All threads of rayon's global pool. Not allocation-free: faer's parallel GEMM allocates
    /// its rayon job bookkeeping on every call (tests/no_alloc.rs checks `Single` only).
    All,
}

impl Threads {
    pub(crate) fn par(self) -> Par {
        match self {
            Threads::Single => Par::Seq,
            Threads::All => Par::rayon(0),
        }
    }
}

/// `dst[m][n] (row stride ldd) = a[m][k] · b[k][n]`, all row-major; `b` rows have stride `ldb`.
#[allow(clippy::too_many_arguments)]
pub(crate) fn gemm_rm(
    dst: &mut [f32],
    ldd: usize,
    a: &[f32],
    b: &[f32],
    ldb: usize,
    m: usize,
    k: usize,
    n: usize,
    threads: Threads,
) {
    if m == 0 || n == 0 {
        return;
    }
    let a = MatRef::from_row_major_slice(&a[..m * k], m, k);
    let b = MatRef::from_row_major_slice_with_stride(&b[..(k - 1) * ldb + n], k, n, ldb);
    // A row-major view with a row stride, built as the transpose of a column-major one: faer
    // 0.24.4's `from_row_major_slice_with_stride_mut` swaps the strides (it builds a
    // column-major view), which writes out of bounds.
    let d =
        MatMut::from_column_major_slice_with_stride_mut(&mut dst[..(m - 1) * ldd + n], n, m, ldd)
            .transpose_mut();
    matmul(d, Accum::Replace, a, b, 1.0f32, threads.par());
}

/// Rows below which one thread does a `linear_gemm` half alone: at a few hundred rows faer's
/// sequential kernel is at its peak, and a split costs a fork-join.
const MIN_SPLIT_ROWS: usize = 128;

/// `y[e][out] = x[e][in] · wᵀ` with `w` a PyTorch Linear weight `[out][in]` (row-major); with
/// `accumulate` the product is added to `y` instead.
///
/// With [`Threads::All`] the rows are split in halves, recursively, one half per share of the
/// threads, and every leaf runs faer's sequential kernel: the shapes of the update operator
/// (~1,000 × 384 · 384 × 384) are too small for faer's own parallel split to pay off, while a
/// row block of a few hundred rows runs at the single-core peak.
#[allow(clippy::too_many_arguments)]
pub(crate) fn linear_gemm(
    y: &mut [f32],
    x: &[f32],
    w: &[f32],
    rows: usize,
    d_in: usize,
    d_out: usize,
    accumulate: bool,
    threads: Threads,
) {
    if rows == 0 {
        return;
    }
    linear_split(
        &mut y[..rows * d_out],
        &x[..rows * d_in],
        &w[..d_out * d_in],
        rows,
        d_in,
        d_out,
        accumulate,
        threads.par(),
    );
}

#[allow(clippy::too_many_arguments)]
fn linear_split(
    y: &mut [f32],
    x: &[f32],
    w: &[f32],
    rows: usize,
    d_in: usize,
    d_out: usize,
    accumulate: bool,
    par: Par,
) {
    let parts = par.degree();
    if parts > 1 && rows >= 2 * MIN_SPLIT_ROWS {
        // Halves of whole 16-row blocks; `join_raw` (faer's own fork-join, the one its parallel
        // kernels use) gives each half its share of the threads.
        let top = (rows / 2).div_ceil(16) * 16;
        let (y0, y1) = y.split_at_mut(top * d_out);
        let (x0, x1) = x.split_at(top * d_in);
        faer::utils::thread::join_raw(
            |p| linear_split(y0, x0, w, top, d_in, d_out, accumulate, p),
            |p| linear_split(y1, x1, w, rows - top, d_in, d_out, accumulate, p),
            par,
        );
        return;
    }
    let x = MatRef::from_row_major_slice(x, rows, d_in);
    let wt = MatRef::from_row_major_slice(w, d_out, d_in).transpose();
    let d = MatMut::from_row_major_slice_mut(y, rows, d_out);
    let acc = if accumulate {
        Accum::Add
    } else {
        Accum::Replace
    };
    matmul(d, acc, x, wt, 1.0f32, Par::Seq);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gemm_matches_naive() {
        let (m, k, n) = (5, 7, 9);
        let a: Vec<f32> = (0..m * k).map(|i| (i as f32 * 0.37).sin()).collect();
        let b: Vec<f32> = (0..k * 12).map(|i| (i as f32 * 0.11).cos()).collect();
        let mut d = vec![0.0; m * 10];
        gemm_rm(&mut d, 10, &a, &b, 12, m, k, n, Threads::All);
        for i in 0..m {
            for j in 0..n {
                let r: f32 = (0..k).map(|p| a[i * k + p] * b[p * 12 + j]).sum();
                assert!((d[i * 10 + j] - r).abs() < 1e-5);
            }
        }
        // linear_gemm, sequential and split over the threads (600 rows: split once on two
        // threads), replacing and accumulating.
        let (m, k) = (600, 7);
        let a: Vec<f32> = (0..m * k).map(|i| (i as f32 * 0.37).sin()).collect();
        let w: Vec<f32> = (0..3 * k).map(|i| i as f32 * 0.1).collect();
        for th in [Threads::Single, Threads::All] {
            let mut y = vec![1.0; m * 3];
            linear_gemm(&mut y, &a, &w, m, k, 3, false, th);
            let mut z = vec![1.0; m * 3];
            linear_gemm(&mut z, &a, &w, m, k, 3, true, th);
            for i in 0..m {
                for o in 0..3 {
                    let r: f32 = (0..k).map(|p| a[i * k + p] * w[o * k + p]).sum();
                    assert!((y[i * 3 + o] - r).abs() < 1e-5);
                    assert!((z[i * 3 + o] - 1.0 - r).abs() < 1e-5);
                }
            }
        }
    }
}
