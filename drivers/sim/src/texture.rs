//! Procedural textures with natural-image statistics and their mip-mapped sampling.
//!
//! The main generator is the dead-leaves model (Matheron; Lee, Mumford, Huang 2001, "Occlusion
//! models for natural images"): opaque shapes whose sizes follow `p(r) ∝ r⁻³` are stacked until
//! the plane is covered. It is scale invariant, so its power spectrum falls as `1/f²` like that
//! of natural images, and it has sharp occlusion edges everywhere — the two properties an event
//! network learns from. Edges are anti-aliased by analytic coverage; a low-amplitude fractal
//! noise adds the fine texture found inside real surfaces. Textures are square, a power of two
//! wide, and tile seamlessly.

use crate::rng::{Rng, hash2, unit_f64};

/// Index of a texture in its [`crate::Scene`].
pub type TextureId = usize;

/// A square, seamlessly tiling grey-level texture (linear reflectance in `(0, 1]`) with its
/// mip-map pyramid (2×2 box filter per level).
///
/// Sampling reads the pyramid as `u16` (reflectance × 65535, one flat array, level after
/// level): half the memory traffic of `f32`, and a quantisation step of 1.5·10⁻⁵ that is
/// 10⁻³ of a contrast threshold even at 1 % reflectance.
#[derive(Clone, Debug)]
pub struct Texture {
    size_log2: u32,
    texels: Vec<f32>,
    mean: f32,
    /// Every level, quantised, level 0 first, plus one padding texel at the end (the AVX2
    /// path gathers 32 bits at a texel's address and keeps the low 16).
    pyramid: Vec<u16>,
    /// Start of each level in `pyramid`.
    level_start: Vec<usize>,
    /// The same as `i32`, for the AVX2 path's gathers.
    level_start32: Vec<i32>,
}

/// Scale of the quantised texels.
pub(crate) const TEXEL_SCALE: f32 = 65535.0;
/// log₂ of the side of the square blocks each level is stored in (8×8 `u16` = two cache
/// lines): the 2×2 footprint of a bilinear fetch then nearly always lies in one block, where
/// row-major storage needs a second cache line (a row of a 1024² texture apart) for every fetch.
pub(crate) const BLOCK_LOG2: u32 = 3;

/// Position of texel `(x, y)` (`x, y < 2^size_log2`) in a level stored in square blocks.
#[inline]
fn blocked(x: usize, y: usize, size_log2: u32) -> usize {
    let b = BLOCK_LOG2.min(size_log2);
    let m = (1usize << b) - 1;
    ((((y >> b) << (size_log2 - b)) | (x >> b)) << (2 * b)) | ((y & m) << b) | (x & m)
}

/// One level (row-major `f32`, `2^size_log2` wide) appended to `out`, quantised and blocked.
fn push_level(out: &mut Vec<u16>, level: &[f32], size_log2: u32) {
    let start = out.len();
    let s = 1usize << size_log2;
    out.resize(start + s * s, 0);
    for y in 0..s {
        for x in 0..s {
            let t = level[y * s + x];
            out[start + blocked(x, y, size_log2)] =
                (t.clamp(0.0, 1.0) * TEXEL_SCALE).round() as u16;
        }
    }
}

impl Texture {
    /// Builds a texture from `size × size` texels in row-major order.
    ///
    /// # Panics
    /// If `size` is not a power of two or `texels.len() != size²` (callers construct both).
    pub fn from_texels(size: usize, texels: Vec<f32>) -> Texture {
        assert!(
            size.is_power_of_two(),
            "texture size {size} must be a power of two"
        );
        assert_eq!(texels.len(), size * size, "texel count");
        let mut pyramid: Vec<u16> = Vec::with_capacity(size * size * 4 / 3 + 1);
        let mut level_start = vec![0];
        let size_log2 = size.trailing_zeros();
        push_level(&mut pyramid, &texels, size_log2);
        let mut prev = texels.clone();
        let mut s = size;
        while s > 1 {
            let h = s / 2;
            let mut next = vec![0.0f32; h * h];
            for y in 0..h {
                for x in 0..h {
                    let i = 2 * y * s + 2 * x;
                    next[y * h + x] =
                        0.25 * (prev[i] + prev[i + 1] + prev[i + s] + prev[i + s + 1]);
                }
            }
            level_start.push(pyramid.len());
            push_level(&mut pyramid, &next, h.trailing_zeros());
            prev = next;
            s = h;
        }
        pyramid.push(0);
        let level_start32 = level_start
            .iter()
            .map(|&s| i32::try_from(s).expect("texture pyramid below 2^31 texels"))
            .collect();
        Texture {
            size_log2,
            texels,
            mean: prev[0],
            pyramid,
            level_start,
            level_start32,
        }
    }

