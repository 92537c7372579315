//! The learned active-camera policy (models/policy): one ONNX step through tract, the GRU's
//! hidden state carried between steps, and the reactive policy as its fallback.
//!
//! The network reads the same flat features the training env wrote ([`super::features`]) and
//! writes 6 values in [-1, 1], scaled by the action scaling it was trained with (its metadata),
//! not by the flight config's limits: those are the [`super::ActionShaper`]'s to enforce.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use serde::Deserialize;
use tract_onnx::prelude::*;

use super::features::{
    scaled_action, write_features, FeaturesMut, ACTION_DIM, OCCUPANCY_CHANNELS, STATE_DIM,
};
use super::safety::SafetyFilter;
use super::{Action, ActionLimits, CameraMode, Observation, Policy, SplitPolicy};
use crate::perception::CameraAngles;

mod embedded {
    include!(concat!(env!("OUT_DIR"), "/embedded_policy.rs"));
}

/// The recipe this runtime can fly (models/policy/gazepilot_policy/export.py: RECIPE_VERSION).
const SUPPORTED_RECIPE: &str = "policy-recipe 2";

/// Recipe 1's models carry no gimbal range: they were all trained on the sim config's
/// +-20 deg pitch and +-30 deg yaw of that time, without the map.
const RECIPE_1_CAMERA_LIMITS: CameraLimits = CameraLimits {
    camera_pitch_limit_deg: 20.0,
    camera_yaw_limit_deg: 30.0,
};

/// How far (degrees) the configured gimbal range may differ from the one a model was trained
/// for: a rounding in a config file, not another mechanism.
const CAMERA_LIMITS_TOLERANCE_DEG: f32 = 0.5;

/// The gimbal range a model was trained for (metadata `gazepilot.camera_limits`), degrees
/// either way of centre.
#[derive(Debug, Clone, Copy, Deserialize, PartialEq)]
struct CameraLimits {
    camera_pitch_limit_deg: f32,
    camera_yaw_limit_deg: f32,
}

/// Refuses a model made by another recipe or trained for another gimbal range than `gimbal`
/// (the config's `[policy.limits]`): its camera would aim for angles the mechanism does not
/// reach, or never use the range it has.
fn check_trained_for(
    recipe: &str,
    camera_limits: Option<&str>,
    gimbal: &ActionLimits,
) -> Result<()> {
    let trained = match (recipe, camera_limits) {
        ("policy-recipe 1", _) => RECIPE_1_CAMERA_LIMITS,
        (SUPPORTED_RECIPE, Some(json)) => serde_json::from_str(json)
            .context("metadata `gazepilot.camera_limits` is not the gimbal range JSON")?,
        (SUPPORTED_RECIPE, None) => bail!("metadata `gazepilot.camera_limits` is missing"),
        _ => bail!("metadata `gazepilot.recipe` = {recipe:?}, expected {SUPPORTED_RECIPE:?}"),
    };
    let configured = [gimbal.camera_pitch_limit_deg, gimbal.camera_yaw_limit_deg];
    let differs = [trained.camera_pitch_limit_deg, trained.camera_yaw_limit_deg]
        .iter()
        .zip(configured)
        .any(|(t, c)| (t - c).abs() > CAMERA_LIMITS_TOLERANCE_DEG);
    if differs || recipe != SUPPORTED_RECIPE {
        let remedy = match recipe == SUPPORTED_RECIPE {
            true => ": fly it with that range, or train one for this range (models/policy)".into(),
            false => format!(
                ", and this runtime flies {SUPPORTED_RECIPE:?} models: train one (models/policy)"
            ),
        };
        bail!(
            "the model ({recipe}) was trained for a gimbal of +-{} deg pitch and +-{} deg yaw; \
             [policy.limits] gives +-{} deg pitch and +-{} deg yaw (camera_pitch_limit_deg, \
             camera_yaw_limit_deg){}",
            trained.camera_pitch_limit_deg,
            trained.camera_yaw_limit_deg,
            configured[0],
            configured[1],
            remedy
        );
    }
    Ok(())
}

/// Where the learned model comes from.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum PolicyModel {
    Embedded,
    File(PathBuf),
}

/// The input shapes a model was exported with (metadata `gazepilot.layout`).
#[derive(Debug, Clone, Deserialize, PartialEq)]
pub struct Layout {
    pub heatmap: Vec<usize>,
    pub depth: Vec<usize>,
    pub occupancy: Vec<usize>,
    pub state: Vec<usize>,
    pub hidden: Vec<usize>,
    pub action: Vec<usize>,
}

