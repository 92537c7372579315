//! PX4 telemetry: pure parsing of the MAVLink messages we use into one typed [`Telemetry`] state.
//!
//! No I/O and no clock here: the caller passes the arrival time, so the same code serves the rx
//! thread, replay, and the simulator's tests.

use std::time::Instant;

use mavlink::dialects::common::{
    MavAutopilot, MavCmd, MavFrame, MavLandedState, MavMessage, MavModeFlag, MavResult, MavType,
    ATTITUDE_QUATERNION_DATA, EXTENDED_SYS_STATE_DATA, HEARTBEAT_DATA, LOCAL_POSITION_NED_DATA,
    ODOMETRY_DATA,
};
use mavlink::MavHeader;
use nalgebra::{Quaternion, UnitQuaternion, Vector3};

/// PX4's main modes, as carried in bits 16..24 of HEARTBEAT.custom_mode.
pub mod px4_mode {
    pub const MANUAL: u8 = 1;
    pub const ALTCTL: u8 = 2;
    pub const POSCTL: u8 = 3;
    pub const AUTO: u8 = 4;
    pub const ACRO: u8 = 5;
    pub const OFFBOARD: u8 = 6;
    pub const STABILIZED: u8 = 7;
    /// Sub modes of AUTO.
    pub const AUTO_LOITER: u8 = 3;
    pub const AUTO_LAND: u8 = 6;

    /// PX4 custom main mode from HEARTBEAT.custom_mode.
    pub fn main_mode(custom_mode: u32) -> u8 {
        ((custom_mode >> 16) & 0xFF) as u8
    }

    /// PX4 custom sub mode (meaningful in AUTO) from HEARTBEAT.custom_mode.
    pub fn sub_mode(custom_mode: u32) -> u8 {
        ((custom_mode >> 24) & 0xFF) as u8
    }

    /// PX4's name for a mode, as QGroundControl shows it (e.g. `AUTO.LOITER`).
    pub fn name(main_mode: u8, sub_mode: u8) -> String {
        let main = match main_mode {
            MANUAL => "MANUAL",
            ALTCTL => "ALTCTL",
            POSCTL => "POSCTL",
            AUTO => "AUTO",
            ACRO => "ACRO",
            OFFBOARD => "OFFBOARD",
            STABILIZED => "STABILIZED",
            other => return format!("mode {other}.{sub_mode}"),
        };
        match (main_mode, sub_mode) {
            (AUTO, AUTO_LOITER) => "AUTO.LOITER".into(),
            (AUTO, AUTO_LAND) => "AUTO.LAND".into(),
            (AUTO, sub) => format!("AUTO.{sub}"),
            _ => main.into(),
        }
    }
}

/// Where the vehicle is with respect to the ground (EXTENDED_SYS_STATE.landed_state).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
pub enum LandedState {
    #[default]
    Unknown,
    OnGround,
    InAir,
    Takeoff,
    Landing,
}

impl From<MavLandedState> for LandedState {
    fn from(state: MavLandedState) -> Self {
        match state {
            MavLandedState::MAV_LANDED_STATE_ON_GROUND => Self::OnGround,
            MavLandedState::MAV_LANDED_STATE_IN_AIR => Self::InAir,
            MavLandedState::MAV_LANDED_STATE_TAKEOFF => Self::Takeoff,
            MavLandedState::MAV_LANDED_STATE_LANDING => Self::Landing,
            _ => Self::Unknown,
        }
    }
}

/// Arrival time (monotonic, our clock) of the last accepted message of each kind.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
pub struct LastSeen {
    #[serde(with = "crate::time::stamp::option")]
    pub heartbeat: Option<Instant>,
    #[serde(with = "crate::time::stamp::option")]
    pub odometry: Option<Instant>,
    #[serde(with = "crate::time::stamp::option")]
    pub local_position: Option<Instant>,
    #[serde(with = "crate::time::stamp::option")]
    pub attitude: Option<Instant>,
    #[serde(with = "crate::time::stamp::option")]
    pub extended_sys_state: Option<Instant>,
    #[serde(with = "crate::time::stamp::option")]
    pub command_ack: Option<Instant>,
}

