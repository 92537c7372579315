//! Loading the two exported graphs (encoder, CfC step) as optimised tract plans, and checking
//! that their metadata describe a model this code can drive.

use super::{AttentionError, Device, Precision};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use tract_linalg::multithread::{self, multithread_tract_scope, Executor};
use tract_onnx::prelude::*;

mod embedded {
    include!(concat!(env!("OUT_DIR"), "/embedded_model.rs"));
}

/// The recipe major version this runtime understands (see models/gazelnn/gazelnn/__init__.py).
/// Recipe 2 moved the frame-constant part of the step into the encoder (two encoder outputs,
/// five step inputs), so recipe 1 exports no longer fit.
const SUPPORTED_RECIPE_MAJOR: &str = "2";

/// The backbones the recipe can export (models/gazelnn/gazelnn/model.py: TRUNKS).
const KNOWN_BACKBONES: [&str; 2] = ["efficientnet-lite0", "mobilenet-v3-large"];

/// Where the model comes from: the copy built into the binary, or a folder of exported files.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum ModelSource {
    Embedded,
    Dir(PathBuf),
}

/// SHA-256 of the embedded encoder and step graphs, as build.rs recorded them.
pub fn embedded_sha256() -> [(&'static str, &'static str); 2] {
    [
        ("encoder.onnx", embedded::ENCODER_SHA256),
        ("step.onnx", embedded::STEP_SHA256),
    ]
}

/// The embedded model's manifest (checksums, data hash, epoch), as recorded by build.rs.
pub fn embedded_manifest() -> &'static str {
    embedded::MANIFEST_JSON
}

/// What `gazepilot --version` prints: the version, git commit and target triple of the build,
/// and the embedded graphs' SHA-256, as recorded by build.rs.
pub const LONG_VERSION: &str = embedded::LONG_VERSION;

/// What the exported graphs promise about themselves (ONNX `metadata_props`).
#[derive(Debug, Clone, PartialEq)]
pub struct ModelMeta {
    pub recipe_version: String,
    pub backbone: String,
    pub input_width: usize,
    pub input_height: usize,
    pub mean: [f32; 3],
    pub std: [f32; 3],
    pub map_width: usize,
    pub map_height: usize,
    pub hidden: usize,
    pub steps: usize,
    pub prior_sigma_cells: f32,
    pub data_hash: String,
    pub epoch: String,
}

/// A graph's run state, on the processor it was prepared for.
enum GraphState {
    Cpu(TypedSimpleState),
    /// A plan of tract's CUDA runtime (its ops on the GPU, the rest on the CPU).
    #[cfg(feature = "cuda")]
    Cuda(Box<dyn tract_onnx::tract_core::runtime::State>),
}

impl GraphState {
    fn run(&mut self, inputs: TVec<TValue>) -> TractResult<TVec<TValue>> {
        match self {
            GraphState::Cpu(state) => state.run(inputs),
            #[cfg(feature = "cuda")]
            GraphState::Cuda(state) => state.run(inputs),
        }
    }

    /// The CPU plan's state, the only one `profile` can time node by node.
    fn cpu(&mut self) -> Result<&mut TypedSimpleState, AttentionError> {
        match self {
            GraphState::Cpu(state) => Ok(state),
            #[cfg(feature = "cuda")]
            GraphState::Cuda(_) => Err(AttentionError::Mismatch {
                what: "profile".into(),
                detail: "node times come from tract's CPU plan; profile with device cpu".into(),
            }),
        }
    }
}

/// What the encoder gives each step of a frame: the feature map, and the product of the frame's
/// constant inputs (feature map, CoordConv channels) with the step's first weights.
pub(super) struct Encoded {
    pub features: TValue,
    pub frame: TValue,
}

pub(super) struct Graphs {
    pub meta: ModelMeta,
    /// Width of the frame term the encoder hands the step.
    pub frame_units: usize,
    encoder: GraphState,
    step: GraphState,
    /// The step graph computes in f16: its inputs are cast to f16 and its outputs back to f32,
    /// so the rest of the model sees f32 whatever the step runs in.
    step_f16: bool,
    /// Runs the plans' matrix products: on the calling thread, or on this model's own pool
    /// (scoped to each run, so two models in one process never share or fight over one).
    executor: Executor,
}