/// How [-1, 1] maps to physical units (metadata `gazepilot.action_scaling`).
#[derive(Debug, Clone, Copy, Deserialize, PartialEq)]
struct ActionScaling {
    velocity_m_s: f32,
    yaw_rate_deg_s: f32,
    camera_pitch_deg: f32,
    camera_yaw_deg: f32,
}

/// The network as a tract plan, with the buffers of one step.
pub struct LearnedPolicy {
    state: TypedSimpleState,
    pub layout: Layout,
    scaling: ActionLimits,
    hidden: Tensor,
    heatmap: Tensor,
    depth: Tensor,
    occupancy: Tensor,
    features_state: Tensor,
    camera_mode: CameraMode,
}

impl LearnedPolicy {
    /// The model, refused unless it was trained for the gimbal range `gimbal` (the config's
    /// `[policy.limits]`).
    pub fn load(
        model: &PolicyModel,
        camera_mode: CameraMode,
        gimbal: &ActionLimits,
    ) -> Result<Self> {
        let (bytes, origin) = match model {
            PolicyModel::Embedded => (embedded::POLICY_ONNX.to_vec(), "the embedded policy"),
            PolicyModel::File(path) => (
                std::fs::read(path).with_context(|| format!("reading {}", path.display()))?,
                "the policy file",
            ),
        };
        Self::from_bytes(&bytes, camera_mode, gimbal).with_context(|| match model {
            PolicyModel::Embedded => origin.to_string(),
            PolicyModel::File(path) => format!("{origin} {}", path.display()),
        })
    }

    pub fn from_bytes(
        bytes: &[u8],
        camera_mode: CameraMode,
        gimbal: &ActionLimits,
    ) -> Result<Self> {
        let model = tract_onnx::onnx()
            .model_for_read(&mut std::io::Cursor::new(bytes))
            .context("not a readable ONNX graph")?;
        let meta = |key: &str| -> Result<String> {
            crate::attention::onnx_metadata(&model.properties, key).with_context(|| {
                format!("metadata `gazepilot.{key}` is missing; was it exported by models/policy?")
            })
        };
        let recipe = meta("recipe")?;
        check_trained_for(&recipe, meta("camera_limits").ok().as_deref(), gimbal)?;
        let layout: Layout = serde_json::from_str(&meta("layout")?)
            .context("metadata `gazepilot.layout` is not the layout JSON")?;
        let scaling: ActionScaling = serde_json::from_str(&meta("action_scaling")?)
            .context("metadata `gazepilot.action_scaling` is not the scaling JSON")?;
        if layout.state != [1, STATE_DIM] || layout.action != [1, ACTION_DIM] {
            bail!(
                "the model takes state {:?} and gives action {:?}; this runtime writes [1, \
                 {STATE_DIM}] and reads [1, {ACTION_DIM}]",
                layout.state,
                layout.action
            );
        }
        let plan = model
            .into_optimized()
            .and_then(|m| m.into_runnable())
            .context("tract could not plan the graph")?;
        let (inputs, outputs) = (plan.model().inputs.len(), plan.model().outputs.len());
        if inputs != 5 || outputs != 2 {
            bail!(
                "the graph has {inputs} inputs and {outputs} outputs; expected 5 (heatmap, \
                 depth, occupancy, state, hidden) and 2 (action, hidden_out)"
            );
        }
        let scaling = ActionLimits {
            max_speed_m_s: scaling.velocity_m_s,
            max_yaw_rate_deg_s: scaling.yaw_rate_deg_s,
            camera_pitch_limit_deg: scaling.camera_pitch_deg,
            camera_yaw_limit_deg: scaling.camera_yaw_deg,
        };
        Ok(Self {
            state: plan.spawn()?,
            hidden: Tensor::zero::<f32>(&layout.hidden)?,
            heatmap: Tensor::zero::<f32>(&layout.heatmap)?,
            depth: Tensor::zero::<f32>(&layout.depth)?,
            occupancy: Tensor::zero::<f32>(&layout.occupancy)?,
            features_state: Tensor::zero::<f32>(&layout.state)?,
            layout,
            scaling,
            camera_mode,
        })
    }

