//! The simulated D455: RGB (u8) and depth (Z16, millimetres along the optical axis) by ray
//! casting the [`World`], from a camera on the pan-tilt gimbal of the vehicle.
//!
//! Camera model: a pinhole with the D455 depth stream's field of view (about 89 x 58 degrees;
//! fx = fy = 430 px at 848x480), scaled to the configured resolution so that the field of view
//! stays the same. Pixel (u, v) has its centre at (u + 0.5, v + 0.5); the principal point is the
//! image centre. The optical frame is x right, y down, z forward (RealSense convention); depth
//! is the z coordinate of the hit point in that frame, 0 where there is no valid return
//! (closer than `min_depth` or farther than `max_depth`), as the D455 reports it.

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

use super::culling::{TileLists, View, TILE_PX};
use super::geometry::Ray;
use super::texture::Rgb;
use super::world::{Material, World, SURFACE_CEILING, SURFACE_FLOOR, SURFACE_NONE};
use super::SimError;

/// The D455 depth stream's native resolution and focal length.
pub const D455_WIDTH: u32 = 848;
pub const D455_HEIGHT: u32 = 480;
pub const D455_FOCAL_PX: f64 = 430.0;
/// A resolution that two CPU cores render comfortably at the policy's rate (16:9, as 848x480).
pub const DEFAULT_WIDTH: u32 = 192;
pub const DEFAULT_HEIGHT: u32 = 108;

/// Pinhole intrinsics in pixels.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Intrinsics {
    pub width: u32,
    pub height: u32,
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
}

impl Intrinsics {
    /// D455-like intrinsics at `width` x `height` (each from 8 up to 848 x 480), keeping the
    /// D455's field of view.
    pub fn d455(width: u32, height: u32) -> Result<Self, SimError> {
        if !(8..=D455_WIDTH).contains(&width) || !(8..=D455_HEIGHT).contains(&height) {
            return Err(SimError::BadResolution {
                width,
                height,
                expected: format!("8..={D455_WIDTH} x 8..={D455_HEIGHT}"),
            });
        }
        Ok(Self {
            width,
            height,
            fx: D455_FOCAL_PX * f64::from(width) / f64::from(D455_WIDTH),
            fy: D455_FOCAL_PX * f64::from(height) / f64::from(D455_HEIGHT),
            cx: f64::from(width) / 2.0,
            cy: f64::from(height) / 2.0,
        })
    }

    pub fn pixel_count(&self) -> usize {
        self.width as usize * self.height as usize
    }

    /// Horizontal field of view in radians.
    pub fn hfov(&self) -> f64 {
        2.0 * (f64::from(self.width) / 2.0 / self.fx).atan()
    }
}

impl Default for Intrinsics {
    fn default() -> Self {
        Self::d455(DEFAULT_WIDTH, DEFAULT_HEIGHT).expect("default resolution is valid")
    }
}

/// Where the camera is and where it looks, in the world NED frame.
///
/// `yaw` is the optical axis' heading (0 = north/+x, positive toward east/+y) and `pitch` its
/// elevation (positive = looking up). The camera does not roll: the gimbal's tilt axis stays
/// level because the vehicle frame used here is yaw-only (see [`crate::sim`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CameraPose {
    pub position: Vector3<f64>,
    pub yaw: f64,
    pub pitch: f64,
}

/// Where the gimbal sits on the vehicle: the camera's offset from the vehicle centre in the
/// yaw-only body frame (x forward, y right, z down), metres.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct GimbalMount {
    pub offset: [f64; 3],
}

impl Default for GimbalMount {
    fn default() -> Self {
        // A D455 on a pan-tilt head a little forward of and below the centre.
        Self {
            offset: [0.12, 0.0, 0.05],
        }
    }
}

