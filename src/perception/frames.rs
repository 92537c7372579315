//! Coordinate frames shared by perception and the policy, and the transforms between them.
//!
//! - camera (optical): x right, y down, z forward along the optical axis (librealsense, OpenCV).
//! - gimbal: FRD (x forward, y right, z down) when both servos are centred. The pan servo is the
//!   base: it turns the tilt servo about the gimbal base's z axis, positive yaw = camera to the
//!   right. The tilt servo turns the camera about its own y axis, positive pitch = camera up.
//!   These are the signs the servo feedback must be reported in.
//! - body: PX4's FRD body frame (x forward, y right, z down).
//! - vehicle: the yaw-only frame, i.e. the body frame with roll and pitch removed: x forward and
//!   y right in the horizontal plane, z down along gravity. The occupancy grid and the policy's
//!   actions live here, so a policy never sees the attitude it did not learn.
//! - LOCAL_NED: north, east, down; `vehicle -> LOCAL_NED` is a rotation about down by the yaw.
//!
//! Angles are in radians; Euler angles are PX4's ZYX (yaw, then pitch, then roll).

use nalgebra::{Isometry3, Matrix3, Rotation3, Vector3};
use serde::{Deserialize, Serialize};

use crate::bus::{Checker, Validate};

/// Camera orientation relative to the body: pitch up and yaw right positive, radians.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct CameraAngles {
    pub pitch_rad: f32,
    pub yaw_rad: f32,
}

impl CameraAngles {
    pub const CENTRED: Self = Self {
        pitch_rad: 0.0,
        yaw_rad: 0.0,
    };

    /// The angles that point the camera's optical axis along `direction`, given in the gimbal
    /// base frame (FRD). `None` for a zero or non-finite direction.
    pub fn pointing_along(direction: &Vector3<f32>) -> Option<Self> {
        let horizontal = direction.x.hypot(direction.y);
        if !(horizontal.is_finite() && direction.z.is_finite())
            || horizontal + direction.z.abs() == 0.0
        {
            return None;
        }
        Some(Self {
            pitch_rad: (-direction.z).atan2(horizontal),
            yaw_rad: direction.y.atan2(direction.x),
        })
    }
}

/// The vehicle's roll and pitch (PX4 ZYX Euler angles), radians.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct BodyTilt {
    pub roll_rad: f32,
    pub pitch_rad: f32,
}

/// Rotation from the camera optical frame into the gimbal frame: optical z (forward) is gimbal
/// x, optical x (right) is gimbal y, optical y (down) is gimbal z.
pub fn optical_to_gimbal() -> Rotation3<f32> {
    Rotation3::from_matrix_unchecked(Matrix3::new(0.0, 0.0, 1.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0))
}

/// Rotation from the (tilted, panned) gimbal frame into the gimbal base frame: pan about z, then
/// tilt about the panned y, i.e. `Rz(yaw) * Ry(pitch)`; positive pitch raises the optical axis.
pub fn gimbal_rotation(angles: CameraAngles) -> Rotation3<f32> {
    Rotation3::from_euler_angles(0.0, angles.pitch_rad, angles.yaw_rad)
}

/// Rotation from the body frame into the yaw-only vehicle frame: `Ry(pitch) * Rx(roll)`.
pub fn body_to_vehicle(tilt: BodyTilt) -> Rotation3<f32> {
    Rotation3::from_euler_angles(tilt.roll_rad, tilt.pitch_rad, 0.0)
}

/// Rotation from the yaw-only vehicle frame into LOCAL_NED: `Rz(yaw)`.
pub fn vehicle_to_local_ned(yaw_rad: f32) -> Rotation3<f32> {
    Rotation3::from_euler_angles(0.0, 0.0, yaw_rad)
}

/// Wraps an angle into `(-pi, pi]`.
pub fn wrap_angle(angle_rad: f32) -> f32 {
    use std::f32::consts::{PI, TAU};
    let wrapped = (angle_rad + PI).rem_euclid(TAU) - PI;
    if wrapped <= -PI {
        wrapped + TAU
    } else {
        wrapped
    }
}

/// Where the gimbal sits on the airframe (both FRD, metres).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MountConfig {
    /// The gimbal's pivot (the intersection of the servo axes) in the body frame.
    pub pivot_in_body_m: [f32; 3],
    /// The depth camera's optical centre relative to the pivot, in the gimbal frame.
    pub camera_from_pivot_m: [f32; 3],
}

impl Default for MountConfig {
    /// A front mount 12 cm ahead of and 5 cm below the body origin, the D455's depth origin
    /// 3 cm ahead of the pivot. Measure your airframe.
    fn default() -> Self {
        Self {
            pivot_in_body_m: [0.12, 0.0, 0.05],
            camera_from_pivot_m: [0.03, 0.0, 0.0],
        }
    }
}

impl Validate for MountConfig {
    fn check(&self, check: &mut Checker<'_>) {
        for (name, vector) in [
            ("pivot_in_body_m", self.pivot_in_body_m),
            ("camera_from_pivot_m", self.camera_from_pivot_m),
        ] {
            for (axis, value) in vector.into_iter().enumerate() {
                check.range(&format!("{name}[{axis}]"), value, -2.0, 2.0);
            }
        }
    }
}

