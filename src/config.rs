//! The top-level TOML config of `gazepilot run`: one table per module, composed here.
//!
//! ```toml
//! [camera]      # crate::camera::CameraConfig    (source = "v4l2" | "replay")
//! [attention]   # AttentionSection: GazeLNN model and heatmap
//! [perception]  # crate::perception::PerceptionConfig (intrinsics, mount, depth, occupancy)
//! [policy]      # crate::policy::PolicyConfig    (camera mode, limits, reactive gains)
//! [flight]      # crate::flight::FlightConfig    (MAVLink connection, rates, arming/offboard)
//! [gimbal]      # crate::gimbal::GimbalConfig    (optional: no table = no gimbal)
//! [failsafe]    # FailsafeConfig: data ages and recovery
//! [log]         # LogConfig: flight log file
//! [runtime]     # RuntimeConfig: policy rate, goal
//! ```
//!
//! Every table rejects unknown keys. [`Config::validate`] returns every out-of-range value at
//! once, each with its dotted key path, the value and what is allowed.

use std::path::{Path, PathBuf};

use anyhow::Context;
use serde::{Deserialize, Serialize};

use crate::attention::{AttentionConfig, GazeLnn, ModelSource};

/// Where `gazepilot run` and `gazepilot record` look for the flight config by default (the
/// path the deployment guide installs it to).
pub const DEFAULT_CONFIG_PATH: &str = "/etc/gazepilot/flight.toml";
use crate::bus::{Checker, ConfigIssue, Validate};
use crate::camera::CameraConfig;
use crate::flight::FlightConfig;
use crate::gimbal::GimbalConfig;
use crate::perception::PerceptionConfig;
use crate::policy::PolicyConfig;
use crate::recording::{FoxgloveConfig, RecordingConfig, TopicRates};

/// The whole config file.
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Config {
    pub camera: CameraConfig,
    pub attention: AttentionSection,
    pub perception: PerceptionConfig,
    pub policy: PolicyConfig,
    pub flight: FlightConfig,
    /// No `[gimbal]` table: no servo thread, the camera is taken as centred.
    pub gimbal: Option<GimbalConfig>,
    pub failsafe: FailsafeConfig,
    pub log: LogConfig,
    pub runtime: RuntimeConfig,
}

/// The `[attention]` table.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AttentionSection {
    /// Run GazeLNN (off: the policy sees an empty heatmap and the camera stays forward-aimed).
    pub enabled: bool,
    /// A directory with exported graphs; absent = the model embedded in the binary.
    pub model_dir: Option<PathBuf>,
    /// CfC time step between fixations (1 = an average fixation).
    pub dt: f32,
    /// Heatmap Gaussian sigma as a fraction of the heatmap width.
    pub heatmap_sigma: f32,
    /// Heatmap size handed to the policy (it registers it into the depth frame).
    pub heatmap_width: u32,
    pub heatmap_height: u32,
}

impl Default for AttentionSection {
    fn default() -> Self {
        let model = AttentionConfig::default();
        Self {
            enabled: true,
            model_dir: None,
            dt: model.dt,
            heatmap_sigma: model.heatmap_sigma,
            heatmap_width: 96,
            heatmap_height: 54,
        }
    }
}

impl AttentionSection {
    pub fn model_config(&self) -> AttentionConfig {
        AttentionConfig {
            dt: self.dt,
            heatmap_sigma: self.heatmap_sigma,
            ..AttentionConfig::default()
        }
    }

    pub fn model_source(&self) -> ModelSource {
        self.model_dir
            .clone()
            .map_or(ModelSource::Embedded, ModelSource::Dir)
    }

    /// The configured GazeLNN.
    pub fn load(&self) -> anyhow::Result<GazeLnn> {
        GazeLnn::load(&self.model_source(), self.model_config()).context("cannot load GazeLNN")
    }

