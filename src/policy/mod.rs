//! The policy: from an [`Observation`] to an [`Action`] (vehicle velocity, yaw rate, camera aim).
//!
//! Pure code, run by the policy thread at 10 Hz:
//!
//! ```text
//! ObservationBuilder::build -> Policy::act -> ActionShaper::shape -> (LOCAL_NED setpoint, gimbal angles)
//!                                                   | NaN/inf: ActionRejected -> supervisor holds
//! ```
//!
//! A policy is a [`Navigator`] (where the vehicle goes) and a [`GazeController`] (where the
//! camera looks) side by side ([`SplitPolicy`]); the reactive parts are the baseline and the
//! fallback, and a learned policy replaces either part, or implements [`Policy`] whole. Frames are documented in [`crate::perception::frames`].

pub mod action;
pub mod features;
pub mod gaze;
pub mod learned;
pub mod navigator;
pub mod observation;
pub mod planner;
pub mod reactive;
pub mod safety;

use serde::{Deserialize, Serialize};

pub use action::{
    Action, ActionLimits, ActionRejected, ActionShaper, ActionSmoother, ShapedAction,
    VelocitySetpointNed,
};
pub use gaze::{ActiveGaze, GazeController, StaticGaze};
pub use navigator::{Motion, Navigator, PotentialField};
pub use observation::{Observation, ObservationBuilder, ObservationInputs, RobotState};
pub use reactive::{CameraMode, ReactiveConfig, SplitPolicy};

use crate::bus::{Checker, ConfigIssues, Validate};

/// Anything that turns observations into actions. `act` may return anything, NaN included:
/// [`ActionShaper`] is what makes an action safe to fly.
pub trait Policy {
    fn act(&mut self, obs: &Observation) -> Action;

    /// Forgets any state carried between steps (the supervisor calls it after a failsafe hold).
    fn reset(&mut self) {}
}

/// Which policy flies.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum PolicyKind {
    /// The hand-written baseline: potential-field navigator and fixation-following gaze.
    #[default]
    Reactive,
    /// The RL-trained network (models/policy), with the reactive policy as its fallback.
    Learned,
}

/// The `[policy]` config table.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PolicyConfig {
    pub kind: PolicyKind,
    /// The learned policy's policy.onnx; absent: the model built into the binary.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub model: Option<std::path::PathBuf>,
    /// `active` aims the camera at the predicted fixations, `static` keeps it forward.
    pub camera_mode: CameraMode,
    pub limits: ActionLimits,
    /// Weight of the newest action in the exponential smoothing, in (0, 1]; 1 = no smoothing.
    pub smoothing: f32,
    /// The learned policy's velocity passes through the reactive navigator's braking and
    /// contact guard (`policy::safety`); the reactive policy always flies with them.
    pub safety_filter: bool,
    pub reactive: ReactiveConfig,
}

impl Default for PolicyConfig {
    fn default() -> Self {
        Self {
            kind: PolicyKind::Reactive,
            model: None,
            camera_mode: CameraMode::Active,
            limits: ActionLimits::default(),
            smoothing: 0.5,
            safety_filter: true,
            reactive: ReactiveConfig::default(),
        }
    }
}

impl Validate for PolicyConfig {
    fn check(&self, check: &mut Checker<'_>) {
        if let Some(path) = &self.model {
            check.expect(
                path.is_file(),
                "model",
                path.display(),
                "an exported policy.onnx (models/policy), or no `model` for the embedded one",
            );
        }
        check.table("limits", &self.limits);
        check.positive("smoothing", self.smoothing, 1.0);
        check.table("reactive", &self.reactive);
    }
}

impl PolicyConfig {
    pub fn reactive_policy(&self) -> Result<SplitPolicy, ConfigIssues> {
        SplitPolicy::reactive(self.reactive, self.limits, self.camera_mode)
            .map_err(|e| e.within("reactive"))
    }

    /// The configured policy: the reactive one, or the learned one with the reactive one as its
    /// fallback. A learned model that cannot be loaded is an error here, before any flight.
    pub fn policy(&self) -> anyhow::Result<Box<dyn Policy + Send>> {
        let reactive = self
            .reactive_policy()
            .map_err(|e| anyhow::anyhow!("{}", e.within("policy")))?;
        Ok(match self.kind {
            PolicyKind::Reactive => Box::new(reactive),
            PolicyKind::Learned => {
                let source = learned::model_source(self.model.as_deref());
                let network =
                    learned::LearnedPolicy::load(&source, self.camera_mode, &self.limits)?;
                tracing::info!(model = ?source, "learned policy loaded");
                let policy = learned::WithFallback::new(network, reactive);
                match self.safety_filter {
                    true => Box::new(policy.shielded(safety::SafetyFilter::new(self.reactive))),
                    false => Box::new(policy),
                }
            }
        })
    }

    pub fn action_shaper(&self) -> Result<ActionShaper, ConfigIssues> {
        ActionShaper::new(self.limits, self.smoothing)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_config_is_valid_and_round_trips_through_toml() {
        let config = PolicyConfig::default();
        config.validate().unwrap();
        let back: PolicyConfig = toml::from_str(&toml::to_string(&config).unwrap()).unwrap();
        assert_eq!(back, config);
    }

    #[test]
    fn camera_mode_and_nested_errors_parse_from_toml() {
        let config: PolicyConfig =
            toml::from_str("camera_mode = \"static\"\n[limits]\ncamera_yaw_limit_deg = 200.0\n")
                .unwrap();
        assert_eq!(config.camera_mode, CameraMode::Static);
        let err = config.validate().unwrap_err();
        assert_eq!(err[0].key, "limits.camera_yaw_limit_deg");
        assert!(
            err.to_string().contains("200") && err.to_string().contains("180"),
            "{err}"
        );
        assert!(toml::from_str::<PolicyConfig>("camera_mode = \"sideways\"\n").is_err());
        let err = PolicyConfig {
            smoothing: 0.0,
            ..PolicyConfig::default()
        }
        .validate()
        .unwrap_err();
        assert_eq!(err[0].key, "smoothing");
    }
}
