//! The learned policy's training environment: simulated flights stepped at the policy rate on
//! one thread, without the runtime's threads, protocols or failsafes.
//!
//! A step takes the agent's [`Action`] and, in this order:
//! 1. shapes it with the runtime's own [`ActionShaper`] (limits, smoothing, the yaw-only
//!    frame), so training flies what flight would fly;
//! 2. advances the vehicle (velocity tracking, collisions) and the two camera servos (speed
//!    limit, lag, reading noise) for one policy period of physics steps;
//! 3. renders a frame at the camera's true pose and draws a *proxy* fixation heatmap from the
//!    salient surfaces in view (GazeLNN runs only in deployment, as in the paper);
//! 4. builds the next [`Observation`] with the runtime's [`ObservationBuilder`] from the depth,
//!    the heatmap, the true state and the servos' readings;
//! 5. scores it: the paper's R = r + l + p + h ([`RewardWeights`]).
//!
//! An episode is a world of the `random` layout drawn from its seed, flown for
//! `episode_steps` (150 = 15 s); a collision ends it, and it counts as a success when the
//! vehicle is within `goal_radius_m` of the goal at its end. Everything is a function of the
//! seed: two environments with one seed step identically.

use std::sync::Arc;

use anyhow::{Context, Result};
use nalgebra::Vector3;

use crate::attention::render_heatmap;
use crate::config::LogConfig;
use crate::gimbal::GimbalConfig;
use crate::perception::{BodyTilt, CameraAngles, DepthImageRef, HeatmapRef};
use crate::policy::{
    Action, ActionShaper, Observation, ObservationBuilder, ObservationInputs, RobotState,
};

use super::camera::camera_model;
use super::render::{CameraPose, GimbalMount, Intrinsics, RenderSettings, RenderedFrame, Renderer};
use super::rng::SplitMix64;
use super::runner::{raw_to_angle, runtime_config, SimConfig};
use super::servos::{ServoMotion, ServoParams};
use super::vehicle::{Vehicle, VehicleParams, VelocitySetpoint};
use super::world::{SurfaceKind, World, SURFACE_FIRST_OBJECT};

/// The reward's weights (the paper's R = r + l + p + h).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RewardWeights {
    /// r = w_r (d_{t-1} - d_t): progress toward the goal, per metre.
    pub progress: f32,
    /// l = -w_l ||a_t - a_{t-1}||^2 over the shaped action (m/s, rad/s, rad).
    pub smoothness: f32,
    /// p = -w_p while the nearest obstacle in the occupancy grid is closer than
    /// `safety_distance_m`.
    pub proximity: f32,
    pub safety_distance_m: f32,
    /// h = w_h sum(H exp(-alpha d^2)) / #(H > 0), d the pixel distance from the image centre.
    pub heatmap: f32,
    /// alpha, per square pixel of the observation's heatmap.
    pub heatmap_alpha: f32,
}

impl Default for RewardWeights {
    fn default() -> Self {
        Self {
            progress: 1.0,
            smoothness: 0.05,
            proximity: 0.5,
            safety_distance_m: 0.8,
            heatmap: 0.3,
            // exp(-alpha d^2) halves at 10 pixels of the 96x54 heatmap.
            heatmap_alpha: std::f32::consts::LN_2 / 100.0,
        }
    }
}

/// How the proxy heatmap is drawn: the centroids of the salient surfaces in view (posters and
/// bright objects), the largest first, each jittered, blurred as GazeLNN's heatmap is.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ProxyHeatmap {
    pub max_points: usize,
    /// A surface needs this many pixels of the rendered frame to count.
    pub min_pixels: usize,
    /// Each point moves by up to this many pixels of the heatmap, either way on each axis.
    pub jitter_px: f32,
}

impl Default for ProxyHeatmap {
    fn default() -> Self {
        Self {
            max_points: 3,
            min_pixels: 12,
            jitter_px: 5.0,
        }
    }
}

