//! Batch stepping throughput: env-steps/s at 1, 64, 1024 and 16384 envs, and at 1024 envs on
//! one thread against all of them (parallel efficiency = rate(N threads) / (N × rate(1))).
//!
//! `cargo bench -p osteodrill-sim --bench batch`. Each iteration is one batch step (one
//! decision period of every env: 10 haptic cycles, 100 inner steps at the defaults); the
//! throughput criterion prints is env-steps/s. Haptic cycles/s = env-steps/s × 10.

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};
use osteodrill_sim::{AutoresetMode, Batch, Breakthrough, FeedControl, ModelConfig, Seeds, Task};

fn warm<T: Task>(task: T, n: usize, action: &[f32]) -> (Batch<T>, Vec<f32>) {
    let mut batch = Batch::new(task, n, 0, AutoresetMode::SameStep).unwrap();
    batch.reset(Seeds::Base(0), None).unwrap();
    let actions: Vec<f32> = action
        .iter()
        .copied()
        .cycle()
        .take(n * action.len())
        .collect();
    // Warm up past the first episode starts so resets are counted at their natural rate.
    for _ in 0..20 {
        batch.step(&actions).unwrap();
    }
    (batch, actions)
}

fn bench_task<T: Task>(c: &mut Criterion, name: &str, task: impl Fn() -> T, action: &[f32]) {
    let mut group = c.benchmark_group(name);
    group.sample_size(10);
    for &n in &[1usize, 64, 1024, 16384] {
        let (mut batch, actions) = warm(task(), n, action);
        group.throughput(Throughput::Elements(n as u64));
        group.bench_with_input(BenchmarkId::from_parameter(n), &n, |b, _| {
            b.iter(|| batch.step(&actions).unwrap())
        });
    }
    // Parallel efficiency: the same 1024 envs on 1 thread and on every core.
    let cores = std::thread::available_parallelism()
        .map(|n| n.get())
        .unwrap_or(1);
    for threads in [1, cores] {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        let t = task();
        let (mut batch, actions) = pool.install(move || warm(t, 1024, action));
        group.throughput(Throughput::Elements(1024));
        group.bench_with_input(
            BenchmarkId::new("1024_envs_threads", threads),
            &threads,
            |b, _| b.iter(|| pool.install(|| batch.step(&actions).unwrap())),
        );
    }
    group.finish();
}

fn batch_step(c: &mut Criterion) {
    let cfg = ModelConfig::default();
    // Feed at 2 mm/s (a = −0.2 of 5 mm/s) and 1000 rpm (a ≈ 0: 0.105 rad of 0.21).
    bench_task(
        c,
        "feed_control_step",
        || FeedControl::new(&cfg.physics(), &cfg.feed_control),
        &[-0.2, -0.003],
    );
    bench_task(
        c,
        "breakthrough_step",
        || Breakthrough::new(&cfg.physics(), &cfg.breakthrough, &cfg.detector),
        &[0.0],
    );
}

criterion_group!(benches, batch_step);
criterion_main!(benches);
