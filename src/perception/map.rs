//! A volumetric map of what the camera has seen: voxels marked free, occupied or unknown by ray
//! casting every depth frame from the camera's pose, in a window that scrolls with the vehicle.
//!
//! After OctoMap's occupancy update (a hit raises a voxel's evidence, a ray passing through
//! lowers it) on a dense ring buffer, as Voxblox's and the NTNU active-perception work's local
//! maps are: the window is `extent_m` wide around the vehicle, world-aligned (NED, voxel
//! `floor(p / resolution)`), and voxels that leave it are forgotten. Memory is fixed (one byte a
//! voxel) and a frame costs one DDA walk (Amanatides & Woo) per depth cell, no allocation.
//!
//! The policy reads the map through the 2-D occupancy grid cut from it
//! ([`VoxelMap::cut_occupancy`]), through [`VoxelMap::unknown_along`] (is the way ahead known?)
//! and through the gaze controller's volumetric gain ([`VoxelMap::unknown_in_view`]).

use nalgebra::{Isometry3, Vector2, Vector3};
use serde::{Deserialize, Serialize};

use super::camera_model::{PinholeIntrinsics, RayTable};
use super::depth::DepthFrame;
use super::occupancy::OccupancyGrid;
use super::PerceptionError;
use crate::bus::{Checker, Validate};

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MapConfig {
    /// Off (the default): the occupancy grid is rebuilt from each depth frame alone and the
    /// active camera follows saliency only. On, the reactive navigator stalls at the office's
    /// doors (the remembered jambs crowd its potential field; docs/simulator.md).
    pub enabled: bool,
    /// Voxel edge, metres.
    pub resolution_m: f32,
    /// The window around the vehicle, metres: `[north-south, east-west, up-down]`.
    pub extent_m: [f32; 3],
    /// Along a depth cell with no return, space up to this range counts as free (0: such
    /// cells tell nothing, as a RealSense hole may be a surface too close to measure).
    pub no_return_free_m: f32,
    /// Depth cells skipped between rays, in each direction (1: every cell).
    pub ray_stride: u32,
}

impl Default for MapConfig {
    /// 0.1 m voxels in a 16 x 16 x 6 m window (1.5 MB), every cell of the 96x54 depth frame.
    fn default() -> Self {
        Self {
            enabled: false,
            resolution_m: 0.1,
            extent_m: [16.0, 16.0, 6.0],
            no_return_free_m: 0.0,
            ray_stride: 1,
        }
    }
}

impl Validate for MapConfig {
    fn check(&self, check: &mut Checker<'_>) {
        check.range("resolution_m", self.resolution_m, 0.02, 1.0);
        let mut extents_ok = true;
        for (axis, extent) in ["extent_m[0]", "extent_m[1]", "extent_m[2]"]
            .into_iter()
            .zip(self.extent_m)
        {
            extents_ok &= check.range(axis, extent, 1.0, 200.0);
        }
        if extents_ok && self.resolution_m > 0.0 {
            let voxels: f32 = self
                .extent_m
                .iter()
                .map(|e| (e / self.resolution_m).ceil())
                .product();
            check.expect(
                voxels <= 64e6,
                "extent_m",
                format!("{:?}", self.extent_m),
                format!(
                    "a window of at most 64 million voxels of resolution_m = {} (64 MB)",
                    self.resolution_m
                ),
            );
        }
        check.range("no_return_free_m", self.no_return_free_m, 0.0, 50.0);
        check.range("ray_stride", self.ray_stride, 1, 16);
    }
}

/// What the map knows of a voxel.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum VoxelState {
    Unknown,
    Free,
    Occupied,
}

/// Evidence per voxel: 0 unknown, else `EVEN + hits * HIT - misses * MISS`, clamped to
/// `[1, 255]` so a seen voxel never reads unknown again. Occupied above `EVEN`.
const EVEN: u8 = 128;
/// A hit outweighs two misses: thin obstacles seen at a slant survive rays grazing them.
const HIT: u8 = 24;
const MISS: u8 = 10;

/// Known voxels counted by [`VoxelMap::counts`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize)]
pub struct MapCounts {
    pub free: usize,
    pub occupied: usize,
}

/// A horizontal grid of cells blocked or not ([`VoxelMap::block_occupied`]): cell `(i, j)`
/// (north, east) at index `j * nx + i` spans `corner_ned_m + [i, j] * cell_m` to one cell more.
#[derive(Debug, Clone, PartialEq)]
pub struct Footprint {
    pub corner_ned_m: Vector2<f32>,
    pub cell_m: f32,
    pub nx: usize,
    pub ny: usize,
    pub blocked: Vec<bool>,
}

impl Footprint {
    /// `nx` x `ny` cells, none blocked.
    pub fn new(corner_ned_m: Vector2<f32>, cell_m: f32, nx: usize, ny: usize) -> Self {
        Self {
            corner_ned_m,
            cell_m,
            nx,
            ny,
            blocked: vec![false; nx * ny],
        }
    }

    /// The cell holding a LOCAL_NED point (north, east), if the footprint covers it.
    pub fn cell_of(&self, ne: Vector2<f32>) -> Option<usize> {
        let offset = (ne - self.corner_ned_m) / self.cell_m;
        let (i, j) = (offset.x.floor(), offset.y.floor());
        (i >= 0.0 && j >= 0.0 && (i as usize) < self.nx && (j as usize) < self.ny)
            .then(|| j as usize * self.nx + i as usize)
    }

    /// The centre of cell `k` (LOCAL_NED north, east).
    pub fn centre(&self, k: usize) -> Vector2<f32> {
        let (i, j) = (k % self.nx, k / self.nx);
        self.corner_ned_m + Vector2::new(i as f32 + 0.5, j as f32 + 0.5) * self.cell_m
    }
}

/// The volumetric map; see the module docs.
#[derive(Debug, Clone, PartialEq)]
pub struct VoxelMap {
    config: MapConfig,
    /// Window size in voxels per axis.
    dims: [i32; 3],
    /// World voxel index of the window's lowest corner.
    origin: [i32; 3],
    /// `origin.rem_euclid(dims)`: where the lowest corner lives in the ring, so that a voxel's
    /// slot needs no division.
    ring_origin: [i32; 3],
    /// Ring buffer: world voxel `k` lives at `k.rem_euclid(dims)` on each axis, slot
    /// `(x * ny + y) * nz + z`.
    evidence: Vec<u8>,
    /// One bit per voxel, set while it is occupied: column `x * ny + y` holds `column_words`
    /// words, bit `z` of the ring. The grid cut and the planner's footprint test a column's
    /// height band with a mask instead of reading its voxels one by one.
    occupied_bits: Vec<u64>,
    /// The same for voxels seen at all (free or occupied), for [`VoxelMap::cut_explored`].
    known_bits: Vec<u64>,
    column_words: usize,
    rays: RayTable,
}

impl VoxelMap {
    /// `depth` are the intrinsics of the depth frames it will integrate.
    pub fn new(
        config: MapConfig,
        depth: &PinholeIntrinsics,
    ) -> Result<Self, crate::bus::ConfigIssues> {
        config.validate()?;
        let dims = config
            .extent_m
            .map(|extent| (extent / config.resolution_m).ceil() as i32);
        let len = dims.iter().map(|&d| d as usize).product();
        let column_words = (dims[2] as usize).div_ceil(64);
        let origin = [-dims[0] / 2, -dims[1] / 2, -dims[2] / 2];
        Ok(Self {
            config,
            dims,
            origin,
            ring_origin: std::array::from_fn(|a| origin[a].rem_euclid(dims[a])),
            evidence: vec![0; len],
            occupied_bits: vec![0; dims[0] as usize * dims[1] as usize * column_words],
            known_bits: vec![0; dims[0] as usize * dims[1] as usize * column_words],
            column_words,
            rays: RayTable::new(depth),
        })
    }

