//! The reactive policy: the baseline the learned policy must beat and the fallback the supervisor
//! switches to when it cannot be trusted.
//!
//! All in the yaw-only vehicle frame (x forward, y right, z down):
//! - goal seeking: head for the goal at the cruise speed, slowing in proportion near it;
//! - obstacle avoidance, a potential field over the occupancy grid: each occupied cell inside the
//!   influence radius pushes away with a weight growing quadratically from 0 at the influence
//!   radius to 1 at the safety radius. The push is the weighted mean direction times the largest
//!   weight, so a wall of many cells pushes no harder than a pole at the same distance. When the
//!   push opposes the goal (a wall ahead) a tangential term slides along the obstacle, towards
//!   the goal's side or, head-on, the freer side, which breaks the potential field's dead lock;
//! - braking: the speed of approach to the nearest obstacle in the direction of travel is capped,
//!   falling to 0 at the stop distance, so the vehicle never drives into what it sees while it
//!   may still slide along it;
//! - yaw toward the goal; the camera at the heatmap's weighted centre (active) or forward (static).
//!   The active camera keeps an inhibition of return in the world frame, as human gaze does:
//!   heatmap cells whose world direction lies near one of the last aims are discounted, so the
//!   camera moves on to salient regions it has not looked at instead of tracking one object.
//!   When what is salient has been looked at already, or lies beyond the gimbal's reach, the
//!   camera makes an exploratory saccade to the level direction in its range it has looked at
//!   least recently. Without it GazeLNN's lean toward one side of the image walks the camera
//!   to that side's limit, where it stays.

use std::collections::VecDeque;

use nalgebra::{Vector2, Vector3};
use serde::{Deserialize, Serialize};

use super::action::{Action, ActionLimits};
use super::observation::Observation;
use super::Policy;
use crate::perception::frames::{gimbal_rotation, optical_to_gimbal, vehicle_to_local_ned};
use crate::perception::{
    check_positive, check_range, CameraAngles, ConfigValueError, OccupancyGrid,
};

/// Where the camera looks.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CameraMode {
    /// Forward-facing, pitch = yaw = 0: the paper's baseline.
    Static,
    /// Aimed at where GazeLNN predicts a human would look.
    Active,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ReactiveConfig {
    /// Horizontal speed far from the goal and from obstacles.
    pub cruise_speed_m_s: f32,
    /// Horizontal speed near the goal is `goal_gain_per_s * distance` (up to the cruise speed).
    pub goal_gain_per_s: f32,
    /// Within this 3-D distance of the goal the policy holds.
    pub arrival_radius_m: f32,
    pub vertical_gain_per_s: f32,
    pub max_vertical_speed_m_s: f32,
    /// Obstacles farther than this do not push.
    pub influence_radius_m: f32,
    /// Obstacles at or inside this distance push with full weight.
    pub safety_radius_m: f32,
    /// Obstacles farther than this from the line toward the goal are beside the path (a door's
    /// jambs, a corridor's walls): they push only sideways, centring the vehicle, and never
    /// back. Without it a door narrower than twice the influence radius repels the vehicle.
    pub passage_half_width_m: f32,
    /// Repulsion at full weight, as a multiple of the cruise speed.
    pub repulsion_gain: f32,
    /// Sliding along an obstacle at full weight, as a multiple of the cruise speed.
    pub tangential_gain: f32,
    /// Approach speed falls linearly from the cruise speed at `slow_down_distance_m` to 0 at `stop_distance_m`,
    /// measured to the nearest obstacle within `braking_half_angle_deg` of the direction of travel.
    pub slow_down_distance_m: f32,
    pub stop_distance_m: f32,
    pub braking_half_angle_deg: f32,
    /// Yaw rate per radian of bearing error to the goal.
    pub yaw_gain_per_s: f32,
    /// Heatmap cells below this fraction of the peak do not pull the camera (keeps it on the
    /// strongest region rather than on the mean of diffuse mass).
    pub heatmap_peak_fraction: f32,
    /// Angular radius (Gaussian sigma) around each recent aim within which heatmap cells are
    /// discounted; 0 turns the inhibition of return off.
    pub inhibition_of_return_deg: f32,
    /// How many recent aims (policy steps) the inhibition of return remembers.
    pub inhibition_memory_steps: u32,
    /// Explore when less than this share of the heatmap's salience survives the inhibition of
    /// return, or when the salient region is out of the gimbal's reach and the nearest reachable
    /// aim is as little novel; 0 turns exploration off.
    pub explore_below_novelty: f32,
}

