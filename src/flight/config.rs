//! The `[flight]` section of the config: where PX4 is, who we are, how fast we stream, and what
//! the companion is allowed to do on its own (by default nothing: the pilot switches).

use std::path::PathBuf;
use std::time::Duration;

use super::setpoint::Target;
use super::telemetry::px4_mode;
use crate::bus::{Checker, ConfigIssue, Validate};
use serde::{Deserialize, Serialize};

/// The companion link to PX4.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FlightConfig {
    /// `udpin:HOST:PORT`, `udpout:HOST:PORT` or `serial:PATH:BAUD`.
    pub connection: String,
    /// Our MAVLink system id. PX4 expects a companion to share the autopilot's system id.
    pub system_id: u8,
    /// Our component id (191 = MAV_COMP_ID_ONBOARD_COMPUTER).
    pub component_id: u8,
    /// The autopilot's system id.
    pub target_system: u8,
    /// The autopilot's component id (1 = MAV_COMP_ID_AUTOPILOT1).
    pub target_component: u8,
    /// SET_POSITION_TARGET_LOCAL_NED rate. PX4 leaves offboard below 2 Hz; we stream >= 10 Hz.
    pub setpoint_rate_hz: f64,
    /// PX4 is considered lost when no heartbeat arrived for this long.
    pub heartbeat_timeout_ms: u64,
    /// A velocity command older than this is replaced by hold (zero velocity, zero yaw rate).
    pub command_timeout_ms: u64,
    /// Setpoints must have been streaming this long before we ask PX4 for offboard.
    pub engage_after_ms: u64,
    /// Let the companion arm the vehicle (off in flight: the pilot arms).
    pub allow_arm: bool,
    /// Let the companion switch PX4 into offboard (off in flight: the pilot switches).
    pub allow_offboard: bool,
    /// First wait for a COMMAND_ACK; doubled on each retry.
    pub command_ack_timeout_ms: u64,
    /// Retransmissions of an unacknowledged command before it is reported as failed.
    pub command_retries: u32,
    /// What PX4 is asked for when the runtime stops while it holds PX4 in OFFBOARD.
    pub on_exit: OnExit,
    /// At a stop, hold setpoints stream until PX4 answers the `on_exit` mode change or this
    /// much time has passed.
    pub hand_back_timeout_ms: u64,
    /// `SCHED_FIFO` priority of the MAVLink threads (1..=90), so that load elsewhere cannot
    /// starve PX4's setpoint stream; 0 = normal scheduling.
    pub realtime_priority: u8,
    /// Telemetry rates requested with MAV_CMD_SET_MESSAGE_INTERVAL.
    pub telemetry: TelemetryRates,
    /// MAVLink 2 message signing; absent = off.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub signing: Option<SigningConfig>,
}

/// `[flight.signing]`: sign every frame we send with the key PX4 holds, and drop (and count)
/// every frame from PX4 that is unsigned, signed with another key or replayed.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SigningConfig {
    /// The shared secret: 32 raw bytes or 64 hex digits. Readable by the runtime's user only.
    pub key_file: PathBuf,
    /// Our link id in the signature (tells our streams apart from the GCS's on the same key).
    #[serde(default = "SigningConfig::default_link_id")]
    pub link_id: u8,
}

impl SigningConfig {
    fn default_link_id() -> u8 {
        1
    }
}

/// The mode PX4 is handed back in at a stop (Ctrl-C, SIGTERM, `--seconds`, a fatal error), so
/// the autopilot never sees an offboard loss from a planned stop.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum OnExit {
    /// AUTO.LOITER: hold position where the vehicle is.
    #[default]
    Hold,
    /// AUTO.LAND: land where the vehicle is.
    Land,
    /// Ask for nothing: the stream stops and PX4's offboard-loss failsafe (COM_OBL_RC_ACT)
    /// decides.
    #[serde(rename = "none")]
    LeaveToFailsafe,
}

