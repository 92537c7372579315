//! Eye-tracking datasets in the layout of OSIE as gazepilot ships it.
//!
//! A dataset is a directory:
//!
//! ```text
//! DIR/fixations.json   the scanpaths (required)
//! DIR/split.json       {"train": [...], "val": [...], "test": [...]}: image names per split
//!                      (required unless `--split all`; other keys such as "seed" are ignored)
//! DIR/stimuli/NAME     the images named in fixations.json (read by models and Itti-Koch)
//! ```
//!
//! `fixations.json`:
//!
//! ```json
//! {"image_width": 800, "image_height": 600,
//!  "pixel_origin": 1,
//!  "images": [{"image": "1001.jpg",
//!              "width": 800, "height": 600,
//!              "subjects": [{"subject": 1, "fixations": [[395.5, 265.7, 246], ...]}]}]}
//! ```
//!
//! - `image_width` / `image_height`: the stimulus size in pixels; an image may override them with
//!   its own `width` / `height` (optional).
//! - `pixel_origin` (optional, default 1): the coordinate of the first pixel. OSIE keeps MATLAB's
//!   1-based pixels; use 0 for data already in 0-based pixels. Coordinates are converted to
//!   0-based pixels on load (`x - pixel_origin`), the frame of model predictions.
//! - Each fixation is `[x, y, duration_ms]`, or `[x, y]` when durations are unknown (only
//!   ScanMatch with temporal binning uses them). Fixations are in viewing order.
//! - `subject` is any JSON value (a number or a name); it is only carried along.
//!
//! Ground truth ([`GroundTruthCut`]): each subject's scanpath is cut to its first
//! `max_fixations` fixations (8, the model's scanpath length), and subjects with fewer than
//! `min_fixations` fixations (4, the training recipe's filter; 30 of OSIE's 10,500 scanpaths) are
//! left out of scoring.

use super::metrics::Fixation;
use anyhow::{bail, Context};
use serde::Deserialize;
use std::path::{Path, PathBuf};

/// How ground-truth scanpaths are cut before scoring.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct GroundTruthCut {
    /// Keep each subject's first this many fixations (0 keeps all).
    pub max_fixations: usize,
    /// Leave out subjects with fewer fixations than this (before cutting).
    pub min_fixations: usize,
}

impl Default for GroundTruthCut {
    fn default() -> Self {
        Self {
            max_fixations: 8,
            min_fixations: 4,
        }
    }
}

impl GroundTruthCut {
    /// The subject's scanpath as scored, or `None` when it is too short to score.
    pub fn apply<'a>(&self, fixations: &'a [Fixation]) -> Option<&'a [Fixation]> {
        if fixations.is_empty() || fixations.len() < self.min_fixations {
            return None;
        }
        let keep = match self.max_fixations {
            0 => fixations.len(),
            n => n.min(fixations.len()),
        };
        Some(&fixations[..keep])
    }
}

/// One subject's scanpath on one image, in 0-based pixels.
#[derive(Clone, Debug, PartialEq)]
pub struct SubjectScanpath {
    pub subject: serde_json::Value,
    pub fixations: Vec<Fixation>,
}

/// One stimulus with every subject's scanpath.
#[derive(Clone, Debug, PartialEq)]
pub struct ImageRecord {
    pub image: String,
    pub width: u32,
    pub height: u32,
    pub subjects: Vec<SubjectScanpath>,
}

/// A dataset read from a directory (see the module docs for the schema).
#[derive(Clone, Debug)]
pub struct Dataset {
    pub root: PathBuf,
    pub images: Vec<ImageRecord>,
}

#[derive(Deserialize)]
struct RawDataset {
    image_width: Option<f64>,
    image_height: Option<f64>,
    pixel_origin: Option<f64>,
    images: Vec<RawImage>,
}

#[derive(Deserialize)]
struct RawImage {
    image: String,
    width: Option<f64>,
    height: Option<f64>,
    subjects: Vec<RawSubject>,
}

#[derive(Deserialize)]
struct RawSubject {
    #[serde(default)]
    subject: serde_json::Value,
    fixations: Vec<Vec<f64>>,
}

/// Reads a stimulus as RGB; the error names the file.
pub fn read_stimulus(path: &Path) -> anyhow::Result<image::RgbImage> {
    Ok(image::open(path)
        .with_context(|| format!("reading stimulus {}", path.display()))?
        .to_rgb8())
}