impl MountConfig {
    /// Maps points from the depth camera's optical frame into the yaw-only vehicle frame
    /// (origin at the body origin): camera -> gimbal (servo angles) -> body -> vehicle (tilt).
    pub fn camera_to_vehicle(&self, angles: CameraAngles, tilt: BodyTilt) -> Isometry3<f32> {
        let part = |t: [f32; 3], r: Rotation3<f32>| Isometry3::from_parts(t.into(), r.into());
        let body_in_vehicle = part([0.0; 3], body_to_vehicle(tilt));
        let gimbal_in_body = part(self.pivot_in_body_m, gimbal_rotation(angles));
        body_in_vehicle * gimbal_in_body * part(self.camera_from_pivot_m, optical_to_gimbal())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Point3;
    use std::f32::consts::{FRAC_PI_2, FRAC_PI_4, PI};

    fn close(a: Point3<f32>, b: Point3<f32>) -> bool {
        (a - b).norm() < 1e-5
    }

    #[test]
    fn centred_camera_looks_forward_and_image_down_is_vehicle_down() {
        let mount = MountConfig {
            pivot_in_body_m: [0.0; 3],
            camera_from_pivot_m: [0.0; 3],
        };
        let t = mount.camera_to_vehicle(CameraAngles::CENTRED, BodyTilt::default());
        assert!(close(
            t * Point3::new(0.0, 0.0, 2.0),
            Point3::new(2.0, 0.0, 0.0)
        ));
        assert!(close(
            t * Point3::new(1.0, 0.0, 0.0),
            Point3::new(0.0, 1.0, 0.0)
        ));
        assert!(close(
            t * Point3::new(0.0, 1.0, 0.0),
            Point3::new(0.0, 0.0, 1.0)
        ));
    }

    #[test]
    fn pan_right_and_tilt_up_move_the_optical_axis_as_documented() {
        let mount = MountConfig {
            pivot_in_body_m: [0.1, 0.0, 0.0],
            camera_from_pivot_m: [0.0; 3],
        };
        let ahead = Point3::new(0.0, 0.0, 1.0);
        let panned = mount.camera_to_vehicle(
            CameraAngles {
                pitch_rad: 0.0,
                yaw_rad: FRAC_PI_2,
            },
            BodyTilt::default(),
        );
        assert!(
            close(panned * ahead, Point3::new(0.1, 1.0, 0.0)),
            "{}",
            panned * ahead
        );
        let tilted = mount.camera_to_vehicle(
            CameraAngles {
                pitch_rad: FRAC_PI_2,
                yaw_rad: 0.0,
            },
            BodyTilt::default(),
        );
        assert!(
            close(tilted * ahead, Point3::new(0.1, 0.0, -1.0)),
            "{}",
            tilted * ahead
        );
    }

    #[test]
    fn nose_down_body_pitch_is_removed_in_the_vehicle_frame() {
        // Body pitched 45 degrees nose down, camera tilted 45 degrees up: the optical axis is level.
        let mount = MountConfig {
            pivot_in_body_m: [0.0; 3],
            camera_from_pivot_m: [0.0; 3],
        };
        let t = mount.camera_to_vehicle(
            CameraAngles {
                pitch_rad: FRAC_PI_4,
                yaw_rad: 0.0,
            },
            BodyTilt {
                roll_rad: 0.0,
                pitch_rad: -FRAC_PI_4,
            },
        );
        assert!(
            close(t * Point3::new(0.0, 0.0, 3.0), Point3::new(3.0, 0.0, 0.0)),
            "{}",
            t * Point3::new(0.0, 0.0, 3.0)
        );
    }

    #[test]
    fn pointing_along_inverts_the_gimbal_rotation() {
        let angles = CameraAngles {
            pitch_rad: -0.4,
            yaw_rad: 0.7,
        };
        let axis = gimbal_rotation(angles) * Vector3::x();
        let back = CameraAngles::pointing_along(&axis).unwrap();
        assert!(
            (back.pitch_rad - angles.pitch_rad).abs() < 1e-5
                && (back.yaw_rad - angles.yaw_rad).abs() < 1e-5
        );
        assert!(CameraAngles::pointing_along(&Vector3::zeros()).is_none());
    }

    #[test]
    fn yaw_ninety_degrees_maps_forward_to_east() {
        let east = vehicle_to_local_ned(FRAC_PI_2) * Vector3::new(1.0, 0.0, 0.0);
        assert!((east - Vector3::new(0.0, 1.0, 0.0)).norm() < 1e-6, "{east}");
    }

    #[test]
    fn wrap_angle_stays_in_half_open_interval() {
        assert!((wrap_angle(3.0 * PI) - PI).abs() < 1e-5);
        assert!((wrap_angle(-PI) - PI).abs() < 1e-5);
        assert!((wrap_angle(-0.5 - 2.0 * PI) + 0.5).abs() < 1e-5);
        assert_eq!(wrap_angle(0.25), 0.25);
    }
}
