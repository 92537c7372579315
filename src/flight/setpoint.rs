//! Pure builders for everything we send PX4: velocity setpoints, our heartbeat, and commands.
//!
//! Kept free of I/O so the simulator's PX4 endpoint and the tests can build the same messages.

use std::time::Instant;

use mavlink::dialects::common::{
    MavAutopilot, MavCmd, MavFrame, MavMessage, MavModeFlag, MavState, MavType,
    PositionTargetTypemask, COMMAND_LONG_DATA, HEARTBEAT_DATA, SET_POSITION_TARGET_LOCAL_NED_DATA,
};

use super::telemetry::px4_mode;

/// A velocity and yaw-rate command in PX4's LOCAL_NED frame.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct VelocityCommand {
    /// North velocity, m/s.
    pub vn: f32,
    /// East velocity, m/s.
    pub ve: f32,
    /// Down velocity, m/s (positive descends).
    pub vd: f32,
    /// Yaw rate, rad/s (positive turns clockwise seen from above).
    pub yaw_rate: f32,
    /// When the producer made it (monotonic).
    #[serde(with = "crate::time::stamp")]
    pub stamp: Instant,
}

impl VelocityCommand {
    /// Hold: zero velocity and zero yaw rate.
    pub fn hold(stamp: Instant) -> Self {
        Self {
            vn: 0.0,
            ve: 0.0,
            vd: 0.0,
            yaw_rate: 0.0,
            stamp,
        }
    }

    pub fn is_finite(&self) -> bool {
        self.vn.is_finite()
            && self.ve.is_finite()
            && self.vd.is_finite()
            && self.yaw_rate.is_finite()
    }

    pub fn is_hold(&self) -> bool {
        self.vn == 0.0 && self.ve == 0.0 && self.vd == 0.0 && self.yaw_rate == 0.0
    }
}

/// A MAVLink system and component: who a message is addressed to.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Target {
    pub system_id: u8,
    pub component_id: u8,
}

/// The type_mask of our setpoints: ignore position, acceleration and yaw; use velocity and yaw
/// rate. Equals 1479.
pub fn velocity_yaw_rate_mask() -> PositionTargetTypemask {
    PositionTargetTypemask::POSITION_TARGET_TYPEMASK_X_IGNORE
        | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_Y_IGNORE
        | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_Z_IGNORE
        | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_AX_IGNORE
        | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_AY_IGNORE
        | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_AZ_IGNORE
        | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_YAW_IGNORE
}

/// SET_POSITION_TARGET_LOCAL_NED carrying `command` (velocity + yaw rate, LOCAL_NED).
/// `time_boot_ms` is our own uptime, which PX4 does not interpret.
pub fn velocity_setpoint(
    command: &VelocityCommand,
    target: Target,
    time_boot_ms: u32,
) -> MavMessage {
    MavMessage::SET_POSITION_TARGET_LOCAL_NED(SET_POSITION_TARGET_LOCAL_NED_DATA {
        time_boot_ms,
        target_system: target.system_id,
        target_component: target.component_id,
        coordinate_frame: MavFrame::MAV_FRAME_LOCAL_NED,
        type_mask: velocity_yaw_rate_mask(),
        vx: command.vn,
        vy: command.ve,
        vz: command.vd,
        yaw_rate: command.yaw_rate,
        // Position, acceleration and yaw 0: the type mask tells PX4 to ignore them.
        ..Default::default()
    })
}

/// Reads a velocity + yaw-rate setpoint back, as PX4 (or the simulator's PX4) would: only
/// LOCAL_NED with exactly our type_mask is understood; the error says what arrived.
pub fn velocity_from_setpoint(
    setpoint: &SET_POSITION_TARGET_LOCAL_NED_DATA,
    stamp: Instant,
) -> Result<VelocityCommand, String> {
    if setpoint.coordinate_frame != MavFrame::MAV_FRAME_LOCAL_NED {
        return Err(format!(
            "frame {:?}: expected MAV_FRAME_LOCAL_NED",
            setpoint.coordinate_frame
        ));
    }
    if setpoint.type_mask != velocity_yaw_rate_mask() {
        return Err(format!(
            "type_mask {}: expected {} (velocity + yaw rate)",
            setpoint.type_mask.bits(),
            velocity_yaw_rate_mask().bits()
        ));
    }
    let command = VelocityCommand {
        vn: setpoint.vx,
        ve: setpoint.vy,
        vd: setpoint.vz,
        yaw_rate: setpoint.yaw_rate,
        stamp,
    };
    if !command.is_finite() {
        return Err(format!("non-finite velocity or yaw rate: {command:?}"));
    }
    Ok(command)
}

