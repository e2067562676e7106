//! One row per published figure: the source, its conditions, the measured value or range, the
//! model's value under the same conditions and whether it lies inside. A row's model value is
//! a single run (the default bone, the paper's scenarios) or the mean or median over seeded
//! randomised bones and hands, with the central 95 % beside it.

use rayon::prelude::*;
use serde::Serialize;
use std::f64::consts::PI;

use crate::config::ModelConfig;
use crate::physics::bone::Layer;
use crate::physics::params::{Site, TorqueSensing};
use crate::physics::rig::CycleSample;
use crate::scenario;
use crate::validation::episodes::{hand_alone, run_episodes};
use crate::validation::haptic::novice_hand;
use crate::validation::stats::{mean, percentile, Spread};

/// One published figure beside the model's.
#[derive(Debug, Clone, Serialize)]
pub struct Row {
    /// Short stable name (the tests and the JSON refer to rows by it).
    pub id: &'static str,
    /// What is compared, with its unit.
    pub quantity: &'static str,
    pub source: &'static str,
    /// The measurement's conditions.
    pub conditions: &'static str,
    /// The measured range [lo, hi] (a direction is (0, ∞) or (−∞, 0)).
    pub measured: (f64, f64),
    /// How the measurement reads in the report ("176–198", "rises").
    pub measured_text: String,
    /// The model's value compared with the range.
    pub model: f64,
    /// What `model` is ("default bone", "mean over 200 femurs", "median of 1000 plunges").
    pub model_is: String,
    /// Central 95 % of the model's values where it is a distribution.
    pub spread: Option<Spread>,
    /// The model's values behind `spread` (one per bone or hand), for the report's figures.
    #[serde(skip)]
    pub values: Vec<f64>,
    /// What was simulated: configuration and seeds, enough to rerun it.
    pub simulated: String,
    pub inside: bool,
    /// Why the row is known to fall outside its range at the defaults ([`EXPLAINED`]), if it is.
    pub explained: Option<&'static str>,
}

impl Row {
    #[allow(clippy::too_many_arguments)]
    fn new(id: &'static str, quantity: &'static str, source: &'static str, conditions: &'static str, measured: (f64, f64), model: f64, model_is: String, values: Vec<f64>, simulated: String) -> Self {
        let spread = (!values.is_empty()).then(|| Spread::of(&values));
        let measured_text = match measured {
            (lo, hi) if hi == f64::INFINITY && lo >= 0.0 => "rises (> 0)".to_string(),
            (lo, hi) if lo == f64::NEG_INFINITY && hi <= 0.0 => "falls (< 0)".to_string(),
            (lo, hi) => format!("{}–{}", fmt(lo), fmt(hi)),
        };
        let inside = model >= measured.0 && model <= measured.1 && model.is_finite();
        let explained = EXPLAINED.iter().find(|(known, _)| *known == id).map(|(_, why)| *why);
        Self { id, quantity, source, conditions, measured, measured_text, model, model_is, spread, values, simulated, inside, explained }
    }
}

/// A number with three significant digits.
pub fn fmt(x: f64) -> String {
    if x == 0.0 || !x.is_finite() {
        return format!("{x}");
    }
    let digits = (2 - x.abs().log10().floor() as i32).max(0) as usize;
    format!("{x:.digits$}")
}

const MACAVELIA: &str = "MacAvelia et al. 2012, J Biomech Eng 134:061002";
const AUGUSTIN: &str = "Augustin et al. 2008, Arch Orthop Trauma Surg 128:71–77";
const ERIKSSON: &str = "Eriksson & Albrektsson 1983, J Prosthet Dent 50:101–107";
const PLUNGE: &str = "hand-held plunge: J Orthop Trauma 2012; Ding & Marmor 2019";
const PAPER: &str = "the seed paper, §IV(i)";
const PAPER_II: &str = "the seed paper, §IV(ii)";
const REVIEW: &str = "Pandey & Panda 2013, Measurement 46:2914–2927 (review)";

fn rpm(r: f64) -> f64 {
    r * PI / 30.0
}

