//! The MAVLink link against an independent peer: pymavlink plays PX4 on UDP loopback
//! (`tests/peers/px4_peer.py`) and reports what it decoded from us.
//!
//! Python: `GAZEPILOT_PYTHON`, else `.venv-peers/bin/python`, else `python3`. Without pymavlink
//! the test fails and says how to install it.

use std::io::{BufRead, BufReader};
use std::path::Path;
use std::process::{Child, ChildStdout, Command, Stdio};
use std::time::{Duration, Instant};

use gazepilot::bus::{LatestReader, LatestWriter};
use gazepilot::flight::{
    FlightConfig, FlightHealth, FlightLink, LinkIo, LinkStats, OnExit, SigningConfig, Telemetry,
    TelemetryRates, VelocityCommand,
};
use serde_json::Value;

mod common;
use common::{python, repo, require_module};

const PEER_SECONDS: f64 = 2.5;
const PILOT_LEAVES_OFFBOARD_AT: f64 = 1.6;
/// What the peer's vehicle reports (see POSITION_NED etc. in the script).
const PEER_POSITION_NED: [f32; 3] = [1.5, -2.0, -3.25];
const PEER_VELOCITY_NED: [f32; 3] = [0.25, 0.5, -0.125];
const PEER_YAW: f32 = 0.5;

/// The running peer; killed if the test fails half-way.
struct PeerProcess {
    child: Child,
    stdout: BufReader<ChildStdout>,
}

impl PeerProcess {
    fn read_line(&mut self) -> String {
        let mut line = String::new();
        self.stdout.read_line(&mut line).expect("peer stdout");
        line
    }
}