fn image_extent(value: Option<f64>, fallback: Option<f64>, field: &str) -> anyhow::Result<u32> {
    match value.or(fallback) {
        Some(v) if v >= 1.0 && v.fract() == 0.0 && v <= f64::from(u32::MAX) => Ok(v as u32),
        Some(v) => bail!("{field}: expected a positive whole number of pixels, got {v}"),
        None => {
            bail!("{field}: missing (and no top-level image_width/image_height to fall back on)")
        }
    }
}

impl Dataset {
    /// Reads `DIR/fixations.json`.
    pub fn load(root: &Path) -> anyhow::Result<Self> {
        let path = root.join("fixations.json");
        let text = std::fs::read_to_string(&path)
            .with_context(|| format!("reading the dataset's scanpaths {}", path.display()))?;
        Self::from_json(root, &text).with_context(|| format!("in {}", path.display()))
    }

    /// Parses the text of a `fixations.json`; `root` is where `stimuli/` lives.
    pub fn from_json(root: &Path, text: &str) -> anyhow::Result<Self> {
        let raw: RawDataset = serde_json::from_str(text)
            .context("expected {\"image_width\", \"image_height\", \"images\": [...]}")?;
        let origin = raw.pixel_origin.unwrap_or(1.0);
        if !origin.is_finite() {
            bail!("pixel_origin: expected 0 or 1, got {origin}");
        }
        let mut images = Vec::with_capacity(raw.images.len());
        for (i, image) in raw.images.into_iter().enumerate() {
            let width = image_extent(image.width, raw.image_width, &format!("images[{i}].width"))?;
            let height = image_extent(
                image.height,
                raw.image_height,
                &format!("images[{i}].height"),
            )?;
            let mut subjects = Vec::with_capacity(image.subjects.len());
            for (s, subject) in image.subjects.into_iter().enumerate() {
                let mut fixations = Vec::with_capacity(subject.fixations.len());
                for (f, values) in subject.fixations.iter().enumerate() {
                    let field =
                        || format!("images[{i}] ({}).subjects[{s}].fixations[{f}]", image.image);
                    let (x, y, duration) = match values.as_slice() {
                        [x, y] => (*x, *y, f64::NAN),
                        [x, y, d] => (*x, *y, *d),
                        other => bail!(
                            "{}: expected [x, y, duration_ms] or [x, y], got {} numbers",
                            field(),
                            other.len()
                        ),
                    };
                    if !x.is_finite() || !y.is_finite() {
                        bail!("{}: non-finite position ({x}, {y})", field());
                    }
                    fixations.push(Fixation::new(x - origin, y - origin, duration));
                }
                subjects.push(SubjectScanpath {
                    subject: subject.subject,
                    fixations,
                });
            }
            images.push(ImageRecord {
                image: image.image,
                width,
                height,
                subjects,
            });
        }
        Ok(Self {
            root: root.to_path_buf(),
            images,
        })
    }

    /// The stimulus file of an image.
    pub fn stimulus_path(&self, image: &ImageRecord) -> PathBuf {
        self.root.join("stimuli").join(&image.image)
    }

