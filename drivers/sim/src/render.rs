//! Anti-aliased rendering of log irradiance through a distorted camera by ray casting.
//!
//! Every raw pixel keeps its undistorted ray (computed once), so distortion costs nothing per
//! frame. Per frame, each quad is clipped to the near plane and bounded in normalised image
//! coordinates, and each 16×16 tile keeps the quads that can cover it: a pixel then tests only a
//! handful of candidates. Textures are mip-mapped (trilinear, level from the pixel footprint),
//! and pixels on a silhouette or crease (a 4-neighbour sees another surface) are supersampled
//! with four rotated-grid rays, so moving edges change pixel values continuously.

use nalgebra::{Isometry3, Vector3};

use crate::SimError;
use crate::camera::Lens;
use crate::scene::Scene;

/// Tile width and height in pixels for candidate culling.
const TILE: usize = 16;
/// Near clipping distance (z in the camera frame), metres.
const NEAR_Z: f64 = 0.01;
/// Surface id of the sky.
pub(crate) const SKY: u32 = u32::MAX;
/// Rotated-grid supersampling offsets in pixels (4 rooks; Akenine-Möller, Real-Time Rendering).
const SUBSAMPLES: [(f64, f64); 4] = [
    (-0.125, -0.375),
    (0.375, -0.125),
    (0.125, 0.375),
    (-0.375, 0.125),
];

/// The undistorted ray of every raw pixel and the tile bounds, computed once per camera.
#[derive(Debug)]
pub struct CameraRays {
    width: usize,
    height: usize,
    /// Normalised coordinates `(x/z, y/z)` per pixel, row-major.
    rays: Vec<[f64; 2]>,
    /// The same in `f32`, what the per-frame ray casting uses, as two planes (`x/z`, `y/z`) so
    /// that eight neighbours load as one vector.
    rx32: Vec<f32>,
    ry32: Vec<f32>,
    /// Size of a pixel in normalised coordinates (≈ 1/f, larger where the lens compresses).
    pix_scale: Vec<f32>,
    tiles_x: usize,
    tiles_y: usize,
    /// `[x_min, x_max, y_min, y_max]` of each tile's rays (one pixel margin), normalised.
    tile_bounds: Vec<[f64; 4]>,
}

impl CameraRays {
    /// Undistorts every pixel of `lens`. Fails when the distortion cannot be inverted somewhere
    /// on the sensor (a non-monotonic radtan polynomial).
    pub fn new(lens: &Lens) -> Result<CameraRays, SimError> {
        let (w, h) = (lens.width as usize, lens.height as usize);
        let mut rays = Vec::with_capacity(w * h);
        for y in 0..h {
            for x in 0..w {
                let r = lens
                    .unproject([x as f64, y as f64])
                    .ok_or(SimError::BadLens {
                        reason: format!(
                            "radtan distortion {:?} cannot be inverted at pixel ({x}, {y})",
                            lens.coeffs
                        ),
                    })?;
                rays.push(r);
            }
        }
        let at = |x: usize, y: usize| rays[y * w + x];
        let mut pix_scale = Vec::with_capacity(w * h);
        for y in 0..h {
            for x in 0..w {
                let (xa, xb) = (x.saturating_sub(1), (x + 1).min(w - 1));
                let (ya, yb) = (y.saturating_sub(1), (y + 1).min(h - 1));
                let dx = (at(xb, y)[0] - at(xa, y)[0]) / (xb - xa).max(1) as f64;
                let dy = (at(x, yb)[1] - at(x, ya)[1]) / (yb - ya).max(1) as f64;
                pix_scale.push((dx.abs() * dy.abs()).sqrt() as f32);
            }
        }
        let (tiles_x, tiles_y) = (w.div_ceil(TILE), h.div_ceil(TILE));
        let mut tile_bounds = Vec::with_capacity(tiles_x * tiles_y);
        for ty in 0..tiles_y {
            for tx in 0..tiles_x {
                let mut b = [f64::MAX, f64::MIN, f64::MAX, f64::MIN];
                for y in (ty * TILE).saturating_sub(1)..((ty + 1) * TILE + 1).min(h) {
                    for x in (tx * TILE).saturating_sub(1)..((tx + 1) * TILE + 1).min(w) {
                        let r = at(x, y);
                        b = [
                            b[0].min(r[0]),
                            b[1].max(r[0]),
                            b[2].min(r[1]),
                            b[3].max(r[1]),
                        ];
                    }
                }
                tile_bounds.push(b);
            }
        }
        let rx32 = rays.iter().map(|r| r[0] as f32).collect();
        let ry32 = rays.iter().map(|r| r[1] as f32).collect();
        Ok(CameraRays {
            width: w,
            height: h,
            rays,
            rx32,
            ry32,
            pix_scale,
            tiles_x,
            tiles_y,
            tile_bounds,
        })
    }

    /// Sensor width in pixels.
    pub fn width(&self) -> usize {
        self.width
    }

    /// Sensor height in pixels.
    pub fn height(&self) -> usize {
        self.height
    }

    /// Normalised ray `(x/z, y/z)` of integer pixel `(x, y)`.
    pub fn ray(&self, x: usize, y: usize) -> [f64; 2] {
        self.rays[y * self.width + x]
    }

