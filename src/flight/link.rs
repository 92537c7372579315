//! The MAVLink threads: a thin rx loop around [`Telemetry::apply`] and a fixed-rate tx loop
//! around [`OffboardController`].
//!
//! Hand-off: velocity commands come in through a [`LatestReader`] (the policy never waits for
//! us); telemetry and health go out through [`LatestWriter`]s; acks travel rx -> tx on a small
//! bounded channel. The rx thread and the tx thread lock only the connection's own reader and
//! writer halves, which they do not share.
//!
//! A lost port (a USB adapter unplugged, a socket gone) shows as read errors: after
//! [`LOST_AFTER_ERRORS`] in a row the rx thread reopens the connection with backoff
//! ([`REOPEN_BACKOFF`] doubling to [`REOPEN_BACKOFF_MAX`]) and swaps it in for both threads, while
//! the heartbeat failsafe holds the vehicle.
//!
//! With `[flight.signing]`, every frame out is signed and every frame in that is unsigned,
//! signed with another key or replayed is dropped and counted ([`SignatureDrops`]).
//!
//! Stopping hands PX4 back first: the tx thread streams hold setpoints and asks for the
//! `[flight] on_exit` mode until PX4 has taken the vehicle or `hand_back_timeout_ms` passed, while
//! the rx thread keeps reading PX4's answer; only then do both threads end.

use std::io;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use crossbeam_channel::{Receiver, Sender, TrySendError};
use mavlink::dialects::common::MavMessage;
use mavlink::error::MessageReadError;

use super::config::{ConnectionSpec, FlightConfig};
use super::offboard::{FlightEvent, FlightHealth, OffboardController};
use super::port::{self, PortReader, PortWriter};
use super::setpoint::{self, Target, VelocityCommand};
use super::signing::{KeyError, Rejection, Signer, SigningKey, Verifier};
use super::telemetry::{Applied, CommandAck, Source, Telemetry};
use super::wire::{Decoder, Encoder, Received};
use crate::bus::{lock, ConfigIssues, LatestReader, LatestWriter, Validate};
use crate::time::ClockRef;

/// How long a blocked read waits before the rx thread looks at the stop flag.
const RX_POLL: Duration = Duration::from_millis(100);
/// Our heartbeat period (MAVLink's 1 Hz convention).
const HEARTBEAT_PERIOD: Duration = Duration::from_secs(1);
/// Read errors in a row (not timeouts) after which the port counts as lost and is reopened.
pub const LOST_AFTER_ERRORS: u32 = 3;
/// The first wait between reopening attempts, doubled after each failure up to the maximum.
pub const REOPEN_BACKOFF: Duration = Duration::from_millis(100);
pub const REOPEN_BACKOFF_MAX: Duration = Duration::from_secs(2);

/// The write half the tx thread sends on; the rx thread swaps in a new one when the port was
/// lost and reopened.
type SharedWriter = Mutex<PortWriter>;

