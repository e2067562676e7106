//! The files the lab's subcommands write.
//!
//! - [`validation`]: `validate`: the validation report (report.md, report.json, published.png,
//!   haptic.png);
//! - [`calibration`]: `calibrate`: the fit (calibration.md, calibration.json, calibrated.toml);
//! - [`scenario_csv`]: `scenario`: one experiment of `osteodrill_sim::scenario`, per haptic
//!   cycle, as CSV and a plot.

pub mod calibration;
pub mod scenario_csv;
pub mod validation;
