//! The whole runtime against real peers on loopback: a PX4 stand-in speaking MAVLink over UDP
//! (the mavlink crate, independent of gazepilot's flight module), the SCS servo emulator on a
//! pseudo-terminal, and the replay fixture as the camera. Each failsafe is triggered and
//! recovered; waits are bounded polls, never timing assertions on the pipeline's speed.
//!
//! Each fault's reaction times are measured and printed as `reaction` lines (fault to the first
//! hold setpoint at PX4 and to the gimbal's centring goal at the servos, recovery to the first
//! flying setpoint): `docs/deployment.md` tabulates them from
//! `cargo test --release --test pipeline_loopback -- --nocapture --test-threads 1`.

use std::net::UdpSocket;
use std::path::Path;
use std::sync::atomic::{AtomicBool, AtomicU32, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use gazepilot::camera::{
    CameraError, CameraSource, Frame, FrameStatus, ManualClock, MonotonicClock, Pacing,
    ReplayOptions, ReplaySource, SourceInfo,
};
use gazepilot::config::Config;
use gazepilot::gimbal::emulator::{PtyServoBus, ServoBusEmulator};
use gazepilot::gimbal::GimbalConfig;
use gazepilot::pipeline::{Runtime, RuntimeOptions, Status, Summary};
use gazepilot::policy::{Action, Observation, Policy};
use gazepilot::tick::failsafe::FailsafeEventKind;
use mavlink::dialects::common::{
    MavAutopilot, MavFrame, MavMessage, MavModeFlag, MavState, MavType, ATTITUDE_QUATERNION_DATA,
    HEARTBEAT_DATA, LOCAL_POSITION_NED_DATA, SET_POSITION_TARGET_LOCAL_NED_DATA,
};
use mavlink::{Connectable, MavConnection, MavHeader, UdpConfig, UdpMode};

const OFFBOARD_CUSTOM_MODE: u32 = 6 << 16;
const POSCTL_CUSTOM_MODE: u32 = 3 << 16;
const VELOCITY_YAW_RATE_MASK: u16 = 1479;
const WAIT: Duration = Duration::from_secs(8);

fn fixture() -> &'static Path {
    Path::new(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/fixtures/replay"
    ))
}

/// What PX4 reports, switchable by the test.
#[derive(Default)]
struct Px4Switches {
    heartbeat: AtomicBool,
    /// LOCAL_POSITION_NED and ATTITUDE_QUATERNION.
    telemetry: AtomicBool,
    offboard: AtomicBool,
    armed: AtomicBool,
}

/// A received setpoint.
#[derive(Debug, Clone)]
struct Received {
    at: Instant,
    data: SET_POSITION_TARGET_LOCAL_NED_DATA,
}

impl Received {
    fn is_zero(&self) -> bool {
        let d = &self.data;
        d.vx == 0.0 && d.vy == 0.0 && d.vz == 0.0 && d.yaw_rate == 0.0
    }
}

/// PX4 on UDP loopback: heartbeats with PX4 custom modes, LOCAL_POSITION_NED and attitude at
/// 50 Hz, and a log of every SET_POSITION_TARGET_LOCAL_NED received.
struct Px4StandIn {
    port: u16,
    switches: Arc<Px4Switches>,
    setpoints: Arc<Mutex<Vec<Received>>>,
    stop: Arc<AtomicBool>,
    threads: Vec<JoinHandle<()>>,
}

