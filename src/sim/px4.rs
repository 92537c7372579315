//! A simulated PX4 autopilot as the runtime sees it over MAVLink: heartbeats with PX4 custom
//! modes, COMMAND_ACK for arming, mode and message-interval commands, PX4's offboard rules and
//! telemetry streams at PX4-like default rates.
//!
//! [`Px4Sim`] is the pure rule engine: every call takes the simulated time explicitly, so the
//! rules are unit-tested without sleeping. [`Px4Endpoint`] serves it on a UDP loopback socket
//! (the runtime connects with `udpout:127.0.0.1:PORT`).
//!
//! PX4 rules modelled (PX4 v1.14 commander behaviour, simplified):
//! - OFFBOARD is accepted only while setpoints stream: the last one is younger than
//!   [`Px4Rules::stream_timeout`] (PX4 wants more than 2 Hz) and the stream has lasted
//!   [`Px4Rules::stream_warmup`]; otherwise `MAV_RESULT_TEMPORARILY_REJECTED`.
//! - In OFFBOARD, no setpoint for [`Px4Rules::offboard_loss_timeout`] (PX4's COM_OF_LOSS_T,
//!   1 s here) switches to AUTO.LOITER (hold position), as with COM_OBL_RC_ACT without RC.
//! - The vehicle follows velocity + yaw-rate setpoints only while armed in OFFBOARD; in every
//!   other mode it holds (zero velocity, zero yaw rate).
//! - Simplification: the simulated vehicle spawns hovering at flight altitude, so arming needs no
//!   take-off and the landed state is IN_AIR once armed.

use std::io;
use std::net::{SocketAddr, UdpSocket};
use std::time::{Duration, Instant, SystemTime};

use mavlink::dialects::common::{
    MavAutopilot, MavCmd, MavFrame, MavLandedState, MavMessage, MavModeFlag, MavResult, MavState,
    MavType, MavVtolState, ATTITUDE_QUATERNION_DATA, COMMAND_ACK_DATA, COMMAND_LONG_DATA,
    EXTENDED_SYS_STATE_DATA, HEARTBEAT_DATA, LOCAL_POSITION_NED_DATA, ODOMETRY_DATA,
};
use mavlink::MavHeader;
use nalgebra::{UnitQuaternion, Vector3};

use crate::flight::setpoint::velocity_from_setpoint;
use crate::flight::telemetry::px4_mode;
use crate::time::{Clock, ClockRef};

use super::vehicle::{VehicleState, VelocitySetpoint};

/// Message ids of the streams the simulated PX4 sends.
const HEARTBEAT_ID: u32 = 0;
const LOCAL_POSITION_NED_ID: u32 = 32;
const ATTITUDE_QUATERNION_ID: u32 = 31;
const EXTENDED_SYS_STATE_ID: u32 = 245;
const ODOMETRY_ID: u32 = 331;

/// The offboard rules' time constants.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Px4Rules {
    /// A stream counts as alive while its last setpoint is younger than this (PX4: > 2 Hz).
    pub stream_timeout: Duration,
    /// How long setpoints must have streamed before OFFBOARD is accepted.
    pub stream_warmup: Duration,
    /// COM_OF_LOSS_T: OFFBOARD is left after this long without a setpoint.
    pub offboard_loss_timeout: Duration,
}

impl Default for Px4Rules {
    fn default() -> Self {
        Self {
            stream_timeout: Duration::from_millis(500),
            stream_warmup: Duration::from_millis(500),
            offboard_loss_timeout: Duration::from_secs(1),
        }
    }
}

/// A telemetry stream with its PX4 default rate and the rate in force.
#[derive(Debug, Clone, Copy)]
struct Stream {
    message_id: u32,
    default_interval: Duration,
    /// `None` = disabled by SET_MESSAGE_INTERVAL -1.
    interval: Option<Duration>,
    next_due: Duration,
}

