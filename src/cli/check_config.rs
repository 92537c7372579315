//! `gazepilot check-config FILE`: parses and validates a config without touching any device.
//!
//! Exit codes: 0 valid, 1 unreadable, unparsable (unknown key, wrong type) or out of range.
use std::path::PathBuf;

use clap::Args;
use gazepilot::config::Config;

#[derive(Args)]
pub struct CheckConfigArgs {
    /// The TOML config to check (the file `gazepilot run --config` would use). Every
    /// out-of-range value is listed with its key path, its value and what is allowed.
    pub file: PathBuf,
}

pub fn run(args: CheckConfigArgs) -> anyhow::Result<()> {
    let config = Config::load(&args.file)?;
    println!(
        "{}: valid (camera {}, flight {}, gimbal {}, attention {})",
        args.file.display(),
        config.camera.source.name(),
        config.flight.connection,
        config
            .gimbal
            .as_ref()
            .map_or("none".to_string(), |g| g.port.display().to_string()),
        if config.attention.enabled {
            "on"
        } else {
            "off"
        },
    );
    Ok(())
}