impl Default for ReactiveConfig {
    fn default() -> Self {
        Self {
            cruise_speed_m_s: 1.0,
            goal_gain_per_s: 0.5,
            arrival_radius_m: 0.3,
            vertical_gain_per_s: 0.5,
            max_vertical_speed_m_s: 0.5,
            influence_radius_m: 2.5,
            safety_radius_m: 0.6,
            passage_half_width_m: 0.5,
            repulsion_gain: 1.5,
            tangential_gain: 0.8,
            slow_down_distance_m: 3.0,
            stop_distance_m: 0.8,
            braking_half_angle_deg: 30.0,
            yaw_gain_per_s: 1.0,
            heatmap_peak_fraction: 0.5,
            inhibition_of_return_deg: 10.0,
            inhibition_memory_steps: 20,
            explore_below_novelty: 0.3,
        }
    }
}

impl ReactiveConfig {
    pub fn validate(&self) -> Result<(), ConfigValueError> {
        check_positive("cruise_speed_m_s", self.cruise_speed_m_s, 20.0)?;
        check_positive("goal_gain_per_s", self.goal_gain_per_s, 10.0)?;
        check_positive("arrival_radius_m", self.arrival_radius_m, 10.0)?;
        check_positive("vertical_gain_per_s", self.vertical_gain_per_s, 10.0)?;
        check_positive("max_vertical_speed_m_s", self.max_vertical_speed_m_s, 10.0)?;
        check_positive("safety_radius_m", self.safety_radius_m, 10.0)?;
        if !(self.influence_radius_m.is_finite()
            && self.influence_radius_m > self.safety_radius_m
            && self.influence_radius_m <= 20.0)
        {
            return Err(ConfigValueError::new(
                "influence_radius_m",
                self.influence_radius_m,
                format!(
                    "a finite number in (safety_radius_m = {}, 20]",
                    self.safety_radius_m
                ),
            ));
        }
        check_positive("passage_half_width_m", self.passage_half_width_m, 10.0)?;
        check_range("repulsion_gain", self.repulsion_gain, 0.0, 10.0)?;
        check_range("tangential_gain", self.tangential_gain, 0.0, 10.0)?;
        check_range("stop_distance_m", self.stop_distance_m, 0.0, 20.0)?;
        if !(self.slow_down_distance_m.is_finite()
            && self.slow_down_distance_m > self.stop_distance_m
            && self.slow_down_distance_m <= 50.0)
        {
            return Err(ConfigValueError::new(
                "slow_down_distance_m",
                self.slow_down_distance_m,
                format!(
                    "a finite number in (stop_distance_m = {}, 50]",
                    self.stop_distance_m
                ),
            ));
        }
        check_positive("braking_half_angle_deg", self.braking_half_angle_deg, 90.0)?;
        check_range("yaw_gain_per_s", self.yaw_gain_per_s, 0.0, 10.0)?;
        check_range(
            "heatmap_peak_fraction",
            self.heatmap_peak_fraction,
            0.0,
            0.99,
        )?;
        check_range(
            "inhibition_of_return_deg",
            self.inhibition_of_return_deg,
            0.0,
            90.0,
        )?;
        check_range(
            "inhibition_memory_steps",
            self.inhibition_memory_steps as f32,
            0.0,
            600.0,
        )?;
        check_range(
            "explore_below_novelty",
            self.explore_below_novelty,
            0.0,
            1.0,
        )
    }
}

/// Braking passes per step (see `horizontal_velocity`).
const BRAKING_PASSES: usize = 3;

/// Head-on, one side must carry this much less obstacle weight (relative) to be "freer".
const SIDE_MARGIN: f32 = 0.2;

/// The side of the goal direction on which an obstacle is being passed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Side {
    Left,
    Right,
}

/// See the module docs. Its only state is the side it last chose to pass an obstacle on, kept
/// while the obstacle is in the way so that noise in the grid cannot make it chatter left and
/// right in front of a wall; it can take over at any time.
#[derive(Debug, Clone)]
pub struct ReactivePolicy {
    config: ReactiveConfig,
    limits: ActionLimits,
    camera_mode: CameraMode,
    passing_side: Option<Side>,
    /// Unit directions (NED, world-aligned) of the last aims, newest last.
    recent_aims: VecDeque<Vector3<f32>>,
    /// An exploratory saccade under way: its target (vehicle frame) and the steps left before
    /// it is given up. Saccades are ballistic: the heatmaps of a camera in motion do not
    /// redirect them.
    saccade: Option<(CameraAngles, u32)>,
}

