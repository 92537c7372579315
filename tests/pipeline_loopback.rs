//! The whole runtime against real peers on loopback: a PX4 stand-in speaking MAVLink over UDP
//! (the mavlink crate, independent of gazepilot's flight module), the SCS servo emulator on a
//! pseudo-terminal, and the replay fixture as the camera. Each failsafe is triggered and
//! recovered; waits are bounded polls, never timing assertions on the pipeline's speed.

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

#[test]
fn streams_setpoints_and_every_failsafe_triggers_and_recovers() {
    let px4 = Px4StandIn::start();
    let servos = PtyServoBus::spawn(ServoBusEmulator::pan_tilt(1, 2)).unwrap();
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

    // Stale camera.
    paused.store(true, Ordering::SeqCst);
    let seen = wait_reason(&runtime, "camera_stale");
    assert_holding_setpoints(&px4, seen, "a stale camera");
    paused.store(false, Ordering::SeqCst);
    wait_flying(&runtime, "camera_stale");

    // Stale attention: frames still arrive, but GazeLNN has nothing to say about them.
    blank.store(true, Ordering::SeqCst);
    let seen = wait_reason(&runtime, "attention_stale");
    assert!(
        !runtime.status().reasons.contains(&"camera_stale"),
        "only attention is stale"
    );
    assert_holding_setpoints(&px4, seen, "stale attention");
    blank.store(false, Ordering::SeqCst);
    wait_flying(&runtime, "attention_stale");

    // Stale telemetry: PX4's position and attitude stop (its heartbeat goes on).
    px4.switches.telemetry.store(false, Ordering::SeqCst);
    let seen = wait_reason(&runtime, "telemetry_stale");
    assert_holding_setpoints(&px4, seen, "stale telemetry");
    px4.switches.telemetry.store(true, Ordering::SeqCst);
    wait_flying(&runtime, "telemetry_stale");

    // Servo timeout: the pan servo stops answering.
    servos.bus().servo_mut(1).unwrap().silent = true;
    wait_reason(&runtime, "servo_timeout");
    servos.bus().servo_mut(1).unwrap().silent = false;
    wait_flying(&runtime, "servo_timeout");

    // The pilot leaves offboard, then returns.
    px4.switches.offboard.store(false, Ordering::SeqCst);
    wait_reason(&runtime, "left_offboard");
    px4.switches.offboard.store(true, Ordering::SeqCst);
    wait_flying(&runtime, "left_offboard");

    // PX4's heartbeat stops (the telemetry stream goes on).
    px4.switches.heartbeat.store(false, Ordering::SeqCst);
    let seen = wait_reason(&runtime, "heartbeat_lost");
    assert_holding_setpoints(&px4, seen, "a lost heartbeat");
    px4.switches.heartbeat.store(true, Ordering::SeqCst);
    wait_flying(&runtime, "heartbeat_lost");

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
}

impl Policy for SwitchablePolicy {
    fn act(&mut self, _obs: &Observation) -> Action {
        let calls = self.calls.fetch_add(1, Ordering::SeqCst) + 1;
        if self.panic_after.is_some_and(|n| calls > n) {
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
    nan.store(true, Ordering::SeqCst);
    let seen = wait_reason(&runtime, "action_invalid");
    assert_holding_setpoints(&px4, seen, "NaN actions");
    nan.store(false, Ordering::SeqCst);
    wait_flying(&runtime, "action_invalid");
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
    let calls = Arc::new(AtomicU32::new(0));
    let policy = SwitchablePolicy {
        nan: Arc::default(),
        panic_after: Some(15),
        calls: calls.clone(),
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
