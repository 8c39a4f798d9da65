//! Textured 3D scenes made of rectangles (planes) and boxes, optionally moving, and ray casting.
//!
//! World frame: metres, z up (gravity along −z). Every surface is a textured rectangle; a box is
//! six of them. Shading is Lambertian under one directional light plus ambient, double-sided
//! (the side facing the camera is lit), so a box's faces differ in brightness as in real rooms.

use std::f64::consts::PI;

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};

use crate::SimError;
use crate::rng::Rng;
use crate::texture::{Texture, TextureId, TextureKind, generate_with_contrast};

/// How a surface looks.
#[derive(Copy, Clone, Debug, PartialEq)]
pub struct Surface {
    /// The texture, an index into [`Scene::textures`].
    pub texture: TextureId,
    /// Size of one texel on the surface, metres.
    pub texel_m: f64,
    /// Reflectance multiplier applied to the texture.
    pub albedo: f32,
    /// Texture offset in texels (decorrelates faces that share a texture).
    pub offset_texels: [f64; 2],
}

/// A textured rectangle `origin + a·u_axis + b·v_axis`, `0 ≤ a ≤ size_m[0]`, `0 ≤ b ≤ size_m[1]`,
/// in its object's frame.
#[derive(Copy, Clone, Debug, PartialEq)]
pub struct Quad {
    /// One corner, metres.
    pub origin: Vector3<f64>,
    /// Unit vector along the first side.
    pub u_axis: Vector3<f64>,
    /// Unit vector along the second side, orthogonal to `u_axis`.
    pub v_axis: Vector3<f64>,
    /// Side lengths in metres.
    pub size_m: [f64; 2],
    /// Appearance.
    pub surface: Surface,
}

impl Quad {
    /// The four corners, in order around the rectangle.
    pub fn corners(&self) -> [Vector3<f64>; 4] {
        let a = self.u_axis * self.size_m[0];
        let b = self.v_axis * self.size_m[1];
        [
            self.origin,
            self.origin + a,
            self.origin + a + b,
            self.origin + b,
        ]
    }
}

/// How an object moves. Static objects live in the world frame.
#[derive(Copy, Clone, Debug, PartialEq)]
pub enum Motion {
    /// Does not move.
    Static,
    /// Sinusoidal translation along `axis` plus a constant spin about the vertical axis through
    /// `pivot`: `world_from_object(t) = T(pivot + axis·A·sin(2πt/period + phase))·Rz(ω t)·T(−pivot)`.
    Oscillate {
        /// Point the object spins about, world frame, metres.
        pivot: Vector3<f64>,
        /// Direction of travel (unit).
        axis: Vector3<f64>,
        /// Amplitude, metres.
        amplitude_m: f64,
        /// Period, seconds.
        period_s: f64,
        /// Phase, radians.
        phase: f64,
        /// Spin rate about world z, rad/s.
        spin_radps: f64,
    },
}

impl Motion {
    /// `world_from_object` at time `t_s` seconds.
    pub fn world_from_object(&self, t_s: f64) -> Isometry3<f64> {
        match *self {
            Motion::Static => Isometry3::identity(),
            Motion::Oscillate {
                pivot,
                axis,
                amplitude_m,
                period_s,
                phase,
                spin_radps,
            } => {
                let offset = axis * amplitude_m * (2.0 * PI * t_s / period_s + phase).sin();
                let spin = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), spin_radps * t_s);
                Isometry3::from_parts(Translation3::from(pivot + offset), spin)
                    * Isometry3::translation(-pivot.x, -pivot.y, -pivot.z)
            }
        }
    }
}

/// A rigid group of quads with one motion.
#[derive(Clone, Debug, PartialEq)]
pub struct Object {
    /// The surfaces, in the object's frame.
    pub quads: Vec<Quad>,
    /// How the object moves.
    pub motion: Motion,
}

/// Where the cameras may go: trajectories stay within `free_radius_m` of `anchor` (the scene
/// keeps that ball free of geometry) and look towards `target`.
#[derive(Copy, Clone, Debug, PartialEq)]
pub struct Viewpoint {
    /// Centre of the free region, world frame, metres.
    pub anchor: Vector3<f64>,
    /// What the camera looks at by default, world frame, metres.
    pub target: Vector3<f64>,
    /// Radius of the region free of geometry around `anchor` (and along `path`), metres.
    pub free_radius_m: f64,
    /// For street scenes: the free corridor runs from `anchor` along this direction for
    /// `path_length_m` (driving trajectories follow it).
    pub path: Option<(Vector3<f64>, f64)>,
}