/// Counters for the summary and the tests.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Px4Stats {
    pub setpoints: u64,
    pub rejected_setpoints: u64,
    pub commands: u64,
    pub offboard_accepted: u64,
    pub offboard_rejected: u64,
    pub offboard_losses: u64,
    /// Longest gap between the arrivals of two setpoints in the injected time, and when it
    /// ended (the kernel's receive stamps where the endpoint has them).
    pub max_setpoint_gap: Duration,
    pub max_setpoint_gap_at: Duration,
}

/// PX4's MAVLink identity, as on a real link.
pub const PX4_HEADER: MavHeader = MavHeader {
    system_id: 1,
    component_id: 1,
    sequence: 0,
};

/// The rule engine of the simulated PX4.
#[derive(Debug, Clone)]
pub struct Px4Sim {
    rules: Px4Rules,
    armed: bool,
    main_mode: u8,
    sub_mode: u8,
    stream_started: Option<Duration>,
    last_setpoint_at: Option<Duration>,
    last_setpoint_arrived: Option<Duration>,
    last_setpoint: VelocitySetpoint,
    streams: [Stream; 5],
    stats: Px4Stats,
    /// The instant sim time zero stands for, to stamp decoded setpoints.
    epoch: Instant,
}

fn stream(message_id: u32, rate_hz: f64) -> Stream {
    let interval = Duration::from_secs_f64(1.0 / rate_hz);
    Stream {
        message_id,
        default_interval: interval,
        interval: Some(interval),
        next_due: Duration::ZERO,
    }
}

impl Px4Sim {
    /// Disarmed in POSCTL, streaming at PX4's defaults for a companion link (HEARTBEAT 1 Hz,
    /// ATTITUDE_QUATERNION 50 Hz, ODOMETRY 30 Hz, LOCAL_POSITION_NED 30 Hz,
    /// EXTENDED_SYS_STATE 5 Hz).
    pub fn new(rules: Px4Rules) -> Self {
        Self {
            rules,
            armed: false,
            main_mode: px4_mode::POSCTL,
            sub_mode: 0,
            stream_started: None,
            last_setpoint_at: None,
            last_setpoint_arrived: None,
            last_setpoint: VelocitySetpoint::default(),
            streams: [
                stream(HEARTBEAT_ID, 1.0),
                stream(ATTITUDE_QUATERNION_ID, 50.0),
                stream(ODOMETRY_ID, 30.0),
                stream(LOCAL_POSITION_NED_ID, 30.0),
                stream(EXTENDED_SYS_STATE_ID, 5.0),
            ],
            stats: Px4Stats::default(),
            epoch: crate::time::MonotonicClock::new().zero(),
        }
    }

    pub fn armed(&self) -> bool {
        self.armed
    }

    pub fn main_mode(&self) -> u8 {
        self.main_mode
    }

    pub fn sub_mode(&self) -> u8 {
        self.sub_mode
    }

    pub fn in_offboard(&self) -> bool {
        self.main_mode == px4_mode::OFFBOARD
    }

    pub fn stats(&self) -> Px4Stats {
        self.stats
    }

    /// What the vehicle should track now: the last setpoint while armed in OFFBOARD, else hold.
    pub fn vehicle_setpoint(&self) -> VelocitySetpoint {
        if self.armed && self.in_offboard() {
            self.last_setpoint
        } else {
            VelocitySetpoint::default()
        }
    }

    fn streaming(&self, now: Duration) -> bool {
        match (self.stream_started, self.last_setpoint_at) {
            (Some(started), Some(last)) => {
                now.saturating_sub(last) <= self.rules.stream_timeout
                    && now.saturating_sub(started) >= self.rules.stream_warmup
            }
            _ => false,
        }
    }

    fn set_mode(&mut self, main_mode: u8, sub_mode: u8) {
        (self.main_mode, self.sub_mode) = (main_mode, sub_mode);
    }

    /// Applies the time-driven rules (offboard loss). Call before reading the setpoint.
    pub fn tick(&mut self, now: Duration) {
        if !self.in_offboard() {
            return;
        }
        let silent_for = self
            .last_setpoint_at
            .map_or(Duration::MAX, |last| now.saturating_sub(last));
        if silent_for > self.rules.offboard_loss_timeout {
            self.stats.offboard_losses += 1;
            self.set_mode(px4_mode::AUTO, px4_mode::AUTO_LOITER);
        }
    }