impl CameraPose {
    /// The camera on the gimbal: `pan` (yaw relative to the vehicle, positive right) and
    /// `tilt` (pitch, positive up) in radians, on a vehicle at `position` with heading `yaw`.
    pub fn on_gimbal(
        position: Vector3<f64>,
        vehicle_yaw: f64,
        pan: f64,
        tilt: f64,
        mount: &GimbalMount,
    ) -> Self {
        let (s, c) = vehicle_yaw.sin_cos();
        let [ox, oy, oz] = mount.offset;
        let offset = Vector3::new(c * ox - s * oy, s * ox + c * oy, oz);
        Self {
            position: position + offset,
            yaw: vehicle_yaw + pan,
            pitch: tilt,
        }
    }

    /// Unit vectors of the optical frame in world NED: (right, down, forward).
    pub fn basis(&self) -> (Vector3<f64>, Vector3<f64>, Vector3<f64>) {
        let (sy, cy) = self.yaw.sin_cos();
        let (sp, cp) = self.pitch.sin_cos();
        let forward = Vector3::new(cp * cy, cp * sy, -sp);
        let right = Vector3::new(-sy, cy, 0.0);
        let down = Vector3::new(sp * cy, sp * sy, cp);
        (right, down, forward)
    }
}

/// One rendered frame. Buffers are row-major, top row first, allocated once by
/// [`RenderedFrame::new`] and overwritten by [`Renderer::render_into`].
#[derive(Debug, Clone)]
pub struct RenderedFrame {
    pub intrinsics: Intrinsics,
    pub pose: CameraPose,
    /// RGB8, 3 bytes a pixel.
    pub rgb: Vec<u8>,
    /// Z16 depth in millimetres, 0 = no data.
    pub depth_mm: Vec<u16>,
    /// Which surface each pixel sees (see [`crate::sim::world::SURFACE_FLOOR`] and friends),
    /// simulator-only ground truth.
    pub surface: Vec<u16>,
    /// The renderer's per-tile object lists, kept so that a frame allocates nothing.
    culling: TileLists,
}

impl RenderedFrame {
    pub fn new(intrinsics: Intrinsics) -> Self {
        let n = intrinsics.pixel_count();
        Self {
            intrinsics,
            pose: CameraPose {
                position: Vector3::zeros(),
                yaw: 0.0,
                pitch: 0.0,
            },
            rgb: vec![0; n * 3],
            depth_mm: vec![0; n],
            surface: vec![SURFACE_NONE; n],
            culling: TileLists::default(),
        }
    }
}

/// Shading and sensor-range settings.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct RenderSettings {
    /// Closest valid depth, metres (the D455's min-Z is about 0.5 m at 848x480).
    pub min_depth: f64,
    /// Farthest valid depth, metres.
    pub max_depth: f64,
    /// Distance at which fog has covered 63 % of a surface's colour, metres.
    pub fog_distance: f64,
}

impl Default for RenderSettings {
    fn default() -> Self {
        Self {
            min_depth: 0.4,
            max_depth: 20.0,
            fog_distance: 40.0,
        }
    }
}

const FOG_COLOR: [f64; 3] = [175.0, 175.0, 180.0];
const AMBIENT: f64 = 0.45;
/// Posters and coloured objects look printed and bright: extra light that keeps them vivid.
const SELF_LIGHT: f64 = 0.3;

/// Ray-casting renderer for one resolution. Holds the per-column and per-row ray offsets so
/// that a frame costs only the casts.
#[derive(Debug, Clone)]
pub struct Renderer {
    pub intrinsics: Intrinsics,
    pub settings: RenderSettings,
    column_offset: Vec<f64>,
    row_offset: Vec<f64>,
    /// The pixels' left and top edges in the same units (one more than columns and rows).
    column_edges: Vec<f64>,
    row_edges: Vec<f64>,
    key_light: Vector3<f64>,
    fill_light: Vector3<f64>,
}

