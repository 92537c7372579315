//! `gazepilot sim`: a mission in a generated world, flown by one of two executors of the
//! runtime's flight core.
//!
//! - **Lock-step** ([`super::lockstep`], the default): the simulator calls the core itself on a
//!   manual clock, with the runtime's telemetry decoder, offboard state machine and servo driver
//!   in memory. Deterministic by construction: a flight is a function of (config, world, seed).
//! - **Software in the loop** ([`super::sil`]): the threaded runtime against the simulated PX4
//!   on UDP and the servos on a pty, in real time; what tests the real links.
//!
//! This module holds what both share: the config, the [`Mission`] (world, vehicle, route, voxel
//! grids, recording), the summary and its outputs.

use std::collections::VecDeque;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Duration;

use anyhow::{bail, Context, Result};
use image::{Rgb, RgbImage};
use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

use crate::bus::{Checker, Validate};
use crate::camera::Frame as CameraFrame;
use crate::config::{AttentionSection, Config, FailsafeConfig, LogConfig, RuntimeConfig};
use crate::flight::FlightConfig;
use crate::gimbal::GimbalConfig;
use crate::perception::{CameraModelConfig, MapCounts, MountConfig, PerceptionConfig};
use crate::policy::{CameraMode, PolicyConfig, PolicyKind};
use crate::recording::{FoxgloveConfig, RecordingSummary};
use crate::time::Stopwatch;

use super::camera::TruthFrame;
use super::px4::Px4Stats;
use super::render::{CameraPose, GimbalMount, Intrinsics, RenderSettings, Renderer};
use super::route::Route;
use super::servos::{ServoMotion, ServoParams};
use super::soak::{RssSampler, SoakFigures, SoakReport};
use super::strip::EvenSample;
use super::sweep::ratio;
use super::topdown::{save_topdown, TopDownLayers};
use super::vehicle::{Vehicle, VehicleParams, VelocitySetpoint};
use super::voxels::{HeatmapMask, HitSummary, KnownVoxels, Oracle, VoxelStatistics};
use super::world::World;

/// The embedded default config, so `gazepilot sim` works from any directory.
pub const DEFAULT_CONFIG: &str = include_str!("../../firmware-config/sim.toml");

/// Which executor flies the core.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum Executor {
    /// In process on a manual clock: deterministic, as fast as the machine allows.
    LockStep,
    /// Software in the loop: the threaded runtime over UDP and a pty, in real time.
    Sil,
}

/// The `[sim]` table.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SimSettings {
    pub world: String,
    pub seed: u64,
    /// Sim seconds after engagement before giving up on the goal.
    pub seconds: f64,
    pub executor: Executor,
    /// Sim time per step; the setpoint stream should deliver about one setpoint per step.
    pub step_ms: u64,
    /// Policy ticks per sim second.
    pub policy_hz: f64,
    pub camera_width: u32,
    pub camera_height: u32,
    /// The goal counts as reached within this horizontal distance.
    pub goal_radius_m: f64,
    pub voxel_size_m: f64,
    /// Heatmap value (peak 1) above which a pixel counts as fixated.
    pub fixation_threshold: f32,
    pub servo_max_speed_counts_s: f64,
    /// The servos' first-order lag (0: none), seconds.
    pub servo_time_constant_s: f64,
    pub servo_noise_std_counts: f64,
    /// Frames written to the strip with `--out`.
    pub strip_frames: u32,
}

impl SimSettings {
    /// The camera servos' physics these settings give.
    pub fn servo_params(&self) -> ServoParams {
        ServoParams {
            max_speed_counts_s: self.servo_max_speed_counts_s,
            time_constant_s: self.servo_time_constant_s,
            noise_std_counts: self.servo_noise_std_counts,
        }
    }
}

impl Default for SimSettings {
    fn default() -> Self {
        Self {
            world: "office".into(),
            seed: 1,
            seconds: 90.0,
            executor: Executor::LockStep,
            step_ms: 20,
            policy_hz: 10.0,
            camera_width: 192,
            camera_height: 108,
            goal_radius_m: 0.75,
            voxel_size_m: 0.2,
            fixation_threshold: 0.5,
            servo_max_speed_counts_s: 1000.0,
            servo_time_constant_s: 0.0,
            servo_noise_std_counts: 1.0,
            strip_frames: 6,
        }
    }
}

/// The whole sim config file.
#[derive(Debug, Clone, Default, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SimConfig {
    pub sim: SimSettings,
    /// The runtime's MAVLink settings; `connection`, `allow_offboard` and `allow_arm` are set
    /// by the simulator (it plays PX4 on loopback and lets the runtime engage).
    pub flight: FlightConfig,
    pub policy: PolicyConfig,
    /// `camera` is replaced by the simulated camera's model, `mount` by its gimbal's.
    pub perception: PerceptionConfig,
    pub attention: AttentionSection,
    pub failsafe: FailsafeConfig,
}

impl SimConfig {
    /// Parses and validates a sim config, naming every unknown key, wrong type and
    /// out-of-range value at once (the runtime's config loader).
    pub fn from_toml(text: &str, origin: &str) -> Result<Self> {
        Ok(crate::config::from_toml(
            text,
            std::path::Path::new(origin),
        )?)
    }

    pub fn default_config() -> Result<Self> {
        Self::from_toml(DEFAULT_CONFIG, "(embedded firmware-config/sim.toml)")
    }
}

