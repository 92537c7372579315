//! `gazepilot check-config` names every problem of a file in one run, and the shipped configs
//! (the runtime's and the simulator's) still pass.

use std::path::Path;
use std::process::Command;

fn check_config(file: &Path) -> (Option<i32>, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_gazepilot"))
        .arg("check-config")
        .arg(file)
        .output()
        .unwrap();
    let text =
        String::from_utf8_lossy(&out.stdout).to_string() + &String::from_utf8_lossy(&out.stderr);
    (out.status.code(), text)
}

#[test]
fn four_problems_are_all_named_in_one_run() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("four.toml");
    // An unknown top-level key, an unknown [flight] key, a setpoint rate outside 10..=100 Hz
    // and an unknown [policy] key.
    std::fs::write(
        &file,
        "colour = \"red\"\n\
         [flight]\nsetpoint_rate_hz = 2.0\nsetpoint_hz = 20\n\
         [policy]\ncamera_mood = \"static\"\n",
    )
    .unwrap();
    let (code, text) = check_config(&file);
    assert_eq!(code, Some(1), "{text}");
    assert!(text.contains("4 problem(s)"), "{text}");
    for line in [
        "colour = \"red\": unknown field, expected one of `camera`",
        "flight.setpoint_hz = 20: unknown field, expected one of `connection`",
        "flight.setpoint_rate_hz = 2: expected 10..=100 Hz",
        "policy.camera_mood = \"static\": unknown field, expected one of `kind`",
    ] {
        assert_eq!(text.matches(line).count(), 1, "{line}\nnot once in\n{text}");
    }
}

#[test]
fn a_wrong_type_is_named_without_hiding_the_rest() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("types.toml");
    std::fs::write(
        &file,
        "[flight]\nsetpoint_rate_hz = \"fast\"\n[failsafe]\ncamera_max_age_ms = 5\nbogus = 1\n",
    )
    .unwrap();
    let (code, text) = check_config(&file);
    assert_eq!(code, Some(1), "{text}");
    assert!(
        text.contains("flight.setpoint_rate_hz = \"fast\": expected a number"),
        "{text}"
    );
    assert!(text.contains("failsafe.bogus = 1: unknown field"), "{text}");
    assert!(text.contains("failsafe.camera_max_age_ms = 5"), "{text}");
}

#[test]
fn the_shipped_flight_and_sim_configs_pass() {
    let configs = Path::new(env!("CARGO_MANIFEST_DIR")).join("firmware-config");
    for name in ["flight.toml", "sim.toml", "replay.toml"] {
        let (code, text) = check_config(&configs.join(name));
        assert_eq!(code, Some(0), "{name}: {text}");
        assert!(text.contains("valid"), "{name}: {text}");
    }
}

#[test]
fn run_refuses_a_config_with_every_problem_listed() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("bad.toml");
    std::fs::write(&file, "[runtime]\npolicy_rate_hz = 500.0\npolicy_hz = 1\n").unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_gazepilot"))
        .args(["run", "--config"])
        .arg(&file)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{stderr}");
    assert!(stderr.contains("runtime.policy_rate_hz = 500"), "{stderr}");
    assert!(
        stderr.contains("runtime.policy_hz = 1: unknown field"),
        "{stderr}"
    );
}