    /// Normalised ray at a sub-pixel position, by the local derivative of the ray grid.
    #[inline]
    fn ray_at(&self, x: usize, y: usize, dx: f64, dy: f64) -> [f32; 2] {
        let w = self.width;
        let (xa, xb) = (x.saturating_sub(1), (x + 1).min(w - 1));
        let (ya, yb) = (y.saturating_sub(1), (y + 1).min(self.height - 1));
        let r = self.rays[y * w + x];
        let (rxa, rxb) = (self.rays[y * w + xa], self.rays[y * w + xb]);
        let (rya, ryb) = (self.rays[ya * w + x], self.rays[yb * w + x]);
        let sx = dx / (xb - xa).max(1) as f64;
        let sy = dy / (yb - ya).max(1) as f64;
        [
            (r[0] + sx * (rxb[0] - rxa[0]) + sy * (ryb[0] - rya[0])) as f32,
            (r[1] + sx * (rxb[1] - rxa[1]) + sy * (ryb[1] - rya[1])) as f32,
        ]
    }
}

/// The geometry of a quad in the camera frame for one frame, in `f32`, one cache line. For a
/// ray `r = (x, y, 1)`: depth `s = n·o / n·r`, and the hit's coordinates along the sides are
/// `a = s·(u·r) − u·o`, `b = s·(v·r) − v·o` (every dot product with `r` is affine in `x, y`).
#[derive(Copy, Clone, Debug, Default)]
#[repr(C, align(64))]
struct QuadGeo {
    n: [f32; 3],
    n_dot_o: f32,
    u: [f32; 3],
    u_dot_o: f32,
    v: [f32; 3],
    v_dot_o: f32,
    size: [f32; 2],
    /// Smallest z of the clipped quad: no ray can hit it nearer (candidates are tested in this
    /// order, so a pixel stops at the first quad farther than its best hit).
    z_min: f32,
}

impl QuadGeo {
    /// Intersection of ray `(rx, ry, 1)` with the quad nearer than `best`: `(s, a, b)`. Written
    /// so that NaN (a ray in the plane of a quad through the centre) never hits.
    #[inline(always)]
    fn test(&self, rx: f32, ry: f32, best: f32) -> Option<(f32, f32, f32)> {
        let denom = self.n[0] * rx + self.n[1] * ry + self.n[2];
        let s = self.n_dot_o / denom;
        if !(s > NEAR_Z as f32 && s < best) {
            return None;
        }
        let a = s * (self.u[0] * rx + self.u[1] * ry + self.u[2]) - self.u_dot_o;
        if !(a >= 0.0 && a <= self.size[0]) {
            return None;
        }
        let b = s * (self.v[0] * rx + self.v[1] * ry + self.v[2]) - self.v_dot_o;
        (b >= 0.0 && b <= self.size[1]).then_some((s, a, b))
    }
}

/// How a quad looks, for one frame.
#[derive(Copy, Clone, Debug)]
struct QuadLook {
    /// Lambertian shading × albedo × irradiance.
    shade: f32,
    texture: usize,
    inv_texel: f32,
    log2_inv_texel: f32,
    /// Texture offset wrapped into `[0, size)`, so texture coordinates are non-negative.
    offset: [f32; 2],
    id: u32,
}

/// What one frame looks like from one camera, for a range of tile rows: reused between frames.
#[derive(Debug, Default)]
pub struct FrameGeometry {
    quads: Vec<QuadGeo>,
    looks: Vec<QuadLook>,
    bounds: Vec<[f64; 4]>,
    /// Scratch of `prepare`: unsorted quads and the near-to-far order.
    unsorted: Vec<(QuadGeo, QuadLook, [f64; 4])>,
    order: Vec<usize>,
    /// Per tile in `tile_rows`: candidate quad indices `cand[start[i]..start[i+1]]`.
    cand: Vec<u32>,
    start: Vec<usize>,
    tile_row0: usize,
    /// Rotation `world_from_cam` (for sky directions).
    world_from_cam_rot: nalgebra::Rotation3<f64>,
    irradiance: f32,
    sky: [f32; 2],
}