/// Light flicker (mains-powered lamps at night): illumination `1 + amplitude·sin(2π f t)`.
#[derive(Copy, Clone, Debug, PartialEq)]
pub struct Flicker {
    /// Flicker frequency in Hz (100 Hz for 50 Hz mains).
    pub frequency_hz: f64,
    /// Relative modulation depth in `[0, 1)`.
    pub amplitude: f64,
}

/// Lighting of a scene.
#[derive(Copy, Clone, Debug, PartialEq)]
pub struct Lighting {
    /// Direction towards the light, world frame (unit).
    pub to_light: Vector3<f64>,
    /// Ambient fraction of the shading in `[0, 1]`.
    pub ambient: f32,
    /// Overall irradiance scale (1 = daylight indoor, ~0.02 at night): relative to
    /// the sensor's dark-current floor [`crate::EventConfig::log_eps`].
    pub irradiance: f32,
    /// Reflectance-equivalent brightness of the sky at the horizon and at the zenith (for rays
    /// that hit nothing); indoor scenes are closed and never show it.
    pub sky: [f32; 2],
    /// Optional flicker.
    pub flicker: Option<Flicker>,
}

/// A scene: textures, objects, lighting and the free region for cameras.
#[derive(Clone, Debug)]
pub struct Scene {
    /// Scene name (`room`, `street`, `desk`, `random`, or a test's name).
    pub name: String,
    /// Textures referenced by the surfaces.
    pub textures: Vec<Texture>,
    /// The geometry.
    pub objects: Vec<Object>,
    /// Lighting.
    pub lighting: Lighting,
    /// Where cameras may go.
    pub viewpoint: Viewpoint,
}

/// Names accepted by [`Scene::by_name`].
pub const SCENE_NAMES: [&str; 4] = ["room", "street", "desk", "random"];

/// Options shared by the scene presets.
#[derive(Copy, Clone, Debug, PartialEq)]
pub struct SceneOptions {
    /// Number of independently moving boxes to add.
    pub moving_objects: usize,
    /// Night lighting: 3 % irradiance and ±10 % lamp flicker at 100 Hz.
    pub night: bool,
    /// Texture width in texels (a power of two, 64..=4096).
    pub texture_size: usize,
}

impl Default for SceneOptions {
    fn default() -> Self {
        SceneOptions {
            moving_objects: 0,
            night: false,
            texture_size: 1024,
        }
    }
}

/// A ray–scene intersection.
#[derive(Copy, Clone, Debug, PartialEq)]
pub struct Hit {
    /// Distance along the (unit) ray, metres.
    pub distance_m: f64,
    /// Object index in [`Scene::objects`].
    pub object: usize,
    /// Quad index in that object.
    pub quad: usize,
    /// Hit point in the object's frame.
    pub p_in_object: Vector3<f64>,
}

impl Scene {
    /// An empty scene (add textures and objects, then simulate).
    pub fn empty(name: &str, viewpoint: Viewpoint) -> Scene {
        Scene {
            name: name.to_string(),
            textures: Vec::new(),
            objects: Vec::new(),
            lighting: Lighting {
                to_light: Vector3::new(0.3, -0.4, 0.866).normalize(),
                ambient: 0.45,
                irradiance: 1.0,
                sky: [0.9, 0.7],
                flicker: None,
            },
            viewpoint,
        }
    }

    /// Builds preset `name` (one of [`SCENE_NAMES`]) for `seed`.
    pub fn by_name(name: &str, seed: u64, options: SceneOptions) -> Result<Scene, SimError> {
        if !(64..=4096).contains(&options.texture_size) || !options.texture_size.is_power_of_two() {
            return Err(SimError::BadParameter {
                name: "texture_size",
                value: options.texture_size as f64,
                allowed: "a power of two in 64..=4096 texels".to_string(),
            });
        }
        let mut rng = Rng::derive(seed, 0x0053_4345_4E45);
        let mut scene = match name {
            "room" => room(&mut rng, options),
            "street" => street(&mut rng, options),
            "desk" => desk(&mut rng, options),
            "random" => random(&mut rng, options),
            other => {
                return Err(SimError::UnknownScene {
                    name: other.to_string(),
                    allowed: SCENE_NAMES.join(", "),
                });
            }
        };
        add_movers(&mut scene, &mut rng, options.moving_objects);
        if options.night {
            scene.lighting.irradiance *= 0.03;
            scene.lighting.sky = [0.05, 0.02];
            // 100 Hz from 50 Hz mains; ±10 % is between incandescent (≈5–15 %) and magnetic-
            // ballast fluorescent lamps (≈30 %). The pixel low-pass in the dark is not modelled,
            // so deeper flicker would overstate the event rate.
            scene.lighting.flicker = Some(Flicker {
                frequency_hz: 100.0,
                amplitude: 0.1,
            });
        }
        Ok(scene)
    }

