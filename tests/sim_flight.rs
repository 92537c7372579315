//! The simulator against the flight core (lock-step) and the threaded runtime (software in the
//! loop), and the simulated PX4's offboard-loss rule seen from a MAVLink client on UDP.

use std::net::UdpSocket;
use std::time::{Duration, Instant};

use gazepilot::flight::setpoint::{arm_disarm, set_mode_offboard, velocity_setpoint, Target};
use gazepilot::flight::telemetry::px4_mode;
use gazepilot::flight::VelocityCommand;
use gazepilot::policy::{CameraMode, PolicyKind};
use gazepilot::sim::px4::{Px4Endpoint, Px4Rules};
use gazepilot::sim::runner::{self, RunOptions, SimConfig};
use gazepilot::sim::{Vehicle, VehicleParams, World};
use mavlink::dialects::common::{MavMessage, MavResult};
use mavlink::{MavHeader, MavlinkVersion};

/// A lock-step flight of the embedded config, in `world` at seed 1 (the default world if None).
fn fly(camera: CameraMode, world: Option<&str>) -> runner::SimSummary {
    let config = SimConfig::default_config().expect("embedded sim.toml is valid");
    let options = RunOptions {
        camera: Some(camera),
        world: world.map(str::to_string),
        seed: Some(1),
        ..RunOptions::default()
    };
    runner::fly(&config, &options).expect("the flight runs")
}

/// Busy loops in other processes, one per core, until dropped.
struct Saturated(Vec<std::process::Child>);

impl Saturated {
    fn all_cores() -> Self {
        let cores = std::thread::available_parallelism().map_or(2, |n| n.get());
        Self(
            (0..cores)
                .map(|_| {
                    std::process::Command::new("sh")
                        .args(["-c", "while :; do :; done"])
                        .spawn()
                        .expect("sh starts")
                })
                .collect(),
        )
    }
}

impl Drop for Saturated {
    fn drop(&mut self) {
        for child in &mut self.0 {
            let _ = child.kill();
            let _ = child.wait();
        }
    }
}

/// Everything a flight did, without what measures this machine (latencies, wall time).
fn flown(s: &runner::SimSummary) -> serde_json::Value {
    let mut value = serde_json::to_value(s).unwrap();
    let fields = value.as_object_mut().unwrap();
    fields.remove("latency");
    fields.remove("wall_s");
    value
}

/// Lock-step is a function of world and seed, by construction: two flights of one seed agree
/// to the last bit, one on an idle machine and one while every core is busy in another
/// process.
#[test]
fn lock_step_flights_of_one_seed_are_identical_under_load() {
    let config = SimConfig::default_config().expect("embedded sim.toml is valid");
    let options = RunOptions {
        seconds: Some(5.0),
        ..RunOptions::default()
    };
    let idle = runner::fly(&config, &options).expect("the first flight runs");
    let loaded = {
        let _load = Saturated::all_cores();
        runner::fly(&config, &options).expect("the second flight runs")
    };
    assert_eq!(flown(&idle), flown(&loaded), "{idle:#?}\n{loaded:#?}");
    assert!(idle.path_length_m > 1.0, "it flew, {idle:#?}");
    assert!(
        idle.offboard_engaged && idle.fixation_voxels > 0,
        "{idle:#?}"
    );
}

/// With `--out` a lock-step flight writes what `gazepilot run` would: the runtime's flight log,
/// with every setpoint PX4 received, beside the map, the strip and the summary.
#[test]
fn a_lock_step_flight_writes_the_runtime_flight_log() {
    let config = SimConfig::default_config().expect("embedded sim.toml is valid");
    let dir = tempfile::tempdir().unwrap();
    let options = RunOptions {
        seconds: Some(2.0),
        out_dir: Some(dir.path().to_path_buf()),
        ..RunOptions::default()
    };
    let s = runner::fly(&config, &options).expect("the flight runs");
    let log = std::fs::read_to_string(dir.path().join("flightlog-active.jsonl")).unwrap();
    let of_type = |kind: &str| {
        log.lines()
            .filter(|line| serde_json::from_str::<serde_json::Value>(line).unwrap()["type"] == kind)
            .count()
    };
    assert_eq!(of_type("setpoint") as u64, s.setpoints_received, "{s:#?}");
    assert_eq!(of_type("frame") as u64, s.frames, "{s:#?}");
    assert!(of_type("telemetry") > 0 && of_type("servo") > 0 && of_type("timing") > 0);
    for name in [
        "topdown-active.png",
        "frames-active.png",
        "summary-active.json",
    ] {
        assert!(dir.path().join(name).is_file(), "{name}");
    }
}