impl Px4StandIn {
    fn start() -> Self {
        let port = UdpSocket::bind("127.0.0.1:0")
            .unwrap()
            .local_addr()
            .unwrap()
            .port();
        let connection = Arc::new(
            UdpConfig::new(format!("127.0.0.1:{port}"), UdpMode::Udpin)
                .read_timeout(Duration::from_millis(50))
                .connect::<MavMessage>()
                .unwrap(),
        );
        let switches = Arc::new(Px4Switches::default());
        switches.heartbeat.store(true, Ordering::SeqCst);
        switches.telemetry.store(true, Ordering::SeqCst);
        let setpoints = Arc::new(Mutex::new(Vec::new()));
        let stop = Arc::new(AtomicBool::new(false));
        let rx = {
            let (connection, setpoints, stop) =
                (connection.clone(), setpoints.clone(), stop.clone());
            std::thread::spawn(move || {
                while !stop.load(Ordering::Relaxed) {
                    if let Ok((_, MavMessage::SET_POSITION_TARGET_LOCAL_NED(data))) =
                        connection.recv()
                    {
                        setpoints.lock().unwrap().push(Received {
                            at: Instant::now(),
                            data,
                        });
                    }
                }
            })
        };
        let tx = {
            let (switches, stop) = (switches.clone(), stop.clone());
            std::thread::spawn(move || {
                let header = MavHeader {
                    system_id: 1,
                    component_id: 1,
                    sequence: 0,
                };
                let mut tick = 0u64;
                while !stop.load(Ordering::Relaxed) {
                    // Before the runtime's first packet, udpin has nowhere to send: ignore errors.
                    if tick.is_multiple_of(10) && switches.heartbeat.load(Ordering::SeqCst) {
                        let mut base_mode = MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED;
                        if switches.armed.load(Ordering::SeqCst) {
                            base_mode |= MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED;
                        }
                        let custom_mode = if switches.offboard.load(Ordering::SeqCst) {
                            OFFBOARD_CUSTOM_MODE
                        } else {
                            POSCTL_CUSTOM_MODE
                        };
                        let _ = connection.send(
                            &header,
                            &MavMessage::HEARTBEAT(HEARTBEAT_DATA {
                                custom_mode,
                                mavtype: MavType::MAV_TYPE_QUADROTOR,
                                autopilot: MavAutopilot::MAV_AUTOPILOT_PX4,
                                base_mode,
                                system_status: MavState::MAV_STATE_ACTIVE,
                                mavlink_version: 3,
                            }),
                        );
                    }
                    if switches.telemetry.load(Ordering::SeqCst) {
                        let _ = connection.send(
                            &header,
                            &MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
                                time_boot_ms: tick as u32 * 20,
                                z: -1.0,
                                ..Default::default()
                            }),
                        );
                        let _ = connection.send(
                            &header,
                            &MavMessage::ATTITUDE_QUATERNION(ATTITUDE_QUATERNION_DATA {
                                time_boot_ms: tick as u32 * 20,
                                q1: 1.0,
                                ..Default::default()
                            }),
                        );
                    }
                    tick += 1;
                    std::thread::sleep(Duration::from_millis(20));
                }
            })
        };
        Self {
            port,
            switches,
            setpoints,
            stop,
            threads: vec![rx, tx],
        }
    }

    fn engage(&self, on: bool) {
        self.switches.armed.store(on, Ordering::SeqCst);
        self.switches.offboard.store(on, Ordering::SeqCst);
    }

    fn since(&self, t: Instant) -> Vec<Received> {
        self.setpoints
            .lock()
            .unwrap()
            .iter()
            .filter(|r| r.at >= t)
            .cloned()
            .collect()
    }
}

impl Drop for Px4StandIn {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::SeqCst);
        for thread in self.threads.drain(..) {
            let _ = thread.join();
        }
    }
}

/// The replay, with a switch that makes the camera go silent (as a stalled USB camera does).
struct PausableCamera {
    inner: ReplaySource,
    paused: Arc<AtomicBool>,
    /// Frames keep coming but with an empty colour image, on which GazeLNN fails.
    blank: Arc<AtomicBool>,
}

impl CameraSource for PausableCamera {
    fn info(&self) -> &SourceInfo {
        self.inner.info()
    }

    fn next_frame(&mut self, into: &mut Frame) -> Result<FrameStatus, CameraError> {
        if self.paused.load(Ordering::SeqCst) {
            std::thread::sleep(Duration::from_millis(30));
            return Err(CameraError::Device {
                device: fixture().to_path_buf(),
                message: "paused by the test".into(),
            });
        }
        let status = self.inner.next_frame(into)?;
        if self.blank.load(Ordering::SeqCst) {
            into.resize_colour(0, 0);
        }
        Ok(status)
    }
}