    pub fn config(&self) -> &MapConfig {
        &self.config
    }

    pub fn resolution_m(&self) -> f32 {
        self.config.resolution_m
    }

    /// Forgets everything (a new flight or episode); the window is re-centred on `centre_ned`.
    pub fn clear(&mut self, centre_ned: &Vector3<f32>) {
        self.evidence.fill(0);
        self.occupied_bits.fill(0);
        self.known_bits.fill(0);
        let centre = self.index_of(centre_ned);
        self.set_origin(std::array::from_fn(|a| centre[a] - self.dims[a] / 2));
    }

    fn set_origin(&mut self, origin: [i32; 3]) {
        self.origin = origin;
        self.ring_origin = std::array::from_fn(|a| origin[a].rem_euclid(self.dims[a]));
    }

    /// The world voxel holding `p` (NED metres).
    pub fn index_of(&self, p: &Vector3<f32>) -> [i32; 3] {
        let r = self.config.resolution_m;
        [
            (p.x / r).floor() as i32,
            (p.y / r).floor() as i32,
            (p.z / r).floor() as i32,
        ]
    }

    /// Where world index `k` of `axis` lives in the ring, if the window holds it.
    fn ring(&self, axis: usize, k: i32) -> Option<usize> {
        let (offset, dim) = (k.wrapping_sub(self.origin[axis]), self.dims[axis]);
        if !(0..dim).contains(&offset) {
            return None;
        }
        let ring = offset + self.ring_origin[axis];
        Some(if ring >= dim { ring - dim } else { ring } as usize)
    }

    /// The column slot of world column `(x, y)`, if the window holds it.
    fn column(&self, x: i32, y: i32) -> Option<usize> {
        Some(self.ring(0, x)? * self.dims[1] as usize + self.ring(1, y)?)
    }

    fn slot(&self, k: [i32; 3]) -> Option<usize> {
        Some(self.column(k[0], k[1])? * self.dims[2] as usize + self.ring(2, k[2])?)
    }

    /// What the map knows of world voxel `k`; outside the window, unknown.
    pub fn state(&self, k: [i32; 3]) -> VoxelState {
        match self.slot(k).map(|s| self.evidence[s]) {
            None | Some(0) => VoxelState::Unknown,
            Some(e) if e > EVEN => VoxelState::Occupied,
            Some(_) => VoxelState::Free,
        }
    }

    /// The state of the voxel holding `p` (NED metres).
    pub fn state_at(&self, p: &Vector3<f32>) -> VoxelState {
        self.state(self.index_of(p))
    }

    /// Known voxels in the window.
    pub fn counts(&self) -> MapCounts {
        let mut counts = MapCounts::default();
        for &e in &self.evidence {
            match e {
                0 => {}
                e if e > EVEN => counts.occupied += 1,
                _ => counts.free += 1,
            }
        }
        counts
    }

    /// The fraction of the window's voxels seen (free or occupied): the predecessor's coverage,
    /// whose gain its information reward pays for.
    pub fn known_fraction(&self) -> f32 {
        let known: u32 = self.known_bits.iter().map(|w| w.count_ones()).sum();
        known as f32 / self.evidence.len() as f32
    }

    /// The fraction of the voxels whose centres lie within `radius_m` of `centre_ned`
    /// horizontally and `half_height_m` vertically that the map has not seen (voxels beyond the
    /// window count as unseen): the unknown space right next to the vehicle.
    pub fn unknown_fraction_near(
        &self,
        centre_ned: &Vector3<f32>,
        radius_m: f32,
        half_height_m: f32,
    ) -> f32 {
        let (mut known, mut all) = (0u32, 0u32);
        self.for_each_column_near(centre_ned, radius_m, half_height_m, |near| {
            all += near.heights;
            if let Some(column) = near.slot {
                known += self.bits_in_band(&self.known_bits, column, near.mask);
            }
        });
        match all {
            0 => 0.0,
            _ => 1.0 - known as f32 / all as f32,
        }
    }

    /// Moves the window so that `centre_ned` lies in its middle half, forgetting the voxels
    /// that leave it.
    pub fn recentre(&mut self, centre_ned: &Vector3<f32>) {
        let centre = self.index_of(centre_ned);
        for (axis, &middle) in centre.iter().enumerate() {
            let (dim, lo) = (self.dims[axis], self.origin[axis]);
            let offset = middle - lo;
            if offset >= dim / 4 && offset < dim - dim / 4 {
                continue;
            }
            let new_lo = middle - dim / 2;
            // World indices in the old window but not the new one: their slots are reused.
            let leaving = match new_lo > lo {
                true => lo..(new_lo.min(lo + dim)),
                false => (new_lo + dim).max(lo)..(lo + dim),
            };
            for k in leaving {
                self.clear_plane(axis, k.rem_euclid(dim) as usize);
            }
            let mut origin = self.origin;
            origin[axis] = new_lo;
            self.set_origin(origin);
        }
    }

    fn clear_plane(&mut self, axis: usize, ring: usize) {
        let [nx, ny, nz] = self.dims.map(|d| d as usize);
        let words = self.column_words;
        match axis {
            0 => {
                self.evidence[ring * ny * nz..(ring + 1) * ny * nz].fill(0);
                self.occupied_bits[ring * ny * words..(ring + 1) * ny * words].fill(0);
                self.known_bits[ring * ny * words..(ring + 1) * ny * words].fill(0);
            }
            1 => {
                for x in 0..nx {
                    let column = x * ny + ring;
                    self.evidence[column * nz..(column + 1) * nz].fill(0);
                    self.occupied_bits[column * words..(column + 1) * words].fill(0);
                    self.known_bits[column * words..(column + 1) * words].fill(0);
                }
            }
            _ => {
                let (word, bit) = (ring / 64, 1u64 << (ring % 64));
                for column in 0..nx * ny {
                    self.evidence[column * nz + ring] = 0;
                    self.occupied_bits[column * words + word] &= !bit;
                    self.known_bits[column * words + word] &= !bit;
                }
            }
        }
    }

    /// Marks the voxels holding `points` (NED) occupied, as one depth return in each would
    /// (hand-made maps for tests).
    #[cfg(test)]
    pub(crate) fn mark_occupied(&mut self, points: &[Vector3<f32>]) {
        for p in points {
            self.update(self.index_of(p), true);
        }
    }

    fn update(&mut self, k: [i32; 3], hit: bool) {
        if let Some(slot) = self.slot(k) {
            self.update_slot(slot, hit);
        }
    }

    /// [`VoxelMap::update`] of the voxel in `slot`.
    #[inline]
    fn update_slot(&mut self, slot: usize, hit: bool) {
        let before = self.evidence[slot];
        // Most of a frame's misses fall on voxels already as free as can be (every ray
        // crosses the space next to the camera): nothing to write.
        if before == 1 && !hit {
            return;
        }
        let base = if before == 0 { EVEN } else { before };
        let after = match hit {
            true => base.saturating_add(HIT),
            false => base.saturating_sub(MISS).max(1),
        };
        self.evidence[slot] = after;
        if before == 0 || (before > EVEN) != (after > EVEN) {
            self.mark_bits(slot, before, after);
        }
    }

