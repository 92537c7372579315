//! An ego-centric 2-D occupancy grid in the yaw-only vehicle frame, built from one depth frame.
//!
//! Convention: x forward, y right (FRD, as PX4's body frame), both horizontal; the vehicle (the
//! body origin) is at the centre of the grid; bearings are `atan2(y, x)`, 0 straight ahead and
//! positive to the right. Cell `(row, column)`: `row` counts along x from the rear edge,
//! `column` along y from the left edge.
//!
//! Each depth cell with a return is back-projected, carried camera -> gimbal (servo angles) ->
//! body -> vehicle (roll and pitch removed) with nalgebra, kept if its height relative to the
//! vehicle lies in the configured band (so the floor and the ceiling are not obstacles), and
//! counted in its grid cell. A cell is occupied once it has `min_hits` points, which rejects the
//! odd stray return. The grid is rebuilt from every frame, and an [`ObstacleMemory`] then puts
//! back the cells found occupied in the last `memory_frames` frames, carried through the
//! vehicle's motion in a world-aligned grid: an active camera may look away from what lies
//! ahead without the policy forgetting it (0 frames, the default: memoryless, only what the
//! camera sees now).

use nalgebra::{Point3, Vector2};
use serde::{Deserialize, Serialize};

use super::camera_model::{PinholeIntrinsics, RayTable};
use super::depth::DepthFrame;
use super::frames::{wrap_angle, BodyTilt, CameraAngles, MountConfig};
use super::PerceptionError;
use crate::bus::{Checker, ConfigIssues, Validate};

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct OccupancyConfig {
    /// Cells along x (forward) and y (right); the grid spans `cells * resolution_m` metres.
    pub cells_forward: u32,
    pub cells_lateral: u32,
    pub resolution_m: f32,
    /// Heights (metres, up positive, relative to the body origin) that count as obstacles: `[low, high]`.
    pub height_band_m: [f32; 2],
    /// Points needed before a cell counts as occupied.
    pub min_hits: u16,
    /// Frames for which a cell seen occupied stays in the grid after the camera looked away.
    pub memory_frames: u32,
}

impl Default for OccupancyConfig {
    /// 64 x 64 cells of 0.25 m: 8 m to each side, the depth observation's default maximum range.
    fn default() -> Self {
        Self {
            cells_forward: 64,
            cells_lateral: 64,
            resolution_m: 0.25,
            height_band_m: [-0.5, 0.5],
            min_hits: 2,
            // Memoryless: with 20 frames (2 s) the reactive policy flew the sim's corridor
            // slower and stalled in its warehouse (the remembered cells crowd its potential
            // field); a policy that plans around a map would want it on.
            memory_frames: 0,
        }
    }
}

impl Validate for OccupancyConfig {
    fn check(&self, check: &mut Checker<'_>) {
        check.range("cells_forward", self.cells_forward, 1, 1024);
        check.range("cells_lateral", self.cells_lateral, 1, 1024);
        check.positive("resolution_m", self.resolution_m, 5.0);
        let [low, high] = self.height_band_m;
        check.range("height_band_m[0]", low, -10.0, 10.0);
        check.above(
            "height_band_m[1]",
            high,
            Some("height_band_m[0]"),
            low,
            10.0,
        );
        check.expect(
            self.memory_frames <= 600,
            "memory_frames",
            self.memory_frames,
            "an integer in [0, 600] (0: memoryless)",
        );
        check.range("min_hits", self.min_hits, 1, u16::MAX);
    }
}

/// An occupied cell as seen from the vehicle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Obstacle {
    /// Cell centre in the vehicle frame (x forward, y right), metres.
    pub position_m: Vector2<f32>,
    /// Distance from the vehicle to the cell centre, metres.
    pub distance_m: f32,
    /// `atan2(y, x)`: 0 straight ahead, positive to the right, radians.
    pub bearing_rad: f32,
}

impl Obstacle {
    fn at(position_m: Vector2<f32>) -> Self {
        Self {
            position_m,
            distance_m: position_m.norm(),
            bearing_rad: position_m.y.atan2(position_m.x),
        }
    }
}

/// Hit counts per cell, row-major (`row * cells_lateral + column`).
#[derive(Debug, Clone, PartialEq)]
pub struct OccupancyGrid {
    cells_forward: u32,
    cells_lateral: u32,
    resolution_m: f32,
    min_hits: u16,
    hits: Vec<u16>,
}

