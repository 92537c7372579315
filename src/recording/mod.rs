//! Flight recordings: an MCAP file that Foxglove opens as it is, the same channels live over
//! the Foxglove WebSocket protocol, and the input of `gazepilot replay`.
//!
//! ```text
//! executor (flight core thread or lock-step loop)
//!   └─ TickRecorder::record(inputs, outputs) ──try_send──> recorder thread ──> MCAP file
//!                                                                  └────────> WebSocket (live)
//! ```
//!
//! The executor hands over plain data and never waits: the channel is bounded and a full one
//! drops the entry and counts it ([`RecordingSummary::dropped`]). Everything else (image
//! encoding, Foxglove messages, per-topic rates) happens on the recorder's own thread.
//!
//! - [`config`]: the `[log] recording`, `[log.rates]` and `[log.foxglove]` keys;
//! - [`tick`]: what one core tick consumed and decided, as recorded ([`TickRecord`]);
//! - [`writer`]: the recorder thread and the Foxglove channels ([`topic`] names them);
//! - [`replay`](mod@replay): a recording's ticks run through the core (and GazeLNN) again.

pub mod config;
pub mod replay;
pub mod tick;
pub mod writer;

pub use config::{FoxgloveConfig, RecordingConfig, TopicRates};
pub use replay::{replay, Difference, ReplayOptions, ReplayReport};
pub use tick::{TickRecord, TickRecorder};
pub use writer::{Recorder, RecorderThread, RecordingSummary};

use std::time::Instant;

use anyhow::Result;

use crate::config::Config;
use crate::perception::CameraModelConfig;

/// A running recording: what the executor records through, and the thread that writes.
pub struct Recording {
    pub ticks: TickRecorder,
    pub thread: RecorderThread,
}

impl Recording {
    /// Starts the recording `config.log` asks for, if any. `zero` is the clock's zero,
    /// `started` the core's creation; `camera_model` the source's own, when it has one.
    pub fn start(
        config: &Config,
        overwrite: bool,
        camera_model: Option<CameraModelConfig>,
        zero: Instant,
        started: Instant,
    ) -> Result<Option<Self>> {
        let mut settings = config.log.recording();
        if !settings.is_on() {
            return Ok(None);
        }
        settings.overwrite = overwrite;
        let meta = writer::RecordingMeta {
            config_json: serde_json::to_string(config)?,
            camera_model_json: camera_model
                .map(|m| serde_json::to_string(&m))
                .transpose()?,
            zero,
            started,
            heatmap_size: config.attention.heatmap_size(),
        };
        let (recorder, thread) = RecorderThread::start(&settings, meta)?;
        Ok(Some(Self {
            ticks: TickRecorder::new(recorder),
            thread,
        }))
    }

    /// A handle for other threads (the flight log's setpoints).
    pub fn recorder(&self) -> Recorder {
        self.ticks.recorder().clone()
    }

    /// Drops this side's handles and waits for the file; other handles must be gone first.
    pub fn finish(self) -> Result<RecordingSummary> {
        drop(self.ticks);
        self.thread.finish()
    }
}

/// The channel names, as Foxglove shows them.
pub mod topic {
    /// Colour frames the core stepped on (PNG, lossless, so replay sees the same pixels).
    pub const COLOUR: &str = "/camera/colour";
    /// Their depth (16UC1, millimetres).
    pub const DEPTH: &str = "/camera/depth";
    /// GazeLNN's fixation heatmap (32FC1, `[attention] heatmap_width x heatmap_height`).
    pub const HEATMAP: &str = "/attention/heatmap";
    /// The predicted scanpath over the colour image.
    pub const SCANPATH: &str = "/attention/scanpath";
    /// Occupied cells of the policy's ego-centric grid (in the `vehicle` frame).
    pub const OCCUPANCY: &str = "/map/occupancy";
    /// `world -> body -> camera`.
    pub const TRANSFORMS: &str = "/tf";
    /// Setpoints as the MAVLink link sent them.
    pub const SETPOINTS: &str = "/flight/setpoint";
    /// PX4's state as the runtime decoded it.
    pub const TELEMETRY: &str = "/flight/telemetry";
    /// Gimbal goals the core commanded.
    pub const GIMBAL_GOAL: &str = "/gimbal/goal";
    /// What the servos reported.
    pub const GIMBAL_FEEDBACK: &str = "/gimbal/feedback";
    /// Failsafe transitions, as log lines.
    pub const FAILSAFE: &str = "/failsafe";
    /// Every core tick's inputs and outputs: what replay runs again.
    pub const TICKS: &str = "/core/tick";

    pub const ALL: [&str; 12] = [
        COLOUR,
        DEPTH,
        HEATMAP,
        SCANPATH,
        OCCUPANCY,
        TRANSFORMS,
        SETPOINTS,
        TELEMETRY,
        GIMBAL_GOAL,
        GIMBAL_FEEDBACK,
        FAILSAFE,
        TICKS,
    ];
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::bus::Validate;

    #[test]
    fn a_recorded_config_reads_back_as_the_same_config() {
        for name in ["flight.toml", "replay.toml"] {
            let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
                .join("firmware-config")
                .join(name);
            let config = Config::load(&path).unwrap();
            let json = serde_json::to_string(&config).unwrap();
            let back: Config = serde_json::from_str(&json).unwrap();
            assert_eq!(serde_json::to_string(&back).unwrap(), json, "{name}");
            assert_eq!(back.gimbal, config.gimbal, "{name}");
            assert_eq!(back.flight, config.flight, "{name}");
        }
    }

    #[test]
    fn recording_keys_parse_and_bad_ones_are_named() {
        let text = "[log]\nrecording = \"flight.mcap\"\n[log.rates]\noccupancy_hz = 5.0\n\
                    [log.foxglove]\nlisten = \"nowhere\"\n";
        let config = Config::parse(text, std::path::Path::new("test.toml")).unwrap();
        assert_eq!(
            config.log.recording(),
            RecordingConfig {
                path: Some("flight.mcap".into()),
                overwrite: false,
                rates: TopicRates {
                    occupancy_hz: 5.0,
                    ..TopicRates::default()
                },
                foxglove: FoxgloveConfig {
                    listen: Some("nowhere".into())
                },
            }
        );
        let issues = config.validate().unwrap_err();
        assert!(
            issues.iter().any(|i| i.key == "log.foxglove.listen"),
            "{issues:?}"
        );
    }
}