    /// Adds a texture and returns its id.
    pub fn add_texture(&mut self, texture: Texture) -> TextureId {
        self.textures.push(texture);
        self.textures.len() - 1
    }

    /// Adds a static rectangle.
    pub fn add_quad(&mut self, quad: Quad) {
        self.objects.push(Object {
            quads: vec![quad],
            motion: Motion::Static,
        });
    }

    /// `world_from_object` of object `i` at `t_s`.
    pub fn world_from_object(&self, i: usize, t_s: f64) -> Isometry3<f64> {
        self.objects[i].motion.world_from_object(t_s)
    }

    /// Casts a ray from `origin` along unit `dir` (world frame) at time `t_s`; the nearest hit
    /// farther than `min_m`, or `None` for the sky.
    pub fn cast(
        &self,
        origin: &Vector3<f64>,
        dir: &Vector3<f64>,
        t_s: f64,
        min_m: f64,
    ) -> Option<Hit> {
        let mut best: Option<Hit> = None;
        for (oi, obj) in self.objects.iter().enumerate() {
            let object_from_world = obj.motion.world_from_object(t_s).inverse();
            let o = object_from_world.transform_point(&(*origin).into()).coords;
            let d = object_from_world.transform_vector(dir);
            for (qi, q) in obj.quads.iter().enumerate() {
                let n = q.u_axis.cross(&q.v_axis);
                let denom = n.dot(&d);
                if denom.abs() < 1e-12 {
                    continue;
                }
                let s = n.dot(&(q.origin - o)) / denom;
                if s <= min_m || best.is_some_and(|b| s >= b.distance_m) {
                    continue;
                }
                let p = o + d * s;
                let rel = p - q.origin;
                let (a, b) = (rel.dot(&q.u_axis), rel.dot(&q.v_axis));
                if (0.0..=q.size_m[0]).contains(&a) && (0.0..=q.size_m[1]).contains(&b) {
                    best = Some(Hit {
                        distance_m: s,
                        object: oi,
                        quad: qi,
                        p_in_object: p,
                    });
                }
            }
        }
        best
    }
}

/// Faces of an axis-aligned (in its own yaw) box. `centre` is the centre of the bottom face.
pub fn box_quads(
    centre: Vector3<f64>,
    size_m: [f64; 3],
    yaw: f64,
    surfaces: &[Surface],
) -> Vec<Quad> {
    let r = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw);
    let (ex, ey, ez) = (r * Vector3::x(), r * Vector3::y(), Vector3::z());
    let [sx, sy, sz] = size_m;
    let c0 = centre - ex * (sx / 2.0) - ey * (sy / 2.0); // bottom corner
    let s = |i: usize| surfaces[i % surfaces.len()];
    vec![
        Quad {
            origin: c0,
            u_axis: ex,
            v_axis: ey,
            size_m: [sx, sy],
            surface: s(0),
        }, // bottom
        Quad {
            origin: c0 + ez * sz,
            u_axis: ex,
            v_axis: ey,
            size_m: [sx, sy],
            surface: s(1),
        }, // top
        Quad {
            origin: c0,
            u_axis: ex,
            v_axis: ez,
            size_m: [sx, sz],
            surface: s(2),
        }, // front (−y)
        Quad {
            origin: c0 + ey * sy,
            u_axis: ex,
            v_axis: ez,
            size_m: [sx, sz],
            surface: s(3),
        }, // back
        Quad {
            origin: c0,
            u_axis: ey,
            v_axis: ez,
            size_m: [sy, sz],
            surface: s(4),
        }, // left (−x)
        Quad {
            origin: c0 + ex * sx,
            u_axis: ey,
            v_axis: ez,
            size_m: [sy, sz],
            surface: s(5),
        }, // right
    ]
}

/// A surface with a random offset.
fn surf(texture: TextureId, texel_m: f64, albedo: f32, rng: &mut Rng) -> Surface {
    Surface {
        texture,
        texel_m,
        albedo,
        offset_texels: [rng.range(0.0, 4096.0), rng.range(0.0, 4096.0)],
    }
}

