//! The flight runtime: camera -> GazeLNN -> policy (10 Hz) -> PX4 (MAVLink) and the servos.
//!
//! ```text
//! camera ──Arc<Frame>──> attention ──AttentionOut──> policy ──VelocityCommand──> mavlink tx
//!    └──────(attention off)───────────────────────────^   └──GimbalCommand──> gimbal serial
//! telemetry (mavlink rx), FlightHealth (tx), GimbalFeedback (serial) ──> policy, supervisor
//! ```
//!
//! Hand-offs are latest-value slots ([`latest`]): no producer ever waits for a consumer and no
//! lock is shared on the hot path. Every value carries an [`Instant`] stamp. The supervisor
//! ([`supervisor`]) checks ages and health at `failsafe.supervisor_rate_hz` and publishes one
//! atomic "hold" word that the policy thread obeys (zero velocity, zero yaw rate, gimbal to
//! centre). Every thread body runs under `catch_unwind`: a panic is logged, latched as
//! `thread_failed` (hold for the rest of the run) and reported by [`Runtime::status`] and
//! [`Summary::errors`], never a silent exit. If the policy thread itself cannot publish, the
//! MAVLink tx thread still streams hold setpoints once the last command is older than
//! `flight.command_timeout_ms`.

pub mod flightlog;
pub mod latest;
pub mod supervisor;

