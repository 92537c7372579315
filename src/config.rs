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
//! Every table rejects unknown keys. [`load`] and [`from_toml`] report every unknown key, wrong
//! type and out-of-range value at once, each with its dotted key path, the value and what is
//! allowed.

use std::path::{Path, PathBuf};

use anyhow::Context;
use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};
use serde_path_to_error::Segment;

use crate::attention::{AttentionConfig, Device, GazeLnn, ModelSource, Precision};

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
    /// Threads for GazeLNN's matrix products (1: the camera thread alone).
    pub threads: usize,
    /// Where GazeLNN runs: cpu, or cuda in builds with the `cuda` feature.
    pub device: Device,
    /// The CfC step's arithmetic: f32, or f16 (tract's fp16 kernels on aarch64).
    pub step_precision: Precision,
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
            threads: model.threads,
            device: model.device,
            step_precision: model.step_precision,
        }
    }
}

impl AttentionSection {
    pub fn model_config(&self) -> AttentionConfig {
        AttentionConfig {
            dt: self.dt,
            heatmap_sigma: self.heatmap_sigma,
            threads: self.threads,
            device: self.device,
            step_precision: self.step_precision,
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
    // The cause is in the message, not a `source`, so an error chain prints it once.
    #[error("cannot read config {}: {error}", path.display())]
    Read {
        path: PathBuf,
        error: std::io::Error,
    },
    /// Not TOML: nothing after the first syntax error can be read.
    #[error("config {}: {message}", path.display())]
    Syntax { path: PathBuf, message: String },
    /// Unknown keys, wrong types and out-of-range values, all of them.
    #[error("config {}: {} problem(s):\n{}", path.display(), issues.len(), list(issues))]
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
        load(path)
    }

    /// Parses TOML text (`origin` names it in errors); does not validate ranges.
    pub fn parse(text: &str, origin: &Path) -> Result<Self, ConfigError> {
        match parse_all(text, origin)? {
            (Some(config), issues) if issues.is_empty() => Ok(config),
            (_, issues) => Err(invalid(origin, issues)),
        }
    }
}

/// The text of a config file.
pub fn read(path: &Path) -> Result<String, ConfigError> {
    std::fs::read_to_string(path).map_err(|error| ConfigError::Read {
        path: path.to_path_buf(),
        error,
    })
}

/// Reads, parses and validates a config file of any table type (`Config`, the sim's).
pub fn load<T: DeserializeOwned + Validate>(path: &Path) -> Result<T, ConfigError> {
    from_toml(&read(path)?, path)
}

/// Parses and validates TOML text, reporting every unknown key, wrong type and out-of-range
/// value in one error (`origin` names the text in it).
pub fn from_toml<T: DeserializeOwned + Validate>(
    text: &str,
    origin: &Path,
) -> Result<T, ConfigError> {
    let (value, mut issues) = parse_all::<T>(text, origin)?;
    if let Some(Err(found)) = value.as_ref().map(Validate::validate) {
        // A key that did not parse holds its default now: its range says nothing.
        let parsed = |key: &str| {
            let under = |i: &ConfigIssue| key == i.key || key.starts_with(&format!("{}.", i.key));
            !issues.iter().any(under)
        };
        let found: Vec<_> = found.0.into_iter().filter(|i| parsed(&i.key)).collect();
        issues.extend(found);
    }
    match value {
        Some(value) if issues.is_empty() => Ok(value),
        _ => Err(invalid(origin, issues)),
    }
}

fn invalid(origin: &Path, issues: Vec<ConfigIssue>) -> ConfigError {
    ConfigError::Invalid {
        path: origin.to_path_buf(),
        issues,
    }
}

/// Deserializes TOML text as `T`, collecting every unknown key and wrong type. serde stops at
/// the first (every table denies unknown keys), so each offending key is reported and removed
/// (its default takes its place) and the rest is deserialized again. `None` when what is left
/// still does not deserialize. Only a syntax error is an `Err`.
fn parse_all<T: DeserializeOwned>(
    text: &str,
    origin: &Path,
) -> Result<(Option<T>, Vec<ConfigIssue>), ConfigError> {
    let syntax = |e: toml::de::Error| ConfigError::Syntax {
        path: origin.to_path_buf(),
        message: e.to_string().trim().to_string(),
    };
    let mut table: toml::Table = text.parse().map_err(syntax)?;
    let mut issues: Vec<ConfigIssue> = Vec::new();
    loop {
        let error = match serde_path_to_error::deserialize(toml::Value::Table(table.clone())) {
            Ok(value) => return Ok((Some(value), issues)),
            Err(error) => error,
        };
        let message = error.inner().message().trim().to_string();
        // The table path to remove; an array or enum goes whole (dropping one element would
        // make its length the next error).
        let path: Vec<&str> = error
            .path()
            .iter()
            .map_while(|segment| match segment {
                Segment::Map { key } => Some(key.as_str()),
                _ => None,
            })
            .collect();
        let key = key_path(error.path());
        let value = at(&table, error.path()).map_or_else(|| "(absent)".to_string(), shown);
        let removed = take(&mut table, &path);
        match missing_field(&message) {
            // The field was removed for its type: that problem is reported already.
            Some(field) if issues.iter().any(|i| i.key == joined(&key, field)) => {}
            Some(field) => issues.push(ConfigIssue::new(joined(&key, field), "(absent)", message)),
            None => issues.push(ConfigIssue::new(key, value, allowed(&message))),
        }
        if removed.is_none() {
            return Ok((None, issues));
        }
    }
}

/// `a.b[2].c`.
fn key_path(path: &serde_path_to_error::Path) -> String {
    let mut key = String::new();
    for segment in path.iter() {
        match segment {
            Segment::Seq { index } => key.push_str(&format!("[{index}]")),
            Segment::Map { key: name } => key = joined(&key, name),
            Segment::Enum { variant } => key = joined(&key, variant),
            Segment::Unknown => key = joined(&key, "?"),
        }
    }
    key
}

fn joined(parent: &str, key: &str) -> String {
    match parent.is_empty() {
        true => key.to_string(),
        false => format!("{parent}.{key}"),
    }
}

/// The value at a serde path, through tables and arrays.
fn at<'a>(table: &'a toml::Table, path: &serde_path_to_error::Path) -> Option<&'a toml::Value> {
    let mut segments = path.iter();
    let Some(Segment::Map { key }) = segments.next() else {
        return None;
    };
    let mut value = table.get(key)?;
    for segment in segments {
        value = match segment {
            Segment::Map { key } => value.get(key.as_str())?,
            Segment::Seq { index } => value.get(*index)?,
            _ => return None,
        };
    }
    Some(value)
}