impl Renderer {
    pub fn new(intrinsics: Intrinsics, settings: RenderSettings) -> Self {
        let column_offset = (0..intrinsics.width)
            .map(|u| (f64::from(u) + 0.5 - intrinsics.cx) / intrinsics.fx)
            .collect();
        let row_offset = (0..intrinsics.height)
            .map(|v| (f64::from(v) + 0.5 - intrinsics.cy) / intrinsics.fy)
            .collect();
        let column_edges = (0..=intrinsics.width)
            .map(|u| (f64::from(u) - intrinsics.cx) / intrinsics.fx)
            .collect();
        let row_edges = (0..=intrinsics.height)
            .map(|v| (f64::from(v) - intrinsics.cy) / intrinsics.fy)
            .collect();
        Self {
            intrinsics,
            settings,
            column_offset,
            row_offset,
            column_edges,
            row_edges,
            // Toward the lights, NED: a key light above and a horizontal fill, so that the
            // four wall orientations get four different tones.
            key_light: Vector3::new(0.35, 0.25, -1.0).normalize(),
            fill_light: Vector3::new(-0.8, 0.6, 0.0),
        }
    }

    /// A new frame buffer of this renderer's resolution.
    pub fn new_frame(&self) -> RenderedFrame {
        RenderedFrame::new(self.intrinsics)
    }

    /// Renders `world` from `pose` into `frame` (which must come from [`Renderer::new_frame`]
    /// or have the same intrinsics). No allocation.
    pub fn render_into(
        &self,
        world: &World,
        pose: &CameraPose,
        frame: &mut RenderedFrame,
    ) -> Result<(), SimError> {
        self.render(world, pose, frame, true)
    }

    /// As [`render_into`](Self::render_into) without the colour image (left as it was): depth
    /// and surfaces are all the policy's training env reads, and shading is a fifth of a frame.
    pub fn render_depth_into(
        &self,
        world: &World,
        pose: &CameraPose,
        frame: &mut RenderedFrame,
    ) -> Result<(), SimError> {
        self.render(world, pose, frame, false)
    }

    fn render(
        &self,
        world: &World,
        pose: &CameraPose,
        frame: &mut RenderedFrame,
        colour: bool,
    ) -> Result<(), SimError> {
        if frame.intrinsics != self.intrinsics {
            return Err(SimError::FrameMismatch {
                frame: (frame.intrinsics.width, frame.intrinsics.height),
                renderer: (self.intrinsics.width, self.intrinsics.height),
            });
        }
        frame.pose = *pose;
        let (right, down, forward) = pose.basis();
        let max_t = self.settings.max_depth * 4.0;
        let width = self.intrinsics.width as usize;
        let view = View {
            origin: pose.position,
            right,
            down,
            forward,
            column_edges: &self.column_edges,
            row_edges: &self.row_edges,
        };
        frame.culling.build(world, &view);
        // Tile by tile: each tile's pixels share its candidates.
        for (ty, rows) in self.row_offset.chunks(TILE_PX).enumerate() {
            for (tx, columns) in self.column_offset.chunks(TILE_PX).enumerate() {
                let candidates = frame.culling.tile(tx, ty);
                for (dv, &b) in rows.iter().enumerate() {
                    let v = ty * TILE_PX + dv;
                    let row_dir = forward + down * b;
                    for (du, &a) in columns.iter().enumerate() {
                        let u = tx * TILE_PX + du;
                        // The direction's forward component is 1, so t is the optical-axis depth.
                        let dir = row_dir + right * a;
                        let index = v * width + u;
                        let hit = world.first_surface_among(pose.position, dir, max_t, candidates);
                        let (depth, surface) = match hit {
                            Some((t, surface)) => {
                                let valid =
                                    t >= self.settings.min_depth && t <= self.settings.max_depth;
                                (if valid { millimetres(t) } else { 0 }, surface)
                            }
                            None => (0, SURFACE_NONE),
                        };
                        frame.depth_mm[index] = depth;
                        frame.surface[index] = surface;
                        if colour {
                            let color = hit.map_or([0, 0, 0], |(t, surface)| {
                                let ray = Ray::new(pose.position, dir);
                                let point = ray.at(t);
                                let normal = world.surface_normal(&ray, surface);
                                let base = surface_color(world, surface, &point, &normal);
                                self.shade(world, surface, base, &normal, t)
                            });
                            frame.rgb[index * 3..index * 3 + 3].copy_from_slice(&color);
                        }
                    }
                }
            }
        }
        Ok(())
    }