/// Why the link could not start or did not stop cleanly.
#[derive(Debug, thiserror::Error)]
pub enum LinkError {
    #[error("invalid flight config:\n{0}")]
    Config(#[from] ConfigIssues),
    #[error(transparent)]
    SigningKey(#[from] KeyError),
    #[error("cannot open MAVLink connection {connection:?}: {source}")]
    Open {
        connection: String,
        #[source]
        source: io::Error,
    },
    #[error("cannot start the {thread} thread: {source}")]
    Spawn {
        thread: &'static str,
        #[source]
        source: io::Error,
    },
    #[error("the {0} thread panicked")]
    Panicked(&'static str),
}

/// A setpoint as it went out, for the flight log.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SentSetpoint {
    pub command: VelocityCommand,
    #[serde(with = "crate::time::stamp")]
    pub sent_at: Instant,
    pub engaged: bool,
}

/// What the link reads and writes.
pub struct LinkIo {
    /// Every stamp, timeout and the setpoint period read it.
    pub clock: ClockRef,
    /// The policy's newest velocity command.
    pub commands: LatestReader<VelocityCommand>,
    /// Telemetry, updated on every accepted message.
    pub telemetry: LatestWriter<Telemetry>,
    /// Health flags, updated every tx cycle.
    pub health: LatestWriter<FlightHealth>,
    /// Every setpoint sent, if someone logs them (a full channel drops and counts).
    pub setpoint_log: Option<Sender<SentSetpoint>>,
}

/// Counters, shared between the threads and readable at any time.
#[derive(Debug, Default)]
struct Counters {
    setpoints_sent: AtomicU64,
    setpoints_unsent: AtomicU64,
    heartbeats_sent: AtomicU64,
    commands_sent: AtomicU64,
    send_errors: AtomicU64,
    max_setpoint_gap_us: AtomicU64,
    received: AtomicU64,
    receive_errors: AtomicU64,
    rejected: AtomicU64,
    acks_dropped: AtomicU64,
    log_dropped: AtomicU64,
    reopens: AtomicU64,
    unsigned: AtomicU64,
    bad_signature: AtomicU64,
    replayed: AtomicU64,
}

/// Frames from PX4 dropped by the signature check (all zero with signing off).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize)]
pub struct SignatureDrops {
    /// MAVLink 1, or MAVLink 2 without a signature.
    pub unsigned: u64,
    /// Signed with another key, or altered on the way.
    pub bad_signature: u64,
    /// A timestamp already seen on its stream, or a new stream over a minute old.
    pub replayed: u64,
}

impl SignatureDrops {
    pub fn total(&self) -> u64 {
        self.unsigned + self.bad_signature + self.replayed
    }
}

/// A snapshot of the link's counters.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct LinkStats {
    pub setpoints_sent: u64,
    /// Setpoints not sent because a `udpin` link has not heard its peer yet.
    pub setpoints_unsent: u64,
    pub heartbeats_sent: u64,
    pub commands_sent: u64,
    pub send_errors: u64,
    /// The longest time between two sent setpoints.
    pub max_setpoint_gap: Duration,
    pub received: u64,
    pub receive_errors: u64,
    /// Messages from PX4 with unusable values.
    pub rejected: u64,
    pub acks_dropped: u64,
    pub log_dropped: u64,
    /// Times the connection was lost and opened again.
    pub reopens: u64,
    pub signature_drops: SignatureDrops,
}

impl Counters {
    fn snapshot(&self) -> LinkStats {
        let get = |c: &AtomicU64| c.load(Ordering::Relaxed);
        LinkStats {
            setpoints_sent: get(&self.setpoints_sent),
            setpoints_unsent: get(&self.setpoints_unsent),
            heartbeats_sent: get(&self.heartbeats_sent),
            commands_sent: get(&self.commands_sent),
            send_errors: get(&self.send_errors),
            max_setpoint_gap: Duration::from_micros(get(&self.max_setpoint_gap_us)),
            received: get(&self.received),
            receive_errors: get(&self.receive_errors),
            rejected: get(&self.rejected),
            acks_dropped: get(&self.acks_dropped),
            log_dropped: get(&self.log_dropped),
            reopens: get(&self.reopens),
            signature_drops: SignatureDrops {
                unsigned: get(&self.unsigned),
                bad_signature: get(&self.bad_signature),
                replayed: get(&self.replayed),
            },
        }
    }
}

fn bump(counter: &AtomicU64) -> u64 {
    counter.fetch_add(1, Ordering::Relaxed) + 1
}

/// Logs the 1st, 2nd, 4th, 8th... occurrence, so a broken link does not flood the log.
fn worth_logging(count: u64) -> bool {
    count.is_power_of_two()
}

/// A running MAVLink link. Hands PX4 back and stops its threads on [`stop`](Self::stop) or drop.
pub struct FlightLink {
    /// Tells the tx thread to hand back and end.
    stop: Arc<AtomicBool>,
    /// Tells the rx thread to end, once the tx thread has.
    rx_stop: Arc<AtomicBool>,
    counters: Arc<Counters>,
    rx: Option<JoinHandle<()>>,
    tx: Option<JoinHandle<()>>,
}

impl FlightLink {
    /// Validates `config`, opens the connection and starts the rx and tx threads.
    pub fn start(config: &FlightConfig, io: LinkIo) -> Result<Self, LinkError> {
        config.validate_at("flight")?;
        let spec = config
            .connection_spec()
            .map_err(|e| ConfigIssues(vec![e]))?;
        // Read the key before opening the port, so a missing key fails with nothing open.
        let key = match &config.signing {
            Some(signing) => Some(SigningKey::from_file(&signing.key_file)?),
            None => None,
        };
        let (reader, writer) = port::open(&spec, RX_POLL).map_err(|source| LinkError::Open {
            connection: config.connection.clone(),
            source,
        })?;
        let writer = Arc::new(Mutex::new(writer));
        let stop = Arc::new(AtomicBool::new(false));
        let rx_stop = Arc::new(AtomicBool::new(false));
        let counters = Arc::new(Counters::default());
        let (ack_tx, ack_rx) = crossbeam_channel::bounded(16);
        let LinkIo {
            clock,
            commands,
            telemetry: mut telemetry_out,
            health,
            setpoint_log,
        } = io;
        let telemetry_in = telemetry_out.reader();
        let source = config.target();

        let priority = config.realtime_priority;
        let rx = RxLoop {
            clock: clock.clone(),
            decoder: Decoder::new(reader, key.clone().map(Verifier::new)),
            writer: writer.clone(),
            spec,
            name: config.connection.clone(),
            source,
            telemetry: telemetry_out,
            acks: ack_tx,
            stop: rx_stop.clone(),
            counters: counters.clone(),
        };
        let rx = std::thread::Builder::new()
            .name("mavlink-rx".into())
            .spawn(move || {
                crate::sched::request_realtime("mavlink-rx", priority);
                rx.run()
            })
            .map_err(|source| LinkError::Spawn {
                thread: "mavlink-rx",
                source,
            })?;

        let started = clock.now();
        let link_id = config.signing.as_ref().map_or(0, |s| s.link_id);
        let tx = TxLoop {
            clock,
            writer,
            encoder: Encoder::new(
                config.system_id,
                config.component_id,
                key.map(|key| Signer::new(key, link_id)),
            ),
            target: config.target(),
            period: config.setpoint_period(),
            hand_back_timeout: config.hand_back_timeout(),
            controller: OffboardController::new(config, started),
            started,
            commands,
            telemetry: telemetry_in,
            acks: ack_rx,
            health,
            setpoint_log,
            stop: stop.clone(),
            counters: counters.clone(),
        };
        let tx = match std::thread::Builder::new()
            .name("mavlink-tx".into())
            .spawn(move || {
                crate::sched::request_realtime("mavlink-tx", priority);
                tx.run()
            }) {
            Ok(tx) => tx,
            Err(source) => {
                rx_stop.store(true, Ordering::Relaxed);
                let _ = rx.join();
                return Err(LinkError::Spawn {
                    thread: "mavlink-tx",
                    source,
                });
            }
        };
        tracing::info!(
            connection = %config.connection,
            rate_hz = config.setpoint_rate_hz,
            signed = config.signing.is_some(),
            "MAVLink link started"
        );
        Ok(Self {
            stop,
            rx_stop,
            counters,
            rx: Some(rx),
            tx: Some(tx),
        })
    }

