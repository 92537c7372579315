//! The flight executor: the flight core ([`crate::tick`]) on threads, with latest-value
//! hand-offs from the camera, GazeLNN, the MAVLink link and the servo bus.
//!
//! ```text
//! camera ──Arc<Frame>──> attention ──AttentionOut──> core ──VelocityCommand──> mavlink tx
//!    └──────(attention off)─────────────────────────────^   └──GimbalCommand──> gimbal serial
//! telemetry (mavlink rx), FlightHealth (tx), GimbalFeedback (serial) ──> core
//! ```
//!
//! Hand-offs are latest-value slots ([`latest`](mod@crate::bus::latest)): no producer ever waits
//! for a consumer and no lock is shared on the hot path. Every value carries a stamp from the
//! injected clock. The core stage ticks at `failsafe.supervisor_rate_hz` (at least the policy
//! rate): each tick checks the failsafes and, every policy period, steps the policy; a hold (zero
//! velocity, gimbal centred) goes out the tick it begins. Every stage runs under the one stage
//! runner ([`stage`]): a panic is logged, latched as `thread_failed` (hold for the rest of the run)
//! and reported by [`Runtime::status`] and [`Summary::errors`], never a silent exit. If the core
//! cannot publish, the MAVLink tx thread still streams hold setpoints once the last command is
//! older than `flight.command_timeout_ms`.

pub mod flightlog;
pub mod stage;

use std::sync::atomic::{AtomicBool, AtomicU32, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use serde::Serialize;

use crate::attention::GazeLnn;
use crate::bus::{latest, lock, LatestReader, LatestWriter, Stamped, Validate};
use crate::camera::{CameraSource, Frame, FrameStatus};
use crate::config::Config;
use crate::flight::{
    FlightHealth, FlightLink, LinkIo, LinkStats, SignatureDrops, Telemetry, VelocityCommand,
};
use crate::gimbal::{GimbalCommand, GimbalFeedback, GimbalThread};
use crate::recording::{RecorderThread, Recording, RecordingSummary, TickRecorder};
use crate::tick::failsafe::{reason, FailsafeEvent};
use crate::tick::{AttentionInput, Core, FrameInput, TickInputs};
use crate::time::{ClockRef, MonotonicClock, Stopwatch};
use flightlog::{FlightLog, LogSender, Record, Stage, StageLatency};
use stage::{spawn_stage, Flow, Pace, Throttle};

pub use crate::tick::BoxedPolicy;

/// Overrides for [`Runtime::start_with`] (the simulator and tests).
#[derive(Default)]
pub struct RuntimeOptions {
    /// Runs this policy instead of `[policy]`'s reactive controller.
    pub policy: Option<BoxedPolicy>,
    /// The clock every stamp, age and period reads (monotonic when `None`).
    pub clock: Option<ClockRef>,
    /// The mission's current waypoint (NED metres), as a mission planner hands it on;
    /// `[runtime] goal_ned_m` until the first one is published.
    pub waypoints: Option<LatestReader<nalgebra::Vector3<f32>>>,
    /// Makes [`Runtime::take_observers`] return readers of the pipeline's slots.
    pub observe: bool,
    /// Replace an existing `[log] recording` file (the simulator's) instead of numbering anew.
    pub overwrite_recording: bool,
}

/// Readers of the pipeline's own hand-off slots, for whoever watches the flight (the
/// software-in-the-loop simulator). They are extra readers of latest-value slots, so a
/// watcher that falls behind only skips values and never slows a thread.
pub struct Observers {
    pub attention: Option<LatestReader<AttentionOut>>,
    /// The MAVLink link's view of PX4 (heartbeat, offboard, engaged).
    pub health: LatestReader<FlightHealth>,
}

/// One camera frame as handed on, stamped when it arrived.
#[derive(Clone)]
struct FrameOut {
    frame: Arc<Frame>,
    at: Instant,
}

/// One frame's attention: the frame it was computed on, its scanpath (colour-image pixels) and
/// its heatmap over the colour image.
#[derive(Clone)]
pub struct AttentionOut {
    frame: FrameOut,
    maps: Arc<AttentionMaps>,
    at: Instant,
}

/// The reusable buffers of one [`AttentionOut`].
struct AttentionMaps {
    heatmap: Vec<f32>,
    fixations: Vec<[f32; 2]>,
}

impl AttentionMaps {
    fn new((width, height): (u32, u32)) -> Self {
        Self {
            heatmap: vec![0.0; width as usize * height as usize],
            fixations: Vec::with_capacity(8),
        }
    }
}

impl FrameOut {
    fn input(&self) -> FrameInput<'_> {
        FrameInput {
            frame: &self.frame,
            at: self.at,
        }
    }
}