    /// One step of the network on raw features; returns the 6 values in [-1, 1] and keeps the
    /// new hidden state. Public for the parity test and the bench.
    pub fn step_features(
        &mut self,
        heatmap: &[f32],
        depth: &[f32],
        occupancy: &[f32],
        state: &[f32],
    ) -> Result<[f32; ACTION_DIM]> {
        for (name, tensor, values) in [
            ("heatmap", &mut self.heatmap, heatmap),
            ("depth", &mut self.depth, depth),
            ("occupancy", &mut self.occupancy, occupancy),
            ("state", &mut self.features_state, state),
        ] {
            let shape = tensor.shape().to_vec();
            let mut view = tensor.try_as_plain_ram_mut()?;
            let slot = view.as_slice_mut::<f32>()?;
            if slot.len() != values.len() {
                bail!(
                    "{name} has {} values; the model takes {shape:?}",
                    values.len()
                );
            }
            slot.copy_from_slice(values);
        }
        self.run()
    }

    /// The network on the features in the input tensors.
    fn run(&mut self) -> Result<[f32; ACTION_DIM]> {
        let mut out = self.state.run(tvec![
            self.heatmap.clone().into_tvalue(),
            self.depth.clone().into_tvalue(),
            self.occupancy.clone().into_tvalue(),
            self.features_state.clone().into_tvalue(),
            self.hidden.clone().into_tvalue(),
        ])?;
        let hidden = out.pop().context("no hidden_out")?;
        let action = out.pop().context("no action")?;
        let values = action.try_as_plain_ram()?.as_slice::<f32>()?;
        let action: [f32; ACTION_DIM] = values
            .try_into()
            .with_context(|| format!("action has {} values", values.len()))?;
        self.hidden = hidden.into_tensor();
        Ok(action)
    }

    /// The hidden state the next step starts from.
    pub fn hidden(&self) -> &[f32] {
        self.hidden
            .try_as_plain_ram()
            .ok()
            .and_then(|view| view.as_slice::<f32>().ok())
            .unwrap_or(&[])
    }

    /// One policy step on an observation.
    pub fn try_act(&mut self, obs: &Observation) -> Result<Action> {
        let cells = (obs.occupancy.cells_forward() * obs.occupancy.cells_lateral()) as usize;
        let sizes = [
            ("heatmap", obs.heatmap.len(), self.heatmap.len()),
            ("depth", obs.depth.normalised.len(), self.depth.len()),
            (
                "occupancy",
                OCCUPANCY_CHANNELS * cells,
                self.occupancy.len(),
            ),
            (
                "explored",
                OCCUPANCY_CHANNELS * obs.explored.len(),
                self.occupancy.len(),
            ),
        ];
        for (name, got, expected) in sizes {
            if got != expected {
                bail!(
                    "the observation's {name} has {got} values; the model was trained on \
                     {expected} ({:?})",
                    self.layout
                );
            }
        }
        self.write(obs)?;
        let raw = self.run()?;
        let mut action = scaled_action(&raw, &self.scaling);
        if self.camera_mode == CameraMode::Static {
            action.camera = CameraAngles::default();
        }
        Ok(action)
    }

    /// Writes `obs` into the input tensors, refusing values that are not finite.
    fn write(&mut self, obs: &Observation) -> Result<()> {
        let mut heatmap = self.heatmap.try_as_plain_ram_mut()?;
        let mut depth = self.depth.try_as_plain_ram_mut()?;
        let mut occupancy = self.occupancy.try_as_plain_ram_mut()?;
        let mut state = self.features_state.try_as_plain_ram_mut()?;
        let features = FeaturesMut {
            heatmap: heatmap.as_slice_mut::<f32>()?,
            depth: depth.as_slice_mut::<f32>()?,
            occupancy: occupancy.as_slice_mut::<f32>()?,
            state: state.as_slice_mut::<f32>()?,
        };
        write_features(obs, features);
        // A network's activations can swallow a NaN (max(NaN, 0) = 0): refuse it at the input.
        for (name, values) in [
            ("heatmap", heatmap.as_slice::<f32>()?),
            ("depth", depth.as_slice::<f32>()?),
            ("state", state.as_slice::<f32>()?),
        ] {
            if let Some(i) = values.iter().position(|v| !v.is_finite()) {
                bail!(
                    "the observation's {name}[{i}] is {} (not finite)",
                    values[i]
                );
            }
        }
        Ok(())
    }

    pub fn reset_hidden(&mut self) {
        if let Ok(mut view) = self.hidden.try_as_plain_ram_mut() {
            if let Ok(slot) = view.as_slice_mut::<f32>() {
                slot.fill(0.0);
            }
        }
    }
}

