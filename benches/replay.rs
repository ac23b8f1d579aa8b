//! Replay throughput and memory: `cargo bench --bench replay`.
//!
//! 1. `metapose replay bags/demo.mcap` with everything on (detectors, overlays, results bag):
//!    frames per second, and the share of the wall time spent outside the keypoint network
//!    (decode, crop bookkeeping, PnP, features, detector, writing, overlays), measured beside the
//!    network's own time on the same crops in the same run.
//! 2. Peak RSS of a replay of the demo bag and of a bag 10x longer (the demo's frames repeated
//!    with new stamps): it must not grow with the bag's length.
//!
//! Needs `models/keypoints.onnx` and `bags/demo.mcap` (see bags/README.md).

use std::path::{Path, PathBuf};
use std::process::Command;

use metapose::bag::{BagOptions, BagReader, BagWriter};
use metapose::ros::msgs::metapose_msgs::GroundTruthArray;
use metapose::ros::msgs::sensor_msgs::{CameraInfo, CompressedImage, Image};
use metapose::ros::msgs::std_msgs::Header;
use metapose::ros::msgs::vision_msgs::Detection2DArray;
use metapose::ros::RosMessage;
use serde_json::Value;

fn repo() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

/// Copies `src` `times` times into `dst`, shifting every stamp by the demo's duration.
fn repeat_bag(src: &Path, dst: &Path, times: u64) {
    let span = BagReader::open(src)
        .unwrap()
        .map(|m| m.unwrap().log_time_ns)
        .fold((u64::MAX, 0), |(lo, hi), t| (lo.min(t), hi.max(t)));
    let period = span.1 - span.0 + 100_000_000;
    let mut w = BagWriter::create(dst, BagOptions::default()).unwrap();
    fn shift(h: &mut Header, by: u64) {
        h.stamp =
            metapose::ros::msgs::builtin_interfaces::Time::from_nanos(h.stamp.to_nanos() + by);
    }
    fn copy<T: RosMessage>(
        w: &mut BagWriter,
        m: &metapose::bag::BagMessage,
        by: u64,
        f: impl Fn(&mut T, u64),
    ) {
        let mut v: T = m.decode().unwrap();
        f(&mut v, by);
        let ch = w.channel::<T>(&m.topic).unwrap();
        w.write(ch, m.log_time_ns + by, &v).unwrap();
    }
    for k in 0..times {
        let by = k * period;
        for m in BagReader::open(src).unwrap() {
            let m = m.unwrap();
            match &*m.type_name {
                "sensor_msgs/msg/CompressedImage" => {
                    copy::<CompressedImage>(&mut w, &m, by, |v, b| shift(&mut v.header, b))
                }
                "sensor_msgs/msg/Image" => {
                    copy::<Image>(&mut w, &m, by, |v, b| shift(&mut v.header, b))
                }
                "sensor_msgs/msg/CameraInfo" => {
                    copy::<CameraInfo>(&mut w, &m, by, |v, b| shift(&mut v.header, b))
                }
                "vision_msgs/msg/Detection2DArray" => {
                    copy::<Detection2DArray>(&mut w, &m, by, |v, b| {
                        shift(&mut v.header, b);
                        for d in &mut v.detections {
                            shift(&mut d.header, b);
                        }
                    })
                }
                "metapose_msgs/msg/GroundTruthArray" => {
                    copy::<GroundTruthArray>(&mut w, &m, by, |v, b| shift(&mut v.header, b))
                }
                other => panic!("unexpected type {other}"),
            }
        }
    }
    w.finish().unwrap();
}

fn replay(bag: &Path, out: &Path) -> Value {
    let run = Command::new(env!("CARGO_BIN_EXE_metapose"))
        .args([
            "replay",
            bag.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ])
        .current_dir(repo())
        .output()
        .expect("metapose runs");
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    serde_json::from_str(String::from_utf8_lossy(&run.stdout).trim()).unwrap()
}

fn main() {
    let demo = repo().join("bags/demo.mcap");
    if !demo.exists() || !repo().join("models/keypoints.onnx").exists() {
        eprintln!("replay bench: needs bags/demo.mcap and models/keypoints.onnx; skipped");
        return;
    }
    let dir: PathBuf =
        std::env::temp_dir().join(format!("metapose-replay-bench-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let long = dir.join("demo-x10.mcap");
    repeat_bag(&demo, &long, 10);
    println!("replay bench ({} threads of onnxruntime, everything on)", 2);
    println!(
        "{:<14} {:>7} {:>9} {:>8} {:>10} {:>10} {:>9}",
        "bag", "frames", "frames/s", "wall s", "network s", "outside %", "peak MB"
    );
    let mut rss = Vec::new();
    for (name, bag) in [("demo", &demo), ("demo", &demo), ("demo x10", &long)] {
        let s = replay(bag, &dir.join("out.mcap"));
        let frames = s["frames"].as_f64().unwrap();
        let wall = s["wall_s"].as_f64().unwrap();
        let net = s["network_s"].as_f64().unwrap();
        let peak = s["peak_rss_mb"].as_f64().unwrap_or(f64::NAN);
        rss.push(peak);
        println!(
            "{name:<14} {frames:>7} {:>9.2} {wall:>8.2} {net:>10.2} {:>10.1} {peak:>9.1}",
            frames / wall,
            100.0 * (wall - net) / net
        );
    }
    println!(
        "peak RSS ratio (10x longer bag / demo): {:.3}",
        rss[2] / rss[0].min(rss[1])
    );
    std::fs::remove_dir_all(&dir).unwrap();
}