impl AttentionOut {
    /// The camera frame GazeLNN saw.
    pub fn frame(&self) -> &Frame {
        &self.frame.frame
    }

    /// The fixation heatmap at `[attention] heatmap_width x heatmap_height`, row-major.
    pub fn heatmap(&self) -> &[f32] {
        &self.maps.heatmap
    }

    /// The predicted fixations in the frame's colour pixels, in order.
    pub fn fixations(&self) -> &[[f32; 2]] {
        &self.maps.fixations
    }
}

/// Reuses `Arc`s that readers have let go of, so the steady state allocates nothing.
struct Ring<T> {
    slots: Vec<Arc<T>>,
    next: usize,
}

impl<T> Ring<T> {
    fn new(make: impl Fn() -> T, len: usize) -> Self {
        Self {
            slots: (0..len).map(|_| Arc::new(make())).collect(),
            next: 0,
        }
    }

    /// A slot nobody else holds (a new one when every slot is still read somewhere).
    fn take(&mut self, make: impl FnOnce() -> T) -> &mut Arc<T> {
        let i = self.next;
        self.next = (self.next + 1) % self.slots.len();
        if Arc::get_mut(&mut self.slots[i]).is_none() {
            self.slots[i] = Arc::new(make());
        }
        &mut self.slots[i]
    }
}

/// State every thread can see, updated with atomics (events and errors only on transitions).
#[derive(Default)]
struct Shared {
    stop: Arc<AtomicBool>,
    /// The failsafe's reason bits; the hold flag is [`HOLD_BIT`].
    failsafe: AtomicU32,
    frames: AtomicU64,
    dropped_frames: AtomicU64,
    attended_frames: AtomicU64,
    policy_steps: AtomicU64,
    held_steps: AtomicU64,
    rejected_actions: AtomicU64,
    camera_ended: AtomicBool,
    thread_failed: AtomicBool,
    errors: Mutex<Vec<String>>,
    events: Mutex<Vec<FailsafeEvent>>,
    log_dropped: Arc<AtomicU64>,
}

const HOLD_BIT: u32 = 1 << 31;

impl Shared {
    fn fail(&self, log: &LogSender, at: Instant, message: String) {
        tracing::error!(
            "{message}; holding (zero velocity, gimbal centred) for the rest of the run"
        );
        self.thread_failed.store(true, Ordering::Release);
        log.send(Record::Error(at, message.clone()));
        lock(&self.errors).push(message);
    }
}

/// A snapshot of the running pipeline.
#[derive(Debug, Clone, Serialize)]
pub struct Status {
    /// The policy's output is replaced by hold.
    pub holding: bool,
    /// The failing checks (see [`reason`]).
    pub reasons: Vec<&'static str>,
    pub frames: u64,
    pub policy_steps: u64,
    pub setpoints_sent: u64,
    pub failsafe_events: Vec<FailsafeEvent>,
    /// Thread failures (panics, a link or serial thread that died); any entry latches the hold.
    pub errors: Vec<String>,
    pub camera_ended: bool,
}