impl OnExit {
    /// The PX4 AUTO sub mode asked for, if any.
    pub fn auto_sub_mode(self) -> Option<u8> {
        match self {
            Self::Hold => Some(px4_mode::AUTO_LOITER),
            Self::Land => Some(px4_mode::AUTO_LAND),
            Self::LeaveToFailsafe => None,
        }
    }
}

/// Requested telemetry rates in Hz; 0 leaves PX4's configured rate alone.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TelemetryRates {
    pub odometry_hz: f64,
    pub local_position_ned_hz: f64,
    pub attitude_quaternion_hz: f64,
    pub extended_sys_state_hz: f64,
}

impl Default for TelemetryRates {
    fn default() -> Self {
        Self {
            odometry_hz: 50.0,
            local_position_ned_hz: 0.0,
            attitude_quaternion_hz: 50.0,
            extended_sys_state_hz: 5.0,
        }
    }
}

impl Default for FlightConfig {
    fn default() -> Self {
        Self {
            connection: "serial:/dev/ttyTHS1:921600".to_string(),
            system_id: 1,
            component_id: 191,
            target_system: 1,
            target_component: 1,
            setpoint_rate_hz: 20.0,
            heartbeat_timeout_ms: 1500,
            command_timeout_ms: 500,
            engage_after_ms: 1000,
            allow_arm: false,
            allow_offboard: false,
            command_ack_timeout_ms: 300,
            command_retries: 4,
            on_exit: OnExit::Hold,
            hand_back_timeout_ms: 2000,
            realtime_priority: 0,
            telemetry: TelemetryRates::default(),
            signing: None,
        }
    }
}

/// A parsed `connection` string.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum ConnectionSpec {
    /// Listen on `address`; replies go to whoever sent the last packet.
    UdpIn { address: String },
    /// Send to `address` from an ephemeral port.
    UdpOut { address: String },
    /// A serial port (PX4 TELEM2 on the Jetson's UART).
    Serial { path: String, baud: u32 },
}

impl ConnectionSpec {
    /// Parses `udpin:HOST:PORT`, `udpout:HOST:PORT` or `serial:PATH:BAUD`.
    pub fn parse(text: &str) -> Result<Self, String> {
        const ALLOWED: &str = "udpin:HOST:PORT, udpout:HOST:PORT or serial:PATH:BAUD";
        let Some((scheme, rest)) = text.split_once(':') else {
            return Err(format!("expected {ALLOWED}"));
        };
        // The last colon separates the port or baud rate, so paths and IPv6 hosts may hold colons.
        let Some((head, tail)) = rest.rsplit_once(':') else {
            return Err(format!("missing port or baud rate; expected {ALLOWED}"));
        };
        if head.is_empty() {
            return Err(format!("missing host or path; expected {ALLOWED}"));
        }
        match scheme {
            "udpin" | "udpout" => {
                let port: u16 = tail
                    .parse()
                    .map_err(|_| format!("port {tail:?} is not a number in 0..=65535"))?;
                let address = format!("{head}:{port}");
                Ok(if scheme == "udpin" {
                    Self::UdpIn { address }
                } else {
                    Self::UdpOut { address }
                })
            }
            "serial" => {
                let baud: u32 = tail
                    .parse()
                    .ok()
                    .filter(|&b| b > 0)
                    .ok_or_else(|| format!("baud rate {tail:?} is not a positive integer"))?;
                Ok(Self::Serial {
                    path: head.to_string(),
                    baud,
                })
            }
            other => Err(format!("unknown scheme {other:?}; expected {ALLOWED}")),
        }
    }
}

fn nonzero_id(check: &mut Checker<'_>, key: &str, value: u8) {
    check.expect(
        value != 0,
        key,
        value,
        "1..=255 (0 is MAVLink's broadcast id)",
    );
}

