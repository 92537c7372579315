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
//! 5. scores it: the paper's R = r + l + p + h ([`RewardWeights`]), plus an exploration term
//!    for the voxels the camera maps first, when its weights are set (0 by default).
//!
//! An episode is a world of the `random` layout drawn from its seed, flown for at most
//! `episode_steps` (150 = 15 s). As in `gazepilot sim`, the policy's goal is the waypoint of a
//! planned [`Route`] [`LOOKAHEAD_M`](super::route::LOOKAHEAD_M) ahead, so a learned policy
//! trains on the goals it is flown with, and the progress reward's d is the route still to fly.
//! The arrival, within the sim's `goal_radius_m` of the goal, ends an episode as a success. A
//! collision costs [`RewardWeights::collision`] and the flight goes on from where the vehicle
//! was last free (it moves again once commanded away), as a mission in `gazepilot sim` does; so
//! the policy meets the states after a contact ([`EnvConfig::end_on_collision`] ends the
//! episode there instead). Everything is a function of the seed: two environments with one
//! seed step identically.

use std::sync::Arc;

use anyhow::{Context, Result};
use nalgebra::Vector3;

use crate::attention::render_heatmap;
use crate::bus::{Checker, Validate};
use crate::config::LogConfig;
use crate::gimbal::GimbalConfig;
use crate::perception::{BodyTilt, CameraAngles, DepthImageRef, HeatmapRef, PerceptionConfig};
use crate::policy::safety::SafetyFilter;
use crate::policy::{
    Action, ActionLimits, ActionShaper, Observation, ObservationBuilder, ObservationInputs, Policy,
    RobotState, SplitPolicy,
};

pub use crate::policy::features::{
    normalised_action, scaled_action, write_features, FeaturesMut, ObservationShape, ACTION_DIM,
    OCCUPANCY_CHANNELS, STATE_DIM,
};

use super::camera::camera_model;
use super::render::{CameraPose, GimbalMount, Intrinsics, RenderSettings, RenderedFrame, Renderer};
use super::rng::SplitMix64;
use super::route::Route;
use super::runner::{raw_to_angle, runtime_config, SimConfig};
use super::servos::{ServoMotion, ServoParams};
use super::vehicle::{Vehicle, VehicleParams, VelocitySetpoint};
use super::voxels::{HeatmapMask, VoxelStatistics};
use super::world::{World, SURFACE_FIRST_OBJECT};

/// The reward's weights (the paper's R = r + l + p + h).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RewardWeights {
    /// r = w_r (d_{t-1} - d_t): progress along the route to the goal, per metre.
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
    /// -w_c for each new collision (a vehicle pressed against a wall counts once).
    pub collision: f32,
    /// e = w_f (new fixation-grid voxels) + w_v (new voxels) this step: what the camera maps
    /// that it had not seen in the episode (the sim's Table IV counts, not in the paper's R,
    /// whose h is earned as well by flying toward what is salient as by turning to it).
    pub new_fixation_voxel: f32,
    pub new_voxel: f32,
    /// i = w_i max(0, known_t - known_{t-1}) - w_u unknown_near_t, with the map on: the
    /// predecessor's information gain (w_i = 100 there) on the fraction of the map's window
    /// seen ([`VoxelMap::known_fraction`](crate::perception::map::VoxelMap::known_fraction),
    /// never paid for what a scrolling window forgot), and its penalty for unknown space next
    /// to the robot, here the unseen fraction of the voxels within
    /// [`UNKNOWN_NEAR_RADIUS_M`] of the vehicle and the occupancy band's height.
    pub information_gain: f32,
    pub unknown_near: f32,
}

/// How far round the vehicle [`RewardWeights::unknown_near`] looks, metres.
pub const UNKNOWN_NEAR_RADIUS_M: f32 = 1.0;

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
            // Three metres of progress: more than a scrape past a door frame could gain.
            collision: 3.0,
            // Off: the paper's R. The reactive expert maps 6-9 new fixation-grid voxels and
            // 11-29 new voxels a step in the training rooms, against 0.04-0.1 of progress.
            new_fixation_voxel: 0.0,
            new_voxel: 0.0,
            // Off: the paper's R. `[env] information_gain = 100.0` in recipe.toml is the
            // predecessor's.
            information_gain: 0.0,
            unknown_near: 0.0,
        }
    }
}

/// Every weight a finite number (0 turns its term off).
impl Validate for RewardWeights {
    fn check(&self, check: &mut Checker<'_>) {
        let weights = [
            ("progress", self.progress),
            ("smoothness", self.smoothness),
            ("proximity", self.proximity),
            ("safety_distance_m", self.safety_distance_m),
            ("heatmap", self.heatmap),
            ("heatmap_alpha", self.heatmap_alpha),
            ("collision", self.collision),
            ("new_fixation_voxel", self.new_fixation_voxel),
            ("new_voxel", self.new_voxel),
            ("information_gain", self.information_gain),
            ("unknown_near", self.unknown_near),
        ];
        for (key, weight) in weights {
            check.expect(weight.is_finite(), key, weight, "a finite reward weight");
        }
    }
}