use std::panic::{catch_unwind, AssertUnwindSafe};
use std::sync::atomic::{AtomicBool, AtomicU32, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use serde::Serialize;

use crate::attention::GazeLnn;
use crate::camera::{CameraSource, Frame, FrameStatus};
use crate::config::Config;
use crate::flight::{FlightHealth, FlightLink, LinkIo, LinkStats, Telemetry, VelocityCommand};
use crate::gimbal::{GimbalCommand, GimbalFeedback, GimbalThread};
use crate::perception::{BodyTilt, CameraAngles, HeatmapRef};
use crate::policy::{ObservationBuilder, ObservationInputs, Policy, RobotState};
use flightlog::{FlightLog, LogSender, Record, Stage, StageLatency};
use latest::{LatestReader, LatestWriter, Stamped};
use supervisor::{reason, Failsafe, FailsafeEvent, Inputs};

/// A policy the pipeline can run on its thread.
pub type BoxedPolicy = Box<dyn Policy + Send>;

/// Overrides for [`Runtime::start_with`] (the simulator and tests).
#[derive(Default)]
pub struct RuntimeOptions {
    /// Runs this policy instead of `[policy]`'s reactive controller.
    pub policy: Option<BoxedPolicy>,
    /// Drives the policy from outside: one step per message instead of `[runtime]
    /// policy_rate_hz` on the wall clock (the simulator's lock-step; a frame-synchronous rig).
    /// When the sender is dropped the policy falls back to its own timer.
    pub policy_ticks: Option<crossbeam_channel::Receiver<()>>,
    /// The mission's current waypoint (NED metres), as a mission planner hands it on;
    /// `[runtime] goal_ned_m` until the first one is published.
    pub waypoints: Option<LatestReader<nalgebra::Vector3<f32>>>,
    /// Makes [`Runtime::take_observers`] return readers of the pipeline's slots.
    pub observe: bool,
}

/// Readers of the pipeline's own hand-off slots, for whoever watches the flight (the
/// simulator, a ground-station bridge). They are extra readers of latest-value slots, so a
/// watcher that falls behind only skips values and never slows a thread.
pub struct Observers {
    pub attention: Option<LatestReader<AttentionOut>>,
    pub commands: LatestReader<VelocityCommand>,
    pub telemetry: LatestReader<Telemetry>,
    /// The MAVLink link's view of PX4 (heartbeat, offboard, engaged).
    pub health: LatestReader<FlightHealth>,
    pub gimbal_commands: Option<LatestReader<Stamped<GimbalCommand>>>,
    pub gimbal_feedback: Option<LatestReader<Stamped<GimbalFeedback>>>,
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

    /// When the prediction was published.
    pub fn at(&self) -> Instant {
        self.at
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
struct Shared {
    started: Instant,
    stop: AtomicBool,
    /// The supervisor's reason bits; the hold flag is [`HOLD_BIT`].
    failsafe: AtomicU32,
    frames: AtomicU64,
    dropped_frames: AtomicU64,
    attended_frames: AtomicU64,
    policy_steps: AtomicU64,
    held_steps: AtomicU64,
    rejected_actions: AtomicU64,
    /// Nanoseconds since start of the last rejected action, plus one (0 = never).
    last_reject_ns: AtomicU64,
    camera_ended: AtomicBool,
    thread_failed: AtomicBool,
    errors: Mutex<Vec<String>>,
    events: Mutex<Vec<FailsafeEvent>>,
    log_dropped: Arc<AtomicU64>,
}

const HOLD_BIT: u32 = 1 << 31;

impl Shared {
    fn stopping(&self) -> bool {
        self.stop.load(Ordering::Relaxed)
    }

    fn fail(&self, log: &LogSender, message: String) {
        tracing::error!(
            "{message}; holding (zero velocity, gimbal centred) for the rest of the run"
        );
        self.thread_failed.store(true, Ordering::Release);
        log.send(Record::Error(Instant::now(), message.clone()));
        lock(&self.errors).push(message);
    }
}

fn lock<T>(mutex: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    mutex.lock().unwrap_or_else(|e| e.into_inner())
}

fn panic_message(payload: &(dyn std::any::Any + Send)) -> String {
    payload
        .downcast_ref::<&str>()
        .map(|s| s.to_string())
        .or_else(|| payload.downcast_ref::<String>().cloned())
        .unwrap_or_else(|| "non-string panic payload".to_string())
}

/// Spawns `body` under `catch_unwind`; a panic becomes a latched failure, not a silent exit.
fn spawn_guarded<R: Send + 'static>(
    name: &'static str,
    shared: &Arc<Shared>,
    log: &LogSender,
    body: impl FnOnce() -> R + Send + 'static,
) -> Result<JoinHandle<Option<R>>> {
    let (shared, log) = (Arc::clone(shared), log.clone());
    std::thread::Builder::new()
        .name(name.into())
        .spawn(move || match catch_unwind(AssertUnwindSafe(body)) {
            Ok(value) => Some(value),
            Err(payload) => {
                shared.fail(
                    &log,
                    format!("the {name} thread panicked: {}", panic_message(&*payload)),
                );
                None
            }
        })
        .with_context(|| format!("cannot start the {name} thread"))
}

/// A snapshot of the running pipeline.
#[derive(Debug, Clone, Serialize)]
pub struct Status {
    /// The policy's output is replaced by hold.
    pub holding: bool,
    /// The failing checks (see [`supervisor::reason`]).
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
    pub latency: Vec<StageLatency>,
    pub failsafe_events: Vec<FailsafeEvent>,
    pub errors: Vec<String>,
    pub log_lines: u64,
    pub log_records_dropped: u64,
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
                stage.stage, stage.count, stage.p50_ms, stage.p99_ms
            );
        }
        for error in &self.errors {
            text += &format!("  error: {error}\n");
        }
        text
    }
}

/// What the supervisor thread owns and returns.
struct SupervisorOut {
    link: Option<LinkStats>,
}

/// The running pipeline.
pub struct Runtime {
    shared: Arc<Shared>,
    threads: Vec<(&'static str, JoinHandle<Option<()>>)>,
    supervisor: Option<JoinHandle<Option<SupervisorOut>>>,
    logger: Option<JoinHandle<flightlog::LogTotals>>,
    link_stats: Arc<Mutex<LinkStats>>,
    observers: Option<Observers>,
}

impl Runtime {
    /// Validates `config`, loads the model, opens PX4's link and the servo port, and starts
    /// every thread. Errors name what could not be started.
    pub fn start(config: Config, camera: Box<dyn CameraSource>) -> Result<Runtime> {
        Self::start_with(config, camera, RuntimeOptions::default())
    }

