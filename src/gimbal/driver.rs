//! The serial thread: at `rate_hz` it writes both goal positions (one SYNC_WRITE) and reads
//! both present positions, converts them to calibrated angles and publishes them with their
//! health counters. Protocol faults are counted and logged, never fatal.
//!
//! Hand-off: the newest [`GimbalCommand`] comes from a latest-value [`LatestReader`]; the newest
//! [`GimbalFeedback`] goes to a [`LatestWriter`]. Neither side can block the other. An axis that
//! gave no valid reading for `servo_timeout_ms` raises its timeout flag in the feedback; the
//! supervisor decides what to do about it (and watches the feedback's age, which covers a
//! stuck or dead serial thread).

use std::io::{self, Read, Write};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use thiserror::Error;

use super::calibration::{AxisCalibration, GimbalConfig};
use super::scs::{self, PacketError, PacketParser, ReplyError};
use crate::bus::{LatestReader, LatestWriter, Stamped};
use crate::time::ClockRef;

/// The serial port as the driver needs it: bytes both ways and a settable read timeout.
/// Implemented for `serialport` ports; tests may implement it for an in-memory bus.
pub trait ServoPort: Read + Write + Send {
    /// Longest time the next `read` may wait before failing with `TimedOut`.
    fn set_read_timeout(&mut self, timeout: Duration) -> io::Result<()>;
    /// Drops bytes received but not yet read; returns how many (as far as the port knows).
    fn discard_input(&mut self) -> io::Result<usize>;
}

impl ServoPort for serialport::TTYPort {
    fn set_read_timeout(&mut self, timeout: Duration) -> io::Result<()> {
        serialport::SerialPort::set_timeout(self, timeout).map_err(io::Error::from)
    }

    fn discard_input(&mut self) -> io::Result<usize> {
        use serialport::SerialPort;
        let pending = self.bytes_to_read().map_err(io::Error::from)?;
        self.clear(serialport::ClearBuffer::Input)
            .map_err(io::Error::from)?;
        Ok(pending as usize)
    }
}

/// Why the serial thread could not start.
#[derive(Debug, Error)]
pub enum GimbalError {
    #[error("cannot open servo port {port} at {baud} baud: {source}")]
    Open {
        port: String,
        baud: u32,
        source: serialport::Error,
    },
    #[error("cannot start the gimbal serial thread: {0}")]
    Spawn(io::Error),
}

/// Opens the configured serial device (8N1, no flow control).
pub fn open_port(config: &GimbalConfig) -> Result<serialport::TTYPort, GimbalError> {
    let path = config.port.to_string_lossy().into_owned();
    serialport::new(path.as_str(), config.baud)
        .timeout(Duration::from_millis(config.read_timeout_ms))
        .open_native()
        .map_err(|source| GimbalError::Open {
            port: path,
            baud: config.baud,
            source,
        })
}

/// Commanded camera angles in degrees (clamped to the soft limits by the driver).
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize, serde::Deserialize)]
pub struct GimbalCommand {
    pub yaw_deg: f64,
    pub pitch_deg: f64,
}

/// One valid potentiometer reading.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct AxisReading {
    pub raw: u16,
    pub angle_deg: f64,
    /// When the reply arrived.
    #[serde(with = "crate::time::stamp")]
    pub at: Instant,
}

/// Per-axis state in the feedback.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct AxisFeedback {
    /// The goal sent this cycle (raw counts, after clamping).
    pub goal_raw: u16,
    /// The newest valid reading, possibly from an earlier cycle (check `at`).
    pub reading: Option<AxisReading>,
    /// No valid reading for longer than `servo_timeout_ms`.
    pub timed_out: bool,
}

/// Cumulative bus counters since the thread started.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
pub struct BusCounters {
    pub cycles: u64,
    /// Cycles that took longer than one period.
    pub overruns: u64,
    pub reads_ok: u64,
    /// Reads that got no reply at all.
    pub timeouts: u64,
    pub bad_checksums: u64,
    pub wrong_ids: u64,
    /// Reads that ended with part of a frame.
    pub truncated: u64,
    /// Replies with error flags, a wrong length or an impossible value.
    pub bad_replies: u64,
    /// Bytes skipped outside any frame.
    pub garbage_bytes: u64,
    /// Bytes of late replies dropped before a request (each would answer the wrong request).
    pub stale_bytes: u64,
    pub io_errors: u64,
}

/// What the serial thread publishes every cycle.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct GimbalFeedback {
    pub yaw: AxisFeedback,
    pub pitch: AxisFeedback,
    pub counters: BusCounters,
}