impl RewardWeights {
    /// Whether the exploration term is paid: only then is every depth pixel mapped into the
    /// episode's voxel grids.
    fn pays_exploration(&self) -> bool {
        self.new_fixation_voxel != 0.0 || self.new_voxel != 0.0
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
    pub reward: RewardWeights,
    pub proxy: ProxyHeatmap,
    /// A collision ends the episode (the env before collisions were flown through).
    pub end_on_collision: bool,
}

impl Default for EnvConfig {
    fn default() -> Self {
        Self {
            world: "random".into(),
            render_size: (96, 54),
            episode_steps: 150,
            reward: RewardWeights::default(),
            proxy: ProxyHeatmap::default(),
            end_on_collision: false,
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
    pub collision: f32,
    pub exploration: f32,
    pub information: f32,
}

impl RewardTerms {
    pub fn total(&self) -> f32 {
        self.progress
            + self.smoothness
            + self.proximity
            + self.heatmap
            + self.collision
            + self.exploration
            + self.information
    }
}

/// What a step returns besides the new observation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Transition {
    pub reward: f32,
    pub terms: RewardTerms,
    /// The arrival (or, with [`EnvConfig::end_on_collision`], a collision) ended the episode.
    pub terminated: bool,
    /// The episode's steps are used up.
    pub truncated: bool,
    /// The vehicle arrived: within the sim's `goal_radius_m` of the goal.
    pub success: bool,
    /// The vehicle hit something in this step.
    pub collided: bool,
}

/// What an episode's seed draws: the world, the vehicle at its start, the camera servos
/// centred with their noise, and the proxy heatmap's jitter.
struct Episode {
    world: Arc<World>,
    salient: SalientSurfaces,
    vehicle: Vehicle,
    /// The route whose waypoints the policy is given as its goal, as in `gazepilot sim`.
    route: Route,
    servos: [ServoMotion; 2],
    jitter: SplitMix64,
    /// What the camera has mapped so far, for the exploration term.
    voxels: VoxelStatistics,
}

/// Which surface ids of a world are salient (posters and salient objects), looked up for
/// every pixel of the proxy heatmap.
#[derive(Debug, Clone, Default)]
struct SalientSurfaces(Vec<bool>);

impl SalientSurfaces {
    fn of(world: &World) -> Self {
        let ids = 0..SURFACE_FIRST_OBJECT as usize + world.objects.len();
        Self(ids.map(|id| world.is_salient(id as u16)).collect())
    }

