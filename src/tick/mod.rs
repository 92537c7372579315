//! The flight core: one cycle's decision as a single-threaded function of plain data and time.
//!
//! ```text
//! Core::tick(&TickInputs, now) -> TickOutputs
//!   failsafe (ages, health, rejected actions) -> hold or fly
//!   every policy period, when flying: observation -> policy -> action shaper
//!   -> velocity setpoint + gimbal goal (hold: zero velocity, gimbal centred)
//! ```
//!
//! It owns what carries over between cycles (the policy's state, the smoother, the failsafe
//! state machine, the goal, which heatmap was used) and its buffers, allocated once. Executors
//! decide when it runs and where its inputs come from: the flight executor ([`crate::pipeline`])
//! samples latest-value slots on a thread, the lock-step simulator ([`crate::sim::lockstep`])
//! calls it with a manual clock. The same inputs at the same times give the same outputs.

pub mod failsafe;

use std::panic::{catch_unwind, AssertUnwindSafe};
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::Result;
use nalgebra::Vector3;

use crate::bus::Stamped;
use crate::camera::Frame;
use crate::config::Config;
use crate::flight::{FlightHealth, Telemetry, VelocityCommand};
use crate::gimbal::{GimbalCommand, GimbalFeedback};
use crate::perception::{BodyTilt, CameraAngles, CameraModelConfig, HeatmapRef};
use crate::policy::{ActionShaper, ObservationBuilder, ObservationInputs, Policy, RobotState};
use crate::time::Stopwatch;
use failsafe::{Failsafe, FailsafeEvent, Inputs as FailsafeInputs};

/// A policy the core can own (and a flight executor can move to its thread).
pub type BoxedPolicy = Box<dyn Policy + Send>;

/// A camera frame and when it arrived. Shared, so a recorder keeps it without a copy.
#[derive(Clone, Copy)]
pub struct FrameInput<'a> {
    pub frame: &'a Arc<Frame>,
    pub at: Instant,
}

/// GazeLNN's newest output: the frame it saw, its heatmap, when it was published.
#[derive(Clone, Copy)]
pub struct AttentionInput<'a> {
    pub frame: FrameInput<'a>,
    /// `[attention] heatmap_width x heatmap_height`, row-major.
    pub heatmap: &'a [f32],
    /// The scanpath in the frame's colour pixels (for recordings; the core reads the heatmap).
    pub fixations: &'a [[f32; 2]],
    pub at: Instant,
}

/// The newest value of every input at the time of a tick; `None`: nothing received yet.
#[derive(Clone, Copy, Default)]
pub struct TickInputs<'a> {
    pub frame: Option<FrameInput<'a>>,
    pub attention: Option<AttentionInput<'a>>,
    pub telemetry: Option<&'a Telemetry>,
    /// The MAVLink link's view of PX4.
    pub flight: Option<FlightHealth>,
    pub servo: Option<&'a Stamped<GimbalFeedback>>,
    /// The mission's current waypoint (NED metres), when a planner hands one on.
    pub waypoint: Option<Vector3<f32>>,
    /// A thread of the executor failed: hold for the rest of the run.
    pub thread_failed: bool,
}

/// A setpoint and a gimbal goal, to be sent together.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Command {
    pub velocity: VelocityCommand,
    pub gimbal: GimbalCommand,
}

impl Command {
    /// Zero velocity, zero yaw rate, the gimbal centred.
    pub fn hold(stamp: Instant) -> Self {
        Self {
            velocity: VelocityCommand::hold(stamp),
            gimbal: GimbalCommand::default(),
        }
    }
}

/// Wall-clock cost of one policy step's stages, and the age of the frame it acted on.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct StepTiming {
    pub observation: Duration,
    pub policy: Duration,
    pub shaping: Duration,
    /// Frame arrival to the command, on the core's clock.
    pub end_to_end: Duration,
}

/// What one tick decided.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct TickOutputs {
    /// The policy's output is replaced by hold.
    pub holding: bool,
    /// The failing checks (see [`failsafe::reason`]).
    pub reasons: u32,
    /// A new command: every policy period, and at once when a hold begins.
    pub command: Option<Command>,
    /// A policy period came due this tick (flown or held).
    pub policy_step: bool,
    /// That step was flown as hold.
    pub held_step: bool,
    /// Why the step's observation or action was unusable (the failsafe then holds).
    pub rejected: Option<String>,
    /// The policy panicked (latched: hold for the rest of the run).
    pub policy_panic: Option<String>,
    pub timing: Option<StepTiming>,
}

