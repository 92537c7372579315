//! The training environment's speed.
//!
//! - `training env step (reactive expert)`: one policy step of one environment (the shaped
//!   action, a policy period of vehicle and servo physics, a rendered frame, the proxy heatmap
//!   and the observation), the reactive expert choosing the actions, episodes reset as they end.
//! - `vector env`: the env alone as the learner drives it, 64 environments stepped together on
//!   1 and 2 threads with fixed pseudo-random actions and autoreset; criterion's `thrpt` line is
//!   env steps a second.
//!
//! `cargo bench --bench training`

use std::hint::black_box;

use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use gazepilot::policy::Policy;
use gazepilot::sim::rng::SplitMix64;
use gazepilot::sim::runner::SimConfig;
use gazepilot::sim::training::{EnvConfig, TrainEnv, VecEnv, ACTION_DIM};

const ENVS: usize = 64;

fn expert_step(c: &mut Criterion) {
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

fn vector_env(c: &mut Criterion) {
    let sim = SimConfig::default_config().unwrap();
    // Mostly forward with some turning and looking around, as an early policy flies.
    let mut rng = SplitMix64::new(7);
    let actions: Vec<[[f32; ACTION_DIM]; ENVS]> = (0..64)
        .map(|_| {
            std::array::from_fn(|_| {
                let mut a = [0.0; ACTION_DIM];
                for (i, value) in a.iter_mut().enumerate() {
                    let centre = if i == 0 { 0.5 } else { 0.0 };
                    *value = (centre + rng.range(-0.5, 0.5) as f32).clamp(-1.0, 1.0);
                }
                a
            })
        })
        .collect();
    let mut group = c.benchmark_group("vector env");
    group.throughput(Throughput::Elements(ENVS as u64));
    for threads in [1, 2] {
        let mut envs = VecEnv::new(&sim, &EnvConfig::default(), ENVS, 1, threads).unwrap();
        let mut batch = envs.batch();
        envs.reset(batch.as_mut()).unwrap();
        let mut step = 0;
        group.bench_function(format!("{ENVS} envs, {threads} threads"), |b| {
            b.iter(|| {
                let a = &actions[step % actions.len()];
                envs.step(black_box(a), batch.as_mut()).unwrap();
                step += 1;
            })
        });
    }
    group.finish();
}

criterion_group!(benches, expert_step, vector_env);
criterion_main!(benches);