    fn contains(&self, surface: u16) -> bool {
        self.0.get(usize::from(surface)).copied().unwrap_or(false)
    }
}

impl Episode {
    fn start(
        layout: &str,
        servo: ServoParams,
        centre: u16,
        voxel_size_m: f64,
        seed: u64,
    ) -> Result<Self> {
        let world = Arc::new(World::generate(layout, seed)?);
        let params = VehicleParams::default();
        Ok(Self {
            salient: SalientSurfaces::of(&world),
            vehicle: Vehicle::at_start(params, &world)?,
            route: Route::plan(&world, params.radius)
                .with_context(|| format!("world {layout} seed {seed} has no free route"))?,
            servos: [
                ServoMotion::new(centre, servo, seed),
                ServoMotion::new(centre, servo, !seed),
            ],
            jitter: SplitMix64::new(seed ^ 0x6a09_e667_f3bc_c909),
            voxels: VoxelStatistics::new(voxel_size_m)?,
            world,
        })
    }
}

fn observation_builder(perception: &PerceptionConfig) -> Result<ObservationBuilder> {
    ObservationBuilder::new(perception)
        .map_err(|e| anyhow::anyhow!("perception: {}", e.within("perception")))
}

/// One training environment.
pub struct TrainEnv {
    env: EnvConfig,
    /// Seeds: this environment's base, and how many episodes it has started.
    seed: u64,
    episodes: u64,
    episode: Episode,
    goal_radius_m: f64,
    servo_params: ServoParams,
    gimbal: GimbalConfig,
    mount: GimbalMount,
    renderer: Renderer,
    rendered: RenderedFrame,
    perception: PerceptionConfig,
    builder: ObservationBuilder,
    shaper: ActionShaper,
    /// The runtime's shield over a learned policy's velocity (`[policy] safety_filter`), so
    /// that a learner trains in the states it will fly into; the expert's velocity has passed
    /// it already, and a second pass removes only an approach the first turned toward.
    shield: Option<SafetyFilter>,
    /// The reactive policy, for behaviour cloning and as the baseline.
    expert: SplitPolicy,
    heatmap: Vec<f32>,
    heatmap_size: (usize, usize),
    heatmap_sigma: f32,
    /// The sim's voxel edge and the heatmap level that makes a pixel fixated (Table IV).
    voxel_size_m: f64,
    fixation_threshold: f32,
    /// Voxels, then fixation-grid voxels, that the newest frame mapped for the first time.
    new_voxels: [usize; 2],
    physics_steps: u32,
    physics_dt: f64,
    steps: u32,
    previous_action: [f32; 6],
    /// The route still to fly at the last step (the progress reward's d).
    previous_distance: f64,
    /// The map's known fraction at the last step (the information gain's known_{t-1}).
    previous_known: f32,
}

impl TrainEnv {
    /// An environment flying `sim`'s vehicle, camera and limits through episodes seeded from
    /// `seed`; call [`reset`](Self::reset) before the first step.
    pub fn new(sim: &SimConfig, env: EnvConfig, seed: u64) -> Result<Self> {
        sim.validate()?;
        env.reward.validate()?;
        World::check_layout(&env.world)?;
        let s = &sim.sim;
        let intrinsics = Intrinsics::d455(env.render_size.0, env.render_size.1)?;
        let mount = GimbalMount::default();
        let mut config = runtime_config(
            sim,
            sim.policy.clone(),
            "udpin:0.0.0.0:0".into(),
            std::path::Path::new("/dev/null"),
            &mount,
            Vector3::zeros(),
            LogConfig::default(),
        )?;
        config.perception.camera = camera_model(&intrinsics);
        let builder = observation_builder(&config.perception)?;
        let shaper = config
            .policy
            .action_shaper()
            .map_err(|e| anyhow::anyhow!("policy: {e}"))?;
        let expert = config
            .policy
            .reactive_policy()
            .map_err(|e| anyhow::anyhow!("policy: {e}"))?;
        let shield = config
            .policy
            .safety_filter
            .then(|| SafetyFilter::new(config.policy.reactive));
        let steps_per_tick = ((1000.0 / s.step_ms as f64) / s.policy_hz).round() as u32;
        let servo_params = s.servo_params();
        let gimbal = config.gimbal.clone().expect("the sim config has a gimbal");
        let centre = gimbal.yaw.offset_counts;
        let episode = Episode::start(&env.world, servo_params, centre, s.voxel_size_m, seed)?;
        let (hw, hh) = config.attention.heatmap_size();
        Ok(Self {
            episode,
            goal_radius_m: s.goal_radius_m,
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
            shield,
            expert,
            heatmap: vec![0.0; hw as usize * hh as usize],
            heatmap_size: (hw as usize, hh as usize),
            heatmap_sigma: config.attention.heatmap_sigma,
            voxel_size_m: s.voxel_size_m,
            fixation_threshold: s.fixation_threshold,
            new_voxels: [0, 0],
            physics_steps: steps_per_tick.max(1),
            physics_dt: s.step_ms as f64 / 1000.0,
            steps: 0,
            previous_action: [0.0; 6],
            previous_distance: 0.0,
            previous_known: 0.0,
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
        let centre = self.gimbal.yaw.offset_counts;
        self.episode = Episode::start(
            &self.env.world,
            self.servo_params,
            centre,
            self.voxel_size_m,
            episode_seed,
        )?;
        // Nothing remembered from the last episode: obstacle memory, action smoothing.
        self.builder = observation_builder(&self.perception)?;
        self.shaper.reset();
        self.expert.reset();
        self.steps = 0;
        self.previous_action = [0.0; 6];
        self.previous_distance = self.route_left();
        self.observe()?;
        self.previous_known = self.known_fraction();
        Ok(self.builder.observation())
    }

    /// Flies `action` for one policy period; the new observation is [`observation`](Self::observation).
    pub fn step(&mut self, action: &Action) -> Result<Transition> {
        let state = *self.episode.vehicle.state();
        let action = match &self.shield {
            Some(shield) => shield.shield(*action, self.builder.observation()),
            None => *action,
        };
        let shaped = self
            .shaper
            .shape(&action, state.yaw as f32)
            .map_err(|rejected| anyhow::anyhow!("unusable action: {rejected}"))?;
        let v = shaped.setpoint.velocity_ned_m_s;
        self.episode
            .vehicle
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
        let collisions = self.episode.vehicle.collisions();
        for _ in 0..self.physics_steps {
            self.episode
                .vehicle
                .advance(&self.episode.world, self.physics_dt);
            for (servo, goal) in self.episode.servos.iter_mut().zip(goals) {
                servo.step(goal, self.physics_dt);
            }
        }
        self.steps += 1;
        let crashed = self.episode.vehicle.collisions() > collisions;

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
        let distance = self.route_left();
        let progress = (self.previous_distance - distance) as f32;
        self.previous_distance = distance;
        let arrived = self.distance_to_goal() < self.goal_radius_m;

        let w = self.env.reward;
        self.observe()?;
        let information = self.information_reward(&w);
        let obs = self.builder.observation();
        let near = obs
            .occupancy
            .nearest_obstacle()
            .is_some_and(|o| o.distance_m < w.safety_distance_m);
        let terms = RewardTerms {
            progress: w.progress * progress,
            smoothness: -w.smoothness * smoothness,
            proximity: if near { -w.proximity } else { 0.0 },
            heatmap: heatmap_reward(obs, &w),
            collision: if crashed { -w.collision } else { 0.0 },
            exploration: w.new_voxel * self.new_voxels[0] as f32
                + w.new_fixation_voxel * self.new_voxels[1] as f32,
            information,
        };
        let crash_ends = crashed && self.env.end_on_collision;
        let terminated = crash_ends || arrived;
        Ok(Transition {
            reward: terms.total(),
            terms,
            terminated,
            truncated: !terminated && self.steps >= self.env.episode_steps,
            success: arrived && !crash_ends,
            collided: crashed,
        })
    }

    /// What the reactive policy would do now (it keeps its own memory across the calls of an
    /// episode: call it every step to follow it).
    pub fn expert_action(&mut self) -> Action {
        let obs = self.builder.observation();
        self.expert.act(obs)
    }

    /// The newest observation.
    pub fn observation(&self) -> &Observation {
        self.builder.observation()
    }

    /// The map's known fraction (0 without the map).
    fn known_fraction(&self) -> f32 {
        self.builder
            .observation()
            .map
            .as_ref()
            .map_or(0.0, |map| map.known_fraction())
    }

    /// The information term i of [`RewardWeights`] for the newest observation; 0 when both of
    /// its weights are (the known fraction is then not even counted) or without the map.
    fn information_reward(&mut self, w: &RewardWeights) -> f32 {
        if w.information_gain == 0.0 && w.unknown_near == 0.0 {
            return 0.0;
        }
        let obs = self.builder.observation();
        let Some(map) = obs.map.as_ref() else {
            return 0.0;
        };
        let known = map.known_fraction();
        let gain = (known - self.previous_known).max(0.0);
        self.previous_known = known;
        let [low, high] = self.perception.occupancy.height_band_m;
        // The band is metres up from the vehicle; NED's z is down.
        let centre = obs.state.position_ned_m - Vector3::new(0.0, 0.0, (low + high) / 2.0);
        let near = map.unknown_fraction_near(&centre, UNKNOWN_NEAR_RADIUS_M, (high - low) / 2.0);
        w.information_gain * gain - w.unknown_near * near
    }

    /// Horizontal, as `gazepilot sim` measures arrival.
    fn distance_to_goal(&self) -> f64 {
        (self.episode.vehicle.state().position - self.episode.world.goal)
            .xy()
            .norm()
    }

    /// The route still to fly from the vehicle.
    fn route_left(&mut self) -> f64 {
        self.episode
            .route
            .remaining_m(self.episode.vehicle.state().position)
    }

    /// Renders the camera's view, draws the proxy heatmap and builds the observation.
    fn observe(&mut self) -> Result<&Observation> {
        let state = *self.episode.vehicle.state();
        let calibration = [
            self.gimbal.yaw.calibration(),
            self.gimbal.pitch.calibration(),
        ];
        let [pan, tilt] = [0, 1]
            .map(|i| raw_to_angle(&calibration[i], self.episode.servos[i].position()).to_radians());
        let pose = CameraPose::on_gimbal(state.position, state.yaw, pan, tilt, &self.mount);
        self.renderer
            .render_depth_into(&self.episode.world, &pose, &mut self.rendered)
            .map_err(|e| anyhow::anyhow!("rendering: {e}"))?;
        self.draw_proxy_heatmap();
        if self.env.reward.pays_exploration() {
            self.map_frame()?;
        }
        // The policy sees the servos as their potentiometers report them: noisy, in counts.
        let readings = [0, 1].map(|i| {
            let raw = self.episode.servos[i].reading();
            calibration[i].raw_to_angle(raw) as f32
        });
        let (roll, pitch, _) = self.episode.vehicle.attitude().euler_angles();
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
            goal_ned_m: self
                .episode
                .route
                .waypoint(state.position, self.episode.world.goal),
            camera: CameraAngles {
                yaw_rad: readings[0].to_radians(),
                pitch_rad: readings[1].to_radians(),
            },
        })?;
        Ok(obs)
    }

