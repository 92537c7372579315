//! The lock-step executor: the flight core called by the simulator on a manual clock.
//!
//! Each sim step (`step_ms`) runs, on one thread and in this order:
//! 1. the simulated PX4's telemetry due at this instant, decoded by the runtime's own
//!    [`Telemetry`]; its offboard state machine ([`OffboardController`]) asks PX4 for streams,
//!    offboard and arming, as the MAVLink link does, with the messages passed in memory;
//! 2. every policy period, a frame rendered at the camera's true pose and GazeLNN on it;
//! 3. [`Core::tick`](crate::tick::Core::tick) with the newest of everything;
//! 4. the setpoint to PX4 and the gimbal goal through the real SCS driver to the emulated
//!    servos (an in-memory bus);
//! 5. physics: the vehicle and the servos advance one step.
//!
//! Nothing waits and nothing reads the wall clock except to measure how long work took, so a
//! flight is a function of (config, world, seed): the same bit for bit on any machine load.

use std::sync::Arc;
use std::time::Duration;

use anyhow::{Context, Result};
use mavlink::dialects::common::MavMessage;

use crate::bus::Stamped;
use crate::camera::Frame as CameraFrame;
use crate::flight::setpoint::{velocity_setpoint, Target};
use crate::flight::telemetry::{px4_mode, Applied};
use crate::flight::{OffboardController, SentSetpoint, Telemetry, VelocityCommand};
use crate::gimbal::emulator::{EmulatedServo, LoopbackPort, ServoBusEmulator};
use crate::gimbal::{GimbalCommand, GimbalConfig, GimbalDriver, GimbalFeedback};
use crate::pipeline::flightlog::{FlightLog, LogSender, Record, Stage};
use crate::recording::Recording;
use crate::tick::{AttentionInput, Core, FrameInput, TickInputs};
use crate::time::{Clock, ManualClock, Stopwatch};

use super::camera::{SimCamera, StampedPose, TruthFrame};
use super::px4::{Px4Rules, Px4Sim, PX4_HEADER};
use super::runner::{Flown, Latency, Mission, RuntimeFigures, SimConfig};
use super::servos::ServoMotion;
use super::training::{heatmap_reward, RewardWeights};

/// The MAVLink link without sockets: PX4's messages go straight into the runtime's telemetry
/// decoder and its commands and setpoints straight into the simulated PX4.
struct MemoryLink {
    px4: Px4Sim,
    controller: OffboardController,
    telemetry: Telemetry,
    target: Target,
    inbox: Vec<MavMessage>,
    setpoints_sent: u64,
}

impl MemoryLink {
    /// One step of the link at sim time `t` (the clock reads `now`).
    fn exchange(&mut self, t: Duration, now: std::time::Instant, mission: &Mission) {
        self.px4.tick(t);
        let state = mission.vehicle.state();
        self.px4
            .telemetry_due(t, state, &mission.vehicle.attitude(), &mut self.inbox);
        for message in self.inbox.drain(..) {
            if let Applied::Ack(ack) = self
                .telemetry
                .apply(&PX4_HEADER, &message, self.target, now)
            {
                self.controller.on_ack(&ack, now);
            }
        }
        if let Some(command) = self.controller.update(&self.telemetry, now) {
            if let Some(reply) = self.px4.handle(&command, t) {
                if let Applied::Ack(ack) =
                    self.telemetry.apply(&PX4_HEADER, &reply, self.target, now)
                {
                    self.controller.on_ack(&ack, now);
                }
            }
        }
    }

    /// Streams one setpoint carrying `command` (hold unless engaged and fresh).
    fn send_setpoint(
        &mut self,
        command: Option<&VelocityCommand>,
        t: Duration,
        now: std::time::Instant,
    ) -> SentSetpoint {
        let setpoint = self.controller.setpoint(command, now);
        let boot_ms = u32::try_from(t.as_millis()).unwrap_or(u32::MAX);
        self.px4
            .handle(&velocity_setpoint(&setpoint, self.target, boot_ms), t);
        self.setpoints_sent += 1;
        self.controller.events().for_each(drop);
        SentSetpoint {
            command: setpoint,
            sent_at: now,
            engaged: self.controller.is_engaged(),
        }
    }
}

/// The two servos behind the real driver: the SCS protocol in memory, motion modelled here.
struct ServoBus {
    driver: GimbalDriver<LoopbackPort>,
    ids: [u8; 2],
    motion: [ServoMotion; 2],
}

