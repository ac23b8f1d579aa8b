//! Helpers shared by the integration tests: the Python interpreter that has the interop peers
//! (OpenCV, scikit-learn, …) installed, and running the `metapose` binary.

#![allow(dead_code)]

pub mod live;

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

/// Repository root.
pub fn repo() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

/// The Python with the project's pinned peers: `$METAPOSE_PYTHON`, else `.venv/bin/python`
/// (made by `launch-free-scripts/setup.sh`), else `python3`.
pub fn python() -> PathBuf {
    if let Some(p) = std::env::var_os("METAPOSE_PYTHON") {
        return PathBuf::from(p);
    }
    let venv = repo().join(".venv/bin/python");
    if venv.exists() {
        venv
    } else {
        PathBuf::from("python3")
    }
}

/// Runs a command with `stdin` piped in; returns stdout, panicking with stderr on failure.
pub fn run_with_stdin(mut cmd: Command, stdin: &[u8]) -> String {
    let what = format!("{cmd:?}");
    let mut child = cmd
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap_or_else(|e| panic!("cannot start {what}: {e}"));
    let mut input = child.stdin.take().expect("stdin is piped");
    let data = stdin.to_vec();
    let writer = std::thread::spawn(move || input.write_all(&data));
    let out = child.wait_with_output().expect("child runs");
    writer
        .join()
        .expect("writer thread")
        .expect("stdin written");
    assert!(
        out.status.success(),
        "{what} failed ({}):\n{}\n(the Python peers come from `launch-free-scripts/setup.sh`)",
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout).expect("utf-8 output")
}

/// Runs one of the Python peers under `tests/interop/`.
pub fn python_peer(script: &str, args: &[&str], stdin: &[u8]) -> String {
    let mut cmd = Command::new(python());
    cmd.arg(repo().join("tests/interop").join(script))
        .args(args);
    run_with_stdin(cmd, stdin)
}

/// Runs the `metapose` binary built for this test run.
pub fn metapose(args: &[&str], stdin: &[u8]) -> String {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_metapose"));
    cmd.args(args);
    run_with_stdin(cmd, stdin)
}
