//! `gazepilot record`: writes the configured camera's frames in the replay layout.
use std::ops::ControlFlow;
use std::path::PathBuf;
use std::time::Duration;

use clap::Args;
use gazepilot::camera::record;
use gazepilot::config::Config;

#[derive(Args)]
pub struct RecordArgs {
    /// The config whose `[camera]` table names the source (the D455 in flight.toml).
    #[arg(
        long,
        short,
        value_name = "FILE",
        default_value = gazepilot::config::DEFAULT_CONFIG_PATH
    )]
    pub config: PathBuf,
    /// The new recording directory (camera.json, frames.jsonl, rgb/, depth/); replay it with
    /// `[camera] source = "replay"` and `[camera.replay] dir = ...`.
    #[arg(long, short, value_name = "DIR")]
    pub out: PathBuf,
    /// Stop after this many frames.
    #[arg(long, value_name = "N")]
    pub frames: Option<u64>,
    /// Stop after this many seconds of recorded time.
    #[arg(long, value_name = "S")]
    pub seconds: Option<f64>,
}

pub fn run(args: RecordArgs) -> anyhow::Result<()> {
    let config = Config::load(&args.config)?;
    let mut camera = super::open_camera(&config)?;
    let limit = args.seconds.map(Duration::from_secs_f64);
    let summary = record(
        camera.as_mut(),
        &args.out,
        args.frames,
        |progress| match limit {
            Some(limit) if Duration::from_nanos(progress.recorded_ns) >= limit => {
                ControlFlow::Break(())
            }
            _ => ControlFlow::Continue(()),
        },
    )?;
    println!(
        "{}: {} frames, {:.2} s{}",
        summary.dir.display(),
        summary.frames,
        summary.duration_ns as f64 / 1e9,
        if summary.end_of_stream {
            " (source ended)"
        } else {
            ""
        }
    );
    Ok(())
}