impl OccupancyGrid {
    pub fn new(config: &OccupancyConfig) -> Self {
        Self {
            cells_forward: config.cells_forward,
            cells_lateral: config.cells_lateral,
            resolution_m: config.resolution_m,
            min_hits: config.min_hits,
            hits: vec![0; config.cells_forward as usize * config.cells_lateral as usize],
        }
    }

    pub fn cells_forward(&self) -> u32 {
        self.cells_forward
    }

    pub fn cells_lateral(&self) -> u32 {
        self.cells_lateral
    }

    pub fn resolution_m(&self) -> f32 {
        self.resolution_m
    }

    /// Raw hit counts, row-major (for a learned policy's input).
    pub fn hits(&self) -> &[u16] {
        &self.hits
    }

    pub fn clear(&mut self) {
        self.hits.fill(0);
    }

    /// The cell holding vehicle-frame point `(x, y)`, if inside the grid.
    pub fn cell_of(&self, x: f32, y: f32) -> Option<(u32, u32)> {
        let row = x / self.resolution_m + self.cells_forward as f32 / 2.0;
        let column = y / self.resolution_m + self.cells_lateral as f32 / 2.0;
        let inside = row >= 0.0
            && row < self.cells_forward as f32
            && column >= 0.0
            && column < self.cells_lateral as f32;
        // Inside, truncation is the floor (and no library call: this runs for every depth
        // pixel); NaN is outside.
        inside.then_some((row as u32, column as u32))
    }

    /// Centre of a cell in the vehicle frame.
    pub fn cell_centre(&self, row: u32, column: u32) -> Vector2<f32> {
        Vector2::new(
            (row as f32 + 0.5 - self.cells_forward as f32 / 2.0) * self.resolution_m,
            (column as f32 + 0.5 - self.cells_lateral as f32 / 2.0) * self.resolution_m,
        )
    }

    /// The hit count of the cell holding `(x, y)`, if inside the grid.
    fn hits_at(&mut self, x: f32, y: f32) -> Option<&mut u16> {
        let (row, column) = self.cell_of(x, y)?;
        Some(&mut self.hits[(row * self.cells_lateral + column) as usize])
    }

    /// Marks the cell holding `(x, y)` occupied (at least `min_hits`); false outside the grid.
    pub fn mark_occupied(&mut self, x: f32, y: f32) -> bool {
        let min_hits = self.min_hits;
        self.hits_at(x, y)
            .map(|hits| *hits = (*hits).max(min_hits))
            .is_some()
    }

    /// Counts one point; returns false (and ignores it) outside the grid or for NaN.
    pub fn insert(&mut self, x: f32, y: f32) -> bool {
        self.hits_at(x, y)
            .map(|hits| *hits = hits.saturating_add(1))
            .is_some()
    }

    pub fn hit_count(&self, row: u32, column: u32) -> u16 {
        if row < self.cells_forward && column < self.cells_lateral {
            self.hits[(row * self.cells_lateral + column) as usize]
        } else {
            0
        }
    }

    /// Whether each cell is occupied, row-major.
    pub fn occupied_flags(&self) -> impl Iterator<Item = bool> + '_ {
        self.hits.iter().map(|&hits| hits >= self.min_hits)
    }

    /// Centres of the occupied cells.
    pub fn occupied_cells(&self) -> impl Iterator<Item = Vector2<f32>> + '_ {
        let lateral = self.cells_lateral as usize;
        self.occupied_flags()
            .enumerate()
            .filter(|&(_, occupied)| occupied)
            .map(move |(index, _)| {
                self.cell_centre((index / lateral) as u32, (index % lateral) as u32)
            })
    }

    /// The nearest occupied cell, if any.
    pub fn nearest_obstacle(&self) -> Option<Obstacle> {
        // The bearing (an atan2) only for the nearest: the training env asks every step.
        self.occupied_cells()
            .map(|cell| (cell.norm(), cell))
            .min_by(|a, b| a.0.total_cmp(&b.0))
            .map(|(_, cell)| Obstacle::at(cell))
    }

    /// The nearest occupied cell whose bearing is within `half_width_rad` of `direction_rad`.
    /// Cells within one resolution of the vehicle count in every direction.
    pub fn nearest_obstacle_towards(
        &self,
        direction_rad: f32,
        half_width_rad: f32,
    ) -> Option<Obstacle> {
        self.occupied_cells()
            .map(Obstacle::at)
            .filter(|o| {
                o.distance_m <= self.resolution_m
                    || wrap_angle(o.bearing_rad - direction_rad).abs() <= half_width_rad
            })
            .min_by(|a, b| a.distance_m.total_cmp(&b.distance_m))
    }
}

