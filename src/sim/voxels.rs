//! Voxel statistics of the paper's Table IV: how much of the world the camera saw, and how
//! much of it through the regions the attention heatmap marks (the *fixation grid*).
//!
//! Every valid depth pixel is back-projected to the world and marks the voxel of the surface it
//! hit; a voxel's hit count is the number of pixels (over all frames) that landed in it. The
//! fixation grid counts only pixels where the heatmap is above a threshold. Floor and ceiling
//! are left out by default: they fill most of every frame whichever way the camera looks, and
//! would drown the difference that looking around makes.

use std::collections::{HashMap, HashSet};
use std::hash::{BuildHasherDefault, Hasher};

use nalgebra::{Isometry3, Rotation3, Translation3, UnitQuaternion, Vector3};
use serde::Serialize;

use super::camera::pinhole;
use super::render::{CameraPose, Intrinsics, RenderedFrame, Renderer};
use super::world::{World, SURFACE_CEILING, SURFACE_FLOOR, SURFACE_NONE, WALL_THICKNESS};
use super::SimError;
use crate::bus::ConfigIssue;
use crate::perception::{
    DepthConfig, DepthFrame, DepthImageRef, DepthProcessor, MapConfig, MapCounts, VoxelMap,
};

/// Back-projected points are moved this far along the ray, into the surface, so that a
/// surface lying exactly on a voxel boundary marks the voxel of the solid behind it and not
/// the empty one in front (depth is quantised to 1 mm).
const SURFACE_NUDGE: f64 = 0.01;

/// A fast multiplicative hasher for voxel indices (std's SipHash, built against hostile keys,
/// tripled the cost of adding a frame; voxel indices are not hostile).
#[derive(Debug, Default, Clone, Copy)]
pub struct VoxelHasher(u64);

impl Hasher for VoxelHasher {
    fn write(&mut self, bytes: &[u8]) {
        for chunk in bytes.chunks(8) {
            let mut word = [0u8; 8];
            word[..chunk.len()].copy_from_slice(chunk);
            self.write_u64(u64::from_le_bytes(word));
        }
    }

    fn write_u64(&mut self, value: u64) {
        self.0 = (self.0.rotate_left(5) ^ value).wrapping_mul(0x51_7C_C1_B7_27_22_0A_95);
    }

    fn write_usize(&mut self, value: usize) {
        self.write_u64(value as u64);
    }

    fn finish(&self) -> u64 {
        self.0
    }
}

type HitCounts = HashMap<[i32; 3], u32, BuildHasherDefault<VoxelHasher>>;

/// Sparse voxel grid of hit counts.
#[derive(Debug, Clone)]
pub struct VoxelGrid {
    size: f64,
    counts: HitCounts,
}

impl VoxelGrid {
    pub fn new(size: f64) -> Result<Self, SimError> {
        if !(size.is_finite() && size > 0.0) {
            let issue =
                ConfigIssue::expected("voxel_size", size, "a finite edge length > 0 metres");
            return Err(SimError::Invalid(issue.into()));
        }
        Ok(Self {
            size,
            counts: HitCounts::default(),
        })
    }

    pub fn voxel_size(&self) -> f64 {
        self.size
    }

    pub fn index_of(&self, p: &Vector3<f64>) -> [i32; 3] {
        [
            (p.x / self.size).floor() as i32,
            (p.y / self.size).floor() as i32,
            (p.z / self.size).floor() as i32,
        ]
    }

    /// The centre of voxel `index`, world NED metres.
    pub fn center(&self, index: [i32; 3]) -> Vector3<f64> {
        Vector3::new(
            (f64::from(index[0]) + 0.5) * self.size,
            (f64::from(index[1]) + 0.5) * self.size,
            (f64::from(index[2]) + 0.5) * self.size,
        )
    }

    pub fn add_point(&mut self, p: &Vector3<f64>) {
        *self.counts.entry(self.index_of(p)).or_insert(0) += 1;
    }

