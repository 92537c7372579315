//! `gazepilot eval`: scores a model or a baseline on a dataset split and prints the paper's
//! Table I (mean (std) per metric) with the human inter-observer baseline beside it.
use anyhow::{Context, Result};
use clap::{Args, ValueEnum};
use gazepilot::attention::{AttentionConfig, GazeLnn, ModelSource, Precision};
use gazepilot::eval::baselines::{CenterBaseline, IttiKoch};
use gazepilot::eval::dataset::{Dataset, GroundTruthCut};
use gazepilot::eval::runner::{evaluate, EvalConfig, ScanpathSource};
use gazepilot::eval::table::{render_markdown, render_text, Row};
use std::path::{Path, PathBuf};

#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum Baseline {
    /// Every subject against every other subject (the inter-observer agreement).
    Human,
    /// Every fixation at the image centre.
    Center,
    /// Itti-Koch saliency with winner-take-all and inhibition of return.
    IttiKoch,
}

#[derive(Args)]
pub struct EvalArgs {
    /// Dataset directory: fixations.json, split.json, stimuli/ (the OSIE layout; see
    /// `gazepilot::eval::dataset` for the schema).
    #[arg(long, value_name = "DIR")]
    pub dataset: PathBuf,
    /// Split named in split.json (train, val, test, ...) or `all`.
    #[arg(long, default_value = "test")]
    pub split: String,
    /// GazeLNN model directory (encoder.onnx, step.onnx, manifest.json); default: the embedded
    /// model.
    #[arg(long, value_name = "DIR", conflicts_with = "baseline")]
    pub model: Option<PathBuf>,
    /// Evaluate a baseline instead of the model.
    #[arg(long, value_enum)]
    pub baseline: Option<Baseline>,
    /// Print `{"model": {metric: {"mean", "std"}}, "human": {...}}` instead of the table.
    #[arg(long)]
    pub json: bool,
    /// Also write the table as Markdown to FILE (for the model card).
    #[arg(long, value_name = "FILE")]
    pub markdown: Option<PathBuf>,
    /// Ground truth: each subject's first N fixations (0 keeps all).
    #[arg(long, default_value_t = 8, value_name = "N")]
    pub gt_fixations: usize,
    /// Leave out subjects with fewer than N fixations.
    #[arg(long, default_value_t = 4, value_name = "N")]
    pub min_fixations: usize,
    /// ScanMatch temporal bin in ms (default: none, one symbol per fixation).
    #[arg(long, value_name = "MS")]
    pub scanmatch_bin: Option<f64>,
    /// Evaluate only the split's first N images.
    #[arg(long, value_name = "N")]
    pub max_images: Option<usize>,
    /// GazeLNN's inhibition of return in map cells (0 = plain argmax).
    #[arg(long, value_name = "CELLS", default_value_t = AttentionConfig::default().inhibition_radius)]
    pub inhibition_radius: f32,
    /// How many of the latest fixations inhibit the next.
    #[arg(long, value_name = "N", default_value_t = AttentionConfig::default().inhibition_memory)]
    pub inhibition_memory: usize,
    /// GazeLNN's step arithmetic: f32, or f16 (`[attention] step_precision`).
    #[arg(long, value_enum, value_name = "P", default_value_t = Precision::F32)]
    pub step_precision: Precision,
}

/// GazeLNN behind the evaluation trait: reads the stimulus, predicts, and rescales the
/// fixations from the file's pixels to the dataset's declared image size.
struct GazeLnnSource {
    model: GazeLnn,
}

impl GazeLnnSource {
    fn load(dir: Option<&Path>, config: AttentionConfig) -> Result<Self> {
        let source = dir.map_or(ModelSource::Embedded, |dir| {
            ModelSource::Dir(dir.to_path_buf())
        });
        let model = GazeLnn::load(&source, config)
            .with_context(|| format!("loading GazeLNN from {source:?}"))?;
        Ok(Self { model })
    }
}

impl ScanpathSource for GazeLnnSource {
    fn name(&self) -> String {
        "GazeLNN".to_string()
    }