impl GimbalFeedback {
    /// Either servo has timed out: the health flag for the supervisor.
    pub fn servo_timeout(&self) -> bool {
        self.yaw.timed_out || self.pitch.timed_out
    }

    /// Measured (yaw, pitch) in degrees, when both axes have a reading.
    pub fn angles_deg(&self) -> Option<(f64, f64)> {
        Some((self.yaw.reading?.angle_deg, self.pitch.reading?.angle_deg))
    }
}

struct Axis {
    name: &'static str,
    servo_id: u8,
    calibration: AxisCalibration,
    last_valid: Instant,
    feedback: AxisFeedback,
}

impl Axis {
    fn new(name: &'static str, servo_id: u8, calibration: AxisCalibration, now: Instant) -> Self {
        Self {
            name,
            servo_id,
            calibration,
            last_valid: now,
            feedback: AxisFeedback {
                goal_raw: calibration.angle_to_raw(0.0),
                reading: None,
                timed_out: false,
            },
        }
    }
}

/// How one READ ended.
enum ReadOutcome {
    Position(u16),
    Failed,
}

/// The serial loop's state. `cycle` is one bus round; `run` repeats it at the configured rate.
pub struct GimbalDriver<P: ServoPort> {
    port: P,
    clock: ClockRef,
    period: Duration,
    read_timeout: Duration,
    servo_timeout: Duration,
    axes: [Axis; 2],
    parser: PacketParser,
    tx: [u8; 32],
    rx: [u8; RX_CHUNK],
    counters: BusCounters,
}

/// Bytes read per `read` call. After draining, the parser holds less than one frame, so a
/// chunk this size always fits and no byte is ever dropped.
const RX_CHUNK: usize = 64;
const _: () = assert!(RX_CHUNK + scs::MAX_FRAME_LEN <= scs::PARSER_CAPACITY);

const YAW: usize = 0;
const PITCH: usize = 1;

impl<P: ServoPort> GimbalDriver<P> {
    /// A driver for a validated config over an open port.
    pub fn new(port: P, config: &GimbalConfig, clock: ClockRef) -> Self {
        let now = clock.now();
        Self {
            port,
            clock,
            period: config.period(),
            read_timeout: Duration::from_millis(config.read_timeout_ms),
            servo_timeout: Duration::from_millis(config.servo_timeout_ms),
            axes: [("yaw", &config.yaw), ("pitch", &config.pitch)]
                .map(|(name, c)| Axis::new(name, c.servo_id, c.calibration(), now)),
            parser: PacketParser::new(),
            tx: [0; 32],
            rx: [0; RX_CHUNK],
            counters: BusCounters::default(),
        }
    }

    pub fn counters(&self) -> BusCounters {
        self.counters
    }

    /// The port (the lock-step simulator moves the servos behind an in-memory one).
    pub fn port_mut(&mut self) -> &mut P {
        &mut self.port
    }

    fn feedback(&self) -> GimbalFeedback {
        GimbalFeedback {
            yaw: self.axes[YAW].feedback,
            pitch: self.axes[PITCH].feedback,
            counters: self.counters,
        }
    }

    /// One bus round: write both goals, read both positions, update the health flags.
    pub fn cycle(&mut self, command: GimbalCommand) -> GimbalFeedback {
        self.counters.cycles += 1;
        self.write_goals(command);
        for axis in [YAW, PITCH] {
            let outcome = self.read_position(axis);
            let now = self.clock.now();
            let a = &mut self.axes[axis];
            if let ReadOutcome::Position(raw) = outcome {
                a.last_valid = now;
                a.feedback.reading = Some(AxisReading {
                    raw,
                    angle_deg: a.calibration.raw_to_angle(raw),
                    at: now,
                });
            }
            let timed_out = now.saturating_duration_since(a.last_valid) > self.servo_timeout;
            if timed_out != a.feedback.timed_out {
                if timed_out {
                    tracing::warn!(
                        axis = a.name,
                        servo_id = a.servo_id,
                        "gimbal servo timeout: no valid reading for {} ms",
                        self.servo_timeout.as_millis()
                    );
                } else {
                    tracing::info!(
                        axis = a.name,
                        servo_id = a.servo_id,
                        "gimbal servo answers again"
                    );
                }
                a.feedback.timed_out = timed_out;
            }
        }
        self.counters.garbage_bytes = self.parser.discarded_bytes();
        self.feedback()
    }