    pub fn stats(&self) -> LinkStats {
        self.counters.snapshot()
    }

    /// Whether both threads are still running (a panicked thread has finished).
    pub fn is_running(&self) -> bool {
        [&self.rx, &self.tx]
            .into_iter()
            .all(|t| t.as_ref().is_some_and(|t| !t.is_finished()))
    }

    /// Hands PX4 back (within `hand_back_timeout_ms`), stops both threads (then within about
    /// `RX_POLL`) and returns the final counters.
    pub fn stop(mut self) -> Result<LinkStats, LinkError> {
        self.shutdown()?;
        Ok(self.counters.snapshot())
    }

    fn shutdown(&mut self) -> Result<(), LinkError> {
        self.stop.store(true, Ordering::Relaxed);
        // The rx thread reads PX4's answer to the hand-back: it ends after the tx thread.
        let tx = self.tx.take().map(JoinHandle::join);
        self.rx_stop.store(true, Ordering::Relaxed);
        let rx = self.rx.take().map(JoinHandle::join);
        if matches!(tx, Some(Err(_))) {
            return Err(LinkError::Panicked("mavlink-tx"));
        }
        if matches!(rx, Some(Err(_))) {
            return Err(LinkError::Panicked("mavlink-rx"));
        }
        Ok(())
    }
}

impl Drop for FlightLink {
    fn drop(&mut self) {
        if let Err(error) = self.shutdown() {
            tracing::error!("{error}");
        }
    }
}

struct RxLoop {
    clock: ClockRef,
    decoder: Decoder<PortReader>,
    writer: Arc<SharedWriter>,
    spec: ConnectionSpec,
    /// The `connection` string, for the log.
    name: String,
    source: Source,
    telemetry: LatestWriter<Telemetry>,
    acks: Sender<CommandAck>,
    stop: Arc<AtomicBool>,
    counters: Arc<Counters>,
}

impl RxLoop {
    /// Opens the connection again until it works (or the link stops), waiting longer after each
    /// failure, and swaps it in for both threads.
    fn reopen(&mut self, error: &MessageReadError) {
        tracing::warn!(
            connection = %self.name,
            "MAVLink link lost ({error}): reopening; the heartbeat failsafe holds meanwhile"
        );
        let mut backoff = REOPEN_BACKOFF;
        for attempt in 1u32.. {
            // Wait in short steps, so a stop is not delayed by a long backoff.
            let step = RX_POLL.min(backoff);
            for _ in 0..(backoff.as_millis() / step.as_millis()).max(1) {
                if self.stop.load(Ordering::Relaxed) {
                    return;
                }
                std::thread::sleep(step);
            }
            match port::open(&self.spec, RX_POLL) {
                Ok((reader, writer)) => {
                    self.decoder.replace_source(reader);
                    *lock(&self.writer) = writer;
                    bump(&self.counters.reopens);
                    tracing::info!(connection = %self.name, attempt, "MAVLink link reopened");
                    return;
                }
                Err(error) => {
                    tracing::debug!(connection = %self.name, attempt, "reopening failed: {error}");
                    backoff = (backoff * 2).min(REOPEN_BACKOFF_MAX);
                }
            }
        }
    }

