//! `gazepilot replay FILE.mcap`: a recorded flight through the flight core (and GazeLNN) again.
//!
//! Exits 0 when the replayed commands equal the recorded ones bit for bit, 1 when they differ
//! (the first difference is printed), so a script can tell a changed build at once.

use std::path::PathBuf;
use std::time::Duration;

use anyhow::{Context, Result};
use clap::Args;
use gazepilot::policy::CameraMode;
use gazepilot::recording::{self, ReplayOptions, ReplayReport};

#[derive(Debug, Args)]
pub struct ReplayArgs {
    /// A recording from `gazepilot run --record` or `gazepilot sim --record`.
    pub recording: PathBuf,
    /// Stop after this many seconds of the recording.
    #[arg(long, value_name = "S")]
    pub until: Option<f64>,
    /// Fly this camera policy instead of the recorded one.
    #[arg(long, value_enum)]
    pub policy: Option<CameraMode>,
    /// Use the GazeLNN graphs in DIR instead of the recorded config's model.
    #[arg(long, value_name = "DIR")]
    pub model: Option<PathBuf>,
    /// Write the replayed commands here (JSON lines).
    #[arg(long, value_name = "FILE")]
    pub commands: Option<PathBuf>,
    /// Print the report as one JSON object.
    #[arg(long)]
    pub json: bool,
}

pub fn run(args: ReplayArgs) -> Result<()> {
    let until = match args.until {
        Some(s) if !(s.is_finite() && s >= 0.0) => {
            anyhow::bail!("--until {s}: expected seconds of the recording, 0 or more")
        }
        Some(s) => Some(Duration::from_secs_f64(s)),
        None => None,
    };
    let options = ReplayOptions {
        until,
        camera_mode: args.policy,
        model_dir: args.model,
        commands_out: args.commands,
    };
    let report = recording::replay(&args.recording, &options)
        .with_context(|| format!("replaying {}", args.recording.display()))?;
    if args.json {
        println!("{}", serde_json::to_string(&report)?);
    } else {
        println!("{}", describe(&report));
    }
    if !report.identical() {
        std::process::exit(1);
    }
    Ok(())
}

fn describe(report: &ReplayReport) -> String {
    let mut text = format!(
        "{} ticks, {} commands, {} GazeLNN runs: ",
        report.ticks, report.commands, report.attention_runs
    );
    if let Some(why) = &report.cut_off {
        text += &format!("(the recording is cut off: {why}; what came before it) ");
    }
    if report.identical() {
        text += "identical to the recording, bit for bit";
        return text;
    }
    text += &format!(
        "{} ticks differ, {} scanpaths differ, {} frames missing; largest command difference {:.3e}",
        report.differing_ticks,
        report.attention_differences,
        report.missing_frames,
        report.max_command_delta
    );
    if let Some(d) = &report.first_difference {
        text += &format!(
            "\nfirst difference: tick {} at {:.3} s, {}: recorded {}, replayed {}",
            d.tick, d.t_s, d.field, d.recorded, d.replayed
        );
        if let Some(delta) = d.delta {
            text += &format!(" (delta {delta:+.3e})");
        }
    }
    text
}