    /// Handles one received message; returns the reply (a COMMAND_ACK) if there is one.
    pub fn handle(&mut self, message: &MavMessage, now: Duration) -> Option<MavMessage> {
        self.handle_arrived(message, now, now)
    }

    /// [`Self::handle`] for a message read at `now` that arrived at `arrived` (sim time): the
    /// rules run at `now`, the setpoint stream's gap is measured between arrivals.
    pub fn handle_arrived(
        &mut self,
        message: &MavMessage,
        now: Duration,
        arrived: Duration,
    ) -> Option<MavMessage> {
        match message {
            MavMessage::SET_POSITION_TARGET_LOCAL_NED(data) => {
                // The rules run on sim time; the stamp only says when it arrived.
                match velocity_from_setpoint(data, self.epoch + now) {
                    Ok(command) => self.on_setpoint(
                        VelocitySetpoint {
                            velocity: Vector3::new(
                                f64::from(command.vn),
                                f64::from(command.ve),
                                f64::from(command.vd),
                            ),
                            yaw_rate: f64::from(command.yaw_rate),
                        },
                        now,
                        arrived,
                    ),
                    Err(why) => {
                        self.stats.rejected_setpoints += 1;
                        tracing::debug!("simulated PX4 ignores a setpoint: {why}");
                    }
                }
                None
            }
            MavMessage::COMMAND_LONG(command) => Some(self.on_command(command, now)),
            _ => None,
        }
    }

    fn on_setpoint(&mut self, setpoint: VelocitySetpoint, now: Duration, arrived: Duration) {
        self.stats.setpoints += 1;
        if let Some(last) = self.last_setpoint_arrived {
            let gap = arrived.saturating_sub(last);
            if gap > self.stats.max_setpoint_gap {
                self.stats.max_setpoint_gap = gap;
                self.stats.max_setpoint_gap_at = arrived;
            }
        }
        self.last_setpoint_arrived = Some(arrived);
        match self.last_setpoint_at {
            Some(last) => {
                let gap = now.saturating_sub(last);
                if gap > self.rules.stream_timeout {
                    self.stream_started = Some(now);
                }
            }
            None => self.stream_started = Some(now),
        }
        self.last_setpoint_at = Some(now);
        self.last_setpoint = setpoint;
    }

