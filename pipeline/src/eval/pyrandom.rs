//! CPython's `random` module, only as far as the TUM RGB-D `evaluate_rpe.py` uses it:
//! `random.seed(int)`, `randint`, `sample` (Mersenne Twister MT19937 with CPython's seeding
//! and rejection sampling), so that pair subsets drawn by that script are reproduced exactly.

const N: usize = 624;
const M: usize = 397;
const MATRIX_A: u32 = 0x9908_b0df;
const UPPER_MASK: u32 = 0x8000_0000;
const LOWER_MASK: u32 = 0x7fff_ffff;

/// CPython's `random.Random` state.
pub(crate) struct PyRandom {
    mt: Box<[u32; N]>,
    mti: usize,
}

impl PyRandom {
    /// `random.seed(seed)` for a non-negative integer below 2³²... and beyond: the seed's
    /// absolute value is split into 32-bit words, least significant first, as CPython does.
    pub(crate) fn seeded(seed: u64) -> PyRandom {
        let mut key = vec![seed as u32];
        if seed >> 32 != 0 {
            key.push((seed >> 32) as u32);
        }
        let mut r = PyRandom {
            mt: Box::new([0; N]),
            mti: N,
        };
        r.init_by_array(&key);
        r
    }

    fn init_genrand(&mut self, s: u32) {
        self.mt[0] = s;
        for i in 1..N {
            let prev = self.mt[i - 1];
            self.mt[i] = 1_812_433_253u32
                .wrapping_mul(prev ^ (prev >> 30))
                .wrapping_add(i as u32);
        }
        self.mti = N;
    }

    fn init_by_array(&mut self, key: &[u32]) {
        self.init_genrand(19_650_218);
        let mut i = 1usize;
        let mut j = 0usize;
        for _ in 0..N.max(key.len()) {
            let prev = self.mt[i - 1];
            self.mt[i] = (self.mt[i] ^ (prev ^ (prev >> 30)).wrapping_mul(1_664_525))
                .wrapping_add(key[j])
                .wrapping_add(j as u32);
            i += 1;
            j += 1;
            if i >= N {
                self.mt[0] = self.mt[N - 1];
                i = 1;
            }
            if j >= key.len() {
                j = 0;
            }
        }
        for _ in 0..N - 1 {
            let prev = self.mt[i - 1];
            self.mt[i] = (self.mt[i] ^ (prev ^ (prev >> 30)).wrapping_mul(1_566_083_941))
                .wrapping_sub(i as u32);
            i += 1;
            if i >= N {
                self.mt[0] = self.mt[N - 1];
                i = 1;
            }
        }
        self.mt[0] = 0x8000_0000;
    }

    fn genrand_u32(&mut self) -> u32 {
        let mag = |y: u32| if y & 1 == 1 { MATRIX_A } else { 0 };
        if self.mti >= N {
            for kk in 0..N - M {
                let y = (self.mt[kk] & UPPER_MASK) | (self.mt[kk + 1] & LOWER_MASK);
                self.mt[kk] = self.mt[kk + M] ^ (y >> 1) ^ mag(y);
            }
            for kk in N - M..N - 1 {
                let y = (self.mt[kk] & UPPER_MASK) | (self.mt[kk + 1] & LOWER_MASK);
                self.mt[kk] = self.mt[kk + M - N] ^ (y >> 1) ^ mag(y);
            }
            let y = (self.mt[N - 1] & UPPER_MASK) | (self.mt[0] & LOWER_MASK);
            self.mt[N - 1] = self.mt[M - 1] ^ (y >> 1) ^ mag(y);
            self.mti = 0;
        }
        let mut y = self.mt[self.mti];
        self.mti += 1;
        y ^= y >> 11;
        y ^= (y << 7) & 0x9d2c_5680;
        y ^= (y << 15) & 0xefc6_0000;
        y ^= y >> 18;
        y
    }

    /// `getrandbits(k)` for `1 ≤ k ≤ 32`.
    fn getrandbits(&mut self, k: u32) -> u32 {
        self.genrand_u32() >> (32 - k)
    }

    /// `_randbelow_with_getrandbits(n)`: uniform in `[0, n)`, `0 < n < 2³²`.
    pub(crate) fn randbelow(&mut self, n: u32) -> u32 {
        let k = 32 - n.leading_zeros(); // n.bit_length()
        let mut r = self.getrandbits(k);
        while r >= n {
            r = self.getrandbits(k);
        }
        r
    }

    /// `randint(0, n − 1)` = `randrange(n)`.
    pub(crate) fn randint_below(&mut self, n: u32) -> u32 {
        self.randbelow(n)
    }

    /// The indices `random.sample(range(n), k)` would return, in CPython's order (pool
    /// method for small populations, set-based rejection otherwise).
    pub(crate) fn sample_indices(&mut self, n: u32, k: usize) -> Vec<usize> {
        let mut setsize = 21usize;
        if k > 5 {
            let exp = ((k as f64 * 3.0).ln() / 4f64.ln()).ceil() as u32;
            setsize += 4usize.pow(exp);
        }
        let mut out = Vec::with_capacity(k);
        if n as usize <= setsize {
            let mut pool: Vec<usize> = (0..n as usize).collect();
            for i in 0..k {
                let j = self.randbelow(n - i as u32) as usize;
                out.push(pool[j]);
                pool[j] = pool[n as usize - i - 1];
            }
        } else {
            let mut selected = std::collections::HashSet::with_capacity(k);
            for _ in 0..k {
                let mut j = self.randbelow(n) as usize;
                while selected.contains(&j) {
                    j = self.randbelow(n) as usize;
                }
                selected.insert(j);
                out.push(j);
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn first_outputs_of_seed_zero_match_cpython() {
        // CPython: random.seed(0); [random.getrandbits(32) for _ in range(3)]
        let mut r = PyRandom::seeded(0);
        let got: Vec<u32> = (0..3).map(|_| r.getrandbits(32)).collect();
        assert_eq!(got, vec![3_626_764_237, 1_654_615_998, 3_255_389_356]);
    }

    #[test]
    fn sample_and_randint_match_cpython() {
        // CPython 3.11: random.seed(0); random.sample(range(100), 5), random.randint(0, 9)
        let mut r = PyRandom::seeded(0);
        assert_eq!(r.sample_indices(100, 5), vec![49, 97, 53, 5, 33]);
        assert_eq!(r.randint_below(10), 8);
        // The set-based branch: random.seed(0); random.sample(range(70000), 3)
        let mut r = PyRandom::seeded(0);
        assert_eq!(r.sample_indices(70_000, 3), vec![50_494, 55_125, 5_306]);
    }
}