impl FrameGeometry {
    /// Transforms the scene into the camera at `t_s` and bins quads into tiles for pixel rows
    /// `rows` (the rows one thread renders, plus one above and below).
    pub fn prepare(
        &mut self,
        scene: &Scene,
        rays: &CameraRays,
        world_from_cam: &Isometry3<f64>,
        t_s: f64,
        irradiance_scale: f32,
        rows: std::ops::Range<usize>,
    ) {
        self.unsorted.clear();
        let cam_from_world = world_from_cam.inverse();
        let light = &scene.lighting;
        let mut id = 0u32;
        for obj in &scene.objects {
            let world_from_obj = obj.motion.world_from_object(t_s);
            let cam_from_obj = cam_from_world * world_from_obj;
            for q in &obj.quads {
                id += 1;
                let corners = q
                    .corners()
                    .map(|c| cam_from_obj.transform_point(&c.into()).coords);
                let Some((bound, z_min)) = clipped_bounds(&corners) else {
                    continue;
                };
                let u = cam_from_obj.transform_vector(&q.u_axis);
                let v = cam_from_obj.transform_vector(&q.v_axis);
                let n = u.cross(&v);
                let o = corners[0];
                let n_world = world_from_obj.transform_vector(&q.u_axis.cross(&q.v_axis));
                // Double-sided Lambert: the side the camera sees faces the light or not.
                let facing = if n.dot(&o) < 0.0 { 1.0 } else { -1.0 };
                let lambert = (facing * n_world.dot(&light.to_light)).max(0.0) as f32;
                let shade = (light.ambient + (1.0 - light.ambient) * lambert)
                    * q.surface.albedo
                    * light.irradiance
                    * irradiance_scale;
                let inv_texel = 1.0 / q.surface.texel_m;
                let f3 = |a: &Vector3<f64>| [a.x as f32, a.y as f32, a.z as f32];
                let geo = QuadGeo {
                    n: f3(&n),
                    n_dot_o: n.dot(&o) as f32,
                    u: f3(&u),
                    u_dot_o: u.dot(&o) as f32,
                    v: f3(&v),
                    v_dot_o: v.dot(&o) as f32,
                    size: [q.size_m[0] as f32, q.size_m[1] as f32],
                    z_min: z_min as f32,
                };
                let tex_size = scene.textures[q.surface.texture].size() as f64;
                let look = QuadLook {
                    shade,
                    texture: q.surface.texture,
                    inv_texel: inv_texel as f32,
                    log2_inv_texel: inv_texel.log2() as f32,
                    offset: q
                        .surface
                        .offset_texels
                        .map(|o| o.rem_euclid(tex_size) as f32),
                    id: id - 1,
                };
                self.unsorted.push((geo, look, bound));
            }
        }
        // Near to far, so tile lists come out sorted by z_min. Ties keep scene order (stable
        // sort), so the result does not depend on anything but the scene and the pose.
        self.order.clear();
        self.order.extend(0..self.unsorted.len());
        let unsorted = &self.unsorted;
        self.order
            .sort_by(|&a, &b| unsorted[a].0.z_min.total_cmp(&unsorted[b].0.z_min));
        self.quads.clear();
        self.looks.clear();
        self.bounds.clear();
        for &i in &self.order {
            let (g, l, b) = unsorted[i];
            self.quads.push(g);
            self.looks.push(l);
            self.bounds.push(b);
        }
        self.world_from_cam_rot = world_from_cam.rotation.to_rotation_matrix();
        self.irradiance = light.irradiance * irradiance_scale;
        self.sky = light.sky;
        // Tile lists for the tile rows covering `rows`.
        let tr0 = rows.start / TILE;
        let tr1 = rows.end.div_ceil(TILE).min(rays.tiles_y);
        self.tile_row0 = tr0;
        self.cand.clear();
        self.start.clear();
        for ty in tr0..tr1 {
            for tx in 0..rays.tiles_x {
                self.start.push(self.cand.len());
                let t = rays.tile_bounds[ty * rays.tiles_x + tx];
                for (i, b) in self.bounds.iter().enumerate() {
                    if b[0] <= t[1] && b[1] >= t[0] && b[2] <= t[3] && b[3] >= t[2] {
                        self.cand.push(i as u32);
                    }
                }
            }
        }
        self.start.push(self.cand.len());
    }

    #[inline]
    fn candidates(&self, rays: &CameraRays, x: usize, y: usize) -> &[u32] {
        let i = (y / TILE - self.tile_row0) * rays.tiles_x + x / TILE;
        &self.cand[self.start[i]..self.start[i + 1]]
    }

    /// The nearest hit of ray `(rx, ry)` among `cand` (z-sorted): `(quad, s, a, b)`, quad
    /// `u32::MAX` for none. Lane for lane what [`avx2::cast8`] computes.
    #[inline]
    fn cast(&self, cand: &[u32], rx: f32, ry: f32) -> (u32, f32, f32, f32) {
        let mut best = f32::MAX;
        let mut hit = (u32::MAX, 0.0, 0.0, 0.0);
        for &qi in cand {
            let q = &self.quads[qi as usize];
            if q.z_min >= best {
                break;
            }
            if let Some((s, a, b)) = q.test(rx, ry, best) {
                best = s;
                hit = (qi, s, a, b);
            }
        }
        hit
    }

    /// Irradiance at the hit `(s, a, b)` of ray `(rx, ry)` on quad `qi`, its surface id and
    /// `qi`. Lane for lane what [`avx2::shade8`] computes.
    #[allow(clippy::too_many_arguments)]
    #[inline]
    fn shade_hit(
        &self,
        scene: &Scene,
        qi: usize,
        rx: f32,
        ry: f32,
        pix_scale: f32,
        s: f32,
        a: f32,
        b: f32,
    ) -> (f32, u32, u32) {
        let (q, look) = (&self.quads[qi], &self.looks[qi]);
        let norm = (rx * rx + ry * ry + 1.0).sqrt();
        let denom = q.n[0] * rx + q.n[1] * ry + q.n[2];
        // cos of incidence; footprint stretches by 1/cos along one axis: use the geometric
        // mean (√) so grazing floors are neither aliased nor over-blurred:
        // lod = log₂(footprint / √cos) = ½ log₂(footprint² / cos).
        let cos = (denom.abs() / norm).max(0.02);
        let footprint = s * pix_scale * norm;
        let lod = 0.5 * fast_log2(footprint * footprint / cos) + look.log2_inv_texel;
        let tex = &scene.textures[look.texture];
        // a, b ≥ 0 and the offset is wrapped, so the coordinates are non-negative.
        let value = tex.sample_tile(
            a * look.inv_texel + look.offset[0],
            b * look.inv_texel + look.offset[1],
            lod,
        );
        (look.shade * value, look.id, qi as u32)
    }

    /// Irradiance of the sky along ray `(rx, ry)`.
    #[inline]
    fn shade_sky(&self, rx: f32, ry: f32) -> (f32, u32, u32) {
        let rv = Vector3::new(rx as f64, ry as f64, 1.0);
        let d = self.world_from_cam_rot * rv;
        let elev = (d.z / d.norm()).max(0.0) as f32;
        (
            self.irradiance * (self.sky[0] + (self.sky[1] - self.sky[0]) * elev),
            SKY,
            u32::MAX,
        )
    }

