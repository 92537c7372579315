//! Worlds: rooms and corridors built of axis-aligned wall boxes, box obstacles, poles, posters
//! and brightly coloured objects, with a start and a goal.
//!
//! The floor is the plane z = 0 and the ceiling the plane z = `-ceiling_height` (NED, z down).
//! Every layout is generated deterministically from its name and a seed, and generation only
//! returns a world with a collision-free path from start to goal for the vehicle radius it was
//! asked for ([`World::generate`]).

use nalgebra::Vector3;

use super::culling::Candidate;
use super::geometry::{Aabb, Cylinder, Ray, Shape};
use super::rng::SplitMix64;
use super::texture::{Pattern, Rgb};
use super::SimError;
use crate::planning::{clearance_cells, CostField};

/// The named layouts: fixed floor plans with seeded furniture, the test worlds.
pub const LAYOUTS: &[&str] = &["corridor", "office", "warehouse", "hall"];

/// Layouts for training the learned policy, never the named test worlds: "random" draws the
/// floor plan itself from the seed (`build_random`).
pub const TRAINING_LAYOUTS: &[&str] = &["random"];

/// The vehicle radius layouts are generated for (a ~0.5 m quadrotor with guards).
pub const DEFAULT_VEHICLE_RADIUS: f64 = 0.5;

/// How far beyond the vehicle's margin a route prefers to keep from obstacles, and how much a
/// move costs extra, at most, for coming closer (see [`World::free_path`]).
const ROUTE_PREFERRED_CLEARANCE_M: f64 = 0.6;
const ROUTE_CLEARANCE_WEIGHT: f64 = 3.0;

/// The planner's cell (m).
pub const ROUTE_CELL_M: f64 = 0.1;

/// The altitude (NED z) start and goal are placed at.
pub const FLIGHT_Z: f64 = -1.5;

/// Surface ids in rendered frames: 0 = nothing hit, then floor, ceiling, then objects.
pub const SURFACE_NONE: u16 = 0;
pub const SURFACE_FLOOR: u16 = 1;
pub const SURFACE_CEILING: u16 = 2;
/// The surface id of object `i` is `SURFACE_FIRST_OBJECT + i`.
pub const SURFACE_FIRST_OBJECT: u16 = 3;

/// What a surface is, for statistics and the top-down map.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum SurfaceKind {
    Floor,
    Ceiling,
    Wall,
    Obstacle,
    Pole,
    /// A textured poster on a wall.
    Poster,
    /// A brightly coloured object.
    Salient,
}

/// How a surface is coloured.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Material {
    Flat(Rgb),
    Textured { pattern: Pattern, palette: [Rgb; 3] },
}

impl Material {
    /// The colour that represents the material on a map (the first salient colour).
    pub fn dominant_color(&self) -> Rgb {
        match self {
            Material::Flat(c) => *c,
            Material::Textured { palette, .. } => palette[1],
        }
    }
}

/// One solid of the world.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Object {
    pub shape: Shape,
    pub kind: SurfaceKind,
    pub material: Material,
}

/// A complete world: geometry, materials, start and goal.
#[derive(Debug, Clone)]
pub struct World {
    pub name: String,
    pub seed: u64,
    /// The interior the vehicle may fly in (x, y extents; z from ceiling to floor).
    pub bounds: Aabb,
    pub ceiling_height: f64,
    pub objects: Vec<Object>,
    pub start: Vector3<f64>,
    /// Heading at the start (radians, 0 = north/+x, positive toward east/+y).
    pub start_yaw: f64,
    pub goal: Vector3<f64>,
    pub floor_color: Rgb,
    pub ceiling_color: Rgb,
    /// The route from start to goal that [`World::generate`] planned for a vehicle of
    /// [`DEFAULT_VEHICLE_RADIUS`] at [`FLIGHT_Z`] on [`ROUTE_CELL_M`] cells (kept so that a
    /// mission does not plan it again); empty for a world built by hand.
    pub route: Vec<[f64; 2]>,
}

impl World {
    /// Generates the layout `name` from `seed`, guaranteeing a free path for a vehicle of
    /// [`DEFAULT_VEHICLE_RADIUS`] at [`FLIGHT_Z`].
    pub fn generate(name: &str, seed: u64) -> Result<World, SimError> {
        let build = builder(name)?;
        // Random furniture can block a door; redraw (deterministically) until a path exists.
        const ATTEMPTS: u64 = 64;
        for attempt in 0..ATTEMPTS {
            let mut rng = SplitMix64::new(seed ^ attempt.wrapping_mul(0xA076_1D64_78BD_642F));
            let mut world = build(&mut rng).finish(name, seed);
            if let Some(route) = world.free_path(DEFAULT_VEHICLE_RADIUS, FLIGHT_Z, ROUTE_CELL_M) {
                world.route = route;
                return Ok(world);
            }
        }
        Err(SimError::NoFreePath {
            world: name.to_string(),
            seed,
            attempts: ATTEMPTS,
        })
    }

    /// Checks that `name` is one of [`LAYOUTS`] without building it (for checking a list of
    /// worlds before flying any).
    pub fn check_layout(name: &str) -> Result<(), SimError> {
        builder(name).map(|_| ())
    }

    /// The object behind a surface id, if it is one.
    pub fn object(&self, surface: u16) -> Option<&Object> {
        surface
            .checked_sub(SURFACE_FIRST_OBJECT)
            .and_then(|i| self.objects.get(usize::from(i)))
    }

    pub fn surface_kind(&self, surface: u16) -> Option<SurfaceKind> {
        match surface {
            SURFACE_FLOOR => Some(SurfaceKind::Floor),
            SURFACE_CEILING => Some(SurfaceKind::Ceiling),
            _ => self.object(surface).map(|o| o.kind),
        }
    }

    /// Whether `surface` draws the eye: a poster or a salient object (lit by itself, and what
    /// the training env's proxy heatmap points at).
    pub fn is_salient(&self, surface: u16) -> bool {
        matches!(
            self.surface_kind(surface),
            Some(SurfaceKind::Poster | SurfaceKind::Salient)
        )
    }