impl Drop for PeerProcess {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// Starts the peer for `seconds`, with `extra` arguments (see the script's usage).
fn start_peer(report: &Path, seconds: f64, extra: &[String]) -> (PeerProcess, u16) {
    let python = python();
    require_module(&python, "pymavlink");
    let mut command = Command::new(&python);
    command
        .arg(repo().join("tests/peers/px4_peer.py"))
        .arg("--report")
        .arg(report)
        .args(["--duration", &seconds.to_string()]);
    command.args(extra);
    let mut child = command
        .stdout(Stdio::piped())
        .spawn()
        .unwrap_or_else(|e| panic!("cannot start {python:?}: {e}"));
    let stdout = BufReader::new(child.stdout.take().expect("piped stdout"));
    let mut peer = PeerProcess { child, stdout };
    let line = peer.read_line();
    let port = line
        .strip_prefix("READY ")
        .and_then(|p| p.trim().parse().ok())
        .unwrap_or_else(|| panic!("peer did not report its port, said {line:?}"));
    (peer, port)
}

/// A started link and our ends of its hand-offs.
struct Started {
    link: FlightLink,
    commands: LatestWriter<VelocityCommand>,
    telemetry: LatestReader<Telemetry>,
    health: LatestReader<FlightHealth>,
}

fn start_link(config: &FlightConfig) -> Started {
    let mut commands = LatestWriter::new();
    let mut telemetry = LatestWriter::<Telemetry>::new();
    let mut health = LatestWriter::<FlightHealth>::new();
    let (telemetry_out, health_out) = (telemetry.reader(), health.reader());
    let link = FlightLink::start(
        config,
        LinkIo {
            clock: gazepilot::time::MonotonicClock::shared(),
            commands: commands.reader(),
            telemetry,
            health,
            setpoint_log: None,
        },
    )
    .expect("link starts");
    Started {
        link,
        commands,
        telemetry: telemetry_out,
        health: health_out,
    }
}

fn f32s(value: &Value) -> Vec<f32> {
    value
        .as_array()
        .unwrap_or_else(|| panic!("not an array: {value}"))
        .iter()
        .map(|v| v.as_f64().expect("number") as f32)
        .collect()
}

/// The setpoint's (vn, ve, vd, yaw_rate) as the peer decoded it.
fn values(setpoint: &Value) -> [f32; 4] {
    let v = f32s(&setpoint["velocity"]);
    [
        v[0],
        v[1],
        v[2],
        setpoint["yaw_rate"].as_f64().unwrap() as f32,
    ]
}

/// Collapses a sequence into its runs, e.g. [hold, hold, cmd, cmd] -> [hold, cmd].
fn runs<T: PartialEq + Copy>(items: impl IntoIterator<Item = T>) -> Vec<T> {
    let mut runs: Vec<T> = Vec::new();
    for item in items {
        if runs.last() != Some(&item) {
            runs.push(item);
        }
    }
    runs
}

#[test]
fn pymavlink_px4_sees_our_stream_and_we_follow_its_modes() {
    let dir = tempfile::tempdir().unwrap();
    let report_path = dir.path().join("report.json");
    let leave = [
        "--leave-offboard-at".into(),
        PILOT_LEAVES_OFFBOARD_AT.to_string(),
    ];
    let (mut peer, port) = start_peer(&report_path, PEER_SECONDS, &leave);

    let config = FlightConfig {
        connection: format!("udpout:127.0.0.1:{port}"),
        allow_offboard: true,
        allow_arm: true,
        engage_after_ms: 500,
        telemetry: TelemetryRates {
            local_position_ned_hz: 10.0,
            ..TelemetryRates::default()
        },
        ..FlightConfig::default()
    };
    let Started {
        link,
        commands,
        telemetry: mut telemetry_out,
        health: mut health_out,
    } = start_link(&config);

    // The policy: a constant command, refreshed like a 50 Hz producer would.
    let command = |stamp| VelocityCommand {
        vn: 1.0,
        ve: -0.5,
        vd: 0.25,
        yaw_rate: 0.3,
        stamp,
    };
    let mut ever_engaged = false;
    let deadline = Instant::now() + Duration::from_secs_f64(PEER_SECONDS + 5.0);
    while peer.child.try_wait().unwrap().is_none() {
        assert!(Instant::now() < deadline, "the peer did not finish");
        commands.publish(command(Instant::now()));
        if let Some(h) = health_out.get() {
            ever_engaged |= h.engaged;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    assert_eq!(peer.read_line().trim(), "DONE");
    assert!(peer.child.wait().unwrap().success(), "the peer failed");
    let final_health = health_out.get().expect("health published");
    let final_telemetry = telemetry_out.get().expect("telemetry published");
    let stats = link.stop().expect("clean stop");

    let report: Value =
        serde_json::from_str(&std::fs::read_to_string(&report_path).unwrap()).unwrap();

    eprintln!(
        "peer saw {} setpoints at {:.1} Hz (max gap {} ms); OFFBOARD {} .. {} s; ours: {stats:?}",
        report["setpoint_count"],
        report["setpoint_rate_hz"].as_f64().unwrap_or(0.0),
        report["max_setpoint_gap_ms"],
        report["offboard_since_s"],
        report["offboard_left_at_s"],
    );

    // Our heartbeat: an onboard controller (18), not an autopilot (8 = INVALID), as 1/191.
    assert_eq!(report["heartbeat_types"], serde_json::json!([18]));
    assert_eq!(report["heartbeat_autopilots"], serde_json::json!([8]));
    assert_eq!(report["heartbeat_sources"], serde_json::json!([[1, 191]]));
    assert!(report["heartbeat_count"].as_u64().unwrap() >= 2, "{report}");

    // The setpoint stream: LOCAL_NED (1), velocity + yaw rate (1479), to PX4 1/1, >= 10 Hz.
    assert_eq!(report["frames"], serde_json::json!([1]));
    assert_eq!(report["type_masks"], serde_json::json!([1479]));
    assert_eq!(report["setpoint_targets"], serde_json::json!([[1, 1]]));
    let rate = report["setpoint_rate_hz"].as_f64().unwrap();
    assert!(rate >= 10.0, "setpoint rate {rate} Hz");
    let received = report["setpoint_count"].as_u64().unwrap();
    assert!(
        stats.setpoints_sent >= received,
        "{stats:?} vs {received} received"
    );
    assert_eq!(stats.send_errors, 0, "{stats:?}");

    // Commands: the telemetry rates, then OFFBOARD (1, 6), then arm (1), all accepted.
    let commands: Vec<&Value> = report["commands"].as_array().unwrap().iter().collect();
    let find = |id: u64| -> Vec<&Value> {
        commands
            .iter()
            .copied()
            .filter(|c| c["command"].as_u64() == Some(id))
            .collect()
    };
    let intervals: Vec<Vec<f32>> = find(511).iter().map(|c| f32s(&c["params"])).collect();
    for expected in [
        [331.0, 20_000.0],
        [32.0, 100_000.0],
        [31.0, 20_000.0],
        [245.0, 200_000.0],
    ] {
        assert!(
            intervals.iter().any(|p| p[..2] == expected),
            "no SET_MESSAGE_INTERVAL {expected:?} in {intervals:?}"
        );
    }
    let set_mode = find(176);
    let accepted_mode = set_mode
        .iter()
        .find(|c| c["result"].as_u64() == Some(0))
        .unwrap_or_else(|| panic!("OFFBOARD never accepted: {set_mode:?}"));
    assert_eq!(f32s(&accepted_mode["params"])[..2], [1.0, 6.0]);
    let arm = find(400);
    assert_eq!(arm.len(), 1, "{arm:?}");
    assert_eq!(f32s(&arm[0]["params"])[0], 1.0);
    assert!(
        arm[0]["t"].as_f64() >= accepted_mode["t"].as_f64(),
        "armed before OFFBOARD"
    );

    // Values: hold until PX4 is in OFFBOARD and armed, then the policy's command until the
    // pilot leaves OFFBOARD, then hold again. Each switch happens once.
    let setpoints = report["setpoints"].as_array().unwrap();
    let hold = [0.0f32; 4];
    let policy = [1.0f32, -0.5, 0.25, 0.3];
    let offboard_since = report["offboard_since_s"]
        .as_f64()
        .expect("the peer went into OFFBOARD");
    let left_at = report["offboard_left_at_s"]
        .as_f64()
        .expect("the pilot left OFFBOARD");
    let at = |s: &Value| s["t"].as_f64().unwrap();
    for s in setpoints.iter().filter(|s| at(s) < offboard_since) {
        assert_eq!(values(s), hold, "moved before OFFBOARD: {s}");
    }
    let after_engage = runs(
        setpoints
            .iter()
            .filter(|s| at(s) >= offboard_since && at(s) < left_at)
            .map(values),
    );
    assert_eq!(after_engage.last(), Some(&policy), "{after_engage:?}");
    assert!(after_engage.len() <= 2, "flapped: {after_engage:?}");
    let after_leaving = runs(setpoints.iter().filter(|s| at(s) >= left_at).map(values));
    assert_eq!(after_leaving.last(), Some(&hold), "{after_leaving:?}");
    assert!(after_leaving.len() <= 2, "flapped: {after_leaving:?}");

    // What we parsed from the peer.
    assert!(ever_engaged);
    assert!(
        final_health.heartbeat_ok && final_health.left_offboard,
        "{final_health:?}"
    );
    assert!(!final_health.is_healthy());
    assert!(final_telemetry.armed && !final_telemetry.offboard);
    assert_eq!(final_telemetry.position_ned.as_slice(), PEER_POSITION_NED);
    let velocity_error: f32 = final_telemetry
        .velocity_ned
        .iter()
        .zip(PEER_VELOCITY_NED)
        .map(|(a, b)| (a - b).abs())
        .sum();
    assert!(velocity_error < 1e-5, "{:?}", final_telemetry.velocity_ned);
    assert!((final_telemetry.yaw - PEER_YAW).abs() < 1e-5);
    assert!(final_telemetry.last.odometry.is_some());
    assert!(final_telemetry.last.local_position.is_some());
    assert!(final_telemetry.last.attitude.is_some());
    assert!(final_telemetry.last.extended_sys_state.is_some());
}

/// One 20 ms beat of a policy asking for 0.5 m/s north; whether the link reports engaged.
fn cruise(
    commands: &LatestWriter<VelocityCommand>,
    health: &mut LatestReader<FlightHealth>,
) -> bool {
    commands.publish(VelocityCommand {
        vn: 0.5,
        ve: 0.0,
        vd: 0.0,
        yaw_rate: 0.0,
        stamp: Instant::now(),
    });
    let engaged = health.get().is_some_and(|h| h.engaged);
    std::thread::sleep(Duration::from_millis(20));
    engaged
}

/// Flies against the peer until `stop_at`, then stops the link as `gazepilot run` does at
/// Ctrl-C, SIGTERM or `--seconds`; returns how long the stop took and the peer's report.
fn fly_and_stop(on_exit: OnExit) -> (Duration, Value) {
    const SECONDS: f64 = 5.0;
    let stop_at = Duration::from_millis(2500);
    let dir = tempfile::tempdir().unwrap();
    let report_path = dir.path().join("report.json");
    let (mut peer, port) = start_peer(&report_path, SECONDS, &[]);
    let config = FlightConfig {
        connection: format!("udpout:127.0.0.1:{port}"),
        allow_offboard: true,
        allow_arm: true,
        engage_after_ms: 500,
        on_exit,
        ..FlightConfig::default()
    };
    let Started {
        link,
        commands,
        health: mut health_out,
        ..
    } = start_link(&config);
    let started = Instant::now();
    let mut engaged = false;
    while started.elapsed() < stop_at {
        engaged |= cruise(&commands, &mut health_out);
    }
    assert!(engaged, "never engaged before the stop");
    let stopping = Instant::now();
    link.stop().expect("clean stop");
    let stop_took = stopping.elapsed();
    let deadline = Instant::now() + Duration::from_secs_f64(SECONDS + 5.0);
    while peer.child.try_wait().unwrap().is_none() {
        assert!(Instant::now() < deadline, "the peer did not finish");
        std::thread::sleep(Duration::from_millis(20));
    }
    assert_eq!(peer.read_line().trim(), "DONE");
    let report: Value =
        serde_json::from_str(&std::fs::read_to_string(&report_path).unwrap()).unwrap();
    (stop_took, report)
}

/// The DO_SET_MODE commands (176) the peer received, as (params, result).
fn set_modes(report: &Value) -> Vec<(Vec<f32>, u64)> {
    report["commands"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|c| c["command"].as_u64() == Some(176))
        .map(|c| (f32s(&c["params"]), c["result"].as_u64().unwrap()))
        .collect()
}

#[test]
fn a_planned_stop_hands_px4_back_in_loiter_without_an_offboard_loss() {
    let (stop_took, report) = fly_and_stop(OnExit::Hold);
    eprintln!("stop took {stop_took:?}; peer: {}", report["final_mode"]);
    let modes = set_modes(&report);
    let last = modes.last().expect("DO_SET_MODE sent");
    assert_eq!(
        last.0[..3],
        [1.0, 4.0, 3.0],
        "AUTO.LOITER asked for: {modes:?}"
    );
    assert_eq!(last.1, 0, "and accepted");
    assert_eq!(report["final_mode"], "AUTO.LOITER");
    assert_eq!(
        report["offboard_losses_s"],
        serde_json::json!([]),
        "{report}"
    );
    assert!(
        stop_took < Duration::from_secs(1),
        "the stop waited for PX4's answer, not the timeout: {stop_took:?}"
    );
}

#[test]
fn with_on_exit_none_the_stream_just_stops_and_px4_sees_an_offboard_loss() {
    let (stop_took, report) = fly_and_stop(OnExit::LeaveToFailsafe);
    assert!(
        set_modes(&report)
            .iter()
            .all(|(params, _)| params[1] == 6.0),
        "only OFFBOARD was asked for: {report}"
    );
    let losses = report["offboard_losses_s"].as_array().unwrap();
    assert_eq!(losses.len(), 1, "the peer detects the loss: {report}");
    assert!(stop_took < Duration::from_millis(500), "{stop_took:?}");
}

/// The peer's key, as PX4 would hold it.
const KEY_HEX: &str = "00112233445566778899aabbccddeeff00112233445566778899aabbccddeeff";

/// Flies against a signing peer for `seconds` with our key read from a file holding `our_key`;
/// returns the link's counters, whether we ever engaged, and the peer's report.
fn fly_signed(our_key: &str, seconds: f64, extra: &[&str]) -> (LinkStats, bool, Value) {
    let dir = tempfile::tempdir().unwrap();
    let report_path = dir.path().join("report.json");
    let key_file = dir.path().join("mavlink.key");
    std::fs::write(&key_file, format!("{our_key}\n")).unwrap();
    let mut args = vec!["--signing-key".to_string(), KEY_HEX.to_string()];
    args.extend(extra.iter().map(|a| a.to_string()));
    let (mut peer, port) = start_peer(&report_path, seconds, &args);
    let config = FlightConfig {
        connection: format!("udpout:127.0.0.1:{port}"),
        allow_offboard: true,
        allow_arm: true,
        engage_after_ms: 500,
        signing: Some(SigningConfig {
            key_file,
            link_id: 7,
        }),
        ..FlightConfig::default()
    };
    let Started {
        link,
        commands,
        health: mut health_out,
        ..
    } = start_link(&config);
    let mut engaged = false;
    let deadline = Instant::now() + Duration::from_secs_f64(seconds + 5.0);
    while peer.child.try_wait().unwrap().is_none() {
        assert!(Instant::now() < deadline, "the peer did not finish");
        engaged |= cruise(&commands, &mut health_out);
    }
    assert_eq!(peer.read_line().trim(), "DONE");
    let stats = link.stop().expect("clean stop");
    let report: Value =
        serde_json::from_str(&std::fs::read_to_string(&report_path).unwrap()).unwrap();
    eprintln!(
        "ours: {stats:?}; peer: signatures {}, forged {}",
        report["signatures"], report["forged"]
    );
    (stats, engaged, report)
}

#[test]
fn a_signed_link_flies_and_drops_every_forged_unsigned_or_replayed_frame() {
    let (stats, engaged, report) = fly_signed(KEY_HEX, 3.0, &["--forge-from", "1.5"]);

    // pymavlink checked every frame we sent against the key: all signed, none bad.
    let signatures = &report["signatures"];
    assert_eq!(signatures["bad"], 0, "{report}");
    assert!(signatures["good"].as_u64().unwrap() > 40, "{signatures}");
    assert_eq!(signatures["signed"], signatures["good"]);
    assert!(report["setpoint_count"].as_u64().unwrap() > 40);

    // Every forgery was dropped, and counted by kind.
    let forged = &report["forged"];
    assert!(forged["unsigned"].as_u64().unwrap() >= 10, "{forged}");
    let drops = stats.signature_drops;
    assert_eq!(
        drops.unsigned,
        forged["unsigned"].as_u64().unwrap(),
        "{stats:?}"
    );
    assert_eq!(
        drops.bad_signature,
        forged["bad_signature"].as_u64().unwrap()
    );
    assert_eq!(drops.replayed, forged["replayed"].as_u64().unwrap());

    // None of the forged "pilot took over" heartbeats reached the offboard state machine:
    // OFFBOARD was asked for and granted once, and PX4 stayed in it to the end.
    assert!(engaged);
    let modes = set_modes(&report);
    assert_eq!(modes.len(), 1, "{modes:?}");
    assert_eq!(modes[0], (vec![1.0, 6.0, 0.0, 0.0], 0));
    assert_eq!(report["final_mode"], "OFFBOARD");
    assert_eq!(report["offboard_losses_s"], serde_json::json!([]));
}

#[test]
fn with_the_wrong_key_neither_side_accepts_the_other() {
    let wrong = "ff".repeat(32);
    let (stats, engaged, report) = fly_signed(&wrong, 2.0, &[]);
    assert!(!engaged);
    assert!(stats.signature_drops.bad_signature > 0, "{stats:?}");
    assert_eq!(stats.signature_drops.unsigned, 0);
    // pymavlink rejected all of ours: not one setpoint or heartbeat got through.
    assert_eq!(report["setpoint_count"], 0, "{report}");
    assert_eq!(report["heartbeat_count"], 0);
    assert!(report["signatures"]["bad"].as_u64().unwrap() > 10);
    assert_eq!(report["signatures"]["good"], 0);
}

#[test]
fn a_missing_or_malformed_key_file_stops_the_start_naming_it() {
    let dir = tempfile::tempdir().unwrap();
    let short = dir.path().join("short.key");
    std::fs::write(&short, [1u8; 16]).unwrap();
    for (path, expected) in [
        (dir.path().join("absent.key"), "cannot read"),
        (
            short,
            "holds 16 bytes; expected 32 raw bytes or 64 hex digits",
        ),
    ] {
        let config = FlightConfig {
            connection: "udpout:127.0.0.1:9".into(),
            signing: Some(SigningConfig {
                key_file: path.clone(),
                link_id: 1,
            }),
            ..FlightConfig::default()
        };
        let error = FlightLink::start(
            &config,
            LinkIo {
                clock: gazepilot::time::MonotonicClock::shared(),
                commands: LatestWriter::<VelocityCommand>::new().reader(),
                telemetry: LatestWriter::new(),
                health: LatestWriter::new(),
                setpoint_log: None,
            },
        )
        .err()
        .expect("the link must not start");
        let text = error.to_string();
        assert!(text.contains(path.to_str().unwrap()), "{text}");
        assert!(text.contains(expected), "{text}");
    }
}
