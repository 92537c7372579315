//! GazeLNN inference through tract: the encoder runs once per frame, then the CfC step runs
//! eight times in Rust (tract has no ONNX `Loop`), each step's map fed back as the next
//! "previous fixation". The argmax of each map is a fixation.

mod graphs;
pub(crate) use graphs::metadata as onnx_metadata;
mod heatmap;
mod preprocess;

pub use graphs::{
    embedded_manifest, embedded_sha256, ModelMeta, ModelSource, NodeTime, LONG_VERSION,
};
pub use heatmap::render_heatmap;
pub use preprocess::Resampler;

use crate::bus::{Checker, Validate};
use graphs::{Encoded, Graphs};
use std::sync::Arc;
use tract_onnx::prelude::*;

/// Errors name the file or value at fault and what was expected.
#[derive(Debug, thiserror::Error)]
pub enum AttentionError {
    #[error("cannot read model file {path}: {source}")]
    Read {
        path: std::path::PathBuf,
        source: std::io::Error,
    },
    #[error("{what}: {detail}")]
    Mismatch { what: String, detail: String },
    #[error("image of {width}x{height} px cannot be used: both sides must be at least 1 px")]
    EmptyImage { width: u32, height: u32 },
    #[error("tract: {0:#}")]
    Tract(#[from] anyhow::Error),
}

/// Inference settings; the defaults are the flight settings.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AttentionConfig {
    /// CfC time step between fixations, in units of the training set's mean fixation duration
    /// (1 = an average fixation, as in flight). The first step of a frame has no previous
    /// fixation and always runs with dt = 0, as in training.
    pub dt: f32,
    /// Heatmap Gaussian sigma as a fraction of the heatmap's width.
    pub heatmap_sigma: f32,
    /// Inhibition of return, in map cells: a fixation's argmax skips cells this close to the
    /// earlier fixations of the same frame (0 = the plain argmax of each map).
    pub inhibition_radius: f32,
    /// How many of the latest fixations inhibit: older ones may be fixated again, as people
    /// return to what they looked at a while before.
    pub inhibition_memory: usize,
    /// Threads for the graphs' matrix products (tract's thread pool). 1 runs them on the
    /// calling thread; the Jetson Orin NX has 6 to 8 cores to share with the rest.
    pub threads: usize,
    /// Where the graphs run: `cpu`, or `cuda` (tract's CUDA backend, in builds with the cargo
    /// feature `cuda`; the Jetson's GPU).
    pub device: Device,
    /// The CfC step's arithmetic: f32, or f16 weights and activations (tract's fp16 kernels on
    /// aarch64 CPUs that have them, as the Orin's Cortex-A78AE does; elsewhere emulated).
    pub step_precision: Precision,
}

/// Floating-point precision of a graph's weights and arithmetic.
#[derive(
    Debug,
    Clone,
    Copy,
    Default,
    PartialEq,
    Eq,
    serde::Serialize,
    serde::Deserialize,
    clap::ValueEnum,
)]
#[serde(rename_all = "lowercase")]
pub enum Precision {
    #[default]
    F32,
    F16,
}

/// The processor that runs GazeLNN's graphs.
#[derive(
    Debug,
    Clone,
    Copy,
    Default,
    PartialEq,
    Eq,
    serde::Serialize,
    serde::Deserialize,
    clap::ValueEnum,
)]
#[serde(rename_all = "lowercase")]
pub enum Device {
    #[default]
    Cpu,
    Cuda,
}

impl Device {
    /// Whether this build can run graphs there.
    pub fn built(self) -> bool {
        match self {
            Device::Cpu => true,
            Device::Cuda => cfg!(feature = "cuda"),
        }
    }
}

// Displayed by the names the command line and the config file take (clap's), so messages and
// JSON name a value as a user writes it.
impl std::fmt::Display for Precision {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write_value_name(self, f)
    }
}

impl std::fmt::Display for Device {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write_value_name(self, f)
    }
}

fn write_value_name(
    value: &impl clap::ValueEnum,
    f: &mut std::fmt::Formatter<'_>,
) -> std::fmt::Result {
    let name = value.to_possible_value().expect("no variant is skipped");
    f.write_str(name.get_name())
}

