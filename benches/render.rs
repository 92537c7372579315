//! Renders one RGB + depth frame of the simulated D455 at the default resolution, and adds it
//! to the voxel statistics, as the simulator does every camera frame.

use std::hint::black_box;

use criterion::{criterion_group, criterion_main, Criterion};
use gazepilot::sim::{
    CameraPose, GimbalMount, Intrinsics, RenderSettings, Renderer, VoxelStatistics, World,
};

fn bench_render(c: &mut Criterion) {
    let renderer = Renderer::new(Intrinsics::default(), RenderSettings::default());
    let mut frame = renderer.new_frame();
    let k = renderer.intrinsics;
    // The office is the world the sim flies by default; the warehouse has the most objects.
    for name in ["warehouse", "office"] {
        let world = World::generate(name, 1).expect("named world");
        let pose = CameraPose::on_gimbal(
            world.start,
            world.start_yaw,
            0.3,
            -0.1,
            &GimbalMount::default(),
        );
        c.bench_function(
            &format!("render_rgbd_{}x{}_{name}", k.width, k.height),
            |b| {
                b.iter(|| {
                    renderer
                        .render_into(black_box(&world), black_box(&pose), &mut frame)
                        .expect("render")
                })
            },
        );
    }
    let heat: Vec<f32> = (0..96 * 54).map(|i| (i % 7) as f32 / 7.0).collect();
    let mask = gazepilot::sim::HeatmapMask::new(&heat, 96, 54, 0.5).expect("mask");
    let mut stats = VoxelStatistics::new(0.2).expect("voxels");
    c.bench_function("voxels_add_frame", |b| {
        b.iter(|| stats.add_frame(black_box(&frame), Some(&mask)))
    });
}

criterion_group!(benches, bench_render);
criterion_main!(benches);
