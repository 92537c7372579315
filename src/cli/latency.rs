//! `gazepilot latency`: how fast GazeLNN runs on this machine (encoder, step, whole frame).

use anyhow::{Context, Result};
use clap::Args;
use gazepilot::attention::{AttentionConfig, GazeLnn, ModelSource};
use std::path::PathBuf;
use std::time::Instant;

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
}

pub fn run(args: LatencyArgs) -> Result<()> {
    anyhow::ensure!(args.runs > 0, "--runs {}: expected at least 1", args.runs);
    let source = args
        .model
        .clone()
        .map_or(ModelSource::Embedded, ModelSource::Dir);
    let mut model =
        GazeLnn::load(&source, AttentionConfig::default()).context("loading GazeLNN")?;
    let frame = image::RgbImage::from_fn(800, 600, |x, y| {
        image::Rgb([(x % 251) as u8, (y % 241) as u8, ((x + y) % 239) as u8])
    });
    let time = |what: &mut dyn FnMut() -> Result<()>| -> Result<f64> {
        for _ in 0..3 {
            what()?;
        }
        let mut ms = Vec::with_capacity(args.runs);
        for _ in 0..args.runs {
            let start = Instant::now();
            what()?;
            ms.push(start.elapsed().as_secs_f64() * 1e3);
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
            serde_json::json!({"runtime": "tract", "encoder_ms": encoder_ms, "step_ms": step_ms, "frame_ms": frame_ms, "frame_with_preprocessing_ms": full_ms, "runs": args.runs})
        );
    } else {
        println!("GazeLNN latency (median of {} runs, one thread)", args.runs);
        println!("  encoder          {encoder_ms:8.2} ms");
        println!("  one CfC step     {step_ms:8.2} ms");
        println!("  8-fixation frame {frame_ms:8.2} ms  (the graphs: encoder + 8 steps)");
        println!("  with resizing    {full_ms:8.2} ms  (an 800x600 RGB frame in, preprocessing included)");
    }
    Ok(())
}
