//! The shipped configs parse and validate, and `gazepilot check-config` reports bad files with
//! the key path, the value and what is allowed, through its exit code.

use std::path::Path;
use std::process::Command;

use gazepilot::config::Config;

fn repo() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

fn check_config(file: &Path) -> (i32, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_gazepilot"))
        .arg("check-config")
        .arg(file)
        .output()
        .unwrap();
    let text =
        String::from_utf8_lossy(&out.stdout).to_string() + &String::from_utf8_lossy(&out.stderr);
    (out.status.code().unwrap_or(-1), text)
}

#[test]
fn every_shipped_config_parses_and_validates() {
    // The runtime's configs (sim.toml is the simulator's own format, checked by its tests).
    let mut seen = 0;
    for name in ["flight.toml", "replay.toml"] {
        let path = repo().join("firmware-config").join(name);
        {
            let config = Config::load(&path).unwrap_or_else(|e| panic!("{e}"));
            seen += 1;
            let (code, text) = check_config(&path);
            assert_eq!(code, 0, "{text}");
            assert!(text.contains("valid"), "{text}");
            if path.ends_with("flight.toml") {
                assert_eq!(config.flight.connection, "serial:/dev/ttyTHS1:921600");
                assert!(!config.flight.allow_arm && !config.flight.allow_offboard);
                let gimbal = config.gimbal.expect("flight.toml drives the servos");
                assert_eq!(gimbal.port, Path::new("/dev/ttyUSB0"));
                assert_eq!(gimbal.baud, 1_000_000);
            }
        }
    }
    assert_eq!(seen, 2);
}

#[test]
fn check_config_rejects_unknown_keys_and_out_of_range_values() {
    let dir = tempfile::tempdir().unwrap();
    let unknown = dir.path().join("unknown.toml");
    std::fs::write(
        &unknown,
        "[gimbal]\nport = \"/dev/ttyUSB0\"\n[gimbal.yaw]\nservo_idd = 3\n",
    )
    .unwrap();
    let (code, text) = check_config(&unknown);
    assert_eq!(code, 1, "{text}");
    assert!(text.contains("gimbal.yaw.servo_idd"), "{text}");
    assert!(text.contains("unknown field"), "{text}");

    let range = dir.path().join("range.toml");
    std::fs::write(
        &range,
        "[flight]\nsetpoint_rate_hz = 2.0\n[failsafe]\ntelemetry_max_age_ms = 100000\n",
    )
    .unwrap();
    let (code, text) = check_config(&range);
    assert_eq!(code, 1, "{text}");
    assert!(text.contains("flight.setpoint_rate_hz = 2"), "{text}");
    assert!(text.contains("10..=100"), "{text}");
    assert!(
        text.contains("failsafe.telemetry_max_age_ms = 100000"),
        "{text}"
    );

    let (code, text) = check_config(&dir.path().join("missing.toml"));
    assert_eq!(code, 1, "{text}");
    assert!(text.contains("missing.toml"), "{text}");
}

#[test]
fn run_refuses_an_invalid_config_before_opening_anything() {
    let dir = tempfile::tempdir().unwrap();
    let bad = dir.path().join("bad.toml");
    std::fs::write(&bad, "[runtime]\npolicy_rate_hz = 500.0\n").unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_gazepilot"))
        .args(["run", "--config"])
        .arg(&bad)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{stderr}");
    assert!(stderr.contains("runtime.policy_rate_hz = 500"), "{stderr}");
}