    /// Adds the newest frame to the episode's voxels and counts what it mapped first.
    fn map_frame(&mut self) -> Result<()> {
        let (hw, hh) = self.heatmap_size;
        let mask = HeatmapMask::new(&self.heatmap, hw as u32, hh as u32, self.fixation_threshold)?;
        let voxels = &mut self.episode.voxels;
        let before = [voxels.all.len(), voxels.fixation.len()];
        voxels.add_frame(&self.rendered, Some(&mask));
        let after = [voxels.all.len(), voxels.fixation.len()];
        self.new_voxels = [after[0] - before[0], after[1] - before[1]];
        Ok(())
    }

    /// The proxy heatmap at the heatmap's size, over the colour frame.
    fn draw_proxy_heatmap(&mut self) {
        let intrinsics = self.rendered.intrinsics;
        let (w, h) = (intrinsics.width as usize, intrinsics.height as usize);
        // Pixel count and coordinate sums of each salient surface in view.
        let mut salient: Vec<(u16, usize, f64, f64)> = Vec::new();
        for (i, &surface) in self.rendered.surface.iter().enumerate() {
            if !self.episode.salient.contains(surface) {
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
        let jitter = &mut self.episode.jitter;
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

/// Observations, rewards and episode ends of every environment of a [`VecEnv`], each array
/// environment-major; allocated once and filled in place (see [`BatchMut`] for buffers that
/// live elsewhere, such as numpy arrays).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Batch {
    pub heatmap: Vec<f32>,
    pub depth: Vec<f32>,
    pub occupancy: Vec<f32>,
    pub state: Vec<f32>,
    pub reward: Vec<f32>,
    /// The reward's heatmap term h alone (how centred the fixations were).
    pub heatmap_reward: Vec<f32>,
    pub terminated: Vec<bool>,
    pub truncated: Vec<bool>,
    pub success: Vec<bool>,
    pub collided: Vec<bool>,
}

impl Batch {
    pub fn new(envs: usize, shape: ObservationShape) -> Self {
        Self {
            heatmap: vec![0.0; envs * shape.image_len()],
            depth: vec![0.0; envs * shape.image_len()],
            occupancy: vec![0.0; envs * shape.occupancy_len()],
            state: vec![0.0; envs * STATE_DIM],
            reward: vec![0.0; envs],
            heatmap_reward: vec![0.0; envs],
            terminated: vec![false; envs],
            truncated: vec![false; envs],
            success: vec![false; envs],
            collided: vec![false; envs],
        }
    }

    pub fn as_mut(&mut self) -> BatchMut<'_> {
        BatchMut {
            heatmap: &mut self.heatmap,
            depth: &mut self.depth,
            occupancy: &mut self.occupancy,
            state: &mut self.state,
            reward: &mut self.reward,
            heatmap_reward: &mut self.heatmap_reward,
            terminated: &mut self.terminated,
            truncated: &mut self.truncated,
            success: &mut self.success,
            collided: &mut self.collided,
        }
    }
}

/// The buffers a [`VecEnv`] fills, wherever they live; sizes as in [`Batch::new`].
pub struct BatchMut<'a> {
    pub heatmap: &'a mut [f32],
    pub depth: &'a mut [f32],
    pub occupancy: &'a mut [f32],
    pub state: &'a mut [f32],
    pub reward: &'a mut [f32],
    pub heatmap_reward: &'a mut [f32],
    pub terminated: &'a mut [bool],
    pub truncated: &'a mut [bool],
    pub success: &'a mut [bool],
    pub collided: &'a mut [bool],
}

/// One environment's share of a [`Batch`].
struct Slot<'a> {
    heatmap: &'a mut [f32],
    depth: &'a mut [f32],
    occupancy: &'a mut [f32],
    state: &'a mut [f32],
    reward: &'a mut f32,
    heatmap_reward: &'a mut f32,
    terminated: &'a mut bool,
    truncated: &'a mut bool,
    success: &'a mut bool,
    collided: &'a mut bool,
}

impl Slot<'_> {
    fn write_observation(&mut self, obs: &Observation) {
        write_features(
            obs,
            FeaturesMut {
                heatmap: self.heatmap,
                depth: self.depth,
                occupancy: self.occupancy,
                state: self.state,
            },
        );
    }
}

/// Many [`TrainEnv`]s stepped together, on up to `threads` threads. With autoreset (the
/// default) an episode that ends is reset in the same step: its slot then holds the next
/// episode's first observation, and its `terminated`, `truncated` and `success` say how the last
/// one ended. Without it the slot keeps the final observation until [`reset`](Self::reset).
pub struct VecEnv {
    envs: Vec<TrainEnv>,
    limits: ActionLimits,
    shape: ObservationShape,
    threads: usize,
    autoreset: bool,
}

impl VecEnv {
    /// `count` environments, the i-th seeded `seed + i`.
    pub fn new(
        sim: &SimConfig,
        env: &EnvConfig,
        count: usize,
        seed: u64,
        threads: usize,
    ) -> Result<Self> {
        anyhow::ensure!(
            count > 0,
            "a vector env needs at least one environment, got 0"
        );
        let mut envs = (0..count as u64)
            .map(|i| TrainEnv::new(sim, env.clone(), seed.wrapping_add(i)))
            .collect::<Result<Vec<_>>>()?;
        let shape = ObservationShape::of(envs[0].reset()?);
        Ok(Self {
            envs,
            limits: sim.policy.limits,
            shape,
            threads: threads.clamp(1, count),
            autoreset: true,
        })
    }

