//! Recordings: a lock-step sim flight recorded as MCAP, read back by the PyPI `mcap` reader
//! (not ours), replayed through the core bit for bit, and the live view watched by a Foxglove
//! WebSocket client (not ours) on loopback.

use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use gazepilot::camera::Frame;
use gazepilot::policy::CameraMode;
use gazepilot::recording::tick::{RecordedInputs, RecordedOutputs, TickRecord};
use gazepilot::recording::writer::{Entry, RecorderThread, RecordingMeta};
use gazepilot::recording::{self, topic, FoxgloveConfig, RecordingConfig, ReplayOptions};
use gazepilot::sim::runner::{self, Executor, RunOptions, SimConfig};
use serde_json::Value;

mod common;
use common::{python, repo, require_module};

/// A short flight with a recording, and its summary.
fn recorded_flight(
    dir: &std::path::Path,
    executor: Executor,
) -> (std::path::PathBuf, runner::SimSummary) {
    let path = dir.join("flight.mcap");
    let config = SimConfig::default_config().expect("embedded sim.toml is valid");
    let options = RunOptions {
        seconds: Some(4.0),
        seed: Some(1),
        executor: Some(executor),
        record: Some(path.clone()),
        ..RunOptions::default()
    };
    let summary = runner::fly(&config, &options).expect("the flight runs");
    (path, summary)
}

#[test]
fn a_recorded_sim_flight_reads_back_everywhere_and_replays_bit_for_bit() {
    let dir = tempfile::tempdir().unwrap();
    let (path, summary) = recorded_flight(dir.path(), Executor::LockStep);
    let recording = summary.recording.clone().expect("the flight was recorded");
    assert_eq!(recording.dropped, 0, "{recording:?}");
    assert!(recording.bytes > 0);

    // An independent reader sees every channel, with the counts the recorder reported and
    // the flight summary's.
    let python = python();
    require_module(&python, "mcap_protobuf");
    let out = Command::new(&python)
        .arg(repo().join("tests/peers/mcap_reader.py"))
        .arg(&path)
        .output()
        .expect("the reader runs");
    assert!(
        out.status.success(),
        "mcap_reader.py failed:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let read: Value = serde_json::from_slice(&out.stdout).expect("the reader prints JSON");
    let topics = read["topics"].as_object().unwrap();
    for name in topic::ALL {
        let count = topics
            .get(name)
            .map_or(0, |t| t["messages"].as_u64().unwrap());
        assert_eq!(
            Some(&count),
            recording.messages.get(name),
            "{name}: the reader and the recorder disagree"
        );
        assert!(count > 0, "{name} is empty: {read}");
    }
    let count = |name: &str| topics[name]["messages"].as_u64().unwrap();
    assert_eq!(count(topic::HEATMAP), summary.attention_frames);
    assert_eq!(count(topic::SCANPATH), summary.attention_frames);
    assert_eq!(count(topic::SETPOINTS), summary.setpoints_received);
    assert_eq!(count(topic::FAILSAFE), summary.failsafe_events as u64);
    assert_eq!(topics[topic::COLOUR]["schema"], "foxglove.CompressedImage");
    assert_eq!(topics[topic::TICKS]["encoding"], "json");
    let checks = &read["checks"];
    assert_eq!(checks["png_frames"].as_u64(), Some(count(topic::COLOUR)));
    assert_eq!(checks["heatmap"], serde_json::json!([96, 54, "32FC1"]));
    assert_eq!(checks["fixations"], 8);
    assert_eq!(
        checks["ticks_with_outputs"].as_u64(),
        Some(count(topic::TICKS))
    );
    assert_eq!(read["metadata"], serde_json::json!(["gazepilot"]));

    // The same build replays it exactly, GazeLNN included.
    let commands = dir.path().join("commands.jsonl");
    let report = recording::replay(
        &path,
        &ReplayOptions {
            commands_out: Some(commands.clone()),
            ..ReplayOptions::default()
        },
    )
    .expect("the replay runs");
    assert!(report.identical(), "{report:#?}");
    assert_eq!(report.ticks as u64, count(topic::TICKS));
    assert_eq!(report.attention_runs as u64, summary.attention_frames);
    assert_eq!(report.max_command_delta, 0.0);
    let lines = std::fs::read_to_string(&commands).unwrap();
    assert_eq!(lines.lines().count(), report.commands);
    assert_eq!(report.commands as u64, count(topic::GIMBAL_GOAL));

    // Another camera policy flies other commands, and the report says where they part.
    let report = recording::replay(
        &path,
        &ReplayOptions {
            camera_mode: Some(CameraMode::Static),
            ..ReplayOptions::default()
        },
    )
    .unwrap();
    assert!(!report.identical());
    let first = report.first_difference.expect("a first difference");
    assert!(first.field.starts_with("command."), "{first:?}");
    assert!(first.delta.is_some_and(|d| d != 0.0), "{first:?}");
    assert!(report.max_command_delta > 0.0);

    // --until stops early.
    let report = recording::replay(
        &path,
        &ReplayOptions {
            until: Some(Duration::from_secs(1)),
            ..ReplayOptions::default()
        },
    )
    .unwrap();
    assert!(report.identical());
    assert!(
        (49..=52).contains(&report.ticks),
        "{} ticks in 1 s",
        report.ticks
    );
}

/// The threaded runtime (`gazepilot run`'s executor) against the simulated PX4 on UDP: its
/// ticks sample slots that threads fill at their own pace, and replay still reproduces them.
#[test]
fn a_threaded_runtime_recording_replays_bit_for_bit() {
    let dir = tempfile::tempdir().unwrap();
    let (path, summary) = recorded_flight(dir.path(), Executor::Sil);
    let recording = summary.recording.expect("the flight was recorded");
    assert_eq!(recording.dropped, 0, "{recording:?}");
    // Every setpoint the link sent is recorded; PX4 on UDP may miss the last one at the stop.
    let sent = recording.messages[topic::SETPOINTS];
    assert!(
        (sent.saturating_sub(2)..=sent).contains(&summary.setpoints_received),
        "{sent}"
    );
    let report = recording::replay(&path, &ReplayOptions::default()).unwrap();
    assert!(report.identical(), "{report:#?}");
    assert!(report.attention_runs > 10, "{report:?}");
}

#[test]
fn replay_names_a_file_that_is_not_a_recording() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("not.mcap");
    std::fs::write(&path, b"this is not MCAP").unwrap();
    let error = recording::replay(&path, &ReplayOptions::default()).unwrap_err();
    let text = format!("{error:#}");
    assert!(text.contains("not.mcap") && text.contains("MCAP"), "{text}");
}