    /// Adds `other`'s hit counts to this one's, each voxel of `other` to the voxel of this
    /// grid that holds its centre (the same voxel when the sizes are the same).
    pub fn merge(&mut self, other: &VoxelGrid) {
        for (index, hits) in other.iter() {
            let here = self.index_of(&other.center(index));
            *self.counts.entry(here).or_insert(0) += hits;
        }
    }

    /// Number of voxels hit at least once.
    pub fn len(&self) -> usize {
        self.counts.len()
    }

    pub fn is_empty(&self) -> bool {
        self.counts.is_empty()
    }

    pub fn count(&self, index: [i32; 3]) -> u32 {
        self.counts.get(&index).copied().unwrap_or(0)
    }

    pub fn iter(&self) -> impl Iterator<Item = ([i32; 3], u32)> + '_ {
        self.counts.iter().map(|(k, v)| (*k, *v))
    }

    pub fn summary(&self) -> HitSummary {
        let mut hits: Vec<u32> = self.counts.values().copied().collect();
        HitSummary::from_counts(&mut hits)
    }
}

/// Table IV's columns for one grid (all zeros for no voxels).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct HitSummary {
    /// Voxels hit at least once.
    pub voxels: usize,
    /// Sum of all hit counts (pixels that landed in a voxel).
    pub hits: u64,
    pub min: u32,
    pub max: u32,
    pub mean: f64,
    /// Percentiles of the per-voxel hit counts, linearly interpolated between order statistics
    /// (numpy's default): rank = p / 100 * (n - 1).
    pub p5: f64,
    pub p50: f64,
    pub p95: f64,
}

impl HitSummary {
    /// Summarises hit counts (sorted in place). All zeros for no voxels.
    pub fn from_counts(counts: &mut [u32]) -> Self {
        if counts.is_empty() {
            return Self::default();
        }
        counts.sort_unstable();
        let n = counts.len();
        let hits: u64 = counts.iter().map(|&c| u64::from(c)).sum();
        let percentile = |p: f64| crate::stats::percentile(counts, p);
        Self {
            voxels: n,
            hits,
            min: counts[0],
            max: counts[n - 1],
            mean: hits as f64 / n as f64,
            p5: percentile(5.0),
            p50: percentile(50.0),
            p95: percentile(95.0),
        }
    }
}

/// Both grids' summaries.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct VoxelSummary {
    pub all: HitSummary,
    pub fixation: HitSummary,
}

/// An attention heatmap, row-major `width` x `height` (any size: it is sampled at the nearest
/// cell for each depth pixel), and the level above which a pixel counts as fixated.
#[derive(Debug, Clone, Copy)]
pub struct HeatmapMask<'a> {
    pub values: &'a [f32],
    pub width: u32,
    pub height: u32,
    pub threshold: f32,
}

impl<'a> HeatmapMask<'a> {
    pub fn new(
        values: &'a [f32],
        width: u32,
        height: u32,
        threshold: f32,
    ) -> Result<Self, SimError> {
        if width == 0 || height == 0 || values.len() != width as usize * height as usize {
            return Err(SimError::BufferSize {
                what: "heatmap",
                len: values.len(),
                width,
                height,
            });
        }
        Ok(Self {
            values,
            width,
            height,
            threshold,
        })
    }

    /// Whether image pixel (u, v) of an image `image_width` x `image_height` is fixated.
    fn fixated(&self, u: usize, v: usize, image_width: usize, image_height: usize) -> bool {
        let hx = (u * self.width as usize / image_width).min(self.width as usize - 1);
        let hy = (v * self.height as usize / image_height).min(self.height as usize - 1);
        self.values[hy * self.width as usize + hx] > self.threshold
    }
}

/// The full grid and the fixation grid, fed frame by frame.
#[derive(Debug, Clone)]
pub struct VoxelStatistics {
    pub all: VoxelGrid,
    pub fixation: VoxelGrid,
    /// Count floor and ceiling pixels too (off by default, see the module docs).
    pub include_floor_and_ceiling: bool,
}

