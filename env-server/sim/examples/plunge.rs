use osteodrill_sim::{AutoresetMode, Batch, Breakthrough, ModelConfig, Seeds};
fn main() {
    let cfg = ModelConfig::default();
    let n = 200;
    let mut b = Batch::new(Breakthrough::new(&cfg), n, 0, AutoresetMode::Disabled).unwrap();
    b.reset(Seeds::Base(0), None).unwrap();
    let mut done = vec![None; n];
    let mut steps = 0;
    while done.iter().any(|d| d.is_none()) && steps < 6000 {
        let mask: Vec<bool> = done.iter().map(|d| d.is_some()).collect();
        if mask.iter().any(|&m| m) { b.reset(Seeds::Base(100000), Some(&mask)).unwrap(); }
        b.step(&vec![0.0; n]).unwrap(); steps += 1;
        let v = b.view();
        for i in 0..n { if done[i].is_none() && (v.terminated[i] || v.truncated[i]) { done[i] = Some((v.info[i].overshoot_m*1e3, v.info[i].injury, v.info[i].time_s, v.truncated[i])); } }
    }
    let mut o: Vec<f64> = done.iter().map(|d| d.unwrap().0).collect();
    o.sort_by(|a,b| a.partial_cmp(b).unwrap());
    let inj = done.iter().filter(|d| d.unwrap().1).count();
    let tr = done.iter().filter(|d| d.unwrap().3).count();
    let t: f64 = done.iter().map(|d| d.unwrap().2).sum::<f64>() / n as f64;
    println!("plunge mm p5 {:.1} p50 {:.1} p95 {:.1} max {:.1}; injuries {inj}/{n}; truncated {tr}; mean episode {t:.1}s", o[n/20], o[n/2], o[n*19/20], o[n-1]);
}