/// Generates `(kind, contrast)` textures into the scene.
fn textures(
    scene: &mut Scene,
    kinds: &[(TextureKind, f32)],
    size: usize,
    rng: &mut Rng,
) -> Vec<TextureId> {
    kinds
        .iter()
        .map(|&(k, c)| scene.add_texture(generate_with_contrast(k, size, c, rng)))
        .collect()
}

/// Adds an axis-aligned box whose faces use random textures from `pool`.
fn add_box(
    scene: &mut Scene,
    pool: &[TextureId],
    texel_m: f64,
    centre: Vector3<f64>,
    size: [f64; 3],
    yaw: f64,
    rng: &mut Rng,
) {
    let surfaces: Vec<Surface> = (0..6)
        .map(|_| {
            let t = pool[rng.below(pool.len())];
            surf(
                t,
                texel_m * rng.range(0.6, 1.5),
                rng.range(0.6, 1.0) as f32,
                rng,
            )
        })
        .collect();
    scene.objects.push(Object {
        quads: box_quads(centre, size, yaw, &surfaces),
        motion: Motion::Static,
    });
}

/// Inward-facing walls, floor and ceiling of a room `[−sx/2, sx/2] × [−sy/2, sy/2] × [0, sz]`.
fn add_room_shell(
    scene: &mut Scene,
    size: [f64; 3],
    floor: Surface,
    walls: &[Surface],
    ceiling: Surface,
    rng: &mut Rng,
) {
    let [sx, sy, sz] = size;
    let c0 = Vector3::new(-sx / 2.0, -sy / 2.0, 0.0);
    let (ex, ey, ez) = (Vector3::x(), Vector3::y(), Vector3::z());
    let w = |i: usize| walls[i % walls.len()];
    let _ = rng;
    let quads = vec![
        Quad {
            origin: c0,
            u_axis: ex,
            v_axis: ey,
            size_m: [sx, sy],
            surface: floor,
        },
        Quad {
            origin: c0 + ez * sz,
            u_axis: ex,
            v_axis: ey,
            size_m: [sx, sy],
            surface: ceiling,
        },
        Quad {
            origin: c0,
            u_axis: ex,
            v_axis: ez,
            size_m: [sx, sz],
            surface: w(0),
        },
        Quad {
            origin: c0 + ey * sy,
            u_axis: ex,
            v_axis: ez,
            size_m: [sx, sz],
            surface: w(1),
        },
        Quad {
            origin: c0,
            u_axis: ey,
            v_axis: ez,
            size_m: [sy, sz],
            surface: w(2),
        },
        Quad {
            origin: c0 + ex * sx,
            u_axis: ey,
            v_axis: ez,
            size_m: [sy, sz],
            surface: w(3),
        },
    ];
    scene.objects.push(Object {
        quads,
        motion: Motion::Static,
    });
}

/// A poster (thin rectangle) on the wall plane `y = y_wall`, facing −y, centred at `(x, z)`.
fn add_poster_y(scene: &mut Scene, surface: Surface, y_wall: f64, x: f64, z: f64, w: f64, h: f64) {
    scene.add_quad(Quad {
        origin: Vector3::new(x - w / 2.0, y_wall, z - h / 2.0),
        u_axis: Vector3::x(),
        v_axis: Vector3::z(),
        size_m: [w, h],
        surface,
    });
}