    /// The nearest hit's `t` (below `t_max`) and surface among the floor, the ceiling and
    /// `candidates` (nearest first, as [`TileLists`](super::culling::TileLists) gives them):
    /// the renderer's cast. It tests the floor, the ceiling, then `candidates` in their order,
    /// stopping at the first that cannot be nearer than the hit so far. Its normal, which only
    /// shading needs, is [`surface_normal`](Self::surface_normal).
    #[inline]
    pub fn first_surface_among(
        &self,
        origin: Vector3<f64>,
        dir: Vector3<f64>,
        t_max: f64,
        candidates: &[Candidate],
    ) -> Option<(f64, u16)> {
        let mut best = self.cast_planes(origin.z, dir.z, t_max);
        let mut best_t = best.map_or(t_max, |(t, _)| t);
        let mut best_rank = 0; // the planes' (and no hit's): they win ties
        if candidates.first().is_none_or(|c| c.nearest > best_t) {
            return best;
        }
        // The direction's reciprocals only now: many rays that meet the floor or the ceiling
        // stop at their first candidate.
        let ray = Ray::new(origin, dir);
        for candidate in candidates {
            if candidate.nearest > best_t {
                break; // this one and all after it lie beyond the hit
            }
            let index = candidate.object as usize;
            let Some(t) = self.objects[index].shape.entry_t(&ray, f64::INFINITY) else {
                continue;
            };
            if t < best_t || (t == best_t && candidate.rank < best_rank) {
                (best_t, best_rank) = (t, candidate.rank);
                best = Some((t, SURFACE_FIRST_OBJECT + index as u16));
            }
        }
        best
    }

    /// The outward normal where `ray` meets `surface` (as found by a cast).
    pub fn surface_normal(&self, ray: &Ray, surface: u16) -> Vector3<f64> {
        match surface {
            SURFACE_FLOOR => Vector3::new(0.0, 0.0, -1.0),
            SURFACE_CEILING => Vector3::new(0.0, 0.0, 1.0),
            // The cast accepted this hit below a finite t_max, so the unbounded test repeats it.
            _ => self
                .object(surface)
                .and_then(|o| o.shape.intersect(ray, f64::INFINITY))
                .map_or_else(Vector3::zeros, |hit| hit.normal),
        }
    }

    /// The floor or the ceiling, for a ray from height `origin_z` with vertical component
    /// `dz`.
    fn cast_planes(&self, origin_z: f64, dz: f64, t_max: f64) -> Option<(f64, u16)> {
        let (plane_z, surface) = if dz > 0.0 {
            (0.0, SURFACE_FLOOR)
        } else if dz < 0.0 {
            (-self.ceiling_height, SURFACE_CEILING)
        } else {
            return None;
        };
        let t = (plane_z - origin_z) / dz;
        (t > 0.0 && t < t_max).then_some((t, surface))
    }

    /// Distance from `p` to the nearest object (walls included; floor and ceiling excluded).
    pub fn distance_to_obstacles(&self, p: &Vector3<f64>) -> f64 {
        self.objects
            .iter()
            .map(|o| o.shape.distance(p))
            .fold(f64::INFINITY, f64::min)
    }

    /// Whether a sphere of `radius` at `p` touches any object, the floor or the ceiling, or has
    /// left the interior.
    pub fn collides(&self, p: &Vector3<f64>, radius: f64) -> bool {
        p.z + radius > 0.0
            || p.z - radius < -self.ceiling_height
            || p.x < self.bounds.min.x
            || p.x > self.bounds.max.x
            || p.y < self.bounds.min.y
            || p.y > self.bounds.max.y
            || self.distance_to_obstacles(p) < radius
    }

    /// A collision-free path (cell centres, start to goal) for a sphere of `radius` flying at
    /// height `z`, the cheapest on a `cell`-metre occupancy grid: shortest, but keeping off
    /// obstacles where there is room (see `cheapest_path`). Objects that overlap the band
    /// `z ± radius` block their footprint inflated by `radius` plus half a cell diagonal (so
    /// that moving between free cell centres is safe).
    pub fn free_path(&self, radius: f64, z: f64, cell: f64) -> Option<Vec<[f64; 2]>> {
        let b = &self.bounds;
        let nx = ((b.max.x - b.min.x) / cell).ceil() as usize;
        let ny = ((b.max.y - b.min.y) / cell).ceil() as usize;
        if nx == 0 || ny == 0 || z + radius > 0.0 || z - radius < -self.ceiling_height {
            return None;
        }
        let margin = radius + cell * std::f64::consts::FRAC_1_SQRT_2;
        let blocking: Vec<&Object> = self
            .objects
            .iter()
            .filter(|o| {
                let ob = o.shape.bounds();
                ob.min.z < z + radius && ob.max.z > z - radius
            })
            .collect();
        let centre = |i: usize, j: usize| {
            (
                b.min.x + (i as f64 + 0.5) * cell,
                b.min.y + (j as f64 + 0.5) * cell,
            )
        };
        let mut free = vec![false; nx * ny];
        for j in 0..ny {
            for i in 0..nx {
                let (x, y) = centre(i, j);
                free[j * nx + i] = x - b.min.x >= margin
                    && b.max.x - x >= margin
                    && y - b.min.y >= margin
                    && b.max.y - y >= margin;
            }
        }
        // Each object tests only the cells near its footprint (a cell beyond its bounds
        // inflated by the margin is clear of it); a spare cell each side absorbs rounding.
        let cells_near = |low: f64, high: f64, origin: f64, count: usize| {
            let first = ((low - margin - origin) / cell - 1.5).floor().max(0.0) as usize;
            let last = ((high + margin - origin) / cell + 0.5).ceil().max(0.0) as usize;
            first..(last + 1).min(count)
        };
        for object in &blocking {
            let ob = object.shape.bounds();
            for j in cells_near(ob.min.y, ob.max.y, b.min.y, ny) {
                for i in cells_near(ob.min.x, ob.max.x, b.min.x, nx) {
                    let (x, y) = centre(i, j);
                    let cell_free = &mut free[j * nx + i];
                    *cell_free = *cell_free && object.shape.footprint_clear_of(x, y, margin);
                }
            }
        }
        let to_cell = |p: &Vector3<f64>| {
            let i = ((p.x - b.min.x) / cell).floor();
            let j = ((p.y - b.min.y) / cell).floor();
            (i >= 0.0 && j >= 0.0 && (i as usize) < nx && (j as usize) < ny)
                .then_some((i as usize, j as usize))
        };
        let (si, sj) = to_cell(&self.start)?;
        let (gi, gj) = to_cell(&self.goal)?;
        let (start, goal) = (sj * nx + si, gj * nx + gi);
        if !free[start] || !free[goal] {
            return None;
        }
        cheapest_path(&free, nx, cell, start, goal).map(|cells| {
            cells
                .into_iter()
                .map(|k| {
                    let (x, y) = centre(k % nx, k / nx);
                    [x, y]
                })
                .collect()
        })
    }
}