    /// Writes both axes' goals for `command` (one SYNC_WRITE).
    fn write_goals(&mut self, command: GimbalCommand) {
        for (axis, angle_deg) in self
            .axes
            .iter_mut()
            .zip([command.yaw_deg, command.pitch_deg])
        {
            axis.feedback.goal_raw = axis.calibration.angle_to_raw(angle_deg);
        }
        let targets = self
            .axes
            .each_ref()
            .map(|a| (a.servo_id, a.feedback.goal_raw));
        match scs::encode_sync_write_goal_positions(&mut self.tx, &targets) {
            Ok(n) => {
                if let Err(e) = self.port.write_all(&self.tx[..n]) {
                    self.counters.io_errors += 1;
                    tracing::debug!("gimbal: goal write failed: {e}");
                }
            }
            // Unreachable for a validated config; counted rather than trusted.
            Err(e) => {
                self.counters.io_errors += 1;
                tracing::error!("gimbal: cannot encode goal positions: {e}");
            }
        }
    }

    fn read_position(&mut self, axis: usize) -> ReadOutcome {
        let id = self.axes[axis].servo_id;
        let n = match scs::encode_read_present_position(&mut self.tx, id) {
            Ok(n) => n,
            Err(e) => {
                self.counters.io_errors += 1;
                tracing::error!("gimbal: cannot encode read for servo {id}: {e}");
                return ReadOutcome::Failed;
            }
        };
        // A reply that came after its read timed out would answer this request instead, and
        // every later read would then lag one reply behind: start each exchange empty.
        let stale = self.parser.clear() + self.port.discard_input().unwrap_or(0);
        self.counters.stale_bytes += stale as u64;
        if let Err(e) = self.port.write_all(&self.tx[..n]) {
            self.counters.io_errors += 1;
            tracing::debug!("gimbal: read request to servo {id} failed: {e}");
            return ReadOutcome::Failed;
        }
        let deadline = self.clock.now() + self.read_timeout;
        let mut saw_fault = false;
        loop {
            while let Some(result) = self.parser.next_frame() {
                match result
                    .map_err(Fault::Packet)
                    .and_then(|frame| scs::decode_position_reply(&frame, id).map_err(Fault::Reply))
                {
                    Ok(raw) => {
                        self.counters.reads_ok += 1;
                        return ReadOutcome::Position(raw);
                    }
                    Err(fault) => {
                        saw_fault = true;
                        self.count(fault, self.axes[axis].name);
                    }
                }
            }
            let remaining = deadline.saturating_duration_since(self.clock.now());
            if remaining.is_zero() {
                break;
            }
            if let Err(e) = self.port.set_read_timeout(remaining) {
                self.counters.io_errors += 1;
                tracing::debug!("gimbal: cannot set read timeout: {e}");
                break;
            }
            match self.port.read(&mut self.rx) {
                Ok(0) => break,
                Ok(n) => {
                    // Always fits: the parser was drained above (see RX_CHUNK).
                    self.parser.push(&self.rx[..n]);
                }
                Err(e)
                    if matches!(
                        e.kind(),
                        io::ErrorKind::TimedOut | io::ErrorKind::WouldBlock
                    ) =>
                {
                    break
                }
                Err(e) if e.kind() == io::ErrorKind::Interrupted => {}
                Err(e) => {
                    self.counters.io_errors += 1;
                    tracing::debug!("gimbal: read from servo {id} failed: {e}");
                    break;
                }
            }
        }
        // Nothing valid before the deadline: a partial frame is a truncation, silence a timeout.
        if let Some(truncated) = self.parser.take_truncated() {
            self.count(Fault::Packet(truncated), self.axes[axis].name);
        } else if !saw_fault {
            self.counters.timeouts += 1;
            tracing::debug!(
                axis = self.axes[axis].name,
                servo_id = id,
                "gimbal: read timed out"
            );
        }
        ReadOutcome::Failed
    }

    fn count(&mut self, fault: Fault, axis: &'static str) {
        match fault {
            Fault::Packet(PacketError::BadChecksum { .. }) => self.counters.bad_checksums += 1,
            Fault::Packet(PacketError::Truncated { .. }) => self.counters.truncated += 1,
            Fault::Packet(PacketError::BadLength { .. }) => self.counters.bad_replies += 1,
            Fault::Reply(ReplyError::WrongId { .. }) => self.counters.wrong_ids += 1,
            Fault::Reply(_) => self.counters.bad_replies += 1,
        }
        tracing::warn!(axis, "gimbal bus fault: {fault}");
    }