/// The environment's own settings; the vehicle, camera, servos, perception and action limits
/// come from the sim config, as in `gazepilot sim`.
#[derive(Debug, Clone, PartialEq)]
pub struct EnvConfig {
    /// A training layout (`random`); the named layouts are the test worlds.
    pub world: String,
    /// The rendered frame's size: by default the observation's own 96x54, so depth needs no
    /// downsampling (the sim's flights render 192x108 for GazeLNN).
    pub render_size: (u32, u32),
    pub episode_steps: u32,
    pub goal_radius_m: f64,
    pub reward: RewardWeights,
    pub proxy: ProxyHeatmap,
}

impl Default for EnvConfig {
    fn default() -> Self {
        Self {
            world: "random".into(),
            render_size: (96, 54),
            episode_steps: 150,
            goal_radius_m: 1.0,
            reward: RewardWeights::default(),
            proxy: ProxyHeatmap::default(),
        }
    }
}

/// The reward of one step, term by term.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct RewardTerms {
    pub progress: f32,
    pub smoothness: f32,
    pub proximity: f32,
    pub heatmap: f32,
}

impl RewardTerms {
    pub fn total(&self) -> f32 {
        self.progress + self.smoothness + self.proximity + self.heatmap
    }
}

/// What a step returns besides the new observation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Transition {
    pub reward: f32,
    pub terms: RewardTerms,
    /// A collision ended the episode.
    pub terminated: bool,
    /// The episode's steps are used up.
    pub truncated: bool,
    /// At the episode's end, within `goal_radius_m` of the goal.
    pub success: bool,
}

/// One training environment.
pub struct TrainEnv {
    env: EnvConfig,
    /// Seeds: this environment's base, and how many episodes it has started.
    seed: u64,
    episodes: u64,
    world: Arc<World>,
    vehicle: Vehicle,
    servos: [ServoMotion; 2],
    servo_params: ServoParams,
    gimbal: GimbalConfig,
    mount: GimbalMount,
    renderer: Renderer,
    rendered: RenderedFrame,
    perception: crate::perception::PerceptionConfig,
    builder: ObservationBuilder,
    shaper: ActionShaper,
    heatmap: Vec<f32>,
    heatmap_size: (usize, usize),
    heatmap_sigma: f32,
    jitter: SplitMix64,
    physics_steps: u32,
    physics_dt: f64,
    steps: u32,
    previous_action: [f32; 6],
    previous_distance: f64,
}

impl TrainEnv {
    /// An environment flying `sim`'s vehicle, camera and limits through episodes seeded from
    /// `seed`; call [`reset`](Self::reset) before the first step.
    pub fn new(sim: &SimConfig, env: EnvConfig, seed: u64) -> Result<Self> {
        sim.validate()?;
        World::check_layout(&env.world)?;
        let s = &sim.sim;
        let intrinsics = Intrinsics::d455(env.render_size.0, env.render_size.1)?;
        let mount = GimbalMount::default();
        let mut config = runtime_config(
            sim,
            sim.policy,
            "udpin:0.0.0.0:0".into(),
            std::path::Path::new("/dev/null"),
            &mount,
            Vector3::zeros(),
            LogConfig::default(),
        )?;
        config.perception.camera = camera_model(&intrinsics);
        let builder = ObservationBuilder::new(&config.perception)
            .map_err(|e| anyhow::anyhow!("perception: {}", e.within("perception")))?;
        let shaper = config
            .policy
            .action_shaper()
            .map_err(|e| anyhow::anyhow!("policy: {e}"))?;
        let steps_per_tick = ((1000.0 / s.step_ms as f64) / s.policy_hz).round() as u32;
        let world = Arc::new(World::generate(&env.world, seed)?);
        let servo_params = ServoParams {
            max_speed_counts_s: s.servo_max_speed_counts_s,
            noise_std_counts: s.servo_noise_std_counts,
        };
        let gimbal = config.gimbal.clone().expect("the sim config has a gimbal");
        let centre = gimbal.yaw.offset_counts;
        Ok(Self {
            vehicle: Vehicle::at_start(VehicleParams::default(), &world)?,
            servos: [
                ServoMotion::new(centre, servo_params, seed),
                ServoMotion::new(centre, servo_params, !seed),
            ],
            world,
            env,
            seed,
            episodes: 0,
            servo_params,
            gimbal,
            mount,
            renderer: Renderer::new(intrinsics, RenderSettings::default()),
            rendered: RenderedFrame::new(intrinsics),
            perception: config.perception,
            builder,
            shaper,
            heatmap: vec![
                0.0;
                config.attention.heatmap_width as usize
                    * config.attention.heatmap_height as usize
            ],
            heatmap_size: (
                config.attention.heatmap_width as usize,
                config.attention.heatmap_height as usize,
            ),
            heatmap_sigma: config.attention.heatmap_sigma,
            jitter: SplitMix64::new(seed ^ 0x6a09_e667_f3bc_c909),
            physics_steps: steps_per_tick.max(1),
            physics_dt: s.step_ms as f64 / 1000.0,
            steps: 0,
            previous_action: [0.0; 6],
            previous_distance: 0.0,
        })
    }