/// Everything we know about the vehicle, newest value of each quantity.
///
/// Position and velocity are in PX4's LOCAL_NED frame (metres, m/s); the attitude rotates the
/// body FRD frame into LOCAL_NED. The default is all zeros with the identity attitude.
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize, serde::Deserialize)]
pub struct Telemetry {
    pub position_ned: Vector3<f32>,
    pub velocity_ned: Vector3<f32>,
    pub attitude: UnitQuaternion<f32>,
    /// Heading in radians, from the attitude (ZYX Euler yaw).
    pub yaw: f32,
    /// Body rates (roll, pitch, yaw) in rad/s.
    pub body_rates: Vector3<f32>,
    pub armed: bool,
    /// PX4's main mode is OFFBOARD.
    pub offboard: bool,
    pub px4_main_mode: u8,
    pub px4_sub_mode: u8,
    pub landed_state: LandedState,
    /// The autopilot's clock in the last pose message (ODOMETRY time_usec or time_boot_ms * 1000).
    pub autopilot_time_us: u64,
    pub last: LastSeen,
    /// Messages from the target that carried a value we could not use (NaN pose, odd frame).
    pub rejected: u32,
}

/// The autopilot we listen to (the one we address); everything else on the link (a GCS, a
/// camera) is ignored.
pub use super::setpoint::Target as Source;

/// A reply to one of our commands.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CommandAck {
    pub command: MavCmd,
    pub result: MavResult,
    pub received: Instant,
}

/// What [`Telemetry::apply`] did with a message.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Applied {
    /// Not from our autopilot, or not a message we use.
    Ignored,
    /// The state was updated.
    Updated,
    /// From our autopilot but unusable (non-finite values, unsupported frame); counted.
    Rejected,
    /// A COMMAND_ACK: the state machine wants it.
    Ack(CommandAck),
}

impl Telemetry {
    /// Folds one received message into the state. `now` is its arrival time.
    pub fn apply(
        &mut self,
        header: &MavHeader,
        message: &MavMessage,
        source: Source,
        now: Instant,
    ) -> Applied {
        if header.system_id != u32::from(source.system_id)
            || header.component_id != source.component_id
        {
            return Applied::Ignored;
        }
        let applied = match message {
            MavMessage::HEARTBEAT(hb) => self.apply_heartbeat(hb, now),
            MavMessage::ODOMETRY(odom) => self.apply_odometry(odom, now),
            MavMessage::LOCAL_POSITION_NED(pos) => self.apply_local_position(pos, now),
            MavMessage::ATTITUDE_QUATERNION(att) => self.apply_attitude(att, now),
            MavMessage::EXTENDED_SYS_STATE(state) => self.apply_extended_sys_state(state, now),
            MavMessage::COMMAND_ACK(ack) => {
                self.last.command_ack = Some(now);
                Applied::Ack(CommandAck {
                    command: ack.command,
                    result: ack.result,
                    received: now,
                })
            }
            _ => Applied::Ignored,
        };
        if applied == Applied::Rejected {
            self.rejected = self.rejected.saturating_add(1);
        }
        applied
    }