fn room(rng: &mut Rng, options: SceneOptions) -> Scene {
    let viewpoint = Viewpoint {
        anchor: Vector3::new(0.0, -1.2, 1.4),
        target: Vector3::new(0.0, 2.5, 1.0),
        free_radius_m: 0.9,
        path: None,
    };
    let mut s = Scene::empty("room", viewpoint);
    use TextureKind::*;
    let t = textures(
        &mut s,
        &[
            (DeadLeaves, 1.0),
            (Rectangles, 1.0),
            (Bricks, 0.6),
            (Noise, 0.8),
            (DeadLeaves, 0.35),
            (Rectangles, 0.8),
        ],
        options.texture_size,
        rng,
    );
    let size = [7.0, 7.0, 2.8];
    let floor = surf(t[2], 0.006, 0.8, rng);
    let walls: Vec<Surface> = (0..4)
        .map(|i| surf(t[[4, 3, 4, 4][i]], 0.005, 0.9, rng))
        .collect();
    let ceiling = surf(t[3], 0.01, 1.0, rng);
    add_room_shell(&mut s, size, floor, &walls, ceiling, rng);
    // Posters and a picture frame on the far wall and the side walls.
    for i in 0..4 {
        let sf = surf(t[[0, 1, 0, 5][i]], 0.0012, 1.0, rng);
        add_poster_y(
            &mut s,
            sf,
            3.49,
            -2.4 + 1.6 * i as f64 + rng.range(-0.2, 0.2),
            rng.range(1.2, 1.8),
            rng.range(0.5, 0.9),
            rng.range(0.6, 1.0),
        );
    }
    let furniture = [t[1], t[5], t[2], t[0]];
    let j = |rng: &mut Rng| rng.range(-0.15, 0.15);
    // Table with things on it, in front of the camera.
    let (tx, ty) = (0.2 + j(rng), 1.2 + j(rng));
    add_box(
        &mut s,
        &furniture,
        0.002,
        Vector3::new(tx, ty, 0.70),
        [1.4, 0.8, 0.05],
        j(rng) * 0.3,
        rng,
    );
    for (lx, ly) in [(-0.6, -0.3), (0.6, -0.3), (-0.6, 0.3), (0.6, 0.3)] {
        add_box(
            &mut s,
            &furniture,
            0.002,
            Vector3::new(tx + lx, ty + ly, 0.0),
            [0.05, 0.05, 0.7],
            0.0,
            rng,
        );
    }
    for _ in 0..4 {
        let size = [
            rng.range(0.1, 0.35),
            rng.range(0.1, 0.3),
            rng.range(0.05, 0.35),
        ];
        add_box(
            &mut s,
            &furniture,
            0.0015,
            Vector3::new(tx + rng.range(-0.5, 0.5), ty + rng.range(-0.25, 0.25), 0.75),
            size,
            rng.range(-0.5, 0.5),
            rng,
        );
    }
    // Shelf against the back wall, cabinet and chairs on the sides.
    add_box(
        &mut s,
        &furniture,
        0.003,
        Vector3::new(-2.0 + j(rng), 3.2, 0.0),
        [1.2, 0.5, 1.9],
        0.0,
        rng,
    );
    for k in 0..4 {
        let z = 0.3 + 0.42 * k as f64;
        for b in 0..5 {
            let h = rng.range(0.18, 0.34);
            add_box(
                &mut s,
                &furniture,
                0.001,
                Vector3::new(-2.5 + 0.2 * b as f64 + rng.range(0.0, 0.05), 2.9, z),
                [0.08, 0.2, h],
                0.0,
                rng,
            );
        }
    }
    add_box(
        &mut s,
        &furniture,
        0.003,
        Vector3::new(2.3 + j(rng), 2.6, 0.0),
        [0.8, 0.6, 1.0],
        0.1,
        rng,
    );
    add_box(
        &mut s,
        &furniture,
        0.003,
        Vector3::new(2.6, -0.5 + j(rng), 0.0),
        [0.6, 1.6, 0.8],
        0.0,
        rng,
    );
    add_box(
        &mut s,
        &furniture,
        0.003,
        Vector3::new(-2.7, 0.3 + j(rng), 0.0),
        [0.5, 0.5, 0.45],
        0.4,
        rng,
    );
    add_box(
        &mut s,
        &furniture,
        0.003,
        Vector3::new(-1.0, 1.9, 0.0),
        [0.45, 0.45, 0.45],
        0.2,
        rng,
    );
    s
}