/// How often the fallback took over, and why it last did.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct FallbackStats {
    pub steps: u64,
    pub fallbacks: u64,
    pub last_reason: Option<String>,
}

/// The learned policy, with the reactive one taking any step the network cannot: an error, a
/// NaN or infinity in its action. Each fallback is counted, the first and every 50th logged;
/// the next step tries the network again (with its state reset, as after a hold).
pub struct WithFallback {
    learned: LearnedPolicy,
    reactive: SplitPolicy,
    /// Braking and the contact guard over the network's velocity (`[policy] safety_filter`).
    shield: Option<SafetyFilter>,
    pub stats: FallbackStats,
}

/// Fallbacks between two log lines.
const LOG_EVERY: u64 = 50;

impl WithFallback {
    pub fn new(learned: LearnedPolicy, reactive: SplitPolicy) -> Self {
        Self {
            learned,
            reactive,
            shield: None,
            stats: FallbackStats::default(),
        }
    }

    /// The network's horizontal velocity through `shield` each step (the reactive policy's own
    /// steps have it already).
    pub fn shielded(mut self, shield: SafetyFilter) -> Self {
        self.shield = Some(shield);
        self
    }

    fn fall_back(&mut self, obs: &Observation, reason: String) -> Action {
        self.stats.fallbacks += 1;
        // The first and then every LOG_EVERY-th: at 10 Hz, a line every 5 s of a lasting fault.
        if self.stats.fallbacks % LOG_EVERY == 1 {
            tracing::warn!(
                fallbacks = self.stats.fallbacks,
                "learned policy: {reason}; the reactive policy flies this step"
            );
        }
        self.stats.last_reason = Some(reason);
        self.learned.reset_hidden();
        self.reactive.act(obs)
    }
}

impl Policy for WithFallback {
    fn act(&mut self, obs: &Observation) -> Action {
        self.stats.steps += 1;
        match self.learned.try_act(obs) {
            Ok(action) if is_finite(&action) => match &self.shield {
                Some(shield) => shield.shield(action, obs),
                None => action,
            },
            Ok(_) => self.fall_back(obs, "the network's action is not finite".into()),
            Err(error) => self.fall_back(obs, format!("{error:#}")),
        }
    }

    fn reset(&mut self) {
        self.learned.reset_hidden();
        self.reactive.reset();
    }
}

fn is_finite(action: &Action) -> bool {
    action.velocity_m_s.iter().all(|v| v.is_finite())
        && action.yaw_rate_rad_s.is_finite()
        && action.camera.pitch_rad.is_finite()
        && action.camera.yaw_rad.is_finite()
}