/// What [`Runtime::stop`] reports.
#[derive(Debug, Clone, Serialize)]
pub struct Summary {
    pub duration_s: f64,
    /// Camera frames received.
    pub frames: u64,
    /// Frames the source dropped (gaps in its sequence numbers).
    pub dropped_frames: u64,
    /// Frames GazeLNN ran on (the rest were superseded while it was busy).
    pub attended_frames: u64,
    pub policy_steps: u64,
    /// Policy steps whose output was replaced by hold.
    pub held_steps: u64,
    pub rejected_actions: u64,
    pub setpoints_sent: u64,
    pub setpoint_rate_hz: f64,
    pub max_setpoint_gap_ms: f64,
    /// The MAVLink link's health: messages read from PX4, those with unusable values, failed
    /// reads and writes, and how often the port was lost and opened again.
    pub messages_received: u64,
    pub messages_rejected: u64,
    pub receive_errors: u64,
    pub send_errors: u64,
    pub link_reopens: u64,
    /// Frames from PX4 dropped by `[flight.signing]`.
    pub signature_drops: SignatureDrops,
    pub latency: Vec<StageLatency>,
    pub failsafe_events: Vec<FailsafeEvent>,
    pub errors: Vec<String>,
    pub log_lines: u64,
    pub log_records_dropped: u64,
    /// Flight-log lines that could not be written (a full disk, a removed card).
    pub log_write_errors: u64,
    /// The MCAP recording, when `[log] recording` or the live view was on.
    pub recording: Option<RecordingSummary>,
}

impl Summary {
    /// A few human-readable lines.
    pub fn to_text(&self) -> String {
        let mut text = format!(
            "{:.1} s: {} frames ({} dropped, {} attended), {} policy steps ({} held, {} rejected actions), \
             {} setpoints at {:.1} Hz (max gap {:.0} ms), {} failsafe events\n",
            self.duration_s,
            self.frames,
            self.dropped_frames,
            self.attended_frames,
            self.policy_steps,
            self.held_steps,
            self.rejected_actions,
            self.setpoints_sent,
            self.setpoint_rate_hz,
            self.max_setpoint_gap_ms,
            self.failsafe_events.len(),
        );
        for stage in &self.latency {
            text += &format!(
                "  {:<12} n={:<6} p50 {:>7.2} ms  p99 {:>7.2} ms\n",
                stage.stage.name(),
                stage.count,
                stage.p50_ms,
                stage.p99_ms
            );
        }
        text += &format!(
            "  MAVLink: {} messages from PX4 ({} unusable), {} read and {} write errors, {} reopens\n",
            self.messages_received,
            self.messages_rejected,
            self.receive_errors,
            self.send_errors,
            self.link_reopens
        );
        if self.log_write_errors > 0 {
            text += &format!(
                "  flight log: {} lines could not be written\n",
                self.log_write_errors
            );
        }
        let drops = &self.signature_drops;
        if drops.total() > 0 {
            text += &format!(
                "  MAVLink frames dropped by the signature check: {} unsigned, {} badly signed, \
                 {} replayed\n",
                drops.unsigned, drops.bad_signature, drops.replayed
            );
        }
        if let Some(r) = &self.recording {
            let messages: u64 = r.messages.values().sum();
            let path = r
                .path
                .as_ref()
                .map_or("(live view only)".into(), |p| p.display().to_string());
            text += &format!(
                "  recording {path}: {messages} messages, {:.1} MB ({:.1} MB a minute), {} dropped\n",
                r.bytes as f64 / 1e6,
                r.mb_per_minute,
                r.dropped
            );
        }
        for error in &self.errors {
            text += &format!("  error: {error}\n");
        }
        text
    }
}

/// The running pipeline.
pub struct Runtime {
    started: Instant,
    shared: Arc<Shared>,
    clock: ClockRef,
    stages: Vec<(&'static str, JoinHandle<()>)>,
    link: Option<Arc<FlightLink>>,
    gimbal: Option<Arc<GimbalThread>>,
    logger: Option<JoinHandle<flightlog::LogTotals>>,
    recorder: Option<RecorderThread>,
    observers: Option<Observers>,
}

impl Runtime {
    /// Validates `config`, loads the model, opens PX4's link and the servo port, and starts
    /// every thread. Errors name what could not be started.
    pub fn start(config: Config, camera: Box<dyn CameraSource>) -> Result<Runtime> {
        Self::start_with(config, camera, RuntimeOptions::default())
    }