/// The executor for `threads` (1: the calling thread). tract's gates for splitting work are
/// sized for large models: at their defaults (64 matrix panels, 32768 elements) GazeLNN's
/// 32x48-map convolutions never split and a second thread only adds dispatch (12.2 ms against
/// 10.7 ms for the encoder on the 2-core AMD EPYC host). A pool lowers them to what measured
/// best there (8 panels, 4096 elements: 8.2 ms); they are process-wide, and only pools read them.
fn executor(threads: usize) -> Executor {
    if threads <= 1 {
        return Executor::SingleThread;
    }
    multithread::set_threading_panel_threshold(POOL_PANEL_THRESHOLD);
    multithread::set_threading_element_threshold(POOL_ELEMENT_THRESHOLD);
    Executor::multithread_with_name(threads, "gazelnn")
}

const POOL_PANEL_THRESHOLD: usize = 8;
const POOL_ELEMENT_THRESHOLD: usize = 4096;

impl Graphs {
    /// `threads`: 1 for the calling thread alone, more for a pool of that many; `device`: where
    /// the graphs run; `step_precision`: the step's arithmetic.
    pub fn load(
        source: &ModelSource,
        threads: usize,
        device: Device,
        step_precision: Precision,
    ) -> Result<Self, AttentionError> {
        let (encoder_bytes, step_bytes, origin) = match source {
            ModelSource::Embedded => (
                embedded::ENCODER_ONNX.to_vec(),
                embedded::STEP_ONNX.to_vec(),
                "embedded model".to_string(),
            ),
            ModelSource::Dir(dir) => (
                read(&dir.join("encoder.onnx"))?,
                read(&dir.join("step.onnx"))?,
                dir.display().to_string(),
            ),
        };
        let encoder_name = format!("{origin}/encoder.onnx");
        let step_name = format!("{origin}/step.onnx");
        let (encoder, encoder_props) = decluttered(&encoder_bytes, &encoder_name)?;
        let (mut step, step_props) = decluttered(&step_bytes, &step_name)?;
        let meta = parse_meta(&encoder_props, "encoder", &origin)?;
        let step_meta = parse_meta(&step_props, "step", &origin)?;
        if meta != step_meta {
            return Err(AttentionError::Mismatch {
                what: origin,
                detail: format!(
                    "encoder and step graphs come from different exports ({:?} vs {:?})",
                    (&meta.data_hash, &meta.epoch),
                    (&step_meta.data_hash, &step_meta.epoch)
                ),
            });
        }
        let frame_units =
            frame_units(&encoder, &step).map_err(|detail| AttentionError::Mismatch {
                what: origin.clone(),
                detail,
            })?;
        let step_f16 = step_precision == Precision::F16;
        if step_f16 {
            to_f16(&mut step, &step_name)?;
        }
        Ok(Self {
            meta,
            frame_units,
            encoder: prepare(encoder, device, &encoder_name)?,
            step: prepare(step, device, &step_name)?,
            step_f16,
            executor: executor(threads),
        })
    }

    /// image [1,3,H,W] -> the frame's encoding: features [1,1,map_h,map_w] and the step's
    /// frame-constant term.
    pub fn encode(&mut self, image: TValue) -> Result<Encoded, AttentionError> {
        let encoder = &mut self.encoder;
        let mut out = multithread_tract_scope(self.executor.clone(), || encoder.run(tvec![image]))?;
        let frame = out.pop().expect("the encoder graph has two outputs");
        let features = out.pop().expect("the encoder graph has two outputs");
        Ok(Encoded { features, frame })
    }

    /// (encoding, previous map, hidden, dt) -> (map, hidden)
    pub fn step(
        &mut self,
        encoded: &Encoded,
        prev: TValue,
        hidden: TValue,
        dt: TValue,
    ) -> Result<(TValue, TValue), AttentionError> {
        let mut inputs = tvec![
            encoded.features.clone(),
            encoded.frame.clone(),
            prev,
            hidden,
            dt
        ];
        if self.step_f16 {
            inputs = inputs
                .into_iter()
                .map(cast::<f16>)
                .collect::<TractResult<_>>()?;
        }
        let step = &mut self.step;
        let mut out = multithread_tract_scope(self.executor.clone(), || step.run(inputs))?;
        if self.step_f16 {
            out = out
                .into_iter()
                .map(cast::<f32>)
                .collect::<TractResult<_>>()?;
        }
        let hidden = out.pop().expect("the step graph has two outputs");
        let map = out.pop().expect("the step graph has two outputs");
        Ok((map, hidden))
    }
}