/// Per bone, over the near cortex with the whole cone in it (apex from its entry plus one
/// cone height to its end): mean true thrust and torque, their coefficients of variation;
/// over the whole hole, the peak temperature and the time above the necrosis threshold.
#[derive(Debug, Clone, Copy)]
struct Cut {
    thrust_n: f64,
    torque_nm: f64,
    thrust_cv: f64,
    torque_cv: f64,
    peak_c: f64,
    above_s: f64,
}

fn cut(config: &ModelConfig, seed: u64, speed_rad_s: f64, feed_m_s: f64) -> Cut {
    let run = scenario::drill_at(config, seed, speed_rad_s, feed_m_s);
    let b = run.bone.bounds_m();
    let from = b[0] + run.bone.cone_height_m();
    let full: Vec<&CycleSample> = run.samples.iter().filter(|s| s.layer == Layer::NearCortex as u8 && s.depth_m >= from && s.depth_m <= b[1]).collect();
    let stats = |f: fn(&CycleSample) -> f64| {
        let xs: Vec<f64> = full.iter().map(|s| f(s)).collect();
        let m = mean(&xs);
        let sd = (xs.iter().map(|x| (x - m).powi(2)).sum::<f64>() / xs.len() as f64).sqrt();
        (m, sd / m)
    };
    let (thrust_n, thrust_cv) = stats(|s| s.thrust_n);
    let (torque_nm, torque_cv) = stats(|s| s.torque_nm);
    let last = run.samples.last().expect("a drill run has samples");
    let peak_c = run.samples.iter().map(|s| s.temperature_c).fold(f64::NEG_INFINITY, f64::max);
    Cut { thrust_n, torque_nm, thrust_cv, torque_cv, peak_c, above_s: last.time_above_threshold_s }
}

fn cuts(config: &ModelConfig, seeds: std::ops::Range<u64>, speed_rad_s: f64, feed_m_s: f64) -> Vec<Cut> {
    seeds.into_par_iter().map(|s| cut(config, s, speed_rad_s, feed_m_s)).collect()
}

fn default_bone(base: &ModelConfig) -> ModelConfig {
    let mut c = *base;
    c.bone.randomize = false;
    c
}

fn femurs(base: &ModelConfig) -> ModelConfig {
    let mut c = *base;
    c.bone.site = Site::Femur;
    c.bone.randomize = true;
    c
}

/// MacAvelia's thrust and torque, and their scatter.
/// `femurs_1000rpm`: the randomised femurs drilled at 2 mm/s and 1000 rpm (shared with the
/// temperature rows, which read the same holes).
fn macavelia(base: &ModelConfig, bones: u64, femurs_1000rpm: &[Cut], rows: &mut Vec<Row>) {
    let cond = "human femoral cortex, 3.2 mm drill, 2 mm/s";
    for (r, id_t, id_m) in [(1000.0, "macavelia_thrust_default_1000rpm", "macavelia_torque_default_1000rpm"), (1500.0, "macavelia_thrust_default_1500rpm", "macavelia_torque_default_1500rpm")] {
        let c = cut(&default_bone(base), 0, rpm(r), 2e-3);
        let sim = format!("`bone.randomize = false` (the docs/model.md default bone), 2 mm/s at {r} rpm, feed-rate mode; mean over the near cortex with the whole cone in it");
        let is = format!("default bone, {r} rpm");
        rows.push(Row::new(id_t, "thrust, N", MACAVELIA, cond, (176.0, 198.0), c.thrust_n, is.clone(), vec![], sim.clone()));
        rows.push(Row::new(id_m, "torque, N·m", MACAVELIA, cond, (0.14, 0.19), c.torque_nm, is, vec![], sim));
    }
    let femur = femurs(base);
    for (r, id_t, id_m) in [(1000.0, "macavelia_thrust_femurs_1000rpm", "macavelia_torque_femurs_1000rpm"), (1500.0, "macavelia_thrust_femurs_1500rpm", "macavelia_torque_femurs_1500rpm")] {
        let at_1500;
        let cs = if r == 1000.0 {
            femurs_1000rpm
        } else {
            at_1500 = cuts(&femur, 0..bones, rpm(r), 2e-3);
            &at_1500
        };
        let th: Vec<f64> = cs.iter().map(|c| c.thrust_n).collect();
        let tq: Vec<f64> = cs.iter().map(|c| c.torque_nm).collect();
        let sim = format!("`bone.site = \"femur\"`, episode 0 of seeds 0–{}, 2 mm/s at {r} rpm; per bone the mean over the near cortex with the whole cone in it", bones - 1);
        let is = format!("mean of {bones} femurs, {r} rpm");
        rows.push(Row::new(id_t, "thrust, N", MACAVELIA, cond, (176.0, 198.0), mean(&th), is.clone(), th, sim.clone()));
        rows.push(Row::new(id_m, "torque, N·m", MACAVELIA, cond, (0.14, 0.19), mean(&tq), is, tq, sim.clone()));
        if r == 1000.0 {
            let cvt: Vec<f64> = cs.iter().map(|c| 100.0 * c.thrust_cv).collect();
            let cvq: Vec<f64> = cs.iter().map(|c| 100.0 * c.torque_cv).collect();
            let sim = sim + "; the coefficient of variation along the cut";
            let is = format!("mean of {bones} femurs");
            rows.push(Row::new("macavelia_thrust_scatter", "thrust scatter within a hole, %", MACAVELIA, cond, (7.0, 9.0), mean(&cvt), is.clone(), cvt, sim.clone()));
            rows.push(Row::new("macavelia_torque_scatter", "torque scatter within a hole, %", MACAVELIA, cond, (10.0, 12.0), mean(&cvq), is, cvq, sim));
        }
    }
}