    /// log₂ of the width.
    #[inline]
    pub(crate) fn size_log2(&self) -> u32 {
        self.size_log2
    }

    /// The quantised pyramid (with its padding texel) and the start of each level, for the
    /// AVX2 sampler.
    #[inline]
    pub(crate) fn pyramid_parts(&self) -> (&[u16], &[i32]) {
        (&self.pyramid, &self.level_start32)
    }

    /// Width (and height) in texels.
    pub fn size(&self) -> usize {
        1 << self.size_log2
    }

    /// The full-resolution texels, row-major.
    pub fn texels(&self) -> &[f32] {
        &self.texels
    }

    /// Mean reflectance (the last mip level).
    pub fn mean(&self) -> f32 {
        self.mean
    }

    /// Trilinear sample at texel coordinates `(u, v)` (level-0 texels, wrapping) and level of
    /// detail `lod` = log₂(pixel footprint in texels), clamped to the pyramid.
    pub fn sample(&self, u: f64, v: f64, lod: f32) -> f32 {
        let size = self.size() as f64;
        self.sample_tile(u.rem_euclid(size) as f32, v.rem_euclid(size) as f32, lod)
    }

    /// [`Texture::sample`] for non-negative coordinates (any multiple of the size may be
    /// added: the fetches wrap), in `f32`: what the renderer calls per ray.
    #[inline]
    pub(crate) fn sample_tile(&self, u: f32, v: f32, lod: f32) -> f32 {
        let max_level = self.size_log2 as usize;
        let lod = lod.clamp(0.0, max_level as f32);
        let l0 = lod as usize;
        let f = lod - l0 as f32;
        let a = self.bilinear(l0, u, v);
        if f <= 1e-3 || l0 >= max_level {
            return a * (1.0 / TEXEL_SCALE);
        }
        let b = self.bilinear(l0 + 1, u, v);
        (a + (b - a) * f) * (1.0 / TEXEL_SCALE)
    }

    /// Bilinear sample of `level` at level-0 coordinates `u, v ≥ 0`, in texel units.
    #[inline(always)]
    fn bilinear(&self, level: usize, u: f32, v: f32) -> f32 {
        let scale = 1.0 / (1u32 << level) as f32;
        // +0.5 instead of −0.5: positive, so truncation is floor; the index is one too high.
        let x = u * scale + 0.5;
        let y = v * scale + 0.5;
        let (xi, yi) = (x as u32, y as u32);
        let fx = x - xi as f32;
        let fy = y - yi as f32;
        let l = self.size_log2 - level as u32;
        let b = BLOCK_LOG2.min(l);
        let mask = (1u32 << l) - 1;
        let m = (1u32 << b) - 1;
        // `blocked(x, y)` is the sum of a part of x and a part of y (disjoint bit fields).
        let px = |x: u32| {
            let x = x & mask;
            (((x >> b) << (2 * b)) | (x & m)) as usize
        };
        let py = |y: u32| {
            let y = y & mask;
            (((y >> b) << (l + b)) | ((y & m) << b)) as usize
        };
        let (xa, xb) = (px(xi.wrapping_sub(1)), px(xi));
        let (ya, yb) = (py(yi.wrapping_sub(1)), py(yi));
        let start = self.level_start[level];
        let len = 1usize << (2 * l);
        let t = &self.pyramid[start..start + len];
        let at = |i: usize| t[i & (len - 1)] as f32;
        let (t00, t01) = (at(ya + xa), at(ya + xb));
        let (t10, t11) = (at(yb + xa), at(yb + xb));
        let top = t00 + (t01 - t00) * fx;
        let bot = t10 + (t11 - t10) * fx;
        top + (bot - top) * fy
    }
}