    /// The column bits of the voxel in `slot` after its evidence went from `before` to
    /// `after`: seen now, and occupied when `after` is (rare: the division stays off the walk).
    #[cold]
    fn mark_bits(&mut self, slot: usize, before: u8, after: u8) {
        let nz = self.dims[2] as usize;
        let (column, z) = (slot / nz, slot % nz);
        let (word, bit) = (column * self.column_words + z / 64, 1 << (z % 64));
        self.known_bits[word] |= bit;
        if (before > EVEN) != (after > EVEN) {
            self.occupied_bits[word] ^= bit;
        }
    }

    /// Where world voxel `k` lies in the window and in the ring, for a walk to step from.
    fn cursor(&self, k: [i32; 3]) -> RingCursor {
        let offset: [i32; 3] = std::array::from_fn(|a| k[a].wrapping_sub(self.origin[a]));
        RingCursor {
            offset,
            ring: std::array::from_fn(|a| {
                (offset[a].wrapping_add(self.ring_origin[a])).rem_euclid(self.dims[a])
            }),
        }
    }

    /// The ring bits of the world heights `z` (voxel indices) the window holds, as a mask of
    /// one column's words.
    fn height_mask(&self, z: impl IntoIterator<Item = i32>) -> Vec<u64> {
        let mut mask = vec![0u64; self.column_words];
        for ring in z.into_iter().filter_map(|z| self.ring(2, z)) {
            mask[ring / 64] |= 1 << (ring % 64);
        }
        mask
    }

    /// Whether column `(x, y)` holds an occupied voxel at a height of `mask`.
    fn column_occupied(&self, x: i32, y: i32, mask: &[u64]) -> bool {
        self.column(x, y)
            .is_some_and(|column| self.any_in_band(&self.occupied_bits, column, mask))
    }

    /// Integrates one depth frame taken with the camera at `camera_to_world` (optical frame to
    /// NED): free along every ray, occupied where it returned. The window first re-centres on
    /// the camera.
    pub fn integrate(
        &mut self,
        depth: &DepthFrame,
        camera_to_world: &Isometry3<f32>,
    ) -> Result<(), PerceptionError> {
        self.integrate_with(depth, camera_to_world, Self::cast)
    }

    /// [`VoxelMap::integrate`] with `cast` walking each ray.
    fn integrate_with(
        &mut self,
        depth: &DepthFrame,
        camera_to_world: &Isometry3<f32>,
        mut cast: impl FnMut(&mut Self, &Vector3<f32>, &Vector3<f32>, bool),
    ) -> Result<(), PerceptionError> {
        if (depth.width(), depth.height()) != (self.rays.width(), self.rays.height()) {
            return Err(PerceptionError::FrameSize {
                what: "depth frame for the map",
                got_width: depth.width(),
                got_height: depth.height(),
                expected_width: self.rays.width(),
                expected_height: self.rays.height(),
            });
        }
        let origin = camera_to_world.translation.vector;
        self.recentre(&origin);
        let rotation = camera_to_world.rotation.to_rotation_matrix();
        let (width, stride) = (depth.width() as usize, self.config.ray_stride as usize);
        for i in 0..self.rays.rays().len() {
            if (i % width) % stride != 0 || (i / width) % stride != 0 {
                continue;
            }
            let ray = self.rays.rays()[i];
            let (hit, z) = (depth.hit[i], depth.metres[i]);
            let length = match hit {
                true => z,
                false if self.config.no_return_free_m > 0.0 => self.config.no_return_free_m,
                false => continue,
            };
            // The ray table's rays have z = 1, so depth z reaches `ray * z`.
            let end = origin + rotation * (ray * length);
            cast(self, &origin, &end, hit);
        }
        Ok(())
    }

    /// Walks the voxels from `from` to `to`: free on the way, the last occupied when `hit`.
    /// Free space stops one voxel edge short of a return: a ray meeting a wall at a slant
    /// crosses the wall's neighbouring voxels just before its end, and would erase them.
    fn cast(&mut self, from: &Vector3<f32>, to: &Vector3<f32>, hit: bool) {
        let end = self.index_of(to);
        let walk = VoxelWalk::new(from, &self.free_to(from, to, hit), self.config.resolution_m);
        let cursor = self.cursor(walk.current);
        self.miss_along(walk, cursor, end);
        self.update(end, hit);
    }

    /// Where a ray's free space ends: one voxel edge short of a return, at its end without one.
    fn free_to(&self, from: &Vector3<f32>, to: &Vector3<f32>, hit: bool) -> Vector3<f32> {
        let (r, length) = (self.config.resolution_m, (to - from).norm());
        match hit {
            true if length > r => from + (to - from) * (1.0 - r / length),
            true => *from,
            false => *to,
        }
    }

    /// A miss in every voxel of `walk` that the window holds, up to `end`.
    fn miss_along(&mut self, walk: VoxelWalk, cursor: RingCursor, end: [i32; 3]) {
        let Some(mut slots) = RingWalk::new(walk, &cursor, self.dims) else {
            // Not integrate's case (the window is centred on the camera): a start outside.
            return self.miss_voxel_by_voxel(walk, end);
        };
        // A walk steps one face at a time away from its start, so it can meet `end` only at
        // the step as many faces away.
        let meet = (0..3)
            .map(|a| walk.current[a].abs_diff(end[a]))
            .sum::<u32>();
        let end_offset: [i32; 3] = std::array::from_fn(|a| end[a].wrapping_sub(self.origin[a]));
        let mut i = 0;
        while let Some(slot) = slots.next_slot() {
            if i == meet && slots.offset == end_offset {
                break;
            }
            self.update_slot(slot, false);
            i += 1;
        }
    }

    /// [`VoxelMap::miss_along`] one voxel at a time, each looked up anew.
    fn miss_voxel_by_voxel(&mut self, walk: VoxelWalk, end: [i32; 3]) {
        for k in walk {
            if k == end {
                break;
            }
            self.update(k, false);
        }
    }

    /// The fraction of the voxels on the segment `from -> to` (NED metres) that are unknown,
    /// up to the first occupied one (what lies behind an obstacle does not matter here).
    pub fn unknown_along(&self, from: &Vector3<f32>, to: &Vector3<f32>) -> f32 {
        let (mut unknown, mut all) = (0u32, 0u32);
        for k in VoxelWalk::new(from, to, self.config.resolution_m) {
            match self.state(k) {
                VoxelState::Occupied => break,
                VoxelState::Unknown => unknown += 1,
                VoxelState::Free => {}
            }
            all += 1;
        }
        match all {
            0 => 0.0,
            _ => unknown as f32 / all as f32,
        }
    }

