//! The software-in-the-loop executor: the threaded flight runtime, started as `gazepilot run`
//! starts it, against simulated peers over the real protocols.
//!
//! Its camera thread reads a [`SimCamera`] paced at the policy rate, its GazeLNN and core
//! stages run unchanged, its MAVLink threads talk to a [`Px4Endpoint`] over UDP loopback and
//! its serial thread to [`SimServos`] over a pseudo-terminal. Sim time follows the wall clock
//! (the runtime keeps its own timers, as in flight), so a flight depends on the machine's load;
//! the lock-step executor ([`super::lockstep`]) is the deterministic one. The simulator only adds
//! what a mission planner would (the next waypoint) and watches the runtime's slots.

use std::time::Duration;

use anyhow::{bail, Context, Result};

use crate::bus::LatestWriter;
use crate::flight::telemetry::px4_mode;
use crate::gimbal::GimbalConfig;
use crate::pipeline::flightlog::Stage;
use crate::pipeline::{Runtime, RuntimeOptions};
use crate::time::MonotonicClock;

use super::camera::{PoseSlot, Shutter, SimCamera, StampedPose};
use super::px4::{Px4Endpoint, Px4Rules};
use super::runner::{Flown, Latency, Mission, RuntimeFigures, SimConfig};
use super::servos::SimServos;