/// Which procedural pattern to generate.
#[derive(Copy, Clone, Debug, PartialEq, Eq)]
pub enum TextureKind {
    /// Dead leaves of disks: natural, organic surfaces (posters, plants, clutter).
    DeadLeaves,
    /// Dead leaves of rotated rectangles: man-made clutter (book spines, labels, shelves).
    Rectangles,
    /// Bricks or tiles with mortar lines and per-brick reflectance.
    Bricks,
    /// Facade: a wall with a grid of dark windows (street scenes).
    Facade,
    /// Asphalt with painted dashed lane lines along the texture's `v` axis.
    Road,
    /// Fractal value noise only: plaster, carpet (no sharp edges).
    Noise,
    /// Checkerboard of 64-texel squares, reflectance 0.15 / 0.8 (tests, calibration targets).
    Checker,
    /// Two halves, reflectance 0.1 for `u < size/2`, 0.8 above (tests: one straight edge).
    Step,
}

impl TextureKind {
    /// Every kind, for the random scene generator.
    pub const ALL_NATURAL: [TextureKind; 6] = [
        TextureKind::DeadLeaves,
        TextureKind::Rectangles,
        TextureKind::Bricks,
        TextureKind::Facade,
        TextureKind::Road,
        TextureKind::Noise,
    ];
}

/// Reflectance range of leaves, log-uniform: the range of matte paints and papers (~4 % black
/// paper to ~90 % white paper).
const ALBEDO_MIN: f64 = 0.04;
const ALBEDO_MAX: f64 = 0.9;
/// Transmittance below which a texel counts as covered by the leaves in front.
const COVERED: f32 = 0.004;

/// Generates a `size × size` texture (`size` a power of two ≥ 64) of `kind` from `rng`.
pub fn generate(kind: TextureKind, size: usize, rng: &mut Rng) -> Texture {
    generate_with_contrast(kind, size, 1.0, rng)
}

/// Like [`generate`], with the log-reflectance spread scaled by `contrast` around its mean
/// (1 = the full range of paints and papers; 0.3–0.5 for plain walls and ceilings, whose
/// gentle texture is what keeps real indoor event rates in the low millions per second).
pub fn generate_with_contrast(
    kind: TextureKind,
    size: usize,
    contrast: f32,
    rng: &mut Rng,
) -> Texture {
    let size = size.next_power_of_two().max(64);
    let noise_seed = rng.next_u64();
    let mut texels = match kind {
        TextureKind::DeadLeaves => dead_leaves(size, false, rng),
        TextureKind::Rectangles => dead_leaves(size, true, rng),
        TextureKind::Bricks => bricks(size, rng),
        TextureKind::Facade => facade(size, rng),
        TextureKind::Road => road(size, rng),
        TextureKind::Noise => {
            let base = rng.log_range(0.15, 0.7) as f32;
            vec![base; size * size]
        }
        TextureKind::Checker => (0..size * size)
            .map(|i| {
                if ((i % size) / 64 + (i / size) / 64).is_multiple_of(2) {
                    0.15
                } else {
                    0.8
                }
            })
            .collect(),
        TextureKind::Step => (0..size * size)
            .map(|i| if i % size < size / 2 { 0.1 } else { 0.8 })
            .collect(),
    };
    if contrast != 1.0 {
        let mean_log =
            texels.iter().map(|t| t.max(1e-3).ln() as f64).sum::<f64>() / texels.len() as f64;
        let m = mean_log as f32;
        for t in texels.iter_mut() {
            *t = (m + contrast * (t.max(1e-3).ln() - m)).exp().min(1.0);
        }
    }
    // Fine texture inside regions: multiplicative fractal noise, ±4 % (±20 % for plain
    // noise). Stronger fine texture makes every pixel fire and event rates several times those
    // of real sensors.
    let amp: f32 = match kind {
        TextureKind::Checker | TextureKind::Step => 0.0,
        TextureKind::Noise => 0.2,
        _ => 0.04,
    };
    if amp > 0.0 {
        let octaves = fbm_octaves(size, noise_seed);
        for y in 0..size {
            for x in 0..size {
                let n = fbm(x as f64, y as f64, size, &octaves) as f32;
                let t = &mut texels[y * size + x];
                *t = (*t * (1.0 + amp * n)).clamp(0.01, 1.0);
            }
        }
    }
    Texture::from_texels(size, texels)
}