    /// `heatmap_width x heatmap_height`.
    pub fn heatmap_size(&self) -> (u32, u32) {
        (self.heatmap_width, self.heatmap_height)
    }
}

/// The `[failsafe]` table: how old each input may be before the supervisor holds.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FailsafeConfig {
    pub camera_max_age_ms: u64,
    pub attention_max_age_ms: u64,
    pub telemetry_max_age_ms: u64,
    /// Gimbal feedback older than this counts as a servo timeout (the serial thread itself
    /// flags an axis after `gimbal.servo_timeout_ms` without a valid reading).
    pub servo_feedback_max_age_ms: u64,
    /// After a NaN or otherwise unusable action, hold at least this long.
    pub action_hold_ms: u64,
    /// Every check must pass this long before the hold is released.
    pub recover_after_ms: u64,
    /// How often the supervisor checks (the reaction time is about one period).
    pub supervisor_rate_hz: f64,
}

impl Default for FailsafeConfig {
    fn default() -> Self {
        Self {
            camera_max_age_ms: 300,
            attention_max_age_ms: 500,
            telemetry_max_age_ms: 300,
            servo_feedback_max_age_ms: 200,
            action_hold_ms: 500,
            recover_after_ms: 500,
            supervisor_rate_hz: 50.0,
        }
    }
}

/// The `[log]` table.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LogConfig {
    /// JSON-lines flight log; absent = no file (the summary is still printed).
    pub flight_log: Option<PathBuf>,
    /// MCAP recording for Foxglove and `gazepilot replay`; absent = none. An existing file is
    /// kept: the new recording is numbered beside it (`flight-1.mcap`, ...).
    pub recording: Option<PathBuf>,
    /// Messages per second on each recorded topic.
    pub rates: TopicRates,
    /// The live view over the Foxglove WebSocket protocol.
    pub foxglove: FoxgloveConfig,
}

impl LogConfig {
    /// What the recorder writes and serves.
    pub fn recording(&self) -> RecordingConfig {
        RecordingConfig {
            path: self.recording.clone(),
            overwrite: false,
            rates: self.rates,
            foxglove: self.foxglove.clone(),
        }
    }
}

/// The `[runtime]` table.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RuntimeConfig {
    /// Policy thread rate (the policy was trained at 10 Hz).
    pub policy_rate_hz: f64,
    /// Goal position in LOCAL_NED metres (north, east, down).
    pub goal_ned_m: [f32; 3],
    /// `SCHED_FIFO` priority of the core thread (failsafes and policy), 1..=90; 0 = normal.
    pub realtime_priority: u8,
}

impl Default for RuntimeConfig {
    fn default() -> Self {
        Self {
            policy_rate_hz: 10.0,
            goal_ned_m: [0.0, 0.0, 0.0],
            realtime_priority: 0,
        }
    }
}

/// Everything wrong with a config file.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("cannot read config {}: {source}", path.display())]
    Read {
        path: PathBuf,
        source: std::io::Error,
    },
    /// Syntax, unknown keys and wrong types (toml reports one at a time).
    #[error("config {}: key `{key}`: {message}", path.display())]
    Parse {
        path: PathBuf,
        key: String,
        message: String,
    },
    #[error("config {}: {} invalid value(s):\n{}", path.display(), issues.len(), list(issues))]
    Invalid {
        path: PathBuf,
        issues: Vec<ConfigIssue>,
    },
}

fn list(issues: &[ConfigIssue]) -> String {
    issues
        .iter()
        .map(|i| format!("  {i}"))
        .collect::<Vec<_>>()
        .join("\n")
}