/// The cheapest 8-connected path of free cells from `start` to `goal` (Dijkstra), or `None`.
/// A move costs its length, more where the cells it enters are within
/// [`ROUTE_PREFERRED_CLEARANCE_M`] of a blocked cell, so a route keeps off walls where there is
/// room and meets a narrow door square on, as a planner's inflated cost map does.
fn cheapest_path(
    free: &[bool],
    nx: usize,
    cell: f64,
    start: usize,
    goal: usize,
) -> Option<Vec<usize>> {
    let clearance = clearance_cells(free, nx);
    let preferred = ROUTE_PREFERRED_CLEARANCE_M / cell;
    let toll = |k: usize| 1.0 + ROUTE_CLEARANCE_WEIGHT * (1.0 - clearance[k] / preferred).max(0.0);
    CostField::search(free, nx, start, toll, Some(goal)).path_to(goal)
}

/// Builds worlds from walls, obstacles and decorations; public so that tests and tools can
/// make hand-made worlds.
#[derive(Debug, Clone)]
pub struct WorldBuilder {
    pub bounds: Aabb,
    pub ceiling_height: f64,
    pub objects: Vec<Object>,
    pub start: Vector3<f64>,
    pub start_yaw: f64,
    pub goal: Vector3<f64>,
    pub wall_color: Rgb,
}

/// Where a poster hangs: centred at (`along`, `z_centre`) on a wall face, `width` x `height`
/// metres. `face` is the wall-face coordinate (x for a poster facing ±x, y for one facing ±y)
/// and `normal` the unit direction the poster faces, as [x, y] with one non-zero entry.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PosterPlacement {
    pub normal: [i8; 2],
    pub face: f64,
    pub along: f64,
    pub z_centre: f64,
    pub width: f64,
    pub height: f64,
}

/// Wall thickness: the outer walls sit just outside `bounds`.
pub const WALL_THICKNESS: f64 = 0.2;
const POSTER_THICKNESS: f64 = 0.03;

const BRIGHT: [Rgb; 8] = [
    [230, 30, 30],
    [250, 200, 20],
    [30, 120, 240],
    [20, 190, 70],
    [240, 100, 10],
    [200, 30, 200],
    [20, 200, 210],
    [250, 250, 250],
];

impl WorldBuilder {
    /// An empty rectangular room with outer walls, floor at z = 0 and the given ceiling.
    pub fn room(x0: f64, y0: f64, x1: f64, y1: f64, ceiling_height: f64) -> Self {
        let mut b = Self {
            bounds: Aabb::from_corners(
                Vector3::new(x0, y0, -ceiling_height),
                Vector3::new(x1, y1, 0.0),
            ),
            ceiling_height,
            objects: Vec::new(),
            start: Vector3::new(x0 + 1.0, (y0 + y1) / 2.0, FLIGHT_Z),
            start_yaw: 0.0,
            goal: Vector3::new(x1 - 1.0, (y0 + y1) / 2.0, FLIGHT_Z),
            wall_color: [150, 150, 150],
        };
        let t = WALL_THICKNESS;
        b.wall_box(x0 - t, y0 - t, x1 + t, y0);
        b.wall_box(x0 - t, y1, x1 + t, y1 + t);
        b.wall_box(x0 - t, y0, x0, y1);
        b.wall_box(x1, y0, x1 + t, y1);
        b
    }

    pub fn push(&mut self, shape: Shape, kind: SurfaceKind, material: Material) {
        self.objects.push(Object {
            shape,
            kind,
            material,
        });
    }

    /// A floor-to-ceiling wall occupying the rectangle [x0, x1] x [y0, y1].
    pub fn wall_box(&mut self, x0: f64, y0: f64, x1: f64, y1: f64) {
        let h = self.ceiling_height;
        let c = self.wall_color;
        self.push(
            Shape::Box(Aabb::from_corners(
                Vector3::new(x0, y0, -h),
                Vector3::new(x1, y1, 0.0),
            )),
            SurfaceKind::Wall,
            Material::Flat(c),
        );
    }

    /// A wall along x at `y` from `x0` to `x1` (centred on y), with optional door openings
    /// given as (centre x, width); a lintel above each door down to 2.2 m.
    pub fn wall_x(&mut self, y: f64, x0: f64, x1: f64, doors: &[(f64, f64)]) {
        self.wall(WallAxis::X, y, x0, x1, doors);
    }

    /// A wall along y at `x` from `y0` to `y1`, with door openings (centre y, width).
    pub fn wall_y(&mut self, x: f64, y0: f64, y1: f64, doors: &[(f64, f64)]) {
        self.wall(WallAxis::Y, x, y0, y1, doors);
    }

    /// A wall along `axis` from `from` to `to`, centred on `across` on the other axis.
    fn wall(&mut self, axis: WallAxis, across: f64, from: f64, to: f64, doors: &[(f64, f64)]) {
        let half = WALL_THICKNESS / 2.0;
        // A point `along` the wall, `off` its centre line, as (x, y).
        let xy = |along: f64, off: f64| match axis {
            WallAxis::X => (along, across + off),
            WallAxis::Y => (across + off, along),
        };
        let segment = |b: &mut Self, a0: f64, a1: f64| {
            let ((x0, y0), (x1, y1)) = (xy(a0, -half), xy(a1, half));
            b.wall_box(x0, y0, x1, y1);
        };
        let mut along = from;
        let mut sorted = doors.to_vec();
        sorted.sort_by(|a, b| a.0.total_cmp(&b.0));
        for (centre, width) in sorted {
            let (d0, d1) = (centre - width / 2.0, centre + width / 2.0);
            if d0 > along {
                segment(self, along, d0);
            }
            let ((x0, y0), (x1, y1)) = (xy(d0, -half), xy(d1, half));
            self.lintel(Aabb::from_corners(
                Vector3::new(x0, y0, -self.ceiling_height),
                Vector3::new(x1, y1, -2.2),
            ));
            along = d1;
        }
        if to > along {
            segment(self, along, to);
        }
    }

    fn lintel(&mut self, b: Aabb) {
        if b.min.z < b.max.z {
            let c = self.wall_color;
            self.push(Shape::Box(b), SurfaceKind::Wall, Material::Flat(c));
        }
    }

