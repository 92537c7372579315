//! Gimbal configuration and per-axis calibration (pan = yaw, tilt = pitch).
//!
//! An axis maps camera angles in degrees to raw SCS position counts:
//! `raw = offset + direction * angle * counts_per_degree`, with the angle clamped to the
//! axis' soft limits first and the result clamped to the servo's 0..=1023 range.

use std::path::PathBuf;

use serde::{Deserialize, Serialize};

use super::scs::{MAX_SERVO_ID, POSITION_MAX};
use crate::bus::{Checker, Validate};

/// SCS servos turn about 300 degrees over their 1024 position counts.
pub const SCS_COUNTS_PER_DEGREE: f64 = 1024.0 / 300.0;
/// Raw position of a servo's mechanical centre.
pub const SCS_CENTRE: u16 = 512;
/// Baud rates an SCS servo can be set to.
pub const SCS_BAUD_RATES: [u32; 8] = [
    1_000_000, 500_000, 250_000, 128_000, 115_200, 76_800, 57_600, 38_400,
];

/// Calibration of one axis.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AxisCalibration {
    /// Raw counts at 0 degrees.
    pub offset_counts: u16,
    /// +1 when raw counts grow with the angle, -1 when the servo is mounted reversed.
    pub direction: i8,
    /// Raw counts per degree.
    pub counts_per_degree: f64,
    /// Soft limit: commanded angles are clamped to +-limit_deg.
    pub limit_deg: f64,
}

impl AxisCalibration {
    fn sign(&self) -> f64 {
        f64::from(self.direction.signum())
    }

    /// The angle clamped to the soft limits; a non-finite angle becomes 0 (centre), so a
    /// corrupt command can never drive the camera into its end stop.
    pub fn clamp_angle(&self, angle_deg: f64) -> f64 {
        if angle_deg.is_finite() {
            angle_deg.clamp(-self.limit_deg, self.limit_deg)
        } else {
            0.0
        }
    }

    /// Raw goal position for a commanded angle (clamped to the soft limits and 0..=1023).
    pub fn angle_to_raw(&self, angle_deg: f64) -> u16 {
        let angle = self.clamp_angle(angle_deg);
        let raw = f64::from(self.offset_counts) + self.sign() * angle * self.counts_per_degree;
        // `as` saturates, and the clamp keeps the register range.
        (raw.round().clamp(0.0, f64::from(POSITION_MAX))) as u16
    }

    /// Measured angle for a raw present position. Not clamped: the policy must see where the
    /// camera really points, even past a soft limit.
    pub fn raw_to_angle(&self, raw: u16) -> f64 {
        self.sign() * (f64::from(raw) - f64::from(self.offset_counts)) / self.counts_per_degree
    }
}

/// One axis as written in the config: its servo and its calibration.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct AxisConfig {
    pub servo_id: u8,
    pub offset_counts: u16,
    pub direction: i8,
    pub counts_per_degree: f64,
    pub limit_deg: f64,
}

impl AxisConfig {
    pub fn calibration(&self) -> AxisCalibration {
        AxisCalibration {
            offset_counts: self.offset_counts,
            direction: self.direction,
            counts_per_degree: self.counts_per_degree,
            limit_deg: self.limit_deg,
        }
    }

    fn with_defaults(raw: RawAxis, servo_id: u8, limit_deg: f64) -> Self {
        Self {
            servo_id: raw.servo_id.unwrap_or(servo_id),
            offset_counts: raw.offset_counts.unwrap_or(SCS_CENTRE),
            direction: raw.direction.unwrap_or(1),
            counts_per_degree: raw.counts_per_degree.unwrap_or(SCS_COUNTS_PER_DEGREE),
            limit_deg: raw.limit_deg.unwrap_or(limit_deg),
        }
    }
}

impl Validate for AxisConfig {
    fn check(&self, check: &mut Checker<'_>) {
        check.expect(
            self.servo_id <= MAX_SERVO_ID,
            "servo_id",
            self.servo_id,
            format!("a servo id in 0..={MAX_SERVO_ID} (254 is broadcast)"),
        );
        let offset_ok = check.expect(
            self.offset_counts <= POSITION_MAX,
            "offset_counts",
            self.offset_counts,
            format!("raw counts in 0..={POSITION_MAX}"),
        );
        check.expect(
            self.direction == 1 || self.direction == -1,
            "direction",
            self.direction,
            "1 or -1 (-1 when the servo is mounted reversed)",
        );
        let scale_ok = check.range_in(
            "counts_per_degree",
            self.counts_per_degree,
            [0.5, 20.0],
            format!("(SCS: 1024 counts over 300 deg = {SCS_COUNTS_PER_DEGREE:.4})"),
        );
        if !(offset_ok && scale_ok) {
            return;
        }
        // The soft limits must map inside the servo's range, or clamping would silently
        // shrink them on one side.
        let headroom = f64::from(self.offset_counts.min(POSITION_MAX - self.offset_counts));
        let max_limit = headroom / self.counts_per_degree;
        check.expect(
            self.limit_deg.is_finite() && self.limit_deg > 0.0 && self.limit_deg <= max_limit,
            "limit_deg",
            self.limit_deg,
            format!(
                "0 < limit_deg <= {max_limit:.1} (the servo range reachable from \
                 offset_counts = {} at {} counts/deg)",
                self.offset_counts, self.counts_per_degree
            ),
        );
    }
}

