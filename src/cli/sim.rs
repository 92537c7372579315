//! `gazepilot sim`: the runtime's flight code path against the built-in simulator.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use clap::Args;
use gazepilot::policy::{CameraMode, PolicyKind};
use gazepilot::recording::RecordingSummary;
use gazepilot::sim::runner::{self, Executor, RunOptions, SimConfig};
use gazepilot::sim::sweep::{self, ComparedPair};
use gazepilot::sim::{World, LAYOUTS};

#[derive(Debug, Args)]
pub struct SimArgs {
    /// Sim config (TOML); default: the embedded firmware-config/sim.toml.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// World layout: corridor, office, warehouse or hall, or random (a procedural room of the kind the
    /// learned policy trains in; the seed draws it) (default: the config's).
    #[arg(long)]
    pub world: Option<String>,
    /// Camera mode (default: the config's policy.camera_mode).
    #[arg(long, value_enum)]
    pub camera: Option<CameraMode>,
    /// Which policy flies: reactive, or learned (models/policy, with the reactive one as its
    /// fallback) (default: the config's policy.kind).
    #[arg(long, value_enum)]
    pub policy: Option<PolicyKind>,
    /// Sim seconds after engagement before giving up on the goal.
    #[arg(long)]
    pub seconds: Option<f64>,
    /// Write the top-down map, a strip of frames, the summary JSON, the flight log and the MCAP
    /// recording (DIR/flight.mcap; with --compare flight-static.mcap and flight-active.mcap; not
    /// with --patrol) into DIR.
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// Print the summary as one JSON object instead of text.
    #[arg(long)]
    pub json: bool,
    /// Write the MCAP recording (Foxglove, `gazepilot replay`) of the runtime's side to FILE
    /// instead of into --out.
    #[arg(long, value_name = "FILE", conflicts_with = "compare")]
    pub record: Option<PathBuf>,
    /// Fly back and forth between the start and the goal until `--seconds` are up (a soak).
    #[arg(long, conflicts_with = "compare")]
    pub patrol: bool,
    /// Serve the recording's channels live over the Foxglove WebSocket protocol, e.g.
    /// 127.0.0.1:8765.
    #[arg(long, value_name = "HOST:PORT", conflicts_with = "compare")]
    pub live: Option<String>,
    /// Fly the static and then the active camera on the same world and seed, side by side.
    #[arg(long)]
    pub compare: bool,
    /// lock-step or sil (default: the config's sim.executor).
    #[arg(long, value_enum)]
    pub executor: Option<Executor>,
    /// World and noise seed (default: the config's).
    #[arg(long)]
    pub seed: Option<u64>,
    /// With --compare: fly every one of these seeds (comma-separated, e.g. 1,2,3) and print
    /// one table with the median ratios.
    #[arg(
        long,
        value_name = "LIST",
        requires = "compare",
        conflicts_with = "seed"
    )]
    pub seeds: Option<String>,
    /// With --compare: fly every one of these worlds (comma-separated, or "all").
    #[arg(
        long,
        value_name = "LIST",
        requires = "compare",
        conflicts_with = "world"
    )]
    pub worlds: Option<String>,
}

pub fn run(args: SimArgs) -> Result<()> {
    let mut config = match &args.config {
        Some(path) => {
            let text = std::fs::read_to_string(path)
                .with_context(|| format!("reading sim config {}", path.display()))?;
            SimConfig::from_toml(&text, &path.display().to_string())?
        }
        None => SimConfig::default_config()?,
    };
    if let Some(kind) = args.policy {
        config.policy.kind = kind;
    }
    let mut options = RunOptions {
        world: args.world.clone(),
        camera: args.camera,
        seconds: args.seconds,
        seed: args.seed,
        executor: args.executor,
        out_dir: args.out.clone(),
        progress: !args.json,
        record: recording_path(&args),
        live: args.live.clone(),
        patrol: args.patrol,
    };
    if args.compare && (args.seeds.is_some() || args.worlds.is_some()) {
        return sweep(&config, options, &args);
    }
    if args.compare {
        let pair = fly_pair(&config, &mut options)?;
        if args.json {
            println!(
                "{}",
                serde_json::json!({ "static": pair.stat, "active": pair.active })
            );
        } else {
            for summary in [&pair.stat, &pair.active] {
                print_summary(summary);
                println!();
            }
            print!("{}", runner::format_comparison(&pair.stat, &pair.active));
        }
    } else {
        let summary = runner::fly(&config, &options)?;
        if args.json {
            println!("{}", serde_json::to_string(&summary)?);
        } else {
            print_summary(&summary);
        }
        if let Some(soak) = summary.soak.as_ref().filter(|s| !s.passed()) {
            anyhow::bail!("the soak failed: {}", soak.failures.join("; "));
        }
    }
    Ok(())
}