impl VoxelStatistics {
    pub fn new(voxel_size: f64) -> Result<Self, SimError> {
        Ok(Self {
            all: VoxelGrid::new(voxel_size)?,
            fixation: VoxelGrid::new(voxel_size)?,
            include_floor_and_ceiling: false,
        })
    }

    /// Adds a rendered frame, using its surface ids to leave out floor and ceiling.
    pub fn add_frame(&mut self, frame: &RenderedFrame, heatmap: Option<&HeatmapMask>) {
        let (w, h) = (
            frame.intrinsics.width as usize,
            frame.intrinsics.height as usize,
        );
        let (all, fixation) = (&mut self.all, &mut self.fixation);
        for_each_surface_point(frame, self.include_floor_and_ceiling, |point, u, v| {
            all.add_point(point);
            if heatmap.is_some_and(|m| m.fixated(u, v, w, h)) {
                fixation.add_point(point);
            }
        });
    }

    pub fn summary(&self) -> VoxelSummary {
        VoxelSummary {
            all: self.all.summary(),
            fixation: self.fixation.summary(),
        }
    }
}

/// The 360-degree oracle: what a camera looking everywhere would have seen along the same
/// path, the physical limit of what pointing the camera could add to the full grid.
///
/// From the position of every frame the camera took, depth is rendered in four level views
/// 90 degrees wide round the vertical (the level faces of a cube: 90 degrees high at their
/// centres, 70 at their edges, where the camera has 58) with two thirds of the camera's focal
/// length and its depth range, and counted by the full grid's rules (voxel size, floor and
/// ceiling left out). Measured along the routes of corridor, office and warehouse (seed 1),
/// 0.2 m voxels:
/// - coarser views miss far voxels that finer pixels hit: views of 130 pixels a side (these,
///   at the default resolution) found 99.9, 96.7 and 93.1 % of what views of 256 found; at the
///   camera's own focal length (195) 99.9, 98.0 and 96.3 %, for 2.1 to 3.4 times the cost; of
///   96 pixels 99.9, 95.3 and 90.3 %;
/// - the cube's top and bottom faces, which would add the gimbal's full tilt, added 0.1 to
///   0.4 % for half again the cost: what lies steeply above or below the vehicle is seen at a
///   lower angle from farther along the path.
///
/// The views turn round the vertical by the golden ratio's fraction of a view at each position,
/// so that successive positions sample different directions, as a turning camera would. A
/// position in a cell of half a voxel that a view was already taken from is skipped: the
/// oracle is a figure of the places on the path, not of how long the vehicle stayed there (a
/// stall at a door would add samples from one spot, a patrol's every lap the same views). The
/// views are rendered after the flight, on every core ([`Oracle::look`]), so that they do not
/// slow the flight.
///
/// There is no oracle for the fixation grid: the heatmap exists only for the views the camera
/// took, and one for a view it did not take would be made up.
#[derive(Debug, Clone)]
pub struct Oracle {
    face: Renderer,
    voxel_size: f64,
    positions: Vec<Vector3<f64>>,
    /// The cells of half a voxel that `positions` lie in.
    cells: HashSet<[i32; 3], BuildHasherDefault<VoxelHasher>>,
    /// Count floor and ceiling pixels too (off, as in [`VoxelStatistics`]).
    pub include_floor_and_ceiling: bool,
}

/// The oracle's focal length over the camera's (see [`Oracle`]).
pub const ORACLE_FOCAL_SHARE: f64 = 2.0 / 3.0;

