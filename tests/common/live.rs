//! Running metapose processes that talk DDS (node, bag play, bag record) in tests: each test
//! takes its own ROS domain and stays on loopback; output goes to files so that a chatty
//! process never blocks on a full pipe.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::atomic::{AtomicU16, Ordering};
use std::time::{Duration, Instant};

use metapose::bag::BagReader;
use metapose::ros::RosMessage;

/// A ROS domain id no other test of this run uses (run-dependent, 1..=200).
pub fn domain() -> u16 {
    static NEXT: AtomicU16 = AtomicU16::new(0);
    let base = (std::process::id() % 40) as u16 * 5;
    1 + (base + NEXT.fetch_add(1, Ordering::SeqCst)) % 200
}

/// A running `metapose` process.
pub struct Proc {
    child: Child,
    /// What it is, for messages.
    pub name: String,
    /// Its stdout file.
    pub stdout: PathBuf,
    /// Its stderr file.
    pub stderr: PathBuf,
}

impl Proc {
    /// Starts `metapose args…` on `domain`, output into `dir/<name>.{out,err}`.
    pub fn start(name: &str, dir: &Path, domain: u16, args: &[&str]) -> Proc {
        let stdout = dir.join(format!("{name}.out"));
        let stderr = dir.join(format!("{name}.err"));
        let child = Command::new(env!("CARGO_BIN_EXE_metapose"))
            .args(args)
            .current_dir(super::repo())
            .env("ROS_DOMAIN_ID", domain.to_string())
            .stdin(Stdio::null())
            .stdout(std::fs::File::create(&stdout).unwrap())
            .stderr(std::fs::File::create(&stderr).unwrap())
            .spawn()
            .unwrap_or_else(|e| panic!("cannot start {name}: {e}"));
        Proc {
            child,
            name: name.to_string(),
            stdout,
            stderr,
        }
    }

    /// Sends SIGINT (as Ctrl-C does).
    pub fn interrupt(&self) {
        let pid = self.child.id().to_string();
        let _ = Command::new("kill").args(["-INT", &pid]).status();
    }

