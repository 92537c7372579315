//! The safety filter: what a commanded horizontal velocity may not do near obstacles. The
//! reactive navigator ends every step with it; the learned policy's velocity passes through it
//! too (`[policy] safety_filter`), as a runtime shield: a network that has not learnt a
//! manoeuvre well still cannot fly into what the map or the grid holds.
//!
//! Two rules, both removing only the part of the velocity that approaches an obstacle, so that
//! sliding along a wall survives:
//! - **braking**: the speed of approach to the nearest obstacle within `braking_half_angle_deg`
//!   of the travel direction is capped, from the cruise speed at `slow_down_distance_m` to 0 at
//!   `stop_distance_m`;
//! - **contact guard**: no approach at all to anything within `safety_radius_m`, whatever its
//!   bearing (the braking cone looks ahead only, and a vehicle cutting a door's corner meets
//!   the jamb beside it).

use nalgebra::{Vector2, Vector3};

use super::action::Action;
use super::observation::Observation;
use super::reactive::ReactiveConfig;
use crate::perception::frames::vehicle_to_local_ned;
use crate::perception::OccupancyGrid;

/// Passes per rule: removing one approach can point the velocity at the next obstacle.
const PASSES: usize = 3;

/// Obstacles this far above or below the vehicle's centre can touch it (the occupancy grid's
/// default height band).
pub(super) const CONTACT_HALF_HEIGHT_M: f32 = 0.5;

/// Braking and the contact guard with the reactive policy's distances.
#[derive(Debug, Clone, Copy)]
pub struct SafetyFilter {
    config: ReactiveConfig,
}

impl SafetyFilter {
    pub fn new(config: ReactiveConfig) -> Self {
        Self { config }
    }

    /// `action` with the approaches the rules forbid removed from its horizontal velocity, the
    /// obstacles taken from `obs` (see [`contact_points`]); the rest of the action as it was.
    pub fn shield(&self, mut action: Action, obs: &Observation) -> Action {
        let contacts = contact_points(obs, self.config.safety_radius_m);
        let v = &mut action.velocity_m_s;
        let horizontal = self.filter(v.xy(), &obs.occupancy, &contacts);
        (v.x, v.y) = (horizontal.x, horizontal.y);
        action
    }

    /// `velocity` with the approaches removed: braking toward `grid`'s obstacles, the guard
    /// against `contacts` (obstacle points within the safety radius, vehicle frame).
    pub fn filter(
        &self,
        mut velocity: Vector2<f32>,
        grid: &OccupancyGrid,
        contacts: &[Vector2<f32>],
    ) -> Vector2<f32> {
        let c = self.config;
        let half_width = c.braking_half_angle_deg.to_radians();
        for _ in 0..PASSES {
            if velocity.norm() < 1e-6 {
                return Vector2::zeros();
            }
            let heading = velocity.y.atan2(velocity.x);
            let Some(obstacle) = grid.nearest_obstacle_towards(heading, half_width) else {
                break;
            };
            let room = (obstacle.distance_m - c.stop_distance_m)
                / (c.slow_down_distance_m - c.stop_distance_m);
            let cap = c.cruise_speed_m_s * room.clamp(0.0, 1.0);
            let toward = if obstacle.distance_m > 1e-6 {
                obstacle.position_m / obstacle.distance_m
            } else {
                velocity.normalize()
            };
            let approach = velocity.dot(&toward);
            if approach <= cap {
                break;
            }
            velocity -= toward * (approach - cap);
        }
        for _ in 0..PASSES {
            let mut pushed = false;
            for &point in contacts {
                let distance = point.norm();
                if distance < 1e-6 {
                    continue;
                }
                let toward = point / distance;
                let approach = velocity.dot(&toward);
                if approach > 0.0 {
                    velocity -= toward * approach;
                    pushed = true;
                }
            }
            if !pushed {
                break;
            }
        }
        velocity
    }
}

