//! Scores a scanpath source against a dataset split, with the human inter-observer baseline.
//!
//! Pairing (a = reference, b = compared, as in [`super::metrics`]):
//! - model: for each image, the predicted scanpath (b) against every subject's ground truth (a),
//!   the ground truth cut by [`GroundTruthCut`];
//! - human baseline: for each image, every subject's cut scanpath (b) against every other
//!   subject's (a): `n * (n - 1)` ordered pairs per image, both orders since TDE is asymmetric.
//!
//! Every metric is summarised as the mean and the population standard deviation over all pairs
//! of the split (pairs, not images, are the unit, so images with more subjects weigh more).

use super::dataset::{Dataset, GroundTruthCut, ImageRecord};
use super::metrics::{score_pair, Fixation, Metric, MetricConfig, Scores};
use anyhow::{Context, Result};
use serde::Serialize;
use std::path::Path;

/// Anything that predicts a scanpath for an image: a model or a baseline.
pub trait ScanpathSource {
    /// The name shown in tables.
    fn name(&self) -> String;
    /// The scanpath of the stimulus at `image_path`, in a `width` x `height` frame (the
    /// dataset's declared image size), in 0-based pixels.
    fn predict(&mut self, image_path: &Path, width: u32, height: u32) -> Result<Vec<[f32; 2]>>;
}

/// Mean and (population) standard deviation of one metric, by Welford's update.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct RunningStat {
    count: u64,
    mean: f64,
    m2: f64,
}

impl RunningStat {
    pub fn push(&mut self, value: f64) {
        self.count += 1;
        let delta = value - self.mean;
        self.mean += delta / self.count as f64;
        self.m2 += delta * (value - self.mean);
    }

    pub fn summary(&self) -> Summary {
        if self.count == 0 {
            return Summary {
                mean: f64::NAN,
                std: f64::NAN,
            };
        }
        Summary {
            mean: self.mean,
            std: (self.m2 / self.count as f64).sqrt(),
        }
    }
}

/// Mean (std) of one metric.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Summary {
    pub mean: f64,
    pub std: f64,
}

/// Per-metric statistics over a set of pairs.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct MetricStats {
    stats: [RunningStat; 7],
    pairs: u64,
}

impl MetricStats {
    pub fn push(&mut self, scores: &Scores) {
        for (stat, metric) in self.stats.iter_mut().zip(Metric::ALL) {
            stat.push(scores.get(metric));
        }
        self.pairs += 1;
    }

    pub fn pairs(&self) -> u64 {
        self.pairs
    }

    pub fn summary(&self, metric: Metric) -> Summary {
        // Metric::ALL lists the metrics in declaration order.
        self.stats[metric as usize].summary()
    }

    /// The JSON object `{"scanmatch": {"mean", "std"}, "levenshtein": ..., ...}`.
    pub fn to_json(&self) -> serde_json::Value {
        let object: serde_json::Map<String, serde_json::Value> = Metric::ALL
            .iter()
            .map(|&m| (m.key().to_string(), serde_json::json!(self.summary(m))))
            .collect();
        serde_json::Value::Object(object)
    }
}

/// Settings of one evaluation.
#[derive(Clone, Copy, Debug, Default)]
pub struct EvalConfig {
    pub cut: GroundTruthCut,
    /// ScanMatch temporal bin in ms (`None`: one symbol per fixation).
    pub scanmatch_bin_ms: Option<f64>,
}

impl EvalConfig {
    fn metric_config(&self, image: &ImageRecord) -> MetricConfig {
        let mut cfg = MetricConfig::new(f64::from(image.width), f64::from(image.height));
        cfg.scanmatch_bin_ms = self.scanmatch_bin_ms;
        cfg
    }
}

/// The result of an evaluation.
#[derive(Clone, Debug)]
pub struct EvalReport {
    /// The evaluated source's name ("Human" when the human baseline is the model).
    pub model_name: String,
    pub model: MetricStats,
    pub human: MetricStats,
    pub images: usize,
}

impl EvalReport {
    /// `{"model": {...}, "human": {...}}` with the keys of `gazepilot metrics`.
    pub fn to_json(&self) -> serde_json::Value {
        serde_json::json!({"model": self.model.to_json(), "human": self.human.to_json()})
    }
}

fn ground_truth<'a>(image: &'a ImageRecord, cut: &GroundTruthCut) -> Vec<&'a [Fixation]> {
    image
        .subjects
        .iter()
        .filter_map(|s| cut.apply(&s.fixations))
        .collect()
}

/// Adds the human inter-observer pairs of one image to `stats`.
pub fn score_human_image(
    image: &ImageRecord,
    cfg: &EvalConfig,
    stats: &mut MetricStats,
) -> anyhow::Result<()> {
    let metric_cfg = cfg.metric_config(image);
    let truth = ground_truth(image, &cfg.cut);
    for (i, compared) in truth.iter().enumerate() {
        for (j, reference) in truth.iter().enumerate() {
            if i != j {
                let scores = score_pair(reference, compared, &metric_cfg)
                    .with_context(|| format!("{}: subjects {j} vs {i}", image.image))?;
                stats.push(&scores);
            }
        }
    }
    Ok(())
}