    /// Starts the next episode: a new world from the next seed, the vehicle at its start, the
    /// camera centred; returns the first observation.
    pub fn reset(&mut self) -> Result<&Observation> {
        let episode_seed = self
            .seed
            .wrapping_mul(0x9e37_79b9_7f4a_7c15)
            .wrapping_add(self.episodes);
        self.episodes += 1;
        self.world = Arc::new(World::generate(&self.env.world, episode_seed)?);
        self.vehicle = Vehicle::at_start(VehicleParams::default(), &self.world)?;
        let centre = self.gimbal.yaw.offset_counts;
        self.servos = [
            ServoMotion::new(centre, self.servo_params, episode_seed),
            ServoMotion::new(centre, self.servo_params, !episode_seed),
        ];
        self.jitter = SplitMix64::new(episode_seed ^ 0x6a09_e667_f3bc_c909);
        // Nothing remembered from the last episode: obstacle memory, action smoothing.
        self.builder = ObservationBuilder::new(&self.perception)
            .map_err(|e| anyhow::anyhow!("perception: {}", e.within("perception")))?;
        self.shaper.reset();
        self.steps = 0;
        self.previous_action = [0.0; 6];
        self.previous_distance = self.distance_to_goal();
        self.observe()
    }

    /// Flies `action` for one policy period; the new observation is [`observation`](Self::observation).
    pub fn step(&mut self, action: &Action) -> Result<Transition> {
        let state = *self.vehicle.state();
        let shaped = self
            .shaper
            .shape(action, state.yaw as f32)
            .map_err(|rejected| anyhow::anyhow!("unusable action: {rejected}"))?;
        let v = shaped.setpoint.velocity_ned_m_s;
        self.vehicle
            .set_setpoint(VelocitySetpoint {
                velocity: v.cast::<f64>(),
                yaw_rate: f64::from(shaped.setpoint.yaw_rate_rad_s),
            })
            .context("the shaped setpoint")?;
        let goals = [
            self.gimbal
                .yaw
                .calibration()
                .angle_to_raw(f64::from(shaped.camera.yaw_rad.to_degrees())),
            self.gimbal
                .pitch
                .calibration()
                .angle_to_raw(f64::from(shaped.camera.pitch_rad.to_degrees())),
        ];
        let collisions = self.vehicle.collisions();
        for _ in 0..self.physics_steps {
            self.vehicle.advance(&self.world, self.physics_dt);
            for (servo, goal) in self.servos.iter_mut().zip(goals) {
                servo.step(goal, self.physics_dt);
            }
        }
        self.steps += 1;
        let crashed = self.vehicle.collisions() > collisions;

        let applied = [
            v.x,
            v.y,
            v.z,
            shaped.setpoint.yaw_rate_rad_s,
            shaped.camera.pitch_rad,
            shaped.camera.yaw_rad,
        ];
        let smoothness: f32 = applied
            .iter()
            .zip(self.previous_action)
            .map(|(a, b)| (a - b).powi(2))
            .sum();
        self.previous_action = applied;
        let distance = self.distance_to_goal();
        let progress = (self.previous_distance - distance) as f32;
        self.previous_distance = distance;

        let w = self.env.reward;
        let obs = self.observe()?;
        let near = obs
            .occupancy
            .nearest_obstacle()
            .is_some_and(|o| o.distance_m < w.safety_distance_m);
        let terms = RewardTerms {
            progress: w.progress * progress,
            smoothness: -w.smoothness * smoothness,
            proximity: if near { -w.proximity } else { 0.0 },
            heatmap: w.heatmap * centred_attention(obs, w.heatmap_alpha),
        };
        let truncated = !crashed && self.steps >= self.env.episode_steps;
        Ok(Transition {
            reward: terms.total(),
            terms,
            terminated: crashed,
            truncated,
            success: truncated && distance <= self.env.goal_radius_m,
        })
    }