    /// Volumetric gain (after gbplanner's): the unknown voxels a camera at `camera_to_world`
    /// would see along `directions` (optical-frame rays), each followed to `range_m` or to the
    /// first occupied voxel, counting only voxels within `half_height_m` of the camera's
    /// height (the space the vehicle flies through, not the floor and ceiling's air).
    pub fn unknown_in_view(
        &self,
        camera_to_world: &Isometry3<f32>,
        directions: &[Vector3<f32>],
        range_m: f32,
        half_height_m: f32,
    ) -> u32 {
        let origin = camera_to_world.translation.vector;
        let r = self.config.resolution_m;
        let (top, bottom) = (
            ((origin.z - half_height_m) / r).floor() as i32,
            ((origin.z + half_height_m) / r).floor() as i32,
        );
        // The band as offsets in the window.
        let band = (top - self.origin[2])..=(bottom - self.origin[2]);
        let mut unknown = 0;
        for d in directions {
            let end = origin + camera_to_world.rotation * (d.normalize() * range_m);
            let walk = VoxelWalk::new(&origin, &end, r);
            let cursor = self.cursor(walk.current);
            let Some(mut slots) = RingWalk::new(walk, &cursor, self.dims) else {
                unknown += self.unknown_in_band_voxel_by_voxel(walk, top..=bottom);
                continue;
            };
            while let Some(slot) = slots.next_slot() {
                match self.evidence[slot] {
                    e if e > EVEN => break,
                    0 if band.contains(&slots.offset[2]) => unknown += 1,
                    _ => {}
                }
            }
            if slots.left_window {
                // Beyond the window every voxel is unknown; the walk goes on there.
                let mut rest = slots.walk;
                rest.current = std::array::from_fn(|a| self.origin[a] + slots.offset[a]);
                unknown += rest.filter(|k| (top..=bottom).contains(&k[2])).count() as u32;
            }
        }
        unknown
    }

    /// [`VoxelMap::unknown_in_view`]'s count along one walk, each voxel looked up anew.
    fn unknown_in_band_voxel_by_voxel(
        &self,
        walk: VoxelWalk,
        band: std::ops::RangeInclusive<i32>,
    ) -> u32 {
        let mut unknown = 0;
        for k in walk {
            match self.state(k) {
                VoxelState::Occupied => break,
                VoxelState::Unknown if band.contains(&k[2]) => unknown += 1,
                _ => {}
            }
        }
        unknown
    }

    /// The occupied voxels whose centres lie within `radius_m` of `centre_ned` horizontally
    /// and `half_height_m` vertically, as horizontal (north, east) offsets from it, metres: what
    /// a vehicle there could touch, at the map's resolution rather than the occupancy grid's.
    pub fn occupied_near(
        &self,
        centre_ned: &Vector3<f32>,
        radius_m: f32,
        half_height_m: f32,
    ) -> Vec<Vector2<f32>> {
        let mut occupied = Vec::new();
        self.for_each_column_near(centre_ned, radius_m, half_height_m, |near| {
            if near
                .slot
                .is_some_and(|column| self.any_in_band(&self.occupied_bits, column, near.mask))
            {
                occupied.push(near.offset);
            }
        });
        occupied
    }

    /// Calls `visit` for each world column whose centre lies within `radius_m` of `centre_ned`
    /// horizontally, with the mask (and the count) of the heights whose voxel centres lie
    /// within `half_height_m` of its height; columns beyond the window come with no slot.
    fn for_each_column_near(
        &self,
        centre_ned: &Vector3<f32>,
        radius_m: f32,
        half_height_m: f32,
        mut visit: impl FnMut(ColumnNear<'_>),
    ) {
        let r = self.config.resolution_m;
        let reach = Vector3::new(radius_m, radius_m, half_height_m);
        let (lo, hi) = (
            self.index_of(&(centre_ned - reach)),
            self.index_of(&(centre_ned + reach)),
        );
        let heights: Vec<i32> = (lo[2]..=hi[2])
            .filter(|&z| ((z as f32 + 0.5) * r - centre_ned.z).abs() <= half_height_m)
            .collect();
        let mask = self.height_mask(heights.iter().copied());
        for x in lo[0]..=hi[0] {
            for y in lo[1]..=hi[1] {
                let offset = Vector2::new(
                    (x as f32 + 0.5) * r - centre_ned.x,
                    (y as f32 + 0.5) * r - centre_ned.y,
                );
                if offset.norm() <= radius_m {
                    visit(ColumnNear {
                        slot: self.column(x, y),
                        offset,
                        mask: &mask,
                        heights: heights.len() as u32,
                    });
                }
            }
        }
    }

    /// Blocks each cell of `footprint` that holds an occupied voxel within `half_height_m` of
    /// `position_ned`'s height. Cells beyond the window stay as they are; unknown space never
    /// blocks (a planner may go there, and the navigator slows for what it has not seen).
    pub fn block_occupied(
        &self,
        footprint: &mut Footprint,
        position_ned: &Vector3<f32>,
        half_height_m: f32,
    ) {
        let r = self.config.resolution_m;
        let z_lo = self.index_of(&(position_ned - Vector3::new(0.0, 0.0, half_height_m)))[2];
        let z_hi = self.index_of(&(position_ned + Vector3::new(0.0, 0.0, half_height_m)))[2];
        let heights = self.height_mask(z_lo..=z_hi);
        for x in self.origin[0]..self.origin[0] + self.dims[0] {
            for y in self.origin[1]..self.origin[1] + self.dims[1] {
                if !self.column_occupied(x, y, &heights) {
                    continue;
                }
                let centre = Vector2::new((x as f32 + 0.5) * r, (y as f32 + 0.5) * r);
                if let Some(cell) = footprint.cell_of(centre) {
                    footprint.blocked[cell] = true;
                }
            }
        }
    }

    /// The window's horizontal extent (LOCAL_NED north, east): its lowest corner and its
    /// highest.
    pub fn window_ned_m(&self) -> (Vector2<f32>, Vector2<f32>) {
        let r = self.config.resolution_m;
        let low = Vector2::new(self.origin[0] as f32, self.origin[1] as f32) * r;
        (
            low,
            low + Vector2::new(self.dims[0] as f32, self.dims[1] as f32) * r,
        )
    }

    /// Cuts the 2-D occupancy grid from the map: a grid cell is occupied when a voxel in it,
    /// within the height band `[low, high]` (metres up from the vehicle), is occupied. The grid
    /// is in the yaw-only vehicle frame of a vehicle at `position_ned` heading `yaw_rad`; cells
    /// already marked in `grid` (the current frame's) stay marked.
    pub fn cut_occupancy(
        &self,
        position_ned: &Vector3<f32>,
        yaw_rad: f32,
        height_band_m: [f32; 2],
        grid: &mut OccupancyGrid,
    ) {
        let reach = grid_reach_m(grid);
        let occupied =
            |slot: usize, heights: &[u64]| self.any_in_band(&self.occupied_bits, slot, heights);
        self.for_each_column(
            position_ned,
            yaw_rad,
            height_band_m,
            reach,
            occupied,
            |column| {
                grid.mark_occupied(column.forward_m, column.right_m);
            },
        );
    }

    /// How much of each cell of an occupancy grid shaped like `grid` the map has seen: the
    /// fraction of its voxels within the height band that are free or occupied (0 where the
    /// map has seen nothing or its window does not reach), row-major as the grid. With the
    /// occupied cells this is the local map a learned policy reads (the paper's crop of the
    /// global map), where unknown space is what its camera may look at.
    pub fn cut_explored(
        &self,
        position_ned: &Vector3<f32>,
        yaw_rad: f32,
        height_band_m: [f32; 2],
        grid: &OccupancyGrid,
        explored: &mut [f32],
    ) {
        // Known voxels, then voxels in all, per cell.
        let mut counts = vec![[0u32; 2]; explored.len()];
        let lateral = grid.cells_lateral() as usize;
        // Every column counts: unseen ones hold unknown voxels.
        let every = |_: usize, _: &[u64]| true;
        let mut voxels_per_column = None;
        self.for_each_column(
            position_ned,
            yaw_rad,
            height_band_m,
            grid_reach_m(grid),
            every,
            |column| {
                if let Some((row, col)) = grid.cell_of(column.forward_m, column.right_m) {
                    let cell = row as usize * lateral + col as usize;
                    let known = self.bits_in_band(&self.known_bits, column.slot, column.heights);
                    // The same band in every column.
                    let voxels = *voxels_per_column.get_or_insert_with(|| {
                        column.heights.iter().map(|w| w.count_ones()).sum::<u32>()
                    });
                    counts[cell][0] += known;
                    counts[cell][1] += voxels;
                }
            },
        );
        for (value, [known, all]) in explored.iter_mut().zip(counts) {
            *value = if all == 0 {
                0.0
            } else {
                known as f32 / all as f32
            };
        }
    }

    /// Calls `visit` for each column of the window within `reach` metres (on each axis) of a
    /// vehicle at `position_ned` heading `yaw_rad` that `keep(slot, heights)` accepts, with its
    /// position in the vehicle's yaw-only frame and the mask of the heights in `height_band_m`
    /// (metres up from it). `keep` runs first, so most columns cost one mask test.
    fn for_each_column(
        &self,
        position_ned: &Vector3<f32>,
        yaw_rad: f32,
        height_band_m: [f32; 2],
        reach: f32,
        keep: impl Fn(usize, &[u64]) -> bool,
        mut visit: impl FnMut(ColumnInGrid<'_>),
    ) {
        let r = self.config.resolution_m;
        let lo = self.index_of(&(position_ned - Vector3::new(reach, reach, height_band_m[1])));
        let hi = self.index_of(&(position_ned + Vector3::new(reach, reach, -height_band_m[0])));
        // Only the window holds anything.
        let lo: [i32; 3] = std::array::from_fn(|a| lo[a].max(self.origin[a]));
        let hi: [i32; 3] = std::array::from_fn(|a| hi[a].min(self.origin[a] + self.dims[a] - 1));
        let (sin, cos) = yaw_rad.sin_cos();
        let heights = self.height_mask(lo[2]..=hi[2]);
        let ny = self.dims[1] as usize;
        // lo and hi lie in the window, so their rings exist; y's ring steps along with y.
        let (Some(ring_y_lo), true) = (self.ring(1, lo[1]), lo[0] <= hi[0]) else {
            return;
        };
        for x in lo[0]..=hi[0] {
            let Some(ring_x) = self.ring(0, x) else {
                continue;
            };
            let mut ring_y = ring_y_lo;
            for y in lo[1]..=hi[1] {
                let slot = ring_x * ny + ring_y;
                ring_y = if ring_y + 1 == ny { 0 } else { ring_y + 1 };
                if !keep(slot, &heights) {
                    continue;
                }
                let north = (x as f32 + 0.5) * r - position_ned.x;
                let east = (y as f32 + 0.5) * r - position_ned.y;
                // World -> yaw-only vehicle frame: the inverse yaw rotation.
                visit(ColumnInGrid {
                    slot,
                    heights: &heights,
                    forward_m: cos * north + sin * east,
                    right_m: -sin * north + cos * east,
                });
            }
        }
    }

    /// Set bits of `bits` (one of the per-voxel bitsets) in column `slot` within `heights`.
    fn bits_in_band(&self, bits: &[u64], slot: usize, heights: &[u64]) -> u32 {
        self.column_bits(bits, slot)
            .iter()
            .zip(heights)
            .map(|(w, m)| (w & m).count_ones())
            .sum()
    }

    /// Whether any bit of `bits` in column `slot` within `heights` is set (no popcount).
    fn any_in_band(&self, bits: &[u64], slot: usize, heights: &[u64]) -> bool {
        self.column_bits(bits, slot)
            .iter()
            .zip(heights)
            .any(|(w, m)| w & m != 0)
    }

    /// Column `slot`'s words of `bits`.
    fn column_bits<'b>(&self, bits: &'b [u64], slot: usize) -> &'b [u64] {
        &bits[slot * self.column_words..][..self.column_words]
    }
}

