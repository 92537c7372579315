//! The navigator: where the vehicle goes. [`PotentialField`] is the reactive one (goal seeking,
//! obstacle avoidance over the occupancy grid, braking, yaw toward the goal; see
//! [`super::reactive`] for the rules); a learned navigator implements [`Navigator`] too.

use nalgebra::{Vector2, Vector3};

use super::observation::Observation;
use super::planner::LocalPlanner;
use super::reactive::ReactiveConfig;
use super::safety::{contact_points, SafetyFilter, CONTACT_HALF_HEIGHT_M};
use crate::perception::frames::{vehicle_to_local_ned, wrap_angle};
use crate::perception::OccupancyGrid;

/// The vehicle's part of an action, in the yaw-only vehicle frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Motion {
    pub velocity_m_s: Vector3<f32>,
    pub yaw_rate_rad_s: f32,
}

/// Turns an observation into body velocity and yaw rate.
pub trait Navigator {
    /// The bearing (vehicle frame, positive right) the body will face this step before the
    /// gaze's offset: the goal's by default. Called before [`Navigator::navigate`] on the same
    /// observation, which may reuse what it computed.
    fn facing_rad(&mut self, obs: &Observation) -> f32 {
        let goal = obs.goal_in_vehicle_frame();
        goal.y.atan2(goal.x)
    }

    /// `heading_offset_rad`: how far from [`Navigator::facing_rad`] the gaze wants the body
    /// (positive right); the velocity does not depend on it.
    fn navigate(&mut self, obs: &Observation, heading_offset_rad: f32) -> Motion;

    /// Forgets any state carried between steps.
    fn reset(&mut self) {}
}

/// Head-on, one side must carry this much less obstacle weight (relative) to be "freer".
const SIDE_MARGIN: f32 = 0.2;

/// What a plan depends on besides the map: the vehicle's position and yaw and the goal.
type PlanKey = (Vector3<f32>, f32, Vector3<f32>);

/// The side of the goal direction on which an obstacle is being passed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Side {
    Left,
    Right,
}

/// The reactive navigator. Its only state is the side it last chose to pass an obstacle on,
/// kept while the obstacle is in the way so that noise in the grid cannot make it chatter left
/// and right in front of a wall; it can take over at any time.
#[derive(Debug, Clone)]
pub struct PotentialField {
    config: ReactiveConfig,
    passing_side: Option<Side>,
    /// The point headed for (vehicle frame) as `facing_rad` planned it, and the pose and goal
    /// it planned from, so that `navigate` on the same observation does not plan twice.
    planned: Option<(PlanKey, Vector2<f32>)>,
}

impl PotentialField {
    pub fn new(config: ReactiveConfig) -> Self {
        Self {
            config,
            passing_side: None,
            planned: None,
        }
    }

    /// Horizontal velocity: seeking `to_target` (the goal, or the planner's waypoint on the
    /// way there) plus avoidance, capped by braking and the cruise speed; the speed falls near
    /// the goal, `goal_distance` away.
    fn horizontal_velocity(
        &mut self,
        to_target: Vector2<f32>,
        goal_distance: f32,
        arrived: bool,
        grid: &OccupancyGrid,
        contacts: &[Vector2<f32>],
    ) -> Vector2<f32> {
        let c = self.config;
        let distance = to_target.norm();
        let goal_direction = if arrived || distance < 1e-6 {
            None
        } else {
            Some(to_target / distance)
        };
        let seek = goal_direction.map_or(Vector2::zeros(), |d| {
            d * c.cruise_speed_m_s.min(c.goal_gain_per_s * goal_distance)
        });

        let mut velocity = seek;
        if let Some((direction, weight, slide)) = self.repulsion(grid, goal_direction) {
            velocity += direction * (weight * c.repulsion_gain * c.cruise_speed_m_s);
            velocity += slide * (weight * c.tangential_gain * c.cruise_speed_m_s);
        }
        // Braking ahead and the contact guard all round (see `super::safety`).
        let velocity = SafetyFilter::new(c).filter(velocity, grid, contacts);
        let speed = velocity.norm();
        if speed > c.cruise_speed_m_s {
            velocity * (c.cruise_speed_m_s / speed)
        } else {
            velocity
        }
    }

