//! The offboard state machine: what to stream, which commands to send, and the health flags the
//! supervisor acts on.
//!
//! Pure: every method takes the current time, so tests and the lock-step simulator drive it with
//! their own clock. The rules:
//! - setpoints stream from the start; they carry the policy's command only while *engaged*
//!   (PX4 alive, in OFFBOARD, armed) and the command is fresh and finite, else hold (zeros);
//! - we ask for OFFBOARD (and arm) only where the config allows it, once setpoints have streamed
//!   for `engage_after_ms`, and only until PX4 has been seen in OFFBOARD once: after that a mode
//!   change is the pilot's, and we never switch back on our own;
//! - at a stop ([`OffboardController::begin_hand_back`]) setpoints hold, and if PX4 is in
//!   OFFBOARD it is asked for the `[flight] on_exit` mode; the stream may end once PX4 has left
//!   OFFBOARD or answered, so a planned stop is never an offboard loss;
//! - commands go out one at a time (PX4's COMMAND_ACK names only the command, so two
//!   SET_MESSAGE_INTERVALs in flight could not be told apart), with retries and backoff.

use std::collections::VecDeque;
use std::time::{Duration, Instant};

use mavlink::dialects::common::{
    MavCmd, MavMessage, MavResult, ATTITUDE_QUATERNION_DATA, EXTENDED_SYS_STATE_DATA,
    LOCAL_POSITION_NED_DATA, ODOMETRY_DATA,
};
use mavlink::MessageData;

use super::config::{FlightConfig, OnExit};
use super::setpoint::{self, Target, VelocityCommand};
use super::telemetry::{px4_mode, CommandAck, Telemetry};

/// A command we send PX4 and wait an acknowledgement for.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum CommandKind {
    MessageInterval {
        message_id: u32,
        rate_hz: f64,
    },
    SetModeOffboard,
    Arm,
    /// The `[flight] on_exit` mode, at a stop.
    HandBack(OnExit),
}

impl CommandKind {
    pub fn mav_cmd(&self) -> MavCmd {
        match self {
            Self::MessageInterval { .. } => MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
            Self::SetModeOffboard | Self::HandBack(_) => MavCmd::MAV_CMD_DO_SET_MODE,
            Self::Arm => MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
        }
    }

    /// The COMMAND_LONG; `confirmation` counts retransmissions as MAVLink asks.
    pub fn message(&self, target: Target, confirmation: u8) -> MavMessage {
        match *self {
            Self::MessageInterval {
                message_id,
                rate_hz,
            } => setpoint::set_message_interval(target, message_id, rate_hz, confirmation),
            Self::SetModeOffboard => setpoint::set_mode_offboard(target, confirmation),
            Self::Arm => setpoint::arm_disarm(target, true, confirmation),
            Self::HandBack(on_exit) => setpoint::set_mode_auto(
                target,
                on_exit.auto_sub_mode().unwrap_or(px4_mode::AUTO_LOITER),
                confirmation,
            ),
        }
    }
}

/// Why a command was given up.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum CommandFailure {
    /// PX4 answered with a final refusal (DENIED, UNSUPPORTED, FAILED, ...), or kept answering
    /// TEMPORARILY_REJECTED until the retries ran out.
    Refused(MavResult),
    /// No acknowledgement after this many transmissions.
    NoAck { attempts: u32 },
    /// The heartbeat was lost while the command waited.
    LinkLost,
}

/// Why commands stopped being forwarded.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DisengageReason {
    HeartbeatLost,
    LeftOffboard,
    Disarmed,
}

/// Something worth a log line and the flight log.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum FlightEvent {
    HeartbeatAcquired,
    HeartbeatLost,
    HeartbeatRecovered,
    Engaged,
    Disengaged(DisengageReason),
    CommandSent {
        kind: CommandKind,
        attempt: u32,
    },
    CommandAccepted(CommandKind),
    CommandFailed {
        kind: CommandKind,
        failure: CommandFailure,
    },
    /// The stream may stop: PX4 left OFFBOARD or answered the hand-back (or nothing was asked).
    HandedBack,
}

/// Where a stop's hand-back stands.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum HandBack {
    Flying,
    /// Hold setpoints stream; the `on_exit` mode may be in flight.
    Requested,
    Done,
}