impl Default for AttentionConfig {
    fn default() -> Self {
        Self {
            dt: 1.0,
            heatmap_sigma: 0.05,
            inhibition_radius: INHIBITION_RADIUS_DEFAULT,
            inhibition_memory: INHIBITION_MEMORY_DEFAULT,
            threads: 1,
            device: Device::Cpu,
            step_precision: Precision::F32,
        }
    }
}

impl Validate for AttentionConfig {
    fn check(&self, check: &mut Checker<'_>) {
        // Comparisons are false for NaN, and infinity is above every bound.
        let dt_ok = self.dt > 0.0 && self.dt <= 100.0;
        check.expect(dt_ok, "dt", self.dt, "a time step in (0, 100]");
        check.expect(
            self.heatmap_sigma > 0.0 && self.heatmap_sigma <= 1.0,
            "heatmap_sigma",
            self.heatmap_sigma,
            "a fraction of the width in (0, 1]",
        );
        check.expect(
            (0.0..=16.0).contains(&self.inhibition_radius),
            "inhibition_radius",
            self.inhibition_radius,
            "map cells in [0, 16]",
        );
        check.expect(
            (1..=64).contains(&self.inhibition_memory),
            "inhibition_memory",
            self.inhibition_memory,
            "a number of fixations in [1, 64]",
        );
        check.expect(
            (1..=MAX_THREADS).contains(&self.threads),
            "threads",
            self.threads,
            "a number of threads in [1, 64]",
        );
        check.expect(
            self.device.built(),
            "device",
            self.device,
            "\"cpu\" (this build has no CUDA backend: build with `--features cuda`)",
        );
    }
}

/// More threads than any companion computer has cores.
const MAX_THREADS: usize = 64;

/// Chosen on the OSIE validation split (models/gazelnn/MODEL.md): without it the trained model
/// tends to repeat one fixation, as the KL-DTW loss lets one prediction align to many targets.
const INHIBITION_RADIUS_DEFAULT: f32 = 3.0;
/// Chosen on the OSIE validation split too (MODEL.md): the last 6 of a frame's 8 fixations.
const INHIBITION_MEMORY_DEFAULT: usize = 6;

/// One frame's prediction: the fixations in the input image's pixels, in order.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Scanpath {
    pub fixations: Vec<[f32; 2]>,
    pub image_width: u32,
    pub image_height: u32,
}

impl Scanpath {
    /// Writes the fixation heatmap (sum of Gaussians, peak 1) at `width` x `height` into `out`.
    pub fn heatmap_into(&self, width: usize, height: usize, sigma_frac: f32, out: &mut [f32]) {
        let sx = width as f32 / self.image_width.max(1) as f32;
        let sy = height as f32 / self.image_height.max(1) as f32;
        let points = self.fixations.iter().map(|&[x, y]| [x * sx, y * sy]);
        render_heatmap(points, width, height, sigma_frac * width as f32, out);
    }
}

/// A loaded GazeLNN with its preallocated inputs: `predict` allocates nothing of its own in the
/// steady state (tract still allocates its intermediate tensors inside each run).
pub struct GazeLnn {
    graphs: Graphs,
    config: AttentionConfig,
    resampler: Resampler,
    image: Arc<Tensor>,
    prior: Arc<Tensor>,
    zero_hidden: Arc<Tensor>,
    /// dt of the first step (0: nothing was fixated before it) and of the later steps.
    first_dt: Arc<Tensor>,
    dt: Arc<Tensor>,
    scanpath: Scanpath,
}

