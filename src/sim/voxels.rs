//! Voxel statistics of the paper's Table IV: how much of the world the camera saw, and how
//! much of it through the regions the attention heatmap marks (the *fixation grid*).
//!
//! Every valid depth pixel is back-projected to the world and marks the voxel of the surface it
//! hit; a voxel's hit count is the number of pixels (over all frames) that landed in it. The
//! fixation grid counts only pixels where the heatmap is above a threshold. Floor and ceiling
//! are left out by default: they fill most of every frame whichever way the camera looks, and
//! would drown the difference that looking around makes.

use std::collections::HashMap;
use std::hash::{BuildHasherDefault, Hasher};

use nalgebra::Vector3;
use serde::Serialize;

use super::render::{CameraPose, Intrinsics, RenderedFrame};
use super::world::{SURFACE_CEILING, SURFACE_FLOOR, SURFACE_NONE};
use super::SimError;
use crate::bus::ConfigIssue;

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

type VoxelMap = HashMap<[i32; 3], u32, BuildHasherDefault<VoxelHasher>>;

/// Sparse voxel grid of hit counts.
#[derive(Debug, Clone)]
pub struct VoxelGrid {
    size: f64,
    counts: VoxelMap,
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
            counts: VoxelMap::default(),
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
        let include_planes = self.include_floor_and_ceiling;
        let surface = &frame.surface;
        self.add_depth_filtered(
            &frame.depth_mm,
            &frame.intrinsics,
            &frame.pose,
            heatmap,
            |i| match surface[i] {
                SURFACE_NONE => false,
                SURFACE_FLOOR | SURFACE_CEILING => include_planes,
                _ => true,
            },
        );
    }

    fn add_depth_filtered(
        &mut self,
        depth_mm: &[u16],
        k: &Intrinsics,
        pose: &CameraPose,
        heatmap: Option<&HeatmapMask>,
        keep: impl Fn(usize) -> bool,
    ) {
        let (right, down, forward) = pose.basis();
        let (w, h) = (k.width as usize, k.height as usize);
        for v in 0..h {
            let b = (v as f64 + 0.5 - k.cy) / k.fy;
            for u in 0..w {
                let i = v * w + u;
                let d = depth_mm[i];
                if d == 0 || !keep(i) {
                    continue;
                }
                let a = (u as f64 + 0.5 - k.cx) / k.fx;
                let ray = forward + right * a + down * b;
                let z = f64::from(d) / 1000.0;
                let point = pose.position + ray * z + ray.normalize() * SURFACE_NUDGE;
                self.all.add_point(&point);
                if heatmap.is_some_and(|m| m.fixated(u, v, w, h)) {
                    self.fixation.add_point(&point);
                }
            }
        }
    }

    pub fn summary(&self) -> VoxelSummary {
        VoxelSummary {
            all: self.all.summary(),
            fixation: self.fixation.summary(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::render::{RenderSettings, Renderer};
    use crate::sim::world::World;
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
}