fn street(rng: &mut Rng, options: SceneOptions) -> Scene {
    let length = 400.0;
    let viewpoint = Viewpoint {
        anchor: Vector3::new(0.0, 0.0, 1.5),
        target: Vector3::new(0.0, 40.0, 1.3),
        free_radius_m: 1.2,
        path: Some((Vector3::y(), 250.0)),
    };
    let mut s = Scene::empty("street", viewpoint);
    s.lighting = Lighting {
        to_light: Vector3::new(-0.5, 0.3, 0.8).normalize(),
        ambient: 0.35,
        irradiance: 1.0,
        sky: [0.95, 0.75],
        flicker: None,
    };
    use TextureKind::*;
    let t = textures(
        &mut s,
        &[
            (Road, 1.0),
            (Facade, 1.0),
            (Facade, 0.8),
            (Bricks, 0.7),
            (DeadLeaves, 0.8),
            (Rectangles, 1.0),
            (Noise, 0.6),
        ],
        options.texture_size,
        rng,
    );
    // Road and sidewalks.
    let road = surf(t[0], 0.008, 1.0, rng);
    s.add_quad(Quad {
        origin: Vector3::new(-4.0, -50.0, 0.0),
        u_axis: Vector3::x(),
        v_axis: Vector3::y(),
        size_m: [8.0, length],
        surface: road,
    });
    for side in [-1.0, 1.0] {
        let walk = surf(t[3], 0.004, 0.9, rng);
        let x0 = if side < 0.0 { -7.0 } else { 4.0 };
        add_box(
            &mut s,
            &[t[3]],
            0.004,
            Vector3::new(x0 + 1.5, -50.0 + length / 2.0, 0.0),
            [3.0, length, 0.15],
            0.0,
            rng,
        );
        let _ = walk;
    }
    // Buildings: a row of boxes on each side with facades.
    for side in [-1.0f64, 1.0] {
        let mut y = -50.0;
        while y < length - 60.0 {
            let w = rng.range(8.0, 22.0);
            let h = rng.range(7.0, 28.0);
            let depth = rng.range(8.0, 15.0);
            let setback = rng.range(0.0, 1.5);
            let x = side * (7.0 + setback + depth / 2.0);
            let texel = rng.range(0.015, 0.03);
            add_box(
                &mut s,
                &[t[1], t[2], t[5]],
                texel,
                Vector3::new(x, y + w / 2.0, 0.0),
                [depth, w, h],
                0.0,
                rng,
            );
            y += w + if rng.chance(0.25) {
                rng.range(2.0, 8.0)
            } else {
                0.0
            };
        }
    }
    // Far geometry: a skyline beyond the end of the street and distant towers.
    for k in 0..12 {
        let x = -120.0 + 20.0 * k as f64 + rng.range(-5.0, 5.0);
        let h = rng.range(15.0, 60.0);
        add_box(
            &mut s,
            &[t[1], t[2], t[4]],
            0.08,
            Vector3::new(x, length + rng.range(0.0, 150.0), 0.0),
            [rng.range(12.0, 25.0), 15.0, h],
            0.0,
            rng,
        );
    }
    // Parked cars and poles along the sidewalks, out of the driving corridor.
    let mut y = -30.0;
    while y < length - 80.0 {
        let side = if rng.chance(0.5) { -1.0 } else { 1.0 };
        add_box(
            &mut s,
            &[t[5], t[4], t[6]],
            0.004,
            Vector3::new(side * 3.1, y, 0.0),
            [1.8, 4.3, 1.45],
            rng.range(-0.05, 0.05),
            rng,
        );
        y += rng.range(6.0, 25.0);
    }
    let mut y = -40.0;
    while y < length - 60.0 {
        for side in [-1.0, 1.0] {
            add_box(
                &mut s,
                &[t[6]],
                0.005,
                Vector3::new(side * 4.5, y, 0.15),
                [0.15, 0.15, 5.0],
                0.0,
                rng,
            );
        }
        y += rng.range(15.0, 30.0);
    }
    s
}

fn desk(rng: &mut Rng, options: SceneOptions) -> Scene {
    let viewpoint = Viewpoint {
        anchor: Vector3::new(0.0, -0.55, 1.2),
        target: Vector3::new(0.0, 0.05, 0.75),
        free_radius_m: 0.15,
        path: None,
    };
    let mut s = Scene::empty("desk", viewpoint);
    use TextureKind::*;
    let t = textures(
        &mut s,
        &[
            (DeadLeaves, 0.5),
            (Rectangles, 1.0),
            (Noise, 0.6),
            (DeadLeaves, 0.4),
            (Rectangles, 0.8),
        ],
        options.texture_size,
        rng,
    );
    // Room behind the desk (closed, so no sky).
    let floor = surf(t[2], 0.004, 0.7, rng);
    let walls: Vec<Surface> = (0..4).map(|_| surf(t[3], 0.004, 0.9, rng)).collect();
    add_room_shell(
        &mut s,
        [4.0, 4.0, 2.6],
        floor,
        &walls,
        surf(t[2], 0.01, 1.0, rng),
        rng,
    );
    // Desk top with a wall right behind it.
    let top = surf(t[0], 0.0005, 0.9, rng);
    add_box(
        &mut s,
        &[t[0]],
        0.0005,
        Vector3::new(0.0, 0.15, 0.72),
        [1.6, 0.8, 0.03],
        0.0,
        rng,
    );
    s.add_quad(Quad {
        origin: Vector3::new(-0.8, -0.25, 0.7505),
        u_axis: Vector3::x(),
        v_axis: Vector3::y(),
        size_m: [1.6, 0.8],
        surface: top,
    });
    let wall = surf(t[4], 0.0008, 0.9, rng);
    add_poster_y(&mut s, wall, 0.6, 0.0, 1.1, 1.6, 0.7);
    // Books, boxes, a keyboard, a mug-sized box, a monitor.
    let pool = [t[1], t[3], t[4]];
    for _ in 0..10 {
        let size = [
            rng.range(0.04, 0.22),
            rng.range(0.04, 0.28),
            rng.range(0.015, 0.12),
        ];
        let pos = Vector3::new(rng.range(-0.55, 0.55), rng.range(-0.15, 0.4), 0.75);
        add_box(&mut s, &pool, 0.0003, pos, size, rng.range(-0.6, 0.6), rng);
    }
    add_box(
        &mut s,
        &pool,
        0.0003,
        Vector3::new(0.1, -0.05, 0.75),
        [0.44, 0.14, 0.025],
        0.05,
        rng,
    );
    add_box(
        &mut s,
        &pool,
        0.0005,
        Vector3::new(0.0, 0.45, 0.75),
        [0.2, 0.15, 0.12],
        0.0,
        rng,
    );
    add_box(
        &mut s,
        &pool,
        0.0006,
        Vector3::new(0.0, 0.47, 0.87),
        [0.6, 0.04, 0.36],
        0.0,
        rng,
    );
    s
}