    /// Counts a frame the signature check dropped, logging the first few of each kind.
    fn count_rejection(&self, rejection: Rejection) {
        let counter = match rejection {
            Rejection::Unsigned => &self.counters.unsigned,
            Rejection::BadSignature => &self.counters.bad_signature,
            Rejection::Replayed => &self.counters.replayed,
        };
        let count = bump(counter);
        if worth_logging(count) {
            tracing::warn!(
                count,
                ?rejection,
                "MAVLink frame dropped by the signature check"
            );
        }
    }

    fn run(mut self) {
        let mut telemetry = Telemetry::default();
        let mut errors_in_a_row = 0u32;
        while !self.stop.load(Ordering::Relaxed) {
            let received = self.decoder.next(self.clock.unix_now());
            let (header, message) = match received {
                Ok(Received::Message(header, message)) => (header, message),
                Ok(Received::Rejected(rejection)) => {
                    errors_in_a_row = 0;
                    self.count_rejection(rejection);
                    continue;
                }
                Err(MessageReadError::Io(e))
                    if matches!(
                        e.kind(),
                        io::ErrorKind::WouldBlock | io::ErrorKind::TimedOut
                    ) =>
                {
                    continue;
                }
                Err(error) => {
                    let count = bump(&self.counters.receive_errors);
                    if worth_logging(count) {
                        tracing::warn!(count, "MAVLink receive error: {error}");
                    }
                    if matches!(error, MessageReadError::Io(_)) {
                        errors_in_a_row += 1;
                        if errors_in_a_row >= LOST_AFTER_ERRORS {
                            self.reopen(&error);
                            errors_in_a_row = 0;
                        } else {
                            // A broken port would otherwise spin this thread.
                            std::thread::sleep(RX_POLL);
                        }
                    }
                    continue;
                }
            };
            errors_in_a_row = 0;
            let now = self.clock.now();
            bump(&self.counters.received);
            match telemetry.apply(&header, &message, self.source, now) {
                Applied::Ignored => {}
                Applied::Updated => self.telemetry.publish(telemetry),
                Applied::Rejected => {
                    let count = bump(&self.counters.rejected);
                    if worth_logging(count) {
                        tracing::warn!(count, "unusable PX4 telemetry: {message:?}");
                    }
                }
                Applied::Ack(ack) => {
                    if let Err(TrySendError::Full(_)) = self.acks.try_send(ack) {
                        bump(&self.counters.acks_dropped);
                    }
                }
            }
        }
    }
}

struct TxLoop {
    clock: ClockRef,
    writer: Arc<SharedWriter>,
    encoder: Encoder,
    target: Target,
    period: Duration,
    hand_back_timeout: Duration,
    controller: OffboardController,
    started: Instant,
    commands: LatestReader<VelocityCommand>,
    telemetry: LatestReader<Telemetry>,
    acks: Receiver<CommandAck>,
    health: LatestWriter<FlightHealth>,
    setpoint_log: Option<Sender<SentSetpoint>>,
    stop: Arc<AtomicBool>,
    counters: Arc<Counters>,
}

impl TxLoop {
    fn send(&mut self, message: &MavMessage) -> bool {
        let frame = self.encoder.encode(message, self.clock.unix_now());
        match lock(&self.writer).write_frame(frame.raw_bytes()) {
            Ok(sent) => sent,
            Err(error) => {
                let count = bump(&self.counters.send_errors);
                if worth_logging(count) {
                    tracing::warn!(count, "MAVLink send error: {error}");
                }
                false
            }
        }
    }