    /// A floor-standing box obstacle.
    pub fn crate_box(
        &mut self,
        x0: f64,
        y0: f64,
        x1: f64,
        y1: f64,
        height: f64,
        material: Material,
    ) {
        let kind = match material {
            Material::Flat(c) if is_grey(c) => SurfaceKind::Obstacle,
            _ => SurfaceKind::Salient,
        };
        self.push(
            Shape::Box(Aabb::from_corners(
                Vector3::new(x0, y0, -height),
                Vector3::new(x1, y1, 0.0),
            )),
            kind,
            material,
        );
    }

    /// A floor-to-ceiling pole.
    pub fn pole(&mut self, x: f64, y: f64, radius: f64, color: Rgb) {
        let kind = if is_grey(color) {
            SurfaceKind::Pole
        } else {
            SurfaceKind::Salient
        };
        self.push(
            Shape::Cylinder(Cylinder {
                cx: x,
                cy: y,
                radius,
                z_top: -self.ceiling_height,
                z_bottom: 0.0,
            }),
            kind,
            Material::Flat(color),
        );
    }

    /// A thin textured box on the face of a wall (see [`PosterPlacement`]).
    pub fn poster(&mut self, at: PosterPlacement, material: Material) {
        let (z0, z1) = (at.z_centre - at.height / 2.0, at.z_centre + at.height / 2.0);
        let (a0, a1) = (at.along - at.width / 2.0, at.along + at.width / 2.0);
        let out = at.face + POSTER_THICKNESS * f64::from(at.normal[0] + at.normal[1]);
        let (min, max) = if at.normal[0] != 0 {
            (Vector3::new(at.face, a0, z0), Vector3::new(out, a1, z1))
        } else {
            (Vector3::new(a0, at.face, z0), Vector3::new(a1, out, z1))
        };
        self.push(
            Shape::Box(Aabb::from_corners(min, max)),
            SurfaceKind::Poster,
            material,
        );
    }

    pub fn finish(self, name: &str, seed: u64) -> World {
        World {
            name: name.to_string(),
            seed,
            bounds: self.bounds,
            ceiling_height: self.ceiling_height,
            objects: self.objects,
            start: self.start,
            start_yaw: self.start_yaw,
            goal: self.goal,
            floor_color: [110, 110, 110],
            ceiling_color: [190, 190, 190],
            route: Vec::new(),
        }
    }
}

fn is_grey(c: Rgb) -> bool {
    let (lo, hi) = (c.iter().min().copied(), c.iter().max().copied());
    matches!((lo, hi), (Some(lo), Some(hi)) if hi - lo < 25)
}

fn random_bright(rng: &mut SplitMix64) -> Rgb {
    BRIGHT[rng.below(BRIGHT.len())]
}

/// A poster: a random pattern with a light background and two contrasting colours.
pub fn random_poster_material(rng: &mut SplitMix64) -> Material {
    let pattern = match rng.below(5) {
        0 => Pattern::Checker {
            cells: 4 + rng.below(5) as u32,
        },
        1 => Pattern::Rings {
            count: 5 + rng.below(5) as u32,
        },
        2 => Pattern::Face,
        3 => Pattern::Text {
            seed: rng.next_u64() as u32,
        },
        _ => Pattern::Stripes {
            count: 4 + rng.below(5) as u32,
        },
    };
    let a = random_bright(rng);
    let mut b = random_bright(rng);
    if b == a {
        b = [20, 20, 20];
    }
    let background = match pattern {
        Pattern::Text { .. } | Pattern::Face => [245, 242, 230],
        _ => a,
    };
    let ink = match pattern {
        Pattern::Text { .. } | Pattern::Face => [15, 15, 15],
        _ => [20, 20, 20],
    };
    Material::Textured {
        pattern,
        palette: [background, b, ink],
    }
}

/// The horizontal axis a straight wall segment runs along.
#[derive(Debug, Clone, Copy)]
enum WallAxis {
    X,
    Y,
}

/// Posters on the given faces of a straight wall segment running along `axis` from `from` to
/// `to`, whose centre line is at `across` on the other axis (the faces are `across` ± half the
/// thickness), every few metres with some left out.
fn posters_along(
    b: &mut WorldBuilder,
    rng: &mut SplitMix64,
    axis: WallAxis,
    across: f64,
    (from, to): (f64, f64),
    faces: &[i8],
    heights_m: (f64, f64),
) {
    let half = WALL_THICKNESS / 2.0;
    for &side in faces {
        let mut along = from + rng.range(0.8, 2.5);
        while along < to - 0.8 {
            if rng.chance(0.6) {
                let width = rng.range(0.8, 1.6);
                let height = rng.range(0.7, 1.2);
                let z_centre = -rng.range(heights_m.0, heights_m.1);
                let at = PosterPlacement {
                    normal: match axis {
                        WallAxis::X => [0, side],
                        WallAxis::Y => [side, 0],
                    },
                    face: across + half * f64::from(side),
                    along,
                    z_centre,
                    width,
                    height,
                };
                b.poster(at, random_poster_material(rng));
            }
            along += rng.range(2.5, 5.0);
        }
    }
}

/// Posters on the inner faces of the outer walls of a `w` x `d` floor: the south and north
/// walls, then (with `west_east`) the west and east ones, in that order of random draws.
fn outer_wall_posters(b: &mut WorldBuilder, rng: &mut SplitMix64, w: f64, d: f64, west_east: bool) {
    outer_wall_posters_at(b, rng, (w, d), west_east, EYE_LEVEL_POSTERS_M);
}

/// Posters' centre heights (metres up): at eye level, and high up a tall hall's walls.
const EYE_LEVEL_POSTERS_M: (f64, f64) = (1.2, 1.9);
const HIGH_POSTERS_M: (f64, f64) = (2.8, 3.8);

/// [`outer_wall_posters`] with the posters' centres at heights in `heights_m`.
fn outer_wall_posters_at(
    b: &mut WorldBuilder,
    rng: &mut SplitMix64,
    (w, d): (f64, f64),
    west_east: bool,
    heights_m: (f64, f64),
) {
    let half = WALL_THICKNESS / 2.0;
    posters_along(b, rng, WallAxis::X, -half, (0.0, w), &[1], heights_m);
    posters_along(b, rng, WallAxis::X, d + half, (0.0, w), &[-1], heights_m);
    if west_east {
        posters_along(b, rng, WallAxis::Y, -half, (0.0, d), &[1], heights_m);
        posters_along(b, rng, WallAxis::Y, w + half, (0.0, d), &[-1], heights_m);
    }
}