    fn shade(&self, world: &World, surface: u16, base: Rgb, normal: &Vector3<f64>, t: f64) -> Rgb {
        let lit = world.is_salient(surface);
        let light = AMBIENT
            + 0.45 * normal.dot(&self.key_light).max(0.0)
            + 0.25 * normal.dot(&self.fill_light).max(0.0)
            + if lit { SELF_LIGHT } else { 0.0 };
        let fog = (-t / self.settings.fog_distance).exp();
        let mut out = [0u8; 3];
        for c in 0..3 {
            let lit = (f64::from(base[c]) * light).min(255.0);
            out[c] = (lit * fog + FOG_COLOR[c] * (1.0 - fog)).round() as u8;
        }
        out
    }
}

/// A positive depth in whole millimetres, rounded half away from zero as `f64::round` does,
/// saturating at `u16::MAX`; without SSE4.1 `round` is a library call, and the renderer makes
/// one per pixel.
fn millimetres(t: f64) -> u16 {
    let mm = t * 1000.0;
    let whole = mm as u32; // truncates; exact below 2^32
    let rounded = if mm - f64::from(whole) >= 0.5 {
        whole.saturating_add(1)
    } else {
        whole
    };
    u16::try_from(rounded).unwrap_or(u16::MAX)
}

/// The unshaded colour of a surface at a point, with texture coordinates laid out so that a
/// viewer facing the surface sees u to the right and v downward.
fn surface_color(world: &World, surface: u16, p: &Vector3<f64>, normal: &Vector3<f64>) -> Rgb {
    match surface {
        SURFACE_FLOOR => world.floor_color,
        SURFACE_CEILING => world.ceiling_color,
        _ => match world.object(surface) {
            None => [0, 0, 0],
            Some(object) => match object.material {
                Material::Flat(c) => c,
                Material::Textured { pattern, palette } => {
                    let b = object.shape.bounds();
                    let size = b.max - b.min;
                    let frac = |axis: usize| {
                        if size[axis] > 0.0 {
                            (p[axis] - b.min[axis]) / size[axis]
                        } else {
                            0.5
                        }
                    };
                    let (u, v) = if normal.x.abs() > 0.5 {
                        let u = frac(1);
                        (if normal.x > 0.0 { 1.0 - u } else { u }, frac(2))
                    } else if normal.y.abs() > 0.5 {
                        let u = frac(0);
                        (if normal.y > 0.0 { u } else { 1.0 - u }, frac(2))
                    } else {
                        (frac(0), frac(1))
                    };
                    palette[pattern.palette_index(u, v)]
                }
            },
        },
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::culling::Candidate;
    use crate::sim::world::{SurfaceKind, WorldBuilder, SURFACE_FIRST_OBJECT};

    #[test]
    fn millimetres_round_as_f64_round_does_and_saturate() {
        let mut rng = crate::sim::rng::SplitMix64::new(9);
        let halves = (0..2000).map(|k| (f64::from(k) + 0.5) / 1000.0);
        let random = (0..20_000).map(|_| rng.range(0.0, 70.0));
        for t in halves
            .chain(random)
            .chain([0.0, 1e-4, 65.535, 65.5355, 1e6])
        {
            let expected = (t * 1000.0).round() as u16; // saturating, as `as` is
            assert_eq!(millimetres(t), expected, "t = {t}");
        }
    }

    #[test]
    fn culled_frames_see_what_every_object_tested_sees() {
        // Every pixel against every object (no culling), from poses all over the
        // named and training worlds, looking up, down and sideways: the same surface and depth,
        // and every object hit listed in the pixel's tile with a bound no farther than the hit.
        let renderer = Renderer::new(Intrinsics::d455(96, 54).unwrap(), RenderSettings::default());
        let mut frame = renderer.new_frame();
        let mut rng = crate::sim::rng::SplitMix64::new(5);
        let (mut pixels, mut objects_seen) = (0, 0);
        for (name, seed) in [
            ("office", 1),
            ("warehouse", 2),
            ("corridor", 3),
            ("random", 4),
        ] {
            let world = World::generate(name, seed).unwrap();
            let b = world.bounds;
            // Every object, in its order: the cast without culling.
            let every: Vec<Candidate> = (0..world.objects.len() as u32)
                .map(|object| Candidate {
                    object,
                    nearest: f64::NEG_INFINITY,
                    rank: object + 1,
                })
                .collect();
            for _ in 0..12 {
                let pose = CameraPose {
                    position: Vector3::new(
                        rng.range(b.min.x, b.max.x),
                        rng.range(b.min.y, b.max.y),
                        rng.range(-world.ceiling_height + 0.2, -0.2),
                    ),
                    yaw: rng.range(-3.2, 3.2),
                    pitch: rng.range(-1.2, 1.2),
                };
                renderer
                    .render_depth_into(&world, &pose, &mut frame)
                    .unwrap();
                let (right, down, forward) = pose.basis();
                for (v, &bv) in renderer.row_offset.iter().enumerate() {
                    for (u, &au) in renderer.column_offset.iter().enumerate() {
                        let ray = Ray::new(pose.position, forward + down * bv + right * au);
                        let expected = world.first_surface_among(
                            ray.origin,
                            ray.dir,
                            renderer.settings.max_depth * 4.0,
                            &every,
                        );
                        let i = v * 96 + u;
                        let surface = expected.map_or(SURFACE_NONE, |(_, surface)| surface);
                        assert_eq!(
                            frame.surface[i], surface,
                            "{name} {pose:?} pixel ({u}, {v})"
                        );
                        assert_eq!(
                            frame.depth_mm[i],
                            expected.map_or(0, |(t, _)| {
                                let settings = &renderer.settings;
                                let valid = t >= settings.min_depth && t <= settings.max_depth;
                                if valid {
                                    (t * 1000.0).round() as u16
                                } else {
                                    0
                                }
                            }),
                            "{name} {pose:?} pixel ({u}, {v})"
                        );
                        // Every object the ray meets is in its tile's list, and no nearer than
                        // the tile's bound for it.
                        let listed = frame.culling.tile(u / TILE_PX, v / TILE_PX);
                        for (index, object) in world.objects.iter().enumerate() {
                            if let Some(t) = object.shape.entry_t(&ray, f64::INFINITY) {
                                let candidate = listed.iter().find(|c| c.object as usize == index);
                                assert!(
                                    candidate.is_some_and(|c| c.nearest <= t),
                                    "{name} {pose:?} pixel ({u}, {v}): object {index} at {t} \
                                     against {candidate:?}"
                                );
                            }
                        }
                        pixels += 1;
                        objects_seen += usize::from(surface >= SURFACE_FIRST_OBJECT);
                    }
                }
            }
        }
        assert!(
            objects_seen > pixels / 3,
            "{objects_seen} of {pixels} pixels see an object"
        );
    }

    fn room() -> World {
        // Interior 0..10 x 0..4, ceiling 3 m.
        WorldBuilder::room(0.0, 0.0, 10.0, 4.0, 3.0).finish("room", 0)
    }

    #[test]
    fn d455_intrinsics_keep_the_field_of_view() {
        let full = Intrinsics::d455(848, 480).unwrap();
        let small = Intrinsics::default();
        assert!((full.hfov() - small.hfov()).abs() < 1e-12);
        assert!((full.hfov().to_degrees() - 89.2).abs() < 0.5);
        assert!(Intrinsics::d455(1920, 1080).is_err());
        assert!(Intrinsics::d455(4, 4).is_err());
    }

    #[test]
    fn depth_equals_analytic_distance_to_a_wall() {
        let world = room();
        let renderer = Renderer::new(Intrinsics::d455(64, 36).unwrap(), RenderSettings::default());
        let mut frame = renderer.new_frame();
        // Facing the east end wall (x = 10) from x = 3: every wall pixel's optical depth is 7 m,
        // whatever its image position, because depth is measured along the optical axis.
        let pose = CameraPose {
            position: Vector3::new(3.0, 2.0, -1.5),
            yaw: 0.0,
            pitch: 0.0,
        };
        renderer.render_into(&world, &pose, &mut frame).unwrap();
        let w = 64;
        let centre = 18 * w + 32;
        assert_eq!(frame.depth_mm[centre], 7000);
        assert!(frame.surface[centre] >= SURFACE_FIRST_OBJECT);
        let mut wall_pixels = 0;
        for (i, &s) in frame.surface.iter().enumerate() {
            if world.surface_kind(s) == Some(SurfaceKind::Wall) {
                let (u, v) = ((i % w) as f64 + 0.5, (i / w) as f64 + 0.5);
                // Back-project: the hit is on x = 10 or on a side wall y = 0 / y = 4.
                let depth = f64::from(frame.depth_mm[i]) / 1000.0;
                let i_ = &frame.intrinsics;
                let y = 2.0 + (u - i_.cx) / i_.fx * depth;
                let on_end = (3.0 + depth - 10.0).abs() < 1e-3;
                let on_side = (y - 0.0).abs() < 1e-3 || (y - 4.0).abs() < 1e-3;
                assert!(on_end || on_side, "pixel ({u}, {v}) depth {depth} y {y}");
                wall_pixels += 1;
            }
        }
        assert!(wall_pixels > 0);
        // Looking down at 90 degrees: the floor is 1.5 m below the centre pixel.
        let down = CameraPose {
            pitch: -std::f64::consts::FRAC_PI_2,
            ..pose
        };
        renderer.render_into(&world, &down, &mut frame).unwrap();
        assert_eq!(frame.depth_mm[centre], 1500);
        assert_eq!(frame.surface[centre], SURFACE_FLOOR);
    }

    #[test]
    fn gimbal_pan_turns_the_view_and_out_of_range_depth_is_zero() {
        let world = room();
        let renderer = Renderer::new(Intrinsics::d455(32, 18).unwrap(), RenderSettings::default());
        let mut frame = renderer.new_frame();
        // Vehicle heading north at y = 2 with the camera panned 90 degrees right (east): it
        // sees the y = 4 wall 2 m away.
        let mount = GimbalMount {
            offset: [0.0, 0.0, 0.0],
        };
        let pose = CameraPose::on_gimbal(
            Vector3::new(5.0, 2.0, -1.5),
            0.0,
            std::f64::consts::FRAC_PI_2,
            0.0,
            &mount,
        );
        renderer.render_into(&world, &pose, &mut frame).unwrap();
        assert_eq!(frame.depth_mm[9 * 32 + 16], 2000);
        // Against a wall closer than min_depth the sensor reports no data.
        let close = CameraPose {
            position: Vector3::new(9.8, 2.0, -1.5),
            yaw: 0.0,
            pitch: 0.0,
        };
        renderer.render_into(&world, &close, &mut frame).unwrap();
        assert_eq!(frame.depth_mm[9 * 32 + 16], 0);
        let mut other = RenderedFrame::new(Intrinsics::d455(16, 9).unwrap());
        assert!(renderer.render_into(&world, &close, &mut other).is_err());
    }

    #[test]
    fn posters_are_more_colourful_than_walls() {
        let world = World::generate("corridor", 1).unwrap();
        let renderer = Renderer::new(Intrinsics::default(), RenderSettings::default());
        let mut frame = renderer.new_frame();
        let pose = CameraPose {
            position: world.start,
            yaw: world.start_yaw,
            pitch: 0.0,
        };
        renderer.render_into(&world, &pose, &mut frame).unwrap();
        let saturation = |kind: SurfaceKind| {
            let (mut sum, mut n) = (0.0, 0);
            for (i, &s) in frame.surface.iter().enumerate() {
                if world.surface_kind(s) == Some(kind) {
                    let px = &frame.rgb[i * 3..i * 3 + 3];
                    let hi = px.iter().max().copied().unwrap_or(0);
                    let lo = px.iter().min().copied().unwrap_or(0);
                    sum += f64::from(hi - lo);
                    n += 1;
                }
            }
            (n > 0).then(|| sum / f64::from(n))
        };
        let walls = saturation(SurfaceKind::Wall).expect("walls visible");
        let posters = saturation(SurfaceKind::Poster).expect("posters visible");
        assert!(posters > walls + 40.0, "posters {posters}, walls {walls}");
    }
}