/// Directions of thrust and torque with feed and speed, as log-log slopes on the default bone.
fn trends(base: &ModelConfig, rows: &mut Vec<Row>) {
    let c = default_bone(base);
    let slope = |a: f64, b: f64, ratio: f64| (b / a).ln() / ratio.ln();
    let (f1, f3) = (cut(&c, 0, rpm(1000.0), 1e-3), cut(&c, 0, rpm(1000.0), 3e-3));
    let (s1, s2) = (cut(&c, 0, rpm(1000.0), 2e-3), cut(&c, 0, rpm(2000.0), 2e-3));
    let sim_feed = "default bone at 1000 rpm, 1 and 3 mm/s: the log-log slope between them".to_string();
    let sim_speed = "default bone at 2 mm/s, 1000 and 2000 rpm: the log-log slope between them".to_string();
    let (up, down, cond) = ((0.0, f64::INFINITY), (f64::NEG_INFINITY, 0.0), "cortical bone, twist drills");
    rows.push(Row::new("trend_thrust_feed", "thrust vs feed rate, d ln F / d ln v", REVIEW, cond, up, slope(f1.thrust_n, f3.thrust_n, 3.0), "slope".into(), vec![], sim_feed.clone()));
    rows.push(Row::new("trend_torque_feed", "torque vs feed rate, d ln M / d ln v", REVIEW, cond, up, slope(f1.torque_nm, f3.torque_nm, 3.0), "slope".into(), vec![], sim_feed));
    rows.push(Row::new("trend_thrust_speed", "thrust vs spindle speed, d ln F / d ln ω", REVIEW, cond, down, slope(s1.thrust_n, s2.thrust_n, 2.0), "slope".into(), vec![], sim_speed));
}

/// Bone temperature without irrigation and the necrosis threshold, over `cs`: the randomised
/// femurs drilled through both cortices at 2 mm/s and 1000 rpm.
fn temperature(base: &ModelConfig, bones: u64, cs: &[Cut], rows: &mut Vec<Row>) {
    let peak: Vec<f64> = cs.iter().map(|c| c.peak_c).collect();
    let above: Vec<f64> = cs.iter().map(|c| c.above_s).collect();
    let sim = format!("`bone.site = \"femur\"`, seeds 0–{}, 3.2 mm at 2 mm/s and 1000 rpm through both cortices, no irrigation (the lumped model of docs/model.md §4)", bones - 1);
    let (p50, p97) = (percentile(&peak, 50.0), percentile(&above, 97.5));
    rows.push(Row::new("augustin_peak_temperature", "peak bone temperature, °C", AUGUSTIN, "drilling without irrigation, 2.5–4.5 mm drills", (31.0, 56.0), p50, format!("median of {bones} femurs"), peak, sim.clone()));
    let th = base.thermal.necrosis_time_s;
    rows.push(Row::new("eriksson_time_above_47c", "time above 47 °C in one hole, s", ERIKSSON, "necrosis after 47 °C held for 60 s", (0.0, th), p97, format!("97.5th percentile of {bones} femurs"), above, sim));
}