/// The per-cycle decision and everything it carries between cycles.
pub struct Core {
    builder: ObservationBuilder,
    policy: BoxedPolicy,
    shaper: ActionShaper,
    failsafe: Failsafe,
    events: Vec<FailsafeEvent>,
    policy_period: Duration,
    next_policy_step: Option<Instant>,
    goal: Vector3<f32>,
    attention_enabled: bool,
    gimbal_enabled: bool,
    heatmap_size: (u32, u32),
    /// When the attention output used last was published: each heatmap steers the camera once.
    last_attention: Option<Instant>,
    last_rejected: Option<Instant>,
    was_holding: bool,
    policy_failed: bool,
}

impl Core {
    /// The core of `config` (validated by the caller), started at `started`. `camera` replaces
    /// `[perception] camera` when the source knows its own intrinsics; `policy` replaces the
    /// configured reactive one.
    pub fn new(
        config: &Config,
        camera: Option<CameraModelConfig>,
        policy: Option<BoxedPolicy>,
        started: Instant,
    ) -> Result<Self> {
        let mut perception = config.perception.clone();
        if let Some(model) = camera {
            perception.camera = model;
        }
        let builder = ObservationBuilder::new(&perception)
            .map_err(|e| anyhow::anyhow!("perception: {}", e.within("perception")))?;
        let policy: BoxedPolicy = match policy {
            Some(policy) => policy,
            None => config.policy.policy()?,
        };
        let shaper = config
            .policy
            .action_shaper()
            .map_err(|e| anyhow::anyhow!("{}", e.within("policy")))?;
        Ok(Self {
            builder,
            policy,
            shaper,
            failsafe: Failsafe::new(config.failsafe, started),
            events: Vec::with_capacity(16),
            policy_period: Duration::from_secs_f64(1.0 / config.runtime.policy_rate_hz),
            next_policy_step: None,
            goal: Vector3::from(config.runtime.goal_ned_m),
            attention_enabled: config.attention.enabled,
            gimbal_enabled: config.gimbal.is_some(),
            heatmap_size: config.attention.heatmap_size(),
            last_attention: None,
            last_rejected: None,
            was_holding: true,
            policy_failed: false,
        })
    }

    /// How often the policy steps.
    pub fn policy_period(&self) -> Duration {
        self.policy_period
    }

    /// What the last flown policy step observed.
    pub fn observation(&self) -> &crate::policy::Observation {
        self.builder.observation()
    }

    /// The failsafe transitions of the last tick.
    pub fn events(&self) -> &[FailsafeEvent] {
        &self.events
    }

    /// One cycle at `now`.
    pub fn tick(&mut self, inputs: &TickInputs, now: Instant) -> TickOutputs {
        self.events.clear();
        let failsafe_inputs = FailsafeInputs {
            now,
            camera_at: inputs.frame.map(|f| f.at),
            attention_at: inputs.attention.map(|a| a.at),
            attention_enabled: self.attention_enabled,
            telemetry_at: inputs.telemetry.and_then(Telemetry::last_pose),
            flight: inputs.flight,
            servo: inputs.servo.map(|s| (s.at, s.value.servo_timeout())),
            gimbal_enabled: self.gimbal_enabled,
            last_action_rejected: self.last_rejected,
            thread_failed: inputs.thread_failed || self.policy_failed,
        };
        let holding = self.failsafe.update(&failsafe_inputs, &mut self.events);
        // Both ways: what the policy learned before a hold is stale, and what it would see
        // during one must not shape the flight that follows.
        let hold_began = holding && !self.was_holding;
        if holding != self.was_holding {
            self.policy.reset();
            self.shaper.reset();
        }
        self.was_holding = holding;
        if let Some(waypoint) = inputs.waypoint {
            self.goal = waypoint;
        }
        let mut out = TickOutputs {
            holding,
            reasons: self.failsafe.reasons(),
            ..TickOutputs::default()
        };
        let due = self.next_policy_step.is_none_or(|at| now >= at);
        if due {
            let next = self
                .next_policy_step
                .map_or(now, |at| at + self.policy_period);
            self.next_policy_step = Some(next.max(now));
            out.policy_step = true;
            let flown = if holding {
                None
            } else {
                match catch_unwind(AssertUnwindSafe(|| self.step(inputs, now, &mut out))) {
                    Ok(flown) => flown,
                    Err(payload) => {
                        self.policy_failed = true;
                        out.policy_panic = Some(panic_message(&*payload));
                        None
                    }
                }
            };
            out.held_step = flown.is_none();
            out.command = Some(flown.unwrap_or_else(|| Command::hold(now)));
        } else if hold_began {
            out.command = Some(Command::hold(now));
        }
        out
    }