/// The `[policy] model` value: a policy.onnx path, or the embedded model when absent.
pub fn model_source(path: Option<&Path>) -> PolicyModel {
    path.map_or(PolicyModel::Embedded, |p| {
        PolicyModel::File(p.to_path_buf())
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::bus::Validate;
    use crate::sim::runner::SimConfig;
    use crate::sim::training::{EnvConfig, TrainEnv};

    #[derive(Deserialize)]
    struct ParityStep {
        heatmap: Vec<f32>,
        depth: Vec<f32>,
        occupancy: Vec<f32>,
        state: Vec<f32>,
        hidden: Vec<f32>,
        action: Vec<f32>,
        hidden_out: Vec<f32>,
    }

    fn parity_steps() -> Vec<ParityStep> {
        #[derive(Deserialize)]
        struct Parity {
            steps: Vec<ParityStep>,
        }
        let path = concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/models/policy/export/parity.json"
        );
        let text = std::fs::read_to_string(path).unwrap();
        serde_json::from_str::<Parity>(&text).unwrap().steps
    }

    fn max_difference(a: &[f32], b: &[f32]) -> f32 {
        assert_eq!(a.len(), b.len());
        a.iter()
            .zip(b)
            .map(|(x, y)| (x - y).abs())
            .fold(0.0, f32::max)
    }

    /// The sim config's and flight.toml's gimbal, which the embedded model was trained for.
    const GIMBAL: ActionLimits = ActionLimits {
        max_speed_m_s: 2.0,
        max_yaw_rate_deg_s: 60.0,
        camera_pitch_limit_deg: 60.0,
        camera_yaw_limit_deg: 45.0,
    };

    #[test]
    fn a_model_trained_for_another_gimbal_range_is_refused_naming_both_ranges() {
        let limits = r#"{"camera_pitch_limit_deg": 60.0, "camera_yaw_limit_deg": 45.0}"#;
        check_trained_for("policy-recipe 2", Some(limits), &GIMBAL).unwrap();
        let narrow = ActionLimits {
            camera_pitch_limit_deg: 20.0,
            camera_yaw_limit_deg: 30.0,
            ..GIMBAL
        };
        let error = check_trained_for("policy-recipe 2", Some(limits), &narrow).unwrap_err();
        let message = format!("{error:#}");
        assert!(
            message.contains("trained for a gimbal of +-60 deg pitch and +-45 deg yaw")
                && message.contains("[policy.limits] gives +-20 deg pitch and +-30 deg yaw"),
            "{message}"
        );
        // Recipe 1's models flew the old sim config's range.
        let error = check_trained_for("policy-recipe 1", None, &GIMBAL).unwrap_err();
        let message = format!("{error:#}");
        assert!(
            message.contains("+-20 deg pitch and +-30 deg yaw")
                && message.contains("flies \"policy-recipe 2\" models"),
            "{message}"
        );
        let error = check_trained_for("policy-recipe 2", None, &GIMBAL).unwrap_err();
        assert!(format!("{error:#}").contains("`gazepilot.camera_limits` is missing"));
        let error = check_trained_for("policy-recipe 9", Some(limits), &GIMBAL).unwrap_err();
        assert!(format!("{error:#}").contains("expected \"policy-recipe 2\""));
    }

    fn embedded() -> LearnedPolicy {
        LearnedPolicy::load(&PolicyModel::Embedded, CameraMode::Active, &GIMBAL).unwrap()
    }

    fn training_observation(seed: u64) -> (TrainEnv, SplitPolicy) {
        let sim = SimConfig::default_config().unwrap();
        let env = TrainEnv::new(&sim, EnvConfig::default(), seed).unwrap();
        (env, sim.policy.reactive_policy().unwrap())
    }

    #[test]
    fn tract_reproduces_the_actions_pytorch_recorded_at_export_along_a_sequence() {
        let mut policy = embedded();
        for (i, step) in parity_steps().iter().enumerate() {
            let carried = max_difference(policy.hidden(), &step.hidden);
            assert!(
                carried < 1e-4,
                "step {i}: hidden carried in differs by {carried}"
            );
            let action = policy
                .step_features(&step.heatmap, &step.depth, &step.occupancy, &step.state)
                .unwrap();
            let (a, h) = (
                max_difference(&action, &step.action),
                max_difference(policy.hidden(), &step.hidden_out),
            );
            assert!(a < 1e-4 && h < 1e-4, "step {i}: action {a}, hidden {h}");
        }
        policy.reset_hidden();
        assert!(policy.hidden().iter().all(|&v| v == 0.0));
    }

    #[test]
    fn an_observation_flies_as_scaled_finite_actions_and_a_static_camera_looks_forward() {
        let (mut env, _) = training_observation(3);
        let mut active = embedded();
        let mut fixed =
            LearnedPolicy::load(&PolicyModel::Embedded, CameraMode::Static, &GIMBAL).unwrap();
        let obs = env.reset().unwrap().clone();
        let a = active.try_act(&obs).unwrap();
        assert!(is_finite(&a));
        // Within the trained scaling: 2 m/s per axis, 60 deg/s, 60 and 45 deg.
        assert!(a.velocity_m_s.amax() <= 2.0 + 1e-5);
        assert!(a.camera.yaw_rad.abs() <= 45f32.to_radians() + 1e-5);
        let s = fixed.try_act(&obs).unwrap();
        assert_eq!(s.camera, CameraAngles::default());
        assert_eq!(
            s.velocity_m_s, a.velocity_m_s,
            "the same network flies both"
        );
    }

    #[test]
    fn a_nan_or_an_observation_of_the_wrong_size_is_flown_by_the_reactive_policy() {
        let (mut env, reactive) = training_observation(5);
        let (_, mut reference) = training_observation(5);
        let mut policy = WithFallback::new(embedded(), reactive);
        let obs = env.reset().unwrap().clone();
        let flown = policy.act(&obs);
        assert!(is_finite(&flown));
        assert_eq!(policy.stats.fallbacks, 0);

        let mut poisoned = obs.clone();
        poisoned.goal_ned_m.x = f32::NAN;
        let flown = policy.act(&poisoned);
        assert_eq!(policy.stats.fallbacks, 1);
        assert!(policy
            .stats
            .last_reason
            .as_deref()
            .unwrap()
            .contains("not finite"));
        assert!(
            policy.learned.hidden().iter().all(|&v| v == 0.0),
            "state reset"
        );
        // The reactive policy flies it (here NaN too: the shaper then rejects it and the
        // supervisor holds, the failsafe path every policy has).
        let expected = reference.act(&poisoned);
        assert_eq!(format!("{flown:?}"), format!("{expected:?}"));

        let mut small = obs.clone();
        small.heatmap.truncate(10);
        policy.act(&small);
        assert_eq!(policy.stats.fallbacks, 2);
        let reason = policy.stats.last_reason.clone().unwrap();
        assert!(reason.contains("heatmap has 10 values"), "{reason}");
        // The next good observation is the network's again.
        policy.act(&obs);
        assert_eq!((policy.stats.steps, policy.stats.fallbacks), (4, 2));
    }

    #[test]
    fn the_shield_takes_out_the_networks_approach_to_what_boxes_the_vehicle_in() {
        let (mut env, reactive) = training_observation(7);
        let (_, reference) = training_observation(7);
        let config = SimConfig::default_config().unwrap().policy.reactive;
        let mut shielded =
            WithFallback::new(embedded(), reactive).shielded(SafetyFilter::new(config));
        let mut bare = WithFallback::new(embedded(), reference);
        let mut obs = env.reset().unwrap().clone();
        obs.map = None; // the obstacles below, in the grid only
        obs.occupancy.clear();
        // Free space: the shield changes nothing.
        let (a, b) = (shielded.act(&obs), bare.act(&obs));
        assert_eq!(format!("{a:?}"), format!("{b:?}"));
        // Boxed in at 0.35 m on every side (inside the 0.6 m safety radius): no horizontal
        // motion is left, the rest of the action is the network's.
        for k in 0..16 {
            let angle = k as f32 * std::f32::consts::PI / 8.0;
            for _ in 0..2 {
                obs.occupancy.insert(0.35 * angle.cos(), 0.35 * angle.sin());
            }
        }
        let (a, b) = (shielded.act(&obs), bare.act(&obs));
        assert!(
            b.velocity_m_s.xy().norm() > 1e-3,
            "the network would move: {b:?}"
        );
        assert!(a.velocity_m_s.xy().norm() < 0.01, "{a:?}");
        assert_eq!(a.velocity_m_s.z, b.velocity_m_s.z);
        assert_eq!((a.yaw_rate_rad_s, a.camera), (b.yaw_rate_rad_s, b.camera));
    }

    #[test]
    fn a_model_that_is_not_a_policy_export_is_refused_with_the_reason() {
        let gazelnn = std::fs::read(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/models/gazelnn/export/step.onnx"
        ))
        .unwrap();
        let error = LearnedPolicy::from_bytes(&gazelnn, CameraMode::Active, &GIMBAL)
            .err()
            .unwrap();
        assert!(
            format!("{error:#}").contains("metadata `gazepilot.recipe` is missing"),
            "{error:#}"
        );
        let error = LearnedPolicy::from_bytes(b"not onnx", CameraMode::Active, &GIMBAL)
            .err()
            .unwrap();
        assert!(format!("{error:#}").contains("not a readable ONNX graph"));
        let missing = PolicyModel::File("/nonexistent/policy.onnx".into());
        let error = LearnedPolicy::load(&missing, CameraMode::Active, &GIMBAL)
            .err()
            .unwrap();
        assert!(format!("{error:#}").contains("/nonexistent/policy.onnx"));
    }

    #[test]
    fn the_config_chooses_the_policy_and_a_missing_model_stops_before_flight() {
        let config: super::super::PolicyConfig =
            toml::from_str("kind = \"learned\"\nmodel = \"/nonexistent/policy.onnx\"\n").unwrap();
        assert_eq!(config.kind, super::super::PolicyKind::Learned);
        let issue = config.validate().unwrap_err();
        assert_eq!(issue.keys(), ["model"]);
        assert!(
            issue.to_string().contains("/nonexistent/policy.onnx"),
            "{issue}"
        );
        let error = config.policy().err().unwrap();
        assert!(format!("{error:#}").contains("/nonexistent/policy.onnx"));
        let embedded: super::super::PolicyConfig = toml::from_str("kind = \"learned\"\n").unwrap();
        assert!(embedded.policy().is_ok());
        assert!(toml::from_str::<super::super::PolicyConfig>("kind = \"clever\"\n").is_err());
    }
}