/// The `[gimbal]` section: the servo bus and both axes.
// Written out whole, it reads back through the same optional-field form.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(from = "RawGimbalConfig")]
pub struct GimbalConfig {
    /// Serial device of the servo bus, e.g. a USB adapter at /dev/ttyUSB0.
    pub port: PathBuf,
    pub baud: u32,
    /// Serial loop rate: goal writes and position reads per second.
    pub rate_hz: f64,
    /// How long to wait for one servo's reply before counting a timeout.
    pub read_timeout_ms: u64,
    /// An axis with no valid reading for this long raises the servo-timeout health flag.
    pub servo_timeout_ms: u64,
    /// Pan axis.
    pub yaw: AxisConfig,
    /// Tilt axis.
    pub pitch: AxisConfig,
}

pub const DEFAULT_BAUD: u32 = 1_000_000;
pub const DEFAULT_RATE_HZ: f64 = 100.0;
pub const MIN_RATE_HZ: f64 = 50.0;
pub const MAX_RATE_HZ: f64 = 500.0;
pub const DEFAULT_READ_TIMEOUT_MS: u64 = 4;
pub const DEFAULT_SERVO_TIMEOUT_MS: u64 = 100;
pub const DEFAULT_YAW_LIMIT_DEG: f64 = 45.0;
pub const DEFAULT_PITCH_LIMIT_DEG: f64 = 60.0;

impl GimbalConfig {
    /// A config with every default and the given port.
    pub fn with_port(port: impl Into<PathBuf>) -> Self {
        RawGimbalConfig {
            port: port.into(),
            ..RawGimbalConfig::default()
        }
        .into()
    }

    /// Duration of one serial cycle.
    pub fn period(&self) -> std::time::Duration {
        std::time::Duration::from_secs_f64(1.0 / self.rate_hz.clamp(MIN_RATE_HZ, MAX_RATE_HZ))
    }
}

impl Validate for GimbalConfig {
    fn check(&self, check: &mut Checker<'_>) {
        check.expect(
            !self.port.as_os_str().is_empty(),
            "port",
            "\"\"",
            "the serial device path, e.g. /dev/ttyUSB0",
        );
        check.expect(
            SCS_BAUD_RATES.contains(&self.baud),
            "baud",
            self.baud,
            format!("a baud rate SCS servos support: {SCS_BAUD_RATES:?}"),
        );
        let rate_ok = check.range_in("rate_hz", self.rate_hz, [MIN_RATE_HZ, MAX_RATE_HZ], "Hz");
        if rate_ok {
            // Both reads must fit one cycle even when both servos are silent.
            let period_ms = 1000.0 / self.rate_hz;
            let max_read_timeout = (period_ms / 2.0).floor() as u64;
            check.range_in(
                "read_timeout_ms",
                self.read_timeout_ms,
                [1, max_read_timeout],
                format!(
                    "ms (two reads must fit one cycle of {period_ms:.1} ms at rate_hz = {})",
                    self.rate_hz
                ),
            );
            let min_servo_timeout = (2.0 * period_ms).ceil() as u64;
            check.range_in(
                "servo_timeout_ms",
                self.servo_timeout_ms,
                [min_servo_timeout, 10_000],
                "ms (at least two cycles, so one lost reply is not a fault)",
            );
        }
        check.table("yaw", &self.yaw);
        check.table("pitch", &self.pitch);
        check.expect(
            self.yaw.servo_id != self.pitch.servo_id,
            "pitch.servo_id",
            self.pitch.servo_id,
            format!(
                "an id different from yaw.servo_id = {} (one bus, two servos)",
                self.yaw.servo_id
            ),
        );
    }
}

/// What the TOML holds: every field optional except the port, so defaults can depend on the
/// axis (servo id 1 and +-45 deg for yaw, id 2 and +-60 deg for pitch).
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawGimbalConfig {
    port: PathBuf,
    #[serde(default = "default_baud")]
    baud: u32,
    #[serde(default = "default_rate_hz")]
    rate_hz: f64,
    #[serde(default = "default_read_timeout_ms")]
    read_timeout_ms: u64,
    #[serde(default = "default_servo_timeout_ms")]
    servo_timeout_ms: u64,
    #[serde(default)]
    yaw: RawAxis,
    #[serde(default)]
    pitch: RawAxis,
}