/// Software in the loop: the threaded runtime flies on its own timers against the simulated
/// PX4 on UDP and the servos on a pty (the flight setting). A short flight; what it checks
/// does not depend on how fast this machine is.
#[test]
fn software_in_the_loop_flies_the_threaded_runtime_over_the_real_links() {
    let config = SimConfig::default_config().expect("embedded sim.toml is valid");
    let options = RunOptions {
        executor: Some(runner::Executor::Sil),
        seconds: Some(10.0),
        ..RunOptions::default()
    };
    let s = runner::fly(&config, &options).expect("the flight runs");
    let what = format!("{s:#?}");
    assert!(s.offboard_engaged, "{what}");
    assert_eq!((s.offboard_losses, s.collisions), (0, 0), "{what}");
    assert_eq!(
        s.px4_mode_at_end, "AUTO.LOITER",
        "handed back at the stop, {what}"
    );
    assert!(s.path_length_m > 1.0, "it flew, {what}");
    assert!(s.attention_frames > 0 && s.voxels_total > 0, "{what}");
}

/// One lock-step flight of the default world with the active camera (~16 s of wall time).
#[test]
fn default_world_is_flown_to_the_goal_through_px4s_offboard_rules() {
    let s = fly(CameraMode::Active, None);
    let what = format!("{s:#?}");
    assert!(
        s.offboard_engaged,
        "offboard engaged via PX4's rules, {what}"
    );
    assert_eq!(s.offboard_losses, 0, "{what}");
    assert!(s.goal_reached, "{what}");
    assert_eq!(
        s.px4_mode_at_end, "AUTO.LOITER",
        "handed back at the end, {what}"
    );
    assert_eq!(s.collisions, 0, "{what}");
    // In sim time (lock-step), so not a wall-clock timing assertion.
    assert!(
        s.max_setpoint_gap_sim_ms < 150.0,
        "PX4-side setpoint gap, {what}"
    );
    assert!(s.voxels_total > 0 && s.fixation_voxels > 0, "{what}");
}

/// The paper's comparison: on the same world and seed the active camera, aimed at GazeLNN's
/// fixations with inhibition of return and exploratory saccades, sees more of the world through
/// the fixation heatmap than the fixed forward camera. Flown in the warehouse, where the margin
/// (1.32x at seed 1) leaves room for another CPU's rounding to change a chaotic flight; the
/// docs/simulator.md's sweep has every world and seed (the active camera saw more in eight of nine pairs;
/// not in the corridor at seed 1).
#[test]
fn active_camera_sees_more_fixation_voxels_than_static() {
    let active = fly(CameraMode::Active, Some("warehouse"));
    let stat = fly(CameraMode::Static, Some("warehouse"));
    assert!(
        active.goal_reached && stat.goal_reached,
        "{active:#?}\n{stat:#?}"
    );
    assert!(
        active.fixation_voxels > stat.fixation_voxels,
        "active {} vs static {} fixation-grid voxels",
        active.fixation_voxels,
        stat.fixation_voxels
    );
}

fn send(socket: &UdpSocket, message: &MavMessage) {
    let mut bytes = Vec::new();
    let header = MavHeader {
        system_id: 1,
        component_id: 191,
        sequence: 0,
    };
    mavlink::write_versioned_msg(&mut bytes, MavlinkVersion::V2, header, message).unwrap();
    socket.send(&bytes).unwrap();
}

/// Drains what the endpoint sent: the last heartbeat's (main, sub) mode and the acks.
fn receive(socket: &UdpSocket, mode: &mut Option<(u8, u8)>, acks: &mut Vec<MavResult>) {
    let mut buffer = [0u8; 2048];
    while let Ok(n) = socket.recv(&mut buffer) {
        let mut reader = mavlink::MavlinkReader::new(&buffer[..n]);
        while let Ok((_, message)) = reader.read_any_message::<MavMessage>() {
            match message {
                MavMessage::HEARTBEAT(hb) => {
                    *mode = Some((
                        px4_mode::main_mode(hb.custom_mode),
                        px4_mode::sub_mode(hb.custom_mode),
                    ))
                }
                MavMessage::COMMAND_ACK(ack) => acks.push(ack.result),
                _ => {}
            }
        }
    }
}