/// A 32 m corridor, 3.2 m wide, with boxes and cabinets alternating along its walls, a few
/// poles, and posters on both walls.
fn build_corridor(rng: &mut SplitMix64) -> WorldBuilder {
    let (length, width, height) = (32.0, 3.2, 3.0);
    let mut b = WorldBuilder::room(0.0, 0.0, length, width, height);
    b.start = Vector3::new(1.2, width / 2.0, FLIGHT_Z);
    b.goal = Vector3::new(length - 1.2, width / 2.0, FLIGHT_Z);
    outer_wall_posters(&mut b, rng, length, width, false);
    let east_face = length + WALL_THICKNESS / 2.0;
    posters_along(
        &mut b,
        rng,
        WallAxis::Y,
        east_face,
        (0.0, width),
        &[-1],
        EYE_LEVEL_POSTERS_M,
    );
    let mut x = 4.0;
    let mut side = rng.below(2);
    let mut count = 0;
    while x < length - 4.0 {
        count += 1;
        let depth = rng.range(0.4, 1.0);
        let len = rng.range(0.6, 1.6);
        let tall = rng.range(0.9, 2.4);
        // Every third obstacle is brightly coloured, the others mostly grey.
        let material = if count % 3 == 0 || rng.chance(0.25) {
            Material::Flat(random_bright(rng))
        } else {
            Material::Flat([140, 140, 140])
        };
        let (y0, y1) = if side == 0 {
            (0.0, depth)
        } else {
            (width - depth, width)
        };
        b.crate_box(x, y0, x + len, y1, tall, material);
        if rng.chance(0.3) {
            // A pole in the middle third, forcing a slalom.
            let py = if side == 0 { width - 0.45 } else { 0.45 };
            b.pole(x + len + 1.2, py, 0.12, [130, 130, 130]);
        }
        side = 1 - side;
        x += len + rng.range(2.5, 4.5);
    }
    b
}

/// A procedural room, for training (domain randomisation): its size and height, an optional
/// dividing wall with one or two doors, 4 to 24 obstacles (grey or bright crates and poles of
/// random size and place, some textured), posters on the outer walls, the wall grey, and the
/// start and goal near opposite ends with a random heading. Every draw comes from the seed.
fn build_random(rng: &mut SplitMix64) -> WorldBuilder {
    // Sized for the paper's 15 s episodes: start and goal 5 to 14 m apart.
    let (w, d, height) = (
        rng.range(9.0, 16.0),
        rng.range(5.0, 12.0),
        rng.range(2.6, 3.6),
    );
    let mut b = WorldBuilder::room(0.0, 0.0, w, d, height);
    let grey = 110 + rng.below(80) as u8;
    b.wall_color = [grey, grey, grey];
    let (mut start, mut goal) = (
        Vector3::new(rng.range(0.9, 2.0), rng.range(1.0, d - 1.0), FLIGHT_Z),
        Vector3::new(w - rng.range(0.9, 2.0), rng.range(1.0, d - 1.0), FLIGHT_Z),
    );
    if rng.chance(0.5) {
        std::mem::swap(&mut start, &mut goal);
    }
    (b.start, b.goal) = (start, goal);
    b.start_yaw = rng.range(-std::f64::consts::PI, std::f64::consts::PI);
    if rng.chance(0.5) {
        let x = rng.range(0.35 * w, 0.65 * w);
        let mut doors = vec![(rng.range(1.2, d - 1.2), rng.range(1.3, 2.2))];
        if d > 8.0 && rng.chance(0.5) {
            doors = vec![(rng.range(1.2, d / 2.0 - 1.2), rng.range(1.3, 2.0))];
            doors.push((rng.range(d / 2.0 + 1.2, d - 1.2), rng.range(1.3, 2.0)));
        }
        b.wall_y(x, 0.0, d, &doors);
    }
    // Keep the start and goal themselves free, so a blocked room is redrawn for its doors and
    // gaps, not for an obstacle on the start.
    let clear = |x: f64, y: f64| [start, goal].iter().all(|p| (p.x - x).hypot(p.y - y) > 1.4);
    for _ in 0..4 + rng.below(21) {
        let (x, y) = (rng.range(0.4, w - 0.4), rng.range(0.4, d - 0.4));
        let bright = rng.chance(0.35);
        if rng.chance(0.3) {
            let color = if bright {
                random_bright(rng)
            } else {
                [130, 130, 130]
            };
            let radius = rng.range(0.08, 0.25);
            if clear(x, y) {
                b.pole(x, y, radius, color);
            }
        } else {
            let (lx, ly, tall) = (
                rng.range(0.3, 1.6),
                rng.range(0.3, 1.6),
                rng.range(0.5, 2.6),
            );
            let material = match (bright, rng.chance(0.3)) {
                (true, true) => random_poster_material(rng),
                (true, false) => Material::Flat(random_bright(rng)),
                _ => Material::Flat([140, 140, 140]),
            };
            let (x1, y1) = ((x + lx).min(w), (y + ly).min(d));
            if clear(x, y) && clear(x1, y1) && clear((x + x1) / 2.0, (y + y1) / 2.0) {
                b.crate_box(x, y, x1, y1, tall, material);
            }
        }
    }
    outer_wall_posters(&mut b, rng, w, d, true);
    b
}

/// The generator of layout `name`.
fn builder(name: &str) -> Result<fn(&mut SplitMix64) -> WorldBuilder, SimError> {
    match name {
        "corridor" => Ok(build_corridor),
        "office" => Ok(build_office),
        "warehouse" => Ok(build_warehouse),
        "hall" => Ok(build_hall),
        "random" => Ok(build_random),
        other => Err(SimError::UnknownWorld {
            name: other.to_string(),
            expected: LAYOUTS
                .iter()
                .chain(TRAINING_LAYOUTS)
                .copied()
                .collect::<Vec<_>>()
                .join(", "),
        }),
    }
}