/// Flies `mission` through the threaded runtime in real time.
pub fn fly(config: &SimConfig, mission: &mut Mission) -> Result<Flown> {
    let s = &config.sim;
    let clock = MonotonicClock::shared();
    let defaults = GimbalConfig::with_port("");
    let centre = defaults.yaw.offset_counts;
    let pose_at = |mission: &Mission, positions: [f64; 2]| {
        mission.camera_pose(&defaults, positions[0], positions[1])
    };

    // The simulated D455 at the policy rate, the simulated PX4 on UDP loopback and the two
    // servos on a pseudo-terminal.
    let pose_slot = PoseSlot::new(StampedPose {
        pose: pose_at(mission, [f64::from(centre); 2]),
        stamp_ns: 0,
    });
    let shutter = Shutter::Paced {
        pose: pose_slot.clone(),
        period: Duration::from_secs_f64(1.0 / s.policy_hz),
        clock: clock.clone(),
    };
    let (truth_tx, truth) = crossbeam_channel::unbounded();
    let camera = SimCamera::new(
        mission.world.clone(),
        mission.renderer(),
        shutter,
        Some(truth_tx),
    );
    let mut px4 = Px4Endpoint::bind(0, Px4Rules::default()).context("binding the simulated PX4")?;
    let mut servos = SimServos::spawn(
        defaults.yaw.servo_id,
        defaults.pitch.servo_id,
        centre,
        s.servo_params(),
        mission.seed,
    )?;

    let runtime_config =
        mission.runtime_config(config, px4.connection_string()?, Some(servos.path()))?;
    let gimbal_config = runtime_config
        .gimbal
        .clone()
        .expect("set by runtime_config");
    // The simulated PX4 and vehicle stand in for hardware with its own CPU: given the priority
    // the runtime's MAVLink threads get, the machine's load does not stall them.
    let sim_priority = runtime_config
        .flight
        .realtime_priority
        .max(runtime_config.runtime.realtime_priority);
    let mut waypoints = LatestWriter::new();
    let waypoint_reader = waypoints.reader();
    let mut runtime = Runtime::start_with(
        runtime_config,
        Box::new(camera),
        RuntimeOptions {
            policy: None,
            clock: Some(clock.clone()),
            waypoints: Some(waypoint_reader),
            observe: true,
            overwrite_recording: true,
        },
    )
    .context("starting the runtime against the simulator")?;
    let mut watch = runtime.take_observers().expect("observe was asked for");
    let mut attention = watch
        .attention
        .take()
        .context("the sim config turns GazeLNN off ([attention] enabled = false)")?;

    // Sim time 0 is now, with the runtime up: counted from before its start (GazeLNN loads in
    // about half a second), the first steps would catch up without waiting, and the simulated
    // PX4 would see a gap in the setpoint stream that only the simulator made.
    let _sim_priority = crate::sched::RealtimeScope::enter("sil-sim", sim_priority);
    let wall_start = clock.now();
    if let Err(error) = px4.stamp_arrivals(clock.clone(), wall_start) {
        tracing::warn!(
            "no kernel receive stamps ({error}): the simulated PX4 measures setpoint gaps by \
             the sim step that reads them"
        );
    }
    let mut sim_time = Duration::ZERO;
    let mut preroll_steps = 0u64;
    let mut mission_steps = 0u64;
    let mut mission_started = false;
    let (mut was_holding, mut holds_in_flight) = (false, 0u64);
    let mut last_attended: Option<u64> = None;
    let mut max_lag = (Duration::ZERO, Duration::ZERO);
    let outcome: Result<()> = loop {
        clock.sleep_until(wall_start + sim_time);
        let lag = clock.now().saturating_duration_since(wall_start + sim_time);
        if lag > max_lag.0 {
            max_lag = (lag, sim_time);
        }
        px4.pump(
            sim_time,
            mission.vehicle.state(),
            &mission.vehicle.attitude(),
        );
        if let Some(error) = runtime.failure() {
            break Err(anyhow::anyhow!("the runtime failed: {error}"));
        }
        // Before the mission the vehicle waits on the ground for PX4's rules, the runtime's
        // engage logic and its failsafe's release.
        if !mission_started {
            let engaged = watch.health.latest().is_some_and(|h| h.engaged);
            if px4.sim.armed() && px4.sim.in_offboard() && engaged && !runtime.status().holding {
                mission_started = true;
                // The frames of the wait on the ground are not part of the mission's grids.
                truth.try_iter().for_each(drop);
                last_attended = attention.latest().map(|a| a.frame().seq);
            } else {
                preroll_steps += 1;
                if preroll_steps > mission.max_preroll_steps {
                    break Err(anyhow::anyhow!(
                        "the runtime did not engage offboard within {} s (PX4 stats {:?}); see the log",
                        mission.max_preroll_steps / mission.stream_hz() as u64,
                        px4.sim.stats()
                    ));
                }
                sim_time += mission.step;
                continue;
            }
        }
        let holding = runtime.status().holding;
        if holding && !was_holding {
            holds_in_flight += 1;
        }
        was_holding = holding;
        let tick = mission_steps / mission.steps_per_tick;
        if mission_steps.is_multiple_of(mission.steps_per_tick) {
            waypoints.publish(mission.next_waypoint());
            let pose =
                mission.camera_pose(&gimbal_config, servos.positions()[0], servos.positions()[1]);
            pose_slot.set(StampedPose {
                pose,
                stamp_ns: sim_time.as_nanos() as u64,
            });
            mission.record(&pose);
        }
        // What the camera rendered and what GazeLNN made of it, for the voxel grids.
        for frame in truth.try_iter() {
            mission.feed.rendered(frame);
        }
        let fresh = attention
            .latest()
            .filter(|a| last_attended.is_none_or(|seen| a.frame().seq > seen));
        if let Some(attended) = fresh {
            let seq = attended.frame().seq;
            last_attended = Some(seq);
            let result = mission.attended(
                seq,
                attended.frame(),
                attended.fixations(),
                attended.heatmap(),
                tick,
            );
            if let Err(error) = result {
                break Err(error);
            }
        }
        // Physics.
        if let Err(error) = mission.fly_vehicle(px4.sim.vehicle_setpoint()) {
            break Err(error);
        }
        servos.step(mission.step.as_secs_f64());
        sim_time += mission.step;
        mission_steps += 1;
        if mission.after_step() {
            break Ok(());
        }
    };
    // Stop the runtime (the link last, after it has handed PX4 back), then count what the
    // camera rendered last. The simulated PX4 keeps answering, and the vehicle keeps flying,
    // while the runtime stops.
    // The simulator's own lateness: where it is large, the PX4-side gaps are the simulator's.
    tracing::debug!(
        lag = ?max_lag.0,
        at = ?max_lag.1,
        px4_gap = ?px4.sim.stats().max_setpoint_gap,
        px4_gap_ended_at = ?px4.sim.stats().max_setpoint_gap_at,
        "SIL: the sim loop's largest lag behind real time"
    );
    let stopping = std::thread::spawn(move || runtime.stop());
    while !stopping.is_finished() {
        clock.sleep_until(wall_start + sim_time);
        px4.pump(
            sim_time,
            mission.vehicle.state(),
            &mission.vehicle.attitude(),
        );
        // The mission's outcome is already decided: a bad setpoint here only stops the vehicle.
        let _ = mission.fly_vehicle(px4.sim.vehicle_setpoint());
        sim_time += mission.step;
    }
    let summary = stopping
        .join()
        .map_err(|_| anyhow::anyhow!("stopping the runtime panicked"))?;
    outcome?;
    if let Some(error) = summary.errors.first() {
        bail!("the runtime reported an error: {error}");
    }
    for frame in truth.try_iter() {
        mission.feed.rendered(frame);
    }
    let stage = |name: Stage| {
        summary
            .latency
            .iter()
            .find(|l| l.stage == name)
            .map_or_else(Latency::default, |l| Latency {
                p50_ms: l.p50_ms,
                p99_ms: l.p99_ms,
                samples: l.count,
            })
    };
    Ok(Flown {
        offboard_engaged: mission_started,
        px4_mode_at_end: px4_mode::name(px4.sim.main_mode(), px4.sim.sub_mode()),
        px4: px4.sim.stats(),
        runtime: RuntimeFigures {
            // The runtime's observations stay inside its threads.
            mean_h: None,
            frames: summary.frames,
            attention_frames: summary.attended_frames,
            dropped_frames: summary.dropped_frames,
            rejected_actions: summary.rejected_actions,
            held_steps: summary.held_steps,
            failsafe_events: summary.failsafe_events.len(),
            holds_in_flight,
            setpoint_rate_hz: summary.setpoint_rate_hz,
            max_setpoint_gap_ms: summary.max_setpoint_gap_ms,
            attention: stage(Stage::Attention),
            policy: stage(Stage::Policy),
            end_to_end: stage(Stage::EndToEnd),
        },
        recording: summary.recording.clone(),
        sim_lag: Some(max_lag),
    })
}
