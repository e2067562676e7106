use osteodrill_sim::{scenario, ModelConfig};
fn main() {
    let mut cfg = ModelConfig::default();
    cfg.bone.randomize = false;
    cfg.sensors.noise_scale = 0.0;
    let r = scenario::drill(&cfg, 0);
    for s in r.samples.iter().step_by(500) {
        println!("t={:.3} x={:.3}mm v={:.3}mm/s w={:.2} F={:.1} M={:.4} T={:.2} i={:.3} layer={} tm={:.4}", s.t_s, s.depth_m*1e3, s.feed_rate_m_s*1e3, s.omega_s_rad_s, s.thrust_n, s.torque_nm, s.temperature_c, s.current_a, s.layer, s.t_m_nm);
    }
    let idle = scenario::paper_idle(&cfg);
    for s in idle.iter().step_by(100) { println!("idle t={:.2} th={:.3} w={:.2} tm={:.5}", s.t_s, s.theta_m_rad, s.omega_s_rad_s, s.t_m_nm); }
    let load = scenario::paper_load(&cfg);
    for s in load.iter().step_by(50) { println!("load t={:.2} w={:.2} text={:.3} tm={:.4} i={:.2}", s.t_s, s.omega_s_rad_s, s.t_ext_nm, s.t_m_nm, s.current_a); }
}
