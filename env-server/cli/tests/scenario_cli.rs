//! The `scenario` subcommand end to end: CSV columns, PNG files, numbers that satisfy
//! docs/model.md §6, and clear errors for a bad configuration.

use std::path::{Path, PathBuf};
use std::process::Command;

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_osteodrill-server"))
}

fn tmp(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("osteodrill-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir.join(name)
}

/// Header and rows of a CSV, rows as maps from column to value.
fn read_csv(path: &Path) -> (Vec<String>, Vec<Vec<String>>) {
    let mut r = csv::Reader::from_path(path).unwrap();
    let header = r.headers().unwrap().iter().map(String::from).collect();
    let rows = r
        .records()
        .map(|rec| rec.unwrap().iter().map(String::from).collect())
        .collect();
    (header, rows)
}

fn column(header: &[String], rows: &[Vec<String>], name: &str) -> Vec<f64> {
    let i = header
        .iter()
        .position(|h| h == name)
        .unwrap_or_else(|| panic!("no column {name} in {header:?}"));
    rows.iter().map(|r| r[i].parse().unwrap()).collect()
}

fn assert_png(path: &Path) {
    let bytes = std::fs::read(path).unwrap();
    assert!(
        bytes.len() > 10_000,
        "{} is only {} bytes",
        path.display(),
        bytes.len()
    );
    assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n");
}

fn run_ok(args: &[&str]) {
    let out = bin().args(args).output().unwrap();
    assert!(
        out.status.success(),
        "{args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
}

#[test]
fn paper_scenarios_write_csv_and_plot() {
    for kind in ["paper-idle", "paper-load"] {
        let (csv, png) = (tmp(&format!("{kind}.csv")), tmp(&format!("{kind}.png")));
        run_ok(&[
            "scenario",
            kind,
            "--out",
            csv.to_str().unwrap(),
            "--plot",
            png.to_str().unwrap(),
        ]);
        assert_png(&png);
        let (h, rows) = read_csv(&csv);
        for c in ["t_s", "theta_m_rad", "omega_s_rad_s", "t_ext_nm", "t_m_nm"] {
            assert!(h.iter().any(|x| x == c), "{kind}: no {c}");
        }
        let (t, theta, omega, t_ext, t_m) = (
            column(&h, &rows, "t_s"),
            column(&h, &rows, "theta_m_rad"),
            column(&h, &rows, "omega_s_rad_s"),
            column(&h, &rows, "t_ext_nm"),
            column(&h, &rows, "t_m_nm"),
        );
        // 2.5 s at 1 kHz.
        assert_eq!(rows.len(), 2500);
        // Where the trigger has been held 0.3 s, ω_s = K1·θm within 1 % (default sensor noise on).
        let i = t.iter().position(|&x| x >= 0.95).unwrap();
        assert!(
            (omega[i] - 1000.0 * theta[i]).abs() < 0.01 * 1000.0 * theta[i],
            "{kind}: ω {} θ {}",
            omega[i],
            theta[i]
        );
        // Eq. 2 row by row (ω there is the encoder reading, within its 0.1 rad/s noise of ω_s).
        for j in 0..rows.len() {
            assert!(
                (t_m[j] - (t_ext[j] + 1e-5 * omega[j])).abs() < 1e-5,
                "{kind} row {j}"
            );
        }
    }
}

#[test]
fn drill_scenario_thrust_torque_and_layers() {
    let cfg = tmp("quiet.toml");
    // The default bone with round cortical constants and eq. 3 linear in f (no size effect or
    // strain rate), so that the numbers below can be derived by hand.
    let doc = "[sensors]\nnoise_scale = 0.0\n[bone]\nrandomize = false\n[bone.cortical]\nks_pa = [1e9, 1e9]\nkp_j_per_m3 = [1.2e9, 1.2e9]\n\
               [cutting]\nthrust_size_exponent = 0.0\npower_size_exponent = 0.0\nthrust_speed_exponent = 0.0\npower_speed_exponent = 0.0\n\
               [thermal]\ncapacity_j_per_k = 2.0\nconductance_w_per_k = 0.4\n";
    std::fs::write(&cfg, doc).unwrap();
    let (csv, png) = (tmp("drill.csv"), tmp("drill.png"));
    run_ok(&[
        "scenario",
        "drill",
        "--seed",
        "3",
        "--config",
        cfg.to_str().unwrap(),
        "--out",
        csv.to_str().unwrap(),
        "--plot",
        png.to_str().unwrap(),
    ]);
    assert_png(&png);
    let (h, rows) = read_csv(&csv);
    let (depth, thrust, torque, layer, temp) = (
        column(&h, &rows, "depth_mm"),
        column(&h, &rows, "thrust_n"),
        column(&h, &rows, "torque_nm"),
        column(&h, &rows, "layer"),
        column(&h, &rows, "temperature_c"),
    );
    assert!(h.iter().any(|x| x == "t_s"));
    // 3 mm deep: full cortex, f = 0.12 mm/rev: F = f·tan κ·R·K_s = 1.2e-4·1.6e-3·1e9 = 192 N,
    // M = (K_p·πR²·v − F·v)/ω = (19.30 − 0.384)/104.72 = 0.1806 N·m.
    let i = depth.iter().position(|&d| d >= 3.0).unwrap();
    assert_eq!(layer[i], 2.0);
    assert!(
        (thrust[i] - 192.0).abs() < 1.0 && (torque[i] - 0.1806).abs() < 1e-3,
        "{} {}",
        thrust[i],
        torque[i]
    );
    // Air before 0 mm, the layers in order, and the run ends 5 mm past completion (26.6 mm).
    assert!(depth
        .iter()
        .zip(&thrust)
        .filter(|(d, _)| **d <= 0.0)
        .all(|(_, f)| *f == 0.0));
    assert!(layer.windows(2).all(|w| w[1] >= w[0]));
    assert!((depth.last().unwrap() - 26.6).abs() < 0.01);
    assert!(temp.iter().all(|&t| t >= 37.0) && temp.iter().cloned().fold(0.0, f64::max) > 40.0);
}

#[test]
fn drill_seed_draws_the_bone() {
    let run = |seed: &str| {
        let csv = tmp(&format!("drill-{seed}.csv"));
        run_ok(&[
            "scenario",
            "drill",
            "--seed",
            seed,
            "--out",
            csv.to_str().unwrap(),
        ]);
        std::fs::read(csv).unwrap()
    };
    assert_eq!(run("5"), run("5"));
    assert_ne!(run("5"), run("6"));
}

#[test]
fn bad_config_names_the_field() {
    for (doc, field) in [
        ("[slave]\ncurrent_limit_a = -3.0\n", "slave.current_limit_a"),
        ("[slave]\ncurent_limit_a = 3.0\n", "curent_limit_a"),
    ] {
        let cfg = tmp("bad.toml");
        std::fs::write(&cfg, doc).unwrap();
        let out = bin()
            .args([
                "scenario",
                "paper-idle",
                "--config",
                cfg.to_str().unwrap(),
                "--out",
                tmp("x.csv").to_str().unwrap(),
            ])
            .output()
            .unwrap();
        assert!(!out.status.success());
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains(field), "{err}");
    }
}