fn replay(looping: bool) -> ReplaySource {
    ReplaySource::open(
        fixture(),
        ReplayOptions {
            looping,
            pacing: Pacing::RealTime,
        },
        Arc::new(MonotonicClock::new()),
    )
    .unwrap()
}

fn test_config(px4_port: u16, attention: bool) -> Config {
    let mut config = Config::default();
    config.flight.connection = format!("udpout:127.0.0.1:{px4_port}");
    config.flight.heartbeat_timeout_ms = 1100;
    config.flight.command_timeout_ms = 300;
    config.attention.enabled = attention;
    config.failsafe.camera_max_age_ms = 300;
    // GazeLNN shares two cores with the rest of the build: generous, the test is not a bench.
    config.failsafe.attention_max_age_ms = 3000;
    config.failsafe.telemetry_max_age_ms = 300;
    config.failsafe.servo_feedback_max_age_ms = 300;
    config.failsafe.action_hold_ms = 200;
    config.failsafe.recover_after_ms = 200;
    config.runtime.goal_ned_m = [5.0, 0.0, -1.0];
    config
}

fn wait_for(runtime: &Runtime, what: &str, done: impl Fn(&Status) -> bool) -> Status {
    let deadline = Instant::now() + WAIT;
    loop {
        let status = runtime.status();
        if done(&status) {
            return status;
        }
        assert!(
            Instant::now() < deadline,
            "timed out waiting for {what}: {status:?}"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
}

fn wait_flying(runtime: &Runtime, after: &str) {
    wait_for(runtime, &format!("recovery from {after}"), |s| !s.holding);
}

fn wait_reason(runtime: &Runtime, reason: &str) -> Instant {
    wait_for(runtime, reason, |s| {
        s.holding && s.reasons.contains(&reason)
    });
    Instant::now()
}

/// After a failsafe is seen, setpoints from one command timeout on must be hold.
fn assert_holding_setpoints(px4: &Px4StandIn, from: Instant, what: &str) {
    std::thread::sleep(Duration::from_millis(500));
    let window = px4.since(from + Duration::from_millis(350));
    assert!(!window.is_empty(), "setpoints keep streaming during {what}");
    assert!(
        window.iter().all(Received::is_zero),
        "{what}: expected hold setpoints, got {window:?}"
    );
}

fn triggered_and_cleared(summary: &Summary, reason: &str) -> bool {
    let kinds: Vec<FailsafeEventKind> = summary
        .failsafe_events
        .iter()
        .filter(|e| e.reason == reason)
        .map(|e| e.kind)
        .collect();
    kinds.contains(&FailsafeEventKind::Triggered) && kinds.contains(&FailsafeEventKind::Cleared)
}

/// Goal positions (pan, tilt) from the moment they took effect.
type GoalChanges = Vec<(Instant, [u16; 2])>;

/// Every change of the servos' goal positions, stamped, sampled every millisecond.
struct GoalRecorder {
    changes: Arc<Mutex<GoalChanges>>,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

impl GoalRecorder {
    fn start(servos: &Arc<PtyServoBus>) -> Self {
        let changes = Arc::new(Mutex::new(Vec::new()));
        let stop = Arc::new(AtomicBool::new(false));
        let thread = {
            let (servos, changes, stop) = (servos.clone(), changes.clone(), stop.clone());
            std::thread::spawn(move || {
                let mut last = None;
                while !stop.load(Ordering::Relaxed) {
                    let goals = {
                        let bus = servos.bus();
                        [1, 2].map(|id| bus.servo(id).map_or(0, |s| s.goal_position()))
                    };
                    if last != Some(goals) {
                        last = Some(goals);
                        changes.lock().unwrap().push((Instant::now(), goals));
                    }
                    std::thread::sleep(Duration::from_millis(1));
                }
            })
        };
        Self {
            changes,
            stop,
            thread: Some(thread),
        }
    }

    /// After `t`, when the servos in `axes` (0 pan, 1 tilt) were first all at the centre;
    /// `None` if they already were at `t` (nothing to measure) or never were.
    fn centred_after(&self, t: Instant, axes: &[usize]) -> Option<Instant> {
        let centre = centre_counts();
        let centred = |goals: &[u16; 2]| axes.iter().all(|&i| goals[i] == centre[i]);
        let changes = self.changes.lock().unwrap();
        let before = changes.iter().rev().find(|(at, _)| *at <= t);
        if before.is_none_or(|(_, goals)| centred(goals)) {
            return None;
        }
        changes
            .iter()
            .find(|(at, goals)| *at >= t && centred(goals))
            .map(|c| c.0)
    }
}

impl Drop for GoalRecorder {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::SeqCst);
        if let Some(thread) = self.thread.take() {
            let _ = thread.join();
        }
    }
}

/// Waits until PX4 receives a flying (non-zero) setpoint after `t`; returns when it arrived.
fn wait_moving(px4: &Px4StandIn, t: Instant, what: &str) -> Instant {
    let deadline = Instant::now() + WAIT;
    loop {
        if let Some(r) = px4.since(t).iter().find(|r| !r.is_zero()) {
            return r.at;
        }
        assert!(Instant::now() < deadline, "no flying setpoint after {what}");
        std::thread::sleep(Duration::from_millis(10));
    }
}

/// One fault's reaction, printed as a `reaction` line for the docs' table.
fn report_reaction(
    px4: &Px4StandIn,
    goals: Option<(&GoalRecorder, &[usize])>,
    fault: &str,
    detect_after: Duration,
    injected: Instant,
    cleared: Option<Instant>,
) {
    let ms = |d: Duration| format!("{:.0}", d.as_secs_f64() * 1e3);
    // Measured only from flight: the last setpoint before the fault must have been flying.
    let flying = px4
        .since(injected - Duration::from_millis(500))
        .iter()
        .rev()
        .find(|r| r.at < injected)
        .is_some_and(|r| !r.is_zero());
    let hold = px4
        .since(injected)
        .iter()
        .find(|r| r.is_zero())
        .filter(|_| flying)
        .map(|r| r.at - injected);
    let centring = goals
        .and_then(|(g, axes)| g.centred_after(injected, axes))
        .map(|t| t - injected);
    let recovery =
        cleared.and_then(|c| px4.since(c).iter().find(|r| !r.is_zero()).map(|r| r.at - c));
    eprintln!(
        "reaction | {fault} | {} | {} | {} | {} | {} |",
        ms(detect_after),
        hold.map_or("-".into(), ms),
        hold.map_or("-".into(), |h| ms(h.saturating_sub(detect_after))),
        centring.map_or("-".into(), ms),
        recovery.map_or("-".into(), ms),
    );
}

/// How old each input may get before its failsafe holds: a fault becomes detectable then.
struct Ages {
    camera: Duration,
    attention: Duration,
    telemetry: Duration,
    /// The servo driver's timeout, after which the feedback says so.
    servo: Duration,
    heartbeat: Duration,
}

impl Ages {
    fn of(config: &Config) -> Self {
        let ms = Duration::from_millis;
        Self {
            camera: ms(config.failsafe.camera_max_age_ms),
            attention: ms(config.failsafe.attention_max_age_ms),
            telemetry: ms(config.failsafe.telemetry_max_age_ms),
            servo: ms(config.gimbal.as_ref().map_or(0, |g| g.servo_timeout_ms)),
            heartbeat: ms(config.flight.heartbeat_timeout_ms),
        }
    }
}

/// The servos' calibrated centre (pan, tilt) with `GimbalConfig`'s defaults: where a hold
/// points the camera.
fn centre_counts() -> [u16; 2] {
    let gimbal = GimbalConfig::with_port("");
    [gimbal.yaw.offset_counts, gimbal.pitch.offset_counts]
}

#[test]
fn streams_setpoints_and_every_failsafe_triggers_and_recovers() {
    let px4 = Px4StandIn::start();
    let servos = Arc::new(PtyServoBus::spawn(ServoBusEmulator::pan_tilt(1, 2)).unwrap());
    let paused = Arc::new(AtomicBool::new(false));
    let blank = Arc::new(AtomicBool::new(false));
    let camera = PausableCamera {
        inner: replay(true),
        paused: paused.clone(),
        blank: blank.clone(),
    };
    let dir = tempfile::tempdir().unwrap();
    let mut config = test_config(px4.port, true);
    config.gimbal = Some(GimbalConfig::with_port(servos.path()));
    config.log.flight_log = Some(dir.path().join("flight.jsonl"));
    let ages = Ages::of(&config);
    let runtime = Runtime::start(config, Box::new(camera)).unwrap();

    // Not in offboard: setpoints stream from the start, and all of them are zero.
    let t0 = Instant::now();
    wait_for(&runtime, "setpoints", |s| s.setpoints_sent >= 15);
    let before = px4.since(t0);
    assert!(!before.is_empty());
    for r in &before {
        assert_eq!(r.data.coordinate_frame, MavFrame::MAV_FRAME_LOCAL_NED);
        assert_eq!(r.data.type_mask.bits(), VELOCITY_YAW_RATE_MASK);
        assert!(r.is_zero(), "not in offboard: {r:?}");
    }

    // The pilot switches to offboard: the failsafe releases and the policy flies.
    px4.engage(true);
    wait_flying(&runtime, "start-up");
    let flying = Instant::now();
    let deadline = flying + WAIT;
    while !px4.since(flying).iter().any(|r| !r.is_zero()) {
        assert!(
            Instant::now() < deadline,
            "no non-zero setpoint while engaged"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    let window_start = Instant::now();
    std::thread::sleep(Duration::from_millis(1000));
    let in_window = px4.since(window_start);
    let span = in_window.last().unwrap().at - in_window.first().unwrap().at;
    let rate = (in_window.len() - 1) as f64 / span.as_secs_f64();
    assert!(
        rate >= 10.0,
        "setpoint rate {rate:.1} Hz over {} setpoints",
        in_window.len()
    );

    // Each fault: injected while flying, seen, held, cleared, flying again.
    let goals = GoalRecorder::start(&servos);
    let fault_on =
        |name: &str, reason: &str, detect_after: Duration, axes: &[usize], set: &dyn Fn(bool)| {
            wait_moving(&px4, Instant::now(), "the previous recovery");
            // Let the gimbal settle on a goal of the policy's (not a hold's centre) first.
            std::thread::sleep(Duration::from_millis(200));
            let injected = Instant::now();
            set(true);
            let seen = wait_reason(&runtime, reason);
            assert_holding_setpoints(&px4, seen, name);
            let cleared = Instant::now();
            set(false);
            wait_flying(&runtime, reason);
            wait_moving(&px4, cleared, name);
            report_reaction(
                &px4,
                Some((&goals, axes)),
                name,
                detect_after,
                injected,
                Some(cleared),
            );
        };
    let fault = |name: &str, reason: &str, detect_after: Duration, set: &dyn Fn(bool)| {
        fault_on(name, reason, detect_after, &[0, 1], set)
    };
    fault("stale camera", "camera_stale", ages.camera, &|on| {
        paused.store(on, Ordering::SeqCst)
    });
    // Frames still arrive, but GazeLNN has nothing to say about them.
    fault(
        "stale attention",
        "attention_stale",
        ages.attention,
        &|on| blank.store(on, Ordering::SeqCst),
    );
    // PX4's position and attitude stop (its heartbeat goes on).
    fault(
        "stale telemetry",
        "telemetry_stale",
        ages.telemetry,
        &|on| px4.switches.telemetry.store(!on, Ordering::SeqCst),
    );
    // The pan servo stops answering (and taking goals): the tilt servo shows the centring.
    fault_on("servo timeout", "servo_timeout", ages.servo, &[1], &|on| {
        servos.bus().servo_mut(1).unwrap().silent = on
    });
    // The pilot leaves offboard, then returns (seen at PX4's next heartbeat, 5 Hz here).
    fault("offboard left", "left_offboard", Duration::ZERO, &|on| {
        px4.switches.offboard.store(!on, Ordering::SeqCst)
    });
    // PX4's heartbeat stops (the telemetry stream goes on).
    fault("heartbeat lost", "heartbeat_lost", ages.heartbeat, &|on| {
        px4.switches.heartbeat.store(!on, Ordering::SeqCst)
    });
    // The link is gone: nothing arrives from PX4 at all.
    fault("link gone", "telemetry_stale", ages.telemetry, &|on| {
        px4.switches.heartbeat.store(!on, Ordering::SeqCst);
        px4.switches.telemetry.store(!on, Ordering::SeqCst);
    });
    drop(goals);

    let summary = runtime.stop();
    assert!(summary.errors.is_empty(), "{:?}", summary.errors);
    for reason in [
        "camera_stale",
        "attention_stale",
        "telemetry_stale",
        "servo_timeout",
        "left_offboard",
        "heartbeat_lost",
    ] {
        assert!(
            triggered_and_cleared(&summary, reason),
            "{reason}: {:?}",
            summary.failsafe_events
        );
    }
    assert!(
        summary.frames > 0 && summary.attended_frames > 0,
        "{summary:?}"
    );
    assert!(summary.setpoint_rate_hz >= 10.0, "{summary:?}");
    // The link's health is reported: PX4's stream arrived and nothing failed to decode.
    assert!(summary.messages_received > 0, "{summary:?}");
    assert!(
        summary.to_text().contains(&format!(
            "MAVLink: {} messages from PX4",
            summary.messages_received
        )),
        "{}",
        summary.to_text()
    );
    let attention = summary
        .latency
        .iter()
        .find(|s| s.stage == gazepilot::pipeline::flightlog::Stage::Attention)
        .unwrap();
    assert!(attention.count > 0 && attention.p99_ms >= attention.p50_ms);

    let log = std::fs::read_to_string(dir.path().join("flight.jsonl")).unwrap();
    let mut types = std::collections::BTreeSet::new();
    for line in log.lines() {
        let value: serde_json::Value = serde_json::from_str(line).unwrap();
        types.insert(value["type"].as_str().unwrap().to_string());
    }
    for kind in [
        "setpoint",
        "telemetry",
        "servo",
        "timing",
        "frame",
        "failsafe",
    ] {
        assert!(
            types.contains(kind),
            "no {kind} line in the flight log: {types:?}"
        );
    }
}

/// Returns NaN velocities while its switch is on, else a slow forward crawl.
struct SwitchablePolicy {
    nan: Arc<AtomicBool>,
    panic_after: Option<u32>,
    calls: Arc<AtomicU32>,
    panicked_at: Arc<Mutex<Option<Instant>>>,
}

impl Policy for SwitchablePolicy {
    fn act(&mut self, _obs: &Observation) -> Action {
        let calls = self.calls.fetch_add(1, Ordering::SeqCst) + 1;
        if self.panic_after.is_some_and(|n| calls > n) {
            *self.panicked_at.lock().unwrap() = Some(Instant::now());
            panic!("test policy exploded on call {calls}");
        }
        let mut action = Action::HOLD;
        action.velocity_m_s.x = if self.nan.load(Ordering::SeqCst) {
            f32::NAN
        } else {
            0.2
        };
        action
    }
}

#[test]
fn a_nan_action_holds_until_the_policy_is_sane_again() {
    let px4 = Px4StandIn::start();
    px4.engage(true);
    let nan = Arc::new(AtomicBool::new(false));
    let policy = SwitchablePolicy {
        nan: nan.clone(),
        panic_after: None,
        calls: Arc::default(),
        panicked_at: Arc::default(),
    };
    let runtime = Runtime::start_with(
        test_config(px4.port, false),
        Box::new(replay(true)),
        RuntimeOptions {
            policy: Some(Box::new(policy)),
            ..RuntimeOptions::default()
        },
    )
    .unwrap();
    wait_flying(&runtime, "start-up");
    wait_moving(&px4, Instant::now(), "start-up");
    let injected = Instant::now();
    nan.store(true, Ordering::SeqCst);
    let seen = wait_reason(&runtime, "action_invalid");
    assert_holding_setpoints(&px4, seen, "NaN actions");
    let cleared = Instant::now();
    nan.store(false, Ordering::SeqCst);
    wait_flying(&runtime, "action_invalid");
    wait_moving(&px4, cleared, "NaN actions");
    report_reaction(
        &px4,
        None,
        "NaN action",
        Duration::ZERO,
        injected,
        Some(cleared),
    );
    let summary = runtime.stop();
    assert!(summary.rejected_actions > 0);
    assert!(
        triggered_and_cleared(&summary, "action_invalid"),
        "{:?}",
        summary.failsafe_events
    );
    assert!(summary.errors.is_empty(), "{:?}", summary.errors);
}

#[test]
fn a_panicking_policy_latches_the_failsafe_and_reports_an_error() {
    let px4 = Px4StandIn::start();
    px4.engage(true);
    let panicked_at = Arc::new(Mutex::new(None));
    let policy = SwitchablePolicy {
        nan: Arc::default(),
        panic_after: Some(15),
        calls: Arc::default(),
        panicked_at: panicked_at.clone(),
    };
    let runtime = Runtime::start_with(
        test_config(px4.port, false),
        Box::new(replay(true)),
        RuntimeOptions {
            policy: Some(Box::new(policy)),
            ..RuntimeOptions::default()
        },
    )
    .unwrap();
    let status = wait_for(&runtime, "the panic", |s| !s.errors.is_empty());
    assert!(
        status.errors[0].contains("test policy exploded"),
        "{:?}",
        status.errors
    );
    let seen = wait_reason(&runtime, "thread_failed");
    assert!(runtime.failure().is_some());
    // Latched: the hold stays and hold setpoints keep streaming.
    assert_holding_setpoints(&px4, seen, "a panicked policy");
    let panicked_at = panicked_at.lock().unwrap().expect("the policy panicked");
    report_reaction(
        &px4,
        None,
        "policy thread panics",
        Duration::ZERO,
        panicked_at,
        None,
    );
    let summary = runtime.stop();
    assert!(
        summary.errors.iter().any(|e| e.contains("panicked")),
        "{:?}",
        summary.errors
    );
    assert!(summary
        .failsafe_events
        .iter()
        .any(|e| e.reason == "thread_failed" && e.kind == FailsafeEventKind::Triggered));
    assert!(!summary
        .failsafe_events
        .iter()
        .any(|e| e.reason == "thread_failed" && e.kind == FailsafeEventKind::Cleared));
}

#[test]
fn the_end_of_a_replay_is_a_stale_camera() {
    let px4 = Px4StandIn::start();
    px4.engage(true);
    // Lock-step with a manual clock: the four frames come out at once, then the stream ends.
    let camera = ReplaySource::open(
        fixture(),
        ReplayOptions {
            looping: false,
            pacing: Pacing::LockStep,
        },
        Arc::new(ManualClock::new(0)),
    )
    .unwrap();
    let runtime = Runtime::start(test_config(px4.port, false), Box::new(camera)).unwrap();
    let status = wait_for(&runtime, "the end of the replay", |s| {
        s.camera_ended && s.reasons.contains(&"camera_stale")
    });
    assert!(status.holding);
    assert_eq!(status.frames, 4);
    let summary = runtime.stop();
    assert!(summary.errors.is_empty(), "{:?}", summary.errors);
}