impl Oracle {
    /// An oracle for the camera that `camera` renders: views with [`ORACLE_FOCAL_SHARE`] of
    /// its focal length (at least 8 and at most 1024 pixels a side) and its depth range.
    pub fn new(voxel_size: f64, camera: &Renderer) -> Result<Self, SimError> {
        VoxelGrid::new(voxel_size)?;
        let focal = camera.intrinsics.fx.max(camera.intrinsics.fy) * ORACLE_FOCAL_SHARE;
        let side = (2.0 * focal).ceil().clamp(8.0, 1024.0);
        let half = side / 2.0;
        // A focal length of half the side: 90 degrees across.
        let intrinsics = Intrinsics {
            width: side as u32,
            height: side as u32,
            fx: half,
            fy: half,
            cx: half,
            cy: half,
        };
        Ok(Self {
            face: Renderer::new(intrinsics, camera.settings),
            voxel_size,
            positions: Vec::new(),
            cells: HashSet::default(),
            include_floor_and_ceiling: false,
        })
    }

    /// The side of the cube's faces, pixels.
    pub fn face_px(&self) -> u32 {
        self.face.intrinsics.width
    }

    /// Adds a position the camera took a frame from (world NED).
    pub fn add_position(&mut self, position: &Vector3<f64>) {
        let cell = position.map(|c| (c / (self.voxel_size / 2.0)).floor() as i32);
        if self.cells.insert(cell.into()) {
            self.positions.push(*position);
        }
    }

    /// Positions that will be viewed.
    pub fn positions(&self) -> usize {
        self.positions.len()
    }

    /// Renders the views from every position added, the positions split between the cores.
    pub fn look(&self, world: &World) -> Result<VoxelGrid, SimError> {
        let threads = std::thread::available_parallelism().map_or(1, usize::from);
        let chunk = self.positions.len().div_ceil(threads).max(1);
        let grids = std::thread::scope(|scope| {
            let workers: Vec<_> = self
                .positions
                .chunks(chunk)
                .enumerate()
                .map(|(k, positions)| {
                    scope.spawn(move || self.look_from(world, k * chunk, positions))
                })
                .collect();
            let joined = workers.into_iter().map(|worker| worker.join());
            joined
                .map(|result| result.unwrap_or_else(|panic| std::panic::resume_unwind(panic)))
                .collect::<Result<Vec<_>, _>>()
        })?;
        let mut all = VoxelGrid::new(self.voxel_size)?;
        for grid in &grids {
            all.merge(grid);
        }
        Ok(all)
    }

    /// The views from `positions`, the first of which is the `first`-th position added.
    fn look_from(
        &self,
        world: &World,
        first: usize,
        positions: &[Vector3<f64>],
    ) -> Result<VoxelGrid, SimError> {
        use std::f64::consts::FRAC_PI_2;
        let mut grid = VoxelGrid::new(self.voxel_size)?;
        let mut frame = self.face.new_frame();
        for (k, position) in positions.iter().enumerate() {
            let turn = ((first + k) as f64 * 0.618_033_988_749_895).fract() * FRAC_PI_2;
            for view in 0..4 {
                let pose = CameraPose {
                    position: *position,
                    yaw: turn + f64::from(view) * FRAC_PI_2,
                    pitch: 0.0,
                };
                self.face.render_depth_into(world, &pose, &mut frame)?;
                for_each_surface_point(&frame, self.include_floor_and_ceiling, |point, _, _| {
                    grid.add_point(point)
                });
            }
        }
        Ok(grid)
    }
}

/// Known voxels, the coverage measure of volumetric exploration: voxels the camera has observed
/// as free or occupied, in a [`VoxelMap`] that covers the whole world (the runtime's map scrolls
/// with the vehicle and forgets what leaves it, so its counts are not the flight's).
///
/// It is fed what the runtime's map is fed: the camera's depth through the runtime's depth
/// processing (`[perception.depth]`: the observation's 96x54 cells and range) and the map's
/// `[perception.map]` settings, but with the simulator's voxel size and the camera's true pose.
/// Floor and ceiling count here: the rays that reach them cross free space, and the measure is
/// of the volume known, not of the surfaces seen.
#[derive(Debug, Clone)]
pub struct KnownVoxels {
    /// The camera's frame size.
    size: (u32, u32),
    depth: DepthProcessor,
    cells: DepthFrame,
    map: VoxelMap,
}

