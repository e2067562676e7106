use osteodrill_sim::{AutoresetMode, Batch, FeedControl, ModelConfig, Seeds};
use std::time::Instant;
fn main() {
    let n: usize = std::env::args().nth(1).map(|a| a.parse().unwrap()).unwrap_or(1024);
    let mut cfg = ModelConfig::default(); if let Ok(d) = std::env::var("DT") { cfg.timing.dt_s = d.parse().unwrap(); }
    let mut b = Batch::new(FeedControl::new(&cfg), n, 0, AutoresetMode::SameStep).unwrap();
    b.reset(Seeds::Base(0), None).unwrap();
    let act: Vec<f32> = [-0.2f32, -0.003].iter().copied().cycle().take(2 * n).collect();
    for _ in 0..20 { b.step(&act).unwrap(); }
    let steps = 2_000_000 / n + 10;
    let t = Instant::now();
    for _ in 0..steps { b.step(&act).unwrap(); }
    let el = t.elapsed().as_secs_f64();
    println!("{n} envs: {:.0} env-steps/s", (steps * n) as f64 / el);
}