    fn run(mut self) {
        let mut next_tick = self.started;
        // Heartbeat first, so PX4 and any GCS see us before the first setpoint.
        let mut next_heartbeat = self.started;
        let mut last_setpoint: Option<Instant> = None;
        let mut telemetry = Telemetry::default();
        let mut hand_back_until: Option<Instant> = None;
        loop {
            let now = self.clock.now();
            if hand_back_until.is_none() && self.stop.load(Ordering::Relaxed) {
                self.controller.begin_hand_back();
                hand_back_until = Some(now + self.hand_back_timeout);
            }
            if now >= next_heartbeat {
                if self.send(&setpoint::companion_heartbeat()) {
                    bump(&self.counters.heartbeats_sent);
                }
                next_heartbeat += HEARTBEAT_PERIOD;
                if next_heartbeat < now {
                    next_heartbeat = now + HEARTBEAT_PERIOD;
                }
            }

            if let Some(newest) = self.telemetry.get() {
                telemetry = newest;
            }
            while let Ok(ack) = self.acks.try_recv() {
                self.controller.on_ack(&ack, now);
            }
            if let Some(command) = self.controller.update(&telemetry, now) {
                if self.send(&command) {
                    bump(&self.counters.commands_sent);
                }
            }
            if let Some(until) = hand_back_until {
                if self.controller.handed_back() {
                    break;
                }
                if now >= until {
                    tracing::warn!(
                        timeout_ms = self.hand_back_timeout.as_millis() as u64,
                        "PX4 did not take the vehicle back in time: stopping the setpoint stream \
                         anyway (PX4's offboard-loss failsafe follows)"
                    );
                    break;
                }
            }

            let newest_command = self.commands.get();
            let setpoint = self.controller.setpoint(newest_command.as_ref(), now);
            let boot_ms =
                u32::try_from(now.duration_since(self.started).as_millis()).unwrap_or(u32::MAX);
            let message = setpoint::velocity_setpoint(&setpoint, self.target, boot_ms);
            if self.send(&message) {
                let sent_at = self.clock.now();
                bump(&self.counters.setpoints_sent);
                if let Some(previous) = last_setpoint {
                    let gap = u64::try_from(sent_at.duration_since(previous).as_micros())
                        .unwrap_or(u64::MAX);
                    self.counters
                        .max_setpoint_gap_us
                        .fetch_max(gap, Ordering::Relaxed);
                }
                last_setpoint = Some(sent_at);
                if let Some(log) = &self.setpoint_log {
                    let entry = SentSetpoint {
                        command: setpoint,
                        sent_at,
                        engaged: self.controller.is_engaged(),
                    };
                    if let Err(TrySendError::Full(_)) = log.try_send(entry) {
                        bump(&self.counters.log_dropped);
                    }
                }
            } else {
                bump(&self.counters.setpoints_unsent);
            }

            for event in self.controller.events() {
                log_event(&event);
            }
            self.health.publish(self.controller.health(now));

            next_tick += self.period;
            let now = self.clock.now();
            if next_tick <= now {
                // We fell behind (a stall): do not burst to catch up, just keep the period.
                next_tick = now + self.period;
            }
            self.clock.sleep_until(next_tick);
        }
        for event in self.controller.events() {
            log_event(&event);
        }
    }
}

fn log_event(event: &FlightEvent) {
    use super::offboard::FlightEvent as E;
    match event {
        E::CommandFailed { kind, failure } => {
            tracing::warn!(?kind, ?failure, "PX4 command failed")
        }
        E::HeartbeatLost | E::Disengaged(_) => tracing::warn!(?event, "flight link"),
        E::CommandSent { attempt: 1, .. } => tracing::debug!(?event, "flight link"),
        E::CommandSent { kind, attempt } => {
            tracing::info!(?kind, attempt, "retrying PX4 command")
        }
        _ => tracing::info!(?event, "flight link"),
    }
}
