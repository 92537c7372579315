//! `gazepilot latency`: how fast GazeLNN runs on this machine (encoder, step, whole frame).

use anyhow::{Context, Result};
use clap::Args;
use gazepilot::attention::{AttentionConfig, Device, GazeLnn, ModelSource, Precision};
use std::path::PathBuf;

#[derive(Args)]
pub struct LatencyArgs {
    /// Folder with encoder.onnx and step.onnx; the embedded model by default.
    #[arg(long)]
    model: Option<PathBuf>,
    /// Timed repetitions of each measurement (after 3 warm-up runs).
    #[arg(long, default_value_t = 30)]
    runs: usize,
    /// Print one JSON object instead of a table.
    #[arg(long)]
    json: bool,
    /// Also time every node of the optimised plans and print the N slowest (0: all).
    #[arg(long, value_name = "N")]
    profile: Option<usize>,
    /// Threads for the graphs' matrix products (`[attention] threads`).
    #[arg(long, default_value_t = 1, value_name = "N")]
    threads: usize,
    /// Where the graphs run (`[attention] device`): cpu, or cuda in builds with `--features cuda`.
    #[arg(long, value_enum, default_value_t = Device::Cpu, value_name = "DEVICE")]
    device: Device,
    /// The CfC step's arithmetic (`[attention] step_precision`): f32 or f16.
    #[arg(long, value_enum, default_value_t = Precision::F32, value_name = "P")]
    step_precision: Precision,
}

pub fn run(args: LatencyArgs) -> Result<()> {
    anyhow::ensure!(args.runs > 0, "--runs {}: expected at least 1", args.runs);
    let source = args
        .model
        .clone()
        .map_or(ModelSource::Embedded, ModelSource::Dir);
    let config = AttentionConfig {
        threads: args.threads,
        device: args.device,
        step_precision: args.step_precision,
        ..AttentionConfig::default()
    };
    let mut model = GazeLnn::load(&source, config).context("loading GazeLNN")?;
    let frame = image::RgbImage::from_fn(800, 600, |x, y| {
        image::Rgb([(x % 251) as u8, (y % 241) as u8, ((x + y) % 239) as u8])
    });
    let time = |what: &mut dyn FnMut() -> Result<()>| -> Result<f64> {
        for _ in 0..3 {
            what()?;
        }
        let mut ms = Vec::with_capacity(args.runs);
        for _ in 0..args.runs {
            let start = gazepilot::time::Stopwatch::start();
            what()?;
            ms.push(start.elapsed_ms());
        }
        ms.sort_by(f64::total_cmp);
        Ok(ms[ms.len() / 2])
    };
    let full_ms = time(&mut || model.predict(&frame).map(|_| ()).map_err(Into::into))?;
    // The graphs alone (what onnxruntime is compared on): an already-normalised input.
    let (w, h) = (model.meta().input_width, model.meta().input_height);
    let input: Vec<f32> = (0..3 * w * h)
        .map(|i| ((i % 97) as f32 / 48.0) - 1.0)
        .collect();
    let frame_ms = time(&mut || {
        model
            .predict_normalised(&input, w as u32, h as u32)
            .map(|_| ())
            .map_err(Into::into)
    })?;
    let encoder_ms = time(&mut || model.bench_encoder().map(|_| ()).map_err(Into::into))?;
    let step_ms = time(&mut || model.bench_step().map(|_| ()).map_err(Into::into))?;
    if args.json {
        println!(
            "{}",
            serde_json::json!({"runtime": "tract", "encoder_ms": encoder_ms, "step_ms": step_ms, "frame_ms": frame_ms, "frame_with_preprocessing_ms": full_ms, "runs": args.runs, "threads": args.threads, "device": args.device.to_string(), "step_precision": args.step_precision.to_string()})
        );
    } else {
        let threads = match args.threads {
            1 => "one thread".to_string(),
            n => format!("{n} threads"),
        };
        println!(
            "GazeLNN latency (median of {} runs, {threads}, device {}, step in {})",
            args.runs, args.device, args.step_precision
        );
        println!("  encoder          {encoder_ms:8.2} ms");
        println!("  one CfC step     {step_ms:8.2} ms");
        println!("  8-fixation frame {frame_ms:8.2} ms  (the graphs: encoder + 8 steps)");
        println!("  with resizing    {full_ms:8.2} ms  (an 800x600 RGB frame in, preprocessing included)");
    }
    if let Some(top) = args.profile {
        print_profile(&mut model, args.runs, top)?;
    }
    Ok(())
}

/// The slowest nodes of both plans, with their share of each graph's time per run.
fn print_profile(model: &mut GazeLnn, runs: usize, top: usize) -> Result<()> {
    let times = model.profile(runs).context("profiling the plans")?;
    let graph_total = |graph: &str| -> f64 {
        times
            .iter()
            .filter(|t| t.graph == graph)
            .map(|t| t.total.as_secs_f64())
            .sum()
    };
    let totals = [
        ("encoder", graph_total("encoder")),
        ("step", graph_total("step")),
    ];
    eprintln!("per-node time (mean of {runs} runs; timing adds a little overhead per node)");
    eprintln!(
        "{:<8} {:>9} {:>6}  {:<24} node",
        "graph", "ms", "share", "op"
    );
    let shown = if top == 0 { times.len() } else { top };
    for t in times.iter().take(shown) {
        let total = totals
            .iter()
            .find(|(g, _)| *g == t.graph)
            .map_or(1.0, |(_, s)| *s);
        let secs = t.total.as_secs_f64();
        eprintln!(
            "{:<8} {:>9.3} {:>5.1}%  {:<24} {}",
            t.graph,
            secs * 1e3 / runs as f64,
            100.0 * secs / total.max(1e-12),
            t.op,
            t.node
        );
    }
    for (graph, total) in totals {
        eprintln!("{graph:<8} {:>9.3} total", total * 1e3 / runs as f64);
    }
    Ok(())
}
