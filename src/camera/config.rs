//! The `[camera]` config table and the one place that turns it into a source.
//!
//! ```toml
//! [camera]
//! source = "v4l2"             # "v4l2" | "replay" | "sim"
//!
//! [camera.v4l2]
//! colour_device = "/dev/video4"
//! depth_device = "/dev/video0"
//! colour_width = 1280
//! colour_height = 720
//! depth_width = 848
//! depth_height = 480
//! fps = 30
//! depth_unit_mm = 1.0
//! timeout_ms = 1000
//!
//! [camera.replay]
//! dir = "recordings/hall"
//! loop = false
//! pacing = "real_time"        # "real_time" | "lock_step"
//! ```
//!
//! Intrinsics and the depth-to-colour extrinsics are not repeated here: they live in the
//! perception table ([`crate::perception::CameraModelConfig`]) and a replay carries its own in
//! `camera.json`.

use std::path::PathBuf;
use std::sync::Arc;

use serde::{Deserialize, Serialize};

use super::replay::{ReplayOptions, ReplaySource};
use super::v4l2::V4l2Source;
use super::{CameraError, CameraSource, Clock};
use crate::bus::{Checker, Validate};
use crate::perception::CameraModelConfig;

/// Largest image side accepted (far above any D455 mode, low enough to catch typos).
const MAX_SIDE: u32 = 8192;
/// Highest frame rate accepted (the D455 tops out at 90 Hz depth).
const MAX_FPS: u32 = 300;

/// Where frames come from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SourceKind {
    /// The D455 over V4L2 (`[camera.v4l2]`).
    #[default]
    V4l2,
    /// Frames recorded by `gazepilot record` (`[camera.replay]`).
    Replay,
    /// The simulator's renderer; only `gazepilot sim` provides it.
    Sim,
}

impl SourceKind {
    pub fn name(self) -> &'static str {
        match self {
            Self::V4l2 => "v4l2",
            Self::Replay => "replay",
            Self::Sim => "sim",
        }
    }
}

/// How a replay is timed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Pacing {
    /// Frames come out when their recorded time is due on the clock, as from the live camera;
    /// frames that are more than a frame period late are skipped (a gap in `seq`), as a live
    /// camera drops them.
    #[default]
    RealTime,
    /// Every frame, as fast as the consumer asks, stamped with its recorded time: deterministic.
    LockStep,
}

/// The `[camera]` table.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CameraConfig {
    pub source: SourceKind,
    pub v4l2: V4l2Config,
    pub replay: ReplayConfig,
}

/// The `[camera.v4l2]` table: the D455's two nodes and the modes to ask them for.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct V4l2Config {
    /// The node that offers YUYV (the colour camera).
    pub colour_device: PathBuf,
    /// The node that offers Z16 (the depth stream).
    pub depth_device: PathBuf,
    pub colour_width: u32,
    pub colour_height: u32,
    pub depth_width: u32,
    pub depth_height: u32,
    /// Frame rate for both streams.
    pub fps: u32,
    /// Size of one Z16 step in millimetres (1.0 = the D455's default depth units of 0.001 m).
    pub depth_unit_mm: f32,
    /// A frame not arriving within this long is an error (the supervisor's stale-camera
    /// failsafe reacts first; this only unblocks the camera thread).
    pub timeout_ms: u64,
}

impl Default for V4l2Config {
    fn default() -> Self {
        Self {
            colour_device: PathBuf::from("/dev/video4"),
            depth_device: PathBuf::from("/dev/video0"),
            colour_width: 1280,
            colour_height: 720,
            depth_width: 848,
            depth_height: 480,
            fps: 30,
            depth_unit_mm: 1.0,
            timeout_ms: 1000,
        }
    }
}

/// The `[camera.replay]` table.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ReplayConfig {
    /// A directory written by `gazepilot record`.
    pub dir: PathBuf,
    /// Start again from the first frame at the end (stamps and `seq` keep increasing).
    #[serde(rename = "loop")]
    pub looping: bool,
    pub pacing: Pacing,
}

impl Validate for V4l2Config {
    fn check(&self, check: &mut Checker<'_>) {
        for (key, path) in [
            ("colour_device", &self.colour_device),
            ("depth_device", &self.depth_device),
        ] {
            let named = !path.as_os_str().is_empty();
            check.expect(named, key, "\"\"", "a V4L2 device path such as /dev/video0");
        }
        check.expect(
            self.colour_device != self.depth_device,
            "depth_device",
            format!("{:?}", self.depth_device.display().to_string()),
            "a different node from colour_device (the D455 streams colour and depth on separate nodes)",
        );
        if check.range("colour_width", self.colour_width, 1, MAX_SIDE) {
            check.expect(
                self.colour_width.is_multiple_of(2),
                "colour_width",
                self.colour_width,
                "an even width (YUYV packs two pixels in four bytes)",
            );
        }
        check.range("colour_height", self.colour_height, 1, MAX_SIDE);
        check.range("depth_width", self.depth_width, 1, MAX_SIDE);
        check.range("depth_height", self.depth_height, 1, MAX_SIDE);
        check.positive("depth_unit_mm", self.depth_unit_mm, 100.0);
        if check.range("fps", self.fps, 1, MAX_FPS) {
            let frame_ms = 1000 / u64::from(self.fps);
            check.expect(
                (frame_ms..=60_000).contains(&self.timeout_ms),
                "timeout_ms",
                self.timeout_ms,
                format!("an integer in [{frame_ms}, 60000] (at least one frame period)"),
            );
        }
    }
}