/// Samples a leaf radius from `p(r) ∝ r⁻³` on `[r_min, r_max]` (inverse CDF).
fn leaf_radius(rng: &mut Rng, r_min: f64, r_max: f64) -> f64 {
    let a = r_min.powi(-2);
    let b = r_max.powi(-2);
    (a - rng.f64() * (a - b)).powf(-0.5)
}

/// Front-to-back dead leaves with analytic anti-aliasing: each texel accumulates colour with its
/// remaining transmittance until the leaves in front cover it.
fn dead_leaves(size: usize, rectangles: bool, rng: &mut Rng) -> Vec<f32> {
    let n = size * size;
    let mask = size as i64 - 1;
    let mut colour = vec![0.0f32; n];
    let mut trans = vec![1.0f32; n];
    let mut open = n;
    // Leaves from 2 texels up to a fifth of the tile: 6–7 octaves of scale invariance.
    let r_min = 2.0;
    let r_max = size as f64 / 5.0;
    let max_leaves = 60 * size;
    let mut sum_albedo = 0.0;
    let mut leaves = 0usize;
    while open > 0 && leaves < max_leaves {
        leaves += 1;
        let r = leaf_radius(rng, r_min, r_max);
        let cx = rng.f64() * size as f64;
        let cy = rng.f64() * size as f64;
        let albedo = rng.log_range(ALBEDO_MIN, ALBEDO_MAX) as f32;
        sum_albedo += albedo as f64;
        // Rectangles: aspect 0.2..1, mostly axis-aligned like man-made objects.
        let (hw, hh, cos, sin) = if rectangles {
            let aspect = rng.range(0.2, 1.0);
            let angle = if rng.chance(0.7) {
                0.0
            } else {
                rng.range(0.0, std::f64::consts::PI)
            };
            let (hw, hh) = if rng.chance(0.5) {
                (r, r * aspect)
            } else {
                (r * aspect, r)
            };
            (hw, hh, angle.cos(), angle.sin())
        } else {
            (r, r, 1.0, 0.0)
        };
        let reach = if rectangles {
            (hw * hw + hh * hh).sqrt()
        } else {
            r
        } + 1.0;
        let (x0, x1) = ((cx - reach).floor() as i64, (cx + reach).ceil() as i64);
        let (y0, y1) = ((cy - reach).floor() as i64, (cy + reach).ceil() as i64);
        for iy in y0..=y1 {
            let dy = iy as f64 + 0.5 - cy;
            let row = ((iy & mask) as usize) * size;
            for ix in x0..=x1 {
                let idx = row + (ix & mask) as usize;
                let t = trans[idx];
                if t <= COVERED {
                    continue;
                }
                let dx = ix as f64 + 0.5 - cx;
                // Signed distance (texels) to the leaf outline, negative inside.
                let d = if rectangles {
                    let lx = (cos * dx + sin * dy).abs() - hw;
                    let ly = (-sin * dx + cos * dy).abs() - hh;
                    lx.max(ly)
                } else {
                    (dx * dx + dy * dy).sqrt() - r
                };
                let alpha = (0.5 - d).clamp(0.0, 1.0) as f32;
                if alpha <= 0.0 {
                    continue;
                }
                colour[idx] += t * alpha * albedo;
                let nt = t * (1.0 - alpha);
                trans[idx] = nt;
                if nt <= COVERED {
                    open -= 1;
                }
            }
        }
    }
    // Whatever the cap left uncovered sees the mean leaf (far background of the stack).
    let mean = (sum_albedo / leaves.max(1) as f64) as f32;
    for (c, t) in colour.iter_mut().zip(&trans) {
        *c += t * mean;
    }
    colour
}