/// Adds the pairs of one predicted scanpath against every subject of its image to `stats`.
pub fn score_prediction(
    image: &ImageRecord,
    predicted: &[[f32; 2]],
    cfg: &EvalConfig,
    stats: &mut MetricStats,
) -> anyhow::Result<()> {
    let metric_cfg = cfg.metric_config(image);
    let compared: Vec<Fixation> = predicted
        .iter()
        .map(|p| Fixation::at(f64::from(p[0]), f64::from(p[1])))
        .collect();
    for (s, reference) in ground_truth(image, &cfg.cut).iter().enumerate() {
        let scores = score_pair(reference, &compared, &metric_cfg)
            .with_context(|| format!("{}: prediction vs subject {s}", image.image))?;
        stats.push(&scores);
    }
    Ok(())
}

/// Evaluates `source` (or, with `None`, the human baseline as the model) on `images`, calling
/// `progress` after each image.
pub fn evaluate<S: ScanpathSource + ?Sized>(
    dataset: &Dataset,
    images: &[&ImageRecord],
    mut source: Option<&mut S>,
    cfg: &EvalConfig,
    mut progress: impl FnMut(&ImageRecord),
) -> anyhow::Result<EvalReport> {
    let mut human = MetricStats::default();
    let mut model = MetricStats::default();
    for image in images {
        score_human_image(image, cfg, &mut human)?;
        if let Some(source) = source.as_deref_mut() {
            let path = dataset.stimulus_path(image);
            let predicted = source
                .predict(&path, image.width, image.height)
                .with_context(|| format!("{} on {}", source.name(), image.image))?;
            if predicted.is_empty() {
                anyhow::bail!(
                    "{} predicted no fixations for {}",
                    source.name(),
                    image.image
                );
            }
            score_prediction(image, &predicted, cfg, &mut model)?;
        }
        progress(image);
    }
    let model_name = match source {
        Some(source) => source.name(),
        None => {
            model = human.clone();
            "Human".to_string()
        }
    };
    Ok(EvalReport {
        model_name,
        model,
        human,
        images: images.len(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::eval::baselines::CenterBaseline;
    use crate::eval::dataset::SubjectScanpath;

    fn image(paths: &[&[(f64, f64)]]) -> ImageRecord {
        ImageRecord {
            image: "x.jpg".into(),
            width: 120,
            height: 80,
            subjects: paths
                .iter()
                .enumerate()
                .map(|(i, p)| SubjectScanpath {
                    subject: serde_json::json!(i),
                    fixations: p.iter().map(|&(x, y)| Fixation::new(x, y, 100.0)).collect(),
                })
                .collect(),
        }
    }

    #[test]
    fn running_stat_matches_the_textbook_formula() {
        let mut s = RunningStat::default();
        [2.0, 4.0, 4.0, 4.0, 5.0, 5.0, 7.0, 9.0]
            .iter()
            .for_each(|&v| s.push(v));
        let sum = s.summary();
        assert!((sum.mean - 5.0).abs() < 1e-12 && (sum.std - 2.0).abs() < 1e-12);
        assert!(RunningStat::default().summary().mean.is_nan());
    }

    #[test]
    fn human_baseline_uses_ordered_pairs_of_distinct_subjects() {
        let p1: &[(f64, f64)] = &[(5.0, 5.0), (15.0, 5.0), (25.0, 5.0), (35.0, 5.0)];
        let p2: &[(f64, f64)] = &[(5.0, 5.0), (15.0, 5.0), (25.0, 5.0), (35.0, 15.0)];
        let short: &[(f64, f64)] = &[(5.0, 5.0)]; // below min_fixations: left out
        let img = image(&[p1, p2, p1, short]);
        let mut stats = MetricStats::default();
        score_human_image(&img, &EvalConfig::default(), &mut stats).unwrap();
        assert_eq!(stats.pairs(), 6);
        // Pairs: (p1,p2) x4 with Levenshtein 1, (p1,p1) x2 with 0.
        let lev = stats.summary(Metric::Levenshtein);
        assert!((lev.mean - 4.0 / 6.0).abs() < 1e-12, "{lev:?}");
    }

    #[test]
    fn centre_prediction_scored_against_each_subject() {
        let p1: &[(f64, f64)] = &[(60.0, 40.0); 4];
        let p2: &[(f64, f64)] = &[(0.0, 40.0); 4];
        let img = image(&[p1, p2]);
        let dataset = Dataset {
            root: "/nowhere".into(),
            images: vec![img],
        };
        let images: Vec<&ImageRecord> = dataset.images.iter().collect();
        let mut centre = CenterBaseline::default();
        let report = evaluate(
            &dataset,
            &images,
            Some(&mut centre),
            &EvalConfig::default(),
            |_| {},
        )
        .unwrap();
        assert_eq!(report.model.pairs(), 2);
        let h = report.model.summary(Metric::Hausdorff);
        // 0 against p1, 60 against p2.
        assert!(
            (h.mean - 30.0).abs() < 1e-9 && (h.std - 30.0).abs() < 1e-9,
            "{h:?}"
        );
        let json = report.to_json();
        assert!(json["model"]["fastdtw"]["mean"].is_number());
        assert_eq!(json["human"].as_object().unwrap().len(), 7);
    }
}
