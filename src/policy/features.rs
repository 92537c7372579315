//! The flat arrays a learned policy sees and writes: what an [`Observation`] becomes as network
//! input, and how the network's output in [-1, 1] becomes an [`Action`]. The training env and the
//! runtime's learned policy both go through here, so a model flies on the features it learned on.

use nalgebra::Vector3;

use crate::perception::frames::vehicle_to_local_ned;
use crate::perception::CameraAngles;

use super::{Action, ActionLimits, Observation};

/// Values in an action as a learner writes it, each in [-1, 1]: velocity forward, right and
/// down, yaw rate, camera pitch and camera yaw, scaled by the policy's limits.
pub const ACTION_DIM: usize = 6;

/// Values in the flat state vector (see [`ObservationShape`]).
pub const STATE_DIM: usize = 10;

/// Layers of the occupancy features: occupied, then explored (see [`ObservationShape`]).
pub const OCCUPANCY_CHANNELS: usize = 2;

/// An action in [-1, 1] per value, scaled to the limits: velocity by `max_speed_m_s` (the
/// shaper caps its norm), yaw rate by `max_yaw_rate_deg_s`, the camera angles by their limits.
pub fn scaled_action(a: &[f32; ACTION_DIM], limits: &ActionLimits) -> Action {
    let speed = limits.max_speed_m_s;
    Action {
        velocity_m_s: Vector3::new(a[0], a[1], a[2]) * speed,
        yaw_rate_rad_s: a[3] * limits.max_yaw_rate_deg_s.to_radians(),
        camera: CameraAngles {
            pitch_rad: a[4] * limits.camera_pitch_limit_deg.to_radians(),
            yaw_rad: a[5] * limits.camera_yaw_limit_deg.to_radians(),
        },
    }
}

/// The inverse of [`scaled_action`], each value clamped to [-1, 1].
pub fn normalised_action(action: &Action, limits: &ActionLimits) -> [f32; ACTION_DIM] {
    let v = action.velocity_m_s / limits.max_speed_m_s;
    [
        v.x,
        v.y,
        v.z,
        action.yaw_rate_rad_s / limits.max_yaw_rate_deg_s.to_radians(),
        action.camera.pitch_rad / limits.camera_pitch_limit_deg.to_radians(),
        action.camera.yaw_rad / limits.camera_yaw_limit_deg.to_radians(),
    ]
    .map(|a| a.clamp(-1.0, 1.0))
}

/// The flat arrays one observation fills (row-major f32):
/// - `heatmap`: rows x columns of the registered heatmap, peak 1;
/// - `depth`: the same size, normalised depth in [0, 1];
/// - `occupancy`: [`OCCUPANCY_CHANNELS`] layers of cells forward x cells right of the
///   ego-centric grid: 1 where occupied, then the fraction of the cell the map has seen
///   ([`Observation::explored`], all 0 without the map);
/// - `state` ([`STATE_DIM`]): the goal (m) and the velocity (m/s) in the yaw-only vehicle
///   frame (x forward, y right, z down), roll and pitch (rad), camera pitch and yaw (rad).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ObservationShape {
    pub image: (usize, usize),
    pub occupancy: (usize, usize),
}

impl ObservationShape {
    pub fn of(obs: &Observation) -> Self {
        Self {
            image: (obs.depth.height() as usize, obs.depth.width() as usize),
            occupancy: (
                obs.occupancy.cells_forward() as usize,
                obs.occupancy.cells_lateral() as usize,
            ),
        }
    }

    pub fn image_len(&self) -> usize {
        self.image.0 * self.image.1
    }

    pub fn occupancy_len(&self) -> usize {
        OCCUPANCY_CHANNELS * self.occupancy.0 * self.occupancy.1
    }
}

/// Where one observation's features go; sizes as [`ObservationShape`] says.
pub struct FeaturesMut<'a> {
    pub heatmap: &'a mut [f32],
    pub depth: &'a mut [f32],
    pub occupancy: &'a mut [f32],
    pub state: &'a mut [f32],
}

/// Writes `obs` as features (layout in [`ObservationShape`]).
pub fn write_features(obs: &Observation, out: FeaturesMut<'_>) {
    out.heatmap.copy_from_slice(&obs.heatmap);
    out.depth.copy_from_slice(&obs.depth.normalised);
    let cells = out.occupancy.len() / OCCUPANCY_CHANNELS;
    let (occupied, explored) = out.occupancy.split_at_mut(cells);
    for (cell, flag) in occupied.iter_mut().zip(obs.occupancy.occupied_flags()) {
        *cell = f32::from(u8::from(flag));
    }
    for (cell, seen) in explored.iter_mut().zip(&obs.explored) {
        *cell = *seen;
    }
    let to_vehicle = vehicle_to_local_ned(obs.state.yaw_rad).inverse();
    let goal = obs.goal_in_vehicle_frame();
    let velocity = to_vehicle * obs.state.velocity_ned_m_s;
    out.state.copy_from_slice(&[
        goal.x,
        goal.y,
        goal.z,
        velocity.x,
        velocity.y,
        velocity.z,
        obs.state.tilt.roll_rad,
        obs.state.tilt.pitch_rad,
        obs.camera.pitch_rad,
        obs.camera.yaw_rad,
    ]);
}
