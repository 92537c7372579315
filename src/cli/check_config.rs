//! `gazepilot check-config FILE`: parses and validates a config without touching any device.
//!
//! Exit codes: 0 valid, 1 unreadable, not TOML, or with problems: every unknown key, wrong type
//! and out-of-range value is listed at once.
use std::path::PathBuf;

use clap::Args;
use gazepilot::config::{self, Config};
use gazepilot::sim::runner::SimConfig;

#[derive(Args)]
pub struct CheckConfigArgs {
    /// The TOML config to check (the file `gazepilot run --config` would use, or a
    /// `gazepilot sim --config` one: those have a `[sim]` table). Every problem is listed with
    /// its key path, its value and what is allowed.
    pub file: PathBuf,
}

pub fn run(args: CheckConfigArgs) -> anyhow::Result<()> {
    let text = config::read(&args.file)?;
    let file = args.file.display();
    // A syntax error is reported by `from_toml` below, whichever the format.
    let is_sim = text
        .parse::<toml::Table>()
        .is_ok_and(|table| table.contains_key("sim"));
    if is_sim {
        let sim: SimConfig = config::from_toml(&text, &args.file)?;
        println!(
            "{file}: valid sim config (world {}, {} s)",
            sim.sim.world, sim.sim.seconds
        );
        return Ok(());
    }
    let config: Config = config::from_toml(&text, &args.file)?;
    println!(
        "{file}: valid (camera {}, flight {}, gimbal {}, attention {})",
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