    pub fn with_autoreset(mut self, autoreset: bool) -> Self {
        self.autoreset = autoreset;
        self
    }

    pub fn len(&self) -> usize {
        self.envs.len()
    }

    pub fn is_empty(&self) -> bool {
        self.envs.is_empty()
    }

    pub fn shape(&self) -> ObservationShape {
        self.shape
    }

    /// A batch sized for these environments.
    pub fn batch(&self) -> Batch {
        Batch::new(self.len(), self.shape)
    }

    /// The reactive expert's action for every environment's current observation, in [-1, 1]
    /// (behaviour cloning, the baseline).
    pub fn expert_actions(&mut self, out: &mut [[f32; ACTION_DIM]]) -> Result<()> {
        anyhow::ensure!(
            out.len() == self.len(),
            "room for {} actions for {} environments",
            out.len(),
            self.len()
        );
        for (env, action) in self.envs.iter_mut().zip(out) {
            *action = normalised_action(&env.expert_action(), &self.limits);
        }
        Ok(())
    }

    /// Starts a new episode in every environment.
    pub fn reset(&mut self, out: BatchMut<'_>) -> Result<()> {
        self.run(out, |_, env, mut slot| {
            slot.write_observation(env.reset()?);
            (*slot.reward, *slot.heatmap_reward) = (0.0, 0.0);
            (*slot.terminated, *slot.truncated) = (false, false);
            (*slot.success, *slot.collided) = (false, false);
            Ok(())
        })
    }

    /// One step of every environment with its action (values in [-1, 1], see [`ACTION_DIM`]).
    pub fn step(&mut self, actions: &[[f32; ACTION_DIM]], out: BatchMut<'_>) -> Result<()> {
        anyhow::ensure!(
            actions.len() == self.len(),
            "{} actions for {} environments",
            actions.len(),
            self.len()
        );
        let limits = self.limits;
        let actions: Vec<Action> = actions.iter().map(|a| scaled_action(a, &limits)).collect();
        let (actions, autoreset) = (&actions, self.autoreset);
        self.run(out, |index, env, mut slot| {
            let t = env.step(&actions[index])?;
            *slot.reward = t.reward;
            *slot.heatmap_reward = t.terms.heatmap;
            (*slot.terminated, *slot.truncated) = (t.terminated, t.truncated);
            (*slot.success, *slot.collided) = (t.success, t.collided);
            if autoreset && (t.terminated || t.truncated) {
                slot.write_observation(env.reset()?);
            } else {
                slot.write_observation(env.observation());
            }
            Ok(())
        })
    }

