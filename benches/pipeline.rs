//! The camera-to-setpoint path on the replayed fixture frames, as the pipeline threads run it:
//! GazeLNN (predict + 96x54 heatmap), the observation (depth, registration, occupancy), the
//! reactive policy and the action shaping into a LOCAL_NED setpoint. Threads and hand-offs are
//! left out: they add microseconds, and the loopback tests cover them.
//!
//! `cargo bench --bench pipeline`

use std::hint::black_box;
use std::path::Path;
use std::sync::Arc;

use criterion::{criterion_group, criterion_main, Criterion};
use gazepilot::attention::{AttentionConfig, GazeLnn, ModelSource};
use gazepilot::camera::{
    CameraSource, Frame, FrameStatus, ManualClock, Pacing, ReplayOptions, ReplaySource,
};
use gazepilot::perception::{CameraAngles, HeatmapRef, PerceptionConfig};
use gazepilot::policy::{ObservationBuilder, ObservationInputs, Policy, PolicyConfig, RobotState};
use nalgebra::Vector3;

const HEATMAP_W: usize = 96;
const HEATMAP_H: usize = 54;

fn fixture_frames() -> (Vec<Frame>, PerceptionConfig) {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/replay");
    let options = ReplayOptions {
        looping: false,
        pacing: Pacing::LockStep,
    };
    let mut source = ReplaySource::open(&dir, options, Arc::new(ManualClock::new(0)))
        .expect("the replay fixture");
    let mut perception = PerceptionConfig::default();
    if let Some(model) = source.info().model {
        perception.camera = model;
    }
    let mut frames = Vec::new();
    let mut frame = Frame::default();
    while let Ok(FrameStatus::Frame) = source.next_frame(&mut frame) {
        frames.push(frame.clone());
    }
    (frames, perception)
}

fn camera_to_setpoint(c: &mut Criterion) {
    let (frames, perception) = fixture_frames();
    let images: Vec<image::RgbImage> = frames.iter().map(Frame::to_rgb_image).collect();
    let mut model =
        GazeLnn::load(&ModelSource::Embedded, AttentionConfig::default()).expect("GazeLNN");
    let mut builder = ObservationBuilder::new(&perception).expect("perception config");
    let policy_config = PolicyConfig::default();
    let mut policy = policy_config.reactive_policy().expect("policy");
    let mut shaper = policy_config.action_shaper().expect("shaper");
    let mut heatmap = vec![0.0f32; HEATMAP_W * HEATMAP_H];
    let sigma = AttentionConfig::default().heatmap_sigma;
    let state = RobotState::default();
    let goal = Vector3::new(5.0, 0.0, -1.0);

    let mut step = |i: usize, attend: bool| {
        let frame = &frames[i % frames.len()];
        if attend {
            let scanpath = model.predict(&images[i % images.len()]).expect("predict");
            scanpath.heatmap_into(HEATMAP_W, HEATMAP_H, sigma, &mut heatmap);
        }
        let inputs = ObservationInputs {
            depth: frame.depth_image().expect("depth"),
            heatmap: HeatmapRef::new(HEATMAP_W as u32, HEATMAP_H as u32, &heatmap).ok(),
            state,
            goal_ned_m: goal,
            camera: CameraAngles::CENTRED,
        };
        let obs = builder.build(inputs).expect("observation");
        let action = policy.act(obs);
        shaper.shape(&action, state.yaw_rad).expect("finite action")
    };

    let mut group = c.benchmark_group("pipeline");
    group.sample_size(20);
    let mut i = 0;
    group.bench_function(
        "camera_to_setpoint (attention + observation + policy + shaping)",
        |b| {
            b.iter(|| {
                i += 1;
                black_box(step(i, true))
            })
        },
    );
    group.bench_function("observation + policy + shaping (heatmap reused)", |b| {
        b.iter(|| {
            i += 1;
            black_box(step(i, false))
        })
    });
    group.finish();
}

criterion_group!(benches, camera_to_setpoint);
criterion_main!(benches);