impl ReplayConfig {
    pub fn options(&self) -> ReplayOptions {
        ReplayOptions {
            looping: self.looping,
            pacing: self.pacing,
        }
    }
}

impl Validate for CameraConfig {
    /// Keys relative to the table (`v4l2.fps`, `replay.dir`). Only the chosen source's table is
    /// checked, so a config may keep an unused table half-filled.
    fn check(&self, check: &mut Checker<'_>) {
        match self.source {
            SourceKind::V4l2 => check.table("v4l2", &self.v4l2),
            SourceKind::Replay => {
                check.expect(
                    !self.replay.dir.as_os_str().is_empty(),
                    "replay.dir",
                    "\"\"",
                    "the directory of a recording (written by `gazepilot record`) when source = \"replay\"",
                );
            }
            SourceKind::Sim => {}
        }
    }
}

/// Opens the configured source. `model` (the perception table's intrinsics) is recorded with a
/// live source's frames; a replay brings its own. `sim` is refused: the simulator builds that
/// source itself (`gazepilot sim`).
pub fn open_source(
    config: &CameraConfig,
    model: Option<CameraModelConfig>,
    clock: Arc<dyn Clock>,
) -> Result<Box<dyn CameraSource>, CameraError> {
    config.validate()?;
    match config.source {
        SourceKind::V4l2 => Ok(Box::new(V4l2Source::open(
            &config.v4l2,
            model,
            clock,
        )?)),
        SourceKind::Replay => Ok(Box::new(ReplaySource::open(
            &config.replay.dir,
            config.replay.options(),
            clock,
        )?)),
        SourceKind::Sim => Err(CameraError::Unsupported(
            "camera source \"sim\" is provided by `gazepilot sim`, which renders the frames itself; use \"v4l2\" or \"replay\" with `gazepilot run`".to_string(),
        )),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(text: &str) -> CameraConfig {
        toml::from_str(text).unwrap()
    }

    #[test]
    fn defaults_are_a_valid_d455_setup_and_round_trip() {
        let config = CameraConfig::default();
        config.validate().unwrap();
        assert_eq!(config.source, SourceKind::V4l2);
        let text = toml::to_string(&config).unwrap();
        assert_eq!(toml::from_str::<CameraConfig>(&text).unwrap(), config);
    }

    #[test]
    fn replay_table_reads_loop_and_pacing() {
        let config = parse(
            "source = \"replay\"\n[replay]\ndir = \"rec\"\nloop = true\npacing = \"lock_step\"\n",
        );
        config.validate().unwrap();
        assert!(config.replay.looping);
        assert_eq!(config.replay.pacing, Pacing::LockStep);
        assert_eq!(config.replay.dir, PathBuf::from("rec"));
    }

    #[test]
    fn unknown_keys_and_sources_are_rejected_by_name() {
        let err = toml::from_str::<CameraConfig>("[v4l2]\nfsp = 30\n").unwrap_err();
        assert!(err.to_string().contains("fsp"), "{err}");
        let err = toml::from_str::<CameraConfig>("source = \"usb\"\n").unwrap_err();
        let message = err.to_string();
        assert!(
            message.contains("usb") && message.contains("replay"),
            "{message}"
        );
    }

    #[test]
    fn out_of_range_values_name_key_value_and_allowed() {
        let err = parse("[v4l2]\nfps = 0\n").validate().unwrap_err();
        assert_eq!(
            (err[0].key.as_str(), err[0].value.as_str()),
            ("v4l2.fps", "0")
        );
        assert!(err[0].allowed.contains("[1, 300]"), "{err}");

        let err = parse("[v4l2]\ncolour_width = 641\n")
            .validate()
            .unwrap_err();
        assert_eq!(err[0].key, "v4l2.colour_width");
        assert!(err[0].allowed.contains("even"), "{err}");

        let err = parse("[v4l2]\ndepth_unit_mm = -1.0\n")
            .validate()
            .unwrap_err();
        assert_eq!(err[0].key, "v4l2.depth_unit_mm");

        let err = parse("[v4l2]\ndepth_device = \"/dev/video4\"\n")
            .validate()
            .unwrap_err();
        assert_eq!(err[0].key, "v4l2.depth_device");

        let err = parse("[v4l2]\nfps = 30\ntimeout_ms = 10\n")
            .validate()
            .unwrap_err();
        assert_eq!(err[0].key, "v4l2.timeout_ms");
        assert!(err[0].allowed.contains("[33, 60000]"), "{err}");
    }

    #[test]
    fn replay_needs_a_directory_only_when_chosen() {
        let err = parse("source = \"replay\"\n").validate().unwrap_err();
        assert_eq!(err[0].key, "replay.dir");
        // An unused bad v4l2 table does not block a replay.
        parse("source = \"replay\"\n[replay]\ndir = \"x\"\n[v4l2]\nfps = 0\n")
            .validate()
            .unwrap();
    }

    /// The error `open_source` gives for a config, as text.
    fn open_error(toml: &str) -> String {
        open_source(
            &parse(toml),
            None,
            Arc::new(crate::camera::MonotonicClock::new()),
        )
        .err()
        .expect("the source does not open")
        .to_string()
    }

    #[test]
    fn sim_is_refused_by_open_source_with_a_pointer_to_gazepilot_sim() {
        let err = open_error("source = \"sim\"\n");
        assert!(err.contains("gazepilot sim"), "{err}");
    }

    #[test]
    fn open_source_reports_a_missing_replay_directory() {
        let err = open_error("source = \"replay\"\n[replay]\ndir = \"/nonexistent/rec\"\n");
        assert!(err.contains("/nonexistent/rec"), "{err}");
    }
}