/// Our HEARTBEAT: an onboard controller, not an autopilot, so PX4 and GCSs do not mistake us
/// for a vehicle.
pub fn companion_heartbeat() -> MavMessage {
    MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        custom_mode: 0,
        mavtype: MavType::MAV_TYPE_ONBOARD_CONTROLLER,
        autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
        base_mode: MavModeFlag::empty(),
        system_status: MavState::MAV_STATE_ACTIVE,
        mavlink_version: 3,
    })
}

/// A COMMAND_LONG with up to seven parameters (the missing ones 0).
pub fn command_long(
    target: Target,
    command: MavCmd,
    confirmation: u8,
    params: &[f32],
) -> MavMessage {
    let params: [f32; 7] = std::array::from_fn(|i| params.get(i).copied().unwrap_or(0.0));
    MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
        target_system: target.system_id,
        target_component: target.component_id,
        command,
        confirmation,
        param1: params[0],
        param2: params[1],
        param3: params[2],
        param4: params[3],
        param5: params[4],
        param6: params[5],
        param7: params[6],
    })
}

/// The interval in microseconds for a rate in Hz, as MAV_CMD_SET_MESSAGE_INTERVAL wants it
/// (-1 disables the stream, 0 restores the default; we only ask for positive rates).
pub fn interval_us(rate_hz: f64) -> f32 {
    (1.0e6 / rate_hz) as f32
}

/// MAV_CMD_SET_MESSAGE_INTERVAL: stream `message_id` at `rate_hz`.
pub fn set_message_interval(
    target: Target,
    message_id: u32,
    rate_hz: f64,
    confirmation: u8,
) -> MavMessage {
    // Message ids up to 2^24 are exact in f32.
    command_long(
        target,
        MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
        confirmation,
        &[message_id as f32, interval_us(rate_hz)],
    )
}

/// MAV_CMD_DO_SET_MODE into a PX4 custom mode: param1 = custom mode enabled (1), param2 = the
/// main mode, param3 = the sub mode (meaningful in AUTO).
fn set_mode(target: Target, main_mode: u8, sub_mode: u8, confirmation: u8) -> MavMessage {
    command_long(
        target,
        MavCmd::MAV_CMD_DO_SET_MODE,
        confirmation,
        &[
            MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED.bits() as f32,
            f32::from(main_mode),
            f32::from(sub_mode),
        ],
    )
}

/// MAV_CMD_DO_SET_MODE into PX4 OFFBOARD (main mode 6).
pub fn set_mode_offboard(target: Target, confirmation: u8) -> MavMessage {
    set_mode(target, px4_mode::OFFBOARD, 0, confirmation)
}

/// MAV_CMD_DO_SET_MODE into a PX4 AUTO sub mode (`px4_mode::AUTO_LOITER`, `AUTO_LAND`).
pub fn set_mode_auto(target: Target, sub_mode: u8, confirmation: u8) -> MavMessage {
    set_mode(target, px4_mode::AUTO, sub_mode, confirmation)
}