    /// [`start`](Self::start) with overrides (another policy, another clock).
    pub fn start_with(
        config: Config,
        camera: Box<dyn CameraSource>,
        options: RuntimeOptions,
    ) -> Result<Runtime> {
        if let Err(issues) = config.validate() {
            let list: Vec<String> = issues.0.iter().map(|i| format!("  {i}")).collect();
            anyhow::bail!("invalid config:\n{}", list.join("\n"));
        }
        let clock = options.clock.unwrap_or_else(MonotonicClock::shared);
        let started = clock.now();
        // A recording (or the simulator) knows its own intrinsics better than the config.
        let core = Core::new(&config, camera.info().model, options.policy, started)?;
        let recording = Recording::start(
            &config,
            options.overwrite_recording,
            camera.info().model,
            clock.zero(),
            started,
        )?;
        let attention = &config.attention;
        let model = attention.enabled.then(|| attention.load()).transpose()?;

        let log_dropped = Arc::new(AtomicU64::new(0));
        let shared = Arc::new(Shared {
            failsafe: AtomicU32::new(HOLD_BIT),
            log_dropped: log_dropped.clone(),
            ..Shared::default()
        });
        // Until the Runtime exists, an early return must stop the threads already started.
        let abort = StopOnDrop(Some(shared.clone()));
        let flight_log = FlightLog::create(config.log.flight_log.as_deref(), started)
            .with_context(|| format!("cannot create the flight log {:?}", config.log.flight_log))?
            .with_recorder(recording.as_ref().map(Recording::recorder));
        let (tick_recorder, recorder_thread) = match recording {
            Some(Recording { ticks, thread }) => (Some(ticks), Some(thread)),
            None => (None, None),
        };
        let (record_tx, record_rx) = crossbeam_channel::bounded(4096);
        let (setpoint_tx, setpoint_rx) = crossbeam_channel::bounded(1024);
        let log = LogSender {
            tx: record_tx,
            dropped: log_dropped,
        };

        // Slots. Readers are made before the writers move to their threads.
        let mut frames = LatestWriter::<FrameOut>::new();
        let frames_for_attention = frames.reader();
        let frames_for_core = frames.reader();
        let mut attention = LatestWriter::<AttentionOut>::new();
        let attention_for_core = attention.reader();
        let attention_for_observer = options.observe.then(|| attention.reader());
        let mut commands = LatestWriter::<VelocityCommand>::new();
        let commands_for_link = commands.reader();
        let mut telemetry = LatestWriter::<Telemetry>::new();
        let telemetry_for_core = telemetry.reader();
        let mut health = LatestWriter::<FlightHealth>::new();
        let health_for_core = health.reader();
        let health_for_observer = options.observe.then(|| health.reader());

        let link = FlightLink::start(
            &config.flight,
            LinkIo {
                clock: clock.clone(),
                commands: commands_for_link,
                telemetry,
                health,
                setpoint_log: Some(setpoint_tx),
            },
        )
        .context("cannot start the MAVLink link")?;
        let link = Arc::new(link);

        // The core's reader of the feedback is made before its writer moves to the serial thread.
        let (gimbal, gimbal_commands, feedback_for_core) = match &config.gimbal {
            Some(gimbal_config) => {
                let (command_pub, command_sub) = latest::<Stamped<GimbalCommand>>();
                let (feedback_pub, feedback_sub) = latest::<Stamped<GimbalFeedback>>();
                let thread =
                    GimbalThread::spawn(gimbal_config, clock.clone(), command_sub, feedback_pub)
                        .context("cannot start the gimbal serial thread")?;
                (
                    Some(Arc::new(thread)),
                    Some(command_pub),
                    Some(feedback_sub),
                )
            }
            None => (None, None, None),
        };
        let observers = health_for_observer.map(|health| Observers {
            attention: attention_for_observer,
            health,
        });

        let logger = std::thread::Builder::new()
            .name("flight-log".into())
            .spawn(move || flight_log.run(record_rx, setpoint_rx))
            .context("cannot start the flight-log thread")?;

        let mut stages = Vec::new();
        let mut spawn = |name: &'static str,
                         pace: Pace,
                         priority: u8,
                         body: Box<dyn FnMut() -> Flow + Send>| {
            let (failed, log, clock_for_panic) = (shared.clone(), log.clone(), clock.clone());
            let handle = spawn_stage(
                name,
                clock.clone(),
                pace,
                priority,
                shared.stop.clone(),
                move |message| failed.fail(&log, clock_for_panic.now(), message),
                body,
            )?;
            stages.push((name, handle));
            anyhow::Ok(())
        };
        spawn(
            "camera",
            Pace::SelfPaced,
            0,
            Box::new(camera_stage(camera, frames, &shared, &log, &clock)),
        )?;
        let attention_enabled = model.is_some();
        if let Some(model) = model {
            let stage = attention_stage(
                model,
                &config,
                frames_for_attention,
                attention,
                &shared,
                &log,
                &clock,
            );
            spawn("attention", Pace::SelfPaced, 0, Box::new(stage))?;
        }
        let rate_hz = config
            .failsafe
            .supervisor_rate_hz
            .max(config.runtime.policy_rate_hz);
        let core_priority = config.runtime.realtime_priority;
        let mut core_stage = CoreStage {
            core,
            clock: clock.clone(),
            frames: frames_for_core,
            attention: attention_for_core,
            telemetry: telemetry_for_core,
            health: health_for_core,
            gimbal_feedback: feedback_for_core,
            waypoints: options.waypoints,
            commands,
            gimbal_commands,
            link: link.clone(),
            gimbal: gimbal.clone(),
            link_failed: false,
            gimbal_failed: false,
            rejections: Throttle::default(),
            shared: shared.clone(),
            log: log.clone(),
            recording: tick_recorder,
        };
        spawn(
            "core",
            Pace::Every(Duration::from_secs_f64(1.0 / rate_hz)),
            core_priority,
            Box::new(move || core_stage.cycle()),
        )?;
        drop(log);
        abort.disarm();
        tracing::info!(
            attention = attention_enabled,
            gimbal = config.gimbal.is_some(),
            "pipeline started"
        );
        Ok(Runtime {
            started,
            shared,
            clock,
            stages,
            link: Some(link),
            gimbal,
            logger: Some(logger),
            recorder: recorder_thread,
            observers,
        })
    }

