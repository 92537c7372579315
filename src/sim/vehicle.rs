//! A PX4-like multicopter under offboard velocity + yaw-rate control (the setpoint the runtime
//! streams with SET_POSITION_TARGET_LOCAL_NED, type_mask 1479).
//!
//! PX4's velocity controller makes the vehicle follow a velocity setpoint roughly as a
//! first-order lag limited by the acceleration and velocity limits (MPC_ACC_HOR, MPC_XY_VEL_MAX,
//! MPC_Z_VEL_MAX_*); that is what is modelled here, integrated at a fixed step so that results
//! do not depend on how the caller slices time. Positions are world NED (see [`crate::sim`]).

use nalgebra::{UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

use super::world::World;
use super::SimError;
use crate::bus::{Checker, Validate};

/// Standard gravity, m/s^2.
pub const GRAVITY: f64 = 9.80665;

/// Vehicle dynamics and limits.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct VehicleParams {
    /// Collision radius, metres.
    pub radius: f64,
    /// Time constant of the velocity response, seconds.
    pub velocity_time_constant: f64,
    /// Time constant of the yaw-rate response, seconds.
    pub yaw_rate_time_constant: f64,
    /// Limit on the horizontal speed setpoint, m/s.
    pub max_horizontal_speed: f64,
    /// Limit on the vertical speed setpoint, m/s.
    pub max_vertical_speed: f64,
    /// Limit on the norm of the acceleration, m/s^2.
    pub max_acceleration: f64,
    /// Limit on the yaw-rate setpoint, rad/s.
    pub max_yaw_rate: f64,
    /// Integration step, seconds.
    pub step: f64,
}

impl Default for VehicleParams {
    fn default() -> Self {
        Self {
            radius: 0.5,
            velocity_time_constant: 0.3,
            yaw_rate_time_constant: 0.15,
            max_horizontal_speed: 3.0,
            max_vertical_speed: 1.0,
            max_acceleration: 3.0,
            max_yaw_rate: 90f64.to_radians(),
            step: 0.005,
        }
    }
}

impl Validate for VehicleParams {
    /// Rejects non-positive or non-finite values, naming the field.
    fn check(&self, check: &mut Checker<'_>) {
        let fields = [
            ("radius", self.radius),
            ("velocity_time_constant", self.velocity_time_constant),
            ("yaw_rate_time_constant", self.yaw_rate_time_constant),
            ("max_horizontal_speed", self.max_horizontal_speed),
            ("max_vertical_speed", self.max_vertical_speed),
            ("max_acceleration", self.max_acceleration),
            ("max_yaw_rate", self.max_yaw_rate),
            ("step", self.step),
        ];
        for (name, value) in fields {
            check.expect(
                value.is_finite() && value > 0.0,
                name,
                value,
                "a finite value > 0",
            );
        }
    }
}

/// What the vehicle is asked to do: velocity in LOCAL_NED (m/s) and yaw rate (rad/s,
/// positive = clockwise seen from above, i.e. north toward east).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct VelocitySetpoint {
    pub velocity: Vector3<f64>,
    pub yaw_rate: f64,
}

/// The vehicle's true state.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VehicleState {
    pub position: Vector3<f64>,
    pub velocity: Vector3<f64>,
    pub acceleration: Vector3<f64>,
    /// Heading, radians in (-pi, pi], 0 = north.
    pub yaw: f64,
    pub yaw_rate: f64,
}

/// Clearance above the radius needed before a new contact counts as a new collision, so that
/// a vehicle pressed against a wall is one collision, not hundreds.
const CONTACT_RELEASE_MARGIN: f64 = 0.05;

/// The simulated multicopter.
#[derive(Debug, Clone)]
pub struct Vehicle {
    params: VehicleParams,
    state: VehicleState,
    setpoint: VelocitySetpoint,
    unspent: f64,
    in_contact: bool,
    collisions: u32,
    min_obstacle_distance: f64,
    path_length: f64,
}