    /// Calls `work` with every environment, its index and its share of `out`, on `threads`
    /// threads that each take the next environment left.
    fn run<F>(&mut self, out: BatchMut<'_>, work: F) -> Result<()>
    where
        F: Fn(usize, &mut TrainEnv, Slot<'_>) -> Result<()> + Sync,
    {
        let (n, image, grid) = (
            self.len(),
            self.shape.image_len(),
            self.shape.occupancy_len(),
        );
        let sizes = [
            ("heatmap", out.heatmap.len(), n * image),
            ("depth", out.depth.len(), n * image),
            ("occupancy", out.occupancy.len(), n * grid),
            ("state", out.state.len(), n * STATE_DIM),
            ("reward", out.reward.len(), n),
            ("heatmap_reward", out.heatmap_reward.len(), n),
            ("terminated", out.terminated.len(), n),
            ("truncated", out.truncated.len(), n),
            ("success", out.success.len(), n),
            ("collided", out.collided.len(), n),
        ];
        for (name, got, expected) in sizes {
            anyhow::ensure!(
                got == expected,
                "the {name} buffer holds {got} values; {n} environments need {expected}"
            );
        }
        let mut heatmap = out.heatmap.chunks_mut(image);
        let mut depth = out.depth.chunks_mut(image);
        let mut occupancy = out.occupancy.chunks_mut(grid);
        let mut state = out.state.chunks_mut(STATE_DIM);
        let mut ends = out
            .reward
            .iter_mut()
            .zip(out.heatmap_reward.iter_mut())
            .zip(out.terminated.iter_mut())
            .zip(out.truncated.iter_mut())
            .zip(out.success.iter_mut())
            .zip(out.collided.iter_mut());
        let mut items = Vec::with_capacity(self.envs.len());
        for (index, env) in self.envs.iter_mut().enumerate() {
            let (((((reward, heatmap_reward), terminated), truncated), success), collided) =
                ends.next().expect("a batch sized for these environments");
            let slot = Slot {
                heatmap: heatmap
                    .next()
                    .expect("a batch sized for these environments"),
                depth: depth.next().expect("a batch sized for these environments"),
                occupancy: occupancy
                    .next()
                    .expect("a batch sized for these environments"),
                state: state.next().expect("a batch sized for these environments"),
                reward,
                heatmap_reward,
                terminated,
                truncated,
                success,
                collided,
            };
            items.push((index, env, slot));
        }
        let work = &work;
        if self.threads == 1 {
            return items
                .into_iter()
                .try_for_each(|(index, env, slot)| work(index, env, slot));
        }
        // Each thread takes the next environment when it is free: a step that resets (a new
        // world) costs several ordinary ones, so fixed shares would leave a thread idle.
        let queue = std::sync::Mutex::new(items.into_iter());
        let next = || crate::bus::lock(&queue).next();
        std::thread::scope(|scope| {
            let handles: Vec<_> = (0..self.threads)
                .map(|_| {
                    scope.spawn(|| {
                        while let Some((index, env, slot)) = next() {
                            work(index, env, slot)?;
                        }
                        Ok(())
                    })
                })
                .collect();
            handles.into_iter().try_for_each(|handle| {
                handle
                    .join()
                    .map_err(|payload| {
                        anyhow::anyhow!(
                            "a training environment panicked: {}",
                            crate::tick::panic_message(&*payload)
                        )
                    })
                    .and_then(|result: Result<()>| result)
            })
        })
    }
}

/// The reward's heatmap term h of an observation under `weights` (also what `gazepilot sim`
/// reports as mean h).
pub fn heatmap_reward(obs: &Observation, weights: &RewardWeights) -> f32 {
    weights.heatmap * centred_attention(obs, weights.heatmap_alpha)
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
    use crate::sim::route::LOOKAHEAD_M;

    fn env(seed: u64) -> TrainEnv {
        let sim = SimConfig::default_config().unwrap();
        TrainEnv::new(&sim, EnvConfig::default(), seed).unwrap()
    }

    /// The env without the runtime's shield: the actions fly as given.
    fn bare_env(seed: u64, config: EnvConfig) -> TrainEnv {
        let mut sim = SimConfig::default_config().unwrap();
        sim.policy.safety_filter = false;
        TrainEnv::new(&sim, config, seed).unwrap()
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

    /// An environment that pays `weight` for each new voxel and each new fixation-grid voxel.
    fn exploring_env(seed: u64, weight: f32) -> Result<TrainEnv> {
        let sim = SimConfig::default_config().unwrap();
        let mut config = EnvConfig::default();
        config.reward.new_voxel = weight;
        config.reward.new_fixation_voxel = weight;
        TrainEnv::new(&sim, config, seed)
    }

    #[test]
    fn the_information_term_pays_for_coverage_and_charges_unknown_space_nearby() {
        let turned = Action {
            camera: CameraAngles {
                yaw_rad: 40f32.to_radians(),
                pitch_rad: 0.0,
            },
            ..Action::HOLD
        };
        let sim = SimConfig::default_config().unwrap();
        let env_with = |gain: f32, near: f32| {
            let mut config = EnvConfig::default();
            config.reward.information_gain = gain;
            config.reward.unknown_near = near;
            TrainEnv::new(&sim, config, 7).unwrap()
        };
        let mut actions = vec![Action::HOLD; 10];
        actions.extend([turned; 10]);
        let information = |env: &mut TrainEnv| -> Vec<f32> {
            rollout(env, &actions)
                .iter()
                .map(|(t, ..)| t.terms.information)
                .collect()
        };
        // The predecessor's 100 x the gain in the known fraction: hovering with the camera held
        // adds little, turning it to new walls more; never negative.
        let gains = information(&mut env_with(100.0, 0.0));
        assert!(gains.iter().all(|&g| g >= 0.0), "{gains:?}");
        let (held, turning): (f32, f32) = (gains[5..10].iter().sum(), gains[10..15].iter().sum());
        assert!(
            turning > 2.0 * held && turning > 0.0,
            "held {held}, turning {turning}"
        );
        // The penalty: the unseen share of the space within a metre, between 0 and its weight,
        // and smaller once the camera has turned round part of it.
        let penalties = information(&mut env_with(0.0, 1.0));
        assert!(
            penalties.iter().all(|&p| (-1.0..=0.0).contains(&p)),
            "{penalties:?}"
        );
        assert!(penalties[19] > penalties[0], "{penalties:?}");
        // Off (the paper's R), the term is 0.
        assert!(information(&mut env_with(0.0, 0.0))
            .iter()
            .all(|&i| i == 0.0));
    }

    #[test]
    fn exploration_pays_for_what_the_camera_has_not_seen_and_not_again() {
        let turned = Action {
            camera: CameraAngles {
                yaw_rad: 40f32.to_radians(),
                pitch_rad: 0.0,
            },
            ..Action::HOLD
        };
        let mut exploring = exploring_env(7, 1.0).unwrap();
        // Hovering with the camera held: the first frame at reset mapped the view; after it
        // only the hover's drift and the servos' noise bring a few voxels at the edges.
        let held: Vec<f32> = rollout(&mut exploring, &[Action::HOLD; 20])
            .iter()
            .map(|(t, ..)| t.terms.exploration)
            .collect();
        let holding: f32 = held[10..].iter().sum();
        assert!(holding < 40.0, "held camera: {held:?}");
        // Turning the camera while hovering maps walls the forward view did not see.
        let mut actions = vec![Action::HOLD; 10];
        actions.extend([turned; 10]);
        let turning: f32 = rollout(&mut exploring, &actions)[10..]
            .iter()
            .map(|(t, ..)| t.terms.exploration)
            .sum();
        assert!(
            turning > holding + 50.0,
            "turning {turning}, holding {holding}"
        );
        // Without its weights (the paper's R) no voxels are mapped and the term is 0.
        let mut plain = exploring_env(7, 0.0).unwrap();
        let terms: Vec<f32> = rollout(&mut plain, &actions)
            .iter()
            .map(|(t, ..)| t.terms.exploration)
            .collect();
        assert!(terms.iter().all(|&e| e == 0.0));
        assert_eq!(plain.episode.voxels.all.len(), 0);
        // A weight that is not a number is refused by name.
        let error = exploring_env(7, f32::NAN).err().expect("a NaN weight");
        assert!(
            format!("{error:#}").contains("new_voxel = NaN: expected a finite reward weight"),
            "{error:#}"
        );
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
    fn a_collision_costs_once_and_the_flight_goes_on_unless_collisions_end_episodes() {
        let mut env = bare_env(3, EnvConfig::default());
        let run = rollout(&mut env, &[forward(2.0); 150]);
        let hit = run
            .iter()
            .position(|(t, ..)| t.collided)
            .expect("straight ahead at 2 m/s hits something within 15 s");
        assert_eq!(
            run[hit].0.terms.collision,
            -RewardWeights::default().collision
        );
        assert!(!run[hit].0.terminated, "the flight goes on after a contact");
        assert!(
            run[..=hit].iter().any(|(t, ..)| t.terms.proximity < 0.0),
            "no proximity penalty before the crash"
        );
        // Pressed against the wall it is one collision, not one a step.
        let penalised = run.iter().filter(|(t, ..)| t.terms.collision < 0.0).count();
        assert_eq!(penalised as u32, env.episode.vehicle.collisions());
        assert!(
            penalised < run.len() - hit,
            "{penalised} penalties after step {hit}"
        );

        let ending = EnvConfig {
            end_on_collision: true,
            ..EnvConfig::default()
        };
        let run = rollout(&mut bare_env(3, ending), &[forward(2.0); 150]);
        let end = run.iter().position(|(t, ..)| t.terminated).unwrap();
        assert_eq!(end, hit, "the same flight, ended at its first contact");
        assert!(!run[end].0.truncated && !run[end].0.success);
    }

    #[test]
    fn the_shield_keeps_a_flight_straight_at_a_wall_off_it() {
        // The flight of the test above, with the sim config's `[policy] safety_filter` on.
        let mut env = env(3);
        let run = rollout(&mut env, &[forward(2.0); 150]);
        assert!(
            run.iter().all(|(t, ..)| !t.collided),
            "a contact behind the shield"
        );
        assert_eq!(env.episode.vehicle.collisions(), 0);
        let (start, end) = (run[0].2, run[run.len() - 1].2);
        assert!((end - start).xy().norm() > 1.0, "it flew: {start} -> {end}");
    }

    #[test]
    fn the_expert_follows_the_routes_waypoints_and_arriving_ends_an_episode() {
        let sim = SimConfig::default_config().unwrap();
        let mut expert = sim.policy.reactive_policy().unwrap();
        let mut env = TrainEnv::new(&sim, EnvConfig::default(), 11).unwrap();
        let (mut successes, mut progress) = (0, 0.0f32);
        for _ in 0..4 {
            expert.reset();
            let mut obs = env.reset().unwrap().clone();
            let goal = env.episode.world.goal;
            loop {
                // The goal it is given is a waypoint ahead on the route, not the far goal.
                let given = obs.goal_in_vehicle_frame().xy().norm();
                let to_goal = (env.episode.vehicle.state().position - goal).xy().norm();
                assert!(given <= (LOOKAHEAD_M + 0.15) as f32, "{given} m ahead");
                if to_goal > LOOKAHEAD_M + 0.5 {
                    assert!(given >= LOOKAHEAD_M as f32 - 0.01, "{given} m ahead");
                }
                let t = env.step(&expert.act(&obs)).unwrap();
                progress += t.terms.progress;
                obs = env.observation().clone();
                let to_goal = (env.episode.vehicle.state().position - goal).xy().norm();
                let arrived = to_goal < sim.sim.goal_radius_m;
                assert!(!arrived || t.terminated, "arrived but flying on");
                assert!(!t.success || arrived, "a success {to_goal} m from the goal");
                if t.terminated || t.truncated {
                    assert!(t.terminated != t.truncated);
                    assert!(t.terminated || env.steps == 150);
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
            let salient = env
                .rendered
                .surface
                .iter()
                .any(|&s| env.episode.world.is_salient(s));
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

    fn vec_env(count: usize, threads: usize) -> VecEnv {
        let sim = SimConfig::default_config().unwrap();
        VecEnv::new(&sim, &EnvConfig::default(), count, 20, threads).unwrap()
    }

    #[test]
    fn actions_in_unit_range_scale_to_the_policy_limits() {
        let limits = ActionLimits::default();
        let a = scaled_action(&[1.0, -0.5, 0.0, 1.0, -1.0, 0.5], &limits);
        assert_eq!(a.velocity_m_s, Vector3::new(2.0, -1.0, 0.0));
        assert!((a.yaw_rate_rad_s - 60f32.to_radians()).abs() < 1e-6);
        assert!((a.camera.pitch_rad + 60f32.to_radians()).abs() < 1e-6);
        assert!((a.camera.yaw_rad - 22.5f32.to_radians()).abs() < 1e-6);
        let back = normalised_action(&a, &limits);
        let expected = [1.0, -0.5, 0.0, 1.0, -1.0, 0.5];
        assert!(
            back.iter().zip(expected).all(|(b, e)| (b - e).abs() < 1e-6),
            "{back:?}"
        );
        let beyond = scaled_action(&[3.0, 0.0, 0.0, 0.0, 0.0, 0.0], &limits);
        assert_eq!(normalised_action(&beyond, &limits)[0], 1.0);
    }

    #[test]
    fn the_expert_through_the_vector_env_reaches_goals() {
        let mut envs = vec_env(2, 2);
        let mut batch = envs.batch();
        envs.reset(batch.as_mut()).unwrap();
        let mut actions = [[0.0; ACTION_DIM]; 2];
        let (mut ended, mut successes) = (0, 0);
        for _ in 0..300 {
            envs.expert_actions(&mut actions).unwrap();
            envs.step(&actions, batch.as_mut()).unwrap();
            for i in 0..2 {
                if batch.terminated[i] || batch.truncated[i] {
                    ended += 1;
                    successes += usize::from(batch.success[i]);
                }
            }
        }
        assert!(ended >= 4, "{ended} episodes ended in 300 steps of 2 envs");
        assert!(successes >= 1, "the expert reached none of {ended} goals");
    }

    #[test]
    fn a_batch_holds_each_environments_observation_in_its_slot() {
        let mut envs = vec_env(2, 1);
        let mut batch = envs.batch();
        envs.reset(batch.as_mut()).unwrap();
        let shape = envs.shape();
        assert_eq!(shape.image, (54, 96));
        assert_eq!(batch.depth.len(), 2 * 54 * 96);
        assert_eq!(batch.state.len(), 2 * STATE_DIM);
        for (i, env) in envs.envs.iter().enumerate() {
            let obs = env.observation();
            let image = i * shape.image_len()..(i + 1) * shape.image_len();
            assert_eq!(batch.depth[image.clone()], obs.depth.normalised[..]);
            assert_eq!(batch.heatmap[image], obs.heatmap[..]);
            let goal = obs.goal_in_vehicle_frame();
            assert_eq!(
                batch.state[i * STATE_DIM..i * STATE_DIM + 3],
                [goal.x, goal.y, goal.z]
            );
            let grid = &batch.occupancy[i * shape.occupancy_len()..(i + 1) * shape.occupancy_len()];
            // The occupied layer, then the explored one.
            let (occupied, explored) = grid.split_at(grid.len() / OCCUPANCY_CHANNELS);
            let marked = occupied.iter().filter(|&&c| c == 1.0).count();
            assert_eq!(marked, obs.occupancy.occupied_cells().count());
            assert_eq!(explored, &obs.explored[..]);
            assert!(
                explored.iter().any(|&e| e > 0.0),
                "the map has seen the start"
            );
        }
        let error = envs.step(&[[0.0; ACTION_DIM]], batch.as_mut()).unwrap_err();
        assert!(
            error.to_string().contains("1 actions for 2 environments"),
            "{error}"
        );
        let mut short = Batch::new(1, shape);
        let error = envs.reset(short.as_mut()).unwrap_err();
        assert!(
            error.to_string().contains("heatmap buffer holds 5184"),
            "{error}"
        );
        let sim = SimConfig::default_config().unwrap();
        assert!(VecEnv::new(&sim, &EnvConfig::default(), 0, 1, 1).is_err());
    }

    #[test]
    fn threads_change_nothing_and_ended_episodes_restart_in_the_same_step() {
        let (mut one, mut three) = (vec_env(3, 1), vec_env(3, 3));
        let (mut a, mut b) = (one.batch(), three.batch());
        one.reset(a.as_mut()).unwrap();
        three.reset(b.as_mut()).unwrap();
        assert_eq!(a, b);
        let mut ended = None;
        for step in 0..200 {
            let actions: Vec<[f32; ACTION_DIM]> = (0..3)
                .map(|i| [1.0, 0.0, 0.0, 0.1 * i as f32, 0.0, (step % 7) as f32 / 7.0])
                .collect();
            one.step(&actions, a.as_mut()).unwrap();
            three.step(&actions, b.as_mut()).unwrap();
            assert_eq!(a, b, "step {step}");
            if let Some(i) = (0..3).find(|&i| a.terminated[i] || a.truncated[i]) {
                ended = Some((i, step));
                break;
            }
        }
        let (i, step) = ended.expect("flying ahead at full speed ends an episode within 150 steps");
        assert!(step < 150);
        // The slot holds the new episode's first observation.
        let env = &one.envs[i];
        assert_eq!(env.steps, 0);
        let image = i * one.shape().image_len()..(i + 1) * one.shape().image_len();
        assert_eq!(a.depth[image], env.observation().depth.normalised[..]);
    }

    #[test]
    fn without_autoreset_an_ended_episode_keeps_its_final_observation() {
        // Unshielded, so that flying ahead meets something.
        let mut sim = SimConfig::default_config().unwrap();
        sim.policy.safety_filter = false;
        let mut envs = VecEnv::new(&sim, &EnvConfig::default(), 1, 20, 1)
            .unwrap()
            .with_autoreset(false);
        let mut batch = envs.batch();
        envs.reset(batch.as_mut()).unwrap();
        let mut collided = false;
        for _ in 0..150 {
            envs.step(&[[1.0, 0.0, 0.0, 0.0, 0.0, 0.0]], batch.as_mut())
                .unwrap();
            collided |= batch.collided[0];
            if batch.terminated[0] || batch.truncated[0] {
                break;
            }
        }
        assert!(collided, "flying ahead at full speed hits something");
        assert!(batch.truncated[0], "and flies on to the episode's end");
        let env = &envs.envs[0];
        assert!(env.steps > 0 && env.episode.vehicle.collisions() > 0);
        assert_eq!(batch.depth[..], env.observation().depth.normalised[..]);
    }
}