impl GazeLnn {
    pub fn load(source: &ModelSource, config: AttentionConfig) -> Result<Self, AttentionError> {
        config
            .validate_at("attention")
            .map_err(|issues| AttentionError::Mismatch {
                what: "attention config".into(),
                detail: issues.to_string(),
            })?;
        let graphs = Graphs::load(source, config.threads, config.device, config.step_precision)?;
        let meta = graphs.meta.clone();
        let image = Tensor::zero::<f32>(&[1, 3, meta.input_height, meta.input_width])
            .map_err(AttentionError::Tract)?;
        let mut prior = Tensor::zero::<f32>(&[1, meta.map_height, meta.map_width])?;
        let centre = [meta.map_width as f32 / 2.0, meta.map_height as f32 / 2.0];
        write_floats(&mut prior, |values| {
            let (w, h, sigma) = (meta.map_width, meta.map_height, meta.prior_sigma_cells);
            render_heatmap(std::iter::once(centre), w, h, sigma, values)
        })?;
        let mut dt = Tensor::zero::<f32>(&[1, 1])?;
        write_floats(&mut dt, |values| values[0] = config.dt)?;
        Ok(Self {
            resampler: Resampler::new(meta.input_width, meta.input_height, meta.mean, meta.std),
            zero_hidden: Arc::new(Tensor::zero::<f32>(&[1, meta.hidden])?),
            image: Arc::new(image),
            prior: Arc::new(prior),
            first_dt: Arc::new(Tensor::zero::<f32>(&[1, 1])?),
            dt: Arc::new(dt),
            scanpath: Scanpath {
                fixations: Vec::with_capacity(meta.steps),
                ..Scanpath::default()
            },
            graphs,
            config,
        })
    }

    pub fn meta(&self) -> &ModelMeta {
        &self.graphs.meta
    }

    pub fn config(&self) -> &AttentionConfig {
        &self.config
    }

    /// Predicts the scanpath of an RGB image of any size.
    pub fn predict(&mut self, image: &image::RgbImage) -> Result<&Scanpath, AttentionError> {
        let (width, height) = image.dimensions();
        if width == 0 || height == 0 {
            return Err(AttentionError::EmptyImage { width, height });
        }
        let input = Arc::get_mut(&mut self.image).expect("tract releases its inputs after a run");
        let resampler = &mut self.resampler;
        write_floats(input, |values| {
            resampler.resample_into(image.as_raw(), width as usize, height as usize, values)
        })?;
        self.run_preprocessed(width, height)
    }

    /// Runs the network on an already-normalised [1, 3, H, W] input (the parity tests use it).
    pub fn predict_normalised(
        &mut self,
        input: &[f32],
        width: u32,
        height: u32,
    ) -> Result<&Scanpath, AttentionError> {
        let tensor = Arc::get_mut(&mut self.image).expect("tract releases its inputs after a run");
        let expected = tensor.len();
        if input.len() != expected {
            return Err(AttentionError::Mismatch {
                what: "normalised input".into(),
                detail: format!("{} values, expected {expected}", input.len()),
            });
        }
        write_floats(tensor, |slot| slot.copy_from_slice(input))?;
        self.run_preprocessed(width, height)
    }

    /// The raw maps of the last frame are not kept; this runs the loop and hands each step's map
    /// to `visit` (row-major, MAP_H x MAP_W probabilities), for tests and visualisation.
    pub fn run_maps(
        &mut self,
        mut visit: impl FnMut(usize, &[f32]),
    ) -> Result<Vec<f32>, AttentionError> {
        let mut step = 0;
        let features = self.unroll(|map| {
            visit(step, map);
            step += 1;
        })?;
        Ok(floats(&features)?.to_vec())
    }

    /// Encodes the current input and runs the step graph `steps` times, each map fed back as the
    /// next previous map; returns the encoder's features.
    fn unroll(&mut self, mut visit: impl FnMut(&[f32])) -> Result<TValue, AttentionError> {
        let encoded = self.graphs.encode(TValue::from_const(self.image.clone()))?;
        let mut prev = TValue::from_const(self.prior.clone());
        let mut hidden = TValue::from_const(self.zero_hidden.clone());
        for step in 0..self.graphs.meta.steps {
            // Training gives the first step dt = 0 (models/gazelnn/gazelnn/data.py); a constant
            // dt there scored 0.392 against 0.398 on the validation split.
            let dt = if step == 0 { &self.first_dt } else { &self.dt };
            let dt = TValue::from_const(dt.clone());
            let (map, next_hidden) = self.graphs.step(&encoded, prev, hidden, dt)?;
            visit(floats(&map)?);
            prev = map;
            hidden = next_hidden;
        }
        Ok(encoded.features)
    }