impl ReactivePolicy {
    /// `limits` bound the camera aim to the gimbal's range (the shaper clamps the rest).
    pub fn new(
        config: ReactiveConfig,
        limits: ActionLimits,
        camera_mode: CameraMode,
    ) -> Result<Self, ConfigValueError> {
        config.validate()?;
        limits.validate().map_err(|e| e.within("limits"))?;
        Ok(Self {
            config,
            limits,
            camera_mode,
            passing_side: None,
            recent_aims: VecDeque::new(),
            saccade: None,
        })
    }

    pub fn camera_mode(&self) -> CameraMode {
        self.camera_mode
    }

    /// Horizontal velocity: goal seeking plus avoidance, capped by braking and the cruise speed.
    fn horizontal_velocity(
        &mut self,
        to_goal: Vector2<f32>,
        arrived: bool,
        grid: &OccupancyGrid,
    ) -> Vector2<f32> {
        let c = self.config;
        let distance = to_goal.norm();
        let goal_direction = if arrived || distance < 1e-6 {
            None
        } else {
            Some(to_goal / distance)
        };
        let seek = goal_direction.map_or(Vector2::zeros(), |d| {
            d * c.cruise_speed_m_s.min(c.goal_gain_per_s * distance)
        });

        let mut velocity = seek;
        if let Some((direction, weight, slide)) = self.repulsion(grid, goal_direction) {
            velocity += direction * (weight * c.repulsion_gain * c.cruise_speed_m_s);
            velocity += slide * (weight * c.tangential_gain * c.cruise_speed_m_s);
        }
        // Braking: the speed of approach to the nearest obstacle ahead is capped by its distance.
        // Only that component is removed, so sliding along a wall survives. A few passes, since
        // removing one approach can point the velocity at the next obstacle.
        let half_width = c.braking_half_angle_deg.to_radians();
        for _ in 0..BRAKING_PASSES {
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

    /// How much of a cell pointing along `direction` (unit, world frame) survives the
    /// inhibition of return: 1 far from every recent aim, near 0 on one.
    fn not_yet_attended(&self, direction: &Vector3<f32>) -> f32 {
        let sigma = self.config.inhibition_of_return_deg.to_radians();
        if sigma <= 0.0 {
            return 1.0;
        }
        let nearest = self.angle_to_recent_aims(direction);
        if nearest.is_finite() {
            1.0 - (-0.5 * (nearest / sigma).powi(2)).exp()
        } else {
            1.0
        }
    }

    /// The angle (radians) from `direction` (unit, world frame) to the nearest recent aim;
    /// infinite when there is none.
    fn angle_to_recent_aims(&self, direction: &Vector3<f32>) -> f32 {
        self.recent_aims
            .iter()
            .map(|aim| aim.dot(direction).clamp(-1.0, 1.0).acos())
            .fold(f32::INFINITY, f32::min)
    }

    fn remember_aim(&mut self, direction: Vector3<f32>) {
        let memory = self.config.inhibition_memory_steps as usize;
        if memory == 0 {
            return;
        }
        while self.recent_aims.len() >= memory {
            self.recent_aims.pop_front();
        }
        self.recent_aims.push_back(direction);
    }

    /// Camera angles that put the weighted centre of the heatmap's strong, not yet attended
    /// cells on the optical axis, within the gimbal limits; an exploratory saccade when that
    /// would look at nothing new (see the module docs); the current angles when the heatmap is
    /// empty.
    fn aim_camera(&mut self, obs: &Observation) -> CameraAngles {
        let width = obs.depth.width() as usize;
        let peak = obs
            .heatmap
            .iter()
            .copied()
            .filter(|v| v.is_finite())
            .fold(0.0f32, f32::max);
        let fallback = self.limits.clamp_camera(obs.camera).0;
        if let Some((target, steps_left)) = self.saccade.take() {
            let arrived = (target.yaw_rad - obs.camera.yaw_rad).abs() <= SACCADE_ARRIVED_RAD
                && (target.pitch_rad - obs.camera.pitch_rad).abs() <= SACCADE_ARRIVED_RAD;
            if !arrived && steps_left > 0 {
                self.saccade = Some((target, steps_left - 1));
                return target;
            }
        }
        if peak <= 0.0 || width == 0 {
            return fallback;
        }
        let threshold = self.config.heatmap_peak_fraction * peak;
        // Optical ray -> vehicle (yaw-only) frame -> world-aligned NED.
        let camera_to_vehicle = gimbal_rotation(obs.camera) * optical_to_gimbal();
        let to_world = vehicle_to_local_ned(obs.state.yaw_rad) * camera_to_vehicle;
        let (mut raw_total, mut total, mut su, mut sv) = (0.0f64, 0.0f64, 0.0f64, 0.0f64);
        for (index, &value) in obs.heatmap.iter().enumerate() {
            // Weights relative to the threshold, so cells just above it barely count.
            if value.is_finite() && value > threshold {
                let (u, v) = ((index % width) as f32, (index / width) as f32);
                let seen = match self.recent_aims.is_empty() {
                    true => 1.0,
                    false => {
                        self.not_yet_attended(&(to_world * obs.intrinsics.ray(u, v)).normalize())
                    }
                };
                let weight = f64::from(value - threshold);
                raw_total += weight;
                total += weight * f64::from(seen);
                su += weight * f64::from(seen) * f64::from(u);
                sv += weight * f64::from(seen) * f64::from(v);
            }
        }
        let explore_below = f64::from(self.config.explore_below_novelty);
        let salient_aim = match total > 1e-9 {
            true => {
                let ray = obs.intrinsics.ray((su / total) as f32, (sv / total) as f32);
                CameraAngles::pointing_along(&(camera_to_vehicle * ray))
            }
            false => None,
        };
        let aim = match salient_aim {
            Some(target) if total >= explore_below * raw_total => {
                let (aimed, pitch_clamped, yaw_clamped) = self.limits.clamp_camera(target);
                let out_of_reach = (pitch_clamped || yaw_clamped)
                    && self.not_yet_attended(&world_axis(aimed, obs.state.yaw_rad))
                        < explore_below as f32;
                match out_of_reach {
                    true => self.explore(obs.state.yaw_rad, fallback),
                    false => aimed,
                }
            }
            _ if explore_below > 0.0 => self.explore(obs.state.yaw_rad, fallback),
            _ => return fallback,
        };
        self.remember_aim(world_axis(aim, obs.state.yaw_rad));
        aim
    }

    /// Launches an exploratory saccade to the least attended aim.
    fn explore(&mut self, yaw: f32, current: CameraAngles) -> CameraAngles {
        let target = self.least_attended_aim(yaw, current);
        self.saccade = Some((target, SACCADE_MAX_STEPS));
        target
    }

    /// The level aim within the yaw limits whose direction is farthest from every remembered
    /// aim (the one looked along least recently); ties go to the aim nearest `current`.
    fn least_attended_aim(&self, yaw: f32, current: CameraAngles) -> CameraAngles {
        let limit = self.limits.camera_yaw_limit_deg.to_radians();
        let mut best: Option<(f32, CameraAngles)> = None;
        for i in 0..=EXPLORE_CANDIDATES {
            let aim = CameraAngles {
                pitch_rad: 0.0,
                yaw_rad: -limit + 2.0 * limit * i as f32 / EXPLORE_CANDIDATES as f32,
            };
            let distance = self.angle_to_recent_aims(&world_axis(aim, yaw));
            let better = match best {
                None => true,
                Some((d, b)) => {
                    distance > d + 1e-4
                        || (distance >= d - 1e-4
                            && (aim.yaw_rad - current.yaw_rad).abs()
                                < (b.yaw_rad - current.yaw_rad).abs())
                }
            };
            if better {
                best = Some((distance, aim));
            }
        }
        best.map_or(current, |(_, aim)| aim)
    }
}

/// The optical axis (unit, world-aligned NED) of the camera at `angles` on a vehicle at `yaw`.
fn world_axis(angles: CameraAngles, yaw: f32) -> Vector3<f32> {
    (vehicle_to_local_ned(yaw) * gimbal_rotation(angles) * optical_to_gimbal() * Vector3::z())
        .normalize()
}

/// A saccade has arrived when the gimbal reads within this of its target on both axes.
const SACCADE_ARRIVED_RAD: f32 = 0.05;

/// Policy steps a saccade may take before it is given up (a gimbal that cannot get there).
const SACCADE_MAX_STEPS: u32 = 10;

/// Level aims tried by an exploratory saccade, spread evenly over the yaw range (+1).
const EXPLORE_CANDIDATES: usize = 12;

impl Policy for ReactivePolicy {
    fn reset(&mut self) {
        self.passing_side = None;
        self.recent_aims.clear();
        self.saccade = None;
    }

    fn act(&mut self, obs: &Observation) -> Action {
        let c = self.config;
        let to_goal = obs.goal_in_vehicle_frame();
        let arrived = to_goal.norm() <= c.arrival_radius_m;
        let horizontal =
            self.horizontal_velocity(Vector2::new(to_goal.x, to_goal.y), arrived, &obs.occupancy);
        let vertical = if arrived {
            0.0
        } else {
            (c.vertical_gain_per_s * to_goal.z)
                .clamp(-c.max_vertical_speed_m_s, c.max_vertical_speed_m_s)
        };
        let goal_far_enough_to_face = to_goal.x.hypot(to_goal.y) > c.arrival_radius_m;
        let yaw_rate = if goal_far_enough_to_face {
            c.yaw_gain_per_s * to_goal.y.atan2(to_goal.x)
        } else {
            0.0
        };
        let camera = match self.camera_mode {
            CameraMode::Static => CameraAngles::CENTRED,
            CameraMode::Active => self.aim_camera(obs),
        };
        Action {
            velocity_m_s: Vector3::new(horizontal.x, horizontal.y, vertical),
            yaw_rate_rad_s: yaw_rate,
            camera,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::perception::{BodyTilt, DepthFrame, OccupancyConfig, PinholeIntrinsics};
    use crate::policy::observation::RobotState;
    use std::f32::consts::FRAC_PI_2;

    const CAMERA: PinholeIntrinsics = PinholeIntrinsics {
        width: 96,
        height: 54,
        fx: 48.0,
        fy: 48.0,
        cx: 47.5,
        cy: 26.5,
    };

    fn observation(goal_ned: [f32; 3], yaw: f32) -> Observation {
        Observation {
            depth: DepthFrame::new(96, 54, 0.4, 8.0),
            heatmap: vec![0.0; 96 * 54],
            occupancy: OccupancyGrid::new(&OccupancyConfig::default()),
            state: RobotState {
                yaw_rad: yaw,
                tilt: BodyTilt::default(),
                ..RobotState::default()
            },
            goal_ned_m: Vector3::from(goal_ned),
            camera: CameraAngles::CENTRED,
            intrinsics: CAMERA,
        }
    }

    /// Marks the cells covering the vehicle-frame segment from `a` to `b` as occupied.
    fn add_wall(obs: &mut Observation, a: [f32; 2], b: [f32; 2]) {
        for step in 0..=200 {
            let t = step as f32 / 200.0;
            let (x, y) = (a[0] + (b[0] - a[0]) * t, a[1] + (b[1] - a[1]) * t);
            for _ in 0..2 {
                obs.occupancy.insert(x, y);
            }
        }
    }

    fn policy(mode: CameraMode) -> ReactivePolicy {
        ReactivePolicy::new(ReactiveConfig::default(), ActionLimits::default(), mode).unwrap()
    }

    #[test]
    fn free_space_flies_at_cruise_speed_toward_the_goal() {
        let action = policy(CameraMode::Static).act(&observation([10.0, 0.0, 0.0], 0.0));
        assert!(
            (action.velocity_m_s - Vector3::new(1.0, 0.0, 0.0)).norm() < 1e-6,
            "{action:?}"
        );
        assert_eq!(action.yaw_rate_rad_s, 0.0);
        // Near the goal the speed is proportional to the distance: 0.5 / s * 1 m.
        let action = policy(CameraMode::Static).act(&observation([1.0, 0.0, -2.0], 0.0));
        assert!((action.velocity_m_s.x - 0.5).abs() < 1e-6);
        assert!(
            (action.velocity_m_s.z + 0.5).abs() < 1e-6,
            "climb clamped to 0.5 m/s: {action:?}"
        );
        // At the goal: hold.
        let action = policy(CameraMode::Static).act(&observation([0.1, 0.1, 0.0], 0.0));
        assert_eq!(action.velocity_m_s, Vector3::zeros());
        assert_eq!(action.yaw_rate_rad_s, 0.0);
    }

    #[test]
    fn the_goal_is_taken_in_the_yaw_only_frame() {
        // Facing north, goal due east: fly right and yaw right at gain * 90 degrees.
        let action = policy(CameraMode::Static).act(&observation([0.0, 10.0, 0.0], 0.0));
        assert!(
            (action.velocity_m_s - Vector3::new(0.0, 1.0, 0.0)).norm() < 1e-5,
            "{action:?}"
        );
        assert!((action.yaw_rate_rad_s - FRAC_PI_2).abs() < 1e-5);
        // Facing east, the same goal is straight ahead.
        let action = policy(CameraMode::Static).act(&observation([0.0, 10.0, 0.0], FRAC_PI_2));
        assert!(
            (action.velocity_m_s - Vector3::new(1.0, 0.0, 0.0)).norm() < 1e-5,
            "{action:?}"
        );
        assert!(action.yaw_rate_rad_s.abs() < 1e-5);
    }

    #[test]
    fn a_wall_in_front_slows_and_turns() {
        let free = policy(CameraMode::Static).act(&observation([10.0, 0.0, 0.0], 0.0));
        let mut walled = observation([10.0, 0.0, 0.0], 0.0);
        add_wall(&mut walled, [1.2, -3.0], [1.2, 3.0]);
        let action = policy(CameraMode::Static).act(&walled);
        assert!(
            action.velocity_m_s.x < 0.2 * free.velocity_m_s.x,
            "forward speed {action:?}"
        );
        assert!(
            action.velocity_m_s.y.abs() > 0.2,
            "slides along the wall: {action:?}"
        );
        // Never toward the wall faster than the braking allows, even right in front of it.
        let mut close = observation([10.0, 0.0, 0.0], 0.0);
        add_wall(&mut close, [0.7, -3.0], [0.7, 3.0]);
        assert!(policy(CameraMode::Static).act(&close).velocity_m_s.x <= 0.0);
    }

    #[test]
    fn an_obstacle_on_the_left_pushes_right() {
        let mut obs = observation([10.0, 0.0, 0.0], 0.0);
        add_wall(&mut obs, [1.5, -1.5], [1.5, -0.2]);
        let action = policy(CameraMode::Static).act(&obs);
        assert!(action.velocity_m_s.y > 0.1, "{action:?}");
        // Mirrored, it pushes left.
        let mut obs = observation([10.0, 0.0, 0.0], 0.0);
        add_wall(&mut obs, [1.5, 0.2], [1.5, 1.5]);
        assert!(policy(CameraMode::Static).act(&obs).velocity_m_s.y < -0.1);
    }

    #[test]
    fn head_on_the_passing_side_is_the_freer_one_and_then_sticks() {
        let symmetric = || {
            let mut obs = observation([10.0, 0.0, 0.0], 0.0);
            add_wall(&mut obs, [1.2, -2.0], [1.2, 2.0]);
            obs
        };
        // More wall on the left: pass on the right.
        let mut left_heavy = symmetric();
        add_wall(&mut left_heavy, [0.9, -1.5], [0.9, -0.5]);
        let mut reactive = policy(CameraMode::Static);
        assert!(reactive.act(&left_heavy).velocity_m_s.y > 0.1);
        // More wall on the right: pass on the left.
        let mut right_heavy = symmetric();
        add_wall(&mut right_heavy, [0.9, 0.5], [0.9, 1.5]);
        assert!(reactive.act(&right_heavy).velocity_m_s.y < -0.1);
        // Then a symmetric wall keeps the side last chosen, step after step.
        for _ in 0..5 {
            assert!(reactive.act(&symmetric()).velocity_m_s.y < -0.1);
        }
        // Once the way is clear the choice is forgotten (the right is the default).
        reactive.act(&observation([10.0, 0.0, 0.0], 0.0));
        assert!(reactive.act(&symmetric()).velocity_m_s.y > 0.1);
    }

    #[test]
    fn a_door_on_the_way_is_flown_through_not_pushed_back_from() {
        // A wall 0.6 m ahead with a 1.3 m door on the line to the goal: the jambs are beside
        // the path, so they do not push back (a plain potential field backs off here).
        let mut obs = observation([10.0, 0.0, 0.0], 0.0);
        add_wall(&mut obs, [0.6, -3.0], [0.6, -0.65]);
        add_wall(&mut obs, [0.6, 0.65], [0.6, 3.0]);
        let through = policy(CameraMode::Static).act(&obs).velocity_m_s;
        assert!(through.x > 0.9, "{through:?}");
        assert!(through.y.abs() < 0.05, "{through:?}");
        // 0.3 m off the door's centre line the near jamb is on the path: the vehicle slows and
        // moves over toward the middle instead of flying into it.
        let mut off_centre = observation([10.0, 0.3, 0.0], 0.0);
        add_wall(&mut off_centre, [0.6, -3.0], [0.6, -0.35]);
        add_wall(&mut off_centre, [0.6, 0.95], [0.6, 3.0]);
        let centring = policy(CameraMode::Static).act(&off_centre).velocity_m_s;
        assert!(centring.x >= 0.0 && centring.x < 0.5, "{centring:?}");
        assert!(centring.y > 0.03, "{centring:?}");
    }

    #[test]
    fn obstacles_behind_do_not_slow_the_vehicle() {
        let mut obs = observation([10.0, 0.0, 0.0], 0.0);
        add_wall(&mut obs, [-1.5, -3.0], [-1.5, 3.0]);
        let action = policy(CameraMode::Static).act(&obs);
        assert!((action.velocity_m_s.x - 1.0).abs() < 1e-6, "{action:?}");
    }

    /// A heatmap hot on the 2x2 cells around `(u, v)` (cell indices `u, u + 1` and `v, v + 1`).
    fn hot_square(obs: &mut Observation, u: usize, v: usize) {
        for (du, dv) in [(0, 0), (1, 0), (0, 1), (1, 1)] {
            obs.heatmap[(v + dv) * 96 + u + du] = 1.0;
        }
    }

    #[test]
    fn active_camera_aims_at_the_heatmap_centre_through_the_intrinsics() {
        // Centre (71.5, 26.5): 24 px right of cx with fx = 48, i.e. atan(0.5) = 26.57 degrees right.
        let mut obs = observation([10.0, 0.0, 0.0], 0.0);
        hot_square(&mut obs, 71, 26);
        obs.heatmap[0] = 0.3; // below half the peak: ignored
        let aim = policy(CameraMode::Active).act(&obs).camera;
        assert!((aim.yaw_rad - 0.5f32.atan()).abs() < 1e-5, "{aim:?}");
        assert!(aim.pitch_rad.abs() < 1e-5);
        // The offset adds to the current pan, and a region above the centre pitches up.
        obs.camera = CameraAngles {
            pitch_rad: 0.0,
            yaw_rad: 10f32.to_radians(),
        };
        let aim = policy(CameraMode::Active).act(&obs).camera;
        assert!(
            (aim.yaw_rad - (0.5f32.atan() + 10f32.to_radians())).abs() < 1e-5,
            "{aim:?}"
        );
        let mut up = observation([10.0, 0.0, 0.0], 0.0);
        hot_square(&mut up, 47, 2);
        assert!(policy(CameraMode::Active).act(&up).camera.pitch_rad > 0.3);
        // Static mode ignores the heatmap.
        assert_eq!(
            policy(CameraMode::Static).act(&obs).camera,
            CameraAngles::CENTRED
        );
    }

    #[test]
    fn the_active_camera_moves_on_from_what_it_just_looked_at() {
        let mut looking = policy(CameraMode::Active);
        let mut obs = observation([10.0, 0.0, 0.0], 0.0);
        hot_square(&mut obs, 71, 26);
        let first = looking.act(&obs).camera;
        // With the camera there, that region sits on the optical axis; an equally salient one
        // lies atan(0.5) = 26.6 degrees to its left.
        let mut next = observation([10.0, 0.0, 0.0], 0.0);
        next.camera = first;
        hot_square(&mut next, 47, 26);
        hot_square(&mut next, 23, 26);
        let without_memory = policy(CameraMode::Active).act(&next).camera;
        let moved_on = looking.act(&next).camera;
        let left = first.yaw_rad - 0.5f32.atan();
        assert!(
            (moved_on.yaw_rad - left).abs() < 0.03,
            "{first:?} -> {moved_on:?}"
        );
        // A policy that has not looked yet aims between the two.
        assert!(
            without_memory.yaw_rad > left + 0.15 && without_memory.yaw_rad < first.yaw_rad - 0.15,
            "{without_memory:?}"
        );
        // Reset (a failsafe hold) forgets what was looked at.
        looking.reset();
        assert_eq!(looking.act(&next).camera, without_memory);
    }

    #[test]
    fn once_the_salient_region_has_been_looked_at_the_camera_explores_both_sides() {
        let limit = ActionLimits::default().camera_yaw_limit_deg.to_radians();
        let mut looking = policy(CameraMode::Active);
        let mut obs = observation([10.0, 0.0, 0.0], 0.0);
        hot_square(&mut obs, 47, 26); // on the optical axis
        let first = looking.act(&obs).camera;
        assert!(first.yaw_rad.abs() < 1e-5, "{first:?}");
        // The same region again: it has been seen, so the camera turns to a side it has not
        // looked at (both are as far; the tie goes to the first candidate, the left limit)...
        let second = looking.act(&obs).camera;
        assert!((second.yaw_rad + limit).abs() < 1e-5, "{second:?}");
        assert_eq!(second.pitch_rad, 0.0);
        // The saccade is ballistic: half way there, a new salient region does not redirect it.
        let mut on_the_way = observation([10.0, 0.0, 0.0], 0.0);
        on_the_way.camera = CameraAngles {
            pitch_rad: 0.0,
            yaw_rad: -limit / 2.0,
        };
        hot_square(&mut on_the_way, 80, 10);
        assert_eq!(looking.act(&on_the_way).camera, second);
        // ...and from there, with the heatmap again on what it now looks at, to the other side.
        obs.camera = second;
        let third = looking.act(&obs).camera;
        assert!((third.yaw_rad - limit).abs() < 1e-5, "{third:?}");
        // With exploration off it keeps tracking the region.
        let mut tracking = ReactivePolicy::new(
            ReactiveConfig {
                explore_below_novelty: 0.0,
                ..ReactiveConfig::default()
            },
            ActionLimits::default(),
            CameraMode::Active,
        )
        .unwrap();
        let mut centred = observation([10.0, 0.0, 0.0], 0.0);
        hot_square(&mut centred, 47, 26);
        tracking.act(&centred);
        assert!(tracking.act(&centred).camera.yaw_rad.abs() < 1e-5);
    }

    #[test]
    fn a_salient_region_beyond_the_gimbal_limit_sends_the_camera_to_the_other_side() {
        let limit = ActionLimits::default().camera_yaw_limit_deg.to_radians();
        let mut looking = policy(CameraMode::Active);
        let mut obs = observation([10.0, 0.0, 0.0], 0.0);
        obs.camera = CameraAngles {
            pitch_rad: 0.0,
            yaw_rad: -limit,
        };
        hot_square(&mut obs, 2, 26); // 43 degrees further left than the limit
                                     // The first time the limit is an aim it has not looked at: it goes there.
        let first = looking.act(&obs).camera;
        assert!((first.yaw_rad + limit).abs() < 1e-5, "{first:?}");
        // Pinned at the limit it has just looked along, it explores the far side instead.
        let second = looking.act(&obs).camera;
        assert!((second.yaw_rad - limit).abs() < 1e-5, "{second:?}");
    }

    #[test]
    fn camera_aim_respects_the_gimbal_limits_and_holds_without_a_heatmap() {
        let mut obs = observation([10.0, 0.0, 0.0], 0.0);
        obs.camera = CameraAngles {
            pitch_rad: 0.0,
            yaw_rad: 40f32.to_radians(),
        };
        hot_square(&mut obs, 94, 26); // 26 degrees further right: beyond 45
        let aim = policy(CameraMode::Active).act(&obs).camera;
        assert!((aim.yaw_rad - 45f32.to_radians()).abs() < 1e-6, "{aim:?}");
        let empty = Observation {
            camera: CameraAngles {
                pitch_rad: -0.2,
                yaw_rad: 0.3,
            },
            ..observation([10.0, 0.0, 0.0], 0.0)
        };
        assert_eq!(policy(CameraMode::Active).act(&empty).camera, empty.camera);
        let mut nan = observation([10.0, 0.0, 0.0], 0.0);
        nan.heatmap.fill(f32::NAN);
        assert!(policy(CameraMode::Active)
            .act(&nan)
            .camera
            .yaw_rad
            .is_finite());
    }

    #[test]
    fn config_validation_names_the_key() {
        let bad = ReactiveConfig {
            influence_radius_m: 0.5,
            ..ReactiveConfig::default()
        };
        let err = bad.validate().unwrap_err();
        assert_eq!(err.key, "influence_radius_m");
        assert!(err.allowed.contains("safety_radius_m = 0.6"));
        assert!(ReactivePolicy::new(
            ReactiveConfig::default(),
            ActionLimits {
                max_speed_m_s: 0.0,
                ..ActionLimits::default()
            },
            CameraMode::Active
        )
        .is_err());
    }
}