/// Builds [`OccupancyGrid`]s from depth frames; the per-cell rays are computed once.
#[derive(Debug, Clone)]
pub struct OccupancyBuilder {
    config: OccupancyConfig,
    mount: MountConfig,
    rays: RayTable,
}

impl OccupancyBuilder {
    /// `depth` are the depth camera's intrinsics at the depth frame's resolution.
    pub fn new(
        config: OccupancyConfig,
        mount: MountConfig,
        depth: &PinholeIntrinsics,
    ) -> Result<Self, ConfigIssues> {
        config.validate()?;
        mount.validate_at("mount")?;
        Ok(Self {
            config,
            mount,
            rays: RayTable::new(depth),
        })
    }

    /// A grid of the configured size, to be reused for every call to [`Self::build`].
    pub fn new_grid(&self) -> OccupancyGrid {
        OccupancyGrid::new(&self.config)
    }

    /// Rebuilds `grid` from `depth` with the camera at `camera` (servo feedback at the frame's
    /// time) and the body at `tilt` (no allocation).
    pub fn build(
        &self,
        depth: &DepthFrame,
        camera: CameraAngles,
        tilt: BodyTilt,
        grid: &mut OccupancyGrid,
    ) -> Result<(), PerceptionError> {
        if (depth.width(), depth.height()) != (self.rays.width(), self.rays.height()) {
            return Err(PerceptionError::FrameSize {
                what: "depth frame for the occupancy grid",
                got_width: depth.width(),
                got_height: depth.height(),
                expected_width: self.rays.width(),
                expected_height: self.rays.height(),
            });
        }
        let expected = self.new_grid_len();
        if grid.hits.len() != expected {
            return Err(PerceptionError::BufferLength {
                what: "occupancy grid",
                got: grid.hits.len(),
                expected,
            });
        }
        let [low, high] = self.config.height_band_m;
        let camera_to_vehicle = self.mount.camera_to_vehicle(camera, tilt);
        // As a matrix: a quaternion would rotate each of the frame's points with twice the
        // arithmetic.
        let (rotation, translation) = (
            camera_to_vehicle.rotation.to_rotation_matrix(),
            camera_to_vehicle.translation,
        );
        grid.clear();
        for ((ray, &z), _) in self
            .rays
            .rays()
            .iter()
            .zip(&depth.metres)
            .zip(&depth.hit)
            .filter(|(_, &hit)| hit)
        {
            let point = translation * (rotation * Point3::from(ray * z));
            let height = -point.z;
            if (low..=high).contains(&height) {
                grid.insert(point.x, point.y);
            }
        }
        Ok(())
    }

    fn new_grid_len(&self) -> usize {
        self.config.cells_forward as usize * self.config.cells_lateral as usize
    }
}

/// Occupied cells of recent frames in a world-aligned (north, east) grid of the occupancy grid's
/// resolution, each with the frame it was last seen in.
#[derive(Debug, Clone, Default)]
pub struct ObstacleMemory {
    frames: u32,
    frame: u64,
    cells: std::collections::HashMap<(i32, i32), u64>,
}

impl ObstacleMemory {
    pub fn new(frames: u32) -> Self {
        Self {
            frames,
            ..Self::default()
        }
    }