/// A 20 x 16 m office: a central corridor between two rows of rooms with doors; desks,
/// cabinets, plants and posters. Start in the south-west room, goal in the north-east one.
fn build_office(rng: &mut SplitMix64) -> WorldBuilder {
    let (w, d, height) = (20.0, 16.0, 3.0);
    let mut b = WorldBuilder::room(0.0, 0.0, w, d, height);
    let (corridor_lo, corridor_hi) = (6.5, 9.5);
    let door = 1.3;
    let splits_south = [
        0.0,
        5.0 + rng.range(-0.5, 0.5),
        10.0 + rng.range(-0.5, 0.5),
        15.0 + rng.range(-0.5, 0.5),
        w,
    ];
    let splits_north = [
        0.0,
        6.5 + rng.range(-0.8, 0.8),
        13.5 + rng.range(-0.8, 0.8),
        w,
    ];
    for (y_wall, splits) in [
        (corridor_lo, &splits_south[..]),
        (corridor_hi, &splits_north[..]),
    ] {
        let doors: Vec<(f64, f64)> = splits
            .windows(2)
            .map(|s| (rng.range(s[0] + 1.2, s[1] - 1.2), door))
            .collect();
        b.wall_x(y_wall, 0.0, w, &doors);
        posters_along(
            &mut b,
            rng,
            WallAxis::X,
            y_wall,
            (0.0, w),
            &[-1, 1],
            EYE_LEVEL_POSTERS_M,
        );
    }
    for &x in &splits_south[1..splits_south.len() - 1] {
        b.wall_y(x, 0.0, corridor_lo, &[]);
        posters_along(
            &mut b,
            rng,
            WallAxis::Y,
            x,
            (0.0, corridor_lo),
            &[-1, 1],
            EYE_LEVEL_POSTERS_M,
        );
    }
    for &x in &splits_north[1..splits_north.len() - 1] {
        b.wall_y(x, corridor_hi, d, &[]);
        posters_along(
            &mut b,
            rng,
            WallAxis::Y,
            x,
            (corridor_hi, d),
            &[-1, 1],
            EYE_LEVEL_POSTERS_M,
        );
    }
    outer_wall_posters(&mut b, rng, w, d, false);
    // Furniture per room: a desk (below flight height), a tall cabinet against the outer wall,
    // sometimes a plant (green pole) or a bright chair-sized box.
    let rooms: Vec<(f64, f64, f64, f64)> = splits_south
        .windows(2)
        .map(|s| (s[0], 0.0, s[1], corridor_lo))
        .chain(
            splits_north
                .windows(2)
                .map(|s| (s[0], corridor_hi, s[1], d)),
        )
        .collect();
    for &(x0, y0, x1, y1) in &rooms {
        let south = y0 == 0.0;
        let (outer_y0, outer_y1) = if south {
            (0.1, 0.7)
        } else {
            (d - 0.7, d - 0.1)
        };
        let cx = rng.range(x0 + 1.0, x1 - 2.0);
        b.crate_box(
            cx,
            outer_y0,
            cx + 1.0,
            outer_y1,
            2.0,
            Material::Flat([135, 135, 135]),
        );
        let desk_x = rng.range(x0 + 0.8, x1 - 2.4);
        let desk_y = rng.range(y0 + 2.0, y1 - 2.0);
        b.crate_box(
            desk_x,
            desk_y,
            desk_x + 1.6,
            desk_y + 0.8,
            0.75,
            Material::Flat([160, 120, 80]),
        );
        if rng.chance(0.6) {
            b.pole(
                rng.range(x0 + 0.6, x1 - 0.6),
                rng.range(y0 + 0.8, y1 - 0.8),
                0.25,
                [30, 170, 60],
            );
        }
        if rng.chance(0.5) {
            let sx = rng.range(x0 + 0.6, x1 - 1.2);
            let sy = rng.range(y0 + 0.8, y1 - 1.4);
            b.crate_box(
                sx,
                sy,
                sx + 0.5,
                sy + 0.5,
                1.1,
                Material::Flat(random_bright(rng)),
            );
        }
    }
    // Two structural pillars near the corridor's walls, leaving most of its width free.
    for k in 0..2 {
        let y = if k == 0 {
            corridor_lo + 0.45
        } else {
            corridor_hi - 0.45
        };
        b.pole(rng.range(3.0, w - 3.0), y, 0.15, [140, 140, 140]);
    }
    b.start = Vector3::new(2.0, 2.5, FLIGHT_Z);
    b.start_yaw = std::f64::consts::FRAC_PI_2;
    b.goal = Vector3::new(w - 2.0, d - 2.5, FLIGHT_Z);
    b
}

/// A 30 x 20 m warehouse, 6 m high: rows of tall shelves with aisles, square pillars, bright
/// crates in the aisles and signs on the walls. Start in the south-west corner, goal north-east.
fn build_warehouse(rng: &mut SplitMix64) -> WorldBuilder {
    let (w, d, height) = (30.0, 20.0, 6.0);
    let mut b = WorldBuilder::room(0.0, 0.0, w, d, height);
    b.wall_color = [145, 145, 145];
    // Shelf rows run along x, in two blocks separated by a cross aisle.
    let cross_aisle = rng.range(13.0, 17.0);
    let mut y = 3.0;
    while y < d - 3.5 {
        for (x0, x1) in [(3.0, cross_aisle - 1.5), (cross_aisle + 1.5, w - 3.0)] {
            let shelf_height = rng.range(3.0, 4.5);
            b.crate_box(
                x0,
                y,
                x1,
                y + 1.0,
                shelf_height,
                Material::Flat([125, 125, 130]),
            );
            // Bright goods on the shelves face the aisles.
            let mut x = x0 + rng.range(0.2, 1.0);
            while x < x1 - 1.0 {
                if rng.chance(0.5) {
                    let len = rng.range(0.5, 1.2);
                    let top = rng.range(0.8, 2.2);
                    let side = if rng.chance(0.5) { y - 0.25 } else { y + 1.0 };
                    b.crate_box(
                        x,
                        side,
                        x + len,
                        side + 0.25,
                        top,
                        Material::Flat(random_bright(rng)),
                    );
                }
                x += rng.range(1.5, 3.0);
            }
        }
        y += 1.0 + rng.range(2.6, 3.2);
    }
    // Square pillars along the walls.
    for x in [7.5, 15.0, 22.5] {
        for py in [1.0, d - 1.0] {
            let p = 0.25;
            b.crate_box(
                x - p,
                py - p,
                x + p,
                py + p,
                height,
                Material::Flat([150, 150, 150]),
            );
        }
    }
    // A few crates in the cross aisle and along the outer aisles.
    for _ in 0..4 {
        let cx = cross_aisle + rng.range(-0.4, 0.4);
        let cy = rng.range(3.0, d - 3.0);
        let s = rng.range(0.4, 0.7);
        b.crate_box(
            cx - s / 2.0,
            cy - s / 2.0,
            cx + s / 2.0,
            cy + s / 2.0,
            rng.range(0.8, 1.6),
            Material::Flat(random_bright(rng)),
        );
    }
    outer_wall_posters(&mut b, rng, w, d, true);
    b.start = Vector3::new(1.5, 1.8, FLIGHT_Z);
    b.start_yaw = 0.0;
    b.goal = Vector3::new(w - 1.5, d - 1.8, FLIGHT_Z);
    b
}