    fn on_command(&mut self, command: &COMMAND_LONG_DATA, now: Duration) -> MavMessage {
        self.stats.commands += 1;
        let result = match command.command {
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM => {
                self.armed = command.param1 >= 0.5;
                MavResult::MAV_RESULT_ACCEPTED
            }
            MavCmd::MAV_CMD_DO_SET_MODE => self.on_set_mode(command, now),
            MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL => self.on_message_interval(command, now),
            _ => MavResult::MAV_RESULT_UNSUPPORTED,
        };
        MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
            command: command.command,
            result,
        })
    }

    fn on_set_mode(&mut self, command: &COMMAND_LONG_DATA, now: Duration) -> MavResult {
        let custom = MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED.bits() as f32;
        if command.param1 != custom || !(0.0..=255.0).contains(&command.param2) {
            return MavResult::MAV_RESULT_DENIED;
        }
        let main_mode = command.param2 as u8;
        match main_mode {
            px4_mode::OFFBOARD => {
                if self.streaming(now) {
                    self.stats.offboard_accepted += 1;
                    self.set_mode(px4_mode::OFFBOARD, 0);
                    MavResult::MAV_RESULT_ACCEPTED
                } else {
                    self.stats.offboard_rejected += 1;
                    MavResult::MAV_RESULT_TEMPORARILY_REJECTED
                }
            }
            px4_mode::POSCTL | px4_mode::ALTCTL | px4_mode::MANUAL => {
                self.set_mode(main_mode, 0);
                MavResult::MAV_RESULT_ACCEPTED
            }
            px4_mode::AUTO => {
                let sub = if (0.0..=255.0).contains(&command.param3) {
                    command.param3 as u8
                } else {
                    px4_mode::AUTO_LOITER
                };
                self.set_mode(px4_mode::AUTO, sub);
                MavResult::MAV_RESULT_ACCEPTED
            }
            _ => MavResult::MAV_RESULT_DENIED,
        }
    }

    fn on_message_interval(&mut self, command: &COMMAND_LONG_DATA, now: Duration) -> MavResult {
        let message_id = command.param1;
        let Some(stream) = self
            .streams
            .iter_mut()
            .find(|s| s.message_id as f32 == message_id)
        else {
            return MavResult::MAV_RESULT_DENIED;
        };
        let interval_us = command.param2;
        stream.interval = if interval_us == 0.0 {
            Some(stream.default_interval)
        } else if interval_us < 0.0 {
            None
        } else if interval_us.is_finite() {
            // PX4 caps streams at the link's update rate; 1 kHz is plenty here.
            Some(Duration::from_micros(interval_us.max(1000.0) as u64))
        } else {
            return MavResult::MAV_RESULT_DENIED;
        };
        stream.next_due = now;
        MavResult::MAV_RESULT_ACCEPTED
    }

    /// Appends the telemetry due at `now` for a vehicle in `state` with `attitude`.
    pub fn telemetry_due(
        &mut self,
        now: Duration,
        state: &VehicleState,
        attitude: &UnitQuaternion<f64>,
        out: &mut Vec<MavMessage>,
    ) {
        for i in 0..self.streams.len() {
            let Some(interval) = self.streams[i].interval else {
                continue;
            };
            if now < self.streams[i].next_due {
                continue;
            }
            // Keep the cadence; after a long pause restart from now rather than bursting.
            let next = self.streams[i].next_due + interval;
            self.streams[i].next_due = if next <= now { now + interval } else { next };
            let message = self.message(self.streams[i].message_id, now, state, attitude);
            out.push(message);
        }
    }

    /// This PX4's HEARTBEAT.
    pub fn heartbeat(&self) -> MavMessage {
        let mut base_mode = MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED;
        if self.armed {
            base_mode |= MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED;
        }
        MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode: (u32::from(self.sub_mode) << 24) | (u32::from(self.main_mode) << 16),
            mavtype: MavType::MAV_TYPE_QUADROTOR,
            autopilot: MavAutopilot::MAV_AUTOPILOT_PX4,
            base_mode,
            system_status: if self.armed {
                MavState::MAV_STATE_ACTIVE
            } else {
                MavState::MAV_STATE_STANDBY
            },
            mavlink_version: 3,
        })
    }

    fn message(
        &self,
        message_id: u32,
        now: Duration,
        state: &VehicleState,
        attitude: &UnitQuaternion<f64>,
    ) -> MavMessage {
        let q = attitude.cast::<f32>();
        let p = state.position.cast::<f32>();
        let v = state.velocity.cast::<f32>();
        let time_boot_ms = now.as_millis() as u32;
        match message_id {
            ATTITUDE_QUATERNION_ID => MavMessage::ATTITUDE_QUATERNION(ATTITUDE_QUATERNION_DATA {
                time_boot_ms,
                q1: q.w,
                q2: q.i,
                q3: q.j,
                q4: q.k,
                yawspeed: state.yaw_rate as f32,
                ..ATTITUDE_QUATERNION_DATA::default()
            }),
            ODOMETRY_ID => {
                // PX4 sends the twist in BODY_FRD.
                let v_body = q.inverse() * v;
                MavMessage::ODOMETRY(ODOMETRY_DATA {
                    time_usec: now.as_micros() as u64,
                    frame_id: MavFrame::MAV_FRAME_LOCAL_NED,
                    child_frame_id: MavFrame::MAV_FRAME_BODY_FRD,
                    x: p.x,
                    y: p.y,
                    z: p.z,
                    q: [q.w, q.i, q.j, q.k],
                    vx: v_body.x,
                    vy: v_body.y,
                    vz: v_body.z,
                    yawspeed: state.yaw_rate as f32,
                    ..ODOMETRY_DATA::default()
                })
            }
            LOCAL_POSITION_NED_ID => MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
                time_boot_ms,
                x: p.x,
                y: p.y,
                z: p.z,
                vx: v.x,
                vy: v.y,
                vz: v.z,
            }),
            EXTENDED_SYS_STATE_ID => MavMessage::EXTENDED_SYS_STATE(EXTENDED_SYS_STATE_DATA {
                vtol_state: MavVtolState::MAV_VTOL_STATE_UNDEFINED,
                landed_state: if self.armed {
                    MavLandedState::MAV_LANDED_STATE_IN_AIR
                } else {
                    MavLandedState::MAV_LANDED_STATE_ON_GROUND
                },
            }),
            _ => self.heartbeat(),
        }
    }
}

