//! The gaze controller: where the camera looks. [`StaticGaze`] keeps it forward (the paper's
//! baseline); [`ActiveGaze`] aims it at the heatmap's strong cells with a world-frame inhibition
//! of return and exploratory saccades (see [`super::reactive`]); a learned gaze controller
//! implements [`GazeController`] too.

use std::collections::VecDeque;

use nalgebra::{Isometry3, Point3, Vector3};

use super::action::ActionLimits;
use super::observation::Observation;
use super::reactive::ReactiveConfig;
use crate::perception::frames::{
    gimbal_rotation, optical_to_gimbal, vehicle_to_local_ned, wrap_angle,
};
use crate::perception::{CameraAngles, VoxelMap};

/// Turns an observation into camera angles (vehicle frame).
pub trait GazeController {
    /// `facing_rad`: the bearing (vehicle frame, positive right) the navigator will turn the
    /// body to this step, before any offset the gaze asks for ([`Navigator::facing_rad`]).
    ///
    /// [`Navigator::facing_rad`]: super::navigator::Navigator::facing_rad
    fn aim(&mut self, obs: &Observation, facing_rad: f32) -> CameraAngles;

    /// How far from `facing_rad` the last aim wants the body turned (radians, positive right)
    /// so that a look beyond the gimbal's yaw range can be had; 0 by default.
    fn heading_offset_rad(&self) -> f32 {
        0.0
    }

    /// Forgets any state carried between steps.
    fn reset(&mut self) {}
}

/// Forward-facing, pitch = yaw = 0.
#[derive(Debug, Clone, Copy, Default)]
pub struct StaticGaze;

impl GazeController for StaticGaze {
    fn aim(&mut self, _obs: &Observation, _facing_rad: f32) -> CameraAngles {
        CameraAngles::CENTRED
    }
}

/// Aimed at where GazeLNN predicts a human would look, moving on from what it has seen.
#[derive(Debug, Clone)]
pub struct ActiveGaze {
    config: ReactiveConfig,
    limits: ActionLimits,
    /// Unit directions (NED, world-aligned) of the last aims, newest last.
    recent_aims: VecDeque<Vector3<f32>>,
    /// An exploratory saccade under way: its target (vehicle frame) and the steps left before
    /// it is given up. Saccades are ballistic: the heatmaps of a camera in motion do not
    /// redirect them.
    saccade: Option<(CameraAngles, u32)>,
    /// The body turn the last exploring aim asked for (see [`GazeController::heading_offset_rad`]).
    heading_offset_rad: f32,
}

impl GazeController for ActiveGaze {
    fn aim(&mut self, obs: &Observation, facing_rad: f32) -> CameraAngles {
        self.aim_camera(obs, facing_rad)
    }

    fn heading_offset_rad(&self) -> f32 {
        self.heading_offset_rad
    }

    fn reset(&mut self) {
        self.recent_aims.clear();
        self.saccade = None;
        self.heading_offset_rad = 0.0;
    }
}

