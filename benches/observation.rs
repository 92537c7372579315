//! The observation builder on one synthetic 848x480 D455 depth frame: depth pooling, heatmap
//! registration, the occupancy grid, the volumetric map (ray casting a frame, cutting the grid
//! and its explored layer from it), all together, and the reactive (exploring and saliency-only gaze) and the learned
//! policies on the result.
//!
//! `cargo bench --bench observation`

use std::hint::black_box;

use criterion::{criterion_group, criterion_main, Criterion};
use gazepilot::perception::{
    BodyTilt, CameraAngles, DepthConfig, DepthImageRef, DepthProcessor, HeatmapRef,
    HeatmapRegistrar, OccupancyBuilder, PerceptionConfig, PoolingMethod, VoxelMap,
};
use gazepilot::policy::{
    ObservationBuilder, ObservationInputs, Policy, PolicyConfig, PolicyKind, RobotState,
};
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};

const WIDTH: u32 = 848;
const HEIGHT: u32 = 480;

/// A corridor scene: a wall at 4 m, a pole at 1.5 m, the floor in the lower rows, speckle holes.
fn synthetic_depth() -> Vec<u16> {
    let mut pixels = vec![4000u16; (WIDTH * HEIGHT) as usize];
    for v in 0..HEIGHT {
        for u in 0..WIDTH {
            let index = (v * WIDTH + u) as usize;
            if v > 300 {
                // Floor 1.2 m below a level camera: z = fy * h / (v - cy).
                pixels[index] = (426.0 * 1200.0 / (v as f32 - 239.5)) as u16;
            }
            if (380..420).contains(&u) && v < 350 {
                pixels[index] = 1500;
            }
            if (u * 7 + v * 13) % 97 == 0 {
                pixels[index] = 0;
            }
        }
    }
    pixels
}

/// A GazeLNN-style heatmap at 96x54 in colour-image coordinates: two Gaussian fixations.
fn synthetic_heatmap() -> Vec<f32> {
    let blob =
        |u: f32, v: f32, cu: f32, cv: f32| (-((u - cu).powi(2) + (v - cv).powi(2)) / 18.0).exp();
    (0..54)
        .flat_map(|v| (0..96).map(move |u| (u as f32, v as f32)))
        .map(|(u, v)| blob(u, v, 30.0, 20.0) + 0.6 * blob(u, v, 70.0, 35.0))
        .collect()
}