impl Vehicle {
    pub fn new(params: VehicleParams, position: Vector3<f64>, yaw: f64) -> Result<Self, SimError> {
        params.validate()?;
        Ok(Self {
            params,
            state: VehicleState {
                position,
                velocity: Vector3::zeros(),
                acceleration: Vector3::zeros(),
                yaw: wrap_angle(yaw),
                yaw_rate: 0.0,
            },
            setpoint: VelocitySetpoint::default(),
            unspent: 0.0,
            in_contact: false,
            collisions: 0,
            min_obstacle_distance: f64::INFINITY,
            path_length: 0.0,
        })
    }

    /// At the world's start, facing its start heading.
    pub fn at_start(params: VehicleParams, world: &World) -> Result<Self, SimError> {
        Self::new(params, world.start, world.start_yaw)
    }

    pub fn state(&self) -> &VehicleState {
        &self.state
    }

    /// Number of distinct contacts with the world so far.
    pub fn collisions(&self) -> u32 {
        self.collisions
    }

    /// Smallest distance from the vehicle centre to any obstacle surface (walls included,
    /// floor and ceiling not) seen at any step, metres.
    pub fn min_obstacle_distance(&self) -> f64 {
        self.min_obstacle_distance
    }

    /// Distance flown, metres.
    pub fn path_length(&self) -> f64 {
        self.path_length
    }

    /// Sets the setpoint, clamped to the limits. A non-finite value is refused (the old
    /// setpoint stays), as PX4 ignores such setpoints.
    pub fn set_setpoint(&mut self, setpoint: VelocitySetpoint) -> Result<(), SimError> {
        let v = setpoint.velocity;
        if !(v.iter().all(|c| c.is_finite()) && setpoint.yaw_rate.is_finite()) {
            return Err(SimError::BadSetpoint {
                velocity: [v.x, v.y, v.z],
                yaw_rate: setpoint.yaw_rate,
            });
        }
        let p = &self.params;
        let horizontal = v.xy().norm();
        let scale = if horizontal > p.max_horizontal_speed {
            p.max_horizontal_speed / horizontal
        } else {
            1.0
        };
        self.setpoint = VelocitySetpoint {
            velocity: Vector3::new(
                v.x * scale,
                v.y * scale,
                v.z.clamp(-p.max_vertical_speed, p.max_vertical_speed),
            ),
            yaw_rate: setpoint.yaw_rate.clamp(-p.max_yaw_rate, p.max_yaw_rate),
        };
        Ok(())
    }

    /// Advances simulated time by `duration` seconds in fixed steps; time not filling a whole
    /// step is carried over to the next call.
    pub fn advance(&mut self, world: &World, duration: f64) {
        if !(duration.is_finite() && duration > 0.0) {
            return;
        }
        self.unspent += duration;
        let step = self.params.step;
        // Tolerance so that 0.01 s is exactly two 0.005 s steps despite rounding.
        while self.unspent >= step * (1.0 - 1e-9) {
            self.unspent -= step;
            self.integrate(world, step);
        }
    }

    fn integrate(&mut self, world: &World, dt: f64) {
        let p = self.params;
        let s = &mut self.state;
        // Exact discretisation of dv/dt = (v_sp - v) / tau, then the acceleration limit.
        let gain = 1.0 - (-dt / p.velocity_time_constant).exp();
        let mut dv = (self.setpoint.velocity - s.velocity) * gain;
        let max_dv = p.max_acceleration * dt;
        if dv.norm() > max_dv {
            dv *= max_dv / dv.norm();
        }
        let old_velocity = s.velocity;
        let new_velocity = old_velocity + dv;
        let candidate = s.position + (old_velocity + new_velocity) * (dt / 2.0);

        let yaw_gain = 1.0 - (-dt / p.yaw_rate_time_constant).exp();
        s.yaw_rate += (self.setpoint.yaw_rate - s.yaw_rate) * yaw_gain;
        s.yaw = wrap_angle(s.yaw + s.yaw_rate * dt);

        if world.collides(&candidate, p.radius) {
            // A crash stops the vehicle where it last was free.
            if !self.in_contact {
                self.collisions += 1;
                self.in_contact = true;
            }
            s.velocity = Vector3::zeros();
            s.acceleration = Vector3::zeros();
        } else {
            self.path_length += (candidate - s.position).norm();
            s.position = candidate;
            s.velocity = new_velocity;
            s.acceleration = dv / dt;
        }
        let distance = world.distance_to_obstacles(&s.position);
        self.min_obstacle_distance = self.min_obstacle_distance.min(distance);
        if self.in_contact && !world.collides(&s.position, p.radius + CONTACT_RELEASE_MARGIN) {
            self.in_contact = false;
        }
    }