/// What lies within `radius_m` of the vehicle (yaw-only vehicle frame): the map's occupied
/// voxels where there is a map (0.1 m: a 0.25 m grid cell's centre may lie a cell's half
/// diagonal from the surface, too coarse to both pass a door and keep off its jambs), else the
/// grid's occupied cells.
pub(super) fn contact_points(obs: &Observation, radius_m: f32) -> Vec<Vector2<f32>> {
    match &obs.map {
        Some(map) => {
            let world_to_vehicle = vehicle_to_local_ned(obs.state.yaw_rad).inverse();
            map.occupied_near(&obs.state.position_ned_m, radius_m, CONTACT_HALF_HEIGHT_M)
                .into_iter()
                .map(|ne| (world_to_vehicle * Vector3::new(ne.x, ne.y, 0.0)).xy())
                .collect()
        }
        None => obs
            .occupancy
            .occupied_cells()
            .filter(|cell| cell.norm() < radius_m)
            .collect(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::perception::OccupancyConfig;

    fn grid_with(cells: &[[f32; 2]]) -> OccupancyGrid {
        let mut grid = OccupancyGrid::new(&OccupancyConfig::default());
        for &[x, y] in cells {
            for _ in 0..2 {
                grid.insert(x, y);
            }
        }
        grid
    }

    /// A post `x` metres ahead, 0.4 m wide.
    fn post_ahead(x: f32) -> OccupancyGrid {
        let cells: Vec<[f32; 2]> = (0..=4).map(|i| [x, -0.2 + 0.1 * i as f32]).collect();
        grid_with(&cells)
    }

    fn filter() -> SafetyFilter {
        SafetyFilter::new(ReactiveConfig::default())
    }

    #[test]
    fn braking_caps_the_approach_by_the_distance_and_keeps_the_slide() {
        let c = ReactiveConfig::default();
        // Inside the stop distance: no speed toward the post is left (the grid's 0.25 m cells
        // tilt the direction of approach a little, so a little slide may go too).
        let near = post_ahead(c.stop_distance_m * 0.5);
        let v = filter().filter(Vector2::new(1.5, 0.4), &near, &[]);
        assert!(v.x < 0.05 && v.norm() < 0.2, "{v:?}");
        // Halfway between the stop and slow-down distances: about half the cruise speed.
        let mid = (c.stop_distance_m + c.slow_down_distance_m) / 2.0;
        let v = filter().filter(Vector2::new(1.5, 0.0), &post_ahead(mid), &[]);
        assert!(v.x > 0.0 && v.x <= c.cruise_speed_m_s * 0.6, "{v:?}");
        // Flying away from the post is not braked, nor is anything in a free grid.
        let away = Vector2::new(-1.0, 0.3);
        assert_eq!(filter().filter(away, &near, &[]), away);
        let free = grid_with(&[]);
        assert_eq!(
            filter().filter(Vector2::new(1.5, 0.2), &free, &[]),
            Vector2::new(1.5, 0.2)
        );
    }

    #[test]
    fn the_contact_guard_removes_any_approach_to_what_is_within_the_radius() {
        let free = grid_with(&[]);
        // A jamb 0.4 m to the right, outside the braking cone: forward survives, right does not.
        let jamb = [Vector2::new(0.0, 0.4)];
        let v = filter().filter(Vector2::new(0.8, 0.6), &free, &jamb);
        assert!((v.x - 0.8).abs() < 1e-6 && v.y.abs() < 1e-6, "{v:?}");
        // Boxed in on every side: nothing is left.
        let around: Vec<Vector2<f32>> = (0..8)
            .map(|k| {
                let a = k as f32 * std::f32::consts::FRAC_PI_4;
                Vector2::new(a.cos(), a.sin()) * 0.4
            })
            .collect();
        let v = filter().filter(Vector2::new(0.7, -0.9), &free, &around);
        assert!(v.norm() < 0.01, "{v:?}");
    }
}