    /// Eight rays `(rx[l], ry[l])` that share the candidate list `cand` (one tile), with pixel
    /// sizes `ps`: irradiance, surface id and quad index per ray. With `simd`, ray casting and
    /// the shading of every quad hit by two or more rays run as AVX2 vectors; the result is
    /// the same bit for bit.
    #[allow(clippy::too_many_arguments)]
    #[inline]
    fn rays8(
        &self,
        scene: &Scene,
        cand: &[u32],
        rx: &[f32; 8],
        ry: &[f32; 8],
        ps: &[f32; 8],
        simd: bool,
        e: &mut [f32; 8],
        id: &mut [u32; 8],
        hit: &mut [u32; 8],
    ) {
        #[cfg(target_arch = "x86_64")]
        if simd {
            // SAFETY: `simd` is only true where AVX2 was detected at run time (`simd_enabled`).
            let c = unsafe { avx2::cast8(&self.quads, cand, rx, ry) };
            let mut todo = 0xFFu32;
            while todo != 0 {
                let q = c.qi[todo.trailing_zeros() as usize];
                let mut same = 0u32;
                for (l, &ql) in c.qi.iter().enumerate() {
                    same |= ((ql == q) as u32) << l;
                }
                same &= todo;
                todo &= !same;
                if q == u32::MAX || same.count_ones() == 1 {
                    let mut m = same;
                    while m != 0 {
                        let l = m.trailing_zeros() as usize;
                        m &= m - 1;
                        (e[l], id[l], hit[l]) = if q == u32::MAX {
                            self.shade_sky(rx[l], ry[l])
                        } else {
                            self.shade_hit(
                                scene, q as usize, rx[l], ry[l], ps[l], c.s[l], c.a[l], c.b[l],
                            )
                        };
                    }
                    continue;
                }
                let qi = q as usize;
                let look = &self.looks[qi];
                let mut v = [0.0f32; 8];
                // SAFETY: as above. Lanes that hit another quad compute garbage (in bounds:
                // texel indices are masked into their level), which is not kept.
                unsafe {
                    avx2::shade8(
                        &self.quads[qi],
                        look,
                        &scene.textures[look.texture],
                        rx,
                        ry,
                        ps,
                        &c,
                        &mut v,
                    )
                };
                for l in 0..8 {
                    if same >> l & 1 == 1 {
                        (e[l], id[l], hit[l]) = (v[l], look.id, q);
                    }
                }
            }
            return;
        }
        let _ = simd;
        for l in 0..8 {
            (e[l], id[l], hit[l]) = match self.cast(cand, rx[l], ry[l]) {
                (u32::MAX, ..) => self.shade_sky(rx[l], ry[l]),
                (qi, s, a, b) => self.shade_hit(scene, qi as usize, rx[l], ry[l], ps[l], s, a, b),
            };
        }
    }

    /// Linear irradiance, surface id and quad index at pixel `(x, y)` (centre ray).
    #[inline]
    pub(crate) fn pixel(
        &self,
        scene: &Scene,
        rays: &CameraRays,
        x: usize,
        y: usize,
    ) -> (f32, u32, u32) {
        let i = y * rays.width + x;
        let (rx, ry) = (rays.rx32[i], rays.ry32[i]);
        match self.cast(self.candidates(rays, x, y), rx, ry) {
            (u32::MAX, ..) => self.shade_sky(rx, ry),
            (qi, s, a, b) => self.shade_hit(scene, qi as usize, rx, ry, rays.pix_scale[i], s, a, b),
        }
    }

    /// Mean linear irradiance over the centre and four rotated-grid sub-pixel rays of pixels
    /// `xa` and `xb` of row `y` (one tile; `xa == xb` for a single pixel), given their centre
    /// irradiances: the eight sub-pixel rays are cast together.
    #[allow(clippy::too_many_arguments)]
    fn supersampled_pair(
        &self,
        scene: &Scene,
        rays: &CameraRays,
        xa: usize,
        xb: usize,
        y: usize,
        centre: [f32; 2],
        simd: bool,
    ) -> [f32; 2] {
        let (mut rx, mut ry, mut ps) = ([0.0f32; 8], [0.0f32; 8], [0.0f32; 8]);
        for (p, x) in [xa, xb].into_iter().enumerate() {
            let scale = rays.pix_scale[y * rays.width + x];
            for (k, &(dx, dy)) in SUBSAMPLES.iter().enumerate() {
                let [a, b] = rays.ray_at(x, y, dx, dy);
                (rx[4 * p + k], ry[4 * p + k], ps[4 * p + k]) = (a, b, scale);
            }
        }
        let (mut e, mut id, mut hit) = ([0.0f32; 8], [0u32; 8], [0u32; 8]);
        self.rays8(
            scene,
            self.candidates(rays, xa, y),
            &rx,
            &ry,
            &ps,
            simd,
            &mut e,
            &mut id,
            &mut hit,
        );
        let mean = |c: f32, s: &[f32]| (c + s[0] + s[1] + s[2] + s[3]) * 0.2;
        [mean(centre[0], &e[..4]), mean(centre[1], &e[4..])]
    }
}

