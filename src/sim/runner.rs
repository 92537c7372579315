//! `gazepilot sim`: flies the runtime against simulated peers.
//!
//! The runtime is [`pipeline::Runtime`](crate::pipeline::Runtime), started as `gazepilot run`
//! starts it: its camera thread reads a [`SimCamera`], its GazeLNN, policy and supervisor threads
//! run unchanged, its MAVLink thread talks to a [`Px4Endpoint`] over UDP loopback and its serial
//! thread to [`SimServos`] over a pseudo-terminal. The simulator only adds what a mission
//! planner would (the next waypoint) and watches the runtime's slots through its observers.
//!
//! # Time and determinism
//! Sim time advances in fixed steps (`step_ms`). Each step the simulated PX4 first receives
//! what the runtime sent. In **lock-step** mode the camera captures on request and the policy
//! steps on an external tick, and each step waits (wall clock, bounded) for
//! - at least one new setpoint from the runtime's MAVLink thread,
//! - before each policy tick: the runtime's telemetry holding the newest ODOMETRY, its serial
//!   thread holding the newest potentiometer readings, and GazeLNN's prediction on the frame
//!   just captured;
//! - after each tick: a setpoint carrying the new command at PX4 and the new servo goals on
//!   the bus.
//!
//! With those hand-offs the mission is a function of (config, world, seed): the mission clock
//! starts once PX4 is in offboard and armed, the runtime's link is engaged and its supervisor
//! has released the hold (the camera and GazeLNN already run on the ground; the policy takes
//! its first step on the mission's first tick, from a clean state), and everything after it
//! (servo noise, vehicle motion, rendered frames, GazeLNN inputs) depends on sim time only.
//! Not deterministic: how long the wait on the ground takes in wall time, wall-clock
//! figures (latencies, gaps between setpoints, `held_steps` and `failsafe_events`, which count
//! the wait on the ground), a mid-mission failsafe on a machine too slow for the widened data
//! ages of `sim.toml`, and any run where a hand-off wait timed out (a non-zero
//! `sync_timeouts`; the step then goes on with what arrived). **Real-time** mode paces sim time
//! to the wall clock, lets the camera run at the policy rate and the policy on its own timer,
//! and waits for nothing.

use std::collections::VecDeque;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::{bail, Context, Result};
use image::{Rgb, RgbImage};
use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

use crate::camera::Frame as CameraFrame;
use crate::config::{AttentionSection, Config, FailsafeConfig, LogConfig, RuntimeConfig};
use crate::flight::FlightConfig;
use crate::gimbal::GimbalConfig;
use crate::perception::{MountConfig, PerceptionConfig};
use crate::pipeline::latest::{LatestReader, LatestWriter};
use crate::pipeline::{AttentionOut, Runtime, RuntimeOptions};
use crate::policy::{CameraMode, PolicyConfig};

use super::camera::{PoseSlot, Shutter, SimCamera, StampedPose, TruthFrame};
use super::px4::{Px4Endpoint, Px4Rules};
use super::render::{CameraPose, GimbalMount, Intrinsics, RenderSettings, Renderer};
use super::servos::{ServoParams, SimServos};
use super::topdown::{save_topdown, TopDownLayers};
use super::vehicle::{Vehicle, VehicleParams};
use super::voxels::{HeatmapMask, HitSummary, VoxelStatistics};
use super::world::World;

/// The embedded default config, so `gazepilot sim` works from any directory.
pub const DEFAULT_CONFIG: &str = include_str!("../../firmware-config/sim.toml");

/// Longest wall-clock wait for one hand-off in lock-step mode. Hand-offs normally take a few
/// milliseconds (GazeLNN about 40 here); a timeout makes the run depend on the machine's load,
/// so the limit is well above what a loaded 2-core machine needs (250 ms was not: runs beside
/// a build timed out on servo replies and drifted from the unloaded run).
const SYNC_TIMEOUT: Duration = Duration::from_secs(2);
/// Clearance added to the vehicle radius when planning the route (doors leave little), and
/// the planner's cell (as the world generator checks it).
const ROUTE_MARGIN_M: f64 = 0.0;
const ROUTE_CELL_M: f64 = 0.1;
/// The policy is given the first route point at least this far ahead.
const LOOKAHEAD_M: f64 = 2.0;