impl Validate for SimConfig {
    fn check(&self, check: &mut Checker<'_>) {
        check.table("sim", &self.sim);
        check.table("policy", &self.policy);
        check.table("perception", &self.perception);
        check.table("attention", &self.attention);
        check.table("failsafe", &self.failsafe);
    }
}

impl Validate for SimSettings {
    fn check(&self, check: &mut Checker<'_>) {
        if let Err(error) = super::World::check_layout(&self.world) {
            check.reject("world", format!("{:?}", self.world), error.to_string());
        }
        check.range("seconds", self.seconds, 1.0, 3600.0);
        if check.range("step_ms", self.step_ms, 5, 100)
            & check.range("policy_hz", self.policy_hz, 1.0, 50.0)
        {
            let step_hz = 1000.0 / self.step_ms as f64;
            check.expect(
                (step_hz / self.policy_hz).fract().abs() <= 1e-9 && self.policy_hz <= step_hz,
                "policy_hz",
                self.policy_hz,
                format!("a divisor of the step rate {step_hz} Hz"),
            );
        }
        let (width, height) = (self.camera_width, self.camera_height);
        if let Err(error) = Intrinsics::d455(width, height) {
            check.reject(
                "camera_width x camera_height",
                format!("{width}x{height}"),
                error.to_string(),
            );
        }
        check.range("goal_radius_m", self.goal_radius_m, 0.1, 5.0);
        check.range("voxel_size_m", self.voxel_size_m, 0.05, 2.0);
        check.range("fixation_threshold", self.fixation_threshold, 0.0, 0.99);
        // The servo model checks its own parameters; it names them by these keys.
        self.servo_params().check(check);
        check.range("strip_frames", self.strip_frames, 0, 64);
    }
}

/// Command-line overrides of one run.
#[derive(Debug, Clone, Default)]
pub struct RunOptions {
    pub world: Option<String>,
    pub camera: Option<CameraMode>,
    pub seconds: Option<f64>,
    pub seed: Option<u64>,
    pub executor: Option<Executor>,
    pub out_dir: Option<PathBuf>,
    pub progress: bool,
    /// Write an MCAP recording of the runtime's side here (replaced if it exists).
    pub record: Option<PathBuf>,
    /// Serve the recording's channels live on this `host:port` (Foxglove WebSocket).
    pub live: Option<String>,
    /// Fly back and forth between the start and the goal until the time is up (soak tests).
    pub patrol: bool,
}

/// p50 and p99 of one stage, milliseconds (wall clock).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct Latency {
    pub p50_ms: f64,
    pub p99_ms: f64,
    pub samples: usize,
}

