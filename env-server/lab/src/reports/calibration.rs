//! The `calibrate` subcommand: fits the model's free parameters to the measurements and writes
//! `DIR/calibration.md`, `DIR/calibration.json` and `DIR/calibrated.toml`.

use crate::validation::calibration::{calibrate, calibrated_toml, Budget, Calibration, GROUPS};
use crate::validation::measurements::Measurements;
use crate::validation::published::fmt;
use osteodrill_sim::ModelConfig;
use std::fmt::Write as _;
use std::path::Path;
use std::time::Instant;

use crate::error::{LabError, Result};
use crate::files::{read_bounded, write};

/// Reads and checks a measurements file (bounded before it is read in full).
pub fn load_measurements(path: &Path) -> Result<Measurements> {
    let doc = read_bounded(
        path,
        crate::validation::measurements::MAX_DOCUMENT_BYTES as u64,
    )?;
    Measurements::from_toml(&doc).map_err(|source| LabError::Config {
        path: path.to_path_buf(),
        source,
    })
}

fn markdown(c: &Calibration, m: &Measurements, command: &str, secs: f64) -> String {
    let mut md = String::new();
    let _ = writeln!(md, "# osteodrill calibration\n");
    let _ = writeln!(md, "Written by `{command}` in {secs:.0} s (osteodrill {}). Deterministic: the same command writes the same numbers. The measurements are `docs/validation/measurements.toml` ({} rows from {} sources); the fitted values are `calibrated.toml` beside this report, and they are the defaults of `env-server/sim/src/physics/params.rs` (a test keeps the two equal).\n", env!("CARGO_PKG_VERSION"), m.rows.len(), m.sources.len());
    let _ = writeln!(md, "**How.** Every row is simulated under its own conditions (species, drill, speed, feed, irrigation, hand, drill condition) on {} seeded bones or hands. Each row costs the soft-L1 loss of its distance from the middle of its range in half-widths; the parameters are fitted in stages ({}) by Nelder–Mead (argmin, at most {} iterations a stage), each over the rows its parameters move. The fit starts from the priors (the column 'start': the estimates the model had before). The interval beside each value comes from {} bootstrap replicates (bones drawn with replacement, every stage refitted from the fit, {} iterations), read against the control, the same refit on the fit's own bones (the column 'control'): along a shallow valley of the loss a short refit keeps moving where the fit stopped, and that move is the optimiser's, not the bones'. So the interval is the fitted value shifted by the 2.5–97.5th percentiles of the replicates' differences from the control (ratios for a parameter searched on a log scale); with few replicates, about their range. Leave one source out: each source's rows predicted by a refit, from the priors and without them, of the stages that hold them ({} iterations): a parameter only that source constrains stays at its prior.\n",
        c.budget.bones, GROUPS.iter().map(|g| g.name).collect::<Vec<_>>().join(" → "), c.budget.iterations, c.budget.replicates, c.budget.refit_iterations, c.budget.held_out_iterations);
    let _ = writeln!(md, "## Fitted parameters\n");
    let _ = writeln!(md, "| parameter | what | unit | bounds | start | fitted | bootstrap interval | control |\n|---|---|---|---|---|---|---|---|");
    for p in &c.params {
        let (fitted, interval, control) = if p.fitted && c.budget.replicates > 0 {
            (
                fmt(p.value),
                format!("{}–{}", fmt(p.interval.0), fmt(p.interval.1)),
                fmt(p.control),
            )
        } else if p.fitted {
            (fmt(p.value), "—".into(), "—".into())
        } else {
            (
                format!("{} (not fitted: no row constrains it)", fmt(p.value)),
                "—".into(),
                "—".into(),
            )
        };
        let _ = writeln!(
            md,
            "| `{}` | {} | {} | {}–{} | {} | {} | {} | {} |",
            p.key,
            p.doc,
            p.unit,
            fmt(p.bounds.0),
            fmt(p.bounds.1),
            fmt(p.start),
            fitted,
            interval,
            control
        );
    }
    let _ = writeln!(
        md,
        "\nLoss by stage (start → fitted): {}.\n",
        c.losses
            .iter()
            .map(|(n, a, b)| format!("{n} {a:.2} → {b:.2}"))
            .collect::<Vec<_>>()
            .join(", ")
    );
    let _ = writeln!(md, "## Rows: fitted, and held out by source\n");
    let n = c.rows.len();
    let _ = writeln!(md, "{} of {n} rows inside after the fit; {} of {n} ({:.0} %) inside when their source is held out.\n", c.inside(), c.held_out_inside(), 100.0 * c.held_out_inside() as f64 / n.max(1) as f64);
    let _ = writeln!(md, "Where a row is outside after the fit, the last column says why the model cannot reach it (the row's `model_outside` in the measurements; the validation report, on 1000 bones, prints the same).\n");
    let _ = writeln!(md, "| row | source | quantity | measured | fitted | | source held out | | why outside |\n|---|---|---|---|---|---|---|---|---|");
    let mark = |b: bool| if b { "inside" } else { "**outside**" };
    for r in &c.rows {
        let row = m.rows.iter().find(|x| x.id == r.id);
        let q = row.map(|x| x.quantity.label()).unwrap_or("");
        // A row inside has no reason to print, whatever its note says (24 bones here against
        // the validation's 1000 can move a row on its range's edge).
        let why = match row.and_then(|x| x.model_outside.as_deref()) {
            Some(why) if !r.inside => why,
            _ => "",
        };
        let fit = if r.in_fit {
            ""
        } else {
            " (not fitted: another process, or the source does not state the feed or the speed)"
        };
        let _ = writeln!(
            md,
            "| `{}` | {} | {q} | {}–{} | {}{fit} | {} | {} | {} | {why} |",
            r.id,
            r.source,
            fmt(r.measured.0),
            fmt(r.measured.1),
            fmt(r.fitted),
            mark(r.inside),
            fmt(r.held_out),
            mark(r.held_out_inside)
        );
    }
    let _ = writeln!(
        md,
        "\n## By source (held out)\n\n| source | rows | inside held out |\n|---|---|---|"
    );
    for s in m.sources.keys() {
        let mine: Vec<_> = c.rows.iter().filter(|r| &r.source == s).collect();
        if !mine.is_empty() {
            let _ = writeln!(
                md,
                "| {s} | {} | {} |",
                mine.len(),
                mine.iter().filter(|r| r.held_out_inside).count()
            );
        }
    }
    md
}

/// Runs the calibration and writes its files.
pub fn run(
    base: &ModelConfig,
    measurements: &Path,
    out: &Path,
    budget: Budget,
    command: &str,
) -> Result<()> {
    let m = load_measurements(measurements)?;
    std::fs::create_dir_all(out).map_err(LabError::io("creating", out))?;
    let t0 = Instant::now();
    let c = calibrate(base, &m, budget, &mut |stage| {
        tracing::info!(elapsed_s = t0.elapsed().as_secs(), "calibration: {stage}")
    })
    .map_err(|e| LabError::Fit(e.to_string()))?;
    let secs = t0.elapsed().as_secs_f64();
    let json =
        serde_json::to_string_pretty(&c).expect("a calibration serialises (string keys only)");
    write(&out.join("calibration.md"), markdown(&c, &m, command, secs))?;
    write(&out.join("calibration.json"), json + "\n")?;
    write(&out.join("calibrated.toml"), calibrated_toml(&c))?;
    tracing::info!(inside = c.inside(), held_out_inside = c.held_out_inside(), rows = c.rows.len(), secs, path = %out.join("calibration.md").display(), "wrote the calibration");
    Ok(())
}