    /// The encoder alone on the current input (for benchmarks).
    pub fn bench_encoder(&mut self) -> Result<f32, AttentionError> {
        let encoded = self.graphs.encode(TValue::from_const(self.image.clone()))?;
        Ok(floats(&encoded.features)?[0])
    }

    /// Per-node times of the encoder and one step over `runs` runs each, slowest first
    /// (`gazepilot latency --profile`): where the time goes on this machine.
    pub fn profile(&mut self, runs: usize) -> Result<Vec<NodeTime>, AttentionError> {
        let zero = self.zero_encoding()?;
        let step_inputs = [
            zero.features,
            zero.frame,
            TValue::from_const(self.prior.clone()),
            TValue::from_const(self.zero_hidden.clone()),
            TValue::from_const(self.dt.clone()),
        ];
        let image = TValue::from_const(self.image.clone());
        self.graphs.profile(image, step_inputs, runs)
    }

    /// Zero features and frame term, shaped as the encoder's outputs (for benchmarks).
    fn zero_encoding(&self) -> Result<Encoded, AttentionError> {
        let (h, w) = (self.graphs.meta.map_height, self.graphs.meta.map_width);
        let features = Tensor::zero::<f32>(&[1, 1, h, w])?;
        let frame = Tensor::zero::<f32>(&[1, self.graphs.frame_units])?;
        Ok(Encoded {
            features: features.into(),
            frame: frame.into(),
        })
    }

    /// One CfC step from the prior with zero features (for benchmarks).
    pub fn bench_step(&mut self) -> Result<f32, AttentionError> {
        let zero = self.zero_encoding()?;
        let (map, _) = self.graphs.step(
            &zero,
            TValue::from_const(self.prior.clone()),
            TValue::from_const(self.zero_hidden.clone()),
            TValue::from_const(self.dt.clone()),
        )?;
        Ok(floats(&map)?[0])
    }

    fn run_preprocessed(&mut self, width: u32, height: u32) -> Result<&Scanpath, AttentionError> {
        let (map_w, map_h) = (self.graphs.meta.map_width, self.graphs.meta.map_height);
        let cell_px = [width as f32 / map_w as f32, height as f32 / map_h as f32];
        let (radius, memory) = (self.config.inhibition_radius, self.config.inhibition_memory);
        // Filled in place (no allocation); taken out of self while the graphs are borrowed.
        let mut fixations = std::mem::take(&mut self.scanpath.fixations);
        fixations.clear();
        let result = self.unroll(|map| {
            let earlier = inhibiting(&fixations, cell_px, memory);
            let cell = argmax_inhibited(map, map_w, earlier, radius);
            let (row, col) = (cell / map_w, cell % map_w);
            fixations.push([
                (col as f32 + 0.5) * cell_px[0],
                (row as f32 + 0.5) * cell_px[1],
            ]);
        });
        self.scanpath.fixations = fixations;
        result?;
        self.scanpath.image_width = width;
        self.scanpath.image_height = height;
        Ok(&self.scanpath)
    }
}

/// The f32 values of a tensor that tract keeps in plain host memory.
fn floats(tensor: &Tensor) -> Result<&[f32], AttentionError> {
    Ok(tensor.try_as_plain_ram()?.as_slice::<f32>()?)
}

/// Writes into a tensor's f32 values in place.
fn write_floats<R>(
    tensor: &mut Tensor,
    write: impl FnOnce(&mut [f32]) -> R,
) -> Result<R, AttentionError> {
    let mut view = tensor.try_as_plain_ram_mut()?;
    Ok(write(view.as_slice_mut::<f32>()?))
}

/// Index of the largest value; the first one on ties, like numpy and torch.
pub(crate) fn argmax(values: &[f32]) -> usize {
    let mut best = 0;
    for (i, &v) in values.iter().enumerate() {
        if v > values[best] {
            best = i;
        }
    }
    best
}