/// When a datagram read at `read_at` arrived, since `zero` on the same clock: its age by the
/// calendar the kernel stamped it with (`stamp`, `calendar_now`), taken from `read_at`. The
/// calendar may be stepped between two datagrams (a resumed virtual machine stepped it by
/// seconds), which the stamps alone would count as a gap; and an age is at most the time since
/// the socket was last read empty (`drained_at`), which bounds the error of a step during the
/// wait to one read period.
fn arrival_since(
    zero: Instant,
    read_at: Instant,
    drained_at: Option<Instant>,
    stamp: SystemTime,
    calendar_now: SystemTime,
) -> Duration {
    let waited = drained_at.map_or(Duration::MAX, |at| read_at.saturating_duration_since(at));
    let age = calendar_now
        .duration_since(stamp)
        .unwrap_or(Duration::ZERO)
        .min(waited);
    read_at.saturating_duration_since(zero).saturating_sub(age)
}

/// [`Px4Sim`] served on a UDP loopback socket; pumped by its owner (no thread of its own), so
/// lock-step runs decide when it sees messages and when time moves.
pub struct Px4Endpoint {
    pub sim: Px4Sim,
    socket: UdpSocket,
    peer: Option<SocketAddr>,
    header: MavHeader,
    buffer: Vec<u8>,
    outgoing: Vec<MavMessage>,
    /// When datagrams carry the kernel's receive stamps: the clock the sim follows and the
    /// sim's time zero on it.
    stamped: Option<(ClockRef, Instant)>,
    /// On that clock, when the socket was last read empty: no datagram read now arrived
    /// earlier.
    drained_at: Option<Instant>,
    pub send_errors: u64,
}

impl Px4Endpoint {
    /// Binds `127.0.0.1:port` (0 = any free port).
    pub fn bind(port: u16, rules: Px4Rules) -> io::Result<Self> {
        let socket = UdpSocket::bind(("127.0.0.1", port))?;
        socket.set_nonblocking(true)?;
        Ok(Self {
            sim: Px4Sim::new(rules),
            socket,
            peer: None,
            header: PX4_HEADER,
            buffer: vec![0; 2048],
            outgoing: Vec::with_capacity(16),
            stamped: None,
            drained_at: None,
            send_errors: 0,
        })
    }

    pub fn local_addr(&self) -> io::Result<SocketAddr> {
        self.socket.local_addr()
    }

    /// Measures the setpoint stream by the kernel's receive stamps, for a sim that follows
    /// `clock` from `sim_zero`: a setpoint read a step late (or after a stall of the sim loop)
    /// still counts when it arrived.
    pub fn stamp_arrivals(&mut self, clock: ClockRef, sim_zero: Instant) -> io::Result<()> {
        super::arrival::enable(&self.socket)?;
        self.stamped = Some((clock, sim_zero));
        Ok(())
    }

    /// When a datagram stamped `stamp` arrived, in sim time (see [`arrival_since`]).
    fn arrival_of(&self, stamp: SystemTime) -> Option<Duration> {
        let (clock, zero) = self.stamped.as_ref()?;
        Some(arrival_since(
            *zero,
            clock.now(),
            self.drained_at,
            stamp,
            crate::time::system_calendar(),
        ))
    }