    fn predict(&mut self, image_path: &Path, width: u32, height: u32) -> Result<Vec<[f32; 2]>> {
        let rgb = gazepilot::eval::dataset::read_stimulus(image_path)?;
        let (fw, fh) = rgb.dimensions();
        let scanpath = self.model.predict(&rgb)?;
        let (sx, sy) = (width as f32 / fw as f32, height as f32 / fh as f32);
        Ok(scanpath
            .fixations
            .iter()
            .map(|&[x, y]| [x * sx, y * sy])
            .collect())
    }
}

pub fn run(args: EvalArgs) -> anyhow::Result<()> {
    if let Some(bin) = args.scanmatch_bin {
        anyhow::ensure!(
            bin > 0.0 && bin.is_finite(),
            "--scanmatch-bin: expected a positive number of ms, got {bin}"
        );
    }
    let dataset = Dataset::load(&args.dataset)?;
    let mut images = dataset.split(&args.split)?;
    if let Some(n) = args.max_images {
        images.truncate(n);
    }
    anyhow::ensure!(
        !images.is_empty(),
        "split {:?} of {} has no images",
        args.split,
        args.dataset.display()
    );
    let cfg = EvalConfig {
        cut: GroundTruthCut {
            max_fixations: args.gt_fixations,
            min_fixations: args.min_fixations,
        },
        scanmatch_bin_ms: args.scanmatch_bin,
    };
    let mut source: Option<Box<dyn ScanpathSource>> = match args.baseline {
        Some(Baseline::Human) => None,
        Some(Baseline::Center) => Some(Box::new(CenterBaseline::default())),
        Some(Baseline::IttiKoch) => Some(Box::new(IttiKoch::default())),
        None => Some(Box::new(GazeLnnSource::load(
            args.model.as_deref(),
            AttentionConfig {
                inhibition_radius: args.inhibition_radius,
                inhibition_memory: args.inhibition_memory,
                step_precision: args.step_precision,
                ..AttentionConfig::default()
            },
        )?)),
    };
    let bar = indicatif::ProgressBar::new(images.len() as u64).with_style(
        indicatif::ProgressStyle::with_template(
            "{msg} {bar:30} {pos}/{len} images [{elapsed} < {eta}]",
        )
        .expect("the template is valid"),
    );
    bar.set_message(source.as_ref().map_or("Human".to_string(), |s| s.name()));
    let started = gazepilot::time::Stopwatch::start();
    let report = evaluate(&dataset, &images, source.as_deref_mut(), &cfg, |_| {
        bar.inc(1)
    })?;
    bar.finish_and_clear();
    tracing::info!(
        "{}: {} images of split {:?}, {} model pairs, {} human pairs, ground truth = first {} fixations (subjects with fewer than {} left out), {:.2} s",
        report.model_name,
        report.images,
        args.split,
        report.model.pairs(),
        report.human.pairs(),
        args.gt_fixations,
        args.min_fixations,
        started.elapsed().as_secs_f64()
    );
    let mut rows = vec![Row {
        name: &report.model_name,
        stats: &report.model,
    }];
    if args.baseline != Some(Baseline::Human) {
        rows.push(Row {
            name: "Human",
            stats: &report.human,
        });
    }
    if let Some(path) = &args.markdown {
        let cut = match args.gt_fixations {
            0 => "all fixations".to_string(),
            n => format!("first {n} fixations"),
        };
        let text = format!(
            "{}\n{} images of split `{}` of `{}`; ground truth: each subject's {cut} (subjects with fewer than {} left out); mean (std) over all pairs.\n",
            render_markdown(&rows),
            report.images,
            args.split,
            args.dataset.display(),
            args.min_fixations
        );
        std::fs::write(path, text).with_context(|| format!("writing {}", path.display()))?;
    }
    if args.json {
        println!("{}", serde_json::to_string(&report.to_json())?);
    } else {
        print!("{}", render_text(&rows));
    }
    Ok(())
}
