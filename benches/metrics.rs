//! Speed of the scanpath metrics: one 8-vs-8 pair (all metrics and each alone), the human
//! baseline of one OSIE-sized image (15 subjects, 210 ordered pairs), and Itti-Koch on one
//! 800x600 frame.

use criterion::{criterion_group, criterion_main, Criterion};
use gazepilot::eval::baselines::{itti_koch_scanpath, IttiKochConfig};
use gazepilot::eval::dataset::{ImageRecord, SubjectScanpath};
use gazepilot::eval::metrics::{self, score_pair, Fixation, MetricConfig};
use gazepilot::eval::runner::{score_human_image, EvalConfig, MetricStats};
use std::hint::black_box;

/// A deterministic pseudo-random scanpath (a small LCG; no dependency needed).
fn scanpath(seed: u64, len: usize) -> Vec<Fixation> {
    let mut state = seed
        .wrapping_mul(6364136223846793005)
        .wrapping_add(1442695040888963407);
    let mut next = move || {
        state = state
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (state >> 11) as f64 / (1u64 << 53) as f64
    };
    (0..len)
        .map(|_| Fixation::new(next() * 800.0, next() * 600.0, 100.0 + next() * 300.0))
        .collect()
}

fn points(path: &[Fixation]) -> Vec<[f64; 2]> {
    path.iter().map(|f| [f.x, f.y]).collect()
}

fn bench_pair(c: &mut Criterion) {
    let cfg = MetricConfig::new(800.0, 600.0);
    let (a, b) = (scanpath(1, 8), scanpath(2, 8));
    let (pa, pb) = (points(&a), points(&b));
    c.bench_function("score_pair 8x8 (all metrics)", |bench| {
        bench.iter(|| score_pair(black_box(&a), black_box(&b), &cfg).unwrap())
    });
    c.bench_function("fastdtw 8x8", |bench| {
        bench.iter(|| metrics::fastdtw(black_box(&pa), black_box(&pb), 1))
    });
    c.bench_function("dtw 8x8", |bench| {
        bench.iter(|| metrics::dtw(black_box(&pa), black_box(&pb)))
    });
    c.bench_function("tde 8x8", |bench| {
        bench.iter(|| metrics::tde(black_box(&pa), black_box(&pb), 3))
    });
    let (la, lb) = (points(&scanpath(3, 120)), points(&scanpath(4, 130)));
    c.bench_function("fastdtw 120x130", |bench| {
        bench.iter(|| metrics::fastdtw(black_box(&la), black_box(&lb), 1))
    });
}

fn bench_human_image(c: &mut Criterion) {
    let image = ImageRecord {
        image: "synthetic.jpg".into(),
        width: 800,
        height: 600,
        subjects: (0..15)
            .map(|s| SubjectScanpath {
                subject: serde_json::json!(s),
                fixations: scanpath(100 + s, 9),
            })
            .collect(),
    };
    let cfg = EvalConfig::default();
    c.bench_function("human baseline, one image (210 pairs)", |bench| {
        bench.iter(|| {
            let mut stats = MetricStats::default();
            score_human_image(black_box(&image), &cfg, &mut stats).unwrap();
            stats
        })
    });
}

fn bench_itti_koch(c: &mut Criterion) {
    let img = image::RgbImage::from_fn(800, 600, |x, y| {
        image::Rgb([(x % 256) as u8, (y % 256) as u8, ((x * y) % 251) as u8])
    });
    let cfg = IttiKochConfig::default();
    c.bench_function("itti-koch 800x600", |bench| {
        bench.iter(|| itti_koch_scanpath(black_box(&img), 800, 600, &cfg))
    });
}

criterion_group!(benches, bench_pair, bench_human_image, bench_itti_koch);
criterion_main!(benches);