    /// The `connection` string the runtime uses to reach this endpoint.
    pub fn connection_string(&self) -> io::Result<String> {
        Ok(format!("udpout:{}", self.local_addr()?))
    }

    /// Receives everything pending, applies the rules at `now` and sends replies and the
    /// telemetry due. Returns how many setpoints arrived.
    pub fn pump(
        &mut self,
        now: Duration,
        state: &VehicleState,
        attitude: &UnitQuaternion<f64>,
    ) -> u64 {
        let before = self.sim.stats().setpoints;
        loop {
            let received = match super::arrival::recv_stamped(&self.socket, &mut self.buffer) {
                Ok(received) => received,
                Err(e) if e.kind() == io::ErrorKind::WouldBlock => {
                    self.drained_at = self.stamped.as_ref().map(|(clock, _)| clock.now());
                    break;
                }
                Err(_) => break,
            };
            self.peer = Some(received.from);
            let arrived = received
                .arrived
                .and_then(|stamp| self.arrival_of(stamp))
                .unwrap_or(now);
            let mut reader = mavlink::MavlinkReader::new(&self.buffer[..received.len]);
            while let Ok((_, message)) = reader.read_any_message::<MavMessage>() {
                if let Some(reply) = self.sim.handle_arrived(&message, now, arrived) {
                    self.outgoing.push(reply);
                }
            }
        }
        self.sim.tick(now);
        self.sim
            .telemetry_due(now, state, attitude, &mut self.outgoing);
        let outgoing = std::mem::take(&mut self.outgoing);
        for message in &outgoing {
            self.send(message);
        }
        self.outgoing = outgoing;
        self.outgoing.clear();
        self.sim.stats().setpoints - before
    }

