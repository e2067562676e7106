//! The `scenario` subcommand: run an experiment of `osteodrill_sim::scenario`, write its CSV and plot.

use osteodrill_sim::physics::bone::Layer;
use osteodrill_sim::physics::rig::CycleSample;
use osteodrill_sim::{scenario, ModelConfig};
use plotters::style::RGBColor;
use serde::Serialize;
use std::path::Path;

use crate::error::{LabError, Result};
use crate::plot::{self, Band, Panel, Series};

/// Which experiment to run and write.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
pub enum ScenarioKind {
    /// The paper's §IV(i): no external torque, trigger position varied.
    PaperIdle,
    /// The paper's §IV(ii): trigger held, external torque varied.
    PaperLoad,
    /// One bone (drawn from the seed) drilled at 2 mm/s and 1000 rpm.
    Drill,
}

const BLUE: RGBColor = RGBColor(31, 119, 180);
const ORANGE: RGBColor = RGBColor(255, 127, 14);
const GREEN: RGBColor = RGBColor(44, 160, 44);
const RED: RGBColor = RGBColor(214, 39, 40);
const GREY: RGBColor = RGBColor(120, 120, 120);

/// A row of the `drill` CSV: depth in mm for reading, everything else SI.
#[derive(Debug, Serialize)]
struct DrillRow {
    t_s: f64,
    depth_mm: f64,
    feed_rate_m_s: f64,
    omega_s_rad_s: f64,
    thrust_n: f64,
    torque_nm: f64,
    cutting_force_n: f64,
    power_w: f64,
    mrr_m3_s: f64,
    layer: u8,
    layer_name: &'static str,
    temperature_c: f64,
    cem43_min: f64,
    thrust_meas_n: f64,
    torque_meas_nm: f64,
    current_meas_a: f64,
    t_m_nm: f64,
}

/// Per layer: depth range, mean and peak thrust and torque, on stdout.
fn print_drill_summary(run: &scenario::DrillRun, seed: u64) {
    println!("drill, seed {seed}: far-cortex exit at {:.2} mm, breakthrough complete at {:.2} mm, critical structure at {:.2} mm",
        run.bone.exit_depth_m() * 1e3, run.bone.completion_depth_m() * 1e3, run.bone.critical_depth_m() * 1e3);
    println!(
        "{:<12} {:>9} {:>9} {:>13} {:>13} {:>15}",
        "layer", "from_mm", "to_mm", "mean_thrust_n", "peak_thrust_n", "peak_torque_nm"
    );
    for layer in [
        Layer::NearCortex,
        Layer::Medulla,
        Layer::FarCortex,
        Layer::SoftFar,
    ] {
        let in_layer: Vec<&CycleSample> = run
            .samples
            .iter()
            .filter(|s| s.layer == layer as u8)
            .collect();
        if in_layer.is_empty() {
            continue;
        }
        let mean = in_layer.iter().map(|s| s.thrust_n).sum::<f64>() / in_layer.len() as f64;
        let peak = in_layer.iter().map(|s| s.thrust_n).fold(0.0, f64::max);
        let peak_m = in_layer.iter().map(|s| s.torque_nm).fold(0.0, f64::max);
        println!(
            "{:<12} {:>9.2} {:>9.2} {:>13.1} {:>13.1} {:>15.4}",
            layer.name(),
            in_layer[0].depth_m * 1e3,
            in_layer[in_layer.len() - 1].depth_m * 1e3,
            mean,
            peak,
            peak_m
        );
    }
    let last = run.samples.last().expect("a drill run has samples");
    let peak_t = run
        .samples
        .iter()
        .map(|s| s.temperature_c)
        .fold(0.0, f64::max);
    println!(
        "peak bone temperature {peak_t:.1} °C, CEM43 {:.3} min, {:.1} s of drilling",
        last.cem43_min, last.t_s
    );
}

fn write_csv<T: Serialize>(path: &Path, rows: impl Iterator<Item = T>) -> Result<()> {
    let failed = |source| LabError::Csv {
        path: path.to_path_buf(),
        source,
    };
    let mut w = csv::Writer::from_path(path).map_err(failed)?;
    for row in rows {
        w.serialize(row).map_err(failed)?;
    }
    w.flush().map_err(LabError::io("writing", path))?;
    Ok(())
}

fn series(
    label: &str,
    color: RGBColor,
    samples: &[CycleSample],
    x: impl Fn(&CycleSample) -> f64,
    y: impl Fn(&CycleSample) -> f64,
) -> Series {
    Series {
        label: label.to_string(),
        color,
        points: samples.iter().map(|s| (x(s), y(s))).collect(),
    }
}

fn panel(
    title: &str,
    x_label: &str,
    y_label: &str,
    series: Vec<Series>,
    bands: Vec<Band>,
) -> Panel {
    Panel {
        title: title.into(),
        x_label: x_label.into(),
        y_label: y_label.into(),
        series,
        bands,
    }
}