    /// Roll and pitch a multicopter needs for its current acceleration (it tilts toward it),
    /// radians, with the heading: for ODOMETRY and ATTITUDE_QUATERNION.
    pub fn attitude(&self) -> UnitQuaternion<f64> {
        let s = &self.state;
        let (sy, cy) = s.yaw.sin_cos();
        let forward = cy * s.acceleration.x + sy * s.acceleration.y;
        let right = -sy * s.acceleration.x + cy * s.acceleration.y;
        let pitch = (-forward).atan2(GRAVITY);
        let roll = right.atan2(GRAVITY);
        UnitQuaternion::from_euler_angles(roll, pitch, s.yaw)
    }
}

/// Wraps an angle to (-pi, pi].
pub fn wrap_angle(a: f64) -> f64 {
    use std::f64::consts::{PI, TAU};
    let w = (a + PI).rem_euclid(TAU) - PI;
    if w <= -PI {
        w + TAU
    } else {
        w
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::world::WorldBuilder;

    fn open_hall() -> World {
        WorldBuilder::room(0.0, -50.0, 200.0, 50.0, 40.0).finish("hall", 0)
    }

    #[test]
    fn velocity_follows_a_first_order_response_with_its_time_constant() {
        let world = open_hall();
        let params = VehicleParams::default();
        let tau = params.velocity_time_constant;
        let mut v = Vehicle::new(params, Vector3::new(10.0, 0.0, -20.0), 0.0).unwrap();
        // Small enough that the acceleration limit never binds (0.5 / 0.3 < 3 m/s^2).
        let command = 0.5;
        v.set_setpoint(VelocitySetpoint {
            velocity: Vector3::new(command, 0.0, 0.0),
            yaw_rate: 0.0,
        })
        .unwrap();
        v.advance(&world, tau);
        let at_tau = v.state().velocity.x;
        let expected = command * (1.0 - (-1.0f64).exp());
        assert!((at_tau - expected).abs() < 1e-6, "{at_tau} vs {expected}");
        v.advance(&world, 2.0 * tau);
        let at_3tau = v.state().velocity.x;
        assert!((at_3tau - command * (1.0 - (-3.0f64).exp())).abs() < 1e-6);
        v.advance(&world, 10.0 * tau);
        assert!((v.state().velocity.x - command).abs() < 1e-4);
        // Distance flown matches the integral of the response.
        let t = 13.0 * tau;
        let analytic = command * (t - tau * (1.0 - (-t / tau).exp()));
        assert!(
            (v.state().position.x - 10.0 - analytic).abs() < 1e-4,
            "position"
        );
        assert_eq!(v.collisions(), 0);
    }

    #[test]
    fn limits_clamp_speed_acceleration_and_yaw_rate() {
        let world = open_hall();
        let params = VehicleParams::default();
        let mut v = Vehicle::new(params, Vector3::new(10.0, 0.0, -20.0), 0.0).unwrap();
        v.set_setpoint(VelocitySetpoint {
            velocity: Vector3::new(30.0, 40.0, 9.0),
            yaw_rate: 100.0,
        })
        .unwrap();
        let sp = v.setpoint;
        assert!((sp.velocity.xy().norm() - params.max_horizontal_speed).abs() < 1e-12);
        assert!(
            (sp.velocity.y / sp.velocity.x - 4.0 / 3.0).abs() < 1e-12,
            "direction kept"
        );
        assert_eq!(sp.velocity.z, params.max_vertical_speed);
        assert_eq!(sp.yaw_rate, params.max_yaw_rate);
        v.advance(&world, 0.2);
        // Acceleration-limited at first: speed grows at most max_acceleration * t.
        let speed = v.state().velocity.norm();
        assert!(speed <= params.max_acceleration * 0.2 + 1e-9, "{speed}");
        assert!(speed > 0.9 * params.max_acceleration * 0.2, "{speed}");
        v.advance(&world, 5.0);
        assert!((v.state().velocity.xy().norm() - params.max_horizontal_speed).abs() < 1e-3);
        assert!((v.state().yaw_rate - params.max_yaw_rate).abs() < 1e-6);
        assert!(v.state().yaw > -std::f64::consts::PI && v.state().yaw <= std::f64::consts::PI);
        // Bad setpoints are refused and the old one stays.
        let bad = VelocitySetpoint {
            velocity: Vector3::new(f64::NAN, 0.0, 0.0),
            yaw_rate: 0.0,
        };
        assert!(v.set_setpoint(bad).is_err());
        assert_eq!(v.setpoint, sp);
    }

    #[test]
    fn flying_into_a_wall_is_one_collision_and_stops_the_vehicle() {
        // Room interior x in 0..10; the vehicle flies north into the x = 10 wall.
        let world = WorldBuilder::room(0.0, 0.0, 10.0, 4.0, 3.0).finish("room", 0);
        let mut v =
            Vehicle::new(VehicleParams::default(), Vector3::new(5.0, 2.0, -1.5), 0.0).unwrap();
        v.set_setpoint(VelocitySetpoint {
            velocity: Vector3::new(2.0, 0.0, 0.0),
            yaw_rate: 0.0,
        })
        .unwrap();
        v.advance(&world, 1.0);
        assert_eq!(v.collisions(), 0);
        v.advance(&world, 5.0);
        assert_eq!(
            v.collisions(),
            1,
            "pressing against the wall is one collision"
        );
        let x = v.state().position.x;
        assert!(
            x < 10.0 - 0.5 && x > 10.0 - 0.6,
            "stopped at the wall, x = {x}"
        );
        assert!(v.min_obstacle_distance() < 0.51 && v.min_obstacle_distance() >= 0.5);
        // Backing off and hitting it again is a second collision.
        v.set_setpoint(VelocitySetpoint {
            velocity: Vector3::new(-1.0, 0.0, 0.0),
            yaw_rate: 0.0,
        })
        .unwrap();
        v.advance(&world, 1.5);
        v.set_setpoint(VelocitySetpoint {
            velocity: Vector3::new(2.0, 0.0, 0.0),
            yaw_rate: 0.0,
        })
        .unwrap();
        v.advance(&world, 3.0);
        assert_eq!(v.collisions(), 2);
    }

    #[test]
    fn step_slicing_does_not_change_the_result() {
        let world = open_hall();
        let sp = VelocitySetpoint {
            velocity: Vector3::new(1.0, -0.5, 0.2),
            yaw_rate: 0.3,
        };
        let mut a = Vehicle::new(
            VehicleParams::default(),
            Vector3::new(10.0, 0.0, -20.0),
            0.0,
        )
        .unwrap();
        let mut b = a.clone();
        a.set_setpoint(sp).unwrap();
        b.set_setpoint(sp).unwrap();
        a.advance(&world, 2.0);
        for _ in 0..200 {
            b.advance(&world, 0.01);
        }
        assert!((a.state().position - b.state().position).norm() < 1e-9);
        assert!((a.state().yaw - b.state().yaw).abs() < 1e-9);
        assert!(VehicleParams {
            step: 0.0,
            ..VehicleParams::default()
        }
        .validate()
        .is_err());
    }

    #[test]
    fn attitude_tilts_toward_acceleration() {
        let world = open_hall();
        let mut v = Vehicle::new(
            VehicleParams::default(),
            Vector3::new(10.0, 0.0, -20.0),
            0.0,
        )
        .unwrap();
        v.set_setpoint(VelocitySetpoint {
            velocity: Vector3::new(2.0, 0.0, 0.0),
            yaw_rate: 0.0,
        })
        .unwrap();
        v.advance(&world, 0.1);
        let (roll, pitch, yaw) = v.attitude().euler_angles();
        assert!(pitch < -0.1, "nose down to accelerate forward: {pitch}");
        assert!(roll.abs() < 1e-9 && yaw.abs() < 1e-9);
        assert!((wrap_angle(3.0 * std::f64::consts::PI) - std::f64::consts::PI).abs() < 1e-12);
    }
}