#[test]
fn px4_leaves_offboard_about_one_second_after_the_setpoints_stop() {
    let world = World::generate("corridor", 1).unwrap();
    let vehicle = Vehicle::at_start(VehicleParams::default(), &world).unwrap();
    let mut px4 = Px4Endpoint::bind(0, Px4Rules::default()).unwrap();
    let client = UdpSocket::bind("127.0.0.1:0").unwrap();
    client.connect(px4.local_addr().unwrap()).unwrap();
    client.set_nonblocking(true).unwrap();
    let target = Target {
        system_id: 1,
        component_id: 1,
    };
    // Injected time: 10 ms per pump, whatever the wall clock does.
    let mut now = Duration::ZERO;
    let (mut mode, mut acks) = (None, Vec::new());
    let pump = |px4: &mut Px4Endpoint, now: &mut Duration| {
        // Let the datagrams arrive before they are read.
        std::thread::sleep(Duration::from_millis(2));
        *now += Duration::from_millis(10);
        px4.pump(*now, vehicle.state(), &vehicle.attitude());
    };
    let command = VelocityCommand {
        vn: 0.5,
        ve: 0.0,
        vd: 0.0,
        yaw_rate: 0.0,
        stamp: Instant::now(),
    };

    // Stream at 20 Hz for 0.8 s, then ask for OFFBOARD and arm while still streaming.
    for i in 0..24 {
        send(&client, &velocity_setpoint(&command, target, 0));
        if i == 16 {
            send(&client, &set_mode_offboard(target, 0));
        }
        if i == 18 {
            send(&client, &arm_disarm(target, true, 0));
        }
        for _ in 0..5 {
            pump(&mut px4, &mut now);
        }
        receive(&client, &mut mode, &mut acks);
    }
    assert_eq!(
        acks,
        vec![
            MavResult::MAV_RESULT_ACCEPTED,
            MavResult::MAV_RESULT_ACCEPTED
        ]
    );
    assert!(px4.sim.in_offboard() && px4.sim.armed());
    assert_eq!(px4.sim.vehicle_setpoint().velocity.x, 0.5);

    // The runtime goes silent.
    let silent_since = now - Duration::from_millis(40);
    let mut left_after = None;
    while now < silent_since + Duration::from_secs(3) {
        pump(&mut px4, &mut now);
        if left_after.is_none() && !px4.sim.in_offboard() {
            left_after = Some(now - silent_since);
        }
    }
    let left_after = left_after.expect("PX4 left offboard");
    assert!(
        left_after > Duration::from_secs(1) && left_after <= Duration::from_millis(1100),
        "left offboard {left_after:?} after the last setpoint (COM_OF_LOSS_T = 1 s)"
    );
    assert_eq!(px4.sim.vehicle_setpoint().velocity.norm(), 0.0, "holds");
    // Its heartbeats (1 Hz) report AUTO.LOITER to the client.
    receive(&client, &mut mode, &mut acks);
    assert_eq!(mode, Some((px4_mode::AUTO, px4_mode::AUTO_LOITER)));
}

/// `gazepilot sim --compare --worlds --seeds`: one JSON pair per world and seed, and a bad
/// list is refused before anything flies.
#[test]
fn the_sweep_flies_every_world_and_seed_and_refuses_a_bad_list_up_front() {
    let run = |args: &[&str]| {
        std::process::Command::new(env!("CARGO_BIN_EXE_gazepilot"))
            .args(args)
            .output()
            .expect("gazepilot runs")
    };
    let out = run(&[
        "sim",
        "--compare",
        "--worlds",
        "corridor",
        "--seeds",
        "1,2",
        "--seconds",
        "1",
        "--json",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let pairs: serde_json::Value = serde_json::from_slice(&out.stdout).expect("JSON on stdout");
    let pairs = pairs.as_array().expect("an array of pairs");
    let seeds: Vec<u64> = pairs.iter().map(|p| p["seed"].as_u64().unwrap()).collect();
    assert_eq!(seeds, [1, 2]);
    for pair in pairs {
        assert_eq!(pair["static"]["camera"], "static", "{pair}");
        assert_eq!(pair["active"]["camera"], "active", "{pair}");
        assert_eq!(pair["active"]["world"], "corridor", "{pair}");
    }
    let bad = run(&["sim", "--compare", "--worlds", "corridor,moon"]);
    assert!(!bad.status.success());
    let stderr = String::from_utf8_lossy(&bad.stderr);
    assert!(
        stderr.contains("\"moon\"") && stderr.contains("warehouse"),
        "{stderr}"
    );
    assert!(!stderr.contains("Engaged"), "nothing flew: {stderr}");
}

#[test]
fn a_patrol_turns_round_at_the_goal_and_flies_until_the_time_is_up() {
    let config = SimConfig::default_config().expect("embedded sim.toml is valid");
    let options = RunOptions {
        seconds: Some(45.0),
        seed: Some(1),
        patrol: true,
        ..RunOptions::default()
    };
    let summary = runner::fly(&config, &options).expect("the flight runs");
    assert!(summary.goal_reached);
    assert_eq!(
        summary.laps, 1,
        "one leg to the goal in 45 s, then on the way back"
    );
    assert_eq!(
        summary.time_s, 45.0,
        "a patrol ends when the time is up, not at the goal"
    );
    assert_eq!(summary.collisions, 0);
    let soak = summary.soak.expect("a patrol is judged as a soak");
    assert_eq!(soak.holds_in_flight, 0);
    assert!(soak.rss.len() >= 4, "{:?}", soak.rss);
    assert!(soak.passed(), "{:?}", soak.failures);
}

#[test]
fn the_learned_policy_flies_the_lock_step_sim_through_the_same_core() {
    let mut config = SimConfig::default_config().expect("embedded sim.toml is valid");
    config.policy.kind = PolicyKind::Learned;
    let options = RunOptions {
        seconds: Some(6.0),
        seed: Some(2),
        ..RunOptions::default()
    };
    let learned = runner::fly(&config, &options).expect("the flight runs");
    assert_eq!(learned.policy, PolicyKind::Learned);
    assert!(learned.offboard_engaged);
    assert!(
        learned.path_length_m > 0.5,
        "it flew: {}",
        learned.path_length_m
    );
    assert_eq!(learned.rejected_actions, 0, "no step fell back to a hold");
    // The same seed again: the network and its GRU state are deterministic.
    let again = runner::fly(&config, &options).expect("the flight runs");
    assert_eq!(flown(&learned), flown(&again));
}