/// The paper's setting: a 22 x 16 m hall, 5 m high, with no corridor or room to follow.
/// Islands on a jittered 3.4 m grid (grey stacks with a bright box on top, pillars, tables,
/// bright crates, or nothing) make the vehicle weave the whole way; salient things sit on every
/// side at several heights: posters low and high on all four walls, the boxes on the stacks,
/// and signs hanging from the ceiling above the flight height. Start and goal at opposite
/// corners.
fn build_hall(rng: &mut SplitMix64) -> WorldBuilder {
    let (w, d, height) = (22.0, 16.0, 5.0);
    let mut b = WorldBuilder::room(0.0, 0.0, w, d, height);
    b.wall_color = [165, 160, 150];
    b.start = Vector3::new(1.5, 1.5, FLIGHT_Z);
    b.goal = Vector3::new(w - 1.5, d - 1.5, FLIGHT_Z);
    let (start, goal) = (b.start, b.goal);
    let keep_clear = |x: f64, y: f64| {
        let near = |p: &Vector3<f64>| (p.x - x).hypot(p.y - y) < 2.5;
        near(&start) || near(&goal)
    };
    let mut islands = Vec::new();
    let mut y = 2.6;
    while y < d - 1.5 {
        let mut x = 3.0;
        while x < w - 1.5 {
            let (cx, cy) = (x + rng.range(-0.6, 0.6), y + rng.range(-0.6, 0.6));
            islands.push((cx, cy, rng.below(6)));
            x += 3.4;
        }
        y += 3.4;
    }
    for (cx, cy, kind) in islands {
        if keep_clear(cx, cy) {
            continue;
        }
        match kind {
            0 | 1 => {
                let (hx, hy) = (rng.range(0.4, 0.8), rng.range(0.4, 0.8));
                let top = rng.range(1.2, 3.2);
                let grey = Material::Flat([135, 135, 140]);
                b.crate_box(cx - hx, cy - hy, cx + hx, cy + hy, top, grey);
                if rng.chance(0.7) {
                    let s = rng.range(0.15, 0.3);
                    let above = top + rng.range(0.3, 0.6);
                    b.push(
                        Shape::Box(Aabb::from_corners(
                            Vector3::new(cx - s, cy - s, -above),
                            Vector3::new(cx + s, cy + s, -top),
                        )),
                        SurfaceKind::Salient,
                        Material::Flat(random_bright(rng)),
                    );
                }
            }
            2 => b.pole(cx, cy, rng.range(0.2, 0.35), [140, 140, 140]),
            3 => {
                let s = rng.range(0.3, 0.6);
                let material = Material::Flat(random_bright(rng));
                b.crate_box(
                    cx - s,
                    cy - s,
                    cx + s,
                    cy + s,
                    rng.range(0.6, 1.4),
                    material,
                );
            }
            4 => {
                let (hx, hy) = (rng.range(0.5, 0.8), rng.range(0.3, 0.5));
                let material = Material::Flat([150, 130, 110]);
                b.crate_box(cx - hx, cy - hy, cx + hx, cy + hy, 0.75, material);
            }
            _ => {}
        }
    }
    // Signs hanging 3.3 to 4.3 m up, well above the flight height.
    for _ in 0..5 {
        let (cx, cy) = (rng.range(3.0, w - 3.0), rng.range(3.0, d - 3.0));
        let (hx, hy) = if rng.chance(0.5) {
            (0.6, 0.05)
        } else {
            (0.05, 0.6)
        };
        let bottom = rng.range(3.3, 3.8);
        b.push(
            Shape::Box(Aabb::from_corners(
                Vector3::new(cx - hx, cy - hy, -(bottom + 0.5)),
                Vector3::new(cx + hx, cy + hy, -bottom),
            )),
            SurfaceKind::Salient,
            random_poster_material(rng),
        );
    }
    outer_wall_posters(&mut b, rng, w, d, true);
    outer_wall_posters_at(&mut b, rng, (w, d), true, HIGH_POSTERS_M);
    b
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_layout_has_a_free_path_for_several_seeds() {
        for name in LAYOUTS {
            for seed in 0..6 {
                let world = World::generate(name, seed).expect("generates");
                let path = world
                    .free_path(DEFAULT_VEHICLE_RADIUS, FLIGHT_Z, 0.1)
                    .expect("free path");
                // The path's cells are really clear of every obstacle for the radius.
                for [x, y] in &path {
                    let p = Vector3::new(*x, *y, FLIGHT_Z);
                    assert!(
                        !world.collides(&p, DEFAULT_VEHICLE_RADIUS),
                        "{name}/{seed}: path point {p:?} collides"
                    );
                }
                assert!(!world.collides(&world.start, DEFAULT_VEHICLE_RADIUS));
                assert!(!world.collides(&world.goal, DEFAULT_VEHICLE_RADIUS));
                let crow = (world.goal - world.start).xy().norm();
                assert!(crow > 10.0, "{name}: start and goal only {crow} m apart");
                assert!(world.objects.iter().any(|o| o.kind == SurfaceKind::Poster));
                assert!(world.objects.iter().any(|o| o.kind == SurfaceKind::Salient));
            }
        }
    }

    #[test]
    fn random_rooms_differ_by_seed_and_each_has_a_free_path() {
        let worlds: Vec<World> = (0..8)
            .map(|seed| World::generate("random", seed).expect("generates"))
            .collect();
        for world in &worlds {
            assert!(world
                .free_path(DEFAULT_VEHICLE_RADIUS, FLIGHT_Z, 0.1)
                .is_some());
            assert!(!world.collides(&world.start, DEFAULT_VEHICLE_RADIUS));
            assert!(!world.collides(&world.goal, DEFAULT_VEHICLE_RADIUS));
            assert!((world.goal - world.start).xy().norm() > 4.5);
            assert!(world.objects.iter().any(|o| o.kind == SurfaceKind::Poster));
        }
        // The floor plan itself varies: sizes, object counts and headings all differ.
        let sizes: std::collections::BTreeSet<u64> = worlds
            .iter()
            .map(|w| (w.bounds.max.x * 100.0) as u64)
            .collect();
        assert_eq!(sizes.len(), worlds.len());
        let counts: std::collections::BTreeSet<usize> =
            worlds.iter().map(|w| w.objects.len()).collect();
        assert!(counts.len() >= 4, "{counts:?}");
        assert!(
            worlds.iter().any(|w| w.start_yaw < 0.0) && worlds.iter().any(|w| w.start_yaw > 0.0)
        );
        let again = World::generate("random", 3).unwrap();
        assert_eq!(again.objects, worlds[3].objects);
    }

    #[test]
    fn generation_is_deterministic_and_seed_dependent() {
        let a = World::generate("office", 11).unwrap();
        let b = World::generate("office", 11).unwrap();
        let c = World::generate("office", 12).unwrap();
        assert_eq!(a.objects, b.objects);
        assert_ne!(a.objects, c.objects);
        let err = World::generate("garden", 1).unwrap_err().to_string();
        assert!(err.contains("garden") && err.contains("corridor"), "{err}");
    }

    #[test]
    fn a_blocked_room_has_no_free_path() {
        let mut b = WorldBuilder::room(0.0, 0.0, 10.0, 4.0, 3.0);
        b.wall_y(5.0, 0.0, 4.0, &[]);
        let world = b.clone().finish("blocked", 0);
        assert!(world.free_path(0.5, FLIGHT_Z, 0.1).is_none());
        // A door too narrow for the vehicle still blocks; a wide one opens the way.
        let mut narrow = WorldBuilder::room(0.0, 0.0, 10.0, 4.0, 3.0);
        narrow.wall_y(5.0, 0.0, 4.0, &[(2.0, 0.9)]);
        assert!(narrow
            .finish("narrow", 0)
            .free_path(0.5, FLIGHT_Z, 0.1)
            .is_none());
        let mut wide = WorldBuilder::room(0.0, 0.0, 10.0, 4.0, 3.0);
        wide.wall_y(5.0, 0.0, 4.0, &[(2.0, 1.4)]);
        assert!(wide
            .finish("wide", 0)
            .free_path(0.5, FLIGHT_Z, 0.1)
            .is_some());
    }

    #[test]
    fn a_route_meets_a_narrow_door_square_on_and_keeps_off_walls_where_there_is_room() {
        // A 1.3 m door (the office's) in a wall across a 10 x 6 m room, start and goal in
        // opposite corners: the shortest path would cut diagonally at the door's jamb.
        let mut b = WorldBuilder::room(0.0, 0.0, 10.0, 6.0, 3.0);
        b.wall_y(5.0, 0.0, 6.0, &[(3.0, 1.3)]);
        b.start = Vector3::new(1.0, 1.0, FLIGHT_Z);
        b.goal = Vector3::new(9.0, 5.0, FLIGHT_Z);
        let world = b.finish("door", 0);
        let path = world
            .free_path(DEFAULT_VEHICLE_RADIUS, FLIGHT_Z, 0.1)
            .expect("a way through the door");
        // Within a metre of the wall the route runs straight through the door's middle.
        for [x, y] in path.iter().filter(|p| (p[0] - 5.0).abs() < 1.0) {
            assert!((y - 3.0).abs() < 0.25, "({x}, {y}) is off the door's axis");
        }
        // Away from the door it keeps more than the margin from the room's walls.
        let middle = &path[path.len() / 4];
        let clearance = world.distance_to_obstacles(&Vector3::new(middle[0], middle[1], FLIGHT_Z));
        assert!(clearance > 1.0, "{middle:?} only {clearance} m from a wall");
        for [x, y] in &path {
            assert!(!world.collides(&Vector3::new(*x, *y, FLIGHT_Z), DEFAULT_VEHICLE_RADIUS));
        }
    }

    #[test]
    fn the_hall_is_open_with_salient_things_on_every_side_at_several_heights() {
        for seed in 1..=5 {
            let world = World::generate("hall", seed).unwrap();
            // No inner wall: the four outer ones only, so nothing lays out a way to follow.
            let walls = world.objects.iter().filter(|o| o.kind == SurfaceKind::Wall);
            assert_eq!(walls.count(), 4, "seed {seed}");
            let salient: Vec<Aabb> = world
                .objects
                .iter()
                .filter(|o| matches!(o.kind, SurfaceKind::Poster | SurfaceKind::Salient))
                .map(|o| o.shape.bounds())
                .collect();
            // Up (NED z is negative): at flight height, and well above it.
            let at_eye_level = salient.iter().filter(|b| b.min.z < -1.2 && b.max.z > -2.0);
            let high = salient.iter().filter(|b| b.max.z < -2.5);
            assert!(at_eye_level.count() >= 8, "seed {seed}");
            assert!(high.count() >= 8, "seed {seed}");
            // Posters on all four walls.
            let b = &world.bounds;
            let on = |near: &dyn Fn(&Aabb) -> bool| salient.iter().any(near);
            assert!(on(&|p| p.max.x < b.min.x + 0.1), "west, seed {seed}");
            assert!(on(&|p| p.min.x > b.max.x - 0.1), "east, seed {seed}");
            assert!(on(&|p| p.max.y < b.min.y + 0.1), "south, seed {seed}");
            assert!(on(&|p| p.min.y > b.max.y - 0.1), "north, seed {seed}");
        }
    }

    #[test]
    fn collisions_and_distances() {
        let world = WorldBuilder::room(0.0, 0.0, 10.0, 4.0, 3.0).finish("room", 0);
        let centre = Vector3::new(5.0, 2.0, -1.5);
        assert!((world.distance_to_obstacles(&centre) - 2.0).abs() < 1e-12);
        assert!(!world.collides(&centre, 0.5));
        assert!(world.collides(&Vector3::new(5.0, 0.3, -1.5), 0.5));
        assert!(world.collides(&Vector3::new(5.0, 2.0, -0.3), 0.5), "floor");
        assert!(
            world.collides(&Vector3::new(5.0, 2.0, -2.8), 0.5),
            "ceiling"
        );
    }
}