    fn send(&mut self, message: &MavMessage) {
        let Some(peer) = self.peer else {
            return;
        };
        let mut bytes = Vec::with_capacity(300);
        self.header.sequence = self.header.sequence.wrapping_add(1);
        if mavlink::write_versioned_msg(
            &mut bytes,
            mavlink::MavlinkVersion::V2,
            self.header,
            message,
        )
        .is_err()
            || self.socket.send_to(&bytes, peer).is_err()
        {
            self.send_errors += 1;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::flight::setpoint::{arm_disarm, set_message_interval, set_mode_offboard};
    use crate::flight::setpoint::{velocity_setpoint, Target, VelocityCommand};
    use mavlink::Message;

    const TARGET: Target = Target {
        system_id: 1,
        component_id: 1,
    };

    fn ms(ms: u64) -> Duration {
        Duration::from_millis(ms)
    }

    fn setpoint(vn: f32) -> MavMessage {
        let command = VelocityCommand {
            vn,
            ve: 0.0,
            vd: 0.0,
            yaw_rate: 0.1,
            stamp: crate::time::test_instant(),
        };
        velocity_setpoint(&command, TARGET, 0)
    }

    fn ack_result(reply: Option<MavMessage>) -> MavResult {
        match reply {
            Some(MavMessage::COMMAND_ACK(ack)) => ack.result,
            other => panic!("expected COMMAND_ACK, got {other:?}"),
        }
    }

    /// Streams setpoints every 50 ms over `[from, to)`.
    fn stream(px4: &mut Px4Sim, from: u64, to: u64, vn: f32) {
        let mut t = from;
        while t < to {
            px4.handle(&setpoint(vn), ms(t));
            px4.tick(ms(t));
            t += 50;
        }
    }

    #[test]
    fn offboard_is_rejected_until_setpoints_have_streamed() {
        let mut px4 = Px4Sim::new(Px4Rules::default());
        let offboard = set_mode_offboard(TARGET, 0);
        assert_eq!(
            ack_result(px4.handle(&offboard, ms(0))),
            MavResult::MAV_RESULT_TEMPORARILY_REJECTED
        );
        stream(&mut px4, 0, 300, 1.0);
        // Streaming, but not for the warm-up yet.
        assert_eq!(
            ack_result(px4.handle(&offboard, ms(300))),
            MavResult::MAV_RESULT_TEMPORARILY_REJECTED
        );
        stream(&mut px4, 300, 700, 1.0);
        assert_eq!(
            ack_result(px4.handle(&offboard, ms(700))),
            MavResult::MAV_RESULT_ACCEPTED
        );
        assert!(px4.in_offboard());
        assert_eq!(px4.stats().offboard_rejected, 2);
    }

    #[test]
    fn a_stale_stream_is_not_enough_for_offboard() {
        let mut px4 = Px4Sim::new(Px4Rules::default());
        stream(&mut px4, 0, 1000, 1.0);
        // 600 ms after the last setpoint the stream is no longer alive (PX4 wants > 2 Hz).
        assert_eq!(
            ack_result(px4.handle(&set_mode_offboard(TARGET, 0), ms(1550))),
            MavResult::MAV_RESULT_TEMPORARILY_REJECTED
        );
        // A restarted stream needs its own warm-up.
        stream(&mut px4, 1600, 1800, 1.0);
        assert_eq!(
            ack_result(px4.handle(&set_mode_offboard(TARGET, 0), ms(1800))),
            MavResult::MAV_RESULT_TEMPORARILY_REJECTED
        );
    }

    #[test]
    fn vehicle_follows_setpoints_only_armed_in_offboard() {
        let mut px4 = Px4Sim::new(Px4Rules::default());
        stream(&mut px4, 0, 600, 1.5);
        assert_eq!(px4.vehicle_setpoint().velocity.x, 0.0, "not in offboard");
        ack_result(px4.handle(&set_mode_offboard(TARGET, 0), ms(600)));
        assert_eq!(px4.vehicle_setpoint().velocity.x, 0.0, "disarmed");
        assert_eq!(
            ack_result(px4.handle(&arm_disarm(TARGET, true, 0), ms(610))),
            MavResult::MAV_RESULT_ACCEPTED
        );
        assert!(px4.armed());
        let sp = px4.vehicle_setpoint();
        assert_eq!(sp.velocity.x, 1.5);
        assert!((sp.yaw_rate - 0.1).abs() < 1e-6);
        assert!(px4.in_offboard());
    }

    #[test]
    fn an_arrival_is_its_stamps_age_before_the_read_whatever_the_calendar_did() {
        let zero = crate::time::ManualClock::new(0).now();
        let read_at = zero + ms(10_000);
        let drained = Some(read_at - ms(20));
        let calendar = SystemTime::UNIX_EPOCH + Duration::from_secs(1_800_000_000);
        let arrival = |stamp| arrival_since(zero, read_at, drained, stamp, calendar);
        // Stamped 5 ms before the read.
        assert_eq!(arrival(calendar - ms(5)), ms(9_995));
        // The calendar stepped 30 s forward after the stamp: the age is bounded by the wait
        // since the socket was last empty.
        assert_eq!(arrival(calendar - ms(30_000)), ms(9_980));
        // Stepped back: a stamp from the calendar's future arrived at the read.
        assert_eq!(arrival(calendar + ms(3_000)), ms(10_000));
        // Never read empty yet: the whole age counts.
        assert_eq!(
            arrival_since(zero, read_at, None, calendar - ms(700), calendar),
            ms(9_300)
        );
    }

    #[test]
    fn the_setpoint_gap_is_measured_between_arrivals_not_between_reads() {
        let mut px4 = Px4Sim::new(Px4Rules::default());
        // Arrived every 50 ms, but the second and third were read together after a 120 ms stall.
        px4.handle_arrived(&setpoint(1.0), ms(0), ms(0));
        px4.handle_arrived(&setpoint(1.0), ms(120), ms(50));
        px4.handle_arrived(&setpoint(1.0), ms(120), ms(100));
        assert_eq!(px4.stats().max_setpoint_gap, ms(50));
        // A real pause of 140 ms is a gap, and says when it ended.
        px4.handle_arrived(&setpoint(1.0), ms(240), ms(240));
        assert_eq!(px4.stats().max_setpoint_gap, ms(140));
        assert_eq!(px4.stats().max_setpoint_gap_at, ms(240));
    }

    #[test]
    fn offboard_is_lost_after_one_second_without_setpoints() {
        let mut px4 = Px4Sim::new(Px4Rules::default());
        stream(&mut px4, 0, 600, 1.0);
        px4.handle(&set_mode_offboard(TARGET, 0), ms(600));
        px4.handle(&arm_disarm(TARGET, true, 0), ms(600));
        // Last setpoint at 550 ms.
        px4.tick(ms(1500));
        assert!(
            px4.in_offboard(),
            "0.95 s of silence is within COM_OF_LOSS_T"
        );
        px4.tick(ms(1560));
        assert!(!px4.in_offboard());
        assert_eq!(px4.main_mode(), px4_mode::AUTO);
        assert_eq!(px4.sub_mode(), px4_mode::AUTO_LOITER);
        assert_eq!(px4.vehicle_setpoint().velocity.norm(), 0.0, "hold");
        assert_eq!(px4.stats().offboard_losses, 1);
        // The heartbeat reports AUTO.LOITER in PX4's custom-mode bits.
        let MavMessage::HEARTBEAT(hb) = px4.heartbeat() else {
            unreachable!()
        };
        assert_eq!(px4_mode::main_mode(hb.custom_mode), px4_mode::AUTO);
        assert_eq!(px4_mode::sub_mode(hb.custom_mode), px4_mode::AUTO_LOITER);
        // Resuming the stream does not re-enter offboard by itself.
        stream(&mut px4, 1600, 1700, 1.0);
        assert!(!px4.in_offboard());
    }

    #[test]
    fn telemetry_follows_default_rates_and_set_message_interval() {
        let mut px4 = Px4Sim::new(Px4Rules::default());
        let state = VehicleState {
            position: Vector3::new(1.0, 2.0, -1.5),
            velocity: Vector3::zeros(),
            acceleration: Vector3::zeros(),
            yaw: 0.0,
            yaw_rate: 0.0,
        };
        let attitude = UnitQuaternion::identity();
        let count = |px4: &mut Px4Sim, from: u64, to: u64| {
            let mut out = Vec::new();
            for t in from..to {
                px4.telemetry_due(ms(t), &state, &attitude, &mut out);
            }
            let of = |id: u32| out.iter().filter(|m| m.message_id() == id).count();
            (
                of(HEARTBEAT_ID),
                of(ODOMETRY_ID),
                of(ATTITUDE_QUATERNION_ID),
            )
        };
        let (hb, odom, att) = count(&mut px4, 0, 1000);
        assert_eq!(hb, 1);
        assert!((29..=31).contains(&odom), "odometry {odom}/s");
        assert!((49..=51).contains(&att), "attitude {att}/s");

        let request = set_message_interval(TARGET, ODOMETRY_ID, 100.0, 0);
        assert_eq!(
            ack_result(px4.handle(&request, ms(1000))),
            MavResult::MAV_RESULT_ACCEPTED
        );
        let (_, odom, _) = count(&mut px4, 1000, 2000);
        assert!((99..=101).contains(&odom), "odometry {odom}/s at 100 Hz");
        let unknown = set_message_interval(TARGET, 9999, 10.0, 0);
        assert_eq!(
            ack_result(px4.handle(&unknown, ms(2000))),
            MavResult::MAV_RESULT_DENIED
        );
    }

    #[test]
    fn setpoints_in_the_wrong_frame_are_ignored() {
        let mut px4 = Px4Sim::new(Px4Rules::default());
        let MavMessage::SET_POSITION_TARGET_LOCAL_NED(mut data) = setpoint(1.0) else {
            unreachable!()
        };
        data.coordinate_frame = MavFrame::MAV_FRAME_BODY_FRD;
        px4.handle(&MavMessage::SET_POSITION_TARGET_LOCAL_NED(data), ms(0));
        assert_eq!(px4.stats().setpoints, 0);
        assert_eq!(px4.stats().rejected_setpoints, 1);
    }
}