impl Config {
    /// Reads, parses and validates a file.
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Read {
            path: path.to_path_buf(),
            source,
        })?;
        let config = Self::parse(&text, path)?;
        config.validate().map_err(|issues| ConfigError::Invalid {
            path: path.to_path_buf(),
            issues: issues.0,
        })?;
        Ok(config)
    }

    /// Parses TOML text (`origin` names it in errors); does not validate ranges.
    pub fn parse(text: &str, origin: &Path) -> Result<Self, ConfigError> {
        toml::from_str(text).map_err(|error: toml::de::Error| {
            let key = error
                .span()
                .map(|span| key_path_at(text, span.start))
                .unwrap_or_default();
            ConfigError::Parse {
                path: origin.to_path_buf(),
                key,
                message: error.message().trim().to_string(),
            }
        })
    }
}

impl Validate for Config {
    /// Every problem of every table, each with its dotted key path.
    fn check(&self, check: &mut Checker<'_>) {
        check.table("camera", &self.camera);
        check.table("attention", &self.attention);
        check.table("perception", &self.perception);
        check.table("policy", &self.policy);
        check.table("flight", &self.flight);
        if let Some(gimbal) = &self.gimbal {
            check.table("gimbal", gimbal);
        }
        check.table("failsafe", &self.failsafe);
        check.table("log.rates", &self.log.rates);
        check.table("log.foxglove", &self.log.foxglove);
        check.table("runtime", &self.runtime);
    }
}

impl Validate for AttentionSection {
    fn check(&self, check: &mut Checker<'_>) {
        // dt and heatmap_sigma, as the model checks them.
        self.model_config().check(check);
        check.range("heatmap_width", self.heatmap_width, 1, 1024);
        check.range("heatmap_height", self.heatmap_height, 1, 1024);
    }
}

impl Validate for FailsafeConfig {
    fn check(&self, check: &mut Checker<'_>) {
        for (key, ms) in [
            ("camera_max_age_ms", self.camera_max_age_ms),
            ("attention_max_age_ms", self.attention_max_age_ms),
            ("telemetry_max_age_ms", self.telemetry_max_age_ms),
            ("servo_feedback_max_age_ms", self.servo_feedback_max_age_ms),
        ] {
            let why = "milliseconds (a pilot needs a bounded reaction)";
            check.range_in(key, ms, [10, 10_000], why);
        }
        for (key, ms) in [
            ("action_hold_ms", self.action_hold_ms),
            ("recover_after_ms", self.recover_after_ms),
        ] {
            check.range_in(key, ms, [0, 60_000], "milliseconds");
        }
        let rate = self.supervisor_rate_hz;
        check.range_in("supervisor_rate_hz", rate, [10.0, 1000.0], "Hz");
    }
}

impl Validate for RuntimeConfig {
    fn check(&self, check: &mut Checker<'_>) {
        let why = "Hz (the policy was trained at 10 Hz)";
        check.range_in("policy_rate_hz", self.policy_rate_hz, [1.0, 100.0], why);
        check.expect(
            self.goal_ned_m
                .iter()
                .all(|v| v.is_finite() && v.abs() <= 10_000.0),
            "goal_ned_m",
            format!("{:?}", self.goal_ned_m),
            "three finite metres within +-10000",
        );
        check.expect(
            self.realtime_priority <= crate::sched::MAX_PRIORITY,
            "realtime_priority",
            self.realtime_priority,
            "0 (off) ..= 90",
        );
    }
}

