//! # osteodrill-lab
//!
//! What the project measures the model with, above the simulation and apart from the server
//! (which serves environments and links none of this: no optimiser, no plotting library).
//! Its layers import only downwards:
//!
//! - [`validation`]: the numbers: the model beside published measurements, the calibration of
//!   its free parameters, and the paper's claim tested in silico (the haptic experiment);
//! - [`plot`]: PNG line plots, stacked panels;
//! - [`reports`]: the files the `validate`, `calibrate` and `scenario` subcommands write
//!   (Markdown, JSON, CSV and plots);
//! - [`files`]: files read with a size bound, and written naming the file on failure;
//! - [`error`]: the errors, below everything.

pub mod error;
pub mod files;
pub mod plot;
pub mod reports;
pub mod validation;

pub use error::LabError;