/// The fixations that inhibit the next one, in map cells: the latest `memory` of `fixations`
/// (image pixels, `cell_px` a cell).
fn inhibiting(
    fixations: &[[f32; 2]],
    cell_px: [f32; 2],
    memory: usize,
) -> impl Iterator<Item = [f32; 2]> + Clone + '_ {
    fixations
        .iter()
        .rev()
        .take(memory)
        .map(move |&[x, y]| [x / cell_px[0], y / cell_px[1]])
}

/// The argmax over cells farther than `radius` (cells) from every earlier fixation (given in
/// cell units, centres at +0.5); the plain argmax when the radius is 0 or every cell is inhibited.
fn argmax_inhibited(
    values: &[f32],
    width: usize,
    earlier: impl Iterator<Item = [f32; 2]> + Clone,
    radius: f32,
) -> usize {
    if radius <= 0.0 {
        return argmax(values);
    }
    let r2 = radius * radius;
    let mut best: Option<usize> = None;
    for (i, &v) in values.iter().enumerate() {
        if best.is_some_and(|b| v <= values[b]) {
            continue;
        }
        let (cx, cy) = ((i % width) as f32 + 0.5, (i / width) as f32 + 0.5);
        let inhibited = earlier
            .clone()
            .any(|[x, y]| (cx - x).powi(2) + (cy - y).powi(2) < r2);
        if !inhibited {
            best = Some(i);
        }
    }
    best.unwrap_or_else(|| argmax(values))
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::ValueEnum;

    #[test]
    fn inhibition_of_return_moves_to_the_next_peak() {
        // 1 x 6 map: the peak at cell 1, a lower one at cell 4.
        let map = [0.1, 0.9, 0.8, 0.0, 0.5, 0.0];
        let at = |c: f32| [c + 0.5, 0.5];
        assert_eq!(argmax_inhibited(&map, 6, std::iter::empty(), 2.0), 1);
        assert_eq!(argmax_inhibited(&map, 6, [at(1.0)].into_iter(), 0.0), 1);
        // Radius 2 covers cells 0..=2 around cell 1: the next peak is cell 4.
        assert_eq!(argmax_inhibited(&map, 6, [at(1.0)].into_iter(), 2.0), 4);
        // Everything inhibited: fall back to the plain argmax.
        assert_eq!(
            argmax_inhibited(&map, 6, [at(1.0), at(4.0)].into_iter(), 9.0),
            1
        );
    }

    #[test]
    fn only_the_latest_fixations_inhibit() {
        // 1 x 6 map, cells 10 px wide: fixated cell 1, then cell 4.
        let map = [0.1, 0.9, 0.8, 0.0, 0.5, 0.0];
        let fixations = [[15.0, 5.0], [45.0, 5.0]];
        let next =
            |memory| argmax_inhibited(&map, 6, inhibiting(&fixations, [10.0, 10.0], memory), 1.0);
        // Remembering both, the best cell left is 2; remembering only cell 4, cell 1 again.
        assert_eq!(next(2), 2);
        assert_eq!(next(1), 1);
        assert_eq!(
            inhibiting(&fixations, [10.0, 10.0], 1).collect::<Vec<_>>(),
            [[4.5, 0.5]]
        );
    }

    #[test]
    fn argmax_takes_first_of_ties() {
        assert_eq!(argmax(&[0.1, 0.5, 0.5, 0.2]), 1);
        assert_eq!(argmax(&[3.0]), 0);
    }

    #[test]
    fn config_rejects_bad_values_by_name() {
        let bad = AttentionConfig {
            dt: -1.0,
            ..Default::default()
        };
        let issues = |config: AttentionConfig| config.validate_at("attention").unwrap_err();
        assert!(issues(bad).to_string().contains("attention.dt = -1"));
        let bad = AttentionConfig {
            heatmap_sigma: 0.0,
            ..Default::default()
        };
        assert_eq!(issues(bad).keys(), ["attention.heatmap_sigma"]);
        let bad = AttentionConfig {
            inhibition_memory: 0,
            ..Default::default()
        };
        assert!(issues(bad).to_string().contains("inhibition_memory = 0"));
        let two_bad = AttentionConfig {
            dt: f32::NAN,
            inhibition_radius: 17.0,
            ..Default::default()
        };
        let keys = ["attention.dt", "attention.inhibition_radius"];
        assert_eq!(issues(two_bad).keys(), keys, "every issue, not the first");
        for threads in [0, 65] {
            let bad = AttentionConfig {
                threads,
                ..Default::default()
            };
            let found = issues(bad).to_string();
            assert!(
                found.contains(&format!("attention.threads = {threads}")),
                "{found}"
            );
            assert!(found.contains("[1, 64]"), "{found}");
        }
        assert!(AttentionConfig::default().validate().is_ok());
    }

    #[test]
    fn the_device_key_reads_cpu_and_cuda_and_names_anything_else() {
        let read = |text: &str| toml::from_str::<AttentionConfig>(text).map(|c| c.device);
        assert_eq!(read("device = \"cpu\"").unwrap(), Device::Cpu);
        assert_eq!(read("device = \"cuda\"").unwrap(), Device::Cuda);
        assert_eq!(read("").unwrap(), Device::Cpu, "the CPU unless asked");
        assert!(read("device = \"gpu\"")
            .unwrap_err()
            .to_string()
            .contains("gpu"));
        // The command line parses and, refusing a value, lists these names.
        let names: Vec<_> = Device::value_variants()
            .iter()
            .map(Device::to_string)
            .collect();
        assert_eq!(names, ["cpu", "cuda"]);
        for name in names {
            assert_eq!(Device::from_str(&name, false).unwrap().to_string(), name);
        }
        assert!(Device::from_str("tpu", false).is_err());
    }

    #[test]
    fn the_step_precision_reads_f32_and_f16_and_names_anything_else() {
        let read = |text: &str| toml::from_str::<AttentionConfig>(text).map(|c| c.step_precision);
        assert_eq!(read("").unwrap(), Precision::F32, "f32 unless asked");
        assert_eq!(read("step_precision = \"f16\"").unwrap(), Precision::F16);
        let err = read("step_precision = \"int8\"").unwrap_err().to_string();
        assert!(err.contains("int8"), "{err}");
        let names: Vec<_> = Precision::value_variants()
            .iter()
            .map(Precision::to_string)
            .collect();
        assert_eq!(names, ["f32", "f16"]);
        for name in names {
            assert_eq!(Precision::from_str(&name, false).unwrap().to_string(), name);
        }
        assert!(Precision::from_str("bf16", false).is_err());
    }

    #[cfg(not(feature = "cuda"))]
    #[test]
    fn a_cpu_build_refuses_the_cuda_device_naming_the_feature() {
        let cuda = AttentionConfig {
            device: Device::Cuda,
            ..Default::default()
        };
        let found = cuda.validate_at("attention").unwrap_err().to_string();
        assert!(found.contains("attention.device = cuda"), "{found}");
        assert!(found.contains("--features cuda"), "{found}");
        let err = GazeLnn::load(&ModelSource::Embedded, cuda)
            .err()
            .expect("refused");
        assert!(err.to_string().contains("--features cuda"), "{err}");
    }

    /// With the feature, a machine without CUDA's libraries gets a load-time error from tract's
    /// CUDA runtime (which the build must have kept), not a missing runtime.
    #[cfg(feature = "cuda")]
    #[test]
    fn a_cuda_build_finds_tracts_cuda_runtime() {
        let cuda = AttentionConfig {
            device: Device::Cuda,
            ..Default::default()
        };
        assert!(cuda.validate().is_ok());
        match GazeLnn::load(&ModelSource::Embedded, cuda) {
            Ok(mut model) => {
                let frame = image::RgbImage::new(64, 48);
                assert_eq!(model.predict(&frame).unwrap().fixations.len(), 8);
            }
            Err(err) => {
                let text = err.to_string();
                assert!(text.contains("device cuda"), "{text}");
                assert!(!text.contains("not in this build"), "{text}");
            }
        }
    }
}
