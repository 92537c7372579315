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

/// `err` and its causes joined by ": ", each cause once: many errors (the image crate's, and
/// thiserror ones that put `{source}` in their message) already print their source, which the
/// chain would print again, so a cause whose text was already printed is skipped.
pub fn error_chain(err: &anyhow::Error) -> String {
    let mut text = String::new();
    for cause in err.chain() {
        let message = cause.to_string();
        if message.is_empty() || text.contains(&message) {
            continue;
        }
        if !text.is_empty() {
            text.push_str(": ");
        }
        text.push_str(&message);
    }
    text
}

#[cfg(test)]
mod tests {
    use super::error_chain;

    #[derive(Debug, thiserror::Error)]
    #[error("cannot read model file m.onnx: {source}")]
    struct Echoing {
        source: std::io::Error,
    }

    #[test]
    fn a_cause_already_in_its_parents_message_is_printed_once() {
        let io = || std::io::Error::other("disk on fire");
        // The source in the message and as `source()`, under an anyhow context.
        let err = anyhow::Error::new(Echoing { source: io() }).context("loading GazeLNN");
        assert_eq!(
            error_chain(&err),
            "loading GazeLNN: cannot read model file m.onnx: disk on fire"
        );
        // A plain chain keeps every link.
        let err = anyhow::Error::new(io()).context("b").context("a");
        assert_eq!(error_chain(&err), "a: b: disk on fire");
        // The same message twice in a row (a `#[error("{0}")]` wrapper) is said once.
        let err = anyhow::anyhow!("x: y").context("x: y");
        assert_eq!(error_chain(&err), "x: y");
    }
}
