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

/// `y[e][out] = x[e][in] · wᵀ` with `w` a PyTorch Linear weight `[out][in]` (row-major).
pub(crate) fn linear_gemm(
    y: &mut [f32],
    x: &[f32],
    w: &[f32],
    rows: usize,
    d_in: usize,
    d_out: usize,
    threads: Threads,
) {
    if rows == 0 {
        return;
    }
    let x = MatRef::from_row_major_slice(&x[..rows * d_in], rows, d_in);
    let wt = MatRef::from_row_major_slice(&w[..d_out * d_in], d_out, d_in).transpose();
    let d = MatMut::from_row_major_slice_mut(&mut y[..rows * d_out], rows, d_out);
    matmul(d, Accum::Replace, x, wt, 1.0f32, threads.par());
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
        let mut y = vec![0.0; m * 3];
        let w: Vec<f32> = (0..3 * k).map(|i| i as f32 * 0.1).collect();
        linear_gemm(&mut y, &a, &w, m, k, 3, Threads::Single);
        for i in 0..m {
            for o in 0..3 {
                let r: f32 = (0..k).map(|p| a[i * k + p] * w[o * k + p]).sum();
                assert!((y[i * 3 + o] - r).abs() < 1e-5);
            }
        }
    }
}