/// Bounds in normalised coordinates of a camera-frame polygon clipped to `z ≥ NEAR_Z`;
/// `None` when it lies entirely behind.
fn clipped_bounds(corners: &[Vector3<f64>; 4]) -> Option<([f64; 4], f64)> {
    let mut b = [f64::MAX, f64::MIN, f64::MAX, f64::MIN];
    let mut any = false;
    let mut z_min = f64::MAX;
    let mut add = |p: &Vector3<f64>| {
        let (x, y) = (p.x / p.z, p.y / p.z);
        b = [b[0].min(x), b[1].max(x), b[2].min(y), b[3].max(y)];
        z_min = z_min.min(p.z);
        any = true;
    };
    for i in 0..4 {
        let (p, q) = (&corners[i], &corners[(i + 1) % 4]);
        if p.z >= NEAR_Z {
            add(p);
        }
        if (p.z >= NEAR_Z) != (q.z >= NEAR_Z) {
            let t = (NEAR_Z - p.z) / (q.z - p.z);
            add(&(p + (q - p) * t));
        }
    }
    any.then_some((b, z_min))
}

/// Whether the AVX2 paths run: AVX2 detected at run time, unless the environment variable
/// `SDEVO_SIMD=portable` asks for the portable code (read once). Both give the same output.
pub(crate) fn simd_enabled() -> bool {
    static ENABLED: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
    *ENABLED.get_or_init(|| {
        let portable = std::env::var("SDEVO_SIMD").is_ok_and(|v| v == "portable");
        #[cfg(target_arch = "x86_64")]
        {
            !portable && std::arch::is_x86_feature_detected!("avx2")
        }
        #[cfg(not(target_arch = "x86_64"))]
        {
            let _ = portable;
            false
        }
    })
}

/// log₂ for positive finite `x` to ±0.0014 (exponent plus a least-squares cubic on the mantissa): the mip
/// level only needs to vary smoothly, and the libm call was 7 % of a frame.
#[inline]
fn fast_log2(x: f32) -> f32 {
    let bits = x.to_bits();
    let e = ((bits >> 23) & 0xFF) as i32 - 127;
    let m = f32::from_bits((bits & 0x007F_FFFF) | 0x3F80_0000); // [1, 2)
    let p = -2.133_886_6 + (3.010_851 + (-1.029_558_4 + 0.153_924_65 * m) * m) * m;
    e as f32 + p
}

/// Renders rows `y0..y1` of log irradiance `ln(E + eps)` into `out` (row-major, `(y1−y0)·W`).
/// `scratch_e`/`scratch_id`/`scratch_hit` are reused buffers.
#[allow(clippy::too_many_arguments)]
pub(crate) fn render_rows(
    geom: &FrameGeometry,
    scene: &Scene,
    rays: &CameraRays,
    y0: usize,
    y1: usize,
    log_eps: f32,
    out: &mut [f32],
    scratch_e: &mut Vec<f32>,
    scratch_id: &mut Vec<u32>,
    scratch_hit: &mut Vec<u32>,
    simd: bool,
) {
    let w = rays.width;
    let ya = y0.saturating_sub(1);
    let yb = (y1 + 1).min(rays.height);
    let n = (yb - ya) * w;
    scratch_e.resize(n, 0.0);
    scratch_id.resize(n, 0);
    scratch_hit.resize(n, 0);
    // Tile by tile, eight pixels at a time (8 divides the tile width, so they share a
    // candidate list): a tile's texels stay in the L1 cache between its rows, where a whole
    // sensor row walks through tens of kilobytes of each texture level.
    let w8 = w / 8 * 8;
    for ty in ya / TILE..yb.div_ceil(TILE) {
        let (ty0, ty1) = ((ty * TILE).max(ya), ((ty + 1) * TILE).min(yb));
        for tx in 0..w.div_ceil(TILE) {
            let (tx0, tx1) = (tx * TILE, ((tx + 1) * TILE).min(w));
            for y in ty0..ty1 {
                let r = (y - ya) * w;
                let mut x0 = tx0;
                while x0 + 8 <= tx1.min(w8) {
                    let i0 = y * w + x0;
                    let lanes =
                        |v: &[f32]| -> [f32; 8] { v[i0..i0 + 8].try_into().expect("8 lanes") };
                    let k = r + x0;
                    geom.rays8(
                        scene,
                        geom.candidates(rays, x0, y),
                        &lanes(&rays.rx32),
                        &lanes(&rays.ry32),
                        &lanes(&rays.pix_scale),
                        simd,
                        (&mut scratch_e[k..k + 8]).try_into().expect("8 lanes"),
                        (&mut scratch_id[k..k + 8]).try_into().expect("8 lanes"),
                        (&mut scratch_hit[k..k + 8]).try_into().expect("8 lanes"),
                    );
                    x0 += 8;
                }
                for x in x0..tx1 {
                    (scratch_e[r + x], scratch_id[r + x], scratch_hit[r + x]) =
                        geom.pixel(scene, rays, x, y);
                }
            }
        }
    }
    for y in y0..y1 {
        let r = (y - ya) * w;
        let o = (y - y0) * w;
        // Silhouette and crease pixels, supersampled in pairs that share a tile.
        let mut pending: Option<usize> = None;
        let flush = |out: &mut [f32], xa: usize, xb: usize| {
            let v = geom.supersampled_pair(
                scene,
                rays,
                xa,
                xb,
                y,
                [scratch_e[r + xa], scratch_e[r + xb]],
                simd,
            );
            out[o + xa] = (v[0] + log_eps).ln();
            out[o + xb] = (v[1] + log_eps).ln();
        };
        for x in 0..w {
            let i = r + x;
            let id = scratch_id[i];
            let edge = (x > 0 && scratch_id[i - 1] != id)
                || (x + 1 < w && scratch_id[i + 1] != id)
                || (y > ya && scratch_id[i - w] != id)
                || (y + 1 < yb && scratch_id[i + w] != id);
            if !edge {
                out[o + x] = (scratch_e[i] + log_eps).ln();
                continue;
            }
            match pending.take() {
                Some(p) if p / TILE == x / TILE => flush(out, p, x),
                Some(p) => {
                    flush(out, p, p);
                    pending = Some(x);
                }
                None => pending = Some(x),
            }
        }
        if let Some(p) = pending {
            flush(out, p, p);
        }
    }
}