/// Removes the value at `path` (nothing at the root).
fn take(table: &mut toml::Table, path: &[&str]) -> Option<toml::Value> {
    match path {
        [] => None,
        [key] => table.remove(*key),
        [key, rest @ ..] => take(table.get_mut(*key)?.as_table_mut()?, rest),
    }
}

/// `port` of serde's "missing field `port`".
fn missing_field(message: &str) -> Option<&str> {
    message.strip_prefix("missing field `")?.strip_suffix('`')
}

/// A value as written, cut short when long (a whole unknown table).
fn shown(value: &toml::Value) -> String {
    let text = value.to_string();
    match text.char_indices().nth(60) {
        Some((end, _)) => format!("{}...", &text[..end]),
        None => text,
    }
}

/// What serde says was expected. The issue shows the value, so serde's naming of it is left
/// out, and Rust's number types are said in words: "invalid type: string \"x\", expected f64"
/// -> "expected a number".
fn allowed(message: &str) -> String {
    if let Some(rest) = message.strip_prefix("unknown field `") {
        return match rest.split_once("`, ") {
            Some((_, expected)) => format!("unknown field, {expected}"),
            None => "unknown field".to_string(),
        };
    }
    let serde_said = [
        "invalid type: ",
        "invalid value: ",
        "invalid length ",
        "unknown variant ",
    ];
    match message.split_once(", expected ") {
        Some((_, expected)) if serde_said.iter().any(|p| message.starts_with(p)) => {
            let expected = match expected {
                "f32" | "f64" => "a number",
                "u8" => "an integer in 0..=255",
                "u16" => "an integer in 0..=65535",
                "u32" => "an integer in 0..=4294967295",
                "u64" | "usize" => "an integer >= 0",
                "i8" | "i16" | "i32" | "i64" => "an integer",
                other => other,
            };
            format!("expected {expected}")
        }
        _ => message.to_string(),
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
        // dt, heatmap_sigma, threads and device, as the model checks them.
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

    fn issues(text: &str) -> Vec<String> {
        match from_toml::<Config>(text, Path::new("test.toml")) {
            Err(ConfigError::Invalid { issues, .. }) => {
                issues.iter().map(|i| i.to_string()).collect()
            }
            other => panic!("expected problems, got {other:?}"),
        }
    }

    #[test]
    fn unknown_keys_wrong_types_and_ranges_are_all_reported_at_once() {
        let found = issues(
            "colour = 1\n\
             [flight]\nsetpoint_rate_hz = 2.0\nsetpoint_hz = 20\nsystem_id = \"one\"\n\
             [policy]\nsmoothing = 3.0\ncamera_mood = \"static\"\n\
             [camera]\nsource = \"usb\"\n\
             [runtime]\ngoal_ned_m = [1.0, \"x\", 3.0]\n",
        );
        let starts = [
            "colour = 1: unknown field, expected one of `camera`, `attention`, `perception`",
            "flight.setpoint_hz = 20: unknown field, expected one of `connection`, `system_id`",
            "flight.system_id = \"one\": expected an integer in 0..=255",
            "policy.camera_mood = \"static\": unknown field, expected one of `kind`, `model`",
            "camera.source = \"usb\": expected one of `v4l2`, `replay`, `sim`",
            "runtime.goal_ned_m[1] = \"x\": expected a number",
            "flight.setpoint_rate_hz = 2: expected 10..=100 Hz (PX4 needs a steady stream",
            "policy.smoothing = 3: expected a finite number in (0, 1]",
        ];
        for start in starts {
            let n = found.iter().filter(|f| f.starts_with(start)).count();
            assert_eq!(n, 1, "{start}\nnot once in\n{found:#?}");
        }
        // Nothing else: a key that did not parse holds its default and is not range-checked.
        assert_eq!(found.len(), starts.len(), "{found:#?}");
    }

    #[test]
    fn a_required_key_of_the_wrong_type_is_reported_once() {
        // Dropping `port` for its type leaves `[gimbal]` without it, which is not said again.
        let found = issues("[gimbal]\nport = 5\n");
        assert_eq!(found, ["gimbal.port = 5: expected path string"]);
        let found = issues("[gimbal]\nbaud = 1000000\n");
        assert_eq!(found, ["gimbal.port = (absent): missing field `port`"]);
    }

    #[test]
    fn the_attention_device_reaches_the_model_and_is_checked_against_the_build() {
        let config = parse("[attention]\ndevice = \"cuda\"\n").unwrap();
        assert_eq!(config.attention.model_config().device, Device::Cuda);
        let checked = config.validate();
        if cfg!(feature = "cuda") {
            assert!(checked.is_ok(), "{checked:?}");
        } else {
            let issues = checked.unwrap_err();
            assert_eq!(issues.keys(), ["attention.device"]);
            assert!(issues.to_string().contains("--features cuda"), "{issues}");
        }
        let err = parse("[attention]\ndevice = \"npu\"\n")
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("attention.device") && err.contains("npu"),
            "{err}"
        );
    }

    #[test]
    fn a_syntax_error_names_its_line() {
        let err = from_toml::<Config>("[flight\n", Path::new("test.toml")).unwrap_err();
        assert!(matches!(err, ConfigError::Syntax { .. }), "{err:?}");
        assert!(err.to_string().contains("line 1"), "{err}");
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
}