impl KnownVoxels {
    /// For frames of `camera` in `world`; `map` gives every setting but the resolution
    /// (`voxel_size`) and the extent (the world's).
    pub fn new(
        world: &World,
        voxel_size: f64,
        camera: &Intrinsics,
        depth: DepthConfig,
        map: &MapConfig,
    ) -> Result<Self, SimError> {
        let processor = DepthProcessor::new(depth, camera.width, camera.height)?;
        let cells = processor.new_frame();
        let intrinsics = pinhole(camera).scaled_to(cells.width(), cells.height());
        // The map re-centres its window on the camera when the camera leaves the window's
        // middle half: twice the world and a margin keep every camera position in that half.
        let b = &world.bounds;
        let size = b.max - b.min;
        let margin = 2.0 * (WALL_THICKNESS + voxel_size);
        let config = MapConfig {
            enabled: true,
            resolution_m: voxel_size as f32,
            extent_m: [size.x, size.y, size.z].map(|e| (2.0 * (e + margin)) as f32),
            ..*map
        };
        // Only the voxel size and the world's size can make the window too large.
        let mut map = VoxelMap::new(config, &intrinsics).map_err(|issues| {
            let what = format!("a voxel size the world {:?} fits in ({issues})", world.name);
            SimError::Invalid(ConfigIssue::expected("voxel_size_m", voxel_size, what).into())
        })?;
        map.clear(&((b.min + b.max) / 2.0).cast::<f32>());
        Ok(Self {
            size: (camera.width, camera.height),
            depth: processor,
            cells,
            map,
        })
    }

    /// Integrates one frame at its pose; the frame must have the camera's size.
    pub fn add_frame(&mut self, frame: &RenderedFrame) -> Result<(), SimError> {
        let k = &frame.intrinsics;
        let size = self.size;
        let mismatch = move |_| SimError::FrameMismatch {
            frame: (k.width, k.height),
            renderer: size,
        };
        let image = DepthImageRef::new(k.width, k.height, &frame.depth_mm).map_err(mismatch)?;
        self.depth
            .process(image, &mut self.cells)
            .map_err(mismatch)?;
        let (right, down, forward) = frame.pose.basis();
        let rotation = Rotation3::from_basis_unchecked(&[right, down, forward].map(|a| a.cast()));
        let camera_to_world = Isometry3::from_parts(
            Translation3::from(frame.pose.position.cast::<f32>()),
            UnitQuaternion::from_rotation_matrix(&rotation),
        );
        // The cells come from this processor, so they fit the map's rays.
        self.map
            .integrate(&self.cells, &camera_to_world)
            .map_err(mismatch)
    }

    /// Free and occupied voxels so far.
    pub fn counts(&self) -> MapCounts {
        self.map.counts()
    }
}

