//! Every subcommand refuses bad input the same way: one line on stderr naming the flag or
//! the file (and the field), exit status 2, no panic, no abort, nothing run.

use std::path::{Path, PathBuf};
use std::process::Command;

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("osteodrill-flags-{}-{name}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// Runs the binary with `args`; asserts the refusal and returns its line.
fn refused(args: &[&str], needles: &[&str]) -> String {
    let out = Command::new(env!("CARGO_BIN_EXE_osteodrill-server"))
        .args(args)
        .output()
        .expect("running osteodrill-server");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{args:?}: {stderr}");
    let lines: Vec<&str> = stderr.lines().filter(|l| !l.trim().is_empty()).collect();
    assert_eq!(lines.len(), 1, "{args:?}: not one line: {stderr}");
    assert!(
        lines[0].starts_with("osteodrill-server: "),
        "{args:?}: {stderr}"
    );
    for needle in needles {
        assert!(
            lines[0].contains(needle),
            "{args:?}: {needle:?} not in {stderr}"
        );
    }
    assert!(!stderr.contains("panicked"), "{args:?}: {stderr}");
    lines[0].to_string()
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

#[test]
fn counts_out_of_range_are_refused_naming_the_flag() {
    let out = scratch("counts");
    let o = s(&out);
    for (args, flag) in [
        (
            vec!["validate", "--out", o, "--bones", "18446744073709551615"],
            "--bones",
        ),
        (vec!["validate", "--out", o, "--bones", "1"], "--bones"),
        (vec!["validate", "--out", o, "--bones=-3"], "--bones"),
        (vec!["validate", "--out", o, "--threads", "0"], "--threads"),
        (
            vec![
                "calibrate",
                "--measurements",
                "m.toml",
                "--out",
                o,
                "--bones",
                "1",
            ],
            "--bones",
        ),
        (
            vec![
                "calibrate",
                "--measurements",
                "m.toml",
                "--out",
                o,
                "--replicates",
                "1001",
            ],
            "--replicates",
        ),
        (
            vec![
                "calibrate",
                "--measurements",
                "m.toml",
                "--out",
                o,
                "--iterations",
                "100001",
            ],
            "--iterations",
        ),
        (
            vec![
                "calibrate",
                "--measurements",
                "m.toml",
                "--out",
                o,
                "--threads",
                "0",
            ],
            "--threads",
        ),
        (vec!["bench", "--envs", "4294967296"], "--envs"),
        (vec!["bench", "--envs", "0"], "--envs"),
        (vec!["bench", "--threads", "0"], "--threads"),
        (
            vec!["serve", "--addr", "127.0.0.1:0", "--threads", "0"],
            "--threads",
        ),
        (
            vec!["serve", "--addr", "127.0.0.1:0", "--max-sessions", "0"],
            "--max-sessions",
        ),
        (
            vec!["serve", "--addr", "127.0.0.1:0", "--max-step-work", "0"],
            "--max-step-work",
        ),
        (
            vec!["scenario", "drill", "--out", o, "--seed", "x"],
            "--seed",
        ),
    ] {
        refused(&args, &[flag]);
    }
    // Nothing was written by any of them.
    assert_eq!(std::fs::read_dir(&out).unwrap().count(), 0);
}

#[test]
fn durations_refuse_nan_infinity_and_out_of_range() {
    for bad in ["nan", "inf", "-inf", "0", "1e9", "abc"] {
        refused(&["bench", &format!("--seconds={bad}")], &["--seconds"]);
    }
    for (flag, bad) in [
        ("--lease-s", "nan"),
        ("--idle-timeout-s", "inf"),
        ("--handshake-timeout-s", "-1"),
    ] {
        refused(
            &["serve", "--addr", "127.0.0.1:0", &format!("{flag}={bad}")],
            &[flag],
        );
    }
}

#[test]
fn files_are_read_with_a_bound_that_holds_for_devices() {
    let out = scratch("files");
    let o = s(&out);
    for args in [
        vec!["validate", "--out", o, "--measurements", "/dev/zero"],
        vec!["calibrate", "--out", o, "--measurements", "/dev/zero"],
    ] {
        refused(&args, &["/dev/zero", "larger"]);
    }
    for (args, flag) in [
        (
            vec!["validate", "--out", o, "--config", "/dev/zero"],
            "--config",
        ),
        (
            vec![
                "scenario",
                "paper-idle",
                "--out",
                o,
                "--config",
                "/dev/zero",
            ],
            "--config",
        ),
        (
            vec![
                "serve",
                "--addr",
                "127.0.0.1:0",
                "--snapshot-key-file",
                "/dev/zero",
            ],
            "--snapshot-key-file",
        ),
        (
            vec![
                "serve",
                "--addr",
                "127.0.0.1:0",
                "--auth-token-file",
                "/dev/zero",
            ],
            "--auth-token-file",
        ),
        (
            vec![
                "serve",
                "--addr",
                "127.0.0.1:0",
                "--tls-cert",
                "/dev/zero",
                "--tls-key",
                "/dev/zero",
            ],
            "--tls-cert",
        ),
    ] {
        refused(&args, &[flag, "/dev/zero"]);
    }
    refused(
        &["validate", "--out", o, "--config", "/no/such/file.toml"],
        &["--config", "/no/such/file.toml"],
    );
    assert_eq!(std::fs::read_dir(&out).unwrap().count(), 0);
}

#[test]
fn a_measurement_bound_must_be_finite_and_ordered() {
    let dir = scratch("measurements");
    let committed = std::fs::read_to_string(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../../docs/validation/measurements.toml"),
    )
    .unwrap();
    let first_high = committed
        .find("\nhigh = ")
        .expect("a row with a high bound")
        + 1;
    let end = first_high + committed[first_high..].find('\n').unwrap();
    for (name, value) in [("inf", "inf"), ("nan", "nan"), ("below", "-1.0")] {
        let path = dir.join(format!("{name}.toml"));
        let doc = format!(
            "{}high = {value}{}",
            &committed[..first_high],
            &committed[end..]
        );
        std::fs::write(&path, doc).unwrap();
        let line = refused(
            &[
                "validate",
                "--out",
                s(&dir.join("out")),
                "--measurements",
                s(&path),
            ],
            &[s(&path)],
        );
        assert!(line.contains("high") || line.contains("low"), "{line}");
    }
    assert!(!dir.join("out").exists());
}

#[test]
fn unknown_values_and_missing_flags_are_one_line_too() {
    refused(
        &["scenario", "no-such-kind", "--out", "x.csv"],
        &["no-such-kind"],
    );
    refused(&["validate"], &["--out"]);
    refused(&["describe", "NoSuchTask-v9"], &["NoSuchTask"]);
    refused(
        &["bench", "--task", "NoSuchTask", "--seconds", "0.01"],
        &["NoSuchTask"],
    );
    refused(&["no-such-command"], &["no-such-command"]);
}
