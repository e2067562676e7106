//! `osteodrill-server`: the osteodrill binary.
//!
//! - `osteodrill-server scenario paper-idle --out F.csv [--plot F.png]`
//! - `osteodrill-server scenario paper-load --out F.csv [--plot F.png]`
//! - `osteodrill-server scenario drill --seed N --out F.csv [--plot F.png]`
//!
//! Every subcommand takes `--config FILE.toml` to override model parameters.

mod plot;
mod scenarios;

use anyhow::{Context, Result};
use clap::{Parser, Subcommand, ValueEnum};
use osteodrill_sim::ModelConfig;
use std::path::PathBuf;

#[derive(Debug, Parser)]
#[command(name = "osteodrill-server", version, about = "Orthopaedic bone-drilling simulator: scenarios and RL environments")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Run a deterministic experiment and write its per-haptic-cycle CSV (and a plot).
    Scenario(ScenarioArgs),
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
enum ScenarioKind {
    /// The paper's §IV(i): no external torque, trigger position varied.
    PaperIdle,
    /// The paper's §IV(ii): trigger held, external torque varied.
    PaperLoad,
    /// One bone (drawn from the seed) drilled at 2 mm/s and 1000 rpm.
    Drill,
}

#[derive(Debug, clap::Args)]
struct ScenarioArgs {
    /// Which scenario.
    kind: ScenarioKind,
    /// CSV output path (one row per haptic cycle, SI units named in the header).
    #[arg(long)]
    out: PathBuf,
    /// PNG plot output path.
    #[arg(long)]
    plot: Option<PathBuf>,
    /// Seed of the bone (`drill` only).
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// TOML file overriding model parameters (see the `osteodrill_sim::params` docs).
    #[arg(long)]
    config: Option<PathBuf>,
}

fn load_config(path: Option<&PathBuf>) -> Result<ModelConfig> {
    match path {
        None => Ok(ModelConfig::default()),
        Some(p) => {
            let doc = std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?;
            ModelConfig::from_toml(&doc).with_context(|| format!("in {}", p.display()))
        }
    }
}

fn main() -> Result<()> {
    tracing_subscriber::fmt()
        .with_env_filter(tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "info".into()))
        .with_writer(std::io::stderr)
        .init();
    let cli = Cli::parse();
    match cli.command {
        Command::Scenario(args) => {
            let config = load_config(args.config.as_ref())?;
            scenarios::run(args.kind, &config, args.seed, &args.out, args.plot.as_deref())
        }
    }
}
