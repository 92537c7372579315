//! The `gazepilot` command line: parse arguments, call the library, decide the exit code.

use clap::{Parser, Subcommand};

mod cli;

#[derive(Parser)]
#[command(
    name = "gazepilot",
    version,
    long_version = gazepilot::attention::LONG_VERSION,
    about = "Human-like visual attention for a drone"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Predict the 8-fixation scanpath of images; draws PNGs and prints JSON lines.
    Predict(cli::predict::PredictArgs),
    /// Measure GazeLNN's latency on this machine (encoder, one step, a whole frame).
    Latency(cli::latency::LatencyArgs),
    /// Score scanpath pairs (Levenshtein, ScanMatch, Hausdorff, Fréchet, DTW, FastDTW, TDE).
    Metrics(cli::metrics::MetricsArgs),
    /// Evaluate a model or baseline on a dataset split and print the paper's Table I.
    Eval(cli::eval::EvalArgs),
    /// Fly: camera -> GazeLNN -> policy -> PX4 (MAVLink) and the gimbal servos, with failsafes.
    Run(cli::run::RunArgs),
    /// Parse and validate a config file; lists every bad value with its key path.
    CheckConfig(cli::check_config::CheckConfigArgs),
    /// Record the configured camera's frames for replay.
    Record(cli::record::RecordArgs),
    /// Run a recorded flight (MCAP) through the flight core again and compare its commands.
    Replay(cli::replay::ReplayArgs),
    /// Fly the runtime against the built-in simulator (simulated PX4, servos, camera).
    Sim(cli::sim::SimArgs),
}

fn main() -> std::process::ExitCode {
    // Before anything else: code compiled for CPU features this CPU lacks would stop on an
    // illegal instruction instead of saying why.
    if let Err(refusal) = gazepilot::cpu::check() {
        eprintln!("error: {refusal}");
        return std::process::ExitCode::from(2);
    }
    let cli = Cli::parse();
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info")),
        )
        .with_writer(std::io::stderr)
        .init();
    let result = match cli.command {
        Command::Predict(args) => cli::predict::run(args),
        Command::Latency(args) => cli::latency::run(args),
        Command::Metrics(args) => cli::metrics::run(args),
        Command::Eval(args) => cli::eval::run(args),
        Command::Run(args) => cli::run::run(args),
        Command::CheckConfig(args) => cli::check_config::run(args),
        Command::Record(args) => cli::record::run(args),
        Command::Sim(args) => cli::sim::run(args),
        Command::Replay(args) => cli::replay::run(args),
    };
    match result {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(err) => {
            eprintln!("error: {}", cli::error_chain(&err));
            std::process::ExitCode::FAILURE
        }
    }
}
