//! `gazepilot predict IMAGE... [--out DIR]`: scanpath PNGs and JSON lines.

use anyhow::{Context, Result};
use clap::Args;
use gazepilot::attention::{AttentionConfig, GazeLnn, ModelSource};
use gazepilot::viz;
use std::path::{Path, PathBuf};

#[derive(Args)]
pub struct PredictArgs {
    /// Images to predict (JPEG or PNG, any size).
    #[arg(required = true)]
    images: Vec<PathBuf>,
    /// Folder for the PNGs: each image with its numbered scanpath and heatmap drawn over it.
    #[arg(long, default_value = "out/predict")]
    out: PathBuf,
    /// Folder with encoder.onnx and step.onnx; the model built into the binary by default.
    #[arg(long)]
    model: Option<PathBuf>,
    /// CfC time step between fixations (1 = an average fixation, as in flight).
    #[arg(long, default_value_t = 1.0)]
    dt: f32,
    /// Heatmap Gaussian sigma as a fraction of the image width.
    #[arg(long, default_value_t = 0.05)]
    sigma: f32,
    /// Inhibition of return in map cells (the map is 48x32): later fixations skip cells this
    /// close to earlier ones; 0 takes the plain argmax of each step's map.
    #[arg(long, default_value_t = AttentionConfig::default().inhibition_radius)]
    inhibition_radius: f32,
    /// How many of the latest fixations inhibit the next (older ones may be fixated again).
    #[arg(long, default_value_t = AttentionConfig::default().inhibition_memory)]
    inhibition_memory: usize,
}

pub fn run(args: PredictArgs) -> Result<()> {
    let source = args
        .model
        .clone()
        .map_or(ModelSource::Embedded, ModelSource::Dir);
    let config = AttentionConfig {
        dt: args.dt,
        heatmap_sigma: args.sigma,
        inhibition_radius: args.inhibition_radius,
        inhibition_memory: args.inhibition_memory,
        ..AttentionConfig::default()
    };
    let mut model = GazeLnn::load(&source, config).context("loading the GazeLNN model")?;
    if source == ModelSource::Embedded {
        let [(_, encoder), (_, step)] = gazepilot::attention::embedded_sha256();
        tracing::info!(
            "embedded GazeLNN, epoch {} (encoder sha256 {}.., step {}..)",
            model.meta().epoch,
            &encoder[..12],
            &step[..12]
        );
    }
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating the output folder {}", args.out.display()))?;
    // Each image is independent: report a bad one and go on, so one unreadable file does not
    // cost the others their results; the exit code still says something failed.
    let mut failures = 0;
    for path in &args.images {
        match predict_one(&mut model, path, &args.out, args.sigma) {
            Ok(line) => println!("{line}"),
            Err(err) => {
                eprintln!("error: {}", super::error_chain(&err));
                failures += 1;
            }
        }
    }
    if failures > 0 {
        anyhow::bail!("{failures} of {} images failed", args.images.len());
    }
    Ok(())
}

fn predict_one(model: &mut GazeLnn, path: &Path, out: &Path, sigma: f32) -> Result<String> {
    let image = image::open(path)
        .with_context(|| format!("{}: cannot read the image", path.display()))?
        .to_rgb8();
    let scanpath = model.predict(&image)?.clone();
    let mut picture = image;
    let (w, h) = (picture.width() as usize, picture.height() as usize);
    let mut heat = vec![0.0; w * h];
    scanpath.heatmap_into(w, h, sigma, &mut heat);
    viz::overlay_heatmap(&mut picture, &heat, w, h);
    viz::draw_scanpath(&mut picture, &scanpath.fixations);
    let stem = path
        .file_stem()
        .map_or("image".into(), |s| s.to_string_lossy().into_owned());
    let target = out.join(format!("{stem}.scanpath.png"));
    picture
        .save(&target)
        .with_context(|| format!("writing {}", target.display()))?;
    let fixations: Vec<[f32; 2]> = scanpath
        .fixations
        .iter()
        .map(|&[x, y]| [(x * 10.0).round() / 10.0, (y * 10.0).round() / 10.0])
        .collect();
    Ok(serde_json::json!({
        "image": path.display().to_string(),
        "width": w,
        "height": h,
        "fixations": fixations,
    })
    .to_string())
}