/// From a grid's centre (the vehicle) to its farthest corner.
fn grid_reach_m(grid: &OccupancyGrid) -> f32 {
    let half_x = grid.cells_forward() as f32 * grid.resolution_m() / 2.0;
    let half_y = grid.cells_lateral() as f32 * grid.resolution_m() / 2.0;
    (half_x * half_x + half_y * half_y).sqrt()
}

/// A column of the map as [`VoxelMap::for_each_column_near`] hands it over.
struct ColumnNear<'a> {
    /// Its slot, if the window holds it.
    slot: Option<usize>,
    /// Its centre from the query's centre (north, east), metres.
    offset: Vector2<f32>,
    /// The query's heights, and how many there are.
    mask: &'a [u64],
    heights: u32,
}

/// A column of the map as [`VoxelMap::for_each_column`] hands it over.
struct ColumnInGrid<'a> {
    slot: usize,
    heights: &'a [u64],
    forward_m: f32,
    right_m: f32,
}

/// A walk's start as the window sees it: its offset from the window's lowest corner (inside
/// when every axis is within the window's size) and its ring coordinates.
struct RingCursor {
    offset: [i32; 3],
    ring: [i32; 3],
}

/// A [`VoxelWalk`] through the window's ring buffer, voxel slot by voxel slot. A frame is
/// mostly this loop, so it keeps to what each step needs, in scalars that stay in registers:
/// the slot, moved by the step's stride (and back by the ring's size where the ring wraps),
/// and the offsets in the window, whose bounds it checks only on the axis stepped: a walk that
/// leaves the (convex) window never comes back into it.
struct RingWalk {
    walk: VoxelWalk,
    /// The offset in the window of the voxel [`RingWalk::next_slot`] gave last.
    offset: [i32; 3],
    dims: [i32; 3],
    slot: isize,
    /// Per axis: the slot's move for one step, the offset where the ring wraps, and the move
    /// back across the ring on the step onto it.
    moves: [(isize, i32, isize); 3],
    /// Whether [`RingWalk::next_slot`] has given the walk's first voxel.
    started: bool,
    /// Whether the walk ended by leaving the window, with `walk.left` voxels to go outside.
    left_window: bool,
}

impl RingWalk {
    /// The walk from `cursor`'s voxel, if the window holds it.
    fn new(walk: VoxelWalk, cursor: &RingCursor, dims: [i32; 3]) -> Option<Self> {
        if (0..3).any(|a| (cursor.offset[a] as u32) >= dims[a] as u32) {
            return None;
        }
        let stride = [dims[1] * dims[2], dims[2], 1];
        let moves = std::array::from_fn(|a| {
            let (s, ring, offset) = (walk.step[a], cursor.ring[a], cursor.offset[a]);
            let wrap_at = match s {
                1 => offset + (dims[a] - ring),
                _ => offset - ring - 1,
            };
            (
                (s * stride[a]) as isize,
                wrap_at,
                (s * dims[a] * stride[a]) as isize,
            )
        });
        let r = cursor.ring;
        Some(Self {
            walk,
            offset: cursor.offset,
            dims,
            slot: ((r[0] * dims[1] + r[1]) * dims[2] + r[2]) as isize,
            moves,
            started: false,
            left_window: false,
        })
    }