/// The configuration of the plunge rows: the hand alone ([`hand_alone`]) on the generic
/// preset, feeling the thrust only.
pub fn plunge_config(base: &ModelConfig) -> ModelConfig {
    let mut c = hand_alone(*base);
    c.bone.site = Site::Generic;
    c.finger.feels_torque = false;
    c
}

/// The hand-held plunge, experienced (the default hand) and novice.
fn plunge(base: &ModelConfig, bones: u64, rows: &mut Vec<Row>) {
    let c = plunge_config(base);
    let (novice, text) = novice_hand(&c);
    for (id, conditions, range, cfg, who, extra) in [
        ("plunge_experienced", "experienced surgeons, hand-held drill", (5.0, 13.0), c, "the default hand", String::new()),
        ("plunge_novice", "novices, hand-held drill", (12.0, 29.0), novice, "a novice hand", text),
    ] {
        let mm: Vec<f64> = run_episodes(&cfg, 0..bones).iter().map(|o| o.overshoot_m * 1e3).collect();
        let share = mm.iter().filter(|&&x| x >= range.0 && x <= range.1).count() as f64 / mm.len() as f64;
        let sim = format!(
            "Breakthrough task, no detector, the hand alone ({who}: {extra}the other `hand.*` at their defaults), `bone.site = \"generic\"`, critical structure at 40 mm, seeds 0–{}; {:.0} % of plunges inside the range",
            bones - 1,
            100.0 * share
        );
        rows.push(Row::new(id, "plunge past breakthrough, mm", PLUNGE, conditions, range, percentile(&mm, 50.0), format!("median of {bones} hands"), mm, sim));
    }
}

/// Means over the steady part of each segment [t0 + settle, t1) of a scenario.
fn segment_means(samples: &[CycleSample], segments: &[(f64, f64)], settle_s: f64, f: impl Fn(&CycleSample) -> f64) -> Vec<f64> {
    segments.iter().map(|&(a, b)| mean(&samples.iter().filter(|s| s.t_s >= a + settle_s && s.t_s < b).map(&f).collect::<Vec<_>>())).collect()
}

fn worst(xs: &[f64]) -> f64 {
    xs.iter().fold(0.0, |m, x| m.max(x.abs()))
}

/// The paper's §IV(i) and §IV(ii) at the default sensor noise: means over each steady segment.
fn paper(base: &ModelConfig, rows: &mut Vec<Row>) {
    let c = *base;
    let (k1, kv, period) = (c.slave.speed_ref_gain, c.haptic.k_velocity_nm_s_per_rad, c.timing.haptic_period_s);
    // §IV(i): the trigger's constant segments (scenario::idle_trigger_rad).
    let idle = scenario::paper_idle(&c);
    let segs = [(0.6, 1.0), (1.0, 1.4), (1.8, 2.1)];
    let speed = segment_means(&idle, &segs, 0.15, |s| s.omega_s_rad_s / (k1 * s.theta_m_rad) - 1.0);
    let tm = segment_means(&idle, &segs, 0.15, |s| s.t_m_nm - kv * s.omega_s_rad_s);
    let sim_i = "`osteodrill-server scenario paper-idle`: the trigger held at 0.1, 0.2 and 0.05 rad; the mean over each hold from 0.15 s after its start, the worst hold".to_string();
    rows.push(Row::new("paper_iv_i_speed", "|ω_s / (K1·θm) − 1| at steady state, worst hold", PAPER, "no external torque, trigger position varied: ω_s = K1·θm", (0.0, 0.01), worst(&speed), "one run".into(), vec![], sim_i.clone()));
    rows.push(Row::new("paper_iv_i_tm", "|Tm − K_velocity·ω_s| at steady state, N·m, worst hold", PAPER, "no external torque: Tm = K_velocity·ω_s", (0.0, 1e-3), worst(&tm), "one run".into(), vec![], sim_i));
    // §IV(ii): the load's constant segments (scenario::load_torque_nm), both sensings. A
    // sample's load is the one applied during its cycle, which started a period earlier.
    for sensing in [TorqueSensing::Sensor, TorqueSensing::Observer] {
        let mut c2 = c;
        c2.haptic.sensing = sensing;
        let kt = c2.haptic.k_torque;
        let load = scenario::paper_load(&c2);
        let res = segment_means(&load, &[(0.5, 1.0), (1.5, 2.0)], 0.15, |s| {
            let t_ext = scenario::load_torque_nm(s.t_s - period);
            (s.t_m_nm - (kt * t_ext + kv * s.omega_s_rad_s)) / t_ext
        });
        let (id, name, quantity) = match sensing {
            TorqueSensing::Sensor => ("paper_iv_ii_tm_sensor", "sensor", "|Tm − K_torque·T_ext − K_velocity·ω_s| / T_ext, torque sensor, worst hold"),
            TorqueSensing::Observer => ("paper_iv_ii_tm_observer", "observer", "|Tm − K_torque·T_ext − K_velocity·ω_s| / T_ext, observer, worst hold"),
        };
        let sim = format!("`osteodrill-server scenario paper-load` with `haptic.sensing = \"{name}\"`: loads of 0.1 and 0.3 N·m held; the mean over each hold from 0.15 s after its start, the worst hold");
        rows.push(Row::new(id, quantity, PAPER_II, "trigger held, external torque varied: Tm = K_torque·T_ext + K_velocity·ω_s", (0.0, 0.05), worst(&res), "one run".into(), vec![], sim));
    }
}