    /// [`start`](Self::start) with overrides (another policy).
    pub fn start_with(
        config: Config,
        camera: Box<dyn CameraSource>,
        options: RuntimeOptions,
    ) -> Result<Runtime> {
        if let Err(issues) = config.validate() {
            let list: Vec<String> = issues.iter().map(|i| format!("  {i}")).collect();
            anyhow::bail!("invalid config:\n{}", list.join("\n"));
        }
        let mut perception = config.perception.clone();
        if let Some(model) = camera.info().model {
            // A recording (or the simulator) knows its own intrinsics better than the config.
            perception.camera = model;
        }
        let builder = ObservationBuilder::new(&perception)
            .map_err(|e| anyhow::anyhow!("perception: {}", e.within("perception")))?;
        let policy: BoxedPolicy = match options.policy {
            Some(policy) => policy,
            None => Box::new(
                config
                    .policy
                    .reactive_policy()
                    .map_err(|e| anyhow::anyhow!("{}", e.within("policy")))?,
            ),
        };
        let shaper = config
            .policy
            .action_shaper()
            .map_err(|e| anyhow::anyhow!("{}", e.within("policy")))?;
        let model = if config.attention.enabled {
            Some(
                GazeLnn::load(
                    &config.attention.model_source(),
                    config.attention.model_config(),
                )
                .context("cannot load GazeLNN")?,
            )
        } else {
            None
        };

        let started = Instant::now();
        let log_dropped = Arc::new(AtomicU64::new(0));
        let shared = Arc::new(Shared {
            started,
            stop: AtomicBool::new(false),
            failsafe: AtomicU32::new(HOLD_BIT),
            frames: AtomicU64::new(0),
            dropped_frames: AtomicU64::new(0),
            attended_frames: AtomicU64::new(0),
            policy_steps: AtomicU64::new(0),
            held_steps: AtomicU64::new(0),
            rejected_actions: AtomicU64::new(0),
            last_reject_ns: AtomicU64::new(0),
            camera_ended: AtomicBool::new(false),
            thread_failed: AtomicBool::new(false),
            errors: Mutex::new(Vec::new()),
            events: Mutex::new(Vec::new()),
            log_dropped: log_dropped.clone(),
        });
        // Until the Runtime exists, an early return must stop the threads already started.
        let abort = StopOnDrop(Some(shared.clone()));
        let flight_log = FlightLog::create(config.log.flight_log.as_deref(), started)
            .with_context(|| format!("cannot create the flight log {:?}", config.log.flight_log))?;
        let (record_tx, record_rx) = crossbeam_channel::bounded(4096);
        let (setpoint_tx, setpoint_rx) = crossbeam_channel::bounded(1024);
        let log = LogSender {
            tx: record_tx,
            dropped: log_dropped,
        };

        // Slots. Readers are made before the writers move to their threads.
        let mut frames = LatestWriter::<FrameOut>::new();
        let frames_for_attention = frames.reader();
        let frames_for_policy = frames.reader();
        let frames_for_supervisor = frames.reader();
        let mut attention = LatestWriter::<AttentionOut>::new();
        let attention_for_policy = attention.reader();
        let attention_for_supervisor = attention.reader();
        let attention_for_observer = options.observe.then(|| attention.reader());
        let mut commands = LatestWriter::<VelocityCommand>::new();
        let commands_for_link = commands.reader();
        let commands_for_observer = options.observe.then(|| commands.reader());
        let mut telemetry = LatestWriter::<Telemetry>::new();
        let telemetry_for_policy = telemetry.reader();
        let telemetry_for_supervisor = telemetry.reader();
        let telemetry_for_observer = options.observe.then(|| telemetry.reader());
        let mut health = LatestWriter::<FlightHealth>::new();
        let health_for_supervisor = health.reader();
        let health_for_observer = options.observe.then(|| health.reader());

        let link = FlightLink::start(
            &config.flight,
            LinkIo {
                commands: commands_for_link,
                telemetry,
                health,
                setpoint_log: Some(setpoint_tx),
            },
        )
        .context("cannot start the MAVLink link")?;

        // Every reader of the feedback is made here, before its writer moves to the serial
        // thread: the supervisor's, the policy's and the observers'.
        let (
            gimbal,
            mut gimbal_commands,
            [gimbal_feedback, feedback_for_policy, feedback_for_observer],
        ) = match &config.gimbal {
            Some(gimbal_config) => {
                let (command_pub, command_sub) = latest::latest::<Stamped<GimbalCommand>>();
                let mut feedback_pub = LatestWriter::<Stamped<GimbalFeedback>>::new();
                let readers = [(); 3].map(|()| Some(feedback_pub.reader()));
                let thread = GimbalThread::spawn(gimbal_config, command_sub, feedback_pub)
                    .context("cannot start the gimbal serial thread")?;
                (Some(thread), Some(command_pub), readers)
            }
            None => (None, None, [None, None, None]),
        };
        let observers = match (
            commands_for_observer,
            telemetry_for_observer,
            health_for_observer,
        ) {
            (Some(commands), Some(telemetry), Some(health)) => Some(Observers {
                attention: attention_for_observer,
                commands,
                telemetry,
                health,
                gimbal_commands: gimbal_commands.as_mut().map(LatestWriter::reader),
                gimbal_feedback: feedback_for_observer,
            }),
            _ => None,
        };

        let logger = std::thread::Builder::new()
            .name("flight-log".into())
            .spawn(move || flight_log.run(record_rx, setpoint_rx))
            .context("cannot start the flight-log thread")?;

        let mut threads = Vec::new();
        {
            let (shared, log) = (shared.clone(), log.clone());
            let s = shared.clone();
            let l = log.clone();
            threads.push((
                "camera",
                spawn_guarded("camera", &s, &l, move || {
                    camera_loop(camera, frames, &shared, &log)
                })?,
            ));
        }
        let attention_enabled = model.is_some();
        if let Some(model) = model {
            let (shared, log) = (shared.clone(), log.clone());
            let (s, l) = (shared.clone(), log.clone());
            let size = (
                config.attention.heatmap_width,
                config.attention.heatmap_height,
            );
            let sigma = config.attention.heatmap_sigma;
            threads.push((
                "attention",
                spawn_guarded("attention", &s, &l, move || {
                    attention_loop(
                        model,
                        size,
                        sigma,
                        frames_for_attention,
                        attention,
                        &shared,
                        &log,
                    )
                })?,
            ));
        }
        {
            let policy_thread = PolicyThread {
                builder,
                policy,
                shaper,
                period: Duration::from_secs_f64(1.0 / config.runtime.policy_rate_hz),
                ticks: options.policy_ticks,
                goal: nalgebra::Vector3::from(config.runtime.goal_ned_m),
                waypoints: options.waypoints,
                last_attention: None,
                attention_enabled,
                heatmap_size: (
                    config.attention.heatmap_width,
                    config.attention.heatmap_height,
                ),
                frames: frames_for_policy,
                attention: attention_for_policy,
                telemetry: telemetry_for_policy,
                gimbal_feedback: feedback_for_policy,
                commands,
                gimbal_commands,
                shared: shared.clone(),
                log: log.clone(),
            };
            let (s, l) = (shared.clone(), log.clone());
            threads.push((
                "policy",
                spawn_guarded("policy", &s, &l, move || policy_thread.run())?,
            ));
        }
        let link_stats = Arc::new(Mutex::new(LinkStats::default()));
        let supervisor_thread = SupervisorThread {
            failsafe: Failsafe::new(config.failsafe, started),
            period: Duration::from_secs_f64(1.0 / config.failsafe.supervisor_rate_hz),
            attention_enabled,
            frames: frames_for_supervisor,
            attention: attention_for_supervisor,
            telemetry: telemetry_for_supervisor,
            health: health_for_supervisor,
            gimbal_feedback,
            link: Some(link),
            gimbal,
            link_stats: link_stats.clone(),
            shared: shared.clone(),
            log: log.clone(),
        };
        let supervisor =
            spawn_guarded("supervisor", &shared, &log, move || supervisor_thread.run())?;
        drop(log);
        abort.disarm();
        tracing::info!(
            attention = attention_enabled,
            gimbal = config.gimbal.is_some(),
            "pipeline started"
        );
        Ok(Runtime {
            shared,
            threads,
            supervisor: Some(supervisor),
            logger: Some(logger),
            link_stats,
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
            setpoints_sent: lock(&self.link_stats).setpoints_sent,
            failsafe_events: lock(&self.shared.events).clone(),
            errors: lock(&self.shared.errors).clone(),
            camera_ended: self.shared.camera_ended.load(Ordering::Relaxed),
        }
    }

    /// The first thread failure, if any (the CLI exits non-zero on it).
    pub fn failure(&self) -> Option<String> {
        lock(&self.shared.errors).first().cloned()
    }

    /// Stops every thread (the link last, so hold setpoints stream until the end) and reports.
    pub fn stop(mut self) -> Summary {
        self.shared.stop.store(true, Ordering::Release);
        for (name, handle) in self.threads.drain(..) {
            if handle.join().is_err() {
                lock(&self.shared.errors).push(format!("the {name} thread could not be joined"));
            }
        }
        let link = self
            .supervisor
            .take()
            .and_then(|h| h.join().ok().flatten())
            .and_then(|out| out.link)
            .unwrap_or_else(|| *lock(&self.link_stats));
        let totals = self
            .logger
            .take()
            .and_then(|h| h.join().ok())
            .unwrap_or_default();
        let duration_s = self.shared.started.elapsed().as_secs_f64();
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
            latency: totals.stages,
            failsafe_events: lock(&s.events).clone(),
            errors: lock(&s.errors).clone(),
            log_lines: totals.lines,
            log_records_dropped: s.log_dropped.load(Ordering::Relaxed),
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

fn camera_loop(
    mut camera: Box<dyn CameraSource>,
    frames: LatestWriter<FrameOut>,
    shared: &Shared,
    log: &LogSender,
) {
    let info = camera.info().clone();
    let make = || {
        Frame::new(
            info.colour_width,
            info.colour_height,
            info.depth_width,
            info.depth_height,
        )
    };
    // Readers hold at most a few frames at once (attention, policy, supervisor, one in flight).
    let mut ring = Ring::new(make, 6);
    let mut last_seq: Option<u64> = None;
    let mut errors = 0u64;
    while !shared.stopping() {
        let slot = ring.take(make);
        let frame = Arc::get_mut(slot).expect("the ring hands out unshared slots");
        let begun = Instant::now();
        match camera.next_frame(frame) {
            Ok(FrameStatus::Frame) => {
                let at = Instant::now();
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
                log.timing(Stage::Camera, at, at - begun);
                frames.publish(FrameOut {
                    frame: slot.clone(),
                    at,
                });
            }
            Ok(FrameStatus::EndOfStream) => {
                tracing::warn!("camera: end of stream; the stale-camera failsafe holds");
                shared.camera_ended.store(true, Ordering::Relaxed);
                while !shared.stopping() {
                    std::thread::sleep(Duration::from_millis(20));
                }
            }
            Err(error) => {
                errors += 1;
                if errors.is_power_of_two() {
                    tracing::warn!(errors, "camera: {error}");
                }
                std::thread::sleep(Duration::from_millis(20));
            }
        }
    }
}

fn attention_loop(
    mut model: GazeLnn,
    (width, height): (u32, u32),
    sigma: f32,
    mut frames: LatestReader<FrameOut>,
    out: LatestWriter<AttentionOut>,
    shared: &Shared,
    log: &LogSender,
) {
    let len = width as usize * height as usize;
    let make = || AttentionMaps {
        heatmap: vec![0.0f32; len],
        fixations: Vec::with_capacity(8),
    };
    let mut ring = Ring::new(make, 4);
    let mut image = image::RgbImage::new(1, 1);
    let mut errors = 0u64;
    while !shared.stopping() {
        let Some(input) = frames.wait_newer(Duration::from_millis(50)).cloned() else {
            continue;
        };
        let (w, h) = input.frame.colour_size();
        if image.dimensions() != (w, h) {
            image = image::RgbImage::new(w, h);
        }
        image.copy_from_slice(input.frame.rgb());
        let begun = Instant::now();
        let scanpath = match model.predict(&image) {
            Ok(scanpath) => scanpath,
            Err(error) => {
                // Logged at 1, 2, 4, 8... failures: a camera feeding bad frames must not flood
                // the log while the stale-attention failsafe holds.
                errors += 1;
                if errors.is_power_of_two() {
                    tracing::warn!(errors, "attention: {error}");
                }
                continue;
            }
        };
        let slot = ring.take(make);
        let maps = Arc::get_mut(slot).expect("the ring hands out unshared slots");
        scanpath.heatmap_into(width as usize, height as usize, sigma, &mut maps.heatmap);
        maps.fixations.clone_from(&scanpath.fixations);
        let at = Instant::now();
        log.timing(Stage::Attention, at, at - begun);
        shared.attended_frames.fetch_add(1, Ordering::Relaxed);
        out.publish(AttentionOut {
            frame: input,
            maps: slot.clone(),
            at,
        });
    }
}

struct PolicyThread {
    builder: ObservationBuilder,
    policy: BoxedPolicy,
    shaper: crate::policy::ActionShaper,
    period: Duration,
    ticks: Option<crossbeam_channel::Receiver<()>>,
    goal: nalgebra::Vector3<f32>,
    waypoints: Option<LatestReader<nalgebra::Vector3<f32>>>,
    /// When the attention output used last was published: each heatmap steers the camera once.
    last_attention: Option<Instant>,
    attention_enabled: bool,
    heatmap_size: (u32, u32),
    frames: LatestReader<FrameOut>,
    attention: LatestReader<AttentionOut>,
    telemetry: LatestReader<Telemetry>,
    gimbal_feedback: Option<LatestReader<Stamped<GimbalFeedback>>>,
    commands: LatestWriter<VelocityCommand>,
    gimbal_commands: Option<LatestWriter<Stamped<GimbalCommand>>>,
    shared: Arc<Shared>,
    log: LogSender,
}

impl PolicyThread {
    fn run(mut self) {
        let mut next = Instant::now();
        let mut was_holding = true;
        let mut failed = false;
        while !self.shared.stopping() {
            if !self.wait_for_tick(&mut next) {
                continue;
            }
            let word = self.shared.failsafe.load(Ordering::Acquire);
            let holding = failed || word & HOLD_BIT != 0;
            // Both ways: what it learned before a hold is stale, and what it saw during one
            // (on the ground, before engagement) must not shape the flight that follows, so a
            // flight does not depend on how long the hold lasted.
            if holding != was_holding {
                self.policy.reset();
                self.shaper.reset();
            }
            was_holding = holding;
            let flown = if failed {
                None
            } else {
                match catch_unwind(AssertUnwindSafe(|| self.step())) {
                    Ok(flown) => flown,
                    Err(payload) => {
                        failed = true;
                        self.shared.fail(
                            &self.log,
                            format!("the policy panicked: {}", panic_message(&*payload)),
                        );
                        None
                    }
                }
            };
            self.shared.policy_steps.fetch_add(1, Ordering::Relaxed);
            let stamp = Instant::now();
            match flown {
                Some((command, gimbal)) if !holding => {
                    self.commands.publish(command);
                    self.publish_gimbal(gimbal, stamp);
                }
                _ => {
                    self.shared.held_steps.fetch_add(1, Ordering::Relaxed);
                    self.commands.publish(VelocityCommand::hold(stamp));
                    self.publish_gimbal(
                        GimbalCommand {
                            yaw_deg: 0.0,
                            pitch_deg: 0.0,
                        },
                        stamp,
                    );
                }
            }
        }
    }

    /// Waits for the next step: an external tick, or the timer. `false`: no tick yet (look at
    /// the stop flag again).
    fn wait_for_tick(&mut self, next: &mut Instant) -> bool {
        if let Some(ticks) = &self.ticks {
            match ticks.recv_timeout(Duration::from_millis(50)) {
                Ok(()) => return true,
                Err(crossbeam_channel::RecvTimeoutError::Timeout) => return false,
                Err(crossbeam_channel::RecvTimeoutError::Disconnected) => {
                    self.ticks = None;
                    *next = Instant::now();
                }
            }
        }
        let now = Instant::now();
        if *next > now {
            std::thread::sleep(*next - now);
        }
        *next = (*next + self.period).max(Instant::now());
        true
    }

    fn publish_gimbal(&mut self, command: GimbalCommand, at: Instant) {
        if let Some(publisher) = &mut self.gimbal_commands {
            publisher.publish(Stamped { value: command, at });
        }
    }

    fn reject(&self, message: &str) {
        let count = self.shared.rejected_actions.fetch_add(1, Ordering::Relaxed) + 1;
        let ns = self.shared.started.elapsed().as_nanos() as u64;
        self.shared.last_reject_ns.store(ns + 1, Ordering::Release);
        if count.is_power_of_two() {
            tracing::warn!(count, "policy step rejected: {message}");
        }
    }

    /// One step from the newest inputs; `None` when there is nothing to act on or the action
    /// was unusable.
    fn step(&mut self) -> Option<(VelocityCommand, GimbalCommand)> {
        // A heatmap is used once: the policy aims relative to the current camera angles, so
        // an old one would repeat the same turn. Without a fresh one, the newest frame's depth
        // and no heatmap (the camera holds where it is).
        let fresh = if self.attention_enabled {
            let a = self.attention.latest()?;
            (self.last_attention != Some(a.at)).then(|| a.clone())
        } else {
            None
        };
        let (frame, maps) = match fresh {
            Some(a) => {
                self.last_attention = Some(a.at);
                (a.frame, Some(a.maps))
            }
            None => (self.frames.latest()?.clone(), None),
        };
        if let Some(waypoint) = self.waypoints.as_mut().and_then(|w| w.get()) {
            self.goal = waypoint;
        }
        let telemetry = self.telemetry.latest().copied().unwrap_or_default();
        let (roll, pitch, _) = telemetry.attitude.euler_angles();
        let state = RobotState {
            position_ned_m: telemetry.position_ned,
            velocity_ned_m_s: telemetry.velocity_ned,
            yaw_rad: telemetry.yaw,
            tilt: BodyTilt {
                roll_rad: roll,
                pitch_rad: pitch,
            },
        };
        let camera = self
            .gimbal_feedback
            .as_mut()
            .and_then(|f| f.latest().and_then(|f| f.value.angles_deg()))
            .map_or(CameraAngles::CENTRED, |(yaw, pitch)| CameraAngles {
                pitch_rad: (pitch as f32).to_radians(),
                yaw_rad: (yaw as f32).to_radians(),
            });
        let begun = Instant::now();
        let depth = match frame.frame.depth_image() {
            Ok(depth) => depth,
            Err(error) => {
                self.reject(&error.to_string());
                return None;
            }
        };
        let (hw, hh) = self.heatmap_size;
        let heatmap_ref = maps
            .as_ref()
            .and_then(|m| HeatmapRef::new(hw, hh, &m.heatmap).ok());
        let obs = match self.builder.build(ObservationInputs {
            depth,
            heatmap: heatmap_ref,
            state,
            goal_ned_m: self.goal,
            camera,
        }) {
            Ok(obs) => obs,
            Err(error) => {
                self.reject(&error.to_string());
                return None;
            }
        };
        let built = Instant::now();
        let raw = self.policy.act(obs);
        let acted = Instant::now();
        let shaped = self.shaper.shape(&raw, state.yaw_rad);
        let done = Instant::now();
        self.log.timing(Stage::Observation, built, built - begun);
        self.log.timing(Stage::Policy, acted, acted - built);
        self.log.timing(Stage::Shaping, done, done - acted);
        self.log.timing(Stage::EndToEnd, done, done - frame.at);
        match shaped {
            Ok(shaped) => {
                let v = shaped.setpoint.velocity_ned_m_s;
                Some((
                    VelocityCommand {
                        vn: v.x,
                        ve: v.y,
                        vd: v.z,
                        yaw_rate: shaped.setpoint.yaw_rate_rad_s,
                        stamp: done,
                    },
                    GimbalCommand {
                        yaw_deg: f64::from(shaped.camera.yaw_rad.to_degrees()),
                        pitch_deg: f64::from(shaped.camera.pitch_rad.to_degrees()),
                    },
                ))
            }
            Err(rejected) => {
                self.reject(&rejected.to_string());
                None
            }
        }
    }
}

struct SupervisorThread {
    failsafe: Failsafe,
    period: Duration,
    attention_enabled: bool,
    frames: LatestReader<FrameOut>,
    attention: LatestReader<AttentionOut>,
    telemetry: LatestReader<Telemetry>,
    health: LatestReader<FlightHealth>,
    gimbal_feedback: Option<LatestReader<Stamped<GimbalFeedback>>>,
    link: Option<FlightLink>,
    gimbal: Option<GimbalThread>,
    link_stats: Arc<Mutex<LinkStats>>,
    shared: Arc<Shared>,
    log: LogSender,
}

impl SupervisorThread {
    fn run(mut self) -> SupervisorOut {
        let mut events = Vec::new();
        let mut telemetry_updates = 0;
        let mut link_failed = false;
        let mut gimbal_failed = false;
        while !self.shared.stopping() {
            std::thread::sleep(self.period);
            let now = Instant::now();
            let camera_at = self.frames.latest().map(|f| f.at);
            let attention_at = self.attention.latest().map(|a| a.at);
            let telemetry = self.telemetry.latest().copied();
            if self.telemetry.updates() != telemetry_updates {
                telemetry_updates = self.telemetry.updates();
                if let Some(t) = &telemetry {
                    self.log.send(Record::Telemetry(now, *t));
                }
            }
            let servo = match &mut self.gimbal_feedback {
                Some(feedback) => {
                    let seen = feedback.updates();
                    let value = feedback.latest().copied();
                    let fresh = feedback.updates() != seen;
                    if let (true, Some(f)) = (fresh, value) {
                        self.log.send(Record::Servo(f.at, f.value));
                    }
                    value.map(|f| (f.at, f.value.servo_timeout()))
                }
                None => None,
            };
            if let Some(link) = &self.link {
                *lock(&self.link_stats) = link.stats();
                if !link.is_running() && !link_failed {
                    link_failed = true;
                    self.shared
                        .fail(&self.log, "the MAVLink link thread stopped".into());
                }
            }
            if self.gimbal.as_ref().is_some_and(GimbalThread::is_finished) && !gimbal_failed {
                gimbal_failed = true;
                self.shared
                    .fail(&self.log, "the gimbal serial thread stopped".into());
            }
            let reject_ns = self.shared.last_reject_ns.load(Ordering::Acquire);
            let inputs = Inputs {
                now,
                camera_at,
                attention_at,
                attention_enabled: self.attention_enabled,
                telemetry_at: telemetry.as_ref().and_then(Telemetry::last_pose),
                flight: self.health.latest().copied(),
                servo,
                gimbal_enabled: self.gimbal.is_some(),
                last_action_rejected: (reject_ns > 0)
                    .then(|| self.shared.started + Duration::from_nanos(reject_ns - 1)),
                thread_failed: self.shared.thread_failed.load(Ordering::Acquire),
            };
            let holding = self.failsafe.update(&inputs, &mut events);
            let word = self.failsafe.reasons() | if holding { HOLD_BIT } else { 0 };
            self.shared.failsafe.store(word, Ordering::Release);
            if !events.is_empty() {
                for event in events.drain(..) {
                    tracing::warn!(kind = ?event.kind, reason = event.reason, "failsafe");
                    self.log.send(Record::Failsafe(event.clone()));
                    lock(&self.shared.events).push(event);
                }
            }
        }
        // The policy thread has stopped: centre the gimbal, then stop the link last.
        if let Some(gimbal) = self.gimbal.take() {
            if let Err(payload) = gimbal.stop() {
                lock(&self.shared.errors).push(format!(
                    "the gimbal serial thread panicked: {}",
                    panic_message(&*payload)
                ));
            }
        }
        let link = self.link.take().map(|link| match link.stop() {
            Ok(stats) => stats,
            Err(error) => {
                lock(&self.shared.errors).push(error.to_string());
                *lock(&self.link_stats)
            }
        });
        SupervisorOut { link }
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