    /// The slot of the walk's next voxel, `None` once it has ended or left the window.
    /// Each axis has its own branch on named fields: indexed by the axis stepped, the walk's
    /// state left the registers and a frame took three times as long.
    #[inline]
    fn next_slot(&mut self) -> Option<usize> {
        if self.started {
            let w = &mut self.walk;
            let [tx, ty, tz] = w.next;
            let (axis, t, delta) = if tx < ty && tx < tz {
                (0, &mut w.next[0], w.delta[0])
            } else if ty <= tx && ty < tz {
                (1, &mut w.next[1], w.delta[1])
            } else {
                (2, &mut w.next[2], w.delta[2])
            };
            *t += delta;
            let (offset, dim, (step, wrap_at, back), s) = match axis {
                0 => (&mut self.offset[0], self.dims[0], self.moves[0], w.step[0]),
                1 => (&mut self.offset[1], self.dims[1], self.moves[1], w.step[1]),
                _ => (&mut self.offset[2], self.dims[2], self.moves[2], w.step[2]),
            };
            *offset = offset.wrapping_add(s);
            if *offset as u32 >= dim as u32 {
                self.left_window = true;
                return None;
            }
            self.slot += step - if *offset == wrap_at { back } else { 0 };
        }
        if self.walk.left == 0 {
            return None;
        }
        self.walk.left -= 1;
        self.started = true;
        Some(self.slot as usize)
    }
}

/// The voxels a segment passes through, in order (Amanatides & Woo's traversal).
#[derive(Clone, Copy)]
struct VoxelWalk {
    current: [i32; 3],
    step: [i32; 3],
    /// Ray parameter (0 at the start, 1 at the end) of the next boundary on each axis.
    next: [f32; 3],
    /// Ray parameter across one voxel on each axis.
    delta: [f32; 3],
    left: u32,
}

impl VoxelWalk {
    fn new(from: &Vector3<f32>, to: &Vector3<f32>, resolution: f32) -> Self {
        let a = from / resolution;
        let b = to / resolution;
        let current = [a.x.floor() as i32, a.y.floor() as i32, a.z.floor() as i32];
        let last = [b.x.floor() as i32, b.y.floor() as i32, b.z.floor() as i32];
        let d = b - a;
        let mut step = [0; 3];
        let mut next = [f32::INFINITY; 3];
        let mut delta = [f32::INFINITY; 3];
        for axis in 0..3 {
            if d[axis] > 0.0 {
                step[axis] = 1;
                delta[axis] = 1.0 / d[axis];
                next[axis] = ((current[axis] + 1) as f32 - a[axis]) * delta[axis];
            } else if d[axis] < 0.0 {
                step[axis] = -1;
                delta[axis] = -1.0 / d[axis];
                next[axis] = (a[axis] - current[axis] as f32) * delta[axis];
            }
        }
        let left = (0..3).map(|i| current[i].abs_diff(last[i])).sum::<u32>() + 1;
        Self {
            current,
            step,
            next,
            delta,
            // A NaN segment walks nowhere.
            left: if d.iter().all(|v| v.is_finite()) {
                left
            } else {
                0
            },
        }
    }
}

impl Iterator for VoxelWalk {
    type Item = [i32; 3];

    fn next(&mut self) -> Option<[i32; 3]> {
        if self.left == 0 {
            return None;
        }
        self.left -= 1;
        let here = self.current;
        let axis = match (
            self.next[0] < self.next[1],
            self.next[0] < self.next[2],
            self.next[1] < self.next[2],
        ) {
            (true, true, _) => 0,
            (false, _, true) => 1,
            _ => 2,
        };
        self.current[axis] += self.step[axis];
        self.next[axis] += self.delta[axis];
        Some(here)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Matrix3, Rotation3, Translation3, UnitQuaternion};
    use proptest::prelude::*;

    use crate::perception::occupancy::OccupancyConfig;

    const CAMERA: PinholeIntrinsics = crate::perception::camera_model::TEST_96X54;

    /// A camera at `at` (NED) looking north, level: optical x east, y down, z north.
    fn looking_north(at: Vector3<f32>) -> Isometry3<f32> {
        let r = Rotation3::from_matrix_unchecked(Matrix3::new(
            0.0, 0.0, 1.0, //
            1.0, 0.0, 0.0, //
            0.0, 1.0, 0.0,
        ));
        Isometry3::from_parts(
            Translation3::from(at),
            UnitQuaternion::from_rotation_matrix(&r),
        )
    }

    fn wall(metres: f32) -> DepthFrame {
        let mut frame = DepthFrame::new(96, 54, 0.4, 8.0);
        frame.metres.fill(metres);
        frame.hit.fill(true);
        frame
    }

    fn map() -> VoxelMap {
        VoxelMap::new(MapConfig::default(), &CAMERA).unwrap()
    }

    #[test]
    fn a_wall_is_occupied_the_space_before_it_free_and_behind_it_unknown() {
        let mut map = map();
        let pose = looking_north(Vector3::new(0.05, 0.05, -1.05));
        map.integrate(&wall(3.0), &pose).unwrap();
        let at = |north: f32| map.state_at(&Vector3::new(north, 0.05, -1.05));
        assert_eq!(at(1.0), VoxelState::Free);
        assert_eq!(at(2.5), VoxelState::Free);
        assert_eq!(at(3.06), VoxelState::Occupied);
        assert_eq!(at(3.5), VoxelState::Unknown);
        assert_eq!(at(-1.0), VoxelState::Unknown, "behind the camera");
        let counts = map.counts();
        assert!(
            counts.occupied > 100 && counts.free > 5 * counts.occupied,
            "{counts:?}"
        );
    }

    #[test]
    fn rays_through_a_voxel_seen_once_do_not_erase_a_surface_seen_often() {
        let mut map = map();
        let pose = looking_north(Vector3::new(0.05, 0.05, -1.05));
        for _ in 0..5 {
            map.integrate(&wall(3.0), &pose).unwrap();
        }
        map.integrate(&wall(5.0), &pose).unwrap();
        assert_eq!(
            map.state_at(&Vector3::new(3.06, 0.05, -1.05)),
            VoxelState::Occupied
        );
        for _ in 0..20 {
            map.integrate(&wall(5.0), &pose).unwrap();
        }
        assert_eq!(
            map.state_at(&Vector3::new(3.06, 0.05, -1.05)),
            VoxelState::Free,
            "a surface that moved away is cleared"
        );
    }

    #[test]
    fn the_window_scrolls_with_the_vehicle_and_forgets_what_it_leaves() {
        let mut map = map();
        map.integrate(&wall(3.0), &looking_north(Vector3::new(0.05, 0.05, -1.05)))
            .unwrap();
        let wall_voxel = Vector3::new(3.06, 0.05, -1.05);
        // 2 m on: still within the window's middle half, nothing forgotten.
        map.recentre(&Vector3::new(0.0, 2.0, -1.0));
        assert_eq!(map.state_at(&wall_voxel), VoxelState::Occupied);
        // 30 m east: the wall left the window.
        map.recentre(&Vector3::new(0.0, 30.0, -1.0));
        assert_eq!(map.state_at(&wall_voxel), VoxelState::Unknown);
        assert_eq!(map.counts(), MapCounts::default());
        // Back again: the slots it reused hold nothing stale.
        map.recentre(&Vector3::new(0.0, 0.0, -1.0));
        assert_eq!(map.counts(), MapCounts::default());
    }

    #[test]
    fn rays_from_outside_the_window_or_leaving_it_mark_what_a_voxel_by_voxel_walk_marks() {
        // The window spans -8..8 m north and east, -3..3 m down.
        let rays = [
            ([-12.0, 0.05, -1.05], [5.0, 0.35, -1.05], true),
            ([0.05, -10.0, -4.0], [1.0, 3.0, 0.5], false),
            ([0.05, 0.05, -1.05], [9.5, 6.0, -3.5], true),
        ];
        let mut fast = map();
        let mut reference = fast.clone();
        for (from, to, hit) in rays.map(|(a, b, hit)| (Vector3::from(a), Vector3::from(b), hit)) {
            fast.cast(&from, &to, hit);
            cast_voxel_by_voxel(&mut reference, &from, &to, hit);
            assert!(fast == reference, "the maps differ after {from} -> {to}");
        }
        let state = |p: [f32; 3]| fast.state_at(&Vector3::from(p));
        assert_eq!(state([-7.95, 0.1, -1.05]), VoxelState::Free);
        assert_eq!(state([5.0, 0.35, -1.05]), VoxelState::Occupied);
        assert_eq!(state([0.5, -7.0, -3.05]), VoxelState::Unknown);
        assert!(fast.counts().free > 250, "{:?}", fast.counts());
    }