impl Latency {
    pub fn of(samples: &mut [f64]) -> Self {
        if samples.is_empty() {
            return Self::default();
        }
        samples.sort_by(f64::total_cmp);
        Self {
            p50_ms: crate::stats::percentile(samples, 50.0),
            p99_ms: crate::stats::percentile(samples, 99.0),
            samples: samples.len(),
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct StageLatency {
    /// Ray casting one frame (the simulator's cost, not the runtime's).
    pub render: Latency,
    /// The runtime's stages, from its flight-log timings.
    pub attention: Latency,
    pub policy: Latency,
    /// Frame arrival to the setpoint built from it.
    pub end_to_end: Latency,
}

/// What one flight did.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SimSummary {
    pub world: String,
    pub seed: u64,
    pub policy: PolicyKind,
    pub camera: CameraMode,
    pub executor: Executor,
    pub goal_reached: bool,
    /// Sim seconds from engagement to the goal (or the time limit).
    pub time_s: f64,
    pub path_length_m: f64,
    pub collisions: u32,
    pub min_obstacle_distance_m: f64,
    pub offboard_engaged: bool,
    pub offboard_rejected: u64,
    pub offboard_losses: u64,
    /// PX4's mode once the runtime had stopped: the `[flight] on_exit` mode it handed back in.
    pub px4_mode_at_end: String,
    pub setpoints_received: u64,
    /// Setpoints per wall-clock second as sent by the runtime's MAVLink thread.
    pub setpoint_rate_hz: f64,
    /// Longest wall-clock pause of the runtime's setpoint stream (its own tx-side measure).
    pub max_setpoint_gap_ms: f64,
    /// Longest pause between setpoints in sim time as the simulated PX4 saw them arrive (in
    /// software in the loop by the kernel's receive stamps).
    pub max_setpoint_gap_sim_ms: f64,
    /// When (sim seconds) that pause ended.
    pub max_setpoint_gap_sim_at_s: f64,
    /// Software in the loop: the sim loop's largest lag behind real time and when (sim
    /// seconds): how late the simulator read the links and moved the vehicle.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub sim_max_lag_ms: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub sim_max_lag_at_s: Option<f64>,
    pub frames: u64,
    pub attention_frames: u64,
    /// Camera frames the runtime never saw (sequence gaps).
    pub dropped_frames: u64,
    /// Policy steps whose observation or action the runtime rejected.
    pub rejected_actions: u64,
    /// Policy steps flown as hold (before engagement and under a failsafe).
    pub held_steps: u64,
    /// Failsafe transitions the runtime's supervisor logged.
    pub failsafe_events: usize,
    /// Holds that began after the mission had started (the start's own hold not counted).
    pub holds_in_flight: u64,
    /// Lock-step: the reward's heatmap term h (the training env's weights) averaged over the
    /// mission's policy steps: how near the image centre GazeLNN's fixations were.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub mean_h: Option<f64>,
    /// `--patrol`: legs flown between the start and the goal.
    pub laps: u32,
    /// `--patrol`: the soak's memory samples and verdict.
    pub soak: Option<SoakReport>,
    pub latency: StageLatency,
    pub voxels_total: usize,
    pub fixation_voxels: usize,
    pub voxels: HitSummary,
    pub fixation: HitSummary,
    /// Voxels of the full grid a camera looking everywhere would have seen from the same
    /// positions (the 360-degree [`Oracle`]; there is none for the fixation grid).
    pub oracle_voxels: usize,
    /// `oracle_voxels / voxels_total`: what the path had to show over what this camera saw.
    pub oracle_ratio: f64,
    /// Voxels the camera observed free or occupied ([`KnownVoxels`]): `known.free +
    /// known.occupied`.
    pub known_voxels: usize,
    pub known: MapCounts,
    /// The MCAP recording, when `--record` asked for one.
    pub recording: Option<RecordingSummary>,
    pub wall_s: f64,
}

/// Collected along the flight for `--out`.
#[derive(Default)]
struct Recording {
    trajectory: Vec<Vector3<f64>>,
    headings: Vec<(Vector3<f64>, f64)>,
    /// The strip's frames, spread over the flight however long it turns out.
    strip: EvenSample<RgbImage>,
}

/// The runtime's own config for a flight against the simulator: the sim file's runtime
/// tables, plus what only the simulator knows (its PX4's address, its servo bus, its camera
/// mount) and permission to arm and engage, which a simulated PX4 can safely give.
pub(super) fn runtime_config(
    config: &SimConfig,
    policy: PolicyConfig,
    px4_connection: String,
    servo_port: &Path,
    mount: &GimbalMount,
    goal: Vector3<f64>,
    log: LogConfig,
) -> Result<Config> {
    let s = &config.sim;
    let stream_hz = 1000.0 / s.step_ms as f64;
    let mut flight = config.flight.clone();
    flight.connection = px4_connection;
    flight.allow_offboard = true;
    flight.allow_arm = true;
    // One telemetry sample per stream per step, all from the same vehicle state.
    flight.telemetry.odometry_hz = stream_hz;
    flight.telemetry.local_position_ned_hz = stream_hz;
    flight.telemetry.attitude_quaternion_hz = stream_hz;
    let mut gimbal = GimbalConfig::with_port(servo_port.to_path_buf());
    gimbal.yaw.limit_deg = f64::from(policy.limits.camera_yaw_limit_deg);
    gimbal.pitch.limit_deg = f64::from(policy.limits.camera_pitch_limit_deg);
    // The simulated servos answer from a thread of this process: on a loaded machine a reply
    // can miss flight's 4 ms read timeout and an axis its 100 ms servo timeout, which would hold
    // the vehicle for a scheduling delay. The widest read timeout the serial cycle allows, and
    // the servo timeout the sim's failsafe allows the feedback anyway.
    let period_ms = 1000.0 / gimbal.rate_hz;
    gimbal.read_timeout_ms = (period_ms / 2.0).floor() as u64;
    gimbal.servo_timeout_ms = config
        .failsafe
        .servo_feedback_max_age_ms
        .max(gimbal.servo_timeout_ms);
    let mut perception = config.perception.clone();
    perception.mount = MountConfig {
        pivot_in_body_m: mount.offset.map(|v| v as f32),
        camera_from_pivot_m: [0.0; 3],
    };
    Ok(Config {
        attention: config.attention.clone(),
        perception,
        policy,
        flight,
        gimbal: Some(gimbal),
        failsafe: config.failsafe,
        log,
        runtime: RuntimeConfig {
            policy_rate_hz: s.policy_hz,
            goal_ned_m: goal.cast::<f32>().into(),
            ..RuntimeConfig::default()
        },
        ..Config::default()
    })
}

/// Rendered frames waiting for the attention output that tells which heatmap they were seen
/// through; the voxel statistics take them in order.
pub struct VoxelFeed {
    stats: VoxelStatistics,
    /// Where the frames were taken, for a camera looking everywhere.
    oracle: Oracle,
    known: KnownVoxels,
    pending: VecDeque<TruthFrame>,
    /// The newest heatmap: frames GazeLNN skipped are counted through it (real time).
    mask: Option<Vec<f32>>,
    threshold: f32,
    /// `[attention] heatmap_width x heatmap_height`.
    heatmap_size: (u32, u32),
    render_ms: Vec<f64>,
}

impl VoxelFeed {
    pub fn rendered(&mut self, frame: TruthFrame) {
        self.render_ms.push(frame.render_ms);
        self.pending.push_back(frame);
    }

    /// Counts every pending frame up to `seq`, the one GazeLNN saw through `heatmap`.
    fn attended(&mut self, seq: u64, heatmap: &[f32]) -> Result<()> {
        while self.pending.front().is_some_and(|f| f.seq < seq) {
            let frame = self.pending.pop_front().expect("checked");
            self.add(&frame.frame)?;
        }
        self.mask = Some(heatmap.to_vec());
        if self.pending.front().is_some_and(|f| f.seq == seq) {
            let frame = self.pending.pop_front().expect("checked");
            self.add(&frame.frame)?;
        }
        Ok(())
    }

    fn add(&mut self, frame: &super::render::RenderedFrame) -> Result<()> {
        let mask = match &self.mask {
            Some(heatmap) => Some(HeatmapMask::new(
                heatmap,
                self.heatmap_size.0,
                self.heatmap_size.1,
                self.threshold,
            )?),
            None => None,
        };
        self.stats.add_frame(frame, mask.as_ref());
        self.oracle.add_position(&frame.pose.position);
        self.known.add_frame(frame)?;
        Ok(())
    }

    fn finish(&mut self) -> Result<()> {
        while let Some(frame) = self.pending.pop_front() {
            self.add(&frame.frame)?;
        }
        Ok(())
    }
}

/// What an executor reports about the runtime's side of a flight.
#[derive(Debug, Clone, Default)]
pub struct RuntimeFigures {
    pub frames: u64,
    pub attention_frames: u64,
    pub dropped_frames: u64,
    pub rejected_actions: u64,
    pub held_steps: u64,
    pub failsafe_events: usize,
    /// Holds that began after the mission had started: failsafes in flight.
    pub holds_in_flight: u64,
    /// The mean heatmap reward h of the mission's policy steps, where the executor sees them.
    pub mean_h: Option<f64>,
    pub setpoint_rate_hz: f64,
    pub max_setpoint_gap_ms: f64,
    pub attention: Latency,
    pub policy: Latency,
    pub end_to_end: Latency,
}

/// What an executor hands back besides the mission's own state.
pub struct Flown {
    pub offboard_engaged: bool,
    /// PX4's mode after the runtime stopped (AUTO.LOITER when it handed PX4 back).
    pub px4_mode_at_end: String,
    pub px4: Px4Stats,
    pub runtime: RuntimeFigures,
    pub recording: Option<RecordingSummary>,
    /// Software in the loop: the sim loop's largest lag behind real time, and the sim time it
    /// happened at.
    pub sim_lag: Option<(Duration, Duration)>,
}

/// One flight's world, vehicle, route and what is collected along it; the executors move it.
pub struct Mission {
    pub world: Arc<World>,
    pub world_name: String,
    pub seed: u64,
    pub vehicle: Vehicle,
    pub feed: VoxelFeed,
    pub heatmap_size: (u32, u32),
    pub step: Duration,
    pub steps_per_tick: u64,
    pub max_mission_steps: u64,
    /// Engagement should take a few seconds; give up well after the runtime's own retries.
    pub max_preroll_steps: u64,
    policy: PolicyConfig,
    settings: SimSettings,
    intrinsics: Intrinsics,
    mount: GimbalMount,
    route: Route,
    /// Patrol: laps flown, and whether the vehicle is on its way back to the start.
    patrol: bool,
    laps: u32,
    returning: bool,
    rss: RssSampler,
    recording: Recording,
    out_dir: Option<PathBuf>,
    record: Option<PathBuf>,
    live: Option<String>,
    progress: Option<indicatif::ProgressBar>,
    mission_steps: u64,
    goal_reached: bool,
}

impl Mission {
    fn new(config: &SimConfig, options: &RunOptions) -> Result<Self> {
        let s = &config.sim;
        let world_name = options.world.clone().unwrap_or_else(|| s.world.clone());
        let seed = options.seed.unwrap_or(s.seed);
        let seconds = options.seconds.unwrap_or(s.seconds);
        if !(1.0..=3600.0).contains(&seconds) {
            bail!("--seconds {seconds}: expected 1..=3600");
        }
        let mut policy = config.policy.clone();
        if let Some(mode) = options.camera {
            policy.camera_mode = mode;
        }
        let world = Arc::new(World::generate(&world_name, seed)?);
        let vehicle = Vehicle::at_start(VehicleParams::default(), &world)?;
        let route = Route::plan(&world, VehicleParams::default().radius)
            .with_context(|| format!("world {world_name} seed {seed} has no free route"))?;
        let stream_hz = 1000.0 / s.step_ms as f64;
        let steps_per_tick = (stream_hz / s.policy_hz).round() as u64;
        let max_mission_steps = (seconds * stream_hz).ceil() as u64;
        let tag = format!("{:?}", policy.camera_mode).to_lowercase();
        let progress = options.progress.then(|| {
            let bar = indicatif::ProgressBar::new(max_mission_steps);
            bar.set_style(
                indicatif::ProgressStyle::with_template("{prefix} [{bar:30}] {msg} ({elapsed})")
                    .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
            );
            bar.set_prefix(format!("sim {world_name} {tag}"));
            bar
        });
        if let Some(dir) = &options.out_dir {
            std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        }
        let heatmap_size = config.attention.heatmap_size();
        let intrinsics = Intrinsics::d455(s.camera_width, s.camera_height)?;
        let oracle = Oracle::new(s.voxel_size_m, &camera_renderer(intrinsics))?;
        let known = KnownVoxels::new(
            &world,
            s.voxel_size_m,
            &intrinsics,
            config.perception.depth,
            &config.perception.map,
        )
        .context("the known-voxel statistic ([sim] voxel_size_m)")?;
        Ok(Self {
            world,
            world_name,
            seed,
            vehicle,
            feed: VoxelFeed {
                stats: VoxelStatistics::new(s.voxel_size_m)?,
                oracle,
                known,
                pending: VecDeque::new(),
                mask: None,
                threshold: s.fixation_threshold,
                heatmap_size,
                render_ms: Vec::new(),
            },
            heatmap_size,
            step: Duration::from_millis(s.step_ms),
            steps_per_tick,
            max_mission_steps,
            max_preroll_steps: (30.0 * stream_hz) as u64,
            policy,
            settings: s.clone(),
            intrinsics,
            mount: GimbalMount::default(),
            route,
            patrol: options.patrol,
            laps: 0,
            returning: false,
            rss: RssSampler::default(),
            recording: Recording {
                strip: EvenSample::new(s.strip_frames as usize),
                ..Recording::default()
            },
            out_dir: options.out_dir.clone(),
            record: options.record.clone(),
            live: options.live.clone(),
            progress,
            mission_steps: 0,
            goal_reached: false,
        })
    }

    pub fn stream_hz(&self) -> f64 {
        1.0 / self.step.as_secs_f64()
    }

    pub fn renderer(&self) -> Renderer {
        camera_renderer(self.intrinsics)
    }

    pub fn camera_model(&self) -> CameraModelConfig {
        super::camera::camera_model(&self.intrinsics)
    }

    /// The servos' physics, both at `centre` counts, with this flight's noise seed.
    pub fn servo_motion(&self, centre: u16) -> [ServoMotion; 2] {
        let params = self.settings.servo_params();
        [
            ServoMotion::new(centre, params, self.seed),
            ServoMotion::new(centre, params, self.seed ^ 0x9e37_79b9_7f4a_7c15),
        ]
    }

    /// The camera's true pose for the servos' true (fractional) positions in counts.
    pub fn camera_pose(&self, gimbal: &GimbalConfig, pan_raw: f64, tilt_raw: f64) -> CameraPose {
        let st = self.vehicle.state();
        CameraPose::on_gimbal(
            st.position,
            st.yaw,
            raw_to_angle(&gimbal.yaw.calibration(), pan_raw).to_radians(),
            raw_to_angle(&gimbal.pitch.calibration(), tilt_raw).to_radians(),
            &self.mount,
        )
    }

    /// The route point to fly at now (see [`Route::waypoint`]).
    pub fn next_waypoint(&mut self) -> Vector3<f32> {
        let target = self.target();
        self.route.waypoint(self.vehicle.state().position, target)
    }

    /// Where the vehicle is flying: the goal, or on a patrol's way back, the start (at the
    /// goal's height).
    fn target(&self) -> Vector3<f64> {
        match self.returning {
            true => Vector3::new(self.world.start.x, self.world.start.y, self.world.goal.z),
            false => self.world.goal,
        }
    }

    /// Laps a patrol has flown (start to goal or back).
    pub fn laps(&self) -> u32 {
        self.laps
    }

    /// The runtime's config for this flight (see `runtime_config`).
    pub fn runtime_config(
        &self,
        config: &SimConfig,
        px4_connection: String,
        servo_port: Option<&Path>,
    ) -> Result<Config> {
        let tag = format!("{:?}", self.policy.camera_mode).to_lowercase();
        runtime_config(
            config,
            self.policy.clone(),
            px4_connection,
            servo_port.unwrap_or(Path::new("/dev/null")),
            &self.mount,
            self.world.goal,
            LogConfig {
                flight_log: self
                    .out_dir
                    .as_ref()
                    .map(|dir| dir.join(format!("flightlog-{tag}.jsonl"))),
                recording: self.record.clone(),
                foxglove: FoxgloveConfig {
                    listen: self.live.clone(),
                },
                ..LogConfig::default()
            },
        )
    }

    /// Records the vehicle and the camera at a policy tick of the mission.
    pub fn record(&mut self, pose: &CameraPose) {
        self.recording
            .trajectory
            .push(self.vehicle.state().position);
        self.recording.headings.push((pose.position, pose.yaw));
    }

    /// GazeLNN's output on frame `seq`, the `tick`-th of the mission.
    pub fn attended(
        &mut self,
        seq: u64,
        frame: &CameraFrame,
        fixations: &[[f32; 2]],
        heatmap: &[f32],
        tick: u64,
    ) -> Result<()> {
        self.feed.attended(seq, heatmap)?;
        if self.out_dir.is_some() {
            let size = self.heatmap_size;
            self.recording
                .strip
                .offer(tick, || strip_row(frame, fixations, heatmap, size));
        }
        Ok(())
    }

    /// One step of the vehicle's physics, tracking what the simulated PX4 commands now.
    pub fn fly_vehicle(&mut self, setpoint: VelocitySetpoint) -> Result<()> {
        self.vehicle
            .set_setpoint(setpoint)
            .context("the simulated PX4's setpoint")?;
        self.vehicle.advance(&self.world, self.step.as_secs_f64());
        Ok(())
    }

    /// Counts one mission step after physics; `true` when the mission is over (the goal
    /// reached or the time up).
    pub fn after_step(&mut self) -> bool {
        self.mission_steps += 1;
        if self.patrol {
            self.rss.at(self.step * self.mission_steps as u32);
        }
        let to_goal = (self.vehicle.state().position - self.target()).xy().norm();
        if let Some(bar) = &self.progress {
            bar.set_position(self.mission_steps);
            bar.set_message(format!(
                "t {:.1} s, {:.1} m to goal, {} collisions",
                self.mission_steps as f64 / self.stream_hz(),
                to_goal,
                self.vehicle.collisions()
            ));
        }
        if to_goal < self.settings.goal_radius_m {
            self.goal_reached = true;
            if self.patrol {
                // Turn round: the same route the other way.
                self.laps += 1;
                self.returning = !self.returning;
                self.route.reverse();
            }
        }
        let time_up = self.mission_steps >= self.max_mission_steps;
        (self.goal_reached && !self.patrol) || time_up
    }
}

/// Flies one mission with the configured executor and returns its summary.
pub fn fly(config: &SimConfig, options: &RunOptions) -> Result<SimSummary> {
    let wall = Stopwatch::start();
    let executor = options.executor.unwrap_or(config.sim.executor);
    let mut mission = Mission::new(config, options)?;
    let flown = match executor {
        Executor::LockStep => super::lockstep::fly(config, &mut mission),
        Executor::Sil => super::sil::fly(config, &mut mission),
    };
    if let Some(bar) = &mission.progress {
        bar.finish_and_clear();
    }
    let flown = flown?;
    mission.feed.finish()?;
    mission
        .recording
        .trajectory
        .push(mission.vehicle.state().position);
    let summary = mission.feed.stats.summary();
    let mut oracle = mission.feed.oracle.look(&mission.world)?;
    // What the camera saw, a camera looking everywhere saw too (the oracle's coarser pixels
    // may pass by a far voxel that the camera's hit).
    oracle.merge(&mission.feed.stats.all);
    let oracle_voxels = oracle.len();
    let known = mission.feed.known.counts();
    let r = &flown.runtime;
    let result = SimSummary {
        world: mission.world_name.clone(),
        seed: mission.seed,
        policy: mission.policy.kind,
        camera: mission.policy.camera_mode,
        executor,
        goal_reached: mission.goal_reached,
        time_s: mission.mission_steps as f64 / mission.stream_hz(),
        path_length_m: mission.vehicle.path_length(),
        collisions: mission.vehicle.collisions(),
        min_obstacle_distance_m: mission.vehicle.min_obstacle_distance(),
        offboard_engaged: flown.offboard_engaged,
        offboard_rejected: flown.px4.offboard_rejected,
        offboard_losses: flown.px4.offboard_losses,
        px4_mode_at_end: flown.px4_mode_at_end.clone(),
        setpoints_received: flown.px4.setpoints,
        setpoint_rate_hz: r.setpoint_rate_hz,
        max_setpoint_gap_ms: r.max_setpoint_gap_ms,
        max_setpoint_gap_sim_ms: flown.px4.max_setpoint_gap.as_secs_f64() * 1e3,
        max_setpoint_gap_sim_at_s: flown.px4.max_setpoint_gap_at.as_secs_f64(),
        sim_max_lag_ms: flown.sim_lag.map(|(lag, _)| lag.as_secs_f64() * 1e3),
        sim_max_lag_at_s: flown.sim_lag.map(|(_, at)| at.as_secs_f64()),
        frames: r.frames,
        attention_frames: r.attention_frames,
        dropped_frames: r.dropped_frames,
        rejected_actions: r.rejected_actions,
        held_steps: r.held_steps,
        failsafe_events: r.failsafe_events,
        holds_in_flight: r.holds_in_flight,
        mean_h: r.mean_h,
        laps: mission.laps(),
        soak: mission.patrol.then(|| {
            SoakReport::judge(
                mission.rss.samples(),
                SoakFigures {
                    duration: mission.step * mission.mission_steps as u32,
                    max_setpoint_gap_ms: r.max_setpoint_gap_ms,
                    max_setpoint_gap_px4_ms: flown.px4.max_setpoint_gap.as_secs_f64() * 1e3,
                    holds_in_flight: r.holds_in_flight,
                    offboard_losses: flown.px4.offboard_losses,
                },
            )
        }),
        latency: StageLatency {
            render: Latency::of(&mut mission.feed.render_ms),
            attention: r.attention,
            policy: r.policy,
            end_to_end: r.end_to_end,
        },
        voxels_total: summary.all.voxels,
        fixation_voxels: summary.fixation.voxels,
        voxels: summary.all,
        fixation: summary.fixation,
        oracle_voxels,
        oracle_ratio: ratio(oracle_voxels, summary.all.voxels),
        known_voxels: known.free + known.occupied,
        known,
        recording: flown.recording.clone(),
        wall_s: wall.elapsed().as_secs_f64(),
    };
    if let Some(dir) = &mission.out_dir {
        write_outputs(
            dir,
            &mission.world,
            &mission.feed.stats,
            &mission.recording,
            &result,
        )?;
    }
    Ok(result)
}

/// The simulated camera's renderer.
fn camera_renderer(intrinsics: Intrinsics) -> Renderer {
    Renderer::new(intrinsics, RenderSettings::default())
}

/// The calibration's raw-to-angle for a fractional (true) servo position.
pub(super) fn raw_to_angle(cal: &crate::gimbal::AxisCalibration, raw: f64) -> f64 {
    f64::from(cal.direction.signum()) * (raw - f64::from(cal.offset_counts)) / cal.counts_per_degree
}

/// One strip row: RGB with the scanpath and heatmap, depth, heatmap.
fn strip_row(
    frame: &CameraFrame,
    fixations: &[[f32; 2]],
    heatmap: &[f32],
    (heatmap_w, heatmap_h): (u32, u32),
) -> RgbImage {
    let (w, h) = frame.colour_size();
    let (hw, hh) = (heatmap_w as usize, heatmap_h as usize);
    let mut rgb = frame.to_rgb_image();
    crate::viz::overlay_heatmap(&mut rgb, heatmap, hw, hh);
    crate::viz::draw_scanpath(&mut rgb, fixations);
    let mut row = RgbImage::new(w * 3, h);
    image::imageops::replace(&mut row, &rgb, 0, 0);
    let depth = frame.depth_mm();
    for y in 0..h {
        for x in 0..w {
            let d = depth[(y * w + x) as usize];
            // Near is bright; no data is black.
            let v = if d == 0 {
                0
            } else {
                (255.0 * (1.0 - (f32::from(d) / 8000.0).min(1.0))) as u8
            };
            row.put_pixel(w + x, y, Rgb([v, v, v]));
            let hx = (x as usize * hw / w as usize).min(hw - 1);
            let hy = (y as usize * hh / h as usize).min(hh - 1);
            row.put_pixel(2 * w + x, y, crate::viz::ramp(heatmap[hy * hw + hx]));
        }
    }
    row
}

fn write_outputs(
    dir: &Path,
    world: &World,
    stats: &VoxelStatistics,
    recording: &Recording,
    summary: &SimSummary,
) -> Result<()> {
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let tag = format!("{:?}", summary.camera).to_lowercase();
    save_topdown(
        &dir.join(format!("topdown-{tag}.png")),
        world,
        &TopDownLayers {
            trajectory: &recording.trajectory,
            camera_headings: &recording.headings,
            seen: Some(&stats.all),
            fixation: Some(&stats.fixation),
        },
        20.0,
    )?;
    let rows: Vec<&RgbImage> = recording.strip.picked().collect();
    if let Some(first) = rows.first() {
        let (w, h) = first.dimensions();
        let mut strip = RgbImage::new(w, h * rows.len() as u32);
        for (i, row) in rows.iter().enumerate() {
            image::imageops::replace(&mut strip, *row, 0, i64::from(h) * i as i64);
        }
        let path = dir.join(format!("frames-{tag}.png"));
        strip
            .save(&path)
            .with_context(|| format!("writing {}", path.display()))?;
    }
    let path = dir.join(format!("summary-{tag}.json"));
    std::fs::write(&path, serde_json::to_string_pretty(summary)?)
        .with_context(|| format!("writing {}", path.display()))?;
    Ok(())
}

/// Human-readable summary lines.
pub fn format_summary(s: &SimSummary) -> String {
    let hits = |h: &HitSummary| {
        format!(
            "{} voxels, hits min {} max {} mean {:.1} p5 {:.1} p50 {:.1} p95 {:.1}",
            h.voxels, h.min, h.max, h.mean, h.p5, h.p50, h.p95
        )
    };
    let lat = |l: &Latency| format!("p50 {:.1} ms, p99 {:.1} ms", l.p50_ms, l.p99_ms);
    format!(
        "world {} seed {} policy {:?} camera {:?} ({:?})\n\
         goal reached: {}  time {:.1} s  path {:.1} m  collisions {}  min obstacle distance {:.2} m\n\
         offboard engaged: {} (rejected {}, losses {}), PX4 in {} at the end  setpoints {:.1} Hz, max gap {:.0} ms wall / {:.0} ms sim\n\
         frames {} (GazeLNN {}), dropped {}, rejected {}, held steps {}, failsafe events {}\n\
         latency: render {}; attention {}; policy {}; frame to setpoint {}\n\
         full grid:     {}\n\
         fixation grid: {}\n\
         360 oracle:    {} voxels, {:.2}x the full grid's (no oracle for the fixation grid)\n\
         known voxels:  {} (free {}, occupied {})\n\
         wall time {:.1} s",
        s.world,
        s.seed,
        s.policy,
        s.camera,
        s.executor,
        s.goal_reached,
        s.time_s,
        s.path_length_m,
        s.collisions,
        s.min_obstacle_distance_m,
        s.offboard_engaged,
        s.offboard_rejected,
        s.offboard_losses,
        s.px4_mode_at_end,
        s.setpoint_rate_hz,
        s.max_setpoint_gap_ms,
        s.max_setpoint_gap_sim_ms,
        s.frames,
        s.attention_frames,
        s.dropped_frames,
        s.rejected_actions,
        s.held_steps,
        s.failsafe_events,
        lat(&s.latency.render),
        lat(&s.latency.attention),
        lat(&s.latency.policy),
        lat(&s.latency.end_to_end),
        hits(&s.voxels),
        hits(&s.fixation),
        s.oracle_voxels,
        s.oracle_ratio,
        s.known_voxels,
        s.known.free,
        s.known.occupied,
        s.wall_s,
    ) + &s.soak.as_ref().map_or(String::new(), |soak| format_soak(s.laps, soak))
}

fn format_soak(laps: u32, soak: &SoakReport) -> String {
    let (first, last) = match (soak.rss.first(), soak.rss.last()) {
        (Some(a), Some(b)) => (a.rss_mb, b.rss_mb),
        _ => (0.0, 0.0),
    };
    let mut text = format!(
        "\nsoak: {laps} laps; resident memory {first:.1} MB at the start, {last:.1} MB at the end, \
         {:.1} % spread after the {:.0} s warm-up; holds in flight {}, offboard losses {}: {}",
        soak.rss_spread * 100.0,
        soak.warm_up_s,
        soak.holds_in_flight,
        soak.offboard_losses,
        if soak.passed() { "passed" } else { "FAILED" }
    );
    for failure in &soak.failures {
        text += &format!("\n  {failure}");
    }
    text
}

/// Static and active side by side with active/static ratios.
pub fn format_comparison(stat: &SimSummary, active: &SimSummary) -> String {
    let ratio = |a: f64, b: f64| {
        if b > 0.0 {
            format!("{:.2}x", a / b)
        } else {
            "-".into()
        }
    };
    type Figure = fn(&SimSummary) -> f64;
    let figures: [(&str, Figure); 10] = [
        ("time s", |s| s.time_s),
        ("path length m", |s| s.path_length_m),
        ("collisions", |s| f64::from(s.collisions)),
        ("voxels total", |s| s.voxels_total as f64),
        ("voxel hits mean", |s| s.voxels.mean),
        ("fixation voxels", |s| s.fixation_voxels as f64),
        ("fixation hits mean", |s| s.fixation.mean),
        ("360 oracle voxels", |s| s.oracle_voxels as f64),
        ("known voxels", |s| s.known_voxels as f64),
        ("max setpoint gap ms", |s| s.max_setpoint_gap_ms),
    ];
    let rows = figures.map(|(name, figure)| (name, figure(stat), figure(active)));
    let mut out = format!(
        "world {} seed {}: static vs active camera\n{:<22}{:>12}{:>12}{:>10}\n",
        active.world, active.seed, "", "static", "active", "ratio"
    );
    out += &format!(
        "{:<22}{:>12}{:>12}\n",
        "goal reached", stat.goal_reached, active.goal_reached
    );
    for (name, a, b) in rows {
        out += &format!("{name:<22}{a:>12.1}{b:>12.1}{:>10}\n", ratio(b, a));
    }
    // The oracle along the static camera's path bounds what pointing the camera could add.
    out += &format!(
        "voxels total: 360 oracle / static {:.2}x, active / static {:.2}x\n",
        stat.oracle_ratio,
        super::sweep::ratio(active.voxels_total, stat.voxels_total)
    );
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_sim_config_reports_every_bad_sim_value_by_its_key() {
        let mut config = SimConfig::default_config().unwrap();
        config.sim.seconds = 0.0;
        config.sim.voxel_size_m = f64::NAN;
        config.sim.servo_max_speed_counts_s = -1.0;
        config.sim.servo_noise_std_counts = 60.0;
        let issues = config.validate().unwrap_err();
        assert_eq!(
            issues.keys(),
            [
                "sim.seconds",
                "sim.voxel_size_m",
                "sim.servo_max_speed_counts_s",
                "sim.servo_noise_std_counts"
            ]
        );
        let text = issues.to_string();
        assert!(text.contains("sim.servo_noise_std_counts = 60"), "{text}");
        assert!(text.contains("0..=50 counts"), "{text}");
    }

    #[test]
    fn a_flight_reports_the_oracle_and_the_known_voxels_in_its_summary_and_tables() {
        let config = SimConfig::default_config().unwrap();
        let options = RunOptions {
            camera: Some(CameraMode::Static),
            seconds: Some(3.0),
            ..RunOptions::default()
        };
        let s = fly(&config, &options).unwrap();
        // The corridor's static camera looks ahead; the oracle sees the wall behind too.
        assert!(s.voxels_total > 0);
        assert!(s.oracle_voxels > s.voxels_total, "{s:?}");
        assert_eq!(
            s.oracle_ratio,
            s.oracle_voxels as f64 / s.voxels_total as f64
        );
        assert_eq!(s.known_voxels, s.known.free + s.known.occupied);
        assert!(
            s.known.free > s.known.occupied && s.known.occupied > 0,
            "{s:?}"
        );
        let json = serde_json::to_value(&s).unwrap();
        for key in ["oracle_voxels", "oracle_ratio", "known_voxels"] {
            assert!(json[key].is_number(), "{key} in {json}");
        }
        assert_eq!(json["known"]["free"], s.known.free);
        let oracle = format!("360 oracle:    {} voxels", s.oracle_voxels);
        assert!(
            format_summary(&s).contains(&oracle),
            "{}",
            format_summary(&s)
        );
        let table = format_comparison(&s, &s);
        let line = format!(
            "360 oracle / static {:.2}x, active / static 1.00x",
            s.oracle_ratio
        );
        assert!(
            table.contains(&line) && table.contains("known voxels"),
            "{table}"
        );
        let pair = crate::sim::sweep::ComparedPair {
            world: s.world.clone(),
            seed: s.seed,
            stat: s.clone(),
            active: s.clone(),
        };
        let sweep = crate::sim::sweep::format_sweep(&[pair]);
        let known = format!("{0} / {0}", s.known_voxels);
        let oracle = format!("{0} / {0}  {1:>5.2}x", s.oracle_voxels, s.oracle_ratio);
        assert!(sweep.contains(&known) && sweep.contains(&oracle), "{sweep}");
    }
}