/// Time spent in one node of an optimised plan, summed over the profiled runs.
#[derive(Debug, Clone, PartialEq)]
pub struct NodeTime {
    pub graph: &'static str,
    pub node: String,
    pub op: String,
    pub total: std::time::Duration,
}

impl Graphs {
    /// Runs the encoder and one step `runs` times each, timing every node of their plans.
    pub fn profile(
        &mut self,
        image: TValue,
        step_inputs: [TValue; 5],
        runs: usize,
    ) -> Result<Vec<NodeTime>, AttentionError> {
        let step_inputs: TVec<TValue> = if self.step_f16 {
            step_inputs
                .into_iter()
                .map(cast::<f16>)
                .collect::<TractResult<_>>()?
        } else {
            step_inputs.into_iter().collect()
        };
        let mut times: Vec<NodeTime> = Vec::new();
        let mut timed = |graph: &'static str,
                         state: &mut GraphState,
                         inputs: TVec<TValue>|
         -> Result<(), AttentionError> {
            state
                .cpu()?
                .run_plan_with_eval(inputs, |ctx, op_state, node, input| {
                    let begun = crate::time::Stopwatch::start();
                    let out = tract_onnx::tract_core::plan::eval(ctx, op_state, node, input);
                    let spent = begun.elapsed();
                    match times
                        .iter_mut()
                        .find(|t| t.graph == graph && t.node == node.name)
                    {
                        Some(t) => t.total += spent,
                        None => times.push(NodeTime {
                            graph,
                            node: node.name.clone(),
                            op: node.op().name().to_string(),
                            total: spent,
                        }),
                    }
                    out
                })?;
            Ok(())
        };
        let (encoder, step) = (&mut self.encoder, &mut self.step);
        multithread_tract_scope(self.executor.clone(), || -> Result<(), AttentionError> {
            for _ in 0..runs {
                timed("encoder", encoder, tvec![image.clone()])?;
                timed("step", step, step_inputs.iter().cloned().collect())?;
            }
            Ok(())
        })?;
        times.sort_by_key(|t| std::cmp::Reverse(t.total));
        Ok(times)
    }
}

fn read(path: &Path) -> Result<Vec<u8>, AttentionError> {
    std::fs::read(path).map_err(|source| AttentionError::Read {
        path: path.to_path_buf(),
        source,
    })
}

type Properties = std::collections::HashMap<String, Arc<Tensor>>;

fn unusable(name: &str) -> impl Fn(anyhow::Error) -> AttentionError + '_ {
    move |e| AttentionError::Mismatch {
        what: name.to_string(),
        detail: format!("not a usable ONNX graph: {e:#}"),
    }
}

/// The graph read, typed and decluttered (what every device prepares from), and its metadata.
fn decluttered(bytes: &[u8], name: &str) -> Result<(TypedModel, Properties), AttentionError> {
    let context = unusable(name);
    let model = tract_onnx::onnx()
        .model_for_read(&mut std::io::Cursor::new(bytes))
        .map_err(&context)?;
    let properties = model.properties.clone();
    let model = model
        .into_typed()
        .and_then(|m| m.into_decluttered())
        .map_err(&context)?;
    Ok((model, properties))
}

/// The graph's f32 weights and arithmetic in f16 (its inputs and outputs become f16 too).
fn to_f16(model: &mut TypedModel, name: &str) -> Result<(), AttentionError> {
    let context = unusable(name);
    let translate = tract_onnx::tract_core::transform::get_transform("f32_to_f16")
        .map_err(&context)?
        .ok_or_else(|| context(anyhow::anyhow!("tract has no f32_to_f16 transform")))?;
    model.transform(&*translate).map_err(context)
}

fn cast<T: Datum>(value: TValue) -> TractResult<TValue> {
    Ok(value.cast_to::<T>()?.into_owned().into_tvalue())
}

fn prepare(model: TypedModel, device: Device, name: &str) -> Result<GraphState, AttentionError> {
    match device {
        Device::Cpu => prepare_cpu(model, name),
        Device::Cuda => prepare_cuda(model, name),
    }
}

