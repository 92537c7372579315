//! What recording costs the flight core's thread: one policy-step tick (observation, policy,
//! shaping, failsafes) on flight-sized frames, alone and followed by
//! `TickRecorder::record` (the tick, the frame and the attention output handed to the
//! recorder thread, which encodes and writes them to an MCAP file meanwhile).
//!
//! Every tick here is a policy step (the worst case: in flight one tick in five is), paced at
//! the core's 50 Hz so the recorder runs beside it as in flight.
//!
//! `cargo bench --bench recording` (about four minutes, most of it sleeping)

use std::hint::black_box;
use std::sync::Arc;
use std::time::{Duration, Instant};

use criterion::{criterion_group, criterion_main, Criterion};
use gazepilot::camera::{CameraSource, Frame, ManualClock, SyntheticSource};
use gazepilot::config::Config;
use gazepilot::flight::{FlightHealth, Telemetry};
use gazepilot::recording::Recording;
use gazepilot::tick::{AttentionInput, Core, FrameInput, TickInputs};
use gazepilot::time::Clock;

/// Frames at flight size (the D455 at 1280x720 colour and 848x480 depth, as `flight.toml` asks).
fn flight_frames() -> (
    Vec<Arc<Frame>>,
    Option<gazepilot::perception::CameraModelConfig>,
) {
    let source = SyntheticSource::new((1280, 720), (848, 480), 30, None);
    let frames = (0..8)
        .map(|i| {
            let mut frame = Frame::default();
            source.render(i, &mut frame);
            Arc::new(frame)
        })
        .collect();
    (frames, source.info().model)
}

/// The core thread's period at `[failsafe] supervisor_rate_hz = 50`.
const PACE: Duration = Duration::from_millis(20);

fn policy_tick(c: &mut Criterion) {
    let (frames, model) = flight_frames();
    let dir = tempfile::tempdir().unwrap();
    let mut config = Config::default();
    config.log.recording = Some(dir.path().join("bench.mcap"));
    let heatmap = vec![0.01f32; 96 * 54];
    let fixations = [[400.0f32, 240.0]; 8];
    let mut group = c.benchmark_group("recording");
    group.sample_size(20);
    group.measurement_time(Duration::from_secs(8));
    for recorded in [false, true] {
        let clock = ManualClock::new(0);
        let mut core = Core::new(&config, model, None, clock.now()).unwrap();
        let mut recording = match recorded {
            true => Recording::start(&config, true, model, clock.zero(), clock.now()).unwrap(),
            false => None,
        };
        let period = core.policy_period();
        let mut i = 0usize;
        let mut tick = || {
            clock.advance(period);
            let now = clock.now();
            let frame = &frames[i % frames.len()];
            i += 1;
            let mut telemetry = Telemetry::default();
            telemetry.last.odometry = Some(now);
            telemetry.last.heartbeat = Some(now);
            let input = FrameInput { frame, at: now };
            let inputs = TickInputs {
                frame: Some(input),
                attention: Some(AttentionInput {
                    frame: input,
                    heatmap: &heatmap,
                    fixations: &fixations,
                    at: now,
                }),
                telemetry: Some(&telemetry),
                flight: Some(FlightHealth {
                    stamp: now,
                    heartbeat_ok: true,
                    px4_offboard: true,
                    armed: true,
                    engaged: true,
                    left_offboard: false,
                    command_fresh: true,
                    rejected_commands: 0,
                    failed_commands: 0,
                }),
                ..TickInputs::default()
            };
            let out = core.tick(&inputs, now);
            if let Some(recording) = &mut recording {
                recording.ticks.record(&core, &inputs, &out, now);
            }
            out
        };
        // Past the failsafe's recovery time: every tick below is a flown policy step.
        for _ in 0..50 {
            std::thread::sleep(PACE);
            tick();
        }
        assert!(tick().timing.is_some(), "the bench ticks must fly");
        let name = match recorded {
            true => "policy_tick_recorded",
            false => "policy_tick",
        };
        // Paced at the core's 50 Hz: the recorder thread encodes and writes between ticks as
        // in flight, so its share of the machine is in the figure and nothing is dropped.
        group.bench_function(name, |b| {
            b.iter_custom(|iterations| {
                let mut busy = Duration::ZERO;
                for _ in 0..iterations {
                    std::thread::sleep(PACE);
                    let watch = Instant::now();
                    black_box(tick().command);
                    busy += watch.elapsed();
                }
                busy
            })
        });
        if let Some(recording) = recording {
            let summary = recording.finish().unwrap();
            eprintln!(
                "recorded {} messages, {} dropped",
                summary.messages.values().sum::<u64>(),
                summary.dropped
            );
        }
    }
    group.finish();
}

criterion_group!(benches, policy_tick);
criterion_main!(benches);