/// Random box world for training diversity: a room of random size with random furniture,
/// textures, texel sizes and lighting.
fn random(rng: &mut Rng, options: SceneOptions) -> Scene {
    let sx = rng.range(4.0, 14.0);
    let sy = rng.range(4.0, 14.0);
    let sz = rng.range(2.4, 5.0);
    let anchor = Vector3::new(
        rng.range(-0.2, 0.2) * sx,
        rng.range(-0.3, -0.1) * sy,
        rng.range(1.0, sz - 0.8),
    );
    let target = Vector3::new(rng.range(-0.4, 0.4) * sx, 0.45 * sy, rng.range(0.3, 2.0));
    let free = 0.8;
    let viewpoint = Viewpoint {
        anchor,
        target,
        free_radius_m: free,
        path: None,
    };
    let mut s = Scene::empty("random", viewpoint);
    let lat = rng.range(0.3, 1.2);
    let az = rng.range(0.0, 2.0 * PI);
    s.lighting.to_light = Vector3::new(lat.cos() * az.cos(), lat.cos() * az.sin(), lat.sin());
    s.lighting.ambient = rng.range(0.25, 0.7) as f32;
    s.lighting.irradiance = rng.log_range(0.3, 1.0) as f32;
    let n_tex = 4 + rng.below(5);
    let kinds: Vec<(TextureKind, f32)> = (0..n_tex)
        .map(|_| {
            (
                TextureKind::ALL_NATURAL[rng.below(6)],
                rng.range(0.3, 1.0) as f32,
            )
        })
        .collect();
    let t = textures(&mut s, &kinds, options.texture_size, rng);
    let pick = |rng: &mut Rng| t[rng.below(t.len())];
    let floor = {
        let k = pick(rng);
        surf(k, rng.log_range(0.002, 0.02), 0.8, rng)
    };
    let walls: Vec<Surface> = (0..4)
        .map(|_| {
            let k = pick(rng);
            surf(k, rng.log_range(0.002, 0.02), 0.9, rng)
        })
        .collect();
    let ceiling = {
        let k = pick(rng);
        surf(k, 0.01, 1.0, rng)
    };
    add_room_shell(&mut s, [sx, sy, sz], floor, &walls, ceiling, rng);
    let n_boxes = 6 + rng.below(20);
    let mut placed = 0;
    let mut tries = 0;
    while placed < n_boxes && tries < 500 {
        tries += 1;
        let size = [
            rng.log_range(0.1, 2.0),
            rng.log_range(0.1, 2.0),
            rng.log_range(0.1, sz * 0.8),
        ];
        let c = Vector3::new(
            rng.range(-0.5, 0.5) * sx,
            rng.range(-0.5, 0.5) * sy,
            if rng.chance(0.2) {
                rng.range(0.0, sz * 0.5)
            } else {
                0.0
            },
        );
        let reach = 0.5 * (size[0] * size[0] + size[1] * size[1]).sqrt();
        let horizontal = ((c.x - anchor.x).powi(2) + (c.y - anchor.y).powi(2)).sqrt();
        if horizontal < reach + free + 0.3 {
            continue; // keep the camera's free region clear
        }
        let pool: Vec<TextureId> = (0..3).map(|_| pick(rng)).collect();
        let texel = rng.log_range(0.0008, 0.01);
        add_box(&mut s, &pool, texel, c, size, rng.range(-PI, PI), rng);
        placed += 1;
    }
    s
}