fn bricks(size: usize, rng: &mut Rng) -> Vec<f32> {
    let bw = (size / 8).max(8);
    let bh = (size / 24).max(4);
    let mortar = (size / 256).max(1);
    let mortar_albedo = rng.range(0.4, 0.75) as f32;
    let rows = size.div_ceil(bh);
    let cols = size / bw;
    let albedos: Vec<f32> = (0..rows * cols)
        .map(|_| rng.log_range(0.12, 0.5) as f32)
        .collect();
    let mut out = vec![0.0f32; size * size];
    for y in 0..size {
        let row = y / bh;
        let offset = if row.is_multiple_of(2) { 0 } else { bw / 2 };
        for x in 0..size {
            let xs = (x + offset) % size;
            let col = xs / bw;
            let in_mortar = y % bh < mortar || xs % bw < mortar;
            out[y * size + x] = if in_mortar {
                mortar_albedo
            } else {
                albedos[(row % rows) * cols + col % cols]
            };
        }
    }
    out
}

fn facade(size: usize, rng: &mut Rng) -> Vec<f32> {
    // A wall of dead-leaves rectangles (weathering, signs) with a grid of windows in front.
    let mut out = dead_leaves(size, true, rng);
    for t in out.iter_mut() {
        *t = 0.35 + 0.4 * (*t - 0.3); // low-contrast plaster
    }
    let cells = [4usize, 8][rng.below(2)];
    let cell = size / cells;
    let (ww, wh) = (
        (cell as f64 * rng.range(0.35, 0.6)) as usize,
        (cell as f64 * rng.range(0.4, 0.7)) as usize,
    );
    let frame = (cell / 32).max(1);
    for cy in 0..cells {
        for cx in 0..cells {
            let lit = rng.chance(0.2);
            let glass = if lit {
                rng.range(0.5, 0.9)
            } else {
                rng.range(0.03, 0.12)
            } as f32;
            let x0 = cx * cell + (cell - ww) / 2;
            let y0 = cy * cell + (cell - wh) / 2;
            for y in y0..y0 + wh {
                for x in x0..x0 + ww {
                    let border = x < x0 + frame
                        || x >= x0 + ww - frame
                        || y < y0 + frame
                        || y >= y0 + wh - frame;
                    out[y * size + x] = if border { 0.75 } else { glass };
                }
            }
        }
    }
    out
}

fn road(size: usize, rng: &mut Rng) -> Vec<f32> {
    let base = rng.range(0.08, 0.16) as f32;
    let mut out = vec![base; size * size];
    // Patches of repaired asphalt: sparse large rectangles of slightly different tone.
    for _ in 0..12 {
        let (x0, y0) = (rng.below(size), rng.below(size));
        let (w, h) = (rng.below(size / 4) + 8, rng.below(size / 4) + 8);
        let tone = base * rng.range(0.7, 1.4) as f32;
        for y in y0..y0 + h {
            for x in x0..x0 + w {
                out[(y % size) * size + x % size] = tone;
            }
        }
    }
    // Dashed centre line: width size/64, dashes half the tile long.
    let half = (size / 128).max(1);
    for y in 0..size {
        if (y / (size / 4)) % 2 == 1 {
            continue;
        }
        for x in size / 2 - half..size / 2 + half {
            out[y * size + x] = 0.75;
        }
    }
    out
}

/// The lattice of one octave of value noise: `period²` values in `[-1, 1]`, row `i`, column
/// `j` (tabulated once per texture instead of hashed four times per texel).
fn lattice(period: i64, seed: u64) -> Vec<f64> {
    let p = period as u64;
    (0..p * p)
        .map(|k| 2.0 * unit_f64(hash2(seed, ((k / p) << 32) | (k % p))) - 1.0)
        .collect()
}

/// Smooth lattice value noise in `[-1, 1]`, period `period` lattice cells (seamless tiling),
/// from the octave's [`lattice`].
///
/// `x, y ≥ 0` and `period` a power of two (what [`fbm`] passes): the floor is a truncation and
/// the wrap a mask (`floor` is a libm call on x86-64's baseline, `rem_euclid` a division).
fn value_noise(x: f64, y: f64, period: i64, lattice: &[f64]) -> f64 {
    debug_assert!(x >= 0.0 && y >= 0.0 && (period as u64).is_power_of_two());
    let (ix, iy) = (x as i64, y as i64);
    let (x0, y0) = (ix as f64, iy as f64);
    let (fx, fy) = (x - x0, y - y0);
    let (sx, sy) = (fx * fx * (3.0 - 2.0 * fx), fy * fy * (3.0 - 2.0 * fy));
    let wrap = period - 1;
    let at = |i: i64, j: i64| lattice[((i & wrap) * period + (j & wrap)) as usize];
    let top = at(ix, iy) + (at(ix + 1, iy) - at(ix, iy)) * sx;
    let bot = at(ix, iy + 1) + (at(ix + 1, iy + 1) - at(ix, iy + 1)) * sx;
    top + (bot - top) * sy
}