/// AVX2 versions of [`FrameGeometry::cast`] and [`FrameGeometry::shade_hit`] for eight rays.
/// Every operation is the scalar code's, in the same order and without fused multiply-adds, so
/// the results are the same bit for bit (`avx2_and_portable_renders_are_identical`).
#[cfg(target_arch = "x86_64")]
mod avx2 {
    use std::arch::x86_64::*;

    use super::{NEAR_Z, QuadGeo, QuadLook};
    use crate::texture::{TEXEL_SCALE, Texture};

    /// Nearest hits of eight rays: quad index (`u32::MAX` for none) and `(s, a, b)`.
    pub(super) struct Cast8 {
        pub qi: [u32; 8],
        pub s: [f32; 8],
        pub a: [f32; 8],
        pub b: [f32; 8],
    }

    #[inline]
    #[target_feature(enable = "avx2")]
    fn set(x: f32) -> __m256 {
        _mm256_set1_ps(x)
    }

    /// `(c0·rx + c1·ry) + c2`, the scalar code's association.
    #[inline]
    #[target_feature(enable = "avx2")]
    fn affine(c: [f32; 3], rx: __m256, ry: __m256) -> __m256 {
        _mm256_add_ps(
            _mm256_add_ps(_mm256_mul_ps(set(c[0]), rx), _mm256_mul_ps(set(c[1]), ry)),
            set(c[2]),
        )
    }

    /// [`super::FrameGeometry::cast`] for the rays `(rx[l], ry[l])`, `l < 8`.
    ///
    /// Panics unless `rx` and `ry` hold at least 8 values.
    #[target_feature(enable = "avx2")]
    pub(super) fn cast8(quads: &[QuadGeo], cand: &[u32], rx: &[f32], ry: &[f32]) -> Cast8 {
        assert!(rx.len() >= 8 && ry.len() >= 8);
        // SAFETY: 8 values each, checked above.
        let (rx, ry) = unsafe { (_mm256_loadu_ps(rx.as_ptr()), _mm256_loadu_ps(ry.as_ptr())) };
        let zero = _mm256_setzero_ps();
        let near = set(NEAR_Z as f32);
        let mut best = set(f32::MAX);
        let mut qi = _mm256_set1_epi32(-1);
        let (mut aa, mut ba) = (zero, zero);
        for &c in cand {
            let q = &quads[c as usize];
            // Lanes still searching: the scalar loop stops at the first `z_min ≥ best`.
            let active = _mm256_cmp_ps::<_CMP_LT_OQ>(set(q.z_min), best);
            if _mm256_movemask_ps(active) == 0 {
                break;
            }
            let s = _mm256_div_ps(set(q.n_dot_o), affine(q.n, rx, ry));
            let mut m = _mm256_and_ps(
                active,
                _mm256_and_ps(
                    _mm256_cmp_ps::<_CMP_GT_OQ>(s, near),
                    _mm256_cmp_ps::<_CMP_LT_OQ>(s, best),
                ),
            );
            if _mm256_movemask_ps(m) == 0 {
                continue;
            }
            let a = _mm256_sub_ps(_mm256_mul_ps(s, affine(q.u, rx, ry)), set(q.u_dot_o));
            m = _mm256_and_ps(
                m,
                _mm256_and_ps(
                    _mm256_cmp_ps::<_CMP_GE_OQ>(a, zero),
                    _mm256_cmp_ps::<_CMP_LE_OQ>(a, set(q.size[0])),
                ),
            );
            let b = _mm256_sub_ps(_mm256_mul_ps(s, affine(q.v, rx, ry)), set(q.v_dot_o));
            m = _mm256_and_ps(
                m,
                _mm256_and_ps(
                    _mm256_cmp_ps::<_CMP_GE_OQ>(b, zero),
                    _mm256_cmp_ps::<_CMP_LE_OQ>(b, set(q.size[1])),
                ),
            );
            best = _mm256_blendv_ps(best, s, m);
            aa = _mm256_blendv_ps(aa, a, m);
            ba = _mm256_blendv_ps(ba, b, m);
            qi = _mm256_blendv_epi8(qi, _mm256_set1_epi32(c as i32), _mm256_castps_si256(m));
        }
        let mut out = Cast8 {
            qi: [0; 8],
            s: [0.0; 8],
            a: [0.0; 8],
            b: [0.0; 8],
        };
        // SAFETY: four arrays of 8 lanes.
        unsafe {
            _mm256_storeu_si256(out.qi.as_mut_ptr().cast(), qi);
            _mm256_storeu_ps(out.s.as_mut_ptr(), best);
            _mm256_storeu_ps(out.a.as_mut_ptr(), aa);
            _mm256_storeu_ps(out.b.as_mut_ptr(), ba);
        }
        out
    }

    /// [`super::fast_log2`] per lane.
    #[inline]
    #[target_feature(enable = "avx2")]
    fn fast_log2(x: __m256) -> __m256 {
        let bits = _mm256_castps_si256(x);
        let e = _mm256_sub_epi32(
            _mm256_and_si256(_mm256_srli_epi32::<23>(bits), _mm256_set1_epi32(0xFF)),
            _mm256_set1_epi32(127),
        );
        let m = _mm256_castsi256_ps(_mm256_or_si256(
            _mm256_and_si256(bits, _mm256_set1_epi32(0x007F_FFFF)),
            _mm256_set1_epi32(0x3F80_0000),
        ));
        let p = _mm256_add_ps(set(-1.029_558_4), _mm256_mul_ps(set(0.153_924_65), m));
        let p = _mm256_add_ps(set(3.010_851), _mm256_mul_ps(p, m));
        let p = _mm256_add_ps(set(-2.133_886_6), _mm256_mul_ps(p, m));
        _mm256_add_ps(_mm256_cvtepi32_ps(e), p)
    }

