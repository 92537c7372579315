//! The gimbal serial thread against an emulated SCS bus on a pseudo-terminal: the real
//! `serialport` open path, real bytes, injected corruption and silence.
#![cfg(unix)]

use gazepilot::bus::Validate;
use std::time::{Duration, Instant};

use gazepilot::bus::{latest, LatestReader, LatestWriter, Stamped};
use gazepilot::gimbal::emulator::{Fault, PtyServoBus, ServoBusEmulator};
use gazepilot::gimbal::{
    BusCounters, GimbalCommand, GimbalConfig, GimbalError, GimbalFeedback, GimbalThread,
};

/// Generous: the machine is shared, and these are guards against hanging, not timings.
const PATIENCE: Duration = Duration::from_secs(10);

struct Rig {
    bus: PtyServoBus,
    config: GimbalConfig,
    commands: LatestWriter<Stamped<GimbalCommand>>,
    feedback: LatestReader<Stamped<GimbalFeedback>>,
    thread: Option<GimbalThread>,
}

impl Rig {
    fn start(configure: impl FnOnce(&mut GimbalConfig)) -> Self {
        let bus = PtyServoBus::spawn(ServoBusEmulator::pan_tilt(1, 2)).expect("pty");
        let mut config = GimbalConfig::with_port(bus.path());
        // A slow rate and long read timeout keep a loaded test machine from adding timeouts.
        config.rate_hz = 50.0;
        config.read_timeout_ms = 10;
        config.servo_timeout_ms = 100;
        configure(&mut config);
        config.validate().expect("valid test config");
        let (commands, command_rx) = latest();
        let (feedback_tx, feedback) = latest();
        let thread = GimbalThread::spawn(
            &config,
            gazepilot::time::MonotonicClock::shared(),
            command_rx,
            feedback_tx,
        )
        .expect("driver starts");
        Self {
            bus,
            config,
            commands,
            feedback,
            thread: Some(thread),
        }
    }

    fn command(&mut self, yaw_deg: f64, pitch_deg: f64) {
        self.commands.publish(Stamped {
            value: GimbalCommand { yaw_deg, pitch_deg },
            at: std::time::Instant::now(),
        });
    }

    /// Waits for feedback satisfying `done`, failing with the last feedback seen.
    fn wait_for(&mut self, what: &str, done: impl Fn(&GimbalFeedback) -> bool) -> GimbalFeedback {
        let give_up = Instant::now() + PATIENCE;
        let mut last = None;
        while Instant::now() < give_up {
            if let Some(fb) = self.feedback.wait_newer(Duration::from_millis(200)) {
                if done(&fb.value) {
                    return fb.value;
                }
                last = Some(fb.value);
            }
        }
        panic!("gave up waiting for {what}; last feedback: {last:?}");
    }

    fn counters(&mut self) -> BusCounters {
        self.wait_for("any feedback", |_| true).counters
    }
}

impl Drop for Rig {
    fn drop(&mut self) {
        if let Some(thread) = self.thread.take() {
            let _ = thread.stop();
        }
    }
}

fn near(a: f64, b: f64, counts_per_degree: f64) -> bool {
    (a - b).abs() <= 0.5 / counts_per_degree + 1e-9
}

#[test]
fn driver_follows_commands_reads_angles_and_centres_on_stop() {
    let mut rig = Rig::start(|c| {
        c.pitch.direction = -1;
        c.yaw.offset_counts = 530;
    });
    let (yaw_cal, pitch_cal) = (rig.config.yaw.calibration(), rig.config.pitch.calibration());
    rig.command(20.0, -15.0);
    let fb = rig.wait_for("measured angles at the command", |fb| {
        fb.angles_deg().is_some_and(|(y, p)| {
            near(y, 20.0, yaw_cal.counts_per_degree) && near(p, -15.0, pitch_cal.counts_per_degree)
        })
    });
    assert!(!fb.servo_timeout());
    assert_eq!(
        rig.bus.bus().servo(1).unwrap().goal_position(),
        yaw_cal.angle_to_raw(20.0)
    );
    assert_eq!(
        rig.bus.bus().servo(2).unwrap().goal_position(),
        pitch_cal.angle_to_raw(-15.0)
    );

    // Beyond the soft limit: the servo gets the limit, and the reading says so.
    rig.command(-80.0, 0.0);
    rig.wait_for("yaw clamped to -45", |fb| {
        fb.yaw
            .reading
            .is_some_and(|r| near(r.angle_deg, -45.0, yaw_cal.counts_per_degree))
    });

    let counters = rig.thread.take().unwrap().stop().expect("no panic");
    assert!(counters.reads_ok >= 2);
    // The last write crosses the pty asynchronously: wait for the emulator to apply it.
    let give_up = Instant::now() + PATIENCE;
    let goals = || {
        let bus = rig.bus.bus();
        let goal = |id| bus.servo(id).unwrap().goal_position();
        (goal(1), goal(2))
    };
    while goals() != (530, 512) && Instant::now() < give_up {
        std::thread::sleep(Duration::from_millis(5));
    }
    assert_eq!(goals(), (530, 512), "both axes centred after stop");
}