    /// Runs cycles at the configured rate until `stop` is requested, then sends the gimbal
    /// to centre once and returns the final counters. Before any command arrives the goal
    /// is centre.
    pub fn run(
        mut self,
        mut commands: LatestReader<Stamped<GimbalCommand>>,
        feedback: LatestWriter<Stamped<GimbalFeedback>>,
        stop: &AtomicBool,
    ) -> BusCounters {
        tracing::info!(
            period_ms = self.period.as_secs_f64() * 1e3,
            yaw_id = self.axes[YAW].servo_id,
            pitch_id = self.axes[PITCH].servo_id,
            "gimbal serial loop started"
        );
        let mut next = self.clock.now();
        while !stop.load(Ordering::Relaxed) {
            let command = commands.latest().map(|c| c.value).unwrap_or_default();
            let out = self.cycle(command);
            feedback.publish(Stamped {
                value: out,
                at: self.clock.now(),
            });
            next += self.period;
            let now = self.clock.now();
            if now > next {
                // Behind schedule: count it and restart the schedule instead of bursting.
                self.counters.overruns += 1;
                next = now;
            } else {
                self.clock.sleep_until(next);
            }
        }
        self.write_goals(GimbalCommand::default());
        let _ = self.port.flush();
        tracing::info!(counters = ?self.counters, "gimbal serial loop stopped (gimbal centred)");
        self.counters
    }
}

#[derive(Debug, Clone, Copy, Error)]
enum Fault {
    #[error(transparent)]
    Packet(PacketError),
    #[error(transparent)]
    Reply(ReplyError),
}

/// The running serial thread.
pub struct GimbalThread {
    stop: Arc<AtomicBool>,
    handle: JoinHandle<BusCounters>,
}

impl GimbalThread {
    /// Opens the configured port and starts the loop on a thread named `gimbal-serial`.
    pub fn spawn(
        config: &GimbalConfig,
        clock: ClockRef,
        commands: LatestReader<Stamped<GimbalCommand>>,
        feedback: LatestWriter<Stamped<GimbalFeedback>>,
    ) -> Result<Self, GimbalError> {
        let driver = GimbalDriver::new(open_port(config)?, config, clock);
        let stop = Arc::new(AtomicBool::new(false));
        let thread_stop = stop.clone();
        let handle = std::thread::Builder::new()
            .name("gimbal-serial".into())
            .spawn(move || driver.run(commands, feedback, &thread_stop))
            .map_err(GimbalError::Spawn)?;
        Ok(Self { stop, handle })
    }

    pub fn is_finished(&self) -> bool {
        self.handle.is_finished()
    }

