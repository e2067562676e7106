//! What the integration tests that start a server binary share.

use std::process::{Child, Command, ExitStatus};
use std::time::{Duration, Instant};

/// Sends SIGTERM to a server started by the test and waits (15 s at most) for it to exit.
pub fn terminate(child: &mut Child) -> ExitStatus {
    Command::new("kill")
        .args(["-TERM", &child.id().to_string()])
        .status()
        .unwrap();
    let deadline = Instant::now() + Duration::from_secs(15);
    loop {
        if let Some(status) = child.try_wait().unwrap() {
            return status;
        }
        assert!(
            Instant::now() < deadline,
            "server did not exit after SIGTERM"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// A server process started by a test, killed when dropped however the test ends.
#[allow(dead_code)] // (each test crate uses a part of this module)
pub struct Running(pub Child);

impl Drop for Running {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// Starts `osteodrill-server serve ARGS`; returns it and the address it printed.
#[allow(dead_code)]
pub fn start(args: &[&str]) -> (Child, String) {
    use std::io::{BufRead, BufReader};
    let mut child = Command::new(env!("CARGO_BIN_EXE_osteodrill-server"))
        .arg("serve")
        .args(args)
        .env("RUST_LOG", "warn")
        .stdout(std::process::Stdio::piped())
        .spawn()
        .expect("starting osteodrill-server");
    let mut line = String::new();
    BufReader::new(child.stdout.take().unwrap())
        .read_line(&mut line)
        .unwrap();
    let addr = line
        .trim()
        .strip_prefix("osteodrill-server listening on ")
        .unwrap_or_else(|| panic!("unexpected first line {line:?}"))
        .to_string();
    (child, addr)
}

/// [`start`] on a free loopback port with `args`, killed when dropped.
#[allow(dead_code)]
pub fn serve(args: &[&str]) -> (Running, String) {
    let (child, addr) = start(&[&["--addr", "127.0.0.1:0"], args].concat());
    (Running(child), addr)
}