    fn apply_heartbeat(&mut self, hb: &HEARTBEAT_DATA, now: Instant) -> Applied {
        // A component that is not an autopilot (e.g. a gimbal sharing component id 1 by mistake)
        // must not be able to fake "armed" or "offboard".
        if hb.autopilot == MavAutopilot::MAV_AUTOPILOT_INVALID
            || hb.mavtype == MavType::MAV_TYPE_GCS
        {
            return Applied::Ignored;
        }
        self.armed = hb
            .base_mode
            .contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED);
        let custom = hb
            .base_mode
            .contains(MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED);
        let mode = if custom { hb.custom_mode } else { 0 };
        self.px4_main_mode = px4_mode::main_mode(mode);
        self.px4_sub_mode = px4_mode::sub_mode(mode);
        self.offboard = self.px4_main_mode == px4_mode::OFFBOARD;
        self.last.heartbeat = Some(now);
        Applied::Updated
    }

    fn apply_odometry(&mut self, odom: &ODOMETRY_DATA, now: Instant) -> Applied {
        // PX4 reports pose in LOCAL_NED (or LOCAL_FRD without a heading reference).
        if !matches!(
            odom.frame_id,
            MavFrame::MAV_FRAME_LOCAL_NED | MavFrame::MAV_FRAME_LOCAL_FRD
        ) {
            return Applied::Rejected;
        }
        let position = Vector3::new(odom.x, odom.y, odom.z);
        let Some(attitude) = unit_quaternion(odom.q) else {
            return Applied::Rejected;
        };
        // The twist is expressed in child_frame_id: PX4 uses BODY_FRD.
        let velocity_child = Vector3::new(odom.vx, odom.vy, odom.vz);
        let velocity = match odom.child_frame_id {
            MavFrame::MAV_FRAME_BODY_FRD => attitude * velocity_child,
            MavFrame::MAV_FRAME_LOCAL_NED | MavFrame::MAV_FRAME_LOCAL_FRD => velocity_child,
            _ => return Applied::Rejected,
        };
        if !all_finite(&position) || !all_finite(&velocity) {
            return Applied::Rejected;
        }
        self.position_ned = position;
        self.velocity_ned = velocity;
        self.set_attitude(attitude, [odom.rollspeed, odom.pitchspeed, odom.yawspeed]);
        self.autopilot_time_us = odom.time_usec;
        self.last.odometry = Some(now);
        Applied::Updated
    }

    fn apply_local_position(&mut self, pos: &LOCAL_POSITION_NED_DATA, now: Instant) -> Applied {
        let position = Vector3::new(pos.x, pos.y, pos.z);
        let velocity = Vector3::new(pos.vx, pos.vy, pos.vz);
        if !all_finite(&position) || !all_finite(&velocity) {
            return Applied::Rejected;
        }
        self.position_ned = position;
        self.velocity_ned = velocity;
        self.autopilot_time_us = u64::from(pos.time_boot_ms) * 1000;
        self.last.local_position = Some(now);
        Applied::Updated
    }

    fn apply_attitude(&mut self, att: &ATTITUDE_QUATERNION_DATA, now: Instant) -> Applied {
        let Some(attitude) = unit_quaternion([att.q1, att.q2, att.q3, att.q4]) else {
            return Applied::Rejected;
        };
        self.set_attitude(attitude, [att.rollspeed, att.pitchspeed, att.yawspeed]);
        self.last.attitude = Some(now);
        Applied::Updated
    }

    fn apply_extended_sys_state(
        &mut self,
        state: &EXTENDED_SYS_STATE_DATA,
        now: Instant,
    ) -> Applied {
        self.landed_state = state.landed_state.into();
        self.last.extended_sys_state = Some(now);
        Applied::Updated
    }

    /// The attitude, its yaw, and the body rates if they are all finite.
    fn set_attitude(&mut self, attitude: UnitQuaternion<f32>, rates: [f32; 3]) {
        self.attitude = attitude;
        self.yaw = attitude.euler_angles().2;
        let rates = Vector3::from(rates);
        if all_finite(&rates) {
            self.body_rates = rates;
        }
    }

    /// When the freshest pose (ODOMETRY or LOCAL_POSITION_NED) arrived.
    pub fn last_pose(&self) -> Option<Instant> {
        self.last.odometry.max(self.last.local_position)
    }
}