    /// The readers asked for with [`RuntimeOptions::observe`] (once).
    pub fn take_observers(&mut self) -> Option<Observers> {
        self.observers.take()
    }

    /// The current failsafe state, counters and errors.
    pub fn status(&self) -> Status {
        let word = self.shared.failsafe.load(Ordering::Acquire);
        Status {
            holding: word & HOLD_BIT != 0,
            reasons: reason::names(word & !HOLD_BIT),
            frames: self.shared.frames.load(Ordering::Relaxed),
            policy_steps: self.shared.policy_steps.load(Ordering::Relaxed),
            setpoints_sent: self.link.as_ref().map_or(0, |l| l.stats().setpoints_sent),
            failsafe_events: lock(&self.shared.events).clone(),
            errors: lock(&self.shared.errors).clone(),
            camera_ended: self.shared.camera_ended.load(Ordering::Relaxed),
        }
    }

    /// The first thread failure, if any (the CLI exits non-zero on it).
    pub fn failure(&self) -> Option<String> {
        lock(&self.shared.errors).first().cloned()
    }

    /// Stops every stage, then centres the gimbal and stops the link last, so hold setpoints
    /// stream until the end; reports.
    pub fn stop(mut self) -> Summary {
        self.shared.stop.store(true, Ordering::Release);
        for (name, handle) in self.stages.drain(..) {
            if handle.join().is_err() {
                lock(&self.shared.errors).push(format!("the {name} thread could not be joined"));
            }
        }
        if let Some(gimbal) = self.gimbal.take().and_then(|g| Arc::try_unwrap(g).ok()) {
            if let Err(payload) = gimbal.stop() {
                lock(&self.shared.errors).push(format!(
                    "the gimbal serial thread panicked: {}",
                    crate::tick::panic_message(&*payload)
                ));
            }
        }
        let link = match self.link.take().map(Arc::try_unwrap) {
            Some(Ok(link)) => link.stop().unwrap_or_else(|error| {
                lock(&self.shared.errors).push(error.to_string());
                LinkStats::default()
            }),
            Some(Err(link)) => link.stats(),
            None => LinkStats::default(),
        };
        let totals = self
            .logger
            .take()
            .and_then(|h| h.join().ok())
            .unwrap_or_default();
        // Every handle of the recorder went with the stages and the logger.
        let recording = self.recorder.take().and_then(|thread| {
            thread
                .finish()
                .inspect_err(|error| lock(&self.shared.errors).push(format!("{error:#}")))
                .ok()
        });
        let duration_s = self
            .clock
            .now()
            .saturating_duration_since(self.started)
            .as_secs_f64();
        let s = &self.shared;
        Summary {
            duration_s,
            frames: s.frames.load(Ordering::Relaxed),
            dropped_frames: s.dropped_frames.load(Ordering::Relaxed),
            attended_frames: s.attended_frames.load(Ordering::Relaxed),
            policy_steps: s.policy_steps.load(Ordering::Relaxed),
            held_steps: s.held_steps.load(Ordering::Relaxed),
            rejected_actions: s.rejected_actions.load(Ordering::Relaxed),
            setpoints_sent: link.setpoints_sent,
            setpoint_rate_hz: link.setpoints_sent as f64 / duration_s.max(1e-9),
            max_setpoint_gap_ms: link.max_setpoint_gap.as_secs_f64() * 1e3,
            messages_received: link.received,
            messages_rejected: link.rejected,
            receive_errors: link.receive_errors,
            send_errors: link.send_errors,
            link_reopens: link.reopens,
            signature_drops: link.signature_drops,
            latency: totals.stages,
            failsafe_events: lock(&s.events).clone(),
            errors: lock(&s.errors).clone(),
            log_lines: totals.lines,
            log_write_errors: totals.write_errors,
            log_records_dropped: s.log_dropped.load(Ordering::Relaxed),
            recording,
        }
    }
}

/// Sets the stop flag when dropped, unless disarmed.
struct StopOnDrop(Option<Arc<Shared>>);

impl StopOnDrop {
    fn disarm(mut self) {
        self.0 = None;
    }
}

impl Drop for StopOnDrop {
    fn drop(&mut self) {
        if let Some(shared) = &self.0 {
            shared.stop.store(true, Ordering::Release);
        }
    }
}

impl Drop for Runtime {
    fn drop(&mut self) {
        self.shared.stop.store(true, Ordering::Release);
    }
}

/// Reads the camera into a ring of reused frames and hands each one on.
fn camera_stage(
    mut camera: Box<dyn CameraSource>,
    frames: LatestWriter<FrameOut>,
    shared: &Arc<Shared>,
    log: &LogSender,
    clock: &ClockRef,
) -> impl FnMut() -> Flow + Send {
    let (shared, log, clock) = (shared.clone(), log.clone(), clock.clone());
    let info = camera.info();
    let (cw, ch, dw, dh) = (
        info.colour_width,
        info.colour_height,
        info.depth_width,
        info.depth_height,
    );
    // Readers hold at most a few frames at once (attention, core, one in flight).
    let mut ring = Ring::new(|| Frame::new(cw, ch, dw, dh), 6);
    let (mut last_seq, mut errors) = (None, Throttle::default());
    move || {
        let slot = ring.take(|| Frame::new(cw, ch, dw, dh));
        let frame = Arc::get_mut(slot).expect("the ring hands out unshared slots");
        let watch = Stopwatch::start();
        match camera.next_frame(frame) {
            Ok(FrameStatus::Frame) => {
                let at = clock.now();
                if let Some(last) = last_seq {
                    let gap = frame.seq.saturating_sub(last).saturating_sub(1);
                    shared.dropped_frames.fetch_add(gap, Ordering::Relaxed);
                }
                last_seq = Some(frame.seq);
                shared.frames.fetch_add(1, Ordering::Relaxed);
                log.send(Record::Frame {
                    at,
                    seq: frame.seq,
                    stamp_ns: frame.stamp_ns,
                });
                log.timing(Stage::Camera, at, watch.elapsed());
                frames.publish(FrameOut {
                    frame: slot.clone(),
                    at,
                });
                Flow::Continue
            }
            Ok(FrameStatus::EndOfStream) => {
                tracing::warn!("camera: end of stream; the stale-camera failsafe holds");
                shared.camera_ended.store(true, Ordering::Relaxed);
                Flow::Done
            }
            Err(error) => {
                if let Some(errors) = errors.hit() {
                    tracing::warn!(errors, "camera: {error}");
                }
                // A camera that fails at once would otherwise spin this thread.
                std::thread::sleep(Duration::from_millis(20));
                Flow::Continue
            }
        }
    }
}

/// Runs GazeLNN on the newest frame and hands on its scanpath and heatmap.
fn attention_stage(
    mut model: GazeLnn,
    config: &Config,
    mut frames: LatestReader<FrameOut>,
    out: LatestWriter<AttentionOut>,
    shared: &Arc<Shared>,
    log: &LogSender,
    clock: &ClockRef,
) -> impl FnMut() -> Flow + Send {
    let (shared, log, clock) = (shared.clone(), log.clone(), clock.clone());
    let size = config.attention.heatmap_size();
    let sigma = config.attention.heatmap_sigma;
    let mut ring = Ring::new(|| AttentionMaps::new(size), 4);
    let (mut image, mut errors) = (image::RgbImage::new(1, 1), Throttle::default());
    move || {
        // The timeout only bounds how long a stop request waits.
        let Some(input) = frames.wait_newer(Duration::from_millis(50)).cloned() else {
            return Flow::Continue;
        };
        let (w, h) = input.frame.colour_size();
        if image.dimensions() != (w, h) {
            image = image::RgbImage::new(w, h);
        }
        image.copy_from_slice(input.frame.rgb());
        let watch = Stopwatch::start();
        let scanpath = match model.predict(&image) {
            Ok(scanpath) => scanpath,
            Err(error) => {
                if let Some(errors) = errors.hit() {
                    tracing::warn!(errors, "attention: {error}");
                }
                return Flow::Continue;
            }
        };
        let slot = ring.take(|| AttentionMaps::new(size));
        let maps = Arc::get_mut(slot).expect("the ring hands out unshared slots");
        let (width, height) = (size.0 as usize, size.1 as usize);
        scanpath.heatmap_into(width, height, sigma, &mut maps.heatmap);
        maps.fixations.clone_from(&scanpath.fixations);
        let at = clock.now();
        log.timing(Stage::Attention, at, watch.elapsed());
        shared.attended_frames.fetch_add(1, Ordering::Relaxed);
        out.publish(AttentionOut {
            frame: input,
            maps: slot.clone(),
            at,
        });
        Flow::Continue
    }
}

/// The flight core on its thread: samples every slot, ticks, publishes the command.
struct CoreStage {
    core: Core,
    clock: ClockRef,
    frames: LatestReader<FrameOut>,
    attention: LatestReader<AttentionOut>,
    telemetry: LatestReader<Telemetry>,
    health: LatestReader<FlightHealth>,
    gimbal_feedback: Option<LatestReader<Stamped<GimbalFeedback>>>,
    waypoints: Option<LatestReader<nalgebra::Vector3<f32>>>,
    commands: LatestWriter<VelocityCommand>,
    gimbal_commands: Option<LatestWriter<Stamped<GimbalCommand>>>,
    link: Arc<FlightLink>,
    gimbal: Option<Arc<GimbalThread>>,
    link_failed: bool,
    gimbal_failed: bool,
    rejections: Throttle,
    shared: Arc<Shared>,
    log: LogSender,
    recording: Option<TickRecorder>,
}

impl CoreStage {
    fn cycle(&mut self) -> Flow {
        let now = self.clock.now();
        self.watch_threads(now);
        let frame = self.frames.latest().cloned();
        let attention = self.attention.latest().cloned();
        let telemetry_updates = self.telemetry.updates();
        let telemetry = self.telemetry.latest().copied();
        if let (true, Some(t)) = (self.telemetry.updates() != telemetry_updates, &telemetry) {
            self.log.send(Record::Telemetry(now, *t));
        }
        let servo = self.gimbal_feedback.as_mut().and_then(|feedback| {
            let seen = feedback.updates();
            let value = feedback.latest().copied();
            if let (true, Some(f)) = (feedback.updates() != seen, value) {
                self.log.send(Record::Servo(f.at, f.value));
            }
            value
        });
        let inputs = TickInputs {
            frame: frame.as_ref().map(FrameOut::input),
            attention: attention.as_ref().map(|a| AttentionInput {
                frame: a.frame.input(),
                heatmap: &a.maps.heatmap,
                fixations: &a.maps.fixations,
                at: a.at,
            }),
            telemetry: telemetry.as_ref(),
            flight: self.health.latest().copied(),
            servo: servo.as_ref(),
            waypoint: self.waypoints.as_mut().and_then(LatestReader::get),
            thread_failed: self.shared.thread_failed.load(Ordering::Acquire),
        };
        let out = self.core.tick(&inputs, now);
        if let Some(recording) = &mut self.recording {
            recording.record(&self.core, &inputs, &out, now);
        }
        let word = out.reasons | if out.holding { HOLD_BIT } else { 0 };
        self.shared.failsafe.store(word, Ordering::Release);
        for event in self.core.events() {
            tracing::warn!(kind = ?event.kind, reason = event.reason, "failsafe");
            self.log.send(Record::Failsafe(event.clone()));
            lock(&self.shared.events).push(event.clone());
        }
        if out.policy_step {
            self.shared.policy_steps.fetch_add(1, Ordering::Relaxed);
        }
        if out.held_step {
            self.shared.held_steps.fetch_add(1, Ordering::Relaxed);
        }
        if let Some(why) = &out.rejected {
            self.shared.rejected_actions.fetch_add(1, Ordering::Relaxed);
            if let Some(count) = self.rejections.hit() {
                tracing::warn!(count, "policy step rejected: {why}");
            }
        }
        if let Some(message) = out.policy_panic {
            self.shared
                .fail(&self.log, now, format!("the policy panicked: {message}"));
        }
        if let Some(timing) = out.timing {
            self.log.timing(Stage::Observation, now, timing.observation);
            self.log.timing(Stage::Policy, now, timing.policy);
            self.log.timing(Stage::Shaping, now, timing.shaping);
            self.log.timing(Stage::EndToEnd, now, timing.end_to_end);
        }
        if let Some(command) = out.command {
            self.commands.publish(command.velocity);
            if let Some(publisher) = &mut self.gimbal_commands {
                publisher.publish(Stamped {
                    value: command.gimbal,
                    at: now,
                });
            }
        }
        Flow::Continue
    }

    /// A link or serial thread that stopped is a failure for the rest of the run.
    fn watch_threads(&mut self, now: Instant) {
        if !self.link.is_running() && !self.link_failed {
            self.link_failed = true;
            self.shared
                .fail(&self.log, now, "the MAVLink link thread stopped".into());
        }
        if self.gimbal.as_ref().is_some_and(|g| g.is_finished()) && !self.gimbal_failed {
            self.gimbal_failed = true;
            self.shared
                .fail(&self.log, now, "the gimbal serial thread stopped".into());
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ring_reuses_released_slots_and_replaces_held_ones() {
        let mut ring = Ring::new(|| vec![0u8; 4], 2);
        let first = Arc::as_ptr(ring.take(|| vec![0; 4]));
        let held = ring.take(|| vec![0; 4]).clone();
        let again = Arc::as_ptr(ring.take(|| vec![0; 4]));
        assert_eq!(first, again, "an unshared slot is reused");
        let replaced = ring.take(|| vec![1; 4]).clone();
        assert!(
            !Arc::ptr_eq(&held, &replaced),
            "a held slot is never overwritten"
        );
        assert_eq!(replaced[0], 1);
    }
}
