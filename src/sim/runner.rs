//! `gazepilot sim`: flies the runtime's flight code path against the simulated peers.
//!
//! The peers speak the real protocols: the runtime's [`FlightLink`] talks MAVLink over UDP
//! loopback to a [`Px4Endpoint`], and its [`GimbalThread`] talks SCS over a pseudo-terminal to
//! [`SimServos`]. The camera is a [`SimCamera`]. The attention/policy steps (GazeLNN,
//! [`ObservationBuilder`], [`ReactivePolicy`], [`ActionShaper`]) run in this loop, in the order
//! the runtime runs them. `pipeline::Runtime`'s own camera/attention/policy threads are not used
//! yet: this loop calls the same library pieces in one thread so it can hold them in lock-step.
//!
//! # Time and determinism
//! Sim time advances in fixed steps (`step_ms`). Each step the simulated PX4 first receives
//! what the runtime sent; in **lock-step** mode the step waits (wall clock, bounded) for
//! - at least one new setpoint from the runtime's MAVLink thread,
//! - after each policy tick: a setpoint carrying the new command and servo goals carrying the
//!   new gimbal command,
//! - before each policy tick: the runtime's telemetry holding the newest ODOMETRY and its serial
//!   thread holding the newest potentiometer readings.
//!
//! With those hand-offs the run is a function of (config, world, seed) once the runtime has
//! engaged offboard: the mission clock starts at engagement, and everything after it (servo
//! noise, vehicle motion, rendered frames, GazeLNN inputs) depends on sim time only. Not
//! deterministic: when engagement happens in wall time (which does not change the mission),
//! wall-clock figures (latencies, real gaps between setpoints) and any run where a hand-off wait
//! timed out (`sync_timeouts` > 0 in the summary; the step then goes on with what arrived).
//! **Real-time** mode paces sim time to the wall clock and does not wait for hand-offs.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::{bail, Context, Result};
use image::{Rgb, RgbImage};
use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

use crate::attention::{AttentionConfig, GazeLnn};
use crate::camera::{CameraSource, Frame as CameraFrame};
use crate::flight::{
    FlightConfig, FlightHealth, FlightLink, LatestWriter, LinkIo, Telemetry, VelocityCommand,
};
use crate::gimbal::{self, GimbalCommand, GimbalConfig, GimbalFeedback, GimbalThread, Stamped};
use crate::perception::{
    BodyTilt, CameraAngles, DepthImageRef, HeatmapRef, MountConfig, PerceptionConfig,
};
use crate::policy::{
    CameraMode, ObservationBuilder, ObservationInputs, Policy, PolicyConfig, RobotState,
};

use super::camera::{camera_model, PoseSlot, SimCamera, StampedPose};
use super::px4::{Px4Endpoint, Px4Rules};
use super::render::{CameraPose, GimbalMount, Intrinsics, RenderSettings, Renderer};
use super::servos::{ServoParams, SimServos};
use super::topdown::{save_topdown, TopDownLayers};
use super::vehicle::{Vehicle, VehicleParams};
use super::voxels::{HeatmapMask, HitSummary, VoxelStatistics};
use super::world::World;

/// The embedded default config, so `gazepilot sim` works from any directory.
pub const DEFAULT_CONFIG: &str = include_str!("../../firmware-config/sim.toml");

/// Size of the fixation heatmap handed to the policy and used for the fixation grid.
const HEATMAP_W: usize = 96;
const HEATMAP_H: usize = 54;
/// Longest wall-clock wait for one hand-off in lock-step mode.
const SYNC_TIMEOUT: Duration = Duration::from_millis(250);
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
    /// GazeLNN runs on every n-th policy tick (it costs ~35 ms a frame on a small CPU).
    pub attention_every: u32,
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
            attention_every: 3,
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
    /// `camera` is replaced by the simulated camera's model.
    pub perception: PerceptionConfig,
    pub attention: AttentionConfig,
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
        check(
            "sim.attention_every",
            f64::from(s.attention_every),
            1.0,
            100.0,
        )?;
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
        self.attention
            .validate()
            .map_err(|e| anyhow::anyhow!("attention: {e}"))?;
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
    pub render: Latency,
    pub attention: Latency,
    pub policy: Latency,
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
    /// Frames the policy could not use (a rejected action or observation).
    pub dropped_frames: u64,
    /// Lock-step hand-off waits that timed out (0 = the run was deterministic).
    pub sync_timeouts: u64,
    pub latency: StageLatency,
    pub voxels_total: usize,
    pub fixation_voxels: usize,
    pub voxels: HitSummary,
    pub fixation: HitSummary,
    pub wall_s: f64,
}