    /// Requests a stop and waits for the loop (at most about one cycle). A panic in the
    /// thread comes back as `Err` with its payload, for the supervisor to report.
    pub fn stop(self) -> std::thread::Result<BusCounters> {
        self.stop.store(true, Ordering::Relaxed);
        self.handle.join()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::bus::Validate;
    use crate::gimbal::emulator::{Fault as BusFault, LoopbackPort, ServoBusEmulator};

    fn driver() -> GimbalDriver<LoopbackPort> {
        let mut config = GimbalConfig::with_port("/dev/null");
        config.pitch.direction = -1;
        config.validate().unwrap();
        GimbalDriver::new(
            LoopbackPort::new(ServoBusEmulator::pan_tilt(1, 2)),
            &config,
            crate::time::ManualClock::new(0).shared(),
        )
    }

    #[test]
    fn a_cycle_moves_both_servos_and_reads_calibrated_angles() {
        let mut d = driver();
        let fb = d.cycle(GimbalCommand {
            yaw_deg: 20.0,
            pitch_deg: 30.0,
        });
        let cal_yaw = d.axes[YAW].calibration;
        let cal_pitch = d.axes[PITCH].calibration;
        assert_eq!(
            d.port.bus.servo(1).unwrap().goal_position(),
            cal_yaw.angle_to_raw(20.0)
        );
        // Pitch is reversed: a positive angle lowers the raw count.
        assert!(d.port.bus.servo(2).unwrap().goal_position() < 512);
        let (yaw, pitch) = fb.angles_deg().unwrap();
        assert!((yaw - 20.0).abs() < 0.5 / cal_yaw.counts_per_degree + 1e-9);
        assert!((pitch - 30.0).abs() < 0.5 / cal_pitch.counts_per_degree + 1e-9);
        assert_eq!(fb.counters.reads_ok, 2);
        assert!(!fb.servo_timeout());
    }

    #[test]
    fn a_late_reply_is_dropped_instead_of_answering_the_next_read() {
        let mut d = driver();
        // A yaw reply from an earlier, timed-out exchange still waits in the input.
        d.port.bus.servo_mut(1).unwrap().follow_goal = false;
        d.port.bus.servo_mut(1).unwrap().set_present_position(100);
        let n = scs::encode_read_present_position(&mut d.tx, 1).unwrap();
        let before = d.port.discard_input().unwrap();
        assert_eq!(before, 0);
        d.port.write_all(&d.tx[..n]).unwrap();
        let late_len = {
            // What the port now holds unread: the late reply.
            let mut probe = d.port.bus.clone();
            let mut bytes = Vec::new();
            crate::gimbal::emulator::ServoBusStream::new().feed(&mut probe, &d.tx[..n], &mut bytes);
            bytes.len()
        };
        d.port.bus.servo_mut(1).unwrap().set_present_position(700);

        let fb = d.cycle(GimbalCommand::default());
        assert_eq!(
            fb.yaw.reading.map(|r| r.raw),
            Some(700),
            "the current position"
        );
        assert_eq!(fb.counters.stale_bytes, late_len as u64);
        assert_eq!(fb.counters.reads_ok, 2);
    }

    #[test]
    fn commands_beyond_the_soft_limits_are_clamped_on_the_wire() {
        let mut d = driver();
        d.cycle(GimbalCommand {
            yaw_deg: 170.0,
            pitch_deg: f64::NAN,
        });
        let yaw_goal = d.port.bus.servo(1).unwrap().goal_position();
        assert_eq!(yaw_goal, d.axes[YAW].calibration.angle_to_raw(45.0));
        assert_eq!(d.port.bus.servo(2).unwrap().goal_position(), 512);
    }

    #[test]
    fn each_fault_is_counted_once_and_the_next_cycle_recovers() {
        type Counter = fn(&BusCounters) -> u64;
        let cases: [(BusFault, Counter); 5] = [
            (BusFault::CorruptChecksum, |c| c.bad_checksums),
            (BusFault::ReplyAsId(9), |c| c.wrong_ids),
            (BusFault::Truncate { keep: 5 }, |c| c.truncated),
            (BusFault::Drop, |c| c.timeouts),
            (BusFault::GarbageBefore(vec![0x00, 0x55, 0xFF, 0x12]), |c| {
                c.garbage_bytes
            }),
        ];
        for (fault, counter) in cases {
            let mut d = driver();
            d.port.bus.inject(fault.clone());
            let fb = d.cycle(GimbalCommand::default());
            assert!(counter(&fb.counters) >= 1, "{fault:?}: {:?}", fb.counters);
            let faults = fb.counters.bad_checksums
                + fb.counters.wrong_ids
                + fb.counters.truncated
                + fb.counters.timeouts;
            let expected_faults = u64::from(!matches!(fault, BusFault::GarbageBefore(_)));
            assert_eq!(faults, expected_faults, "{fault:?}: {:?}", fb.counters);
            // Garbage does not cost the reading; every other fault costs one of the two.
            assert_eq!(fb.counters.reads_ok, 2 - expected_faults, "{fault:?}");
            let fb = d.cycle(GimbalCommand::default());
            assert_eq!(
                fb.counters.reads_ok,
                4 - expected_faults,
                "{fault:?} recovery"
            );
            assert!(fb.angles_deg().is_some());
        }
    }

    #[test]
    fn servo_error_flags_count_as_bad_replies_not_readings() {
        let mut d = driver();
        d.port.bus.inject(BusFault::ErrorFlags(0x20));
        let fb = d.cycle(GimbalCommand::default());
        assert_eq!(fb.counters.bad_replies, 1);
        assert!(fb.yaw.reading.is_none());
        assert!(fb.pitch.reading.is_some());
    }

    #[test]
    fn a_silent_servo_is_flagged_after_the_timeout_and_recovers() {
        let mut config = GimbalConfig::with_port("/dev/null");
        config.servo_timeout_ms = 20;
        let clock = crate::time::ManualClock::new(0);
        let mut d = GimbalDriver::new(
            LoopbackPort::new(ServoBusEmulator::pan_tilt(1, 2)),
            &config,
            clock.shared(),
        );
        d.port.bus.servo_mut(2).unwrap().silent = true;
        let fb = d.cycle(GimbalCommand::default());
        assert!(fb.pitch.reading.is_none());
        // On the manual clock: silent for exactly the timeout is not yet a timeout.
        clock.advance(Duration::from_millis(20));
        assert!(!d.cycle(GimbalCommand::default()).servo_timeout());
        clock.advance(Duration::from_millis(1));
        let fb = d.cycle(GimbalCommand::default());
        assert!(fb.pitch.timed_out && !fb.yaw.timed_out, "{fb:?}");
        assert!(fb.counters.timeouts >= 1);
        d.port.bus.servo_mut(2).unwrap().silent = false;
        let fb = d.cycle(GimbalCommand::default());
        assert!(!fb.servo_timeout());
        assert!(fb.pitch.reading.is_some());
    }
}