/// `--compare` over `--worlds` x `--seeds`: every pair, then the medians.
fn sweep(config: &SimConfig, mut options: RunOptions, args: &SimArgs) -> Result<()> {
    let worlds = match args.worlds.as_deref() {
        None => vec![config.sim.world.clone()],
        Some("all") => LAYOUTS.iter().map(|w| w.to_string()).collect(),
        Some(list) => sweep::parse_list(list, "--worlds").map_err(anyhow::Error::msg)?,
    };
    // Checked before the first flight, so a typo at the end of the list costs no flights.
    for world in &worlds {
        World::check_layout(world).context("--worlds")?;
    }
    let seeds: Vec<u64> = match args.seeds.as_deref() {
        None => vec![config.sim.seed],
        Some(list) => sweep::parse_list(list, "--seeds")
            .map_err(anyhow::Error::msg)?
            .iter()
            .map(|s| {
                s.parse::<u64>().map_err(|_| {
                    anyhow::anyhow!("--seeds: {s:?} is not a seed (expected 0, 1, 2, ...)")
                })
            })
            .collect::<Result<_>>()?,
    };
    let out_root = options.out_dir.take();
    let mut pairs = Vec::new();
    for world in &worlds {
        for &seed in &seeds {
            options.world = Some(world.clone());
            options.seed = Some(seed);
            options.out_dir = out_root.as_ref().map(|d| d.join(format!("{world}-{seed}")));
            if !args.json {
                eprintln!(
                    "[{}/{}] {world} seed {seed}",
                    pairs.len() + 1,
                    worlds.len() * seeds.len()
                );
            }
            pairs.push(fly_pair(config, &mut options)?);
        }
    }
    if args.json {
        println!("{}", serde_json::to_string(&pairs)?);
    } else {
        print!("{}", sweep::format_sweep(&pairs));
        if let Some(dir) = &out_root {
            println!(
                "recordings: {}/WORLD-SEED/flight-static.mcap and flight-active.mcap; \
                 {OPEN_IN_FOXGLOVE}",
                dir.display()
            );
        }
    }
    Ok(())
}

/// The static and then the active camera on the world and seed of `options`.
fn fly_pair(config: &SimConfig, options: &mut RunOptions) -> Result<ComparedPair> {
    let mut fly = |camera| {
        options.camera = Some(camera);
        // Both flights share the out folder, so their recordings are named by camera, as the
        // maps and summaries beside them are.
        options.record = (options.out_dir.as_deref()).map(|dir| compared_recording(dir, camera));
        runner::fly(config, options)
    };
    let stat = fly(CameraMode::Static)?;
    let active = fly(CameraMode::Active)?;
    Ok(ComparedPair {
        world: active.world.clone(),
        seed: active.seed,
        stat,
        active,
    })
}

/// How to look at a recording; printed under the summary so a first `sim --out` says it.
const OPEN_IN_FOXGLOVE: &str = "in Foxglove: Open local file, then import the layout \
     firmware-config/foxglove-layout.json (Layouts, Import from file)";

/// A flight's recording: `--record FILE`, else DIR/flight.mcap for `--out DIR`, so that the
/// first `sim --out` leaves a file to open. A patrol records only when asked: it is a soak of up
/// to an hour (about 50 MB a minute), and its memory verdict should judge the flight, not a
/// growing file. `--compare` names one per camera as it flies them ([`compared_recording`]).
fn recording_path(args: &SimArgs) -> Option<PathBuf> {
    if args.record.is_some() {
        return args.record.clone();
    }
    let dir = args.out.as_deref();
    dir.filter(|_| !args.patrol && !args.compare)
        .map(|dir| dir.join("flight.mcap"))
}

/// One camera's recording of a `--compare` pair in their shared out folder.
fn compared_recording(dir: &Path, camera: CameraMode) -> PathBuf {
    // The runner names the maps and summaries by the same lower-case camera tag.
    let tag = format!("{camera:?}").to_lowercase();
    dir.join(format!("flight-{tag}.mcap"))
}

/// The summary and, when the flight was recorded, where the file is and how to open it.
fn print_summary(summary: &runner::SimSummary) {
    println!("{}", runner::format_summary(summary));
    let Some(RecordingSummary {
        path: Some(path),
        messages,
        dropped,
        bytes,
        ..
    }) = &summary.recording
    else {
        return;
    };
    let dropped = match dropped {
        0 => String::new(),
        n => format!(", {n} entries dropped"),
    };
    println!(
        "recording: {} ({} messages, {:.1} MB{dropped})\n  {OPEN_IN_FOXGLOVE}; \
         `gazepilot replay {}` runs it through the flight core again",
        path.display(),
        messages.values().sum::<u64>(),
        *bytes as f64 / 1e6,
        path.display(),
    );
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    #[derive(Parser)]
    struct Cli {
        #[command(flatten)]
        sim: SimArgs,
    }

    fn recording(args: &[&str]) -> Option<PathBuf> {
        let args = Cli::try_parse_from(std::iter::once("sim").chain(args.iter().copied()))
            .expect("the arguments parse")
            .sim;
        recording_path(&args)
    }

    #[test]
    fn out_records_into_the_folder_unless_record_names_a_file() {
        let out = Some(PathBuf::from("out/sim/flight.mcap"));
        assert_eq!(recording(&["--out", "out/sim"]), out);
        assert_eq!(
            recording(&["--out", "out/sim", "--live", "127.0.0.1:0"]),
            out
        );
        assert_eq!(
            recording(&["--out", "out/sim", "--record", "elsewhere.mcap"]),
            Some("elsewhere.mcap".into())
        );
        assert_eq!(recording(&[]), None);
        assert_eq!(recording(&["--out", "out/sim", "--patrol"]), None);
        // --compare names one per camera as it flies them.
        assert_eq!(recording(&["--out", "out/sim", "--compare"]), None);
        assert_eq!(
            compared_recording(Path::new("out/sim"), CameraMode::Static),
            Path::new("out/sim/flight-static.mcap")
        );
        assert_eq!(
            compared_recording(Path::new("out/sim"), CameraMode::Active),
            Path::new("out/sim/flight-active.mcap")
        );
    }
}