fn observation(c: &mut Criterion) {
    let config = PerceptionConfig::default();
    let depth = synthetic_depth();
    let heatmap = synthetic_heatmap();
    let depth_image = DepthImageRef::new(WIDTH, HEIGHT, &depth).unwrap();
    let heatmap_ref = HeatmapRef::new(96, 54, &heatmap).unwrap();
    let camera = CameraAngles {
        pitch_rad: -0.1,
        yaw_rad: 0.3,
    };

    let mut processor = DepthProcessor::new(config.depth, WIDTH, HEIGHT).unwrap();
    let mut frame = processor.new_frame();
    processor.process(depth_image, &mut frame).unwrap();
    let obs_intrinsics = config.camera.depth.scaled_to(96, 54);

    let mut group = c.benchmark_group("observation");
    group.bench_function("depth_848x480_to_96x54", |b| {
        b.iter(|| {
            processor
                .process(black_box(depth_image), &mut frame)
                .unwrap()
        })
    });

    let min_config = DepthConfig {
        pooling: PoolingMethod::Min,
        ..config.depth
    };
    let mut min_processor = DepthProcessor::new(min_config, WIDTH, HEIGHT).unwrap();
    group.bench_function("depth_848x480_to_96x54_min", |b| {
        b.iter(|| {
            min_processor
                .process(black_box(depth_image), &mut frame)
                .unwrap()
        })
    });

    let registrar = HeatmapRegistrar::new(
        &obs_intrinsics,
        &config.camera.colour,
        &config.camera.depth_to_colour.to_isometry(),
    );
    let mut registered = vec![0.0; 96 * 54];
    group.bench_function("heatmap_registration_96x54", |b| {
        b.iter(|| {
            registrar
                .register(black_box(&frame), black_box(heatmap_ref), &mut registered)
                .unwrap()
        })
    });

    let occupancy = OccupancyBuilder::new(config.occupancy, config.mount, &obs_intrinsics).unwrap();
    let mut grid = occupancy.new_grid();
    group.bench_function("occupancy_grid_64x64", |b| {
        b.iter(|| {
            occupancy
                .build(black_box(&frame), camera, BodyTilt::default(), &mut grid)
                .unwrap()
        })
    });

    // The map: one frame ray cast into 0.1 m voxels (5184 rays up to 8 m), the camera 1 m up
    // looking north; then the 64x64 grid cut from what it holds.
    let mut map = VoxelMap::new(config.map, &obs_intrinsics).unwrap();
    let optical_to_ned = UnitQuaternion::from_basis_unchecked(&[
        Vector3::new(0.0, 1.0, 0.0),
        Vector3::new(0.0, 0.0, 1.0),
        Vector3::new(1.0, 0.0, 0.0),
    ]);
    let pose = Isometry3::from_parts(Translation3::new(0.05, 0.05, -1.05), optical_to_ned);
    group.bench_function("map_integrate_96x54", |b| {
        b.iter(|| map.integrate(black_box(&frame), black_box(&pose)).unwrap())
    });
    group.bench_function("map_cut_occupancy_64x64", |b| {
        b.iter(|| {
            map.cut_occupancy(
                &Vector3::new(0.0, 0.0, -1.0),
                0.0,
                config.occupancy.height_band_m,
                &mut grid,
            )
        })
    });

    let mut explored = vec![0.0; grid.hits().len()];
    group.bench_function("map_cut_explored_64x64", |b| {
        b.iter(|| {
            map.cut_explored(
                &Vector3::new(0.0, 0.0, -1.0),
                0.0,
                config.occupancy.height_band_m,
                &grid,
                black_box(&mut explored),
            )
        })
    });

    let mut with_map = PerceptionConfig::default();
    with_map.map.enabled = true;
    let mut builder = ObservationBuilder::new(&with_map).unwrap();
    let mut builder_without_map = ObservationBuilder::new(&config).unwrap();
    let inputs = ObservationInputs {
        depth: depth_image,
        heatmap: Some(heatmap_ref),
        state: RobotState::default(),
        goal_ned_m: Vector3::new(20.0, 0.0, 0.0),
        camera,
    };
    group.bench_function("builder_full", |b| {
        b.iter(|| black_box(builder.build(black_box(inputs)).unwrap().heatmap[0]))
    });
    group.bench_function("builder_without_map", |b| {
        b.iter(|| {
            black_box(
                builder_without_map
                    .build(black_box(inputs))
                    .unwrap()
                    .heatmap[0],
            )
        })
    });

    let policy_config = PolicyConfig::default();
    let mut policy = policy_config.reactive_policy().unwrap();
    let mut shaper = policy_config.action_shaper().unwrap();
    let obs = builder.build(inputs).unwrap().clone();
    // With the map: the exploring gaze scores its candidate aims against it.
    group.bench_function("reactive_policy_and_shaping", |b| {
        b.iter(|| {
            shaper
                .shape(&policy.act(black_box(&obs)), obs.state.yaw_rad)
                .unwrap()
        })
    });
    let saliency_only = builder_without_map.build(inputs).unwrap().clone();
    group.bench_function("reactive_policy_saliency_only_gaze", |b| {
        b.iter(|| {
            shaper
                .shape(&policy.act(black_box(&saliency_only)), obs.state.yaw_rad)
                .unwrap()
        })
    });

    // The learned policy (the embedded model, one tract step with its GRU state) on the same
    // observation; tract runs it on the calling thread, so this is one core's time.
    let learned_config = PolicyConfig {
        kind: PolicyKind::Learned,
        ..PolicyConfig::default()
    };
    let mut learned = learned_config.policy().unwrap();
    group.bench_function("learned_policy_and_shaping", |b| {
        b.iter(|| {
            shaper
                .shape(&learned.act(black_box(&obs)), obs.state.yaw_rad)
                .unwrap()
        })
    });
    group.finish();
}

criterion_group!(benches, observation);
criterion_main!(benches);
