//! Quick look at the Breakthrough task per detector: `cargo run --release --example plunge -p osteodrill-sim [EPISODES]`.
use osteodrill_sim::detector::DetectorKind;
use osteodrill_sim::{AutoresetMode, Batch, Breakthrough, ModelConfig, Seeds};
fn main() {
    let n: usize = std::env::args().nth(1).map(|a| a.parse().unwrap()).unwrap_or(200);
    for kind in DetectorKind::ALL {
        let mut cfg = ModelConfig::default();
        cfg.detector.kind = kind;
        let mut b = Batch::new(Breakthrough::new(&cfg), n, 0, AutoresetMode::Disabled).unwrap();
        b.reset(Seeds::Base(0), None).unwrap();
        let mut done = vec![None; n];
        while done.iter().any(|d| d.is_none()) {
            let mask: Vec<bool> = done.iter().map(|d| d.is_some()).collect();
            if mask.iter().any(|&m| m) { b.reset(Seeds::Continue, Some(&mask)).unwrap(); }
            b.step(&vec![0.0; n]).unwrap();
            let v = b.view();
            for i in 0..n { if done[i].is_none() && (v.terminated[i] || v.truncated[i]) { done[i] = Some(v.info[i]); } }
        }
        let d: Vec<_> = done.into_iter().map(|x| x.unwrap()).collect();
        let fa = d.iter().filter(|i| i.false_alarm).count();
        let miss = d.iter().filter(|i| i.injury).count();
        let mut o: Vec<f64> = d.iter().filter(|i| !i.injury && !i.false_alarm).map(|i| i.overshoot_m * 1e3).collect();
        o.sort_by(f64::total_cmp);
        let q = |p: f64| if o.is_empty() { f64::NAN } else { o[((o.len() - 1) as f64 * p) as usize] };
        let lat: Vec<f64> = d.iter().filter(|i| !i.false_alarm && i.alarm_time_s.is_finite()).map(|i| (i.alarm_time_s - i.onset_time_s) * 1e3).collect();
        let lat_mean = lat.iter().sum::<f64>() / lat.len().max(1) as f64;
        println!("{:<18} false_alarm {fa:>4} miss {miss:>4} overshoot p50 {:.2} p95 {:.2} max {:.2} mm latency {lat_mean:.0} ms", kind.name(), q(0.5), q(0.95), q(1.0));
    }
}