/// One tick with nothing in it but the time.
fn tick_at(now: Instant) -> TickRecord {
    TickRecord {
        now,
        inputs: RecordedInputs {
            frame: None,
            attention: None,
            telemetry: None,
            flight: None,
            servo: None,
            waypoint: None,
            thread_failed: false,
        },
        outputs: RecordedOutputs {
            holding: true,
            reasons: 0,
            command: None,
            policy_step: false,
            held_step: false,
            rejected: None,
        },
    }
}

#[test]
fn a_foxglove_client_watches_the_live_view() {
    let python = python();
    require_module(&python, "websockets");
    let zero = Instant::now();
    let config = RecordingConfig {
        foxglove: FoxgloveConfig {
            listen: Some("127.0.0.1:0".into()),
        },
        ..RecordingConfig::default()
    };
    let meta = RecordingMeta {
        config_json: "{}".into(),
        camera_model_json: None,
        zero,
        started: zero,
        heatmap_size: (96, 54),
    };
    let (recorder, thread) = RecorderThread::start(&config, meta).expect("the live view starts");
    let port = thread.live_port().expect("a bound port");
    let mut client = Command::new(&python)
        .arg(repo().join("tests/peers/foxglove_client.py"))
        .args([
            port.to_string(),
            "3".into(),
            topic::COLOUR.into(),
            topic::TICKS.into(),
        ])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("the client starts");
    let mut frame = Frame::new(32, 24, 16, 12);
    let deadline = Instant::now() + Duration::from_secs(40);
    let mut n = 0u64;
    // Publish until the client has what it asked for: it subscribes when it has connected.
    while client.try_wait().unwrap().is_none() && Instant::now() < deadline {
        n += 1;
        let at = zero + Duration::from_millis(50 * n);
        frame.seq = n;
        frame.rgb_mut().fill((n % 255) as u8);
        recorder.send(Entry::Frame(std::sync::Arc::new(frame.clone()), at));
        recorder.send(Entry::Tick(Box::new(tick_at(at))));
        std::thread::sleep(Duration::from_millis(50));
    }
    let out = client.wait_with_output().unwrap();
    drop(recorder);
    let summary = thread.finish().unwrap();
    assert!(
        out.status.success(),
        "the client failed:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let seen: Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(seen[topic::COLOUR]["schema"], "foxglove.CompressedImage");
    assert_eq!(seen[topic::COLOUR]["has_png"], true);
    assert!(seen[topic::COLOUR]["messages"].as_u64().unwrap() >= 3);
    assert_eq!(seen[topic::TICKS]["encoding"], "json");
    assert_eq!(
        seen[topic::TICKS]["keys"],
        serde_json::json!(["inputs", "now", "outputs"])
    );
    assert_eq!(summary.path, None);
    assert_eq!(summary.live_port, Some(port));
}

#[test]
fn a_recording_cut_off_mid_write_replays_up_to_the_cut() {
    let dir = tempfile::tempdir().unwrap();
    let (path, _) = recorded_flight(dir.path(), Executor::LockStep);
    let bytes = std::fs::read(&path).unwrap();
    // Power lost in flight: the file ends somewhere in its last records.
    let cut = dir.path().join("cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() * 2 / 3]).unwrap();
    let full = recording::replay(&path, &ReplayOptions::default()).unwrap();
    let report = recording::replay(&cut, &ReplayOptions::default()).unwrap();
    assert!(report.cut_off.is_some(), "{report:?}");
    // The last ticks before the cut may name frames that were written after it.
    assert_eq!(report.differing_ticks, 0, "{report:#?}");
    assert_eq!(report.attention_differences, 0, "{report:#?}");
    assert!(
        report.ticks > 0 && report.ticks < full.ticks,
        "{} of {}",
        report.ticks,
        full.ticks
    );
}
