//! The training environment's speed: one policy step of one environment (the shaped action,
//! a policy period of vehicle and servo physics, a rendered frame, the proxy heatmap and the
//! observation), with the reactive expert choosing the actions, episodes reset as they end.
//!
//! `cargo bench --bench training`

use std::hint::black_box;

use criterion::{criterion_group, criterion_main, Criterion};
use gazepilot::policy::Policy;
use gazepilot::sim::runner::SimConfig;
use gazepilot::sim::training::{EnvConfig, TrainEnv};

fn bench(c: &mut Criterion) {
    let sim = SimConfig::default_config().unwrap();
    let mut env = TrainEnv::new(&sim, EnvConfig::default(), 1).unwrap();
    let mut expert = sim.policy.reactive_policy().unwrap();
    let mut obs = env.reset().unwrap().clone();
    c.bench_function("training env step (reactive expert)", |b| {
        b.iter(|| {
            let action = expert.act(&obs);
            let t = env.step(black_box(&action)).unwrap();
            obs.clone_from(if t.terminated || t.truncated {
                expert.reset();
                env.reset().unwrap()
            } else {
                env.observation()
            });
        })
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);