/// The rows known to fall outside their range at the defaults, and why. The report prints the
/// reason; the tests fail when a row's status differs from this list (a model change moved it).
pub const EXPLAINED: [(&str, &str); 8] = [
    (
        "macavelia_thrust_default_1500rpm",
        "the model's thrust is proportional to the feed per revolution (docs/model.md eq. 3), so at a fixed feed speed it falls as 1/ω: 192 N at 1000 rpm becomes 128 N at 1500 rpm, where the measured range spans both speeds. Real cutting is less than proportional to the chip thickness; a feed-per-revolution exponent below 1 would narrow the gap, at the price of the trends and the tasks' calibration.",
    ),
    ("macavelia_torque_default_1500rpm", "the same 1/ω law as the thrust (torque = K_p·v·A/ω minus the thrust's share)."),
    (
        "macavelia_thrust_femurs_1000rpm",
        "the randomised cortical K_s interval, 0.5–1.7 N/mm², spans human and bovine bone (docs/model.md: ×1.3 bovine), so its midpoint (1.1) sits 10 % above the human default (1.0) that row 1 matches; the mean over femurs lands 5–10 % above the range. (Its 97.5th percentile is the guide's 300 N thrust limit, `feed.thrust_limit_n`, at which the feed stalls.)",
    ),
    ("macavelia_torque_femurs_1000rpm", "as the thrust: the K_p interval's midpoint (1.3 J/mm³) sits above the human default (1.2)."),
    ("macavelia_thrust_femurs_1500rpm", "the 1/ω law (row 3) on the randomised femurs."),
    ("macavelia_torque_femurs_1500rpm", "the 1/ω law (row 4) on the randomised femurs."),
    (
        "macavelia_thrust_scatter",
        "the cortical texture (±8 %, `bone.cortical.texture_rel_std`, correlation 0.5 mm) is averaged over the drill's 1.6 mm cone, so the thrust along a hole varies by about half of it; the texture amplitude would need to double to reproduce 7–9 %, which would change every Breakthrough benchmark.",
    ),
    ("macavelia_torque_scatter", "as the thrust scatter: the cone averages the texture."),
];
/// Every row, in report order. `bones` seeded bones (or hands) per distribution.
pub fn published_rows(base: &ModelConfig, bones: u64) -> Vec<Row> {
    let mut rows = Vec::new();
    // One set of holes serves MacAvelia's 1000 rpm rows and Augustin's temperatures.
    let femurs_1000rpm = cuts(&femurs(base), 0..bones, rpm(1000.0), 2e-3);
    macavelia(base, bones, &femurs_1000rpm, &mut rows);
    trends(base, &mut rows);
    temperature(base, bones, &femurs_1000rpm, &mut rows);
    plunge(base, bones, &mut rows);
    paper(base, &mut rows);
    rows
}