/// The flight link's health, for the supervisor. `Copy`, stamped, published every tx cycle.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct FlightHealth {
    #[serde(with = "crate::time::stamp")]
    pub stamp: Instant,
    /// A PX4 heartbeat arrived within the configured timeout.
    pub heartbeat_ok: bool,
    pub px4_offboard: bool,
    pub armed: bool,
    /// Setpoints carry the policy's command (else hold).
    pub engaged: bool,
    /// We were engaged, PX4 is alive, and it is no longer in OFFBOARD.
    pub left_offboard: bool,
    /// The newest velocity command was fresh and finite at the last setpoint.
    pub command_fresh: bool,
    /// Non-finite commands replaced by hold so far.
    pub rejected_commands: u32,
    /// Commands given up so far.
    pub failed_commands: u32,
}

impl FlightHealth {
    /// Whether the supervisor may leave the flight side alone.
    pub fn is_healthy(&self) -> bool {
        self.heartbeat_ok && !self.left_offboard
    }
}

#[derive(Debug, Clone, Copy)]
struct InFlight {
    kind: CommandKind,
    /// Transmissions so far.
    attempts: u32,
    /// When to retransmit (or give up).
    deadline: Instant,
    /// Whether the deadline is a scheduled retransmission after TEMPORARILY_REJECTED.
    rejected: bool,
}

/// The offboard state machine. See the module documentation for its rules.
pub struct OffboardController {
    target: Target,
    allow_offboard: bool,
    allow_arm: bool,
    started: Instant,
    engage_after: Duration,
    heartbeat_timeout: Duration,
    command_timeout: Duration,
    ack_timeout: Duration,
    retries: u32,
    interval_requests: Vec<CommandKind>,
    on_exit: OnExit,
    hand_back: HandBack,

    queue: VecDeque<CommandKind>,
    in_flight: Option<InFlight>,
    events: Vec<FlightEvent>,

    heartbeat_ok: bool,
    heartbeat_ever: bool,
    px4_offboard: bool,
    armed: bool,
    engaged: bool,
    ever_engaged: bool,
    /// PX4 was seen in OFFBOARD at least once: from then on mode changes are the pilot's.
    ever_offboard: bool,
    offboard_requested: bool,
    arm_requested: bool,
    command_fresh: bool,
    rejected_commands: u32,
    failed_commands: u32,
}

impl OffboardController {
    /// A controller whose setpoint stream starts at `now`.
    pub fn new(config: &FlightConfig, now: Instant) -> Self {
        let rates = config.telemetry;
        let interval_requests: Vec<CommandKind> = [
            (ODOMETRY_DATA::ID, rates.odometry_hz),
            (LOCAL_POSITION_NED_DATA::ID, rates.local_position_ned_hz),
            (ATTITUDE_QUATERNION_DATA::ID, rates.attitude_quaternion_hz),
            (EXTENDED_SYS_STATE_DATA::ID, rates.extended_sys_state_hz),
        ]
        .into_iter()
        .filter(|&(_, hz)| hz > 0.0)
        .map(|(message_id, rate_hz)| CommandKind::MessageInterval {
            message_id,
            rate_hz,
        })
        .collect();
        Self {
            target: config.target(),
            allow_offboard: config.allow_offboard,
            allow_arm: config.allow_arm,
            started: now,
            engage_after: Duration::from_millis(config.engage_after_ms),
            heartbeat_timeout: config.heartbeat_timeout(),
            command_timeout: config.command_timeout(),
            ack_timeout: Duration::from_millis(config.command_ack_timeout_ms),
            retries: config.command_retries,
            on_exit: config.on_exit,
            hand_back: HandBack::Flying,
            queue: VecDeque::with_capacity(interval_requests.len() + 2),
            interval_requests,
            in_flight: None,
            events: Vec::with_capacity(16),
            heartbeat_ok: false,
            heartbeat_ever: false,
            px4_offboard: false,
            armed: false,
            engaged: false,
            ever_engaged: false,
            ever_offboard: false,
            offboard_requested: false,
            arm_requested: false,
            command_fresh: false,
            rejected_commands: 0,
            failed_commands: 0,
        }
    }

    /// Folds in the newest telemetry and returns the command to transmit now, if any.
    pub fn update(&mut self, telemetry: &Telemetry, now: Instant) -> Option<MavMessage> {
        self.update_heartbeat(telemetry, now);
        self.update_engagement();
        if self.hand_back == HandBack::Requested && !self.px4_offboard {
            self.finish_hand_back();
        }
        self.request_engagement(now);
        self.next_transmission(now)
    }