impl Default for RawGimbalConfig {
    fn default() -> Self {
        Self {
            port: PathBuf::new(),
            baud: DEFAULT_BAUD,
            rate_hz: DEFAULT_RATE_HZ,
            read_timeout_ms: DEFAULT_READ_TIMEOUT_MS,
            servo_timeout_ms: DEFAULT_SERVO_TIMEOUT_MS,
            yaw: RawAxis::default(),
            pitch: RawAxis::default(),
        }
    }
}

fn default_baud() -> u32 {
    DEFAULT_BAUD
}
fn default_rate_hz() -> f64 {
    DEFAULT_RATE_HZ
}
fn default_read_timeout_ms() -> u64 {
    DEFAULT_READ_TIMEOUT_MS
}
fn default_servo_timeout_ms() -> u64 {
    DEFAULT_SERVO_TIMEOUT_MS
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawAxis {
    servo_id: Option<u8>,
    offset_counts: Option<u16>,
    direction: Option<i8>,
    counts_per_degree: Option<f64>,
    limit_deg: Option<f64>,
}

impl From<RawGimbalConfig> for GimbalConfig {
    fn from(raw: RawGimbalConfig) -> Self {
        Self {
            port: raw.port,
            baud: raw.baud,
            rate_hz: raw.rate_hz,
            read_timeout_ms: raw.read_timeout_ms,
            servo_timeout_ms: raw.servo_timeout_ms,
            yaw: AxisConfig::with_defaults(raw.yaw, 1, DEFAULT_YAW_LIMIT_DEG),
            pitch: AxisConfig::with_defaults(raw.pitch, 2, DEFAULT_PITCH_LIMIT_DEG),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn parse(toml_text: &str) -> Result<GimbalConfig, toml::de::Error> {
        toml::from_str(toml_text)
    }

    fn default_axis(limit_deg: f64) -> AxisCalibration {
        AxisCalibration {
            offset_counts: SCS_CENTRE,
            direction: 1,
            counts_per_degree: SCS_COUNTS_PER_DEGREE,
            limit_deg,
        }
    }

    #[test]
    fn minimal_config_gets_the_documented_defaults() {
        let config = parse(r#"port = "/dev/ttyUSB0""#).unwrap();
        assert_eq!(config.baud, 1_000_000);
        assert_eq!(config.yaw.servo_id, 1);
        assert_eq!(config.pitch.servo_id, 2);
        assert_eq!(config.yaw.limit_deg, 45.0);
        assert_eq!(config.pitch.limit_deg, 60.0);
        assert_eq!(config, GimbalConfig::with_port("/dev/ttyUSB0"));
        config.validate_at("gimbal").unwrap();
    }

    /// The section as `firmware-config/flight.toml` carries it (kept in step with the report
    /// and the docs: every key spelled out).
    const FLIGHT_SAMPLE: &str = r#"
[gimbal]
port = "/dev/ttyUSB0"
baud = 1_000_000
rate_hz = 100.0
read_timeout_ms = 4
servo_timeout_ms = 100

[gimbal.yaw]
servo_id = 1
offset_counts = 512
direction = 1
counts_per_degree = 3.4133
limit_deg = 45.0

[gimbal.pitch]
servo_id = 2
offset_counts = 512
direction = 1
counts_per_degree = 3.4133
limit_deg = 60.0
"#;

    #[test]
    fn flight_sample_parses_and_validates() {
        #[derive(Deserialize)]
        struct Flight {
            gimbal: GimbalConfig,
        }
        let flight: Flight = toml::from_str(FLIGHT_SAMPLE).unwrap();
        flight.gimbal.validate_at("gimbal").unwrap();
        assert_eq!(flight.gimbal.port, PathBuf::from("/dev/ttyUSB0"));
        assert_eq!(flight.gimbal.pitch.limit_deg, 60.0);
        assert_eq!(flight.gimbal.yaw.servo_id, 1);
    }

    #[test]
    fn partial_axis_section_keeps_that_axis_defaults() {
        let config =
            parse("port = \"/dev/ttyUSB0\"\n[pitch]\noffset_counts = 500\ndirection = -1\n")
                .unwrap();
        assert_eq!(config.pitch.offset_counts, 500);
        assert_eq!(config.pitch.direction, -1);
        assert_eq!(config.pitch.servo_id, 2);
        assert_eq!(config.pitch.limit_deg, 60.0);
        config.validate_at("gimbal").unwrap();
    }

    #[test]
    fn unknown_keys_are_rejected_with_their_name() {
        let err = parse("port = \"/dev/ttyUSB0\"\n[pitch]\nlimit = 30\n").unwrap_err();
        assert!(err.to_string().contains("limit"), "{err}");
        let err = parse("port = \"/dev/ttyUSB0\"\nbaudrate = 115200\n").unwrap_err();
        assert!(err.to_string().contains("baudrate"), "{err}");
    }

    #[test]
    fn out_of_range_values_name_key_value_and_allowed_range() {
        let cases = [
            (
                "[pitch]\nlimit_deg = 200.0",
                "gimbal.pitch.limit_deg",
                "200",
            ),
            ("[yaw]\ndirection = 0", "gimbal.yaw.direction", "0"),
            (
                "[yaw]\noffset_counts = 2000",
                "gimbal.yaw.offset_counts",
                "2000",
            ),
            ("[yaw]\nservo_id = 254", "gimbal.yaw.servo_id", "254"),
            ("[pitch]\nservo_id = 1", "gimbal.pitch.servo_id", "1"),
            (
                "[pitch]\ncounts_per_degree = 0.0",
                "gimbal.pitch.counts_per_degree",
                "0",
            ),
            ("rate_hz = 20.0", "gimbal.rate_hz", "20"),
            ("baud = 9600", "gimbal.baud", "9600"),
            ("read_timeout_ms = 8", "gimbal.read_timeout_ms", "8"),
            ("servo_timeout_ms = 5", "gimbal.servo_timeout_ms", "5"),
        ];
        for (snippet, key, value) in cases {
            let text = format!("port = \"/dev/ttyUSB0\"\n{snippet}\n");
            let config = parse(&text).unwrap();
            let err = config.validate_at("gimbal").unwrap_err();
            assert_eq!(err[0].key, key, "{snippet}");
            assert_eq!(err[0].value, value, "{snippet}");
            assert!(err[0].allowed.starts_with("expected"), "{err}");
            assert!(err.to_string().starts_with(&format!("{key} = {value}")));
        }
    }

    #[test]
    fn limit_must_fit_the_servo_range_from_the_offset() {
        let mut config = GimbalConfig::with_port("/dev/ttyUSB0");
        // From offset 100 only 100 counts (about 29 deg) remain below.
        config.pitch.offset_counts = 100;
        let err = config.validate_at("gimbal").unwrap_err();
        assert_eq!(err[0].key, "gimbal.pitch.limit_deg");
        assert!(err[0].allowed.contains("29.3"), "{err}");
        config.pitch.limit_deg = 29.0;
        config.validate_at("gimbal").unwrap();
    }

    #[test]
    fn conversion_follows_offset_and_direction() {
        let mut axis = default_axis(60.0);
        assert_eq!(axis.angle_to_raw(0.0), 512);
        assert_eq!(axis.angle_to_raw(30.0), 512 + 102); // 30 * 3.4133 = 102.4
        axis.direction = -1;
        axis.offset_counts = 500;
        assert_eq!(axis.angle_to_raw(30.0), 500 - 102);
        assert!((axis.raw_to_angle(500 - 102) - 29.883).abs() < 1e-3);
    }

    #[test]
    fn commands_are_clamped_to_soft_limits_and_nan_centres() {
        let axis = default_axis(45.0);
        assert_eq!(axis.angle_to_raw(90.0), axis.angle_to_raw(45.0));
        assert_eq!(axis.angle_to_raw(-1e9), axis.angle_to_raw(-45.0));
        assert_eq!(axis.angle_to_raw(f64::NAN), 512);
        assert_eq!(axis.angle_to_raw(f64::INFINITY), 512);
    }

    proptest! {
        #[test]
        fn angle_round_trip_within_half_a_count(
            offset in 300u16..=700,
            reversed: bool,
            angle in -60.0f64..=60.0,
        ) {
            let axis = AxisCalibration {
                offset_counts: offset,
                direction: if reversed { -1 } else { 1 },
                counts_per_degree: SCS_COUNTS_PER_DEGREE,
                limit_deg: 60.0,
            };
            let back = axis.raw_to_angle(axis.angle_to_raw(angle));
            prop_assert!((back - angle).abs() <= 0.5 / SCS_COUNTS_PER_DEGREE + 1e-9);
        }

        #[test]
        fn any_command_stays_inside_limits_and_range(angle in proptest::num::f64::ANY) {
            let axis = default_axis(45.0);
            let raw = axis.angle_to_raw(angle);
            prop_assert!(raw <= POSITION_MAX);
            prop_assert!(axis.raw_to_angle(raw).abs() <= 45.0 + 0.5 / SCS_COUNTS_PER_DEGREE);
        }
    }
}