    /// Remembers `grid`'s occupied cells (the vehicle at `position_ned` with `yaw_rad`), forgets
    /// cells older than the memory, and marks the remembered ones occupied in `grid`.
    pub fn update(&mut self, grid: &mut OccupancyGrid, position_ned: Vector2<f32>, yaw_rad: f32) {
        if self.frames == 0 {
            return;
        }
        self.frame += 1;
        let resolution = grid.resolution_m();
        let (sin, cos) = yaw_rad.sin_cos();
        let to_world = |v: Vector2<f32>| {
            position_ned + Vector2::new(cos * v.x - sin * v.y, sin * v.x + cos * v.y)
        };
        let frame = self.frame;
        for centre in grid.occupied_cells() {
            let w = to_world(centre) / resolution;
            self.cells
                .insert((w.x.floor() as i32, w.y.floor() as i32), frame);
        }
        let oldest = frame.saturating_sub(u64::from(self.frames));
        self.cells.retain(|_, seen| *seen > oldest);
        for (&(north, east), &seen) in &self.cells {
            if seen == frame {
                continue;
            }
            let world = Vector2::new(north as f32 + 0.5, east as f32 + 0.5) * resolution;
            let d = world - position_ned;
            // World -> vehicle: the inverse yaw rotation.
            grid.mark_occupied(cos * d.x + sin * d.y, -sin * d.x + cos * d.y);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f32::consts::FRAC_PI_2;

    const NO_OFFSET: MountConfig = MountConfig {
        pivot_in_body_m: [0.0; 3],
        camera_from_pivot_m: [0.0; 3],
    };
    const CAMERA: PinholeIntrinsics = crate::perception::camera_model::TEST_96X54;

    fn wall(metres: f32) -> DepthFrame {
        let mut frame = DepthFrame::new(96, 54, 0.4, 8.0);
        frame.metres.fill(metres);
        frame.hit.fill(true);
        frame
    }

    fn build(
        frame: &DepthFrame,
        config: OccupancyConfig,
        camera: CameraAngles,
        tilt: BodyTilt,
    ) -> OccupancyGrid {
        let builder = OccupancyBuilder::new(config, NO_OFFSET, &CAMERA).unwrap();
        let mut grid = builder.new_grid();
        builder.build(frame, camera, tilt, &mut grid).unwrap();
        grid
    }

    #[test]
    fn one_return_lands_in_the_hand_computed_cell() {
        // A 3x1 camera with fx = 1, cx = 1: pixel 2 looks along (1, 0, 1) in the optical frame, so
        // at z = 2 the point is (2, 2, 0) in the vehicle frame: cell (floor(2 / 0.25 + 32), same) = (40, 40).
        let camera = PinholeIntrinsics {
            width: 3,
            height: 1,
            fx: 1.0,
            fy: 1.0,
            cx: 1.0,
            cy: 0.0,
        };
        let config = OccupancyConfig {
            min_hits: 1,
            ..OccupancyConfig::default()
        };
        let builder = OccupancyBuilder::new(config, NO_OFFSET, &camera).unwrap();
        let mut frame = DepthFrame::new(3, 1, 0.4, 8.0);
        frame.metres = vec![2.0; 3];
        frame.hit = vec![false, false, true];
        let mut grid = builder.new_grid();
        builder
            .build(
                &frame,
                CameraAngles::CENTRED,
                BodyTilt::default(),
                &mut grid,
            )
            .unwrap();
        assert_eq!(grid.hits().iter().map(|&h| h as u32).sum::<u32>(), 1);
        assert_eq!(grid.hit_count(40, 40), 1);
        let nearest = grid.nearest_obstacle().unwrap();
        assert_eq!(nearest.position_m, Vector2::new(2.125, 2.125));
        assert!((nearest.bearing_rad - 45f32.to_radians()).abs() < 1e-6);
        assert!((nearest.distance_m - 2.125 * 2f32.sqrt()).abs() < 1e-5);
    }

    #[test]
    fn a_wall_ahead_is_the_nearest_obstacle_straight_ahead() {
        let grid = build(
            &wall(2.1),
            OccupancyConfig::default(),
            CameraAngles::CENTRED,
            BodyTilt::default(),
        );
        let nearest = grid.nearest_obstacle().unwrap();
        // The wall's plane x = 2.1 falls in the cell row centred at x = 2.125.
        assert_eq!(nearest.position_m.x, 2.125);
        assert!(nearest.bearing_rad.abs() < 0.1, "{nearest:?}");
        assert!(
            grid.nearest_obstacle_towards(FRAC_PI_2, 0.5).is_none(),
            "nothing to the right"
        );
        assert!(grid.nearest_obstacle_towards(0.0, 0.5).is_some());
    }

    #[test]
    fn panning_right_puts_the_wall_on_the_right() {
        let grid = build(
            &wall(2.1),
            OccupancyConfig::default(),
            CameraAngles {
                pitch_rad: 0.0,
                yaw_rad: FRAC_PI_2,
            },
            BodyTilt::default(),
        );
        let nearest = grid.nearest_obstacle().unwrap();
        assert_eq!(nearest.position_m.y, 2.125);
        assert!((nearest.bearing_rad - FRAC_PI_2).abs() < 0.1, "{nearest:?}");
    }

    #[test]
    fn the_height_band_filters_the_floor() {
        // Camera tilted straight down over a floor 1.5 m below: every point is at height -1.5.
        let down = CameraAngles {
            pitch_rad: -FRAC_PI_2,
            yaw_rad: 0.0,
        };
        let floor = wall(1.5);
        assert_eq!(
            build(
                &floor,
                OccupancyConfig::default(),
                down,
                BodyTilt::default()
            )
            .occupied_cells()
            .count(),
            0
        );
        let low_band = OccupancyConfig {
            height_band_m: [-2.0, 0.5],
            ..OccupancyConfig::default()
        };
        assert!(
            build(&floor, low_band, down, BodyTilt::default())
                .occupied_cells()
                .count()
                > 10
        );
    }

    #[test]
    fn body_pitch_is_compensated() {
        // Nose 30 degrees down with the camera tilted 30 degrees up: the wall is level ahead again.
        let grid = build(
            &wall(2.1),
            OccupancyConfig::default(),
            CameraAngles {
                pitch_rad: 30f32.to_radians(),
                yaw_rad: 0.0,
            },
            BodyTilt {
                roll_rad: 0.0,
                pitch_rad: -30f32.to_radians(),
            },
        );
        assert_eq!(grid.nearest_obstacle().unwrap().position_m.x, 2.125);
    }

    #[test]
    fn min_hits_rejects_single_returns_and_far_points_are_ignored() {
        let mut grid = OccupancyGrid::new(&OccupancyConfig::default());
        assert!(grid.insert(1.0, 1.0));
        assert!(
            grid.nearest_obstacle().is_none(),
            "one hit is below min_hits = 2"
        );
        assert!(grid.insert(1.1, 1.1));
        assert!(grid.nearest_obstacle().is_some());
        assert!(
            !grid.insert(8.0, 0.0),
            "8 m is outside a grid of +-8 m (half-open)"
        );
        assert!(!grid.insert(f32::NAN, 0.0));
        assert!(grid.insert(-7.9, -7.9));
        assert_eq!(grid.cell_of(-7.9, -7.9), Some((0, 0)));
    }

    #[test]
    fn wrong_sizes_and_bad_config_are_errors() {
        let builder =
            OccupancyBuilder::new(OccupancyConfig::default(), NO_OFFSET, &CAMERA).unwrap();
        let mut grid = builder.new_grid();
        let small = DepthFrame::new(10, 10, 0.4, 8.0);
        assert!(builder
            .build(
                &small,
                CameraAngles::CENTRED,
                BodyTilt::default(),
                &mut grid
            )
            .is_err());
        let bad = OccupancyConfig {
            height_band_m: [0.5, -0.5],
            ..OccupancyConfig::default()
        };
        let err = bad.validate().unwrap_err();
        assert_eq!(err[0].key, "height_band_m[1]");
        assert!(
            err[0].allowed.contains("height_band_m[0] = 0.5"),
            "{}",
            err[0].allowed
        );
    }

    #[test]
    fn remembered_obstacles_follow_the_vehicle_and_fade_out() {
        let config = OccupancyConfig::default();
        let mut memory = ObstacleMemory::new(3);
        let mut grid = OccupancyGrid::new(&config);
        // A pole 3 m ahead of a vehicle at the origin facing north.
        grid.insert(3.0, 0.0);
        grid.insert(3.0, 0.0);
        memory.update(&mut grid, Vector2::zeros(), 0.0);
        let occupied = |grid: &OccupancyGrid| grid.occupied_cells().collect::<Vec<_>>();
        assert_eq!(occupied(&grid).len(), 1);
        // The camera looks away (an empty frame) while the vehicle moves 1 m north and turns to
        // face east: the pole, 2 m north of it, is now on its left, at (0, -2).
        grid.clear();
        memory.update(
            &mut grid,
            Vector2::new(1.0, 0.0),
            std::f32::consts::FRAC_PI_2,
        );
        let cells = occupied(&grid);
        assert_eq!(cells.len(), 1, "{cells:?}");
        assert!(
            (cells[0] - Vector2::new(0.0, -2.0)).norm() < config.resolution_m,
            "{cells:?}"
        );
        // Not seen again: gone after 3 frames.
        for _ in 0..2 {
            grid.clear();
            memory.update(
                &mut grid,
                Vector2::new(1.0, 0.0),
                std::f32::consts::FRAC_PI_2,
            );
        }
        assert!(occupied(&grid).is_empty());
        // Memoryless: nothing is put back.
        let mut none = ObstacleMemory::new(0);
        grid.insert(3.0, 0.0);
        grid.insert(3.0, 0.0);
        none.update(&mut grid, Vector2::zeros(), 0.0);
        grid.clear();
        none.update(&mut grid, Vector2::zeros(), 0.0);
        assert!(occupied(&grid).is_empty());
    }
}