    /// [`Texture::bilinear`] per lane, `level` per lane (≤ the texture's `size_log2`).
    #[inline]
    #[target_feature(enable = "avx2")]
    fn bilinear(
        pyramid: &[u16],
        level_start: &[i32],
        size_log2: i32,
        level: __m256i,
        u: __m256,
        v: __m256,
    ) -> __m256 {
        let one = _mm256_set1_epi32(1);
        // 2^−level, exactly as 1 / (1 << level).
        let scale = _mm256_castsi256_ps(_mm256_slli_epi32::<23>(_mm256_sub_epi32(
            _mm256_set1_epi32(127),
            level,
        )));
        let half = set(0.5);
        let x = _mm256_add_ps(_mm256_mul_ps(u, scale), half);
        let y = _mm256_add_ps(_mm256_mul_ps(v, scale), half);
        let xi = _mm256_cvttps_epi32(x);
        let yi = _mm256_cvttps_epi32(y);
        let fx = _mm256_sub_ps(x, _mm256_cvtepi32_ps(xi));
        let fy = _mm256_sub_ps(y, _mm256_cvtepi32_ps(yi));
        let l = _mm256_sub_epi32(_mm256_set1_epi32(size_log2), level);
        let b = _mm256_min_epi32(l, _mm256_set1_epi32(crate::texture::BLOCK_LOG2 as i32));
        let mask = _mm256_sub_epi32(_mm256_sllv_epi32(one, l), one);
        let m = _mm256_sub_epi32(_mm256_sllv_epi32(one, b), one);
        let b2 = _mm256_add_epi32(b, b);
        let lb = _mm256_add_epi32(l, b);
        let px = |x: __m256i| {
            let x = _mm256_and_si256(x, mask);
            _mm256_or_si256(
                _mm256_sllv_epi32(_mm256_srlv_epi32(x, b), b2),
                _mm256_and_si256(x, m),
            )
        };
        let py = |y: __m256i| {
            let y = _mm256_and_si256(y, mask);
            _mm256_or_si256(
                _mm256_sllv_epi32(_mm256_srlv_epi32(y, b), lb),
                _mm256_sllv_epi32(_mm256_and_si256(y, m), b),
            )
        };
        let (xa, xb) = (px(_mm256_sub_epi32(xi, one)), px(xi));
        let (ya, yb) = (py(_mm256_sub_epi32(yi, one)), py(yi));
        // SAFETY (of the gathers): `level ≤ size_log2 < level_start.len()`; every texel index
        // is `start + (i & (len − 1))` inside its level, and the pyramid's padding texel keeps
        // the 32-bit read of the last one inside the allocation.
        assert!(
            level_start.len() > size_log2 as usize
                && pyramid.len() > level_start[size_log2 as usize] as usize
        );
        let start = unsafe { _mm256_i32gather_epi32::<4>(level_start.as_ptr(), level) };
        let len_m = _mm256_sub_epi32(_mm256_sllv_epi32(one, _mm256_add_epi32(l, l)), one);
        let base = pyramid.as_ptr().cast::<i32>();
        let low = _mm256_set1_epi32(0xFFFF);
        let at = |i: __m256i| {
            let idx = _mm256_add_epi32(start, _mm256_and_si256(i, len_m));
            _mm256_cvtepi32_ps(_mm256_and_si256(
                unsafe { _mm256_i32gather_epi32::<2>(base, idx) },
                low,
            ))
        };
        let (t00, t01) = (at(_mm256_add_epi32(ya, xa)), at(_mm256_add_epi32(ya, xb)));
        let (t10, t11) = (at(_mm256_add_epi32(yb, xa)), at(_mm256_add_epi32(yb, xb)));
        let top = _mm256_add_ps(t00, _mm256_mul_ps(_mm256_sub_ps(t01, t00), fx));
        let bot = _mm256_add_ps(t10, _mm256_mul_ps(_mm256_sub_ps(t11, t10), fx));
        _mm256_add_ps(top, _mm256_mul_ps(_mm256_sub_ps(bot, top), fy))
    }