    fn update_heartbeat(&mut self, telemetry: &Telemetry, now: Instant) {
        let alive = telemetry
            .last
            .heartbeat
            .is_some_and(|t| now.saturating_duration_since(t) <= self.heartbeat_timeout);
        match (self.heartbeat_ok, alive) {
            (false, true) => {
                self.events.push(if self.heartbeat_ever {
                    FlightEvent::HeartbeatRecovered
                } else {
                    FlightEvent::HeartbeatAcquired
                });
                self.heartbeat_ever = true;
                // PX4 may have rebooted while we did not hear it: ask for the streams again.
                if self.hand_back == HandBack::Flying {
                    self.queue.extend(self.interval_requests.iter().copied());
                }
            }
            (true, false) => {
                self.events.push(FlightEvent::HeartbeatLost);
                self.abandon_commands();
            }
            _ => {}
        }
        self.heartbeat_ok = alive;
        // Mode and arming state are only as good as the heartbeat that carried them.
        self.px4_offboard = alive && telemetry.offboard;
        self.armed = alive && telemetry.armed;
        self.ever_offboard |= self.px4_offboard;
    }

    fn abandon_commands(&mut self) {
        let failure = CommandFailure::LinkLost;
        for kind in self
            .in_flight
            .take()
            .map(|f| f.kind)
            .into_iter()
            .chain(self.queue.drain(..))
        {
            if !matches!(kind, CommandKind::MessageInterval { .. }) {
                // An engagement request that never got an answer may be asked again.
                self.offboard_requested &= kind != CommandKind::SetModeOffboard;
                self.arm_requested &= kind != CommandKind::Arm;
                self.failed_commands += 1;
                self.events
                    .push(FlightEvent::CommandFailed { kind, failure });
            }
        }
    }

    /// Begins the hand-back of a stop: from now on setpoints hold, nothing else is asked for,
    /// and if PX4 is in OFFBOARD the `[flight] on_exit` mode is requested next.
    pub fn begin_hand_back(&mut self) {
        if self.hand_back != HandBack::Flying {
            return;
        }
        self.hand_back = HandBack::Requested;
        self.queue.clear();
        // A command still in flight would delay the hand-back by its retries; its late ack is
        // ignored, since only the hand-back is in flight from now on.
        self.in_flight = None;
        if self.px4_offboard && self.on_exit != OnExit::LeaveToFailsafe {
            self.queue.push_back(CommandKind::HandBack(self.on_exit));
        } else {
            self.finish_hand_back();
        }
    }

    /// Whether the setpoint stream may stop without PX4 seeing an offboard loss (or, with
    /// `on_exit = "none"`, because the user asked for PX4's failsafe).
    pub fn handed_back(&self) -> bool {
        self.hand_back == HandBack::Done
    }

    fn finish_hand_back(&mut self) {
        if self.hand_back == HandBack::Requested {
            self.hand_back = HandBack::Done;
            self.events.push(FlightEvent::HandedBack);
        }
    }

    fn update_engagement(&mut self) {
        let engaged = self.heartbeat_ok && self.px4_offboard && self.armed;
        if engaged != self.engaged {
            self.events.push(if engaged {
                FlightEvent::Engaged
            } else if !self.heartbeat_ok {
                FlightEvent::Disengaged(DisengageReason::HeartbeatLost)
            } else if !self.px4_offboard {
                FlightEvent::Disengaged(DisengageReason::LeftOffboard)
            } else {
                FlightEvent::Disengaged(DisengageReason::Disarmed)
            });
        }
        self.engaged = engaged;
        self.ever_engaged |= engaged;
    }

    fn request_engagement(&mut self, now: Instant) {
        if self.hand_back != HandBack::Flying {
            return;
        }
        if !self.heartbeat_ok || now.saturating_duration_since(self.started) < self.engage_after {
            return;
        }
        if self.allow_offboard && !self.ever_offboard && !self.offboard_requested {
            self.offboard_requested = true;
            self.queue.push_back(CommandKind::SetModeOffboard);
        }
        // Arm only into OFFBOARD, once: a later disarm (landing, the pilot) stays disarmed.
        if self.allow_arm && self.px4_offboard && !self.armed && !self.arm_requested {
            self.arm_requested = true;
            self.queue.push_back(CommandKind::Arm);
        }
    }

    fn backoff(&self, attempts: u32) -> Duration {
        self.ack_timeout * 2u32.pow(attempts.saturating_sub(1).min(3))
    }