/// Calls `visit` with the surface point (world NED) and the pixel (u, v) of every valid depth
/// pixel of `frame`; floor and ceiling pixels only when `include_planes`.
fn for_each_surface_point(
    frame: &RenderedFrame,
    include_planes: bool,
    mut visit: impl FnMut(&Vector3<f64>, usize, usize),
) {
    let k = &frame.intrinsics;
    let pose = &frame.pose;
    let (right, down, forward) = pose.basis();
    let (w, h) = (k.width as usize, k.height as usize);
    for v in 0..h {
        let b = (v as f64 + 0.5 - k.cy) / k.fy;
        for u in 0..w {
            let i = v * w + u;
            let d = frame.depth_mm[i];
            let keep = match frame.surface[i] {
                SURFACE_NONE => false,
                SURFACE_FLOOR | SURFACE_CEILING => include_planes,
                _ => true,
            };
            if d == 0 || !keep {
                continue;
            }
            let a = (u as f64 + 0.5 - k.cx) / k.fx;
            let ray = forward + right * a + down * b;
            let z = f64::from(d) / 1000.0;
            visit(
                &(pose.position + ray * z + ray.normalize() * SURFACE_NUDGE),
                u,
                v,
            );
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::render::RenderSettings;
    use crate::sim::world::WorldBuilder;

    /// Whether a voxel touches an object: its centre is within half a diagonal of one.
    fn voxel_is_at_a_surface(world: &World, grid: &VoxelGrid, index: [i32; 3]) -> bool {
        let c = grid.center(index);
        world.distance_to_obstacles(&c) <= grid.voxel_size() * 0.87
    }

    #[test]
    fn summary_of_hand_made_counts() {
        let mut counts = [4, 1, 10, 2, 3];
        let s = HitSummary::from_counts(&mut counts);
        assert_eq!((s.voxels, s.hits, s.min, s.max), (5, 20, 1, 10));
        assert!((s.mean - 4.0).abs() < 1e-12);
        assert!((s.p50 - 3.0).abs() < 1e-12);
        // rank 0.2 between 1 and 2; rank 3.8 between 4 and 10.
        assert!((s.p5 - 1.2).abs() < 1e-12);
        assert!((s.p95 - (4.0 * 0.2 + 10.0 * 0.8)).abs() < 1e-12);
        assert_eq!(HitSummary::from_counts(&mut []).voxels, 0);
    }

    #[test]
    fn grid_counts_hits_per_voxel() {
        let mut g = VoxelGrid::new(0.2).unwrap();
        g.add_point(&Vector3::new(0.05, 0.05, -0.05));
        g.add_point(&Vector3::new(0.15, 0.19, -0.01));
        g.add_point(&Vector3::new(0.25, 0.05, -0.05));
        assert_eq!(g.len(), 2);
        assert_eq!(g.count([0, 0, -1]), 2);
        assert_eq!(g.count([1, 0, -1]), 1);
        assert!(VoxelGrid::new(0.0).is_err());
    }

    #[test]
    fn a_flat_wall_fills_the_expected_voxels_and_the_mask_selects_a_subset() {
        // Camera 4 m from the x = 10 end wall of a 10 x 4 x 3 room, looking at it.
        let world = WorldBuilder::room(0.0, 0.0, 10.0, 4.0, 3.0).finish("room", 0);
        let k = Intrinsics::d455(96, 54).unwrap();
        let renderer = Renderer::new(k, RenderSettings::default());
        let mut frame = renderer.new_frame();
        let pose = CameraPose {
            position: Vector3::new(6.0, 2.0, -1.5),
            yaw: 0.0,
            pitch: 0.0,
        };
        renderer.render_into(&world, &pose, &mut frame).unwrap();
        // Heatmap 4 x 2 with only its top-left cell hot.
        let mut heat = vec![0.0f32; 8];
        heat[0] = 1.0;
        let mask = HeatmapMask::new(&heat, 4, 2, 0.5).unwrap();
        let mut stats = VoxelStatistics::new(0.2).unwrap();
        stats.add_frame(&frame, Some(&mask));
        let s = stats.summary();
        // Every voxel marked belongs to a wall (the first voxel layer behind its face).
        for (index, _) in stats.all.iter() {
            assert!(
                voxel_is_at_a_surface(&world, &stats.all, index),
                "{index:?}"
            );
        }
        // The end wall's face x = 10 marks voxel layer x index 50. At 4 m the field of view
        // spans +-3.95 m by +-2.2 m, so its whole 4 x 3 m face (20 x 15 voxels) is seen.
        let end_wall = stats.all.iter().filter(|(i, _)| i[0] == 50).count();
        assert_eq!(end_wall, 20 * 15);
        let total_pixels = frame.depth_mm.iter().filter(|&&d| d > 0).count();
        let planes = frame
            .surface
            .iter()
            .filter(|&&s| s == SURFACE_FLOOR || s == SURFACE_CEILING)
            .count();
        assert_eq!(s.all.hits as usize, total_pixels - planes);
        // The fixation grid holds only voxels of the grid, seen from the top-left quarter.
        assert!(s.fixation.voxels > 0 && s.fixation.voxels < s.all.voxels / 2);
        for (index, hits) in stats.fixation.iter() {
            assert!(stats.all.count(index) >= hits);
            let c = stats.fixation.center(index);
            assert!(
                c.y < 2.0 + 0.2 && c.z < -1.5 + 0.2,
                "fixated voxel {c:?} not top-left"
            );
        }
        // With floor and ceiling included there are more voxels.
        let mut with_planes = VoxelStatistics::new(0.2).unwrap();
        with_planes.include_floor_and_ceiling = true;
        with_planes.add_frame(&frame, None);
        assert!(with_planes.all.len() > stats.all.len());
        assert_eq!(with_planes.fixation.len(), 0);
        assert!(HeatmapMask::new(&heat, 3, 3, 0.5).is_err());
    }

    /// An empty room 10 x 4 x 3 m (interior x 0..10, y 0..4).
    fn room() -> World {
        WorldBuilder::room(0.0, 0.0, 10.0, 4.0, 3.0).finish("room", 0)
    }

    /// A level camera at mid-height on the room's centre line.
    fn level(x: f64, yaw: f64) -> CameraPose {
        CameraPose {
            position: Vector3::new(x, 2.0, -1.5),
            yaw,
            pitch: 0.0,
        }
    }

    #[test]
    fn the_oracle_sees_what_the_forward_camera_sees_and_the_wall_behind_it() {
        let world = room();
        let camera = Renderer::new(Intrinsics::default(), RenderSettings::default());
        let mut frame = camera.new_frame();
        let mut forward = VoxelStatistics::new(0.2).unwrap();
        let mut oracle = Oracle::new(0.2, &camera).unwrap();
        // East along the room from x = 3 to x = 7, the camera held forward.
        for k in 0..=20 {
            let pose = level(3.0 + 0.2 * f64::from(k), 0.0);
            camera.render_depth_into(&world, &pose, &mut frame).unwrap();
            forward.add_frame(&frame, None);
            oracle.add_position(&pose.position);
        }
        assert_eq!(oracle.positions(), 21);
        let seen = oracle.look(&world).unwrap();
        let missed: Vec<_> = forward
            .all
            .iter()
            .filter(|&(i, _)| seen.count(i) == 0)
            .collect();
        // Its coarser pixels may pass by a corner voxel that a few of the camera's hit (the
        // runner counts the camera's own voxels into the oracle for that).
        assert!(
            missed.len() * 200 <= forward.all.len(),
            "the oracle missed {missed:?} of {}",
            forward.all.len()
        );
        assert!(
            seen.len() > forward.all.len() * 3 / 2,
            "{} against {}",
            seen.len(),
            forward.all.len()
        );
        // The west wall behind the start (its face x = 0 marks voxel layer x index -1): the
        // forward camera never saw it, the oracle saw every voxel of its 4 x 3 m face.
        assert!(forward.all.iter().all(|(i, _)| i[0] != -1));
        for (y, z) in (0..20).flat_map(|y| (-15..0).map(move |z| (y, z))) {
            assert!(seen.count([-1, y, z]) > 0, "west wall voxel y {y} z {z}");
        }
        // Floor and ceiling are left out unless asked for, as in the full grid.
        let mut planes = oracle.clone();
        planes.include_floor_and_ceiling = true;
        assert!(planes.look(&world).unwrap().len() > seen.len());
        for (index, _) in seen.iter() {
            assert!(voxel_is_at_a_surface(&world, &seen, index), "{index:?}");
        }
    }

    #[test]
    fn the_oracle_views_a_spot_once_and_merges_by_voxel_centre() {
        let camera = Renderer::new(Intrinsics::default(), RenderSettings::default());
        let mut oracle = Oracle::new(0.2, &camera).unwrap();
        assert_eq!(
            oracle.face_px(),
            130,
            "two thirds of the camera's focal length, 97.4 px, across 90 degrees"
        );
        // Cells of half a voxel: 5.0 to 5.1 m, 5.1 to 5.2 m, then back in the first.
        for x in [5.01, 5.04, 5.09, 5.12, 5.05] {
            oracle.add_position(&Vector3::new(x, 2.05, -1.45));
        }
        assert_eq!(oracle.positions(), 2);
        assert!(Oracle::new(f64::NAN, &camera).is_err());
        let mut coarse = VoxelGrid::new(0.2).unwrap();
        let mut fine = VoxelGrid::new(0.1).unwrap();
        fine.add_point(&Vector3::new(0.05, 0.05, -0.05));
        fine.add_point(&Vector3::new(0.15, 0.05, -0.05));
        coarse.add_point(&Vector3::new(0.1, 0.1, -0.1));
        coarse.merge(&fine);
        assert_eq!((coarse.len(), coarse.count([0, 0, -1])), (1, 3));
    }

    fn known_in_room(world: &World) -> (KnownVoxels, Renderer) {
        let camera = Renderer::new(Intrinsics::default(), RenderSettings::default());
        let known = KnownVoxels::new(
            world,
            0.2,
            &camera.intrinsics,
            DepthConfig::default(),
            &MapConfig::default(),
        )
        .unwrap();
        (known, camera)
    }

    #[test]
    fn known_voxels_grow_when_the_camera_turns_to_unseen_space() {
        let world = room();
        let (mut known, camera) = known_in_room(&world);
        let mut frame = camera.new_frame();
        let mut look = |pose: CameraPose| {
            camera.render_depth_into(&world, &pose, &mut frame).unwrap();
            known.add_frame(&frame).unwrap();
            let counts = known.counts();
            counts.free + counts.occupied
        };
        let east = look(level(5.0, 0.0));
        // The east half: the space before the wall 5 m away free, the wall's layer occupied.
        assert!(east > 2000, "{east}");
        assert_eq!(
            look(level(5.0, 0.0)),
            east,
            "the same view again knows nothing new"
        );
        let west = look(level(5.0, std::f64::consts::PI));
        assert!(west > east * 3 / 2, "turned west: {west} against {east}");
        let counts = known.counts();
        assert!(
            counts.occupied > 0 && counts.free > counts.occupied,
            "{counts:?}"
        );
    }

    #[test]
    fn known_voxels_cover_the_whole_world_and_forget_nothing_along_a_long_flight() {
        // The corridor is 32 m long, twice the runtime map's window: flown end to end looking
        // ahead, what was known at the start stays known.
        let world = World::generate("corridor", 1).unwrap();
        let (mut known, camera) = known_in_room(&world);
        let mut frame = camera.new_frame();
        let mut last = 0;
        for k in 0..=28 {
            let pose = CameraPose {
                position: Vector3::new(2.0 + f64::from(k), 1.6, -1.5),
                yaw: 0.0,
                pitch: 0.0,
            };
            camera.render_depth_into(&world, &pose, &mut frame).unwrap();
            known.add_frame(&frame).unwrap();
            let counts = known.counts();
            let total = counts.free + counts.occupied;
            assert!(
                total >= last,
                "{total} after {last} at x = {}",
                pose.position.x
            );
            last = total;
        }
        let start = known.map.state_at(&Vector3::new(3.0, 1.6, -1.5));
        assert_eq!(
            start,
            crate::perception::VoxelState::Free,
            "the start is still known"
        );
        // A voxel size the map cannot hold the world in is named.
        let warehouse = World::generate("warehouse", 1).unwrap();
        let error = KnownVoxels::new(
            &warehouse,
            0.05,
            &camera.intrinsics,
            DepthConfig::default(),
            &MapConfig::default(),
        )
        .unwrap_err()
        .to_string();
        assert!(
            error.contains("voxel_size_m = 0.05") && error.contains("64 million"),
            "{error}"
        );
        let mut small = RenderedFrame::new(Intrinsics::d455(96, 54).unwrap());
        small.pose = level(5.0, 0.0);
        assert!(matches!(
            known.add_frame(&small),
            Err(SimError::FrameMismatch { .. })
        ));
    }
}
