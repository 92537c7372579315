//! Actions, their limits, smoothing, and the hand-over to PX4's LOCAL_NED frame.
//!
//! A policy's raw action goes through [`ActionShaper::shape`]: rejected if any value is NaN or
//! infinite (the supervisor then holds), clamped to [`ActionLimits`], exponentially
//! smoothed, and rotated into LOCAL_NED with the current yaw. Clamping comes before smoothing so
//! the smoothed action stays within the limits: the limits are convex sets, and a blend of two
//! actions inside them stays inside.

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

use crate::bus::{collect, Checker, ConfigIssues, Validate};
use crate::perception::frames::vehicle_to_local_ned;
use crate::perception::CameraAngles;

/// What a policy commands, in the yaw-only vehicle frame (x forward, y right, z down).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Action {
    pub velocity_m_s: Vector3<f32>,
    /// Positive turns right (clockwise seen from above), as PX4's yaw rate.
    pub yaw_rate_rad_s: f32,
    /// Camera orientation setpoint relative to the body (pitch up, yaw right positive).
    pub camera: CameraAngles,
}

impl Action {
    /// Hover in place with the camera centred: the failsafe hold.
    pub const HOLD: Self = Self {
        velocity_m_s: Vector3::new(0.0, 0.0, 0.0),
        yaw_rate_rad_s: 0.0,
        camera: CameraAngles::CENTRED,
    };
}

/// Hard limits on every action, in the config's units (degrees for angles).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ActionLimits {
    /// Largest norm of the 3-D velocity.
    pub max_speed_m_s: f32,
    pub max_yaw_rate_deg_s: f32,
    /// The gimbal's range either side of centre.
    pub camera_yaw_limit_deg: f32,
    pub camera_pitch_limit_deg: f32,
}

impl Default for ActionLimits {
    fn default() -> Self {
        Self {
            max_speed_m_s: 2.0,
            max_yaw_rate_deg_s: 60.0,
            camera_yaw_limit_deg: 45.0,
            camera_pitch_limit_deg: 60.0,
        }
    }
}

/// An action the runtime must not execute; the supervisor answers with the hold failsafe.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum ActionRejected {
    #[error("action field `{field}` is {value}: expected a finite number")]
    NonFinite { field: &'static str, value: f32 },
    #[error("vehicle yaw is {value}: expected a finite angle to rotate the action into LOCAL_NED")]
    NonFiniteYaw { value: f32 },
}

impl Validate for ActionLimits {
    fn check(&self, check: &mut Checker<'_>) {
        check.positive("max_speed_m_s", self.max_speed_m_s, 20.0);
        check.positive("max_yaw_rate_deg_s", self.max_yaw_rate_deg_s, 360.0);
        check.positive("camera_yaw_limit_deg", self.camera_yaw_limit_deg, 180.0);
        check.positive("camera_pitch_limit_deg", self.camera_pitch_limit_deg, 90.0);
    }
}

impl ActionLimits {
    /// Clamps camera angles into the gimbal's range; the flags say which were clamped.
    pub fn clamp_camera(&self, camera: CameraAngles) -> (CameraAngles, bool, bool) {
        let pitch_limit = self.camera_pitch_limit_deg.to_radians();
        let yaw_limit = self.camera_yaw_limit_deg.to_radians();
        let pitch = camera.pitch_rad.clamp(-pitch_limit, pitch_limit);
        let yaw = camera.yaw_rad.clamp(-yaw_limit, yaw_limit);
        (
            CameraAngles {
                pitch_rad: pitch,
                yaw_rad: yaw,
            },
            pitch != camera.pitch_rad,
            yaw != camera.yaw_rad,
        )
    }

