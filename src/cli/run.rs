//! `gazepilot run --config FILE`: the flight runtime, until Ctrl-C, SIGTERM or `--seconds`.
//!
//! A thread failure (a panic anywhere) holds the vehicle (zero velocity, gimbal centred), and
//! the command then stops and exits non-zero after `--hold-on-failure-s`, so systemd restarts
//! it (`Restart=on-failure`). Every stop first hands PX4 back in the `[flight] on_exit` mode
//! (AUTO.LOITER by default; see `flight::link`), so the autopilot sees no offboard loss.
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use clap::Args;
use gazepilot::config::Config;
use gazepilot::gimbal::GimbalConfig;
use gazepilot::pipeline::Runtime;

#[derive(Args)]
pub struct RunArgs {
    /// The TOML config (see firmware-config/flight.toml; `gazepilot check-config` checks one).
    #[arg(
        long,
        short,
        value_name = "FILE",
        default_value = gazepilot::config::DEFAULT_CONFIG_PATH
    )]
    pub config: PathBuf,
    /// Drive the servos on this serial port (adds a default `[gimbal]` if the config has none).
    #[arg(long, value_name = "PORT")]
    pub gimbal_port: Option<PathBuf>,
    /// Write the JSON-lines flight log here (overrides `[log] flight_log`).
    #[arg(long, value_name = "FILE")]
    pub flight_log: Option<PathBuf>,
    /// Record the flight as MCAP here (overrides `[log] recording`; an existing file is kept).
    #[arg(long, value_name = "FILE")]
    pub record: Option<PathBuf>,
    /// Stop after this many seconds (default: run until Ctrl-C or SIGTERM).
    #[arg(long, value_name = "S")]
    pub seconds: Option<f64>,
    /// After a thread failure, keep streaming hold setpoints this long before exiting non-zero.
    #[arg(long, value_name = "S", default_value_t = 2.0)]
    pub hold_on_failure_s: f64,
    /// Print the summary at exit as JSON instead of text.
    #[arg(long)]
    pub json: bool,
}

/// Sets the returned flag on SIGINT or SIGTERM.
fn install_stop_handler() -> &'static AtomicBool {
    static STOP: AtomicBool = AtomicBool::new(false);
    extern "C" fn on_signal(_: libc::c_int) {
        STOP.store(true, Ordering::SeqCst);
    }
    for signal in [libc::SIGINT, libc::SIGTERM] {
        // SAFETY: the handler only stores to an atomic, which is async-signal-safe.
        unsafe {
            libc::signal(
                signal,
                on_signal as extern "C" fn(libc::c_int) as libc::sighandler_t,
            )
        };
    }
    &STOP
}

pub fn run(args: RunArgs) -> anyhow::Result<()> {
    let mut config = Config::load(&args.config)?;
    if let Some(port) = args.gimbal_port {
        match &mut config.gimbal {
            Some(gimbal) => gimbal.port = port,
            None => config.gimbal = Some(GimbalConfig::with_port(port)),
        }
    }
    if let Some(path) = args.record {
        config.log.recording = Some(path);
    }
    if let Some(path) = args.flight_log {
        config.log.flight_log = Some(path);
    }
    let camera = super::open_camera(&config)?;
    let stop = install_stop_handler();
    let runtime = Runtime::start(config, camera)?;
    let started = gazepilot::time::Stopwatch::start();
    let mut failed_at = None;
    loop {
        std::thread::sleep(Duration::from_millis(100));
        if stop.load(Ordering::SeqCst) {
            tracing::info!("stop requested");
            break;
        }
        if args
            .seconds
            .is_some_and(|s| started.elapsed().as_secs_f64() >= s)
        {
            break;
        }
        if runtime.failure().is_some() {
            let at = *failed_at.get_or_insert_with(gazepilot::time::Stopwatch::start);
            if at.elapsed().as_secs_f64() >= args.hold_on_failure_s {
                break;
            }
        }
    }
    let summary = runtime.stop();
    if args.json {
        println!("{}", serde_json::to_string(&summary)?);
    } else {
        print!("{}", summary.to_text());
    }
    if let Some(error) = summary.errors.first() {
        anyhow::bail!("the pipeline failed: {error}");
    }
    Ok(())
}