    fn reject(&mut self, now: Instant, out: &mut TickOutputs, why: String) -> Option<Command> {
        self.last_rejected = Some(now);
        out.rejected = Some(why);
        None
    }

    /// One policy step from the newest inputs; `None` when there is nothing to act on or the
    /// action was unusable.
    fn step(
        &mut self,
        inputs: &TickInputs,
        now: Instant,
        out: &mut TickOutputs,
    ) -> Option<Command> {
        // A heatmap is used once: the policy aims relative to the current camera angles, so an
        // old one would repeat the same turn. Without a fresh one, the newest frame's depth and
        // no heatmap (the camera holds where it is).
        let fresh = if self.attention_enabled {
            let attention = inputs.attention?;
            (self.last_attention != Some(attention.at)).then_some(attention)
        } else {
            None
        };
        let (frame, heatmap) = match fresh {
            Some(attention) => {
                self.last_attention = Some(attention.at);
                (attention.frame, Some(attention.heatmap))
            }
            None => (inputs.frame?, None),
        };
        let telemetry = inputs.telemetry.copied().unwrap_or_default();
        let (roll, pitch, _) = telemetry.attitude.euler_angles();
        let state = RobotState {
            position_ned_m: telemetry.position_ned,
            velocity_ned_m_s: telemetry.velocity_ned,
            yaw_rad: telemetry.yaw,
            tilt: BodyTilt {
                roll_rad: roll,
                pitch_rad: pitch,
            },
        };
        let camera = inputs.servo.and_then(|s| s.value.angles_deg()).map_or(
            CameraAngles::CENTRED,
            |(yaw, pitch)| CameraAngles {
                pitch_rad: (pitch as f32).to_radians(),
                yaw_rad: (yaw as f32).to_radians(),
            },
        );
        let watch = Stopwatch::start();
        let depth = match frame.frame.depth_image() {
            Ok(depth) => depth,
            Err(error) => return self.reject(now, out, error.to_string()),
        };
        let (hw, hh) = self.heatmap_size;
        let heatmap = heatmap.and_then(|h| HeatmapRef::new(hw, hh, h).ok());
        let built = self.builder.build(ObservationInputs {
            depth,
            heatmap,
            state,
            goal_ned_m: self.goal,
            camera,
        });
        let obs = match built {
            Ok(obs) => obs,
            Err(error) => return self.reject(now, out, error.to_string()),
        };
        let observation = watch.elapsed();
        let raw = self.policy.act(obs);
        let policy = watch.elapsed() - observation;
        let shaped = self.shaper.shape(&raw, state.yaw_rad);
        out.timing = Some(StepTiming {
            observation,
            policy,
            shaping: watch.elapsed() - observation - policy,
            end_to_end: now.saturating_duration_since(frame.at),
        });
        match shaped {
            Ok(shaped) => {
                let v = shaped.setpoint.velocity_ned_m_s;
                Some(Command {
                    velocity: VelocityCommand {
                        vn: v.x,
                        ve: v.y,
                        vd: v.z,
                        yaw_rate: shaped.setpoint.yaw_rate_rad_s,
                        stamp: now,
                    },
                    gimbal: GimbalCommand {
                        yaw_deg: f64::from(shaped.camera.yaw_rad.to_degrees()),
                        pitch_deg: f64::from(shaped.camera.pitch_rad.to_degrees()),
                    },
                })
            }
            Err(rejected) => self.reject(now, out, rejected.to_string()),
        }
    }
}

/// The text of a panic payload.
pub fn panic_message(payload: &(dyn std::any::Any + Send)) -> String {
    payload
        .downcast_ref::<&str>()
        .map(|s| s.to_string())
        .or_else(|| payload.downcast_ref::<String>().cloned())
        .unwrap_or_else(|| "non-string panic payload".to_string())
}