/// The octaves of [`fbm`] for a `size`-texel tile: `(cells, amplitude, lattice)`.
fn fbm_octaves(size: usize, seed: u64) -> Vec<(i64, f64, Vec<f64>)> {
    let mut octaves = Vec::new();
    let mut amp = 0.5;
    let mut cells = 8i64;
    while cells <= size as i64 / 4 && cells <= 256 {
        octaves.push((cells, amp, lattice(cells, seed ^ cells as u64)));
        amp *= 0.6;
        cells *= 2;
    }
    octaves
}

/// Fractal sum of value noise (octaves from 1/8 of the tile down to 4 texels), roughly in
/// `[-1, 1]`, seamlessly tiling over `size` texels.
fn fbm(x: f64, y: f64, size: usize, octaves: &[(i64, f64, Vec<f64>)]) -> f64 {
    let mut sum = 0.0;
    let mut norm = 0.0;
    for (cells, amp, lattice) in octaves {
        let scale = *cells as f64 / size as f64;
        sum += amp * value_noise(x * scale, y * scale, *cells, lattice);
        norm += amp;
    }
    sum / norm
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sampling_wraps_and_mips_average() {
        let tex = generate(TextureKind::Checker, 256, &mut Rng::new(1));
        // Texels are sampled as u16: within 1/65535 (plus f32 rounding) of the f32 value.
        assert!((tex.sample(10.0, 10.0, 0.0) - 0.15).abs() < 2e-5);
        assert!((tex.sample(10.0 + 256.0, 10.0 - 512.0, 0.0) - 0.15).abs() < 2e-5);
        assert!((tex.sample(70.0, 10.0, 0.0) - 0.8).abs() < 2e-5);
        // Half-way between two texel centres across the checker edge at u = 64.
        assert!((tex.sample(64.0, 10.0, 0.0) - 0.475).abs() < 2e-5);
        assert!((tex.sample(-192.0, 10.0, 0.0) - 0.475).abs() < 2e-5);
        // Far above the square size every sample is the mean.
        assert!((tex.sample(3.0, 77.0, 20.0) - 0.475).abs() < 1e-5);
        assert!((tex.mean() - 0.475).abs() < 1e-5);
    }

    #[test]
    fn blocked_storage_is_a_permutation() {
        for size_log2 in 0..6 {
            let n = 1usize << size_log2;
            let mut seen = vec![false; n * n];
            for y in 0..n {
                for x in 0..n {
                    let i = blocked(x, y, size_log2);
                    assert!(!seen[i], "{size_log2}: ({x}, {y}) collides");
                    seen[i] = true;
                }
            }
        }
    }

    #[test]
    fn dead_leaves_cover_the_range_of_reflectances() {
        let tex = generate(TextureKind::DeadLeaves, 256, &mut Rng::new(3));
        let t = tex.texels();
        let min = t.iter().cloned().fold(f32::MAX, f32::min);
        let max = t.iter().cloned().fold(f32::MIN, f32::max);
        assert!(min > 0.0 && min < 0.1, "min {min}");
        assert!(max > 0.6 && max <= 1.0, "max {max}");
    }

    /// In-place radix-2 FFT of `re`/`im` (length a power of two).
    fn fft(re: &mut [f64], im: &mut [f64]) {
        let n = re.len();
        let mut j = 0;
        for i in 1..n {
            let mut bit = n >> 1;
            while j & bit != 0 {
                j ^= bit;
                bit >>= 1;
            }
            j |= bit;
            if i < j {
                re.swap(i, j);
                im.swap(i, j);
            }
        }
        let mut len = 2;
        while len <= n {
            let ang = -2.0 * std::f64::consts::PI / len as f64;
            for start in (0..n).step_by(len) {
                for k in 0..len / 2 {
                    let (wr, wi) = ((ang * k as f64).cos(), (ang * k as f64).sin());
                    let (a, b) = (start + k, start + k + len / 2);
                    let (xr, xi) = (re[b] * wr - im[b] * wi, re[b] * wi + im[b] * wr);
                    re[b] = re[a] - xr;
                    im[b] = im[a] - xi;
                    re[a] += xr;
                    im[a] += xi;
                }
            }
            len <<= 1;
        }
    }

    #[test]
    fn dead_leaves_have_natural_image_statistics() {
        // Natural images: power spectrum ∝ 1/f^α with α ≈ 2 (Field 1987; van der Schaaf and
        // van Hateren 1996 measured 1.88 ± 0.43), and heavy-tailed (sparse) gradients from
        // sharp edges (kurtosis far above a Gaussian's 3).
        let n = 256;
        for kind in [TextureKind::DeadLeaves, TextureKind::Rectangles] {
            let tex = generate(kind, n, &mut Rng::new(11));
            let t = tex.texels();
            let mean = t.iter().map(|&v| v as f64).sum::<f64>() / (n * n) as f64;
            let mut re: Vec<f64> = t.iter().map(|&v| v as f64 - mean).collect();
            let mut im = vec![0.0; n * n];
            for row in 0..n {
                fft(
                    &mut re[row * n..(row + 1) * n],
                    &mut im[row * n..(row + 1) * n],
                );
            }
            for col in 0..n {
                let mut cr: Vec<f64> = (0..n).map(|r| re[r * n + col]).collect();
                let mut ci: Vec<f64> = (0..n).map(|r| im[r * n + col]).collect();
                fft(&mut cr, &mut ci);
                for r in 0..n {
                    re[r * n + col] = cr[r];
                    im[r * n + col] = ci[r];
                }
            }
            // Radially averaged power at 4..64 cycles per tile, then a least-squares slope.
            let mut power = vec![(0.0f64, 0usize); n / 2];
            for v in 0..n {
                for u in 0..n {
                    let (fu, fv) = (
                        (u as i64 + n as i64 / 2) % n as i64 - n as i64 / 2,
                        (v as i64 + n as i64 / 2) % n as i64 - n as i64 / 2,
                    );
                    let f = ((fu * fu + fv * fv) as f64).sqrt().round() as usize;
                    if f < n / 2 {
                        let i = v * n + u;
                        power[f].0 += re[i] * re[i] + im[i] * im[i];
                        power[f].1 += 1;
                    }
                }
            }
            let pts: Vec<(f64, f64)> = (4..64)
                .map(|f| ((f as f64).ln(), (power[f].0 / power[f].1 as f64).ln()))
                .collect();
            let (mx, my) = (
                pts.iter().map(|p| p.0).sum::<f64>() / pts.len() as f64,
                pts.iter().map(|p| p.1).sum::<f64>() / pts.len() as f64,
            );
            let slope = pts.iter().map(|p| (p.0 - mx) * (p.1 - my)).sum::<f64>()
                / pts.iter().map(|p| (p.0 - mx).powi(2)).sum::<f64>();
            assert!(
                (-2.6..=-1.5).contains(&slope),
                "{kind:?}: spectral slope {slope:.2}"
            );
            // Kurtosis of horizontal log-reflectance differences.
            let d: Vec<f64> = (0..n * n)
                .map(|i| (t[i].ln() - t[(i / n) * n + (i + 1) % n].ln()) as f64)
                .collect();
            let m = d.iter().sum::<f64>() / d.len() as f64;
            let var = d.iter().map(|x| (x - m).powi(2)).sum::<f64>() / d.len() as f64;
            let kurt =
                d.iter().map(|x| (x - m).powi(4)).sum::<f64>() / d.len() as f64 / (var * var);
            eprintln!("{kind:?}: spectral slope {slope:.2}, gradient kurtosis {kurt:.1}");
            assert!(kurt > 6.0, "{kind:?}: gradient kurtosis {kurt:.1}");
        }
    }
}