    fn next_transmission(&mut self, now: Instant) -> Option<MavMessage> {
        if let Some(mut flight) = self.in_flight {
            if now < flight.deadline {
                return None;
            }
            if flight.attempts > self.retries {
                let failure = if flight.rejected {
                    CommandFailure::Refused(MavResult::MAV_RESULT_TEMPORARILY_REJECTED)
                } else {
                    CommandFailure::NoAck {
                        attempts: flight.attempts,
                    }
                };
                self.fail(flight.kind, failure);
                return None;
            }
            flight.attempts += 1;
            flight.deadline = now + self.backoff(flight.attempts);
            self.in_flight = Some(flight);
            self.events.push(FlightEvent::CommandSent {
                kind: flight.kind,
                attempt: flight.attempts,
            });
            let confirmation = u8::try_from(flight.attempts - 1).unwrap_or(u8::MAX);
            return Some(flight.kind.message(self.target, confirmation));
        }
        let kind = self.queue.pop_front()?;
        self.in_flight = Some(InFlight {
            kind,
            attempts: 1,
            deadline: now + self.ack_timeout,
            rejected: false,
        });
        self.events
            .push(FlightEvent::CommandSent { kind, attempt: 1 });
        Some(kind.message(self.target, 0))
    }

    fn fail(&mut self, kind: CommandKind, failure: CommandFailure) {
        self.in_flight = None;
        self.failed_commands += 1;
        self.events
            .push(FlightEvent::CommandFailed { kind, failure });
        if matches!(kind, CommandKind::HandBack(_)) {
            // Nothing more to try: PX4's offboard-loss failsafe takes over when we stop.
            self.finish_hand_back();
        }
    }

    /// Handles a COMMAND_ACK from PX4. Acks for commands not in flight (late duplicates) are
    /// ignored.
    pub fn on_ack(&mut self, ack: &CommandAck, now: Instant) {
        let Some(mut flight) = self.in_flight else {
            return;
        };
        if flight.kind.mav_cmd() != ack.command {
            return;
        }
        match ack.result {
            MavResult::MAV_RESULT_ACCEPTED => {
                self.in_flight = None;
                self.events.push(FlightEvent::CommandAccepted(flight.kind));
                if matches!(flight.kind, CommandKind::HandBack(_)) {
                    self.finish_hand_back();
                }
            }
            MavResult::MAV_RESULT_IN_PROGRESS => {
                flight.deadline = now + self.ack_timeout * 4;
                self.in_flight = Some(flight);
            }
            MavResult::MAV_RESULT_TEMPORARILY_REJECTED => {
                // PX4 says "not yet" (e.g. no setpoints long enough): try again after a pause.
                flight.deadline = now + self.backoff(flight.attempts);
                flight.rejected = true;
                self.in_flight = Some(flight);
            }
            refusal => self.fail(flight.kind, CommandFailure::Refused(refusal)),
        }
    }

    /// The setpoint to send now: the policy's command while engaged and the command is fresh and
    /// finite, otherwise hold.
    pub fn setpoint(&mut self, command: Option<&VelocityCommand>, now: Instant) -> VelocityCommand {
        let fresh = command
            .filter(|c| now.saturating_duration_since(c.stamp) <= self.command_timeout)
            .copied();
        let finite = fresh.filter(VelocityCommand::is_finite);
        if fresh.is_some() && finite.is_none() {
            self.rejected_commands = self.rejected_commands.saturating_add(1);
        }
        self.command_fresh = finite.is_some();
        match finite {
            Some(command) if self.engaged && self.hand_back == HandBack::Flying => command,
            _ => VelocityCommand::hold(now),
        }
    }