    /// The push away from obstacles: (unit-or-shorter mean direction, largest weight, sliding
    /// term scaled by how much the push opposes the goal). `None` when nothing is in range.
    fn repulsion(
        &mut self,
        grid: &OccupancyGrid,
        goal_direction: Option<Vector2<f32>>,
    ) -> Option<(Vector2<f32>, f32, Vector2<f32>)> {
        let c = self.config;
        let span = c.influence_radius_m - c.safety_radius_m;
        let (mut sum, mut total, mut largest) = (Vector2::zeros(), 0.0f32, 0.0f32);
        // Obstacle weight on each side of the goal direction (positive = right of it).
        let (mut right, mut left) = (0.0f32, 0.0f32);
        for cell in grid.occupied_cells() {
            let distance = cell.norm();
            if distance >= c.influence_radius_m || distance < 1e-6 {
                continue;
            }
            let weight = ((c.influence_radius_m - distance) / span)
                .clamp(0.0, 1.0)
                .powi(2);
            let away = -cell / distance;
            let push = match goal_direction {
                // Beside the path: only the sideways part of the push.
                Some(goal)
                    if (goal.x * cell.y - goal.y * cell.x).abs() >= c.passage_half_width_m =>
                {
                    away - goal * away.dot(&goal)
                }
                _ => away,
            };
            sum += push * weight;
            total += weight;
            largest = largest.max(weight);
            if let Some(goal) = goal_direction {
                let side = goal.x * cell.y - goal.y * cell.x;
                if side > 0.0 {
                    right += weight;
                } else if side < 0.0 {
                    left += weight;
                }
            }
        }
        if total <= 0.0 {
            self.passing_side = None;
            return None;
        }
        let direction = sum / total;
        let slide = match goal_direction {
            Some(goal) if direction.dot(&goal) < 0.0 => {
                let norm = direction.norm();
                if norm < 1e-6 {
                    Vector2::zeros()
                } else {
                    // The direction along the obstacle that passes it on the goal's right.
                    let along = Vector2::new(-direction.y, direction.x) / norm;
                    let right_of_goal = Vector2::new(-goal.y, goal.x);
                    let along_right = if along.dot(&right_of_goal) >= 0.0 {
                        along
                    } else {
                        -along
                    };
                    // Prefer the side closer to the goal; head-on, the clearly freer side, else
                    // the side already chosen, else the right.
                    let toward_goal = along_right.dot(&goal);
                    let side = if toward_goal.abs() > 0.1 {
                        if toward_goal > 0.0 {
                            Side::Right
                        } else {
                            Side::Left
                        }
                    } else if right < left * (1.0 - SIDE_MARGIN) {
                        Side::Right
                    } else if left < right * (1.0 - SIDE_MARGIN) {
                        Side::Left
                    } else {
                        self.passing_side.unwrap_or(Side::Right)
                    };
                    self.passing_side = Some(side);
                    let along = if side == Side::Right {
                        along_right
                    } else {
                        -along_right
                    };
                    along * (-direction.dot(&goal) / norm)
                }
            }
            _ => {
                self.passing_side = None;
                Vector2::zeros()
            }
        };
        Some((direction, largest, slide))
    }
}

impl PotentialField {
    /// Where the vehicle heads this step (vehicle frame): the planner's waypoint, else the goal.
    fn target(&mut self, obs: &Observation) -> Vector2<f32> {
        let key = (obs.state.position_ned_m, obs.state.yaw_rad, obs.goal_ned_m);
        if let Some((planned_for, target)) = self.planned {
            if planned_for == key {
                return target;
            }
        }
        let goal = obs.goal_in_vehicle_frame().xy();
        let target = self.waypoint(obs).unwrap_or(goal);
        self.planned = Some((key, target));
        target
    }

    /// The planner's waypoint in the vehicle frame, with the map on and a lookahead set.
    fn waypoint(&self, obs: &Observation) -> Option<Vector2<f32>> {
        let map = obs.map.as_ref()?;
        if self.config.plan_lookahead_m <= 0.0 {
            return None;
        }
        let planner = LocalPlanner {
            lookahead_m: self.config.plan_lookahead_m,
            clearance_m: self.config.plan_clearance_m,
            half_height_m: CONTACT_HALF_HEIGHT_M,
        };
        let plan = planner.plan(map, &obs.state.position_ned_m, &obs.goal_ned_m)?;
        let offset = plan.waypoint - obs.state.position_ned_m.xy();
        let world_to_vehicle = vehicle_to_local_ned(obs.state.yaw_rad).inverse();
        Some((world_to_vehicle * Vector3::new(offset.x, offset.y, 0.0)).xy())
    }
}

impl Navigator for PotentialField {
    fn reset(&mut self) {
        self.passing_side = None;
        self.planned = None;
    }

    fn facing_rad(&mut self, obs: &Observation) -> f32 {
        let target = self.target(obs);
        target.y.atan2(target.x)
    }

    fn navigate(&mut self, obs: &Observation, heading_offset_rad: f32) -> Motion {
        let c = self.config;
        let to_goal = obs.goal_in_vehicle_frame();
        let arrived = to_goal.norm() <= c.arrival_radius_m;
        let contacts = contact_points(obs, c.safety_radius_m);
        let to_target = self.target(obs);
        self.planned = None; // the next step plans afresh, whatever it observes
        let horizontal = self.horizontal_velocity(
            to_target,
            to_goal.xy().norm(),
            arrived,
            &obs.occupancy,
            &contacts,
        );
        let vertical = if arrived {
            0.0
        } else {
            (c.vertical_gain_per_s * to_goal.z)
                .clamp(-c.max_vertical_speed_m_s, c.max_vertical_speed_m_s)
        };
        // The body faces where the vehicle is headed: the goal, or the waypoint on the way.
        let goal_far_enough_to_face = to_goal.x.hypot(to_goal.y) > c.arrival_radius_m;
        let yaw_rate = if goal_far_enough_to_face && to_target.norm() > 1e-3 {
            c.yaw_gain_per_s * wrap_angle(to_target.y.atan2(to_target.x) + heading_offset_rad)
        } else {
            0.0
        };
        Motion {
            velocity_m_s: Vector3::new(horizontal.x, horizontal.y, vertical),
            yaw_rate_rad_s: yaw_rate,
        }
    }
}