    /// The newest observation.
    pub fn observation(&self) -> &Observation {
        self.builder.observation()
    }

    /// The episode's world.
    pub fn world(&self) -> &World {
        &self.world
    }

    pub fn vehicle(&self) -> &Vehicle {
        &self.vehicle
    }

    /// Steps flown in this episode.
    pub fn steps(&self) -> u32 {
        self.steps
    }

    fn distance_to_goal(&self) -> f64 {
        (self.vehicle.state().position - self.world.goal)
            .xy()
            .norm()
    }

    /// Renders the camera's view, draws the proxy heatmap and builds the observation.
    fn observe(&mut self) -> Result<&Observation> {
        let state = *self.vehicle.state();
        let calibration = [
            self.gimbal.yaw.calibration(),
            self.gimbal.pitch.calibration(),
        ];
        let [pan, tilt] =
            [0, 1].map(|i| raw_to_angle(&calibration[i], self.servos[i].position()).to_radians());
        let pose = CameraPose::on_gimbal(state.position, state.yaw, pan, tilt, &self.mount);
        self.renderer
            .render_into(&self.world, &pose, &mut self.rendered)
            .map_err(|e| anyhow::anyhow!("rendering: {e}"))?;
        self.draw_proxy_heatmap();
        // The policy sees the servos as their potentiometers report them: noisy, in counts.
        let readings = [0, 1].map(|i| {
            let raw = self.servos[i].reading();
            calibration[i].raw_to_angle(raw) as f32
        });
        let (roll, pitch, _) = self.vehicle.attitude().euler_angles();
        let intrinsics = self.rendered.intrinsics;
        let depth =
            DepthImageRef::new(intrinsics.width, intrinsics.height, &self.rendered.depth_mm)?;
        let (hw, hh) = self.heatmap_size;
        let heatmap = HeatmapRef::new(hw as u32, hh as u32, &self.heatmap)?;
        let obs = self.builder.build(ObservationInputs {
            depth,
            heatmap: Some(heatmap),
            state: RobotState {
                position_ned_m: state.position.cast(),
                velocity_ned_m_s: state.velocity.cast(),
                yaw_rad: state.yaw as f32,
                tilt: BodyTilt {
                    roll_rad: roll as f32,
                    pitch_rad: pitch as f32,
                },
            },
            goal_ned_m: self.world.goal.cast(),
            camera: CameraAngles {
                yaw_rad: readings[0].to_radians(),
                pitch_rad: readings[1].to_radians(),
            },
        })?;
        Ok(obs)
    }