    /// Events since the last call, oldest first.
    pub fn events(&mut self) -> std::vec::Drain<'_, FlightEvent> {
        self.events.drain(..)
    }

    pub fn is_engaged(&self) -> bool {
        self.engaged
    }

    pub fn health(&self, now: Instant) -> FlightHealth {
        FlightHealth {
            stamp: now,
            heartbeat_ok: self.heartbeat_ok,
            px4_offboard: self.px4_offboard,
            armed: self.armed,
            engaged: self.engaged,
            left_offboard: self.ever_engaged && self.heartbeat_ok && !self.px4_offboard,
            command_fresh: self.command_fresh,
            rejected_commands: self.rejected_commands,
            failed_commands: self.failed_commands,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::bus::Validate;
    use crate::flight::telemetry::px4_mode;
    use mavlink::dialects::common::COMMAND_LONG_DATA;

    /// A scripted PX4 and clock around one controller.
    struct Bench {
        t0: Instant,
        now: Instant,
        telemetry: Telemetry,
        controller: OffboardController,
        sent: Vec<COMMAND_LONG_DATA>,
        events: Vec<FlightEvent>,
    }

    impl Bench {
        fn new(config: FlightConfig) -> Self {
            config.validate().unwrap();
            let t0 = crate::time::test_instant();
            Self {
                t0,
                now: t0,
                telemetry: Telemetry::default(),
                controller: OffboardController::new(&config, t0),
                sent: Vec::new(),
                events: Vec::new(),
            }
        }

        fn at(&self, ms: u64) -> Instant {
            self.t0 + Duration::from_millis(ms)
        }

        /// PX4 sends a heartbeat now.
        fn heartbeat(&mut self, armed: bool, main_mode: u8) {
            self.telemetry.last.heartbeat = Some(self.now);
            self.telemetry.armed = armed;
            self.telemetry.px4_main_mode = main_mode;
            self.telemetry.offboard = main_mode == px4_mode::OFFBOARD;
        }

        /// Advances the clock to `ms` in 50 ms tx cycles, collecting sent commands and events.
        fn run_until(&mut self, ms: u64) {
            while self.now < self.at(ms) {
                self.now = (self.now + Duration::from_millis(50)).min(self.at(ms));
                self.tick();
            }
        }

        fn tick(&mut self) {
            if let Some(message) = self.controller.update(&self.telemetry, self.now) {
                let MavMessage::COMMAND_LONG(command) = message else {
                    panic!("controller sent {message:?}");
                };
                self.sent.push(command);
            }
            self.events.extend(self.controller.events());
        }

        fn ack(&mut self, command: MavCmd, result: MavResult) {
            let ack = CommandAck {
                command,
                result,
                received: self.now,
            };
            self.controller.on_ack(&ack, self.now);
            self.events.extend(self.controller.events());
        }

        /// Acks every interval request as PX4 does, until the queue is empty.
        fn accept_intervals(&mut self) {
            while let Some(last) = self.sent.last() {
                if last.command != MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL {
                    break;
                }
                self.ack(last.command, MavResult::MAV_RESULT_ACCEPTED);
                let before = self.sent.len();
                self.tick();
                if self.sent.len() == before {
                    break;
                }
            }
        }

        fn commands(&self, command: MavCmd) -> Vec<&COMMAND_LONG_DATA> {
            self.sent.iter().filter(|c| c.command == command).collect()
        }

        fn setpoint(&mut self, command: &VelocityCommand) -> VelocityCommand {
            self.controller.setpoint(Some(command), self.now)
        }

        /// A fresh policy command goes to PX4 unchanged.
        fn assert_forwards_the_policy(&mut self) {
            let command = self.command();
            assert_eq!(
                self.setpoint(&command),
                command,
                "the policy is not forwarded"
            );
        }

        /// A fresh policy command is replaced by a hold.
        fn assert_holds(&mut self) {
            let command = self.command();
            let sent = self.setpoint(&command);
            assert!(sent.is_hold(), "expected a hold, PX4 got {sent:?}");
        }

        fn command(&self) -> VelocityCommand {
            VelocityCommand {
                vn: 1.0,
                ve: 2.0,
                vd: -0.5,
                yaw_rate: 0.2,
                stamp: self.now,
            }
        }
    }

    fn auto_config() -> FlightConfig {
        FlightConfig {
            allow_offboard: true,
            allow_arm: true,
            ..FlightConfig::default()
        }
    }

    #[test]
    fn streams_hold_and_sends_nothing_before_px4_is_heard() {
        let mut bench = Bench::new(auto_config());
        bench.run_until(3_000);
        assert!(bench.sent.is_empty());
        bench.assert_holds();
        let health = bench.controller.health(bench.now);
        assert!(!health.heartbeat_ok && !health.engaged && health.command_fresh);
        assert!(!health.is_healthy());
    }

    #[test]
    fn requests_telemetry_rates_one_at_a_time_on_first_heartbeat() {
        let mut bench = Bench::new(FlightConfig::default());
        bench.heartbeat(false, px4_mode::POSCTL);
        bench.run_until(100);
        assert_eq!(bench.events[0], FlightEvent::HeartbeatAcquired);
        assert_eq!(bench.sent.len(), 1, "one command in flight at a time");
        bench.accept_intervals();
        let ids: Vec<f32> = bench
            .commands(MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL)
            .iter()
            .map(|c| c.param1)
            .collect();
        // Default rates: odometry 50 Hz, attitude 50 Hz, extended sys state 5 Hz.
        assert_eq!(ids, [331.0, 31.0, 245.0]);
        assert_eq!(bench.sent[2].param2, 200_000.0);
    }

    #[test]
    fn default_config_never_switches_mode_or_arms() {
        let mut bench = Bench::new(FlightConfig::default());
        bench.heartbeat(false, px4_mode::POSCTL);
        bench.run_until(50);
        bench.accept_intervals();
        for ms in (1_000..=5_000).step_by(1_000) {
            bench.run_until(ms);
            bench.heartbeat(false, px4_mode::POSCTL);
        }
        assert!(bench.commands(MavCmd::MAV_CMD_DO_SET_MODE).is_empty());
        assert!(bench
            .commands(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM)
            .is_empty());

        // The pilot switches to offboard and arms: we engage and forward the policy.
        bench.heartbeat(true, px4_mode::OFFBOARD);
        bench.run_until(5_050);
        assert!(bench.events.contains(&FlightEvent::Engaged));
        bench.assert_forwards_the_policy();
    }

    #[test]
    fn engages_after_streaming_then_arms_into_offboard() {
        let mut bench = Bench::new(auto_config());
        bench.heartbeat(false, px4_mode::POSCTL);
        bench.run_until(50);
        bench.accept_intervals();
        bench.run_until(900);
        assert!(
            bench.commands(MavCmd::MAV_CMD_DO_SET_MODE).is_empty(),
            "too early: setpoints have not streamed for engage_after_ms"
        );
        bench.heartbeat(false, px4_mode::POSCTL);
        bench.run_until(1_050);
        let mode = bench.commands(MavCmd::MAV_CMD_DO_SET_MODE);
        assert_eq!(mode.len(), 1);
        assert_eq!((mode[0].param1, mode[0].param2), (1.0, 6.0));
        bench.ack(MavCmd::MAV_CMD_DO_SET_MODE, MavResult::MAV_RESULT_ACCEPTED);

        // Offboard but disarmed: still hold, and now we arm.
        bench.heartbeat(false, px4_mode::OFFBOARD);
        bench.run_until(1_100);
        bench.assert_holds();
        let arm = bench.commands(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM);
        assert_eq!(arm.len(), 1);
        assert_eq!(arm[0].param1, 1.0);
        bench.ack(
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            MavResult::MAV_RESULT_ACCEPTED,
        );

        bench.heartbeat(true, px4_mode::OFFBOARD);
        bench.run_until(1_150);
        assert!(bench.controller.is_engaged());
        bench.assert_forwards_the_policy();
        let health = bench.controller.health(bench.now);
        assert!(health.is_healthy() && health.engaged && health.armed);
        assert_eq!(health.failed_commands, 0);
    }

    /// Brings a bench to the engaged state through the pilot (default config).
    fn engaged_bench() -> Bench {
        let mut bench = Bench::new(FlightConfig::default());
        bench.heartbeat(true, px4_mode::OFFBOARD);
        bench.run_until(50);
        bench.accept_intervals();
        bench.events.clear();
        assert!(bench.controller.is_engaged());
        bench
    }

    #[test]
    fn px4_leaving_offboard_is_reported_and_holds_until_it_returns() {
        let mut bench = engaged_bench();
        bench.heartbeat(true, px4_mode::POSCTL);
        bench.run_until(100);
        assert_eq!(
            bench.events,
            [FlightEvent::Disengaged(DisengageReason::LeftOffboard)]
        );
        let health = bench.controller.health(bench.now);
        assert!(health.left_offboard && !health.is_healthy());
        bench.assert_holds();

        // The pilot switches back: recovered.
        bench.heartbeat(true, px4_mode::OFFBOARD);
        bench.run_until(150);
        assert_eq!(bench.events.last(), Some(&FlightEvent::Engaged));
        assert!(bench.controller.health(bench.now).is_healthy());
        bench.assert_forwards_the_policy();
    }

    /// The DO_SET_MODE commands sent as (param1, main mode, sub mode).
    fn set_modes(bench: &Bench) -> Vec<(f32, f32, f32)> {
        bench
            .commands(MavCmd::MAV_CMD_DO_SET_MODE)
            .iter()
            .map(|c| (c.param1, c.param2, c.param3))
            .collect()
    }

    #[test]
    fn a_stop_in_offboard_asks_for_loiter_and_ends_when_px4_accepts() {
        let mut bench = engaged_bench();
        bench.assert_forwards_the_policy();
        bench.controller.begin_hand_back();
        bench.assert_holds();
        bench.run_until(100);
        assert_eq!(set_modes(&bench), [(1.0, 4.0, 3.0)], "AUTO.LOITER");
        assert!(!bench.controller.handed_back(), "waits for PX4's answer");
        bench.run_until(200);
        assert_eq!(
            set_modes(&bench).len(),
            1,
            "no retransmission before the ack timeout"
        );
        bench.ack(MavCmd::MAV_CMD_DO_SET_MODE, MavResult::MAV_RESULT_ACCEPTED);
        assert!(bench.controller.handed_back());
        assert_eq!(bench.events.last(), Some(&FlightEvent::HandedBack));
        bench.assert_holds();
    }

    #[test]
    fn a_stop_with_on_exit_land_asks_for_auto_land() {
        let mut bench = Bench::new(FlightConfig {
            on_exit: OnExit::Land,
            ..FlightConfig::default()
        });
        bench.heartbeat(true, px4_mode::OFFBOARD);
        bench.run_until(50);
        bench.accept_intervals();
        bench.controller.begin_hand_back();
        bench.run_until(100);
        assert_eq!(set_modes(&bench), [(1.0, 4.0, 6.0)], "AUTO.LAND");
    }

    #[test]
    fn a_hand_back_also_ends_when_px4_leaves_offboard_or_refuses() {
        // PX4 reports another mode before its ack arrives.
        let mut bench = engaged_bench();
        bench.controller.begin_hand_back();
        bench.run_until(100);
        bench.heartbeat(true, px4_mode::AUTO);
        bench.run_until(150);
        assert!(bench.controller.handed_back());

        // PX4 refuses: nothing more to try, PX4's own failsafe takes over.
        let mut bench = engaged_bench();
        bench.controller.begin_hand_back();
        bench.run_until(100);
        bench.ack(MavCmd::MAV_CMD_DO_SET_MODE, MavResult::MAV_RESULT_DENIED);
        assert!(bench.controller.handed_back());
        assert_eq!(bench.controller.health(bench.now).failed_commands, 1);
    }

    #[test]
    fn a_stop_outside_offboard_or_with_on_exit_none_asks_for_nothing() {
        let mut bench = Bench::new(auto_config());
        bench.heartbeat(false, px4_mode::POSCTL);
        bench.run_until(50);
        bench.accept_intervals();
        bench.controller.begin_hand_back();
        assert!(
            bench.controller.handed_back(),
            "PX4 is not ours to hand back"
        );
        bench.heartbeat(false, px4_mode::POSCTL);
        bench.run_until(3_000);
        assert!(
            set_modes(&bench).is_empty(),
            "and never asks for OFFBOARD after a stop"
        );

        let mut bench = Bench::new(FlightConfig {
            on_exit: OnExit::LeaveToFailsafe,
            ..FlightConfig::default()
        });
        bench.heartbeat(true, px4_mode::OFFBOARD);
        bench.run_until(50);
        bench.accept_intervals();
        bench.controller.begin_hand_back();
        bench.run_until(500);
        assert!(bench.controller.handed_back());
        assert!(set_modes(&bench).is_empty());
    }

    #[test]
    fn never_re_requests_offboard_after_the_pilot_left_it() {
        let mut bench = Bench::new(auto_config());
        bench.heartbeat(false, px4_mode::POSCTL);
        bench.run_until(50);
        bench.accept_intervals();
        bench.heartbeat(false, px4_mode::POSCTL);
        bench.run_until(1_050);
        bench.ack(MavCmd::MAV_CMD_DO_SET_MODE, MavResult::MAV_RESULT_ACCEPTED);
        bench.heartbeat(false, px4_mode::OFFBOARD);
        bench.run_until(1_100);
        bench.ack(
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            MavResult::MAV_RESULT_ACCEPTED,
        );
        bench.heartbeat(true, px4_mode::OFFBOARD);
        bench.run_until(1_150);
        assert!(bench.controller.is_engaged());
        // The pilot takes over, and later lands and disarms.
        for ms in (1_200..=4_000).step_by(200) {
            bench.heartbeat(ms < 3_000, px4_mode::POSCTL);
            bench.run_until(ms);
        }
        assert_eq!(bench.commands(MavCmd::MAV_CMD_DO_SET_MODE).len(), 1);
        assert_eq!(
            bench.commands(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM).len(),
            1
        );
    }

    #[test]
    fn heartbeat_loss_holds_and_recovery_re_engages() {
        let mut bench = engaged_bench();
        // The last heartbeat was at 50 ms; the timeout is 1500 ms.
        bench.run_until(1_500);
        assert!(bench.controller.is_engaged(), "still within the timeout");
        bench.run_until(1_600);
        assert_eq!(
            bench.events,
            [
                FlightEvent::HeartbeatLost,
                FlightEvent::Disengaged(DisengageReason::HeartbeatLost)
            ]
        );
        let health = bench.controller.health(bench.now);
        assert!(!health.heartbeat_ok && !health.engaged && !health.px4_offboard);
        assert!(!health.left_offboard, "a lost link is not a mode change");
        bench.assert_holds();

        bench.events.clear();
        bench.sent.clear();
        bench.heartbeat(true, px4_mode::OFFBOARD);
        bench.run_until(1_650);
        assert_eq!(
            bench.events[..2],
            [FlightEvent::HeartbeatRecovered, FlightEvent::Engaged]
        );
        assert_eq!(
            bench.sent[0].command,
            MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
            "streams are requested again after a gap"
        );
        bench.assert_forwards_the_policy();
    }

    #[test]
    fn stale_or_non_finite_commands_become_hold() {
        let mut bench = engaged_bench();
        let old = VelocityCommand {
            stamp: bench.now,
            ..bench.command()
        };
        bench.run_until(50 + 500);
        assert_eq!(
            bench.setpoint(&old),
            old,
            "exactly at the timeout is still fresh"
        );
        bench.heartbeat(true, px4_mode::OFFBOARD);
        bench.run_until(50 + 600);
        assert!(bench.setpoint(&old).is_hold());
        assert!(!bench.controller.health(bench.now).command_fresh);

        let nan = VelocityCommand {
            vn: f32::NAN,
            ..bench.command()
        };
        assert!(bench.setpoint(&nan).is_hold());
        assert_eq!(bench.controller.health(bench.now).rejected_commands, 1);
        assert!(bench.controller.setpoint(None, bench.now).is_hold());
    }

    #[test]
    fn unacknowledged_commands_are_retried_with_backoff_then_failed() {
        let mut bench = Bench::new(FlightConfig::default());
        bench.heartbeat(false, px4_mode::POSCTL);
        // Keep PX4 alive but never answer.
        let mut send_times = Vec::new();
        for ms in (10..=8_000).step_by(10) {
            if ms % 1_000 == 0 {
                bench.heartbeat(false, px4_mode::POSCTL);
            }
            let before = bench.sent.len();
            bench.run_until(ms);
            if bench.sent.len() > before && send_times.len() < 5 {
                send_times.push(ms);
            }
        }
        // Default: 300 ms ack timeout, 4 retries: sends at 0, +300, +600, +1200, +2400.
        let gaps: Vec<u64> = send_times.windows(2).map(|w| w[1] - w[0]).collect();
        assert_eq!(gaps, [300, 600, 1_200, 2_400]);
        let confirmations: Vec<u8> = bench.sent[..5].iter().map(|c| c.confirmation).collect();
        assert_eq!(confirmations, [0, 1, 2, 3, 4]);
        assert!(bench.events.contains(&FlightEvent::CommandFailed {
            kind: CommandKind::MessageInterval {
                message_id: 331,
                rate_hz: 50.0
            },
            failure: CommandFailure::NoAck { attempts: 5 },
        }));
        assert!(bench.controller.health(bench.now).failed_commands >= 1);
    }

    #[test]
    fn temporarily_rejected_offboard_is_retried_and_denied_is_final() {
        let mut bench = Bench::new(auto_config());
        bench.heartbeat(false, px4_mode::POSCTL);
        bench.run_until(50);
        bench.accept_intervals();
        bench.heartbeat(false, px4_mode::POSCTL);
        bench.run_until(1_050);
        assert_eq!(bench.commands(MavCmd::MAV_CMD_DO_SET_MODE).len(), 1);
        bench.ack(
            MavCmd::MAV_CMD_DO_SET_MODE,
            MavResult::MAV_RESULT_TEMPORARILY_REJECTED,
        );
        bench.run_until(1_300);
        assert_eq!(
            bench.commands(MavCmd::MAV_CMD_DO_SET_MODE).len(),
            1,
            "backoff"
        );
        bench.run_until(1_400);
        assert_eq!(
            bench.commands(MavCmd::MAV_CMD_DO_SET_MODE).len(),
            2,
            "retried"
        );

        bench.ack(MavCmd::MAV_CMD_DO_SET_MODE, MavResult::MAV_RESULT_DENIED);
        bench.heartbeat(false, px4_mode::POSCTL);
        bench.run_until(2_400);
        assert_eq!(
            bench.commands(MavCmd::MAV_CMD_DO_SET_MODE).len(),
            2,
            "no retry"
        );
        assert!(bench.events.contains(&FlightEvent::CommandFailed {
            kind: CommandKind::SetModeOffboard,
            failure: CommandFailure::Refused(MavResult::MAV_RESULT_DENIED),
        }));
    }

    #[test]
    fn acks_for_other_commands_are_ignored() {
        let mut bench = Bench::new(auto_config());
        bench.heartbeat(false, px4_mode::POSCTL);
        bench.run_until(50);
        assert_eq!(bench.sent.len(), 1);
        bench.ack(MavCmd::MAV_CMD_DO_SET_MODE, MavResult::MAV_RESULT_ACCEPTED);
        bench.run_until(100);
        assert_eq!(bench.sent.len(), 1, "the interval request is still waiting");
        assert!(!bench
            .events
            .iter()
            .any(|e| matches!(e, FlightEvent::CommandAccepted(_))));
    }
}