fn prepare_cpu(mut model: TypedModel, name: &str) -> Result<GraphState, AttentionError> {
    let context = unusable(name);
    // Channel-last convolutions: tract's depthwise kernels then run along the channels, which
    // the small maps of the deep stages need (4x6 pixels by 1152 channels); the encoder's
    // depthwise convolutions took a third of the time they take channel-first (MODEL.md).
    let channels_last = tract_onnx::tract_core::transform::get_transform("conv_nhwc")
        .map_err(&context)?
        .ok_or_else(|| context(anyhow::anyhow!("tract has no conv_nhwc transform")))?;
    model.transform(&*channels_last).map_err(&context)?;
    let plan = model
        .into_optimized()
        .and_then(|m| m.into_runnable())
        .map_err(&context)?;
    Ok(GraphState::Cpu(plan.spawn().map_err(context)?))
}

/// tract's CUDA runtime translates the ops it has kernels for and optimises the rest for the
/// CPU; it loads libcuda, cuBLAS and NVRTC when the graph is prepared, so a machine without them
/// gets this error at load time, not mid-flight.
#[cfg(feature = "cuda")]
fn prepare_cuda(model: TypedModel, name: &str) -> Result<GraphState, AttentionError> {
    use tract_onnx::tract_core::runtime::runtime_for_name;
    // Naming a public item keeps tract-cuda, and the runtime it registers, in the binary.
    let _ = tract_cuda::CudaTransform;
    let failed = |e: anyhow::Error| AttentionError::Mismatch {
        what: name.to_string(),
        detail: format!("device cuda: {e:#}"),
    };
    let runtime = runtime_for_name("cuda")
        .map_err(&failed)?
        .ok_or_else(|| failed(anyhow::anyhow!("tract's CUDA runtime is not in this build")))?;
    let runnable = runtime.prepare(model).map_err(&failed)?;
    Ok(GraphState::Cuda(runnable.spawn().map_err(failed)?))
}

#[cfg(not(feature = "cuda"))]
fn prepare_cuda(_model: TypedModel, name: &str) -> Result<GraphState, AttentionError> {
    Err(AttentionError::Mismatch {
        what: name.to_string(),
        detail: "device cuda: this build has no CUDA backend (build with `--features cuda`)".into(),
    })
}

/// Checks that the encoder gives (features, frame term) and the step takes (features, frame
/// term, previous map, hidden, dt), and returns the frame term's width.
fn frame_units(encoder: &TypedModel, step: &TypedModel) -> Result<usize, String> {
    let (outputs, inputs) = (encoder.outputs.len(), step.inputs.len());
    if outputs != 2 || inputs != 5 {
        return Err(format!(
            "the encoder has {outputs} outputs and the step {inputs} inputs, expected 2 and 5 \
             (features, frame term, previous map, hidden, dt)"
        ));
    }
    let fact = encoder.output_fact(1).map_err(|e| e.to_string())?;
    match fact.shape.as_concrete() {
        Some(&[1, units]) => Ok(units),
        other => Err(format!("frame term of shape {other:?}, expected [1, N]")),
    }
}

/// The string an export wrote as ONNX metadata `gazepilot.{key}` (GazeLNN's and the learned
/// policy's exports both write their promises there).
pub(crate) fn metadata(props: &Properties, key: &str) -> Option<String> {
    props
        .get(&format!("onnx.metadata_props.gazepilot.{key}"))
        .and_then(|t| {
            t.try_as_plain_ram()
                .ok()?
                .to_scalar::<String>()
                .ok()
                .cloned()
        })
}