    /// The proxy heatmap at the heatmap's size, over the colour frame.
    fn draw_proxy_heatmap(&mut self) {
        let intrinsics = self.rendered.intrinsics;
        let (w, h) = (intrinsics.width as usize, intrinsics.height as usize);
        // Pixel count and coordinate sums of each salient surface in view.
        let mut salient: Vec<(u16, usize, f64, f64)> = Vec::new();
        for (i, &surface) in self.rendered.surface.iter().enumerate() {
            if surface < SURFACE_FIRST_OBJECT
                || !matches!(
                    self.world.surface_kind(surface),
                    Some(SurfaceKind::Poster | SurfaceKind::Salient)
                )
            {
                continue;
            }
            let (x, y) = ((i % w) as f64, (i / w) as f64);
            match salient.iter_mut().find(|s| s.0 == surface) {
                Some(entry) => {
                    entry.1 += 1;
                    entry.2 += x;
                    entry.3 += y;
                }
                None => salient.push((surface, 1, x, y)),
            }
        }
        let proxy = self.env.proxy;
        salient.retain(|s| s.1 >= proxy.min_pixels);
        // The largest first; the surface id breaks ties, so the order is the same every run.
        salient.sort_by(|a, b| b.1.cmp(&a.1).then(a.0.cmp(&b.0)));
        let (hw, hh) = self.heatmap_size;
        let (sx, sy) = (hw as f32 / w as f32, hh as f32 / h as f32);
        let jitter = &mut self.jitter;
        let points: Vec<[f32; 2]> = salient
            .iter()
            .take(proxy.max_points)
            .map(|&(_, n, x, y)| {
                let (cx, cy) = ((x / n as f64) as f32 * sx, (y / n as f64) as f32 * sy);
                let dx = jitter.range(-1.0, 1.0) as f32 * proxy.jitter_px;
                let dy = jitter.range(-1.0, 1.0) as f32 * proxy.jitter_px;
                [cx + dx, cy + dy]
            })
            .collect();
        render_heatmap(
            points,
            hw,
            hh,
            self.heatmap_sigma * hw as f32,
            &mut self.heatmap,
        );
    }
}