/// The dotted key path at byte `offset` of a TOML text: the enclosing `[table]` header plus the
/// key on that line (or the header itself when the offset is on a header line).
fn key_path_at(text: &str, offset: usize) -> String {
    let mut table = String::new();
    let mut line_start = 0;
    for line in text.split_inclusive('\n') {
        let line_end = line_start + line.len();
        let trimmed = line.trim();
        let header = trimmed
            .strip_prefix('[')
            .and_then(|h| h.split(']').next())
            .map(|h| h.trim_matches(|c| c == '[' || c == ' ').to_string());
        if offset < line_end || line_end == text.len() {
            if let Some(header) = header {
                return header;
            }
            let key = trimmed
                .split('=')
                .next()
                .unwrap_or("")
                .trim()
                .trim_matches('"');
            return match (table.is_empty(), key.is_empty()) {
                (_, true) => table,
                (true, false) => key.to_string(),
                (false, false) => format!("{table}.{key}"),
            };
        }
        if let Some(header) = header {
            table = header;
        }
        line_start = line_end;
    }
    table
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(text: &str) -> Result<Config, ConfigError> {
        Config::parse(text, Path::new("test.toml"))
    }

    #[test]
    fn an_empty_file_is_the_default_and_valid() {
        let config = parse("").unwrap();
        assert!(config.gimbal.is_none());
        config.validate().unwrap();
    }

    #[test]
    fn unknown_keys_name_their_path() {
        let err = parse("[failsafe]\ncamera_max_age_ms = 100\ncamera_max_agee = 3\n").unwrap_err();
        let text = err.to_string();
        assert!(text.contains("failsafe.camera_max_agee"), "{text}");
        assert!(text.contains("unknown field"), "{text}");
        let err = parse("[policy.limits]\nmax_speeed_m_s = 1.0\n").unwrap_err();
        assert!(
            err.to_string().contains("policy.limits.max_speeed_m_s"),
            "{err}"
        );
        let err = parse("[nonsense]\n").unwrap_err();
        assert!(err.to_string().contains("nonsense"), "{err}");
    }

    #[test]
    fn every_out_of_range_value_is_reported_with_path_value_and_allowed() {
        // Several bad values in each table, nested tables included: one pass lists them all.
        let config = parse(
            "[camera.v4l2]\nfps = 0\ncolour_width = 641\n\
             [attention]\ndt = 0.0\nheatmap_width = 0\n\
             [perception.depth]\npercentile = 120.0\nmin_valid_fraction = 0.0\n\
             [perception.occupancy]\nresolution_m = 0.0\n\
             [policy]\nsmoothing = 3.0\n[policy.limits]\nmax_speed_m_s = -1.0\n\
             [policy.reactive]\ncruise_speed_m_s = 0.0\n\
             [flight]\nsetpoint_rate_hz = 1.0\nsystem_id = 0\n\
             [gimbal]\nport = \"/dev/ttyUSB0\"\nbaud = 7\n[gimbal.pitch]\ndirection = 2\n\
             [failsafe]\ncamera_max_age_ms = 5\nsupervisor_rate_hz = 1.0\n\
             [runtime]\npolicy_rate_hz = 0.0\n",
        )
        .unwrap();
        let issues = config.validate().unwrap_err();
        assert_eq!(
            issues.keys(),
            [
                "camera.v4l2.colour_width",
                "camera.v4l2.fps",
                "attention.dt",
                "attention.heatmap_width",
                "perception.depth.percentile",
                "perception.depth.min_valid_fraction",
                "perception.occupancy.resolution_m",
                "policy.limits.max_speed_m_s",
                "policy.smoothing",
                "policy.reactive.cruise_speed_m_s",
                "flight.system_id",
                "flight.setpoint_rate_hz",
                "gimbal.baud",
                "gimbal.pitch.direction",
                "failsafe.camera_max_age_ms",
                "failsafe.supervisor_rate_hz",
                "runtime.policy_rate_hz",
            ]
        );
        let camera = issues
            .iter()
            .find(|i| i.key == "failsafe.camera_max_age_ms")
            .unwrap();
        assert_eq!(camera.value, "5");
        assert!(camera.allowed.contains("10..=10000"), "{}", camera.allowed);
    }

    #[test]
    fn key_path_finds_the_table_and_key() {
        let text = "a = 1\n[x.y]\nb = 2\n";
        assert_eq!(key_path_at(text, 0), "a");
        assert_eq!(key_path_at(text, text.find("b =").unwrap()), "x.y.b");
        assert_eq!(key_path_at(text, text.find("[x").unwrap()), "x.y");
    }
}
