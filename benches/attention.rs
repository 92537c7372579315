//! GazeLNN inference speed: the encoder, one CfC step, and a whole 8-fixation frame
//! (preprocessing of an 800x600 frame included), single-threaded as in flight.

use criterion::{criterion_group, criterion_main, Criterion};
use gazepilot::attention::{AttentionConfig, GazeLnn, ModelSource};
use std::hint::black_box;

fn attention(c: &mut Criterion) {
    let mut model = GazeLnn::load(&ModelSource::Embedded, AttentionConfig::default()).unwrap();
    let image = image::open(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/assets/osie-samples/1005.jpg"
    ))
    .unwrap()
    .to_rgb8();
    let mut group = c.benchmark_group("gazelnn");
    group.sample_size(20);
    group.bench_function("frame_8_fixations", |b| {
        b.iter(|| black_box(model.predict(&image).unwrap().fixations[7]))
    });
    group.bench_function("encoder", |b| {
        b.iter(|| black_box(model.bench_encoder().unwrap()))
    });
    group.bench_function("step", |b| {
        b.iter(|| black_box(model.bench_step().unwrap()))
    });
    group.finish();
}

criterion_group!(benches, attention);
criterion_main!(benches);