/// Everything one flight needs that outlives it (the model is loaded once for `--compare`).
pub fn load_model(config: &SimConfig) -> Result<GazeLnn> {
    GazeLnn::load(
        &crate::attention::ModelSource::Embedded,
        config.attention.clone(),
    )
    .context("loading the embedded GazeLNN model")
}

/// Collected along the flight for `--out`.
struct Recording {
    trajectory: Vec<Vector3<f64>>,
    headings: Vec<(Vector3<f64>, f64)>,
    strip: Vec<RgbImage>,
}

/// Lock-step helper: spin on `condition` (pumping the PX4 endpoint) until it holds or times out.
fn wait_until(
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
            return;
        }
        std::thread::sleep(Duration::from_micros(300));
    }
}

/// Flies one mission and returns its summary.
pub fn fly(config: &SimConfig, options: &RunOptions, model: &mut GazeLnn) -> Result<SimSummary> {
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
    let lock_step = s.clock == ClockMode::LockStep;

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
    let pose_slot = PoseSlot::new(StampedPose {
        pose: pose_of(&vehicle, 0.0, 0.0),
        stamp_ns: 0,
    });
    let mut camera = SimCamera::new(world.clone(), renderer, pose_slot.clone());

    // The simulated PX4 and the runtime's MAVLink link.
    let mut px4 = Px4Endpoint::bind(0, Px4Rules::default()).context("binding the simulated PX4")?;
    let step = Duration::from_millis(s.step_ms);
    let stream_hz = 1000.0 / s.step_ms as f64;
    let mut flight = config.flight.clone();
    flight.connection = px4.connection_string()?;
    flight.allow_offboard = true;
    flight.allow_arm = true;
    // One telemetry sample per stream per step, all from the same vehicle state.
    flight.telemetry.odometry_hz = stream_hz;
    flight.telemetry.local_position_ned_hz = stream_hz;
    flight.telemetry.attitude_quaternion_hz = stream_hz;
    let mut commands = LatestWriter::<VelocityCommand>::new();
    let mut telemetry_out = LatestWriter::<Telemetry>::new();
    let mut telemetry = telemetry_out.reader();
    let mut health_out = LatestWriter::<FlightHealth>::new();
    let mut health = health_out.reader();
    let link = FlightLink::start(
        &flight,
        LinkIo {
            commands: commands.reader(),
            telemetry: telemetry_out,
            health: health_out,
            setpoint_log: None,
        },
    )
    .context("starting the runtime's MAVLink link")?;

    // The simulated servos and the runtime's serial thread.
    let mut gimbal_config = GimbalConfig::with_port(PathBuf::new());
    let yaw_id = gimbal_config.yaw.servo_id;
    let pitch_id = gimbal_config.pitch.servo_id;
    let centre = gimbal_config.yaw.offset_counts;
    let mut servos = SimServos::spawn(
        yaw_id,
        pitch_id,
        centre,
        ServoParams {
            max_speed_counts_s: s.servo_max_speed_counts_s,
            noise_std_counts: s.servo_noise_std_counts,
        },
        seed,
    )?;
    gimbal_config.port = servos.path().to_path_buf();
    gimbal_config.yaw.limit_deg = f64::from(policy_config.limits.camera_yaw_limit_deg);
    gimbal_config.pitch.limit_deg = f64::from(policy_config.limits.camera_pitch_limit_deg);
    gimbal_config
        .validate()
        .map_err(|e| anyhow::anyhow!("simulated gimbal config: {e}"))?;
    let yaw_cal = gimbal_config.yaw.calibration();
    let pitch_cal = gimbal_config.pitch.calibration();
    let (mut gimbal_commands, gimbal_sub) = gimbal::latest::<Stamped<GimbalCommand>>();
    let (gimbal_pub, mut gimbal_feedback) = gimbal::latest::<Stamped<GimbalFeedback>>();
    let gimbal_thread = GimbalThread::spawn(&gimbal_config, gimbal_sub, gimbal_pub)
        .context("starting the runtime's servo thread on the simulated bus")?;

    // The attention/policy steps, configured for the simulated camera.
    let mut perception = config.perception.clone();
    perception.camera = camera_model(&intrinsics);
    perception.mount = MountConfig {
        pivot_in_body_m: mount.offset.map(|v| v as f32),
        camera_from_pivot_m: [0.0; 3],
    };
    let mut observations = ObservationBuilder::new(&perception).map_err(|e| anyhow::anyhow!(e))?;
    let mut policy = policy_config
        .reactive_policy()
        .map_err(|e| anyhow::anyhow!(e))?;
    let mut shaper = policy_config
        .action_shaper()
        .map_err(|e| anyhow::anyhow!(e))?;
    let mut stats = VoxelStatistics::new(s.voxel_size_m)?;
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

    let steps_per_tick = (stream_hz / s.policy_hz).round() as u64;
    let max_mission_steps = (seconds * stream_hz).ceil() as u64;
    // Engagement should take a few seconds; give up well after the runtime's own retries.
    let max_preroll_steps = (30.0 * stream_hz) as u64;
    let strip_every = (max_mission_steps
        / steps_per_tick
        / u64::from(s.attention_every)
        / u64::from(s.strip_frames.max(1)))
    .max(1);

    let progress = options.progress.then(|| {
        let bar = indicatif::ProgressBar::new(max_mission_steps);
        bar.set_style(
            indicatif::ProgressStyle::with_template("{prefix} [{bar:30}] {msg} ({elapsed})")
                .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
        );
        bar.set_prefix(format!("sim {world_name} {:?}", policy_config.camera_mode));
        bar
    });

    let mut cam_frame = CameraFrame::default();
    let mut heatmap = vec![0.0f32; HEATMAP_W * HEATMAP_H];
    let mut have_heatmap = false;
    let mut fixations: Vec<[f32; 2]> = Vec::new();
    let mut recording = Recording {
        trajectory: Vec::new(),
        headings: Vec::new(),
        strip: Vec::new(),
    };
    let (mut render_ms, mut attention_ms, mut policy_ms) = (Vec::new(), Vec::new(), Vec::new());
    let (mut frames, mut attention_frames, mut dropped, mut sync_timeouts) = (0u64, 0u64, 0, 0);
    let mut sim_time = Duration::ZERO;
    let mut mission_steps = 0u64;
    let mut preroll_steps = 0u64;
    let mut mission_start = None;
    let mut goal_reached = false;
    let mut last_command: Option<VelocityCommand> = None;

    loop {
        // 1. The simulated PX4 receives what the runtime sent.
        let received_before = px4.sim.stats().setpoints;
        if lock_step {
            wait_until(&mut px4, sim_time, &vehicle, &mut sync_timeouts, |p| {
                p.sim.stats().setpoints > received_before
            });
        } else {
            let due = wall_start + sim_time;
            if let Some(wait) = due.checked_duration_since(Instant::now()) {
                std::thread::sleep(wait);
            }
            px4.pump(sim_time, vehicle.state(), &vehicle.attitude());
        }

        // 2. Before engagement: hold, and let PX4's rules and the runtime's engage logic run.
        if mission_start.is_none() {
            let engaged = health.latest().is_some_and(|h| h.engaged);
            if engaged && px4.sim.armed() && px4.sim.in_offboard() {
                mission_start = Some(sim_time);
            } else {
                commands.publish(VelocityCommand::hold(Instant::now()));
                preroll_steps += 1;
                if preroll_steps > max_preroll_steps {
                    bail!(
                        "the runtime did not engage offboard within {} s of sim time (PX4 stats {:?}); see the log",
                        max_preroll_steps / stream_hz as u64,
                        px4.sim.stats()
                    );
                }
                sim_time += step;
                continue;
            }
        }

        // 3. A policy tick: camera frame, GazeLNN, observation, policy, action.
        if mission_steps.is_multiple_of(steps_per_tick) {
            let tick = mission_steps / steps_per_tick;
            if lock_step {
                if let Some(odometry_us) = px4.sim.last_odometry_us() {
                    wait_until(&mut px4, sim_time, &vehicle, &mut sync_timeouts, |_| {
                        telemetry
                            .latest()
                            .is_some_and(|t| t.autopilot_time_us >= odometry_us)
                    });
                }
                let readings = servos.readings();
                wait_until(&mut px4, sim_time, &vehicle, &mut sync_timeouts, |_| {
                    gimbal_feedback.latest().is_some_and(|f| {
                        f.value.yaw.reading.map(|r| r.raw) == Some(readings[0])
                            && f.value.pitch.reading.map(|r| r.raw) == Some(readings[1])
                    })
                });
            }
            let [pan_raw, tilt_raw] = servos.positions();
            let pan_deg = raw_to_angle(&yaw_cal, pan_raw);
            let tilt_deg = raw_to_angle(&pitch_cal, tilt_raw);
            let pose = pose_of(&vehicle, pan_deg, tilt_deg);
            pose_slot.set(StampedPose {
                pose,
                stamp_ns: sim_time.as_nanos() as u64,
            });
            let t = Instant::now();
            camera.next_frame(&mut cam_frame)?;
            render_ms.push(ms_since(t));
            frames += 1;

            let attention_tick = tick.is_multiple_of(u64::from(s.attention_every));
            if attention_tick {
                let t = Instant::now();
                let image = cam_frame.to_rgb_image();
                let scanpath = model.predict(&image).context("GazeLNN on a sim frame")?;
                scanpath.heatmap_into(
                    HEATMAP_W,
                    HEATMAP_H,
                    config.attention.heatmap_sigma,
                    &mut heatmap,
                );
                fixations.clone_from(&scanpath.fixations);
                attention_ms.push(ms_since(t));
                attention_frames += 1;
                have_heatmap = true;
            }
            let mask = HeatmapMask::new(
                &heatmap,
                HEATMAP_W as u32,
                HEATMAP_H as u32,
                s.fixation_threshold,
            )?;
            stats.add_frame(camera.rendered(), have_heatmap.then_some(&mask));
            if options.out_dir.is_some()
                && attention_tick
                && recording.strip.len() < s.strip_frames as usize
                && (tick / u64::from(s.attention_every)).is_multiple_of(strip_every)
            {
                recording
                    .strip
                    .push(strip_row(&cam_frame, &fixations, &heatmap));
            }

            let t = Instant::now();
            let tel = telemetry.latest().cloned().unwrap_or_default();
            let (roll, pitch, _) = tel.attitude.euler_angles();
            let measured = gimbal_feedback
                .latest()
                .and_then(|f| f.value.angles_deg())
                .unwrap_or((0.0, 0.0));
            let inputs = ObservationInputs {
                depth: DepthImageRef::new(s.camera_width, s.camera_height, cam_frame.depth_mm())?,
                // Only a fresh prediction: the policy aims relative to the current camera
                // angles, so re-using an old heatmap would repeat the same turn each tick.
                heatmap: attention_tick
                    .then(|| HeatmapRef::new(HEATMAP_W as u32, HEATMAP_H as u32, &heatmap))
                    .transpose()?,
                state: RobotState {
                    position_ned_m: tel.position_ned,
                    velocity_ned_m_s: tel.velocity_ned,
                    yaw_rad: tel.yaw,
                    tilt: BodyTilt {
                        roll_rad: roll,
                        pitch_rad: pitch,
                    },
                },
                goal_ned_m: next_waypoint(&route, &mut route_index, &vehicle, world.goal),
                camera: CameraAngles {
                    yaw_rad: (measured.0 as f32).to_radians(),
                    pitch_rad: (measured.1 as f32).to_radians(),
                },
            };
            let shaped = match observations.build(inputs) {
                Ok(obs) => {
                    let action = policy.act(obs);
                    shaper.shape(&action, tel.yaw).ok()
                }
                Err(_) => None,
            };
            policy_ms.push(ms_since(t));
            let (command, gimbal_command) = match shaped {
                Some(shaped) => (
                    VelocityCommand {
                        vn: shaped.setpoint.velocity_ned_m_s.x,
                        ve: shaped.setpoint.velocity_ned_m_s.y,
                        vd: shaped.setpoint.velocity_ned_m_s.z,
                        yaw_rate: shaped.setpoint.yaw_rate_rad_s,
                        stamp: Instant::now(),
                    },
                    GimbalCommand {
                        yaw_deg: f64::from(shaped.camera.yaw_rad.to_degrees()),
                        pitch_deg: f64::from(shaped.camera.pitch_rad.to_degrees()),
                    },
                ),
                None => {
                    dropped += 1;
                    (
                        VelocityCommand::hold(Instant::now()),
                        GimbalCommand {
                            yaw_deg: 0.0,
                            pitch_deg: 0.0,
                        },
                    )
                }
            };
            commands.publish(command);
            gimbal_commands.publish(Stamped::now(gimbal_command));
            last_command = Some(command);
            if lock_step {
                let goals = [
                    yaw_cal.angle_to_raw(gimbal_command.yaw_deg),
                    pitch_cal.angle_to_raw(gimbal_command.pitch_deg),
                ];
                wait_until(&mut px4, sim_time, &vehicle, &mut sync_timeouts, |p| {
                    let sp = p.sim.last_setpoint();
                    sp.velocity
                        == Vector3::new(
                            f64::from(command.vn),
                            f64::from(command.ve),
                            f64::from(command.vd),
                        )
                        && sp.yaw_rate == f64::from(command.yaw_rate)
                });
                wait_until(&mut px4, sim_time, &vehicle, &mut sync_timeouts, |_| {
                    servos.goals() == goals
                });
            }
            recording.trajectory.push(vehicle.state().position);
            recording.headings.push((pose.position, pose.yaw));
        } else if let Some(command) = last_command {
            // Keep the command fresh for the runtime's staleness check between ticks.
            if !lock_step {
                commands.publish(VelocityCommand {
                    stamp: Instant::now(),
                    ..command
                });
            }
        }

        // 4. Physics.
        vehicle
            .set_setpoint(px4.sim.vehicle_setpoint())
            .context("the simulated PX4's setpoint")?;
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
            break;
        }
        if mission_steps >= max_mission_steps {
            break;
        }
    }
    if let Some(bar) = &progress {
        bar.finish_and_clear();
    }
    recording.trajectory.push(vehicle.state().position);

    let link_stats = link.stop().context("stopping the MAVLink link")?;
    drop(gimbal_thread.stop());
    let wall = wall_start.elapsed().as_secs_f64();
    let summary = stats.summary();
    let px4_stats = px4.sim.stats();
    let result = SimSummary {
        world: world_name,
        seed,
        camera: policy_config.camera_mode,
        clock: s.clock,
        goal_reached,
        time_s: mission_steps as f64 / stream_hz,
        path_length_m: vehicle.path_length(),
        collisions: vehicle.collisions(),
        min_obstacle_distance_m: vehicle.min_obstacle_distance(),
        offboard_engaged: mission_start.is_some(),
        offboard_rejected: px4_stats.offboard_rejected,
        offboard_losses: px4_stats.offboard_losses,
        setpoints_received: px4_stats.setpoints,
        setpoint_rate_hz: link_stats.setpoints_sent as f64 / wall.max(1e-9),
        max_setpoint_gap_ms: link_stats.max_setpoint_gap.as_secs_f64() * 1e3,
        max_setpoint_gap_sim_ms: px4_stats.max_setpoint_gap.as_secs_f64() * 1e3,
        frames,
        attention_frames,
        dropped_frames: dropped,
        sync_timeouts,
        latency: StageLatency {
            render: Latency::of(&mut render_ms),
            attention: Latency::of(&mut attention_ms),
            policy: Latency::of(&mut policy_ms),
        },
        voxels_total: summary.all.voxels,
        fixation_voxels: summary.fixation.voxels,
        voxels: summary.all,
        fixation: summary.fixation,
        wall_s: wall,
    };
    if let Some(dir) = &options.out_dir {
        write_outputs(dir, &world, &stats, &recording, &result)?;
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

fn ms_since(t: Instant) -> f64 {
    t.elapsed().as_secs_f64() * 1e3
}

/// The calibration's raw-to-angle for a fractional (true) servo position.
fn raw_to_angle(cal: &crate::gimbal::AxisCalibration, raw: f64) -> f64 {
    f64::from(cal.direction.signum()) * (raw - f64::from(cal.offset_counts)) / cal.counts_per_degree
}

/// One strip row: RGB with the scanpath and heatmap, depth, heatmap.
fn strip_row(frame: &CameraFrame, fixations: &[[f32; 2]], heatmap: &[f32]) -> RgbImage {
    let (w, h) = frame.colour_size();
    let mut rgb = frame.to_rgb_image();
    crate::viz::overlay_heatmap(&mut rgb, heatmap, HEATMAP_W, HEATMAP_H);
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
            let hx = (x as usize * HEATMAP_W / w as usize).min(HEATMAP_W - 1);
            let hy = (y as usize * HEATMAP_H / h as usize).min(HEATMAP_H - 1);
            row.put_pixel(2 * w + x, y, crate::viz::ramp(heatmap[hy * HEATMAP_W + hx]));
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
         frames {} (GazeLNN {}), dropped {}, lock-step sync timeouts {}\n\
         latency: render {}; attention {}; policy {}\n\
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
        s.sync_timeouts,
        lat(&s.latency.render),
        lat(&s.latency.attention),
        lat(&s.latency.policy),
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