    /// Rejects non-finite actions and clamps the rest: the velocity is scaled down to the speed
    /// limit (keeping its direction), the yaw rate and the camera angles are clamped.
    pub fn apply(&self, action: &Action) -> Result<Action, ActionRejected> {
        let fields = [
            ("velocity_m_s.x", action.velocity_m_s.x),
            ("velocity_m_s.y", action.velocity_m_s.y),
            ("velocity_m_s.z", action.velocity_m_s.z),
            ("yaw_rate_rad_s", action.yaw_rate_rad_s),
            ("camera.pitch_rad", action.camera.pitch_rad),
            ("camera.yaw_rad", action.camera.yaw_rad),
        ];
        if let Some(&(field, value)) = fields.iter().find(|(_, value)| !value.is_finite()) {
            return Err(ActionRejected::NonFinite { field, value });
        }
        let mut velocity = action.velocity_m_s;
        let speed = velocity.norm();
        if speed > self.max_speed_m_s {
            velocity *= self.max_speed_m_s / speed;
        }
        let max_yaw_rate = self.max_yaw_rate_deg_s.to_radians();
        Ok(Action {
            velocity_m_s: velocity,
            yaw_rate_rad_s: action.yaw_rate_rad_s.clamp(-max_yaw_rate, max_yaw_rate),
            camera: self.clamp_camera(action.camera).0,
        })
    }
}

/// First-order low-pass on actions: `out = alpha * new + (1 - alpha) * previous`.
#[derive(Debug, Clone)]
pub struct ActionSmoother {
    alpha: f32,
    previous: Option<Action>,
}

impl ActionSmoother {
    /// `alpha` in (0, 1] is the weight of the newest action; 1 disables smoothing.
    pub fn new(alpha: f32) -> Result<Self, ConfigIssues> {
        collect("", |check| {
            check.positive("smoothing", alpha, 1.0);
        })?;
        Ok(Self {
            alpha,
            previous: None,
        })
    }

    pub fn smooth(&mut self, action: &Action) -> Action {
        let a = self.alpha;
        let blended = match self.previous {
            None => *action,
            Some(previous) => Action {
                velocity_m_s: action.velocity_m_s * a + previous.velocity_m_s * (1.0 - a),
                yaw_rate_rad_s: action.yaw_rate_rad_s * a + previous.yaw_rate_rad_s * (1.0 - a),
                camera: CameraAngles {
                    pitch_rad: action.camera.pitch_rad * a + previous.camera.pitch_rad * (1.0 - a),
                    yaw_rad: action.camera.yaw_rad * a + previous.camera.yaw_rad * (1.0 - a),
                },
            },
        };
        self.previous = Some(blended);
        blended
    }

    /// Forgets the history (after a failsafe hold, so the policy restarts from its own action).
    pub fn reset(&mut self) {
        self.previous = None;
    }
}

/// A velocity setpoint in PX4's LOCAL_NED frame (SET_POSITION_TARGET_LOCAL_NED vx, vy, vz, yaw_rate).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct VelocitySetpointNed {
    pub velocity_ned_m_s: Vector3<f32>,
    pub yaw_rate_rad_s: f32,
}

impl VelocitySetpointNed {
    /// Rotates a vehicle-frame action into LOCAL_NED with the vehicle's current yaw.
    ///
    /// Why not send it as MAV_FRAME_BODY_NED and let PX4 rotate it: PX4 rotates BODY_NED
    /// velocities with the full attitude, roll and pitch included, so a vehicle pitched forward
    /// to accelerate would get part of its "forward" command pointed into the ground. The policy
    /// acted in the yaw-only frame (it never saw roll or pitch), so only the yaw rotation is
    /// applied, here, and the setpoint goes out in LOCAL_NED. The yaw rate is about the down axis
    /// in both frames and passes through unchanged.
    pub fn from_vehicle_frame(action: &Action, yaw_rad: f32) -> Self {
        Self {
            velocity_ned_m_s: vehicle_to_local_ned(yaw_rad) * action.velocity_m_s,
            yaw_rate_rad_s: action.yaw_rate_rad_s,
        }
    }
}

/// The result of shaping one action: what goes to PX4 and to the gimbal.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ShapedAction {
    pub setpoint: VelocitySetpointNed,
    pub camera: CameraAngles,
}