impl Validate for FlightConfig {
    fn check(&self, check: &mut Checker<'_>) {
        if let Err(why) = ConnectionSpec::parse(&self.connection) {
            check.reject("connection", format!("{:?}", self.connection), why);
        }
        nonzero_id(check, "system_id", self.system_id);
        nonzero_id(check, "component_id", self.component_id);
        nonzero_id(check, "target_system", self.target_system);
        nonzero_id(check, "target_component", self.target_component);
        check.range_in(
            "setpoint_rate_hz",
            self.setpoint_rate_hz,
            [10.0, 100.0],
            "Hz (PX4 needs a steady stream; below 10 Hz the policy's hand-off gets choppy)",
        );
        check.range_in(
            "heartbeat_timeout_ms",
            self.heartbeat_timeout_ms,
            [1100, 10_000],
            "ms (PX4 sends heartbeats at 1 Hz, so less than 1.1 s would flap)",
        );
        check.range_in(
            "command_timeout_ms",
            self.command_timeout_ms,
            [50, 5_000],
            "ms (how long a velocity command may be reused before hold)",
        );
        check.range_in(
            "engage_after_ms",
            self.engage_after_ms,
            [500, 60_000],
            "ms (PX4 rejects offboard until setpoints have been streaming)",
        );
        check.range_in(
            "command_ack_timeout_ms",
            self.command_ack_timeout_ms,
            [50, 5_000],
            "ms",
        );
        check.range_in(
            "hand_back_timeout_ms",
            self.hand_back_timeout_ms,
            [100, 10_000],
            "ms (how long a stop waits for PX4 to take the vehicle back)",
        );
        if self.realtime_priority > crate::sched::MAX_PRIORITY {
            check.reject(
                "realtime_priority",
                self.realtime_priority,
                format!("expected 0 (off) ..= {}", crate::sched::MAX_PRIORITY),
            );
        }
        if let Some(signing) = &self.signing {
            if signing.key_file.as_os_str().is_empty() {
                check.reject(
                    "signing.key_file",
                    "\"\"",
                    "expected the path of a 32-byte key (remove [flight.signing] to sign nothing)",
                );
            }
        }
        if self.command_retries > 10 {
            check.reject("command_retries", self.command_retries, "expected 0..=10");
        }
        if self.allow_arm && !self.allow_offboard {
            check.reject(
                "allow_arm",
                true,
                "arming on our own requires allow_offboard = true (we only arm into offboard)",
            );
        }
        let rates = [
            ("telemetry.odometry_hz", self.telemetry.odometry_hz),
            (
                "telemetry.local_position_ned_hz",
                self.telemetry.local_position_ned_hz,
            ),
            (
                "telemetry.attitude_quaternion_hz",
                self.telemetry.attitude_quaternion_hz,
            ),
            (
                "telemetry.extended_sys_state_hz",
                self.telemetry.extended_sys_state_hz,
            ),
        ];
        for (key, hz) in rates {
            check.range_in(key, hz, [0.0, 250.0], "Hz (0 keeps PX4's own rate)");
        }
    }
}

impl FlightConfig {
    /// The parsed connection string (call after [`validate`](Self::validate)).
    pub fn connection_spec(&self) -> Result<ConnectionSpec, ConfigIssue> {
        ConnectionSpec::parse(&self.connection).map_err(|allowed| ConfigIssue {
            key: "flight.connection".to_string(),
            value: format!("{:?}", self.connection),
            allowed,
        })
    }

    /// The autopilot: the system and component we address and listen to.
    pub fn target(&self) -> Target {
        Target {
            system_id: self.target_system,
            component_id: self.target_component,
        }
    }

    pub fn setpoint_period(&self) -> Duration {
        Duration::from_secs_f64(1.0 / self.setpoint_rate_hz)
    }

    pub fn heartbeat_timeout(&self) -> Duration {
        Duration::from_millis(self.heartbeat_timeout_ms)
    }

    pub fn command_timeout(&self) -> Duration {
        Duration::from_millis(self.command_timeout_ms)
    }