/// MAVLink quaternions are (w, x, y, z); rejects non-finite or zero-length ones.
fn unit_quaternion(q: [f32; 4]) -> Option<UnitQuaternion<f32>> {
    let quaternion = Quaternion::new(q[0], q[1], q[2], q[3]);
    let norm = quaternion.norm();
    if !norm.is_finite() || norm < 1e-3 {
        return None;
    }
    Some(UnitQuaternion::from_quaternion(quaternion))
}

fn all_finite(v: &Vector3<f32>) -> bool {
    v.iter().all(|x| x.is_finite())
}

#[cfg(test)]
mod tests {
    use super::*;
    use mavlink::dialects::common::{MavState, MavVtolState, COMMAND_ACK_DATA};
    use std::time::Duration;

    const PX4: Source = Source {
        system_id: 1,
        component_id: 1,
    };

    fn header(system_id: u32, component_id: u8) -> MavHeader {
        MavHeader {
            system_id,
            component_id,
            sequence: 0,
        }
    }

    fn heartbeat(armed: bool, main_mode: u8) -> MavMessage {
        let mut base_mode = MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED;
        if armed {
            base_mode |= MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED;
        }
        MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            // PX4's custom_mode: the main mode in bits 16-23, sub mode 0.
            custom_mode: u32::from(main_mode) << 16,
            mavtype: MavType::MAV_TYPE_QUADROTOR,
            autopilot: MavAutopilot::MAV_AUTOPILOT_PX4,
            base_mode,
            system_status: MavState::MAV_STATE_ACTIVE,
            mavlink_version: 3,
        })
    }

    #[test]
    fn px4_custom_mode_bits() {
        // PX4 AUTO.LOITER: main 4, sub 3.
        let custom = (3u32 << 24) | (4 << 16);
        assert_eq!(px4_mode::main_mode(custom), px4_mode::AUTO);
        assert_eq!(px4_mode::sub_mode(custom), 3);
    }

    #[test]
    fn px4_modes_are_named_as_qgroundcontrol_names_them() {
        assert_eq!(
            px4_mode::name(px4_mode::AUTO, px4_mode::AUTO_LOITER),
            "AUTO.LOITER"
        );
        assert_eq!(
            px4_mode::name(px4_mode::AUTO, px4_mode::AUTO_LAND),
            "AUTO.LAND"
        );
        assert_eq!(px4_mode::name(px4_mode::OFFBOARD, 0), "OFFBOARD");
        assert_eq!(px4_mode::name(px4_mode::AUTO, 9), "AUTO.9");
        assert_eq!(px4_mode::name(42, 1), "mode 42.1");
    }

    #[test]
    fn heartbeat_sets_armed_and_offboard() {
        let t0 = crate::time::test_instant();
        let mut telemetry = Telemetry::default();
        let applied = telemetry.apply(&header(1, 1), &heartbeat(true, px4_mode::OFFBOARD), PX4, t0);
        assert_eq!(applied, Applied::Updated);
        assert!(telemetry.armed && telemetry.offboard);
        assert_eq!(telemetry.last.heartbeat, Some(t0));

        let t1 = t0 + Duration::from_secs(1);
        telemetry.apply(&header(1, 1), &heartbeat(false, px4_mode::POSCTL), PX4, t1);
        assert!(!telemetry.armed && !telemetry.offboard);
        assert_eq!(telemetry.px4_main_mode, px4_mode::POSCTL);
        assert_eq!(telemetry.last.heartbeat, Some(t1));
    }

    #[test]
    fn messages_from_other_systems_and_gcs_are_ignored() {
        let t0 = crate::time::test_instant();
        let mut telemetry = Telemetry::default();
        let offboard = heartbeat(true, px4_mode::OFFBOARD);
        assert_eq!(
            telemetry.apply(&header(2, 1), &offboard, PX4, t0),
            Applied::Ignored
        );
        assert_eq!(
            telemetry.apply(&header(1, 190), &offboard, PX4, t0),
            Applied::Ignored
        );
        let MavMessage::HEARTBEAT(mut gcs) = offboard else {
            unreachable!()
        };
        gcs.mavtype = MavType::MAV_TYPE_GCS;
        gcs.autopilot = MavAutopilot::MAV_AUTOPILOT_INVALID;
        let gcs = MavMessage::HEARTBEAT(gcs);
        assert_eq!(
            telemetry.apply(&header(1, 1), &gcs, PX4, t0),
            Applied::Ignored
        );
        assert_eq!(telemetry, Telemetry::default());
    }

    #[test]
    fn heartbeat_without_custom_mode_flag_is_not_offboard() {
        let mut telemetry = Telemetry::default();
        let MavMessage::HEARTBEAT(mut hb) = heartbeat(true, px4_mode::OFFBOARD) else {
            unreachable!()
        };
        hb.base_mode = MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED;
        telemetry.apply(
            &header(1, 1),
            &MavMessage::HEARTBEAT(hb),
            PX4,
            crate::time::test_instant(),
        );
        assert!(telemetry.armed);
        assert!(!telemetry.offboard);
    }

    fn odometry(yaw: f32, v_body: [f32; 3]) -> ODOMETRY_DATA {
        let q = UnitQuaternion::from_euler_angles(0.0, 0.0, yaw);
        ODOMETRY_DATA {
            time_usec: 12_345_678,
            frame_id: MavFrame::MAV_FRAME_LOCAL_NED,
            child_frame_id: MavFrame::MAV_FRAME_BODY_FRD,
            x: 1.5,
            y: -2.0,
            z: -3.25,
            q: [q.w, q.i, q.j, q.k],
            vx: v_body[0],
            vy: v_body[1],
            vz: v_body[2],
            rollspeed: 0.1,
            pitchspeed: -0.2,
            yawspeed: 0.3,
            ..ODOMETRY_DATA::default()
        }
    }

    #[test]
    fn odometry_rotates_body_velocity_into_ned() {
        let now = crate::time::test_instant();
        let mut telemetry = Telemetry::default();
        // Facing east (yaw +90 deg), flying forward at 2 m/s: that is +2 m/s east.
        let odom = odometry(std::f32::consts::FRAC_PI_2, [2.0, 0.0, 0.5]);
        let applied = telemetry.apply(&header(1, 1), &MavMessage::ODOMETRY(odom), PX4, now);
        assert_eq!(applied, Applied::Updated);
        assert_eq!(telemetry.position_ned, Vector3::new(1.5, -2.0, -3.25));
        assert!((telemetry.velocity_ned - Vector3::new(0.0, 2.0, 0.5)).norm() < 1e-5);
        assert!((telemetry.yaw - std::f32::consts::FRAC_PI_2).abs() < 1e-5);
        assert_eq!(telemetry.body_rates, Vector3::new(0.1, -0.2, 0.3));
        assert_eq!(telemetry.autopilot_time_us, 12_345_678);
        assert_eq!(telemetry.last.odometry, Some(now));
        assert_eq!(telemetry.last_pose(), Some(now));
    }

    #[test]
    fn odometry_with_ned_twist_is_taken_as_is() {
        let mut telemetry = Telemetry::default();
        let mut odom = odometry(1.0, [1.0, 2.0, 3.0]);
        odom.child_frame_id = MavFrame::MAV_FRAME_LOCAL_NED;
        telemetry.apply(
            &header(1, 1),
            &MavMessage::ODOMETRY(odom),
            PX4,
            crate::time::test_instant(),
        );
        assert_eq!(telemetry.velocity_ned, Vector3::new(1.0, 2.0, 3.0));
    }

    #[test]
    fn invalid_odometry_is_rejected_and_keeps_the_old_pose() {
        let now = crate::time::test_instant();
        let mut telemetry = Telemetry::default();
        telemetry.apply(
            &header(1, 1),
            &MavMessage::ODOMETRY(odometry(0.0, [0.0; 3])),
            PX4,
            now,
        );
        let before = telemetry;

        let mut nan = odometry(0.0, [0.0; 3]);
        nan.x = f32::NAN;
        let mut zero_q = odometry(0.0, [0.0; 3]);
        zero_q.q = [0.0; 4];
        let mut global = odometry(0.0, [0.0; 3]);
        global.frame_id = MavFrame::MAV_FRAME_GLOBAL;
        for bad in [nan, zero_q, global] {
            let later = now + Duration::from_millis(10);
            let applied = telemetry.apply(&header(1, 1), &MavMessage::ODOMETRY(bad), PX4, later);
            assert_eq!(applied, Applied::Rejected);
        }
        assert_eq!(telemetry.position_ned, before.position_ned);
        assert_eq!(telemetry.last.odometry, Some(now));
        assert_eq!(telemetry.rejected, 3);
    }

    #[test]
    fn local_position_attitude_and_landed_state() {
        let t0 = crate::time::test_instant();
        let mut telemetry = Telemetry::default();
        let pos = LOCAL_POSITION_NED_DATA {
            time_boot_ms: 4_000,
            x: 3.0,
            y: 4.0,
            z: -1.0,
            vx: 0.5,
            vy: -0.5,
            vz: 0.1,
        };
        telemetry.apply(&header(1, 1), &MavMessage::LOCAL_POSITION_NED(pos), PX4, t0);
        assert_eq!(telemetry.position_ned, Vector3::new(3.0, 4.0, -1.0));
        assert_eq!(telemetry.velocity_ned, Vector3::new(0.5, -0.5, 0.1));
        assert_eq!(telemetry.autopilot_time_us, 4_000_000);

        let q = UnitQuaternion::from_euler_angles(0.1, -0.2, -2.5);
        let att = ATTITUDE_QUATERNION_DATA {
            time_boot_ms: 4_010,
            q1: q.w,
            q2: q.i,
            q3: q.j,
            q4: q.k,
            rollspeed: 0.0,
            pitchspeed: 0.0,
            yawspeed: 1.0,
        };
        let t1 = t0 + Duration::from_millis(10);
        telemetry.apply(
            &header(1, 1),
            &MavMessage::ATTITUDE_QUATERNION(att),
            PX4,
            t1,
        );
        assert!((telemetry.yaw + 2.5).abs() < 1e-5, "yaw {}", telemetry.yaw);
        assert!(telemetry.attitude.angle_to(&q) < 1e-5);
        assert_eq!(telemetry.body_rates.z, 1.0);
        assert_eq!(telemetry.last.attitude, Some(t1));
        assert_eq!(telemetry.last_pose(), Some(t0));

        let state = EXTENDED_SYS_STATE_DATA {
            vtol_state: MavVtolState::MAV_VTOL_STATE_UNDEFINED,
            landed_state: MavLandedState::MAV_LANDED_STATE_IN_AIR,
        };
        telemetry.apply(
            &header(1, 1),
            &MavMessage::EXTENDED_SYS_STATE(state),
            PX4,
            t1,
        );
        assert_eq!(telemetry.landed_state, LandedState::InAir);
    }

    #[test]
    fn command_ack_is_handed_back() {
        let now = crate::time::test_instant();
        let mut telemetry = Telemetry::default();
        let ack = COMMAND_ACK_DATA {
            command: MavCmd::MAV_CMD_DO_SET_MODE,
            result: MavResult::MAV_RESULT_TEMPORARILY_REJECTED,
        };
        let applied = telemetry.apply(&header(1, 1), &MavMessage::COMMAND_ACK(ack), PX4, now);
        assert_eq!(
            applied,
            Applied::Ack(CommandAck {
                command: MavCmd::MAV_CMD_DO_SET_MODE,
                result: MavResult::MAV_RESULT_TEMPORARILY_REJECTED,
                received: now,
            })
        );
    }
}