#[test]
fn corrupted_frames_are_counted_and_the_driver_recovers() {
    let mut rig = Rig::start(|_| {});
    rig.command(10.0, 10.0);
    type Counter = fn(&BusCounters) -> u64;
    let cases: [(Fault, &str, Counter); 6] = [
        (Fault::CorruptChecksum, "bad checksum", |c| c.bad_checksums),
        (Fault::ReplyAsId(7), "wrong id", |c| c.wrong_ids),
        (Fault::Truncate { keep: 5 }, "truncated", |c| c.truncated),
        (
            Fault::GarbageBefore(vec![0x13, 0x37, 0xFF, 0x00, 0xAA]),
            "garbage",
            |c| c.garbage_bytes,
        ),
        (Fault::ErrorFlags(0x20), "servo error flags", |c| {
            c.bad_replies
        }),
        (Fault::Drop, "lost reply", |c| c.timeouts),
    ];
    for (fault, what, counter) in cases {
        let before = rig.counters();
        rig.bus.bus().inject(fault);
        let after = rig.wait_for(what, |fb| counter(&fb.counters) > counter(&before));
        assert_eq!(rig.bus.bus().pending_faults(), 0, "{what}: fault consumed");
        // Recovery: both axes read successfully again after the fault.
        let reads_after_fault = after.counters.reads_ok;
        let fb = rig.wait_for("recovery", |fb| {
            fb.counters.reads_ok >= reads_after_fault + 2
        });
        assert!(fb.angles_deg().is_some(), "{what}");
        assert!(
            !fb.servo_timeout(),
            "{what}: one bad reply is not a servo timeout"
        );
    }
    let thread = rig.thread.take().unwrap();
    assert!(!thread.is_finished(), "faults are never fatal");
    thread.stop().expect("no panic");
}

#[test]
fn a_silent_servo_raises_the_timeout_flag_until_it_answers_again() {
    let mut rig = Rig::start(|_| {});
    rig.wait_for("both servos read", |fb| fb.angles_deg().is_some());
    rig.bus.bus().servo_mut(2).unwrap().silent = true;
    let fb = rig.wait_for("pitch timeout flag", GimbalFeedback::servo_timeout);
    assert!(fb.pitch.timed_out);
    assert!(!fb.yaw.timed_out, "the yaw servo still answers");
    assert!(fb.counters.timeouts >= 1);

    // While silent, the last reading stays available but ages.
    let stale = fb.pitch.reading.expect("reading from before the silence");
    assert!(fb.yaw.reading.unwrap().at > stale.at);

    rig.bus.bus().servo_mut(2).unwrap().silent = false;
    let fb = rig.wait_for("flag cleared", |fb| !fb.servo_timeout());
    assert!(fb.pitch.reading.unwrap().at > stale.at);
}

#[test]
fn a_missing_port_is_a_clear_error() {
    let config = GimbalConfig::with_port("/dev/does-not-exist-gimbal");
    let (_tx, commands) = latest();
    let (feedback, _rx) = latest();
    let err = match GimbalThread::spawn(
        &config,
        gazepilot::time::MonotonicClock::shared(),
        commands,
        feedback,
    ) {
        Err(e) => e,
        Ok(_) => panic!("opening a missing device must fail"),
    };
    assert!(matches!(err, GimbalError::Open { .. }));
    let message = err.to_string();
    assert!(message.contains("/dev/does-not-exist-gimbal"), "{message}");
    assert!(message.contains("1000000"), "{message}");
}