/// How the simulator's clock relates to the wall clock.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ClockMode {
    LockStep,
    RealTime,
}

/// The `[sim]` table.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SimSettings {
    pub world: String,
    pub seed: u64,
    /// Sim seconds after engagement before giving up on the goal.
    pub seconds: f64,
    pub clock: ClockMode,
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
    pub servo_noise_std_counts: f64,
    /// Frames written to the strip with `--out`.
    pub strip_frames: u32,
}

impl Default for SimSettings {
    fn default() -> Self {
        Self {
            world: "office".into(),
            seed: 1,
            seconds: 90.0,
            clock: ClockMode::LockStep,
            step_ms: 20,
            policy_hz: 10.0,
            camera_width: 192,
            camera_height: 108,
            goal_radius_m: 0.75,
            voxel_size_m: 0.2,
            fixation_threshold: 0.5,
            servo_max_speed_counts_s: 1000.0,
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
    pub fn from_toml(text: &str, origin: &str) -> Result<Self> {
        let config: Self =
            toml::from_str(text).with_context(|| format!("parsing sim config {origin}"))?;
        config
            .validate()
            .with_context(|| format!("sim config {origin}"))?;
        Ok(config)
    }

    pub fn default_config() -> Result<Self> {
        Self::from_toml(DEFAULT_CONFIG, "(embedded firmware-config/sim.toml)")
    }

    pub fn validate(&self) -> Result<()> {
        let s = &self.sim;
        if !super::world::LAYOUTS.contains(&s.world.as_str()) {
            bail!(
                "sim.world = {:?}; expected one of {:?}",
                s.world,
                super::world::LAYOUTS
            );
        }
        check("sim.seconds", s.seconds, 1.0, 3600.0)?;
        check("sim.step_ms", s.step_ms as f64, 5.0, 100.0)?;
        check("sim.policy_hz", s.policy_hz, 1.0, 50.0)?;
        let step_hz = 1000.0 / s.step_ms as f64;
        if (step_hz / s.policy_hz).fract().abs() > 1e-9 || s.policy_hz > step_hz {
            bail!(
                "sim.policy_hz = {}: expected a divisor of the step rate {step_hz} Hz",
                s.policy_hz
            );
        }
        check("sim.goal_radius_m", s.goal_radius_m, 0.1, 5.0)?;
        check("sim.voxel_size_m", s.voxel_size_m, 0.05, 2.0)?;
        check(
            "sim.fixation_threshold",
            f64::from(s.fixation_threshold),
            0.0,
            0.99,
        )?;
        check("sim.strip_frames", f64::from(s.strip_frames), 0.0, 64.0)?;
        ServoParams {
            max_speed_counts_s: s.servo_max_speed_counts_s,
            noise_std_counts: s.servo_noise_std_counts,
        }
        .validate()?;
        Intrinsics::d455(s.camera_width, s.camera_height)?;
        self.policy.validate().map_err(|e| e.within("policy"))?;
        self.perception
            .validate()
            .map_err(|e| e.within("perception"))?;
        Ok(())
    }
}

fn check(key: &str, value: f64, lo: f64, hi: f64) -> Result<()> {
    if !(value.is_finite() && (lo..=hi).contains(&value)) {
        bail!("{key} = {value}: expected {lo}..={hi}");
    }
    Ok(())
}

/// Command-line overrides of one run.
#[derive(Debug, Clone, Default)]
pub struct RunOptions {
    pub world: Option<String>,
    pub camera: Option<CameraMode>,
    pub seconds: Option<f64>,
    pub seed: Option<u64>,
    pub clock: Option<ClockMode>,
    pub out_dir: Option<PathBuf>,
    pub progress: bool,
}

/// p50 and p99 of one stage, milliseconds (wall clock).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct Latency {
    pub p50_ms: f64,
    pub p99_ms: f64,
    pub samples: usize,
}

impl Latency {
    fn of(samples: &mut [f64]) -> Self {
        if samples.is_empty() {
            return Self::default();
        }
        samples.sort_by(f64::total_cmp);
        let at = |p: f64| samples[((samples.len() - 1) as f64 * p).round() as usize];
        Self {
            p50_ms: at(0.5),
            p99_ms: at(0.99),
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
    pub camera: CameraMode,
    pub clock: ClockMode,
    pub goal_reached: bool,
    /// Sim seconds from engagement to the goal (or the time limit).
    pub time_s: f64,
    pub path_length_m: f64,
    pub collisions: u32,
    pub min_obstacle_distance_m: f64,
    pub offboard_engaged: bool,
    pub offboard_rejected: u64,
    pub offboard_losses: u64,
    pub setpoints_received: u64,
    /// Setpoints per wall-clock second as sent by the runtime's MAVLink thread.
    pub setpoint_rate_hz: f64,
    /// Longest wall-clock pause of the runtime's setpoint stream (its own tx-side measure).
    pub max_setpoint_gap_ms: f64,
    /// Longest pause between setpoints in sim time as the simulated PX4 saw them.
    pub max_setpoint_gap_sim_ms: f64,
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
    /// Lock-step hand-off waits that timed out (0 = the run was deterministic).
    pub sync_timeouts: u64,
    pub latency: StageLatency,
    pub voxels_total: usize,
    pub fixation_voxels: usize,
    pub voxels: HitSummary,
    pub fixation: HitSummary,
    pub wall_s: f64,
}

/// Collected along the flight for `--out`.
struct Recording {
    trajectory: Vec<Vector3<f64>>,
    headings: Vec<(Vector3<f64>, f64)>,
    strip: Vec<RgbImage>,
}

/// Lock-step helper: spin on `condition` (pumping the PX4 endpoint) until it holds or times out.
fn wait_until(
    what: &str,
    px4: &mut Px4Endpoint,
    now: Duration,
    vehicle: &Vehicle,
    timeouts: &mut u64,
    mut condition: impl FnMut(&mut Px4Endpoint) -> bool,
) {
    let start = Instant::now();
    let attitude = vehicle.attitude();
    loop {
        px4.pump(now, vehicle.state(), &attitude);
        if condition(px4) {
            return;
        }
        if start.elapsed() > SYNC_TIMEOUT {
            *timeouts += 1;
            if timeouts.is_power_of_two() {
                tracing::warn!(
                    timeouts = *timeouts,
                    "lock-step: no {what} within {SYNC_TIMEOUT:?}; going on"
                );
            }
            return;
        }
        std::thread::sleep(Duration::from_micros(300));
    }
}

/// The runtime's own config for a flight against the simulator: the sim file's runtime
/// tables, plus what only the simulator knows (its PX4's address, its servo bus, its camera
/// mount) and permission to arm and engage, which a simulated PX4 can safely give.
fn runtime_config(
    config: &SimConfig,
    policy: PolicyConfig,
    px4_connection: String,
    servo_port: &Path,
    mount: &GimbalMount,
    goal: Vector3<f64>,
    flight_log: Option<PathBuf>,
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
        log: LogConfig { flight_log },
        runtime: RuntimeConfig {
            policy_rate_hz: s.policy_hz,
            goal_ned_m: goal.cast::<f32>().into(),
        },
        ..Config::default()
    })
}

/// Rendered frames waiting for the attention output that tells which heatmap they were seen
/// through; the voxel statistics take them in order.
struct VoxelFeed {
    stats: VoxelStatistics,
    pending: VecDeque<TruthFrame>,
    /// The newest heatmap: frames GazeLNN skipped are counted through it (real time).
    mask: Option<Vec<f32>>,
    threshold: f32,
    /// `[attention] heatmap_width x heatmap_height`.
    heatmap_size: (u32, u32),
    render_ms: Vec<f64>,
}

impl VoxelFeed {
    fn rendered(&mut self, frame: TruthFrame) {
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

    fn add(&mut self, frame: &super::render::Frame) -> Result<()> {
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
        Ok(())
    }

    fn finish(&mut self) -> Result<()> {
        while let Some(frame) = self.pending.pop_front() {
            self.add(&frame.frame)?;
        }
        Ok(())
    }
}

/// Lock-step: asks the camera for frame number `next_seq` at `pose` (stamped with `now`) and
/// waits for GazeLNN's prediction on it.
#[allow(clippy::too_many_arguments)]
fn capture_and_attend(
    requests: &crossbeam_channel::Sender<StampedPose>,
    pose: CameraPose,
    next_seq: &mut u64,
    attention: &mut LatestReader<AttentionOut>,
    px4: &mut Px4Endpoint,
    now: Duration,
    vehicle: &Vehicle,
    timeouts: &mut u64,
) {
    let _ = requests.send(StampedPose {
        pose,
        stamp_ns: now.as_nanos() as u64,
    });
    let seq = *next_seq;
    *next_seq += 1;
    wait_until("GazeLNN output", px4, now, vehicle, timeouts, |_| {
        attention.latest().is_some_and(|a| a.frame().seq >= seq)
    });
}

/// Flies one mission and returns its summary.
pub fn fly(config: &SimConfig, options: &RunOptions) -> Result<SimSummary> {
    let wall_start = Instant::now();
    let s = &config.sim;
    let world_name = options.world.clone().unwrap_or_else(|| s.world.clone());
    let seed = options.seed.unwrap_or(s.seed);
    let seconds = options.seconds.unwrap_or(s.seconds);
    check("--seconds", seconds, 1.0, 3600.0)?;
    let mut policy_config = config.policy;
    if let Some(mode) = options.camera {
        policy_config.camera_mode = mode;
    }
    let clock = options.clock.unwrap_or(s.clock);
    let lock_step = clock == ClockMode::LockStep;
    let tag = format!("{:?}", policy_config.camera_mode).to_lowercase();

    let world = Arc::new(World::generate(&world_name, seed)?);
    let intrinsics = Intrinsics::d455(s.camera_width, s.camera_height)?;
    let mount = GimbalMount::default();
    let renderer = Renderer::new(intrinsics, RenderSettings::default());
    let mut vehicle = Vehicle::at_start(VehicleParams::default(), &world)?;
    let pose_of = |vehicle: &Vehicle, pan_deg: f64, tilt_deg: f64| {
        let st = vehicle.state();
        CameraPose::on_gimbal(
            st.position,
            st.yaw,
            pan_deg.to_radians(),
            tilt_deg.to_radians(),
            &mount,
        )
    };

    // The simulated D455: on request (lock-step) or at the policy rate (real time).
    let pose_slot = PoseSlot::new(StampedPose {
        pose: pose_of(&vehicle, 0.0, 0.0),
        stamp_ns: 0,
    });
    let (frame_requests, shutter) = if lock_step {
        let (requests, shutter) = crossbeam_channel::unbounded();
        (Some(requests), Shutter::OnRequest(shutter))
    } else {
        let period = Duration::from_secs_f64(1.0 / s.policy_hz);
        let pose = pose_slot.clone();
        (None, Shutter::Paced { pose, period })
    };
    let (truth_tx, truth) = crossbeam_channel::unbounded();
    let camera = SimCamera::new(world.clone(), renderer, shutter, Some(truth_tx));

    // The simulated PX4 on UDP loopback and the two servos on a pseudo-terminal.
    let mut px4 = Px4Endpoint::bind(0, Px4Rules::default()).context("binding the simulated PX4")?;
    let centre = GimbalConfig::with_port(PathBuf::new()).yaw.offset_counts;
    let defaults = GimbalConfig::with_port(PathBuf::new());
    let mut servos = SimServos::spawn(
        defaults.yaw.servo_id,
        defaults.pitch.servo_id,
        centre,
        ServoParams {
            max_speed_counts_s: s.servo_max_speed_counts_s,
            noise_std_counts: s.servo_noise_std_counts,
        },
        seed,
    )?;

    // The mission: waypoints along a collision-free route (the reactive policy is local; a
    // drone's mission planner hands it the next waypoint the same way).
    let route = world
        .free_path(
            VehicleParams::default().radius + ROUTE_MARGIN_M,
            world.start.z,
            ROUTE_CELL_M,
        )
        .with_context(|| format!("world {world_name} seed {seed} has no free route"))?;
    let mut route_index = 0usize;

    // The runtime, exactly as `gazepilot run` starts it, with the simulator as its peers.
    let runtime_config = runtime_config(
        config,
        policy_config,
        px4.connection_string()?,
        servos.path(),
        &mount,
        world.goal,
        options
            .out_dir
            .as_ref()
            .map(|dir| dir.join(format!("flightlog-{tag}.jsonl"))),
    )?;
    if let Some(dir) = &options.out_dir {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    let gimbal_config = runtime_config.gimbal.clone().expect("set above");
    let (yaw_cal, pitch_cal) = (
        gimbal_config.yaw.calibration(),
        gimbal_config.pitch.calibration(),
    );
    let (ticks, tick_rx) = if lock_step {
        let (ticks, rx) = crossbeam_channel::unbounded();
        (Some(ticks), Some(rx))
    } else {
        (None, None)
    };
    let mut waypoints = LatestWriter::<Vector3<f32>>::new();
    let waypoint_reader = waypoints.reader();
    let mut runtime = Runtime::start_with(
        runtime_config,
        Box::new(camera),
        RuntimeOptions {
            policy: None,
            policy_ticks: tick_rx,
            waypoints: Some(waypoint_reader),
            observe: true,
        },
    )
    .context("starting the runtime against the simulator")?;
    let mut watch = runtime.take_observers().expect("observe was asked for");
    let mut attention_watch = watch
        .attention
        .take()
        .context("the sim config turns GazeLNN off ([attention] enabled = false)")?;
    let mut gimbal_commands = watch
        .gimbal_commands
        .take()
        .expect("a gimbal is configured");
    let mut gimbal_feedback = watch
        .gimbal_feedback
        .take()
        .expect("a gimbal is configured");

    let step = Duration::from_millis(s.step_ms);
    let stream_hz = 1000.0 / s.step_ms as f64;
    let steps_per_tick = (stream_hz / s.policy_hz).round() as u64;
    let max_mission_steps = (seconds * stream_hz).ceil() as u64;
    // Engagement should take a few seconds; give up well after the runtime's own retries.
    let max_preroll_steps = (30.0 * stream_hz) as u64;
    let strip_every =
        (max_mission_steps / steps_per_tick / u64::from(s.strip_frames.max(1))).max(1);

    let progress = options.progress.then(|| {
        let bar = indicatif::ProgressBar::new(max_mission_steps);
        bar.set_style(
            indicatif::ProgressStyle::with_template("{prefix} [{bar:30}] {msg} ({elapsed})")
                .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
        );
        bar.set_prefix(format!("sim {world_name} {tag}"));
        bar
    });

    let mut feed = VoxelFeed {
        stats: VoxelStatistics::new(s.voxel_size_m)?,
        pending: VecDeque::new(),
        mask: None,
        threshold: s.fixation_threshold,
        heatmap_size: (
            config.attention.heatmap_width,
            config.attention.heatmap_height,
        ),
        render_ms: Vec::new(),
    };
    let mut recording = Recording {
        trajectory: Vec::new(),
        headings: Vec::new(),
        strip: Vec::new(),
    };
    let mut last_attended: Option<u64> = None;
    let (mut requested_frames, mut sync_timeouts) = (0u64, 0u64);
    let mut sim_time = Duration::ZERO;
    let mut mission_steps = 0u64;
    let mut preroll_steps = 0u64;
    let mut mission_start = None;
    let mut goal_reached = false;

    let outcome: Result<()> = loop {
        // 1. The simulated PX4 receives what the runtime sent.
        let received_before = px4.sim.stats().setpoints;
        if lock_step {
            wait_until(
                "setpoint",
                &mut px4,
                sim_time,
                &vehicle,
                &mut sync_timeouts,
                |p| p.sim.stats().setpoints > received_before,
            );
        } else {
            let due = wall_start + sim_time;
            if let Some(wait) = due.checked_duration_since(Instant::now()) {
                std::thread::sleep(wait);
            }
            px4.pump(sim_time, vehicle.state(), &vehicle.attitude());
        }
        if let Some(error) = runtime.failure() {
            break Err(anyhow::anyhow!("the runtime failed: {error}"));
        }

        // 2. Before the mission the vehicle waits on the ground for PX4's rules, the runtime's
        // engage logic and its supervisor's release; the camera and GazeLNN already run, from
        // the start pose. The mission clock starts once all of that has happened, so when it
        // did in wall time does not change the mission.
        if mission_start.is_none() {
            let engaged = watch.health.latest().is_some_and(|h| h.engaged);
            if px4.sim.armed() && px4.sim.in_offboard() && engaged && !runtime.status().holding {
                mission_start = Some(sim_time);
                // The frames of the wait on the ground are not part of the mission's grids.
                truth.try_iter().for_each(drop);
                last_attended = attention_watch.latest().map(|a| a.frame().seq);
            } else {
                // Frames keep the camera and attention fresh for the supervisor's release; the
                // policy is not ticked, so it takes its first step on the mission's first tick
                // whenever the release came in wall time.
                if let Some(frame_requests) = &frame_requests {
                    if preroll_steps.is_multiple_of(steps_per_tick) {
                        capture_and_attend(
                            frame_requests,
                            pose_of(&vehicle, 0.0, 0.0),
                            &mut requested_frames,
                            &mut attention_watch,
                            &mut px4,
                            sim_time,
                            &vehicle,
                            &mut sync_timeouts,
                        );
                    }
                }
                preroll_steps += 1;
                if preroll_steps > max_preroll_steps {
                    break Err(anyhow::anyhow!(
                        "the runtime did not engage offboard within {} s of sim time (PX4 stats {:?}); see the log",
                        max_preroll_steps / stream_hz as u64,
                        px4.sim.stats()
                    ));
                }
                sim_time += step;
                continue;
            }
        }

        // 3. A policy tick: the mission's waypoint, a frame at this instant's camera pose; in
        // lock-step the runtime's GazeLNN, policy, MAVLink and serial threads each finish
        // their part of the tick before sim time goes on.
        if mission_steps.is_multiple_of(steps_per_tick) {
            let tick = mission_steps / steps_per_tick;
            waypoints.publish(next_waypoint(
                &route,
                &mut route_index,
                &vehicle,
                world.goal,
            ));
            let [pan_raw, tilt_raw] = servos.positions();
            let pose = pose_of(
                &vehicle,
                raw_to_angle(&yaw_cal, pan_raw),
                raw_to_angle(&pitch_cal, tilt_raw),
            );
            match (&frame_requests, &ticks) {
                (Some(frame_requests), Some(ticks)) => {
                    // The runtime holds the newest odometry and potentiometer readings.
                    if let Some(odometry_us) = px4.sim.last_odometry_us() {
                        wait_until(
                            "telemetry",
                            &mut px4,
                            sim_time,
                            &vehicle,
                            &mut sync_timeouts,
                            |_| {
                                watch
                                    .telemetry
                                    .latest()
                                    .is_some_and(|t| t.autopilot_time_us >= odometry_us)
                            },
                        );
                    }
                    let readings = servos.readings();
                    wait_until(
                        "servo feedback",
                        &mut px4,
                        sim_time,
                        &vehicle,
                        &mut sync_timeouts,
                        |_| {
                            gimbal_feedback.latest().is_some_and(|f| {
                                f.value.yaw.reading.map(|r| r.raw) == Some(readings[0])
                                    && f.value.pitch.reading.map(|r| r.raw) == Some(readings[1])
                            })
                        },
                    );
                    // The frame, and GazeLNN's prediction on it.
                    capture_and_attend(
                        frame_requests,
                        pose,
                        &mut requested_frames,
                        &mut attention_watch,
                        &mut px4,
                        sim_time,
                        &vehicle,
                        &mut sync_timeouts,
                    );
                    // The policy step, its setpoint at PX4 and its servo goals on the bus.
                    let ticked = Instant::now();
                    let _ = ticks.send(());
                    wait_until(
                        "policy command",
                        &mut px4,
                        sim_time,
                        &vehicle,
                        &mut sync_timeouts,
                        |_| watch.commands.latest().is_some_and(|c| c.stamp > ticked),
                    );
                    if let Some(command) = watch.commands.latest().copied() {
                        wait_until(
                            "setpoint with the command",
                            &mut px4,
                            sim_time,
                            &vehicle,
                            &mut sync_timeouts,
                            |p| {
                                let sp = p.sim.last_setpoint();
                                sp.velocity
                                    == Vector3::new(
                                        f64::from(command.vn),
                                        f64::from(command.ve),
                                        f64::from(command.vd),
                                    )
                                    && sp.yaw_rate == f64::from(command.yaw_rate)
                            },
                        );
                    }
                    wait_until(
                        "gimbal command",
                        &mut px4,
                        sim_time,
                        &vehicle,
                        &mut sync_timeouts,
                        |_| gimbal_commands.latest().is_some_and(|c| c.at > ticked),
                    );
                    if let Some(command) = gimbal_commands.latest().map(|c| c.value) {
                        let goals = [
                            yaw_cal.angle_to_raw(command.yaw_deg),
                            pitch_cal.angle_to_raw(command.pitch_deg),
                        ];
                        wait_until(
                            "servo goals",
                            &mut px4,
                            sim_time,
                            &vehicle,
                            &mut sync_timeouts,
                            |_| servos.goals() == goals,
                        );
                    }
                }
                _ => pose_slot.set(StampedPose {
                    pose,
                    stamp_ns: sim_time.as_nanos() as u64,
                }),
            }
            recording.trajectory.push(vehicle.state().position);
            recording.headings.push((pose.position, pose.yaw));

            // What the camera rendered and what GazeLNN made of it, for the voxel grids.
            for frame in truth.try_iter() {
                feed.rendered(frame);
            }
            let fresh = attention_watch
                .latest()
                .filter(|a| last_attended.is_none_or(|seen| a.frame().seq > seen));
            if let Some(attended) = fresh {
                let seq = attended.frame().seq;
                last_attended = Some(seq);
                if let Err(error) = feed.attended(seq, attended.heatmap()) {
                    break Err(error);
                }
                if options.out_dir.is_some()
                    && recording.strip.len() < s.strip_frames as usize
                    && tick.is_multiple_of(strip_every)
                {
                    recording.strip.push(strip_row(
                        attended.frame(),
                        attended.fixations(),
                        attended.heatmap(),
                        feed.heatmap_size,
                    ));
                }
            }
        }

        // 4. Physics.
        if let Err(error) = vehicle.set_setpoint(px4.sim.vehicle_setpoint()) {
            break Err(anyhow::Error::new(error).context("the simulated PX4's setpoint"));
        }
        vehicle.advance(&world, step.as_secs_f64());
        servos.step(step.as_secs_f64());
        sim_time += step;
        mission_steps += 1;

        let to_goal = (vehicle.state().position - world.goal).xy().norm();
        if let Some(bar) = &progress {
            bar.set_position(mission_steps);
            bar.set_message(format!(
                "t {:.1} s, {:.1} m to goal, {} collisions",
                mission_steps as f64 / stream_hz,
                to_goal,
                vehicle.collisions()
            ));
        }
        if to_goal < s.goal_radius_m {
            goal_reached = true;
            break Ok(());
        }
        if mission_steps >= max_mission_steps {
            break Ok(());
        }
    };
    if let Some(bar) = &progress {
        bar.finish_and_clear();
    }
    // End the camera stream and the external clock, then stop the runtime (link last).
    drop(frame_requests);
    drop(ticks);
    let runtime_summary = runtime.stop();
    outcome?;
    if let Some(error) = runtime_summary.errors.first() {
        bail!("the runtime reported an error: {error}");
    }
    for frame in truth.try_iter() {
        feed.rendered(frame);
    }
    feed.finish()?;
    recording.trajectory.push(vehicle.state().position);

    let wall = wall_start.elapsed().as_secs_f64();
    let summary = feed.stats.summary();
    let px4_stats = px4.sim.stats();
    let stage = |name: &str| {
        runtime_summary
            .latency
            .iter()
            .find(|l| l.stage == name)
            .map_or_else(Latency::default, |l| Latency {
                p50_ms: l.p50_ms,
                p99_ms: l.p99_ms,
                samples: l.count,
            })
    };
    let result = SimSummary {
        world: world_name,
        seed,
        camera: policy_config.camera_mode,
        clock,
        goal_reached,
        time_s: mission_steps as f64 / stream_hz,
        path_length_m: vehicle.path_length(),
        collisions: vehicle.collisions(),
        min_obstacle_distance_m: vehicle.min_obstacle_distance(),
        offboard_engaged: mission_start.is_some(),
        offboard_rejected: px4_stats.offboard_rejected,
        offboard_losses: px4_stats.offboard_losses,
        setpoints_received: px4_stats.setpoints,
        setpoint_rate_hz: runtime_summary.setpoint_rate_hz,
        max_setpoint_gap_ms: runtime_summary.max_setpoint_gap_ms,
        max_setpoint_gap_sim_ms: px4_stats.max_setpoint_gap.as_secs_f64() * 1e3,
        frames: runtime_summary.frames,
        attention_frames: runtime_summary.attended_frames,
        dropped_frames: runtime_summary.dropped_frames,
        rejected_actions: runtime_summary.rejected_actions,
        held_steps: runtime_summary.held_steps,
        failsafe_events: runtime_summary.failsafe_events.len(),
        sync_timeouts,
        latency: StageLatency {
            render: Latency::of(&mut feed.render_ms),
            attention: stage("attention"),
            policy: stage("policy"),
            end_to_end: stage("end_to_end"),
        },
        voxels_total: summary.all.voxels,
        fixation_voxels: summary.fixation.voxels,
        voxels: summary.all,
        fixation: summary.fixation,
        wall_s: wall,
    };
    if let Some(dir) = &options.out_dir {
        write_outputs(dir, &world, &feed.stats, &recording, &result)?;
    }
    Ok(result)
}

/// The route point to fly at: advances `index` to the route point nearest the vehicle (never
/// backwards), then looks [`LOOKAHEAD_M`] ahead; the goal itself at the end of the route.
fn next_waypoint(
    route: &[[f64; 2]],
    index: &mut usize,
    vehicle: &Vehicle,
    goal: Vector3<f64>,
) -> Vector3<f32> {
    let p = vehicle.state().position;
    let distance = |q: &[f64; 2]| (q[0] - p.x).hypot(q[1] - p.y);
    // Search a window ahead so a route doubling back past the vehicle is not skipped.
    let window = (*index..route.len()).take(60);
    if let Some(nearest) =
        window.min_by(|&a, &b| distance(&route[a]).total_cmp(&distance(&route[b])))
    {
        *index = nearest;
    }
    match route[*index..].iter().find(|q| distance(q) >= LOOKAHEAD_M) {
        Some(q) => Vector3::new(q[0], q[1], goal.z).cast::<f32>(),
        None => goal.cast::<f32>(),
    }
}

/// The calibration's raw-to-angle for a fractional (true) servo position.
fn raw_to_angle(cal: &crate::gimbal::AxisCalibration, raw: f64) -> f64 {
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
    if let Some(first) = recording.strip.first() {
        let (w, h) = first.dimensions();
        let mut strip = RgbImage::new(w, h * recording.strip.len() as u32);
        for (i, row) in recording.strip.iter().enumerate() {
            image::imageops::replace(&mut strip, row, 0, i64::from(h) * i as i64);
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
        "world {} seed {} camera {:?} ({:?})\n\
         goal reached: {}  time {:.1} s  path {:.1} m  collisions {}  min obstacle distance {:.2} m\n\
         offboard engaged: {} (rejected {}, losses {})  setpoints {:.1} Hz, max gap {:.0} ms wall / {:.0} ms sim\n\
         frames {} (GazeLNN {}), dropped {}, rejected {}, held steps {}, failsafe events {}, lock-step sync timeouts {}\n\
         latency: render {}; attention {}; policy {}; frame to setpoint {}\n\
         full grid:     {}\n\
         fixation grid: {}\n\
         wall time {:.1} s",
        s.world,
        s.seed,
        s.camera,
        s.clock,
        s.goal_reached,
        s.time_s,
        s.path_length_m,
        s.collisions,
        s.min_obstacle_distance_m,
        s.offboard_engaged,
        s.offboard_rejected,
        s.offboard_losses,
        s.setpoint_rate_hz,
        s.max_setpoint_gap_ms,
        s.max_setpoint_gap_sim_ms,
        s.frames,
        s.attention_frames,
        s.dropped_frames,
        s.rejected_actions,
        s.held_steps,
        s.failsafe_events,
        s.sync_timeouts,
        lat(&s.latency.render),
        lat(&s.latency.attention),
        lat(&s.latency.policy),
        lat(&s.latency.end_to_end),
        hits(&s.voxels),
        hits(&s.fixation),
        s.wall_s,
    )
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
    let rows: [(&str, f64, f64); 8] = [
        ("time s", stat.time_s, active.time_s),
        ("path length m", stat.path_length_m, active.path_length_m),
        (
            "collisions",
            f64::from(stat.collisions),
            f64::from(active.collisions),
        ),
        (
            "voxels total",
            stat.voxels_total as f64,
            active.voxels_total as f64,
        ),
        ("voxel hits mean", stat.voxels.mean, active.voxels.mean),
        (
            "fixation voxels",
            stat.fixation_voxels as f64,
            active.fixation_voxels as f64,
        ),
        (
            "fixation hits mean",
            stat.fixation.mean,
            active.fixation.mean,
        ),
        (
            "max setpoint gap ms",
            stat.max_setpoint_gap_ms,
            active.max_setpoint_gap_ms,
        ),
    ];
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
    out
}