fn parse_meta(props: &Properties, role: &str, origin: &str) -> Result<ModelMeta, AttentionError> {
    let what = format!("{origin}/{role}.onnx");
    let get = |key: &str| -> Result<String, AttentionError> {
        metadata(props, key).ok_or_else(|| AttentionError::Mismatch {
            what: what.clone(),
            detail: format!(
                "metadata `gazepilot.{key}` is missing; was it exported by models/gazelnn?"
            ),
        })
    };
    let bad = |key: &str, value: &str, expected: &str| AttentionError::Mismatch {
        what: what.clone(),
        detail: format!("metadata `gazepilot.{key}` = {value:?}, expected {expected}"),
    };
    let found_role = get("role")?;
    if found_role != role {
        return Err(bad("role", &found_role, &format!("{role:?}")));
    }
    let recipe_version = get("recipe_version")?;
    if recipe_version.split('.').next() != Some(SUPPORTED_RECIPE_MAJOR) {
        return Err(bad(
            "recipe_version",
            &recipe_version,
            &format!("{SUPPORTED_RECIPE_MAJOR}.x"),
        ));
    }
    let size = |key: &str| -> Result<(usize, usize), AttentionError> {
        let value = get(key)?;
        value
            .split_once('x')
            .and_then(|(w, h)| Some((w.parse().ok()?, h.parse().ok()?)))
            .filter(|&(w, h)| w > 0 && h > 0)
            .ok_or_else(|| bad(key, &value, "WIDTHxHEIGHT"))
    };
    let number = |key: &str| -> Result<f32, AttentionError> {
        let value = get(key)?;
        value
            .parse::<f32>()
            .ok()
            .filter(|v| v.is_finite() && *v > 0.0)
            .ok_or_else(|| bad(key, &value, "a positive number"))
    };
    let norm_text = get("normalisation")?;
    let norm: serde_json::Value = serde_json::from_str(&norm_text)
        .map_err(|_| bad("normalisation", &norm_text, "{\"mean\": [3], \"std\": [3]}"))?;
    let triple = |key: &str| -> Result<[f32; 3], AttentionError> {
        let values: Vec<f32> = norm[key]
            .as_array()
            .map(|a| {
                a.iter()
                    .filter_map(|v| v.as_f64())
                    .map(|v| v as f32)
                    .collect()
            })
            .unwrap_or_default();
        <[f32; 3]>::try_from(values).map_err(|_| {
            bad(
                "normalisation",
                &norm_text,
                &format!("three numbers in `{key}`"),
            )
        })
    };
    let backbone = get("backbone")?;
    if !KNOWN_BACKBONES.contains(&backbone.as_str()) {
        return Err(bad(
            "backbone",
            &backbone,
            &format!("one of {}", KNOWN_BACKBONES.join(", ")),
        ));
    }
    let (input_width, input_height) = size("input_size")?;
    let (map_width, map_height) = size("map_size")?;
    let std = triple("std")?;
    if std.iter().any(|s| *s <= 0.0) {
        return Err(bad("normalisation", &norm_text, "positive std values"));
    }
    Ok(ModelMeta {
        recipe_version,
        backbone,
        input_width,
        input_height,
        mean: triple("mean")?,
        std,
        map_width,
        map_height,
        hidden: number("hidden")? as usize,
        steps: number("steps")? as usize,
        prior_sigma_cells: number("prior_sigma_cells")?,
        data_hash: get("data_hash")?,
        epoch: get("epoch")?,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn props(pairs: &[(&str, &str)]) -> Properties {
        pairs
            .iter()
            .map(|(k, v)| {
                let key = format!("onnx.metadata_props.gazepilot.{k}");
                (key, Arc::new(tensor0(v.to_string())))
            })
            .collect()
    }

    fn exported(recipe: &str, backbone: Option<&str>) -> Properties {
        let mut pairs = vec![
            ("role", "encoder"),
            ("recipe_version", recipe),
            ("input_size", "384x256"),
            (
                "normalisation",
                r#"{"mean": [0.5, 0.5, 0.5], "std": [0.5, 0.5, 0.5]}"#,
            ),
            ("map_size", "48x32"),
            ("hidden", "512"),
            ("steps", "8"),
            ("prior_sigma_cells", "1.5"),
            ("data_hash", "d4dc228236580738"),
            ("epoch", "3"),
        ];
        if let Some(name) = backbone {
            pairs.push(("backbone", name));
        }
        props(&pairs)
    }

    #[test]
    fn the_backbone_and_its_normalisation_are_read() {
        let meta = parse_meta(
            &exported("2.0.0", Some("efficientnet-lite0")),
            "encoder",
            "x",
        )
        .unwrap();
        assert_eq!(meta.backbone, "efficientnet-lite0");
        assert_eq!((meta.mean, meta.std), ([0.5; 3], [0.5; 3]));
    }

    #[test]
    fn an_unknown_backbone_is_named_with_the_known_ones() {
        let err = parse_meta(&exported("2.0.0", Some("resnet50")), "encoder", "x").unwrap_err();
        let text = err.to_string();
        assert!(
            text.contains("\"resnet50\"") && text.contains("efficientnet-lite0"),
            "{text}"
        );
    }

    #[test]
    fn a_missing_backbone_or_a_recipe_1_export_is_refused() {
        let err = parse_meta(&exported("2.0.0", None), "encoder", "x").unwrap_err();
        assert!(err.to_string().contains("gazepilot.backbone"), "{err}");
        let old = exported("1.0.0", Some("mobilenet-v3-large"));
        let err = parse_meta(&old, "encoder", "x").unwrap_err();
        assert!(err.to_string().contains("expected 2.x"), "{err}");
    }
}
