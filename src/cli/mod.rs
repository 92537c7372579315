//! Subcommand implementations; each turns arguments into library calls.
pub mod check_config;
pub mod eval;
pub mod latency;
pub mod metrics;
pub mod predict;
pub mod record;
pub mod replay;
pub mod run;
pub mod sim;

use std::sync::Arc;

use anyhow::Context;
use gazepilot::camera::{open_source, CameraSource, MonotonicClock};
use gazepilot::config::Config;

/// The config's camera on the monotonic clock, as `run` and `record` open it.
fn open_camera(config: &Config) -> anyhow::Result<Box<dyn CameraSource>> {
    open_source(
        &config.camera,
        Some(config.perception.camera),
        Arc::new(MonotonicClock::new()),
    )
    .context("cannot open the camera")
}