/// h's sum: how much of the heatmap lies near the image centre, per lit pixel.
fn centred_attention(obs: &Observation, alpha: f32) -> f32 {
    let (w, h) = (obs.depth.width() as usize, obs.depth.height() as usize);
    let (cx, cy) = ((w as f32 - 1.0) / 2.0, (h as f32 - 1.0) / 2.0);
    let (mut sum, mut lit) = (0.0f32, 0usize);
    for (i, &value) in obs.heatmap.iter().enumerate() {
        if value > 1e-3 {
            let (dx, dy) = ((i % w) as f32 - cx, (i / w) as f32 - cy);
            sum += value * (-alpha * (dx * dx + dy * dy)).exp();
            lit += 1;
        }
    }
    if lit == 0 {
        0.0
    } else {
        sum / lit as f32
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::policy::Policy;

    fn env(seed: u64) -> TrainEnv {
        let sim = SimConfig::default_config().unwrap();
        TrainEnv::new(&sim, EnvConfig::default(), seed).unwrap()
    }

    /// Forward (x) at `speed` m/s in the body frame, the camera centred.
    fn forward(speed: f32) -> Action {
        Action {
            velocity_m_s: Vector3::new(speed, 0.0, 0.0),
            ..Action::HOLD
        }
    }

    /// Flies `actions` from a reset; the transitions and the observations' heatmap sums.
    fn rollout(env: &mut TrainEnv, actions: &[Action]) -> Vec<(Transition, f32, Vector3<f32>)> {
        env.reset().unwrap();
        actions
            .iter()
            .map(|a| {
                let t = env.step(a).unwrap();
                let obs = env.observation();
                (t, obs.heatmap.iter().sum(), obs.state.position_ned_m)
            })
            .collect()
    }

    #[test]
    fn one_seed_flies_the_same_episode_twice_and_another_seed_does_not() {
        let actions: Vec<Action> = (0..20)
            .map(|i| Action {
                yaw_rate_rad_s: if i < 10 { 0.3 } else { -0.3 },
                ..forward(0.6)
            })
            .collect();
        let first = rollout(&mut env(5), &actions);
        assert_eq!(first, rollout(&mut env(5), &actions));
        assert_ne!(first, rollout(&mut env(6), &actions));
        // Episodes of one environment differ: each reset draws the next world.
        let mut one = env(5);
        rollout(&mut one, &actions);
        assert_ne!(first, rollout(&mut one, &actions));
    }

    #[test]
    fn hovering_earns_nothing_and_jerking_the_action_costs() {
        let mut env = env(2);
        let still = rollout(&mut env, &[Action::HOLD; 5]);
        for (t, ..) in &still {
            assert!(t.terms.progress.abs() < 1e-3, "{t:?}");
            assert_eq!(t.terms.smoothness, 0.0);
        }
        let jerky: Vec<Action> = (0..6)
            .map(|i| Action {
                yaw_rate_rad_s: if i % 2 == 0 { 1.0 } else { -1.0 },
                ..Action::HOLD
            })
            .collect();
        let costs: Vec<f32> = rollout(&mut env, &jerky)
            .iter()
            .map(|(t, ..)| t.terms.smoothness)
            .collect();
        assert!(costs[1..].iter().all(|&c| c < -0.01), "{costs:?}");
    }

    #[test]
    fn flying_at_a_wall_ends_the_episode_with_the_proximity_penalty_first() {
        let mut env = env(3);
        let run = rollout(&mut env, &[forward(2.0); 150]);
        let end = run
            .iter()
            .position(|(t, ..)| t.terminated)
            .expect("straight ahead at 2 m/s hits something within 15 s");
        assert!(env.vehicle().collisions() > 0);
        assert!(!run[end].0.truncated && !run[end].0.success);
        assert!(
            run[..=end].iter().any(|(t, ..)| t.terms.proximity < 0.0),
            "no proximity penalty before the crash"
        );
    }

    #[test]
    fn episodes_end_after_their_steps_and_the_reactive_expert_reaches_some_goals() {
        let sim = SimConfig::default_config().unwrap();
        let mut expert = sim.policy.reactive_policy().unwrap();
        let mut env = TrainEnv::new(&sim, EnvConfig::default(), 11).unwrap();
        let (mut successes, mut progress) = (0, 0.0f32);
        for _ in 0..4 {
            expert.reset();
            let mut obs = env.reset().unwrap().clone();
            loop {
                let t = env.step(&expert.act(&obs)).unwrap();
                progress += t.terms.progress;
                obs = env.observation().clone();
                if t.terminated || t.truncated {
                    assert!(t.terminated || env.steps() == 150);
                    successes += usize::from(t.success);
                    break;
                }
            }
        }
        assert!(successes >= 1, "the expert reached no goal in 4 episodes");
        assert!(progress > 10.0, "{progress}");
    }

    #[test]
    fn the_proxy_heatmap_lights_where_salient_surfaces_are_in_view() {
        let mut env = env(4);
        let mut seen_lit = false;
        env.reset().unwrap();
        for _ in 0..40 {
            env.step(&Action {
                yaw_rate_rad_s: 0.8,
                ..Action::HOLD
            })
            .unwrap();
            let salient = env.rendered.surface.iter().any(|&s| {
                matches!(
                    env.world.surface_kind(s),
                    Some(SurfaceKind::Poster | SurfaceKind::Salient)
                )
            });
            let peak = env.heatmap.iter().copied().fold(0.0f32, f32::max);
            if !salient {
                assert_eq!(peak, 0.0);
            }
            seen_lit |= peak > 0.9;
        }
        assert!(
            seen_lit,
            "turning on the spot never saw a poster or a bright object"
        );
    }
}