impl ActiveGaze {
    /// `limits` bound the aim to the gimbal's range.
    pub fn new(config: ReactiveConfig, limits: ActionLimits) -> Self {
        Self {
            config,
            limits,
            recent_aims: VecDeque::new(),
            saccade: None,
            heading_offset_rad: 0.0,
        }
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
    fn aim_camera(&mut self, obs: &Observation, facing_rad: f32) -> CameraAngles {
        self.heading_offset_rad = 0.0;
        if self.config.exploration_gain > 0.0 {
            if let Some(map) = obs.map.as_ref() {
                return self.aim_exploring(obs, map, facing_rad);
            }
        }
        let fallback = self.limits.clamp_camera(obs.camera).0;
        if let Some((target, steps_left)) = self.saccade.take() {
            let arrived = (target.yaw_rad - obs.camera.yaw_rad).abs() <= SACCADE_ARRIVED_RAD
                && (target.pitch_rad - obs.camera.pitch_rad).abs() <= SACCADE_ARRIVED_RAD;
            if !arrived && steps_left > 0 {
                self.saccade = Some((target, steps_left - 1));
                return target;
            }
        }
        let Some(salience) = self.salience(obs) else {
            return fallback;
        };
        let explore_below = self.config.explore_below_novelty;
        let aim = match salience.aim {
            Some(target) if salience.novel_share >= explore_below => {
                let (aimed, pitch_clamped, yaw_clamped) = self.limits.clamp_camera(target);
                let out_of_reach = (pitch_clamped || yaw_clamped)
                    && self.not_yet_attended(&world_axis(aimed, obs.state.yaw_rad)) < explore_below;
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

    /// The weighted centre of the heatmap's strong, not yet attended cells as camera angles
    /// (vehicle frame, not clamped), and the share of the strong cells' weight that survives
    /// the inhibition of return; `None` for an empty heatmap.
    fn salience(&self, obs: &Observation) -> Option<Salience> {
        let width = obs.depth.width() as usize;
        let peak = obs
            .heatmap
            .iter()
            .copied()
            .filter(|v| v.is_finite())
            .fold(0.0f32, f32::max);
        if peak <= 0.0 || width == 0 {
            return None;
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
        let aim = match total > 1e-9 {
            true => {
                let ray = obs.intrinsics.ray((su / total) as f32, (sv / total) as f32);
                CameraAngles::pointing_along(&(camera_to_vehicle * ray))
            }
            false => None,
        };
        Some(Salience {
            aim,
            novel_share: (total / raw_total.max(1e-12)) as f32,
        })
    }

    /// The exploring gaze (see [`ReactiveConfig::exploration_gain`]): the way ahead first
    /// while the map does not know it, else the candidate aim with the best balance of
    /// volumetric gain, fixation attraction and turning.
    fn aim_exploring(
        &mut self,
        obs: &Observation,
        map: &VoxelMap,
        facing_rad: f32,
    ) -> CameraAngles {
        let c = &self.config;
        let yaw = obs.state.yaw_rad;
        let current = self.limits.clamp_camera(obs.camera).0;
        let vehicle_to_world = obs.vehicle_to_world();
        let eye_in_vehicle = obs.camera_to_vehicle.translation.vector;
        let eye = vehicle_to_world * Point3::from(eye_in_vehicle);
        let heading = travel_bearing(obs);
        let ahead = Point3::new(heading.cos(), heading.sin(), 0.0) * c.slow_down_distance_m
            + eye_in_vehicle;
        let ahead = vehicle_to_world * ahead;
        if map.unknown_along(&eye.coords, &ahead.coords) > c.unknown_ahead_fraction {
            let aim = self
                .limits
                .clamp_camera(CameraAngles {
                    pitch_rad: 0.0,
                    yaw_rad: heading,
                })
                .0;
            self.remember_aim(world_axis(aim, yaw));
            return aim;
        }
        let view_rays = sparse_view(obs);
        let full_view = (view_rays.len() as f32 * GAIN_RANGE_M / map.resolution_m()).max(1.0);
        let salience = self.salience(obs);
        let attraction_sigma = ATTRACTION_SIGMA_DEG.to_radians();
        let (yaw_limit, pitch_limit) = (
            self.limits.camera_yaw_limit_deg.to_radians(),
            self.limits.camera_pitch_limit_deg.to_radians(),
        );
        // Beyond the gimbal's range, the body turns the rest of the way (up to the offset).
        let max_offset = c.max_heading_offset_deg.to_radians();
        let (reach, yaw_steps) = (
            yaw_limit + max_offset,
            gain_yaw_steps(yaw_limit, max_offset),
        );
        // Looks around the bearing the navigator faces when the body may turn, so that it
        // turns at most `max_offset` off its course and never keeps facing backwards; else
        // around the body.
        let centre = if max_offset > 0.0 { facing_rad } else { 0.0 };
        let mut best = (f32::NEG_INFINITY, current);
        for i in 0..=yaw_steps {
            for j in 0..=GAIN_PITCH_STEPS {
                let aim = CameraAngles {
                    yaw_rad: centre - reach + 2.0 * reach * i as f32 / yaw_steps as f32,
                    pitch_rad: -pitch_limit
                        + 2.0 * pitch_limit * j as f32 / GAIN_PITCH_STEPS as f32,
                };
                let rotation =
                    vehicle_to_local_ned(yaw) * gimbal_rotation(aim) * optical_to_gimbal();
                let pose = Isometry3::from_parts(eye.coords.into(), rotation.into());
                let gain = map.unknown_in_view(&pose, &view_rays, GAIN_RANGE_M, GAIN_HALF_HEIGHT_M)
                    as f32
                    / full_view;
                let attraction = salience
                    .and_then(|s| s.aim.map(|target| (target, s.novel_share)))
                    .map_or(0.0, |(target, novel)| {
                        let off = angle_between(aim, target);
                        novel * (-0.5 * (off / attraction_sigma).powi(2)).exp()
                    });
                let turn = angle_between(aim, current);
                let score = c.exploration_gain * gain + c.fixation_attraction * attraction
                    - c.turn_cost * turn;
                if score > best.0 {
                    best = (score, aim);
                }
            }
        }
        let wanted = best.1;
        self.remember_aim(world_axis(wanted, yaw));
        // Facing the course, how far past the gimbal's reach the wanted look lies.
        let off_course = wrap_angle(wanted.yaw_rad - facing_rad);
        self.heading_offset_rad =
            (off_course - off_course.clamp(-yaw_limit, yaw_limit)).clamp(-max_offset, max_offset);
        self.limits.clamp_camera(wanted).0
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

/// What the heatmap asks for: see [`ActiveGaze::salience`].
#[derive(Debug, Clone, Copy)]
struct Salience {
    aim: Option<CameraAngles>,
    novel_share: f32,
}

/// The bearing (vehicle frame, 0 ahead, positive right) the vehicle moves along: its
/// horizontal velocity, or toward the goal while it hovers.
fn travel_bearing(obs: &Observation) -> f32 {
    let velocity = vehicle_to_local_ned(obs.state.yaw_rad).inverse() * obs.state.velocity_ned_m_s;
    match velocity.x.hypot(velocity.y) > HOVER_SPEED_M_S {
        true => velocity.y.atan2(velocity.x),
        false => {
            let goal = obs.goal_in_vehicle_frame();
            goal.y.atan2(goal.x)
        }
    }
}

/// The angle between the optical axes of two aims (small-angle metric on the gimbal's axes).
fn angle_between(a: CameraAngles, b: CameraAngles) -> f32 {
    (a.yaw_rad - b.yaw_rad).hypot(a.pitch_rad - b.pitch_rad)
}

/// Rays over the depth camera's view (optical frame) along which the volumetric gain counts.
fn sparse_view(obs: &Observation) -> [Vector3<f32>; GAIN_RAYS_U * GAIN_RAYS_V] {
    let (w, h) = (obs.intrinsics.width as f32, obs.intrinsics.height as f32);
    std::array::from_fn(|k| {
        let (i, j) = (k % GAIN_RAYS_U, k / GAIN_RAYS_U);
        let u = (i as f32 + 0.5) * w / GAIN_RAYS_U as f32;
        let v = (j as f32 + 0.5) * h / GAIN_RAYS_V as f32;
        obs.intrinsics.ray(u, v)
    })
}

/// Below this horizontal speed the vehicle counts as hovering (its heading is the goal's).
const HOVER_SPEED_M_S: f32 = 0.3;

/// Candidate aims of the exploring gaze: a grid over the gimbal's range (+1 on each axis),
/// widened in yaw by the body's turn at the same spacing.
const GAIN_YAW_STEPS: usize = 8;
const GAIN_PITCH_STEPS: usize = 4;

/// Yaw steps over the gimbal's range widened by `max_offset` on each side (radians), spaced
/// as [`GAIN_YAW_STEPS`] space the gimbal's range alone.
fn gain_yaw_steps(yaw_limit: f32, max_offset: f32) -> usize {
    if yaw_limit <= 0.0 {
        return GAIN_YAW_STEPS;
    }
    let widened = (yaw_limit + max_offset) / yaw_limit * GAIN_YAW_STEPS as f32;
    (widened.round() as usize).max(GAIN_YAW_STEPS)
}

/// Rays per candidate view (across x down) and how far each counts unknown voxels: the depth
/// camera's useful range.
const GAIN_RAYS_U: usize = 6;
const GAIN_RAYS_V: usize = 4;
const GAIN_RANGE_M: f32 = 6.0;
/// Unknown voxels count within this height of the camera: the space the vehicle flies
/// through (the floor's and the ceiling's air would otherwise pull the camera up and down).
const GAIN_HALF_HEIGHT_M: f32 = 1.0;

/// How far (Gaussian sigma) GazeLNN's salient region pulls the candidate aims around it.
const ATTRACTION_SIGMA_DEG: f32 = 12.0;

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