    #[test]
    fn unknown_along_and_in_view_tell_seen_space_from_unseen() {
        let mut map = map();
        let pose = looking_north(Vector3::new(0.05, 0.05, -1.05));
        let ahead = Vector3::new(2.0, 0.05, -1.05);
        assert_eq!(map.unknown_along(&pose.translation.vector, &ahead), 1.0);
        map.integrate(&wall(3.0), &pose).unwrap();
        assert_eq!(map.unknown_along(&pose.translation.vector, &ahead), 0.0);
        let behind = Vector3::new(-2.0, 0.05, -1.05);
        // All but the camera's own voxel, which every ray crosses.
        assert!(map.unknown_along(&pose.translation.vector, &behind) > 0.9);
        let rays: Vec<Vector3<f32>> = (-2..=2)
            .flat_map(|i| (-1..=1).map(move |j| Vector3::new(i as f32 * 0.2, j as f32 * 0.2, 1.0)))
            .collect();
        let seen = map.unknown_in_view(&pose, &rays, 6.0, 2.0);
        let turned =
            pose * UnitQuaternion::from_axis_angle(&Vector3::y_axis(), std::f32::consts::PI);
        let unseen = map.unknown_in_view(&turned, &rays, 6.0, 2.0);
        assert_eq!(seen, 0, "the wall ends every ray inside seen space");
        assert!(unseen > 15 * 50, "{unseen}");
        // Looking straight up, only the band's 0.5 m of each ray counts.
        let up =
            pose * UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f32::consts::FRAC_PI_2);
        let above = map.unknown_in_view(&up, &rays, 6.0, 0.5);
        assert!(above < 15 * 7, "{above}");
    }

    #[test]
    fn the_occupancy_grid_cut_from_the_map_follows_the_vehicle_s_heading() {
        let mut map = map();
        map.integrate(&wall(3.0), &looking_north(Vector3::new(0.05, 0.05, -1.05)))
            .unwrap();
        let config = OccupancyConfig::default();
        let mut grid = OccupancyGrid::new(&config);
        // Facing east, the wall 3 m north is on the left.
        let position = Vector3::new(0.0, 0.0, -1.0);
        map.cut_occupancy(
            &position,
            std::f32::consts::FRAC_PI_2,
            config.height_band_m,
            &mut grid,
        );
        let nearest = grid.nearest_obstacle().unwrap();
        assert!(nearest.position_m.x.abs() < 0.3, "{nearest:?}");
        assert!((nearest.position_m.y + 3.1).abs() < 0.3, "{nearest:?}");
        // Out of the height band (the vehicle 3 m higher), the wall is not an obstacle.
        let mut high = OccupancyGrid::new(&config);
        map.cut_occupancy(
            &Vector3::new(0.0, 0.0, -4.0),
            0.0,
            config.height_band_m,
            &mut high,
        );
        assert!(high.nearest_obstacle().is_none());
    }

    #[test]
    fn the_explored_layer_is_the_seen_fraction_of_each_cell_in_front_of_the_wall_only() {
        let mut map = map();
        map.integrate(&wall(3.0), &looking_north(Vector3::new(0.05, 0.05, -1.05)))
            .unwrap();
        let config = OccupancyConfig::default();
        let grid = OccupancyGrid::new(&config);
        let mut explored = vec![f32::NAN; grid.hits().len()];
        let position = Vector3::new(0.0, 0.0, -1.0);
        map.cut_explored(&position, 0.0, config.height_band_m, &grid, &mut explored);
        let cell = |forward: f32, right: f32| {
            let (row, column) = grid.cell_of(forward, right).unwrap();
            (row * grid.cells_lateral() + column) as usize
        };
        let at = |forward: f32, right: f32| explored[cell(forward, right)];
        // From 1 m on, the frustum (58 deg vertically) spans the whole +-0.5 m band.
        assert!(at(1.0, 0.0) > 0.8 && at(2.5, 0.0) > 0.8);
        assert_eq!(at(-1.0, 0.0), 0.0, "behind the camera");
        assert_eq!(at(4.0, 0.0), 0.0, "behind the wall");
        assert_eq!(at(1.0, 3.0), 0.0, "outside the field of view");
        assert!(explored.iter().all(|e| (0.0..=1.0).contains(e)));
        // Facing east, what lies north is on the left.
        map.cut_explored(
            &position,
            std::f32::consts::FRAC_PI_2,
            config.height_band_m,
            &grid,
            &mut explored,
        );
        assert!(explored[cell(0.0, -2.5)] > 0.5 && explored[cell(2.5, 0.0)] == 0.0);
    }

    #[test]
    fn occupied_voxels_near_the_vehicle_are_listed_at_the_map_s_resolution() {
        let mut map = map();
        map.integrate(&wall(3.0), &looking_north(Vector3::new(0.05, 0.05, -1.05)))
            .unwrap();
        // The wall's face is at 3.0 m north; 0.4 m short of it, the wall is within 0.5 m.
        let near = map.occupied_near(&Vector3::new(2.6, 0.05, -1.05), 0.5, 0.5);
        assert!(!near.is_empty());
        for offset in &near {
            assert!(offset.norm() <= 0.5, "{offset:?}");
            assert!(
                offset.x > 0.35 && offset.x < 0.5,
                "north of the vehicle: {offset:?}"
            );
        }
        // 0.7 m short of it, or 3 m above it, nothing is.
        assert!(map
            .occupied_near(&Vector3::new(2.3, 0.05, -1.05), 0.5, 0.5)
            .is_empty());
        assert!(map
            .occupied_near(&Vector3::new(2.6, 0.05, -4.05), 0.5, 0.5)
            .is_empty());
    }

    #[test]
    fn the_column_bits_agree_with_the_voxels_after_frames_scrolling_and_clearing() {
        let mut map = map();
        let check = |map: &VoxelMap| {
            let [lo, dims] = [map.origin, map.dims];
            for band in [lo[2]..=lo[2] + dims[2] - 1, lo[2] + 20..=lo[2] + 31] {
                let mask = map.height_mask(band.clone());
                for x in lo[0]..lo[0] + dims[0] {
                    for y in lo[1]..lo[1] + dims[1] {
                        let voxels = band
                            .clone()
                            .any(|z| map.state([x, y, z]) == VoxelState::Occupied);
                        assert_eq!(map.column_occupied(x, y, &mask), voxels, "{x} {y} {band:?}");
                    }
                }
            }
        };
        // Walls seen from places along a path that scrolls the window on every axis, one of
        // them seen often and then cleared by rays passing through it.
        for (i, at) in [
            [0.05, 0.05, -1.05],
            [5.0, 3.0, -2.5],
            [9.0, -6.0, -0.5],
            [12.0, 1.0, 1.5],
        ]
        .into_iter()
        .enumerate()
        {
            let pose = looking_north(Vector3::from(at));
            map.integrate(&wall(2.0 + i as f32), &pose).unwrap();
            check(&map);
        }
        let pose = looking_north(Vector3::new(12.0, 1.0, 1.5));
        for _ in 0..20 {
            map.integrate(&wall(7.0), &pose).unwrap();
        }
        check(&map);
        map.clear(&Vector3::new(3.0, 3.0, 0.0));
        assert!(map.occupied_bits.iter().all(|&w| w == 0));
    }

    #[test]
    fn coverage_grows_with_what_is_seen_and_the_space_next_to_the_camera_becomes_known() {
        let mut map = map();
        let at = Vector3::new(0.05, 0.05, -1.05);
        assert_eq!(map.known_fraction(), 0.0);
        assert_eq!(map.unknown_fraction_near(&at, 1.0, 0.5), 1.0);
        map.integrate(&wall(3.0), &looking_north(at)).unwrap();
        let seen = map.known_fraction();
        assert!(seen > 0.0 && seen < 0.1, "{seen}");
        // Looking north, about a quarter of the disc round the camera lies in the frustum.
        let near = map.unknown_fraction_near(&at, 1.0, 0.5);
        assert!(near > 0.5 && near < 0.95, "{near}");
        // Turned round, the camera sees the space behind it too.
        let back = looking_north(at)
            * UnitQuaternion::from_axis_angle(&Vector3::y_axis(), std::f32::consts::PI);
        map.integrate(&wall(3.0), &back).unwrap();
        assert!(map.known_fraction() > 1.8 * seen);
        assert!(map.unknown_fraction_near(&at, 1.0, 0.5) < near - 0.2);
    }

    #[test]
    fn bad_settings_are_named() {
        let mut config = MapConfig {
            resolution_m: 0.0,
            ..MapConfig::default()
        };
        assert_eq!(config.validate().unwrap_err()[0].key, "resolution_m");
        config.resolution_m = 0.02;
        config.extent_m = [200.0, 200.0, 10.0];
        let err = config.validate().unwrap_err();
        assert_eq!(err[0].key, "extent_m", "{err}");
        assert!(err.to_string().contains("64 million"), "{err}");
        let frame = DepthFrame::new(10, 10, 0.4, 8.0);
        assert!(matches!(
            map().integrate(&frame, &Isometry3::identity()),
            Err(PerceptionError::FrameSize { got_width: 10, .. })
        ));
    }

    /// The cast as first written, each voxel looked up on its own (the reference the walk
    /// that keeps its place in the ring must agree with).
    fn cast_voxel_by_voxel(map: &mut VoxelMap, from: &Vector3<f32>, to: &Vector3<f32>, hit: bool) {
        let end = map.index_of(to);
        let free_to = map.free_to(from, to, hit);
        map.miss_voxel_by_voxel(VoxelWalk::new(from, &free_to, map.config.resolution_m), end);
        map.update(end, hit);
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(24))]
        #[test]
        fn the_ring_walk_leaves_the_map_a_voxel_by_voxel_walk_leaves(
            frames in prop::collection::vec(
                (
                    prop::array::uniform3(-9.0f32..9.0),
                    prop::array::uniform3(-3.2f32..3.2),
                    prop::collection::vec((0.3f32..9.0, prop::bool::weighted(0.8)), 96 * 54),
                ),
                1..4,
            ),
            no_return_free_m in prop::sample::select(vec![0.0f32, 2.5]),
        ) {
            // Small windows, so that rays leave them and poses scroll them on every axis.
            let config = MapConfig { extent_m: [6.0, 5.0, 3.0], no_return_free_m, ..MapConfig::default() };
            let mut fast = VoxelMap::new(config, &CAMERA).unwrap();
            let mut reference = fast.clone();
            for (at, angles, cells) in frames {
                let mut frame = DepthFrame::new(96, 54, 0.3, 9.0);
                for (i, (metres, hit)) in cells.into_iter().enumerate() {
                    frame.metres[i] = metres;
                    frame.hit[i] = hit;
                }
                let pose = Isometry3::from_parts(
                    Translation3::from(Vector3::from(at)),
                    UnitQuaternion::from_euler_angles(angles[0], angles[1], angles[2]),
                );
                fast.integrate(&frame, &pose).unwrap();
                reference.integrate_with(&frame, &pose, cast_voxel_by_voxel).unwrap();
                prop_assert!(fast == reference, "the maps differ after a frame from {:?}", at);
            }
        }

        #[test]
        fn the_volumetric_gain_counts_what_a_voxel_by_voxel_walk_counts(
            seen_from in prop::array::uniform3(-2.0f32..2.0),
            cells in prop::collection::vec((0.3f32..6.0, prop::bool::weighted(0.7)), 96 * 54),
            camera in prop::array::uniform3(-4.0f32..4.0),
            angles in prop::array::uniform3(-3.2f32..3.2),
            directions in prop::collection::vec(prop::array::uniform3(-1.0f32..1.0), 1..24),
            range_m in 0.5f32..9.0,
        ) {
            // A small window (6 x 5 x 3 m), so that gain rays leave it, some from outside it.
            let config = MapConfig { extent_m: [6.0, 5.0, 3.0], ..MapConfig::default() };
            let mut map = VoxelMap::new(config, &CAMERA).unwrap();
            let mut frame = DepthFrame::new(96, 54, 0.3, 9.0);
            for (i, (metres, hit)) in cells.into_iter().enumerate() {
                frame.metres[i] = metres;
                frame.hit[i] = hit;
            }
            map.integrate(&frame, &looking_north(Vector3::from(seen_from))).unwrap();
            let pose = Isometry3::from_parts(
                Translation3::from(Vector3::from(camera)),
                UnitQuaternion::from_euler_angles(angles[0], angles[1], angles[2]),
            );
            let directions: Vec<Vector3<f32>> = directions.into_iter().map(Vector3::from).collect();
            let fast = map.unknown_in_view(&pose, &directions, range_m, 1.0);
            let origin = pose.translation.vector;
            let band = ((origin.z - 1.0) / 0.1).floor() as i32..=((origin.z + 1.0) / 0.1).floor() as i32;
            let reference: u32 = directions
                .iter()
                .map(|d| {
                    let end = origin + pose.rotation * (d.normalize() * range_m);
                    map.unknown_in_band_voxel_by_voxel(VoxelWalk::new(&origin, &end, 0.1), band.clone())
                })
                .sum();
            prop_assert_eq!(fast, reference);
        }

        #[test]
        fn a_walk_steps_face_to_face_from_the_start_voxel_to_the_end_voxel(
            a in prop::array::uniform3(-5.0f32..5.0),
            b in prop::array::uniform3(-5.0f32..5.0),
        ) {
            let (a, b) = (Vector3::from(a), Vector3::from(b));
            let voxels: Vec<[i32; 3]> = VoxelWalk::new(&a, &b, 0.1).collect();
            let floor = |p: Vector3<f32>| [(p.x / 0.1).floor() as i32, (p.y / 0.1).floor() as i32, (p.z / 0.1).floor() as i32];
            prop_assert_eq!(voxels[0], floor(a));
            for pair in voxels.windows(2) {
                let steps: u32 = (0..3).map(|i| pair[0][i].abs_diff(pair[1][i])).sum();
                prop_assert_eq!(steps, 1);
            }
            // Rounding at a voxel corner may end one voxel short or beside it, never farther.
            let last = *voxels.last().unwrap();
            let off: u32 = (0..3).map(|i| last[i].abs_diff(floor(b)[i])).sum();
            prop_assert!(off <= 1, "{:?} vs {:?}", last, floor(b));
        }
    }
}
