//! Branch-free `exp` that vectorises (Cephes `expf` polynomial, ≤ 2 ulp on the clamped range),
//! inlined into the row kernels of `rowops`, which are built for AVX2/FMA too and picked at run
//! time; and the run-time pick of those vector kernels.

const LOG2E: f32 = std::f32::consts::LOG2_E;
// ln 2 split in a short high part and a correction (Cody–Waite), as in Cephes expf.
const LN2_HI: f32 = 0.693_359_4;
const LN2_LO: f32 = -2.121_944_4e-4;

#[inline(always)]
pub(crate) fn exp1(x: f32) -> f32 {
    // Above 88 the 2ⁿ scale would need n = 128 (not a normal exponent); below −87.3 the result
    // would be subnormal: clamp both (e⁸⁸ ≈ 1.65e38, e^−87.3 ≈ 1.1e−38).
    let x = x.clamp(-87.3, 88.0);
    let n = (x * LOG2E + 0.5).floor();
    let r = x - n * LN2_HI - n * LN2_LO;
    let mut p = 1.987_569_1e-4f32;
    p = p.mul_add(r, 1.398_2e-3);
    p = p.mul_add(r, 8.333_452e-3);
    p = p.mul_add(r, 4.166_579_6e-2);
    p = p.mul_add(r, 1.666_666_5e-1);
    p = p.mul_add(r, 0.5); // Cephes: 5.0000001201e-1, which rounds to 0.5 in f32
    let y = p.mul_add(r * r, r) + 1.0;
    y * f32::from_bits(((n as i32 + 127) as u32) << 23)
}

/// The widest vector kernels the network may use: what the CPU offers, capped by the
/// environment variable `SDEVO_SIMD` (`portable`, `avx2` or `avx512`), read once. The cap lets
/// one machine test every kernel path (CI runs the parity tests with `SDEVO_SIMD=portable` and
/// `avx2`); users never need it.
#[derive(Copy, Clone, Debug, PartialEq, Eq, PartialOrd, Ord)]
pub(crate) enum Simd {
    /// Plain Rust (any CPU, e.g. ARM Jetsons).
    Portable,
    /// AVX2 + FMA.
    Avx2,
    /// AVX-512F (and AVX2 + FMA).
    Avx512,
}

pub(crate) fn simd() -> Simd {
    static LEVEL: std::sync::OnceLock<Simd> = std::sync::OnceLock::new();
    *LEVEL.get_or_init(|| {
        #[cfg(target_arch = "x86_64")]
        let cpu = if std::arch::is_x86_feature_detected!("avx512f")
            && std::arch::is_x86_feature_detected!("avx2")
            && std::arch::is_x86_feature_detected!("fma")
        {
            Simd::Avx512
        } else if std::arch::is_x86_feature_detected!("avx2")
            && std::arch::is_x86_feature_detected!("fma")
        {
            Simd::Avx2
        } else {
            Simd::Portable
        };
        #[cfg(not(target_arch = "x86_64"))]
        let cpu = Simd::Portable;
        let cap = match std::env::var("SDEVO_SIMD").as_deref() {
            Ok("portable") => Simd::Portable,
            Ok("avx2") => Simd::Avx2,
            _ => Simd::Avx512,
        };
        cpu.min(cap)
    })
}

/// Prefetches the cache line of `p` with intent to write (`PREFETCHW`: the line arrives owned,
/// so the stores that follow need no read for ownership of their own). Only called from the
/// AVX-512 kernels: every CPU with AVX-512 has the instruction (CPUID `PRFCHW`). A prefetch never faults and has no other effect, so any address is allowed.
#[cfg(target_arch = "x86_64")]
#[inline(always)]
pub(crate) fn prefetch_write(p: *mut f32) {
    // SAFETY: PREFETCHW reads no memory architecturally, writes none, cannot fault and leaves
    // the flags alone (the options say so).
    unsafe {
        std::arch::asm!(
            "prefetchw [{p}]",
            p = in(reg) p,
            options(nostack, preserves_flags, readonly)
        )
    };
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn exp_is_accurate() {
        let mut worst = 0.0f64;
        let mut xs: Vec<f32> = (-8000..8000).map(|i| i as f32 * 0.01).collect();
        let orig = xs.clone();
        xs.iter_mut().for_each(|x| *x = exp1(*x));
        for (&x, &y) in orig.iter().zip(&xs) {
            let r = (x as f64).exp();
            worst = worst.max(((y as f64 - r) / r).abs());
        }
        assert!(worst < 3e-7, "worst relative error {worst:e}");
        let mut e = [-1000.0f32, 1000.0];
        e.iter_mut().for_each(|x| *x = exp1(*x));
        assert!(e[0] >= 0.0 && e[0] < 1e-37 && e[1].is_finite() && e[1] > 1e38);
    }
}