pub fn run(
    kind: ScenarioKind,
    config: &ModelConfig,
    seed: u64,
    out: &Path,
    plot_path: Option<&Path>,
) -> Result<()> {
    let t = |s: &CycleSample| s.t_s;
    match kind {
        ScenarioKind::PaperIdle | ScenarioKind::PaperLoad => {
            let idle = kind == ScenarioKind::PaperIdle;
            let samples = if idle {
                scenario::paper_idle(config)
            } else {
                scenario::paper_load(config)
            };
            write_csv(out, samples.iter())?;
            tracing::info!(rows = samples.len(), path = %out.display(), "wrote scenario CSV");
            if let Some(p) = plot_path {
                let k1 = config.slave.speed_ref_gain;
                let (kt, kv) = (
                    config.haptic.k_torque,
                    config.haptic.k_velocity_nm_s_per_rad,
                );
                let panels = vec![
                    panel(
                        "Master position (input)",
                        "t [s]",
                        "θm [rad]",
                        vec![series("θm", BLUE, &samples, t, |s| s.theta_m_rad)],
                        vec![],
                    ),
                    panel(
                        "Slave velocity: ω_s follows K1·θm (eq. 1)",
                        "t [s]",
                        "ω [rad/s]",
                        vec![
                            series("K1·θm", GREY, &samples, t, |s| k1 * s.theta_m_rad),
                            series("ω_s", ORANGE, &samples, t, |s| s.omega_s_rad_s),
                        ],
                        vec![],
                    ),
                    panel(
                        "External torque on the slave",
                        "t [s]",
                        "T_ext [N·m]",
                        vec![series("T_ext (sensed)", RED, &samples, t, |s| s.t_ext_nm)],
                        vec![],
                    ),
                    panel(
                        "Master torque: Tm = K_torque·T_ext + K_velocity·ω_s (eq. 2)",
                        "t [s]",
                        "Tm [N·m]",
                        vec![
                            series("K_velocity·ω_s", GREY, &samples, t, |s| {
                                kv * s.omega_s_rad_s
                            }),
                            series("K_torque·T_ext", GREEN, &samples, t, |s| kt * s.t_ext_nm),
                            series("Tm", BLUE, &samples, t, |s| s.t_m_nm),
                        ],
                        vec![],
                    ),
                ];
                let title = if idle {
                    "paper-idle: §IV(i), zero external torque, master position varied"
                } else {
                    "paper-load: §IV(ii), master position constant, external torque varied"
                };
                plot::draw(p, title, &panels, 1000, 240)?;
                tracing::info!(path = %p.display(), "wrote plot");
            }
        }
        ScenarioKind::Drill => {
            let run = scenario::drill(config, seed);
            let mm = |s: &CycleSample| s.depth_m * 1e3;
            write_csv(
                out,
                run.samples.iter().map(|s| DrillRow {
                    t_s: s.t_s,
                    depth_mm: s.depth_m * 1e3,
                    feed_rate_m_s: s.feed_rate_m_s,
                    omega_s_rad_s: s.omega_s_rad_s,
                    thrust_n: s.thrust_n,
                    torque_nm: s.torque_nm,
                    cutting_force_n: s.cutting_force_n,
                    power_w: s.power_w,
                    mrr_m3_s: s.mrr_m3_s,
                    layer: s.layer,
                    layer_name: Layer::NAMES[s.layer as usize],
                    temperature_c: s.temperature_c,
                    cem43_min: s.cem43_min,
                    thrust_meas_n: s.thrust_meas_n,
                    torque_meas_nm: s.torque_meas_nm,
                    current_meas_a: s.current_meas_a,
                    t_m_nm: s.t_m_nm,
                }),
            )?;
            tracing::info!(rows = run.samples.len(), path = %out.display(), "wrote drill CSV");
            print_drill_summary(&run, seed);
            if let Some(p) = plot_path {
                let b = run.bone.bounds_m();
                let layers = || {
                    vec![
                        Band {
                            x0: b[0] * 1e3,
                            x1: b[1] * 1e3,
                            color: BLUE,
                            label: "near cortex".into(),
                        },
                        Band {
                            x0: b[1] * 1e3,
                            x1: b[2] * 1e3,
                            color: GREEN,
                            label: "medulla".into(),
                        },
                        Band {
                            x0: b[2] * 1e3,
                            x1: b[3] * 1e3,
                            color: BLUE,
                            label: "far cortex".into(),
                        },
                        Band {
                            x0: b[3] * 1e3,
                            x1: run.bone.completion_depth_m() * 1e3,
                            color: RED,
                            label: "breakthrough (cone exits)".into(),
                        },
                    ]
                };
                let panels = vec![
                    panel(
                        "Thrust",
                        "depth [mm]",
                        "F_t [N]",
                        vec![
                            series("thrust (sensor)", GREY, &run.samples, mm, |s| {
                                s.thrust_meas_n
                            }),
                            series("thrust (true)", BLUE, &run.samples, mm, |s| s.thrust_n),
                        ],
                        layers(),
                    ),
                    panel(
                        "Cutting torque",
                        "depth [mm]",
                        "M_r [N·m]",
                        vec![series("torque (true)", ORANGE, &run.samples, mm, |s| {
                            s.torque_nm
                        })],
                        layers(),
                    ),
                    panel(
                        "Bone temperature",
                        "depth [mm]",
                        "Θ [°C]",
                        vec![series("temperature", RED, &run.samples, mm, |s| {
                            s.temperature_c
                        })],
                        layers(),
                    ),
                ];
                let title = format!(
                    "drill: seed {seed}, {} bone at 2 mm/s and 1000 rpm",
                    config.bone.site.name()
                );
                plot::draw(p, &title, &panels, 1000, 260)?;
                tracing::info!(path = %p.display(), "wrote plot");
            }
        }
    }
    Ok(())
}