    /// Waits at most `limit` for the exit; kills it and panics when it does not exit.
    pub fn wait(mut self, limit: Duration) -> (ExitStatus, String, String) {
        let end = Instant::now() + limit;
        loop {
            if let Some(status) = self.child.try_wait().unwrap() {
                let out = std::fs::read_to_string(&self.stdout).unwrap_or_default();
                let err = std::fs::read_to_string(&self.stderr).unwrap_or_default();
                return (status, out, err);
            }
            if Instant::now() > end {
                let _ = self.child.kill();
                let err = std::fs::read_to_string(&self.stderr).unwrap_or_default();
                panic!(
                    "{} did not exit within {limit:?}; stderr:\n{err}",
                    self.name
                );
            }
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    /// Waits for a successful exit; returns stdout.
    pub fn success(self, limit: Duration) -> String {
        let name = self.name.clone();
        let (status, out, err) = self.wait(limit);
        assert!(status.success(), "{name} failed ({status}):\n{err}");
        out
    }

    /// Waits until its stderr contains `needle` (panics after `limit`).
    pub fn wait_for_log(&mut self, needle: &str, limit: Duration) {
        let end = Instant::now() + limit;
        loop {
            let err = std::fs::read_to_string(&self.stderr).unwrap_or_default();
            if err.contains(needle) {
                return;
            }
            if let Some(status) = self.child.try_wait().unwrap() {
                panic!(
                    "{} exited ({status}) before logging {needle:?}:\n{err}",
                    self.name
                );
            }
            assert!(
                Instant::now() < end,
                "{} never logged {needle:?}:\n{err}",
                self.name
            );
            std::thread::sleep(Duration::from_millis(50));
        }
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// The last JSON object line of a process's stdout.
pub fn last_json(stdout: &str) -> serde_json::Value {
    let line = stdout
        .lines()
        .rev()
        .find(|l| l.trim_start().starts_with('{'))
        .unwrap_or_else(|| panic!("no JSON line in:\n{stdout}"));
    serde_json::from_str(line).unwrap()
}

/// `metapose replay bags/demo.mcap` (no overlays) into `dir/replayed.mcap`, the reference the
/// live node is compared with.
pub fn replay_demo(dir: &Path, extra: &[&str]) -> PathBuf {
    let replayed = dir.join("replayed.mcap");
    let out = Command::new(env!("CARGO_BIN_EXE_metapose"))
        .args(["replay", "bags/demo.mcap", "--out"])
        .arg(&replayed)
        .arg("--no-overlays")
        .args(extra)
        .current_dir(super::repo())
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    replayed
}

/// Every message of `topic` in `bag`, decoded as `T`, in file order.
pub fn messages<T: RosMessage>(bag: &Path, topic: &str) -> Vec<T> {
    BagReader::open(bag)
        .unwrap()
        .map(|m| m.unwrap())
        .filter(|m| &*m.topic == topic)
        .map(|m| m.decode::<T>().unwrap())
        .collect()
}

/// A node parameter for tests that compare the node with replay: a frame queue as deep as the
/// test bags are long, so the node scores every frame however slowly the shared cores run it, as
/// replay does. (At the default depth 1 a frame displaced while the network is busy is reported
/// as `stale_frame`; `node_live`'s bad-input test covers that.)
pub const LOSSLESS: &str = "frame_queue_depth:=100";

/// The node's input remappings for the topics `bag from-bop` writes.
pub const NODE_INPUTS: [&str; 4] = [
    "-r",
    "image:=/camera/image_raw",
    "-r",
    "camera_info:=/camera/camera_info",
];

/// Records the node's outputs while `bag` is played into it (`bag play` at `rate`, `bag record`,
/// the node with `node_params`, all on loopback in a domain of their own); returns (the node's
/// JSON summary, the recorded results bag).
pub fn drive(
    dir: &Path,
    bag: &Path,
    node_params: &[&str],
    rate: &str,
) -> (serde_json::Value, PathBuf) {
    drive_topics(dir, bag, node_params, rate, PLAYED)
}

/// The input topics `drive` plays.
pub const PLAYED: &str =
    "/camera/image_raw,/camera/image_raw/compressed,/camera/camera_info,/detections";

/// As [`drive`], playing `topics` (comma-separated) of the bag.
pub fn drive_topics(
    dir: &Path,
    bag: &Path,
    node_params: &[&str],
    rate: &str,
    topics: &str,
) -> (serde_json::Value, PathBuf) {
    let d = domain();
    let recorded = dir.join("recorded.mcap");
    let mut rec = Proc::start(
        "record",
        dir,
        d,
        &[
            "bag",
            "record",
            "-o",
            recorded.to_str().unwrap(),
            "--loopback-only",
        ],
    );
    let mut args = vec!["node", "--ros-args", "-p", "loopback_only:=true"];
    args.extend(NODE_INPUTS);
    args.extend(node_params);
    let mut node = Proc::start("node", dir, d, &args);
    node.wait_for_log("metapose node running", Duration::from_secs(60));
    // The recorder must see the node's publishers before any output exists (volatile QoS).
    for t in [
        "/metapose/pose_failures",
        "/metapose/detections_3d",
        "/metapose/accepted",
        "/metapose/reestimate",
        "/tf",
        "/metapose/markers",
    ] {
        rec.wait_for_log(&format!("publisher found on {t}"), Duration::from_secs(60));
    }
    std::thread::sleep(Duration::from_secs(1));
    let play = Proc::start(
        "play",
        dir,
        d,
        &[
            "bag",
            "play",
            bag.to_str().unwrap(),
            "--loopback-only",
            "--rate",
            rate,
            "--wait-for-subscribers",
            "20",
            "--topics",
            topics,
        ],
    );
    let played = last_json(&play.success(Duration::from_secs(300)));
    assert_eq!(
        played["unmatched_topics"].as_array().map(Vec::len),
        Some(0),
        "node did not subscribe to every input: {played}"
    );
    std::thread::sleep(Duration::from_secs(2));
    node.interrupt();
    let summary = last_json(&node.success(Duration::from_secs(60)));
    std::thread::sleep(Duration::from_secs(1));
    rec.interrupt();
    rec.success(Duration::from_secs(30));
    (summary, recorded)
}