    /// [`super::FrameGeometry::shade_hit`] for eight rays that hit the same quad `q`: the
    /// irradiance per lane into `e[..8]`.
    ///
    /// Panics unless `rx`, `ry`, `ps` and `e` hold at least 8 values.
    #[allow(clippy::too_many_arguments)]
    #[target_feature(enable = "avx2")]
    pub(super) fn shade8(
        q: &QuadGeo,
        look: &QuadLook,
        tex: &Texture,
        rx: &[f32],
        ry: &[f32],
        ps: &[f32],
        hit: &Cast8,
        e: &mut [f32],
    ) {
        assert!(rx.len() >= 8 && ry.len() >= 8 && ps.len() >= 8 && e.len() >= 8);
        // SAFETY: 8 values each, checked above.
        let (rx, ry, ps, s, a, b) = unsafe {
            (
                _mm256_loadu_ps(rx.as_ptr()),
                _mm256_loadu_ps(ry.as_ptr()),
                _mm256_loadu_ps(ps.as_ptr()),
                _mm256_loadu_ps(hit.s.as_ptr()),
                _mm256_loadu_ps(hit.a.as_ptr()),
                _mm256_loadu_ps(hit.b.as_ptr()),
            )
        };
        let norm = _mm256_sqrt_ps(_mm256_add_ps(
            _mm256_add_ps(_mm256_mul_ps(rx, rx), _mm256_mul_ps(ry, ry)),
            set(1.0),
        ));
        let denom = affine(q.n, rx, ry);
        let abs = _mm256_and_ps(denom, _mm256_castsi256_ps(_mm256_set1_epi32(0x7FFF_FFFF)));
        // `max(x, 0.02)` returns 0.02 for a NaN `x`, as `f32::max` does.
        let cos = _mm256_max_ps(_mm256_div_ps(abs, norm), set(0.02));
        let footprint = _mm256_mul_ps(_mm256_mul_ps(s, ps), norm);
        let lod = _mm256_add_ps(
            _mm256_mul_ps(
                set(0.5),
                fast_log2(_mm256_div_ps(_mm256_mul_ps(footprint, footprint), cos)),
            ),
            set(look.log2_inv_texel),
        );
        let u = _mm256_add_ps(_mm256_mul_ps(a, set(look.inv_texel)), set(look.offset[0]));
        let v = _mm256_add_ps(_mm256_mul_ps(b, set(look.inv_texel)), set(look.offset[1]));
        // Texture::sample_tile.
        let size_log2 = tex.size_log2() as i32;
        let (pyramid, level_start) = tex.pyramid_parts();
        let max_level = _mm256_set1_epi32(size_log2);
        let lod = _mm256_min_ps(
            _mm256_max_ps(lod, _mm256_setzero_ps()),
            set(size_log2 as f32),
        );
        let l0 = _mm256_cvttps_epi32(lod);
        let f = _mm256_sub_ps(lod, _mm256_cvtepi32_ps(l0));
        let t0 = bilinear(pyramid, level_start, size_log2, l0, u, v);
        let one_level = _mm256_or_ps(
            _mm256_cmp_ps::<_CMP_LE_OQ>(f, set(1e-3)),
            _mm256_castsi256_ps(_mm256_cmpeq_epi32(l0, max_level)),
        );
        // The second level only where some lane blends it in (magnified textures need none).
        let t = if _mm256_movemask_ps(one_level) == 0xFF {
            t0
        } else {
            let l1 = _mm256_min_epi32(_mm256_add_epi32(l0, _mm256_set1_epi32(1)), max_level);
            let t1 = bilinear(pyramid, level_start, size_log2, l1, u, v);
            let mixed = _mm256_add_ps(t0, _mm256_mul_ps(_mm256_sub_ps(t1, t0), f));
            _mm256_blendv_ps(mixed, t0, one_level)
        };
        let value = _mm256_mul_ps(t, set(1.0 / TEXEL_SCALE));
        // SAFETY: `e` holds 8 values, checked above.
        unsafe { _mm256_storeu_ps(e.as_mut_ptr(), _mm256_mul_ps(set(look.shade), value)) };
    }
}

#[cfg(test)]
mod tests {
    use crate::{SimConfig, Simulator};
    use events::CameraId;

    #[test]
    fn avx2_and_portable_renders_are_identical() {
        if !super::simd_enabled() {
            eprintln!("no AVX2 on this CPU (or SDEVO_SIMD=portable): nothing to compare");
            return;
        }
        // Indoor (every ray hits) and street (sky, far geometry) scenes, a lens whose width is
        // not a multiple of 8 (the scalar tail), several poses.
        for (scene, camera) in [
            ("room", "gen3-vga"),
            ("street", "davis346"),
            ("desk", "davis240"),
        ] {
            let sim = Simulator::new(SimConfig {
                scene: scene.into(),
                camera: camera.into(),
                duration_s: 1.0,
                seed: 3,
                scene_options: crate::SceneOptions {
                    texture_size: 256,
                    moving_objects: 2,
                    ..Default::default()
                },
                ..SimConfig::default()
            })
            .unwrap();
            let rays = &sim.rays[0];
            let (w, h) = (rays.width(), rays.height());
            for t_us in [0, 333_000, 910_000] {
                let world_from_cam = sim.world_from_cam(CameraId::Left, t_us);
                let mut geom = super::FrameGeometry::default();
                geom.prepare(
                    &sim.scene,
                    rays,
                    &world_from_cam,
                    t_us as f64 * 1e-6,
                    1.0,
                    0..h,
                );
                let render = |simd: bool| {
                    let mut out = vec![0.0f32; w * h];
                    let (mut e, mut id, mut hit) = (Vec::new(), Vec::new(), Vec::new());
                    super::render_rows(
                        &geom, &sim.scene, rays, 0, h, 0.005, &mut out, &mut e, &mut id, &mut hit,
                        simd,
                    );
                    (out, id)
                };
                let (a, ida) = render(true);
                let (b, idb) = render(false);
                assert_eq!(ida, idb, "{scene} t={t_us}: surface ids differ");
                let differ = a
                    .iter()
                    .zip(&b)
                    .filter(|(x, y)| x.to_bits() != y.to_bits())
                    .count();
                assert_eq!(differ, 0, "{scene} t={t_us}: {differ} pixels differ");
                assert!(a.iter().all(|v| v.is_finite()));
            }
        }
    }

    #[test]
    fn fast_log2_is_close() {
        for k in 0..2000 {
            let x = 1e-4f32 * 1.013f32.powi(k);
            assert!((super::fast_log2(x) - x.log2()).abs() < 5e-3, "{x}");
        }
    }
}
