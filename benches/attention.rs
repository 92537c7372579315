//! GazeLNN inference speed: the encoder, one CfC step, a whole 8-fixation frame
//! (preprocessing of an 800x600 frame included), single-threaded as in flight, and the
//! preprocessing alone (the resize to the network's input and its normalisation) of an 800x600
//! OSIE image and of a 1280x720 camera frame.

use criterion::{criterion_group, criterion_main, Criterion};
use gazepilot::attention::{AttentionConfig, GazeLnn, ModelSource, Resampler};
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
    let meta = model.meta().clone();
    let (w, h) = (meta.input_width, meta.input_height);
    let mut resampler = Resampler::new(w, h, meta.mean, meta.std);
    let mut input = vec![0.0f32; 3 * w * h];
    let camera = image::imageops::resize(&image, 1280, 720, image::imageops::FilterType::Triangle);
    for (name, frame) in [
        ("preprocess_800x600", &image),
        ("preprocess_1280x720", &camera),
    ] {
        group.bench_function(name, |b| {
            b.iter(|| {
                let (fw, fh) = frame.dimensions();
                resampler.resample_into(frame.as_raw(), fw as usize, fh as usize, &mut input);
                black_box(input[0])
            })
        });
    }
    group.finish();
}

criterion_group!(benches, attention);
criterion_main!(benches);