impl ServoBus {
    fn new(config: &GimbalConfig, mission: &Mission, clock: &ManualClock) -> Self {
        let ids = [config.yaw.servo_id, config.pitch.servo_id];
        let centre = config.yaw.offset_counts;
        let mut servos = ids.map(|id| EmulatedServo::new(id, centre));
        for servo in &mut servos {
            servo.follow_goal = false;
        }
        let port = LoopbackPort::new(ServoBusEmulator::new(servos.to_vec()));
        Self {
            driver: GimbalDriver::new(port, config, clock.shared()),
            ids,
            motion: mission.servo_motion(centre),
        }
    }

    /// Moves both servos toward their goals for `dt` and latches fresh noisy readings.
    fn step(&mut self, dt: f64) {
        let bus = &mut self.driver.port_mut().bus;
        for (id, motion) in self.ids.iter().zip(&mut self.motion) {
            if let Some(servo) = bus.servo_mut(*id) {
                motion.step(servo.goal_position(), dt);
                servo.set_present_position(motion.reading());
            }
        }
    }

    /// True positions in counts (pan, tilt), for the renderer.
    fn positions(&self) -> [f64; 2] {
        self.motion.each_ref().map(ServoMotion::position)
    }
}

/// Flies `mission` in lock-step and reports what the runtime's side did.
pub fn fly(config: &SimConfig, mission: &mut Mission) -> Result<Flown> {
    let clock = ManualClock::new(0);
    let runtime_config = mission.runtime_config(config, String::new(), None)?;
    let started = clock.now();
    let mut core = Core::new(&runtime_config, Some(mission.camera_model()), None, started)?;
    let mut model = runtime_config.attention.load()?;
    let gimbal_config = runtime_config.gimbal.clone().expect("the sim has a gimbal");
    let mut servos = ServoBus::new(&gimbal_config, mission, &clock);
    let mut link = MemoryLink {
        px4: Px4Sim::new(Px4Rules::default()),
        controller: OffboardController::new(&runtime_config.flight, started),
        telemetry: Telemetry::default(),
        target: runtime_config.flight.target(),
        inbox: Vec::with_capacity(16),
        setpoints_sent: 0,
    };
    let (truth_tx, truth) = crossbeam_channel::unbounded::<TruthFrame>();
    let mut camera = SimCamera::direct(mission.world.clone(), mission.renderer(), Some(truth_tx));
    let (heatmap_w, heatmap_h) = mission.heatmap_size;
    let sigma = runtime_config.attention.heatmap_sigma;
    let mut frame = Arc::new(CameraFrame::new(1, 1, 1, 1));
    let mut heatmap = vec![0.0f32; heatmap_w as usize * heatmap_h as usize];
    let mut fixations: Vec<[f32; 2]> = Vec::with_capacity(8);
    let mut image = image::RgbImage::new(1, 1);
    let mut figures = RuntimeFigures::default();
    // The runtime's flight log, as `gazepilot run` writes it; unbounded, so that no record is
    // dropped and the log is as deterministic as the flight.
    let flight_log = FlightLog::create(runtime_config.log.flight_log.as_deref(), started)
        .with_context(|| {
            format!(
                "cannot create the flight log {:?}",
                runtime_config.log.flight_log
            )
        })?;
    let recording = Recording::start(
        &runtime_config,
        true,
        Some(mission.camera_model()),
        clock.zero(),
        started,
    )?;
    let flight_log = flight_log.with_recorder(recording.as_ref().map(Recording::recorder));
    let mut recording = recording;
    let (record_tx, record_rx) = crossbeam_channel::unbounded();
    let (setpoint_tx, setpoint_rx) = crossbeam_channel::unbounded();
    let logger = std::thread::Builder::new()
        .name("flight-log".into())
        .spawn(move || flight_log.run(record_rx, setpoint_rx))
        .context("cannot start the flight-log thread")?;
    let log = LogSender {
        tx: record_tx,
        dropped: Default::default(),
    };
    let (mut attention_ms, mut policy_ms, mut end_to_end_ms) = (Vec::new(), Vec::new(), Vec::new());

    let mut command: Option<VelocityCommand> = None;
    let mut gimbal_goal = GimbalCommand::default();
    let mut feedback: Option<Stamped<GimbalFeedback>> = None;
    let mut frame_at = None;
    let mut attention_at = None;
    let mut sim_time = Duration::ZERO;
    let mut step_index = 0u64;
    let mut mission_start: Option<Duration> = None;
    // The training env's h, for `mean_h`: how centred the fixations the policy steered by were.
    let reward_weights = RewardWeights::default();
    let (mut h_sum, mut h_steps) = (0.0f64, 0u64);
    let mut was_holding = true;
    let mut first_mission_step = 0u64;
    let outcome: Result<()> = loop {
        clock.set(sim_time);
        let now = clock.now();
        link.exchange(sim_time, now, mission);

        // Every policy period a frame at the camera's true pose, and GazeLNN on it.
        let capture = step_index.is_multiple_of(mission.steps_per_tick);
        let mut watch = None;
        let [pan, tilt] = servos.positions();
        let pose = mission.camera_pose(&gimbal_config, pan, tilt);
        if capture {
            watch = Some(Stopwatch::start());
            if let Err(error) = camera.capture(
                StampedPose {
                    pose,
                    stamp_ns: clock.now_ns(),
                },
                writable(&mut frame),
            ) {
                break Err(anyhow::anyhow!("the simulated camera: {error}"));
            }
            figures.frames += 1;
            frame_at = Some(now);
            log.send(Record::Frame {
                at: now,
                seq: frame.seq,
                stamp_ns: frame.stamp_ns,
            });
            let (w, h) = frame.colour_size();
            if image.dimensions() != (w, h) {
                image = image::RgbImage::new(w, h);
            }
            image.copy_from_slice(frame.rgb());
            let gazelnn = Stopwatch::start();
            match model.predict(&image) {
                Ok(scanpath) => {
                    scanpath.heatmap_into(
                        heatmap_w as usize,
                        heatmap_h as usize,
                        sigma,
                        &mut heatmap,
                    );
                    fixations.clone_from(&scanpath.fixations);
                    attention_ms.push(gazelnn.elapsed_ms());
                    log.timing(Stage::Attention, now, gazelnn.elapsed());
                    figures.attention_frames += 1;
                    attention_at = Some(now);
                }
                Err(error) => break Err(anyhow::anyhow!("GazeLNN on a simulated frame: {error}")),
            }
        }

        let frame_input = frame_at.map(|at| FrameInput { frame: &frame, at });
        let inputs = TickInputs {
            frame: frame_input,
            attention: match (frame_input, attention_at) {
                (Some(frame), Some(at)) => Some(AttentionInput {
                    frame,
                    heatmap: &heatmap,
                    fixations: &fixations,
                    at,
                }),
                _ => None,
            },
            telemetry: Some(&link.telemetry),
            flight: Some(link.controller.health(now)),
            servo: feedback.as_ref(),
            waypoint: capture.then(|| mission.next_waypoint()),
            thread_failed: false,
        };
        let out = core.tick(&inputs, now);
        if let Some(recording) = &mut recording {
            recording.ticks.record(&core, &inputs, &out, now);
        }
        log.send(Record::Telemetry(now, link.telemetry));
        if let Some(servo) = &feedback {
            log.send(Record::Servo(servo.at, servo.value));
        }
        for event in core.events() {
            log.send(Record::Failsafe(event.clone()));
        }
        figures.failsafe_events += core.events().len();
        if out.holding && !was_holding && mission_start.is_some() {
            figures.holds_in_flight += 1;
        }
        was_holding = out.holding;
        if out.policy_step && mission_start.is_some() && !out.held_step {
            h_sum += f64::from(heatmap_reward(core.observation(), &reward_weights));
            h_steps += 1;
        }
        if out.held_step {
            figures.held_steps += 1;
        }
        if out.rejected.is_some() {
            figures.rejected_actions += 1;
        }
        if let Some(message) = out.policy_panic {
            break Err(anyhow::anyhow!("the policy panicked: {message}"));
        }
        if let Some(timing) = out.timing {
            policy_ms.push(timing.policy.as_secs_f64() * 1e3);
            log.timing(Stage::Observation, now, timing.observation);
            log.timing(Stage::Policy, now, timing.policy);
            log.timing(Stage::Shaping, now, timing.shaping);
        }
        if let Some(next) = out.command {
            command = Some(next.velocity);
            gimbal_goal = next.gimbal;
        }
        if let (true, Some(watch)) = (out.policy_step && capture, watch) {
            end_to_end_ms.push(watch.elapsed_ms());
        }

        // The setpoint to PX4, the goals to the servos.
        let _ = setpoint_tx.send(link.send_setpoint(command.as_ref(), sim_time, now));
        feedback = Some(Stamped {
            // The goals written and both potentiometers read, as the serial thread's cycle does.
            value: servos.driver.cycle(gimbal_goal),
            at: now,
        });

        // The mission clock starts at the first step flown: PX4 armed in offboard, the link
        // engaged and the failsafe released.
        let engaged = link.px4.armed() && link.px4.in_offboard() && link.controller.is_engaged();
        if mission_start.is_none() && engaged && !out.holding && out.policy_step && !out.held_step {
            mission_start = Some(sim_time);
            first_mission_step = step_index;
            // The frames of the wait on the ground are not part of the mission's grids.
            let seq = figures.frames - 1;
            truth
                .try_iter()
                .filter(|f| f.seq == seq)
                .for_each(|f| mission.feed.rendered(f));
        } else if mission_start.is_some() {
            truth.try_iter().for_each(|f| mission.feed.rendered(f));
        }
        if mission_start.is_some() {
            if capture {
                let tick = (step_index - first_mission_step) / mission.steps_per_tick;
                mission.record(&pose);
                let seq = figures.frames - 1;
                if let Err(error) = mission.attended(seq, &frame, &fixations, &heatmap, tick) {
                    break Err(error);
                }
            }
        } else if step_index > mission.max_preroll_steps {
            break Err(anyhow::anyhow!(
                "the runtime did not engage offboard within {} s of sim time (PX4 stats {:?})",
                mission.max_preroll_steps / mission.stream_hz() as u64,
                link.px4.stats()
            ));
        }

        // Physics.
        if let Err(error) = mission.fly_vehicle(link.px4.vehicle_setpoint()) {
            break Err(error);
        }
        servos.step(mission.step.as_secs_f64());
        sim_time += mission.step;
        step_index += 1;
        if mission_start.is_some() && mission.after_step() {
            break Ok(());
        }
    };
    // The mission is over: hand PX4 back as the flight link does at a stop, streaming hold
    // setpoints until PX4 has taken the vehicle or the hand-back timeout has passed.
    if outcome.is_ok() {
        link.controller.begin_hand_back();
        let until = sim_time + runtime_config.flight.hand_back_timeout();
        while !link.controller.handed_back() && sim_time < until {
            clock.set(sim_time);
            let now = clock.now();
            link.exchange(sim_time, now, mission);
            let _ = setpoint_tx.send(link.send_setpoint(None, sim_time, now));
            mission.fly_vehicle(link.px4.vehicle_setpoint())?;
            sim_time += mission.step;
        }
    }
    drop((log, setpoint_tx));
    let _ = logger.join();
    let recording = recording.map(Recording::finish).transpose();
    outcome?;
    let recording = recording.context("the recording")?;
    for rendered in truth.try_iter() {
        mission.feed.rendered(rendered);
    }
    let px4 = link.px4.stats();
    let flown_s = sim_time.as_secs_f64();
    figures.setpoint_rate_hz = link.setpoints_sent as f64 / flown_s.max(1e-9);
    figures.max_setpoint_gap_ms = px4.max_setpoint_gap.as_secs_f64() * 1e3;
    figures.mean_h = (h_steps > 0).then(|| h_sum / h_steps as f64);
    figures.attention = Latency::of(&mut attention_ms);
    figures.policy = Latency::of(&mut policy_ms);
    figures.end_to_end = Latency::of(&mut end_to_end_ms);
    Ok(Flown {
        offboard_engaged: mission_start.is_some(),
        px4_mode_at_end: px4_mode::name(link.px4.main_mode(), link.px4.sub_mode()),
        px4,
        runtime: figures,
        recording,
        sim_lag: None,
    })
}

/// The frame to capture into: this one, or a new one while a recorder still holds it (the
/// capture overwrites every pixel, so nothing is copied).
fn writable(frame: &mut Arc<CameraFrame>) -> &mut CameraFrame {
    if Arc::get_mut(frame).is_none() {
        *frame = Arc::new(CameraFrame::new(1, 1, 1, 1));
    }
    Arc::get_mut(frame).expect("a frame no one else holds")
}