    /// The images of a split (`train`, `val`, `test`, ... as named in `split.json`, or `all`),
    /// in the order of `split.json`.
    pub fn split(&self, name: &str) -> anyhow::Result<Vec<&ImageRecord>> {
        if name == "all" {
            return Ok(self.images.iter().collect());
        }
        let path = self.root.join("split.json");
        let text = std::fs::read_to_string(&path).with_context(|| {
            format!(
                "reading {} for --split {name} (use --split all without one)",
                path.display()
            )
        })?;
        let splits: serde_json::Map<String, serde_json::Value> = serde_json::from_str(&text)
            .with_context(|| {
                format!("{}: expected an object of image-name lists", path.display())
            })?;
        let names = match splits.get(name) {
            Some(serde_json::Value::Array(names)) => names,
            Some(_) => bail!(
                "{}: \"{name}\" is not a list of image names",
                path.display()
            ),
            None => {
                let known: Vec<&str> = splits
                    .iter()
                    .filter(|(_, v)| v.is_array())
                    .map(|(k, _)| k.as_str())
                    .collect();
                bail!(
                    "{}: no split \"{name}\"; it has {} (or use all)",
                    path.display(),
                    known.join(", ")
                )
            }
        };
        let by_name: std::collections::HashMap<&str, &ImageRecord> =
            self.images.iter().map(|r| (r.image.as_str(), r)).collect();
        names
            .iter()
            .enumerate()
            .map(|(i, v)| {
                let image = v
                    .as_str()
                    .with_context(|| format!("{}: {name}[{i}] is not a string", path.display()))?;
                by_name.get(image).copied().with_context(|| {
                    format!(
                        "{}: {name}[{i}] names {image:?}, which fixations.json does not have",
                        path.display()
                    )
                })
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const SAMPLE: &str = r#"{"image_width": 800, "image_height": 600,
        "images": [
          {"image": "a.jpg", "subjects": [
             {"subject": 1, "fixations": [[1, 1, 100], [401, 301, 200]]},
             {"subject": "s2", "fixations": [[11, 21]]}]},
          {"image": "b.jpg", "width": 640, "height": 480, "subjects": []}]}"#;

    #[test]
    fn parses_schema_and_converts_to_zero_based() {
        let d = Dataset::from_json(Path::new("/data"), SAMPLE).unwrap();
        assert_eq!(d.images.len(), 2);
        let a = &d.images[0];
        assert_eq!((a.width, a.height), (800, 600));
        assert_eq!(
            a.subjects[0].fixations[1],
            Fixation::new(400.0, 300.0, 200.0)
        );
        assert!(a.subjects[1].fixations[0].duration_ms.is_nan());
        assert_eq!(a.subjects[1].subject, serde_json::json!("s2"));
        assert_eq!((d.images[1].width, d.images[1].height), (640, 480));
        assert_eq!(d.stimulus_path(a), Path::new("/data/stimuli/a.jpg"));
    }

    #[test]
    fn pixel_origin_zero_keeps_coordinates() {
        let text = SAMPLE.replace(
            "\"image_height\": 600,",
            "\"image_height\": 600, \"pixel_origin\": 0,",
        );
        let d = Dataset::from_json(Path::new("."), &text).unwrap();
        assert_eq!(d.images[0].subjects[0].fixations[0].x, 1.0);
    }

    #[test]
    fn bad_fixation_names_its_path() {
        let text = SAMPLE.replace("[11, 21]", "[11]");
        let err = Dataset::from_json(Path::new("."), &text).unwrap_err();
        let message = format!("{err:#}");
        assert!(
            message.contains("images[0] (a.jpg).subjects[1].fixations[0]"),
            "{message}"
        );
        assert!(message.contains("got 1 numbers"), "{message}");
    }

    #[test]
    fn missing_size_is_an_error() {
        let text = SAMPLE.replace("\"image_width\": 800,", "");
        let err = format!(
            "{:#}",
            Dataset::from_json(Path::new("."), &text).unwrap_err()
        );
        assert!(err.contains("images[0].width"), "{err}");
    }

    #[test]
    fn ground_truth_cut() {
        let path: Vec<Fixation> = (0..10).map(|i| Fixation::at(f64::from(i), 0.0)).collect();
        let cut = GroundTruthCut::default();
        assert_eq!(cut.apply(&path).unwrap().len(), 8);
        assert_eq!(cut.apply(&path[..5]).unwrap().len(), 5);
        assert!(cut.apply(&path[..3]).is_none());
        let all = GroundTruthCut {
            max_fixations: 0,
            min_fixations: 1,
        };
        assert_eq!(all.apply(&path).unwrap().len(), 10);
        assert!(all.apply(&[]).is_none());
    }

    #[test]
    fn split_lookup_and_errors() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(dir.path().join("fixations.json"), SAMPLE).unwrap();
        std::fs::write(
            dir.path().join("split.json"),
            r#"{"seed": 3, "train": ["b.jpg"], "test": ["a.jpg"], "bad": ["zzz.jpg"]}"#,
        )
        .unwrap();
        let d = Dataset::load(dir.path()).unwrap();
        assert_eq!(d.split("test").unwrap()[0].image, "a.jpg");
        assert_eq!(d.split("all").unwrap().len(), 2);
        let err = format!("{:#}", d.split("val").unwrap_err());
        assert!(
            err.contains("no split \"val\"") && err.contains("train"),
            "{err}"
        );
        let err = format!("{:#}", d.split("bad").unwrap_err());
        assert!(err.contains("zzz.jpg"), "{err}");
    }
}
