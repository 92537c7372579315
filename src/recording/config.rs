//! The recording keys of the `[log]` table.
//!
//! ```toml
//! [log]
//! recording = "/var/log/gazepilot/flight.mcap"  # absent = no recording; an existing file is
//!                                                # kept and the next is flight-1.mcap, ...
//!
//! [log.rates]        # messages per second on each viewing topic; 0 = every one
//! occupancy_hz = 2.0
//!
//! [log.foxglove]     # live view; absent = off
//! listen = "0.0.0.0:8765"
//! ```

use std::net::SocketAddr;
use std::path::PathBuf;

use serde::{Deserialize, Serialize};

use crate::bus::{Checker, Validate};

/// How often each viewing topic is written. Frames, the heatmap, the scanpath, the setpoints,
/// the gimbal goals, the failsafe events and the ticks default to every message: replay needs
/// the frames and the ticks the core stepped on, and the rest is small.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TopicRates {
    /// Colour and depth of the frames the core stepped on (at most the policy rate).
    pub frames_hz: f64,
    /// The heatmap and the scanpath.
    pub attention_hz: f64,
    pub occupancy_hz: f64,
    pub transforms_hz: f64,
    pub telemetry_hz: f64,
    pub gimbal_feedback_hz: f64,
}

impl Default for TopicRates {
    fn default() -> Self {
        Self {
            frames_hz: 0.0,
            attention_hz: 0.0,
            occupancy_hz: 2.0,
            transforms_hz: 20.0,
            telemetry_hz: 20.0,
            gimbal_feedback_hz: 20.0,
        }
    }
}

impl TopicRates {
    fn named(&self) -> [(&'static str, f64); 6] {
        [
            ("frames_hz", self.frames_hz),
            ("attention_hz", self.attention_hz),
            ("occupancy_hz", self.occupancy_hz),
            ("transforms_hz", self.transforms_hz),
            ("telemetry_hz", self.telemetry_hz),
            ("gimbal_feedback_hz", self.gimbal_feedback_hz),
        ]
    }
}

/// `[log.foxglove]`: the live view.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FoxgloveConfig {
    /// `host:port` of the Foxglove WebSocket server; absent = no live view.
    pub listen: Option<String>,
}

impl FoxgloveConfig {
    /// The address to listen on, when one is set and valid.
    pub fn address(&self) -> Option<SocketAddr> {
        self.listen.as_deref().and_then(|a| a.parse().ok())
    }
}

/// Where the recorder writes and serves, and how often each topic.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct RecordingConfig {
    /// The MCAP file; `None`: live view only.
    pub path: Option<PathBuf>,
    /// Replace an existing file (the simulator's outputs) instead of numbering the new one.
    pub overwrite: bool,
    pub rates: TopicRates,
    pub foxglove: FoxgloveConfig,
}

impl RecordingConfig {
    /// Anything to record or serve at all.
    pub fn is_on(&self) -> bool {
        self.path.is_some() || self.foxglove.listen.is_some()
    }
}

impl Validate for TopicRates {
    fn check(&self, check: &mut Checker<'_>) {
        for (key, hz) in self.named() {
            check.expect(
                hz.is_finite() && (0.0..=1000.0).contains(&hz),
                key,
                hz,
                "messages per second in 0..=1000 (0 = every one)",
            );
        }
    }
}

impl Validate for FoxgloveConfig {
    fn check(&self, check: &mut Checker<'_>) {
        if let Some(listen) = &self.listen {
            check.expect(
                listen.parse::<SocketAddr>().is_ok(),
                "listen",
                format!("{listen:?}"),
                "host:port with a numeric host, e.g. \"127.0.0.1:8765\" or \"0.0.0.0:8765\"",
            );
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bad_rates_and_addresses_are_named() {
        let rates = TopicRates {
            occupancy_hz: -1.0,
            telemetry_hz: f64::NAN,
            ..TopicRates::default()
        };
        let issues = rates.validate_at("log.rates").unwrap_err().0;
        let keys: Vec<&str> = issues.iter().map(|i| i.key.as_str()).collect();
        assert_eq!(keys, ["log.rates.occupancy_hz", "log.rates.telemetry_hz"]);
        assert!(TopicRates::default().validate_at("log.rates").is_ok());

        let live = FoxgloveConfig {
            listen: Some("localhost:8765".into()),
        };
        let issue = &live.validate_at("log.foxglove").unwrap_err().0[0];
        assert_eq!(issue.key, "log.foxglove.listen");
        assert!(issue.allowed.contains("127.0.0.1:8765"), "{issue}");
        let good = FoxgloveConfig {
            listen: Some("127.0.0.1:0".into()),
        };
        assert_eq!(good.address().unwrap().port(), 0);
    }
}