/// Limits, smoothing and the rotation to LOCAL_NED, in that order.
#[derive(Debug, Clone)]
pub struct ActionShaper {
    limits: ActionLimits,
    smoother: ActionSmoother,
}

impl ActionShaper {
    pub fn new(limits: ActionLimits, smoothing: f32) -> Result<Self, ConfigIssues> {
        limits.validate_at("limits")?;
        Ok(Self {
            limits,
            smoother: ActionSmoother::new(smoothing)?,
        })
    }

    /// Shapes `raw`; a rejected action leaves the smoother untouched.
    pub fn shape(&mut self, raw: &Action, yaw_rad: f32) -> Result<ShapedAction, ActionRejected> {
        if !yaw_rad.is_finite() {
            return Err(ActionRejected::NonFiniteYaw { value: yaw_rad });
        }
        let limited = self.limits.apply(raw)?;
        let smoothed = self.smoother.smooth(&limited);
        Ok(ShapedAction {
            setpoint: VelocitySetpointNed::from_vehicle_frame(&smoothed, yaw_rad),
            camera: smoothed.camera,
        })
    }

    /// Call after a failsafe hold so smoothing does not blend in pre-failsafe actions.
    pub fn reset(&mut self) {
        self.smoother.reset();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f32::consts::FRAC_PI_2;

    fn action(velocity: [f32; 3], yaw_rate: f32, pitch: f32, yaw: f32) -> Action {
        Action {
            velocity_m_s: Vector3::from(velocity),
            yaw_rate_rad_s: yaw_rate,
            camera: CameraAngles {
                pitch_rad: pitch,
                yaw_rad: yaw,
            },
        }
    }

    #[test]
    fn limits_clamp_each_field_and_keep_the_velocity_direction() {
        let limits = ActionLimits::default();
        let out = limits
            .apply(&action([3.0, 4.0, 0.0], -2.0, 1.5, -1.0))
            .unwrap();
        // |(3, 4)| = 5 scaled to 2 m/s: (1.2, 1.6).
        assert!((out.velocity_m_s - Vector3::new(1.2, 1.6, 0.0)).norm() < 1e-6);
        assert!((out.yaw_rate_rad_s + 60f32.to_radians()).abs() < 1e-6);
        assert!((out.camera.pitch_rad - 60f32.to_radians()).abs() < 1e-6);
        assert!((out.camera.yaw_rad + 45f32.to_radians()).abs() < 1e-6);

        let within = action([0.5, 0.0, -0.2], 0.1, 0.2, 0.3);
        assert_eq!(limits.apply(&within).unwrap(), within);
    }

    #[test]
    fn nan_and_infinite_actions_are_rejected_with_the_field() {
        let limits = ActionLimits::default();
        let err = limits
            .apply(&action([0.0, f32::NAN, 0.0], 0.0, 0.0, 0.0))
            .unwrap_err();
        assert!(
            matches!(
                err,
                ActionRejected::NonFinite {
                    field: "velocity_m_s.y",
                    ..
                }
            ),
            "{err}"
        );
        let err = limits
            .apply(&action([0.0; 3], 0.0, 0.0, f32::INFINITY))
            .unwrap_err();
        assert!(
            matches!(
                err,
                ActionRejected::NonFinite {
                    field: "camera.yaw_rad",
                    ..
                }
            ),
            "{err}"
        );

        // A rejected action does not disturb the smoother.
        let mut shaper = ActionShaper::new(limits, 0.5).unwrap();
        shaper
            .shape(&action([1.0, 0.0, 0.0], 0.0, 0.0, 0.0), 0.0)
            .unwrap();
        assert!(shaper
            .shape(&action([f32::NAN, 0.0, 0.0], 0.0, 0.0, 0.0), 0.0)
            .is_err());
        assert!(matches!(
            shaper.shape(&Action::HOLD, f32::NAN),
            Err(ActionRejected::NonFiniteYaw { .. })
        ));
        let next = shaper.shape(&action([0.0; 3], 0.0, 0.0, 0.0), 0.0).unwrap();
        // At yaw 0 the vehicle's forward is north.
        assert!((next.setpoint.velocity_ned_m_s.x - 0.5).abs() < 1e-6);
    }

    #[test]
    fn smoothing_blends_exponentially_and_reset_forgets() {
        let mut smoother = ActionSmoother::new(0.25).unwrap();
        let first = smoother.smooth(&action([4.0, 0.0, 0.0], 1.0, 0.0, 0.0));
        assert_eq!(first.velocity_m_s.x, 4.0, "the first action passes through");
        let second = smoother.smooth(&action([0.0; 3], 0.0, 0.0, 0.0));
        assert_eq!((second.velocity_m_s.x, second.yaw_rate_rad_s), (3.0, 0.75));
        let third = smoother.smooth(&action([0.0; 3], 0.0, 0.0, 0.0));
        assert_eq!(third.velocity_m_s.x, 2.25);
        smoother.reset();
        assert_eq!(smoother.smooth(&Action::HOLD), Action::HOLD);
        assert!(ActionSmoother::new(0.0).is_err() && ActionSmoother::new(1.5).is_err());
    }

    #[test]
    fn shaped_actions_stay_within_the_limits() {
        let limits = ActionLimits::default();
        let mut shaper = ActionShaper::new(limits, 0.3).unwrap();
        for step in 0..50 {
            let sign = if step % 2 == 0 { 1.0 } else { -1.0 };
            let out = shaper
                .shape(
                    &action(
                        [10.0 * sign, 7.0, -3.0 * sign],
                        5.0 * sign,
                        2.0,
                        -2.0 * sign,
                    ),
                    0.4,
                )
                .unwrap();
            assert!(out.setpoint.velocity_ned_m_s.norm() <= limits.max_speed_m_s + 1e-5);
            assert!(
                out.setpoint.yaw_rate_rad_s.abs() <= limits.max_yaw_rate_deg_s.to_radians() + 1e-6
            );
            assert!(
                out.camera.pitch_rad.abs() <= limits.camera_pitch_limit_deg.to_radians() + 1e-6
            );
            assert!(out.camera.yaw_rad.abs() <= limits.camera_yaw_limit_deg.to_radians() + 1e-6);
        }
    }

    #[test]
    fn yaw_ninety_degrees_turns_forward_into_east() {
        let forward = action([1.5, 0.0, -0.5], 0.2, 0.0, 0.0);
        let setpoint = VelocitySetpointNed::from_vehicle_frame(&forward, FRAC_PI_2);
        assert!(
            (setpoint.velocity_ned_m_s - Vector3::new(0.0, 1.5, -0.5)).norm() < 1e-6,
            "{setpoint:?}"
        );
        assert_eq!(setpoint.yaw_rate_rad_s, 0.2);
        // Facing south-west (yaw -135 degrees), "right" is north-west.
        let right = action([0.0, 1.0, 0.0], 0.0, 0.0, 0.0);
        let setpoint = VelocitySetpointNed::from_vehicle_frame(&right, (-135f32).to_radians());
        let half = std::f32::consts::FRAC_1_SQRT_2;
        assert!(
            (setpoint.velocity_ned_m_s - Vector3::new(half, -half, 0.0)).norm() < 1e-6,
            "{setpoint:?}"
        );
    }

    #[test]
    fn limits_validation_names_the_key() {
        let err = ActionLimits {
            camera_pitch_limit_deg: 95.0,
            ..ActionLimits::default()
        }
        .validate()
        .unwrap_err();
        assert_eq!(
            (err[0].key.as_str(), err[0].value.as_str()),
            ("camera_pitch_limit_deg", "95")
        );
        let err = ActionShaper::new(
            ActionLimits {
                max_speed_m_s: -1.0,
                ..ActionLimits::default()
            },
            0.5,
        )
        .unwrap_err();
        assert_eq!(err[0].key, "limits.max_speed_m_s");
    }
}
