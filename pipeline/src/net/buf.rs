//! A growable f32 buffer whose data starts on a 64-byte boundary (one cache line, one AVX-512
//! vector): the planes and scratch of the encoders. A `Vec<f32>` from the system allocator is
//! only 16-byte aligned for large sizes, so every full-vector load and store of a plane row
//! would straddle two cache lines.

use std::ops::{Deref, DerefMut};

/// Floats per 64 bytes.
const LINE: usize = 16;

/// `len` floats, 64-byte aligned, zero when first grown (see the module documentation).
#[derive(Debug, Default)]
pub(crate) struct AlignedBuf {
    v: Vec<f32>,
    off: usize,
    len: usize,
}

impl AlignedBuf {
    /// Floats held.
    #[cfg(test)]
    pub(crate) fn len(&self) -> usize {
        self.len
    }

    /// Grows to at least `n` floats (zero-filled; a no-op when it already holds `n`, so the
    /// steady state allocates nothing). Growing does not keep the old contents.
    pub(crate) fn grow(&mut self, n: usize) {
        if self.len >= n {
            return;
        }
        self.v = vec![0.0; n + LINE];
        // A Vec<f32>'s data is 4-byte aligned, so the distance to the next line is whole floats.
        self.off = (self.v.as_ptr() as usize).wrapping_neg() % 64 / 4;
        self.len = n;
    }
}

impl Deref for AlignedBuf {
    type Target = [f32];

    fn deref(&self) -> &[f32] {
        &self.v[self.off..self.off + self.len]
    }
}

impl DerefMut for AlignedBuf {
    fn deref_mut(&mut self) -> &mut [f32] {
        &mut self.v[self.off..self.off + self.len]
    }
}

#[cfg(test)]
mod tests {
    use super::AlignedBuf;

    #[test]
    fn starts_on_a_cache_line_and_grows_only_when_asked_for_more() {
        let mut b = AlignedBuf::default();
        assert!(b.is_empty());
        for n in [1, 15, 16, 1000, 300_000] {
            b.grow(n);
            assert!(b.len() >= n);
            assert_eq!(b.as_ptr() as usize % 64, 0, "{n} floats");
            assert!(b.iter().all(|&v| v == 0.0));
        }
        b[0] = 3.0;
        let p = b.as_ptr();
        b.grow(10);
        assert_eq!((b.as_ptr(), b[0], b.len()), (p, 3.0, 300_000));
    }
}