/// MAV_CMD_COMPONENT_ARM_DISARM: param1 = 1 arms, 0 disarms (param2 = 0: no force).
pub fn arm_disarm(target: Target, arm: bool, confirmation: u8) -> MavMessage {
    command_long(
        target,
        MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
        confirmation,
        &[if arm { 1.0 } else { 0.0 }],
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    const PX4: Target = Target {
        system_id: 1,
        component_id: 1,
    };

    #[test]
    fn type_mask_is_velocity_and_yaw_rate() {
        assert_eq!(velocity_yaw_rate_mask().bits(), 1479);
    }

    #[test]
    fn setpoint_carries_the_command_in_local_ned() {
        let command = VelocityCommand {
            vn: 1.0,
            ve: -0.5,
            vd: 0.25,
            yaw_rate: 0.3,
            stamp: crate::time::test_instant(),
        };
        let MavMessage::SET_POSITION_TARGET_LOCAL_NED(sp) = velocity_setpoint(&command, PX4, 777)
        else {
            panic!("wrong message");
        };
        assert_eq!(sp.coordinate_frame, MavFrame::MAV_FRAME_LOCAL_NED);
        assert_eq!(sp.type_mask.bits(), 1479);
        assert_eq!((sp.vx, sp.vy, sp.vz, sp.yaw_rate), (1.0, -0.5, 0.25, 0.3));
        assert_eq!((sp.target_system, sp.target_component), (1, 1));
        assert_eq!(sp.time_boot_ms, 777);
    }

    #[test]
    fn setpoint_round_trips_through_the_wire_format() {
        use mavlink::{MavlinkVersion, Message};
        let command = VelocityCommand {
            vn: -1.25,
            ve: 0.5,
            vd: -0.1,
            yaw_rate: -0.7,
            stamp: crate::time::test_instant(),
        };
        let message = velocity_setpoint(&command, PX4, 1);
        let mut payload = [0u8; 255];
        let len = message.ser(MavlinkVersion::V2, &mut payload);
        let decoded =
            MavMessage::parse(MavlinkVersion::V2, message.message_id(), &payload[..len]).unwrap();
        let MavMessage::SET_POSITION_TARGET_LOCAL_NED(sp) = decoded else {
            panic!("decoded {decoded:?}");
        };
        assert_eq!(velocity_from_setpoint(&sp, command.stamp), Ok(command));

        let mut body = sp.clone();
        body.coordinate_frame = MavFrame::MAV_FRAME_BODY_FRD;
        let error = velocity_from_setpoint(&body, command.stamp).unwrap_err();
        assert!(error.contains("MAV_FRAME_BODY_FRD"), "{error}");
        let mut position = sp.clone();
        position.type_mask = PositionTargetTypemask::empty();
        let error = velocity_from_setpoint(&position, command.stamp).unwrap_err();
        assert!(error.starts_with("type_mask 0"), "{error}");
        let mut nan = sp;
        nan.vz = f32::NAN;
        assert!(velocity_from_setpoint(&nan, command.stamp).is_err());
    }

    #[test]
    fn hold_is_zero_and_finite() {
        let hold = VelocityCommand::hold(crate::time::test_instant());
        assert!(hold.is_hold() && hold.is_finite());
        let nan = VelocityCommand {
            yaw_rate: f32::NAN,
            ..hold
        };
        assert!(!nan.is_finite());
    }

    #[test]
    fn heartbeat_is_an_onboard_controller() {
        let MavMessage::HEARTBEAT(hb) = companion_heartbeat() else {
            panic!("wrong message");
        };
        assert_eq!(hb.mavtype, MavType::MAV_TYPE_ONBOARD_CONTROLLER);
        assert_eq!(hb.autopilot, MavAutopilot::MAV_AUTOPILOT_INVALID);
    }

    #[test]
    fn commands_have_px4_parameters() {
        let MavMessage::COMMAND_LONG(mode) = set_mode_offboard(PX4, 0) else {
            panic!("wrong message");
        };
        assert_eq!(mode.command, MavCmd::MAV_CMD_DO_SET_MODE);
        assert_eq!((mode.param1, mode.param2), (1.0, 6.0));

        let MavMessage::COMMAND_LONG(arm) = arm_disarm(PX4, true, 2) else {
            panic!("wrong message");
        };
        assert_eq!(arm.command, MavCmd::MAV_CMD_COMPONENT_ARM_DISARM);
        assert_eq!((arm.param1, arm.confirmation), (1.0, 2));

        let MavMessage::COMMAND_LONG(interval) = set_message_interval(PX4, 331, 50.0, 0) else {
            panic!("wrong message");
        };
        assert_eq!(interval.command, MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL);
        assert_eq!((interval.param1, interval.param2), (331.0, 20_000.0));
    }
}