    pub fn hand_back_timeout(&self) -> Duration {
        Duration::from_millis(self.hand_back_timeout_ms)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_valid_and_do_not_arm_or_engage() {
        let config = FlightConfig::default();
        config.validate_at("flight").unwrap();
        assert!(!config.allow_arm && !config.allow_offboard);
    }

    #[test]
    fn parses_toml_and_fills_defaults() {
        let config: FlightConfig = toml::from_str(
            r#"
            connection = "udpin:0.0.0.0:14540"
            setpoint_rate_hz = 30
            [telemetry]
            odometry_hz = 100
            "#,
        )
        .unwrap();
        assert_eq!(config.setpoint_rate_hz, 30.0);
        assert_eq!(config.telemetry.odometry_hz, 100.0);
        assert_eq!(config.telemetry.extended_sys_state_hz, 5.0);
        assert_eq!(
            config.connection_spec().unwrap(),
            ConnectionSpec::UdpIn {
                address: "0.0.0.0:14540".into()
            }
        );
    }

    #[test]
    fn signing_is_off_unless_its_section_names_a_key_file() {
        let off: FlightConfig = toml::from_str("").unwrap();
        assert_eq!(off.signing, None);
        let on: FlightConfig =
            toml::from_str("[signing]\nkey_file = \"/etc/gazepilot/mavlink.key\"").unwrap();
        let signing = on.signing.as_ref().unwrap();
        assert_eq!(
            signing.key_file,
            PathBuf::from("/etc/gazepilot/mavlink.key")
        );
        assert_eq!(signing.link_id, 1);
        assert!(on.validate_at("flight").is_ok());
        let error = toml::from_str::<FlightConfig>("[signing]\nlink_id = 2").unwrap_err();
        assert!(error.to_string().contains("key_file"), "{error}");
        let empty: FlightConfig = toml::from_str("[signing]\nkey_file = \"\"").unwrap();
        let issues = empty.validate_at("flight").unwrap_err().0;
        assert_eq!(issues[0].key, "flight.signing.key_file");
    }

    #[test]
    fn unknown_keys_are_rejected_with_their_name() {
        let error = toml::from_str::<FlightConfig>("setpoint_hz = 20").unwrap_err();
        assert!(error.to_string().contains("setpoint_hz"), "{error}");
        let error = toml::from_str::<FlightConfig>("[telemetry]\nodom_hz = 5").unwrap_err();
        assert!(error.to_string().contains("odom_hz"), "{error}");
    }

    #[test]
    fn out_of_range_values_name_key_value_and_range() {
        let config = FlightConfig {
            setpoint_rate_hz: 5.0,
            heartbeat_timeout_ms: 100,
            target_system: 0,
            telemetry: TelemetryRates {
                odometry_hz: -1.0,
                ..TelemetryRates::default()
            },
            ..FlightConfig::default()
        };
        let errors = config.validate_at("vehicle.flight").unwrap_err().0;
        let keys: Vec<&str> = errors.iter().map(|e| e.key.as_str()).collect();
        assert_eq!(
            keys,
            [
                "vehicle.flight.target_system",
                "vehicle.flight.setpoint_rate_hz",
                "vehicle.flight.heartbeat_timeout_ms",
                "vehicle.flight.telemetry.odometry_hz",
            ]
        );
        let rate = &errors[1];
        assert_eq!(rate.value, "5");
        assert!(rate.allowed.starts_with("expected 10..=100"), "{rate}");
        assert!(errors[3].to_string().contains("-1"), "{}", errors[3]);
    }

    #[test]
    fn nan_rate_is_rejected() {
        let config = FlightConfig {
            setpoint_rate_hz: f64::NAN,
            ..FlightConfig::default()
        };
        assert_eq!(
            config.validate_at("flight").unwrap_err().0[0].key,
            "flight.setpoint_rate_hz"
        );
    }

    #[test]
    fn arming_without_offboard_is_rejected() {
        let config = FlightConfig {
            allow_arm: true,
            ..FlightConfig::default()
        };
        let errors = config.validate_at("flight").unwrap_err().0;
        assert_eq!(errors[0].key, "flight.allow_arm");
    }

    /// Parses a QGroundControl .params file into (name, value); checks the format and that each
    /// parameter has a comment naming it just above.
    fn px4_params(text: &str) -> Vec<(String, f64)> {
        let mut params = Vec::new();
        let mut comment = String::new();
        for line in text.lines() {
            if let Some(c) = line.strip_prefix('#') {
                comment.push_str(c);
                continue;
            }
            let fields: Vec<&str> = line.split('\t').collect();
            assert_eq!(fields.len(), 5, "not 5 tab-separated fields: {line:?}");
            assert_eq!(fields[..2], ["1", "1"], "{line:?}");
            let name = fields[2];
            let value: f64 = match fields[4] {
                "6" => fields[3].parse::<i32>().map(f64::from).ok(),
                "9" => fields[3].parse::<f32>().map(f64::from).ok(),
                other => panic!("type {other} in {line:?}: expected 6 (int32) or 9 (float)"),
            }
            .unwrap_or_else(|| panic!("bad value in {line:?}"));
            assert!(
                comment.contains(&format!("{name}:")),
                "{name} has no comment explaining it"
            );
            comment.clear();
            params.push((name.to_string(), value));
        }
        params
    }

    #[test]
    fn px4_params_files_match_the_defaults() {
        let mut params = px4_params(include_str!(
            "../../firmware-config/px4/offboard-failsafe.params"
        ));
        params.extend(px4_params(include_str!(
            "../../firmware-config/px4/companion-link-telem2.params"
        )));
        let get = |name: &str| {
            params
                .iter()
                .find(|(n, _)| n == name)
                .map(|&(_, v)| v)
                .unwrap_or_else(|| panic!("{name} missing"))
        };
        let config = FlightConfig::default();
        let ConnectionSpec::Serial { baud, .. } = config.connection_spec().unwrap() else {
            panic!("default connection is not serial");
        };
        assert_eq!(get("SER_TEL2_BAUD"), f64::from(baud));
        assert_eq!(get("MAV_SYS_ID"), f64::from(config.target_system));
        assert_eq!(get("MAV_PROTO_VER"), 2.0, "ODOMETRY needs MAVLink 2");
        // PX4 must tolerate at least 10 missed setpoints before declaring offboard lost.
        assert!(get("COM_OF_LOSS_T") * config.setpoint_rate_hz >= 10.0);
        assert_eq!(
            get("COM_RCL_EXCEPT"),
            0.0,
            "RC loss must trigger its failsafe in offboard"
        );
    }

    #[test]
    fn connection_strings() {
        assert_eq!(
            ConnectionSpec::parse("serial:/dev/ttyTHS1:921600"),
            Ok(ConnectionSpec::Serial {
                path: "/dev/ttyTHS1".into(),
                baud: 921_600
            })
        );
        assert_eq!(
            ConnectionSpec::parse("udpout:127.0.0.1:14580"),
            Ok(ConnectionSpec::UdpOut {
                address: "127.0.0.1:14580".into()
            })
        );
        for bad in [
            "tcpout:127.0.0.1:5760",
            "serial:/dev/ttyUSB0",
            "serial:/dev/ttyUSB0:fast",
            "serial:/dev/ttyUSB0:0",
            "udpin:0.0.0.0:99999",
            "udpin::14540",
            "14540",
        ] {
            assert!(ConnectionSpec::parse(bad).is_err(), "{bad} was accepted");
        }
        let config = FlightConfig {
            connection: "tcp:1.2.3.4:5".into(),
            ..FlightConfig::default()
        };
        let error = &config.validate_at("flight").unwrap_err().0[0];
        assert_eq!(error.key, "flight.connection");
        assert!(error.value.contains("tcp:1.2.3.4:5"));
        assert!(error.allowed.contains("udpin:HOST:PORT"), "{error}");
    }
}