/// Adds `n` boxes that move independently (people, carts, swinging doors), placed around the
/// target outside the cameras' free region.
fn add_movers(scene: &mut Scene, rng: &mut Rng, n: usize) {
    if n == 0 {
        return;
    }
    let pool: Vec<TextureId> = (0..scene.textures.len()).collect();
    let vp = scene.viewpoint;
    let to_target = vp.target - vp.anchor;
    let dist = to_target.norm().max(1.0);
    let fwd = to_target / dist;
    let side = fwd.cross(&Vector3::z()).normalize();
    let scale = (dist / 3.0).clamp(0.1, 3.0);
    for _ in 0..n {
        let at =
            vp.anchor + fwd * rng.range(0.5, 0.9) * dist + side * rng.range(-0.6, 0.6) * dist * 0.5;
        let size = [
            0.3 * scale * rng.range(0.7, 1.5),
            0.3 * scale * rng.range(0.7, 1.5),
            0.5 * scale * rng.range(0.6, 1.6),
        ];
        let bottom = Vector3::new(at.x, at.y, (at.z - size[2] / 2.0).max(0.0));
        let surfaces: Vec<Surface> = (0..6)
            .map(|_| {
                let k = pool[rng.below(pool.len())];
                surf(k, 0.002 * scale, 1.0, rng)
            })
            .collect();
        let axis = (side + Vector3::z() * rng.range(-0.3, 0.3)).normalize();
        let motion = Motion::Oscillate {
            pivot: bottom,
            axis,
            amplitude_m: rng.range(0.2, 0.5) * scale,
            period_s: rng.range(1.5, 4.0),
            phase: rng.range(0.0, 2.0 * PI),
            spin_radps: rng.range(-1.0, 1.0),
        };
        scene.objects.push(Object {
            quads: box_quads(bottom, size, rng.range(-PI, PI), &surfaces),
            motion,
        });
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::texture::generate;

    #[test]
    fn presets_build_and_keep_the_anchor_free() {
        for name in SCENE_NAMES {
            let s = Scene::by_name(
                name,
                5,
                SceneOptions {
                    texture_size: 64,
                    ..Default::default()
                },
            )
            .unwrap();
            assert!(!s.objects.is_empty());
            // From the anchor, every direction reaches geometry or sky no closer than the radius.
            let mut rng = Rng::new(1);
            for _ in 0..500 {
                let d = Vector3::new(rng.normal(), rng.normal(), rng.normal()).normalize();
                if let Some(h) = s.cast(&s.viewpoint.anchor, &d, 0.0, 0.0) {
                    assert!(
                        h.distance_m > s.viewpoint.free_radius_m,
                        "{name}: hit at {} m",
                        h.distance_m
                    );
                }
            }
        }
        let err = Scene::by_name("moon", 1, SceneOptions::default())
            .unwrap_err()
            .to_string();
        assert!(err.contains("room, street, desk, random"), "{err}");
    }

    #[test]
    fn cast_finds_the_nearest_plane() {
        let mut s = Scene::empty(
            "t",
            Viewpoint {
                anchor: Vector3::zeros(),
                target: Vector3::y(),
                free_radius_m: 1.0,
                path: None,
            },
        );
        let tex = s.add_texture(generate(TextureKind::Checker, 64, &mut Rng::new(1)));
        let sf = Surface {
            texture: tex,
            texel_m: 0.01,
            albedo: 1.0,
            offset_texels: [0.0; 2],
        };
        for y in [5.0, 3.0, 8.0] {
            s.add_quad(Quad {
                origin: Vector3::new(-10.0, y, -10.0),
                u_axis: Vector3::x(),
                v_axis: Vector3::z(),
                size_m: [20.0, 20.0],
                surface: sf,
            });
        }
        let h = s
            .cast(&Vector3::zeros(), &Vector3::new(0.0, 1.0, 0.0), 0.0, 0.0)
            .unwrap();
        assert!((h.distance_m - 3.0).abs() < 1e-12);
        assert_eq!(h.object, 1);
        assert!(
            s.cast(&Vector3::zeros(), &Vector3::new(0.0, -1.0, 0.0), 0.0, 0.0)
                .is_none()
        );
    }
}
