//! Replay throughput and memory: `cargo bench --bench replay`.
//!
//! 1. The keypoint network alone on the demo bag's crops (images decoded beforehand, one frame's
//!    crops per batched run, 2 onnxruntime threads as the replay), alternating with `metapose
//!    replay bags/demo.mcap` with everything on (detectors, overlays, results bag) and with
//!    `--no-overlays`: wall and CPU seconds, medians of three rounds, and what everything but the
//!    network adds to the network's time. Both sides time the same span: the network loop here,
//!    the replay call there (the summary's `wall_s` and `cpu_s`; model loading excluded).
//! 2. Where the CPU outside the network goes: JPEG decoding of an input frame and JPEG encoding
//!    of an overlay, per frame, on one thread.
//! 3. Peak RSS of a replay of the demo bag and of a bag 10x longer (the demo's frames repeated
//!    with new stamps): it must not grow with the bag's length.
//!
//! Needs `models/keypoints.onnx` and `bags/demo.mcap` (see bags/README.md).

use std::path::{Path, PathBuf};
use std::process::Command;

use std::time::Instant;

use metapose::bag::{BagOptions, BagReader, BagWriter};
use metapose::frontend::convert::{compressed_to_rgb, detections_from_msg, image_to_rgb};
use metapose::keypoints::{CropRequest, KeypointModel, KeypointNetwork, RgbView};
use metapose::process_stats::cpu_seconds;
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

fn replay(bag: &Path, out: &Path, extra: &[&str]) -> Value {
    let run = Command::new(env!("CARGO_BIN_EXE_metapose"))
        .args([
            "replay",
            bag.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ])
        .args(extra)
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

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// The bag's frames: decoded images (with the decode time, ms) and their detections' crops.
struct Frames {
    images: Vec<image::RgbImage>,
    decode_ms: Vec<f64>,
    crops: Vec<Vec<CropRequest>>,
}

fn frames(bag: &Path, net: &KeypointNetwork) -> Frames {
    let mut f = Frames {
        images: Vec::new(),
        decode_ms: Vec::new(),
        crops: Vec::new(),
    };
    for m in BagReader::open(bag).unwrap() {
        let m = m.unwrap();
        match &*m.type_name {
            "sensor_msgs/msg/CompressedImage" => {
                let msg: CompressedImage = m.decode().unwrap();
                let t = Instant::now();
                f.images.push(compressed_to_rgb(&msg).unwrap());
                f.decode_ms.push(t.elapsed().as_secs_f64() * 1e3);
            }
            "sensor_msgs/msg/Image" => {
                let msg: Image = m.decode().unwrap();
                let t = Instant::now();
                f.images.push(image_to_rgb(&msg).unwrap());
                f.decode_ms.push(t.elapsed().as_secs_f64() * 1e3);
            }
            "vision_msgs/msg/Detection2DArray" => {
                let msg: Detection2DArray = m.decode().unwrap();
                let crops = detections_from_msg(&msg)
                    .iter()
                    .filter_map(|d| {
                        Some(CropRequest {
                            object: net.object_index(&d.detection.class_id).ok()?,
                            bbox_px: d.detection.bbox_px,
                        })
                    })
                    .collect();
                f.crops.push(crops);
            }
            _ => {}
        }
    }
    // The demo bag has one detection array per image, in the same order.
    assert_eq!(f.images.len(), f.crops.len());
    f
}

/// The network alone over every frame's crops: (wall s, CPU s).
fn network_alone(net: &mut KeypointNetwork, f: &Frames) -> (f64, f64) {
    let (t, c) = (Instant::now(), cpu_seconds().expect("Linux /proc"));
    for (img, crops) in f.images.iter().zip(&f.crops) {
        let view = RgbView {
            width: img.width() as usize,
            height: img.height() as usize,
            stride: 3 * img.width() as usize,
            data: img.as_raw(),
        };
        net.predict(&view, crops).unwrap();
    }
    (
        t.elapsed().as_secs_f64(),
        cpu_seconds().expect("Linux /proc") - c,
    )
}

fn main() {
    let demo = repo().join("bags/demo.mcap");
    let card = repo().join("models/keypoints.yaml");
    if !demo.exists() || !repo().join("models/keypoints.onnx").exists() {
        eprintln!("replay bench: needs bags/demo.mcap and models/keypoints.onnx; skipped");
        return;
    }
    let dir: PathBuf =
        std::env::temp_dir().join(format!("metapose-replay-bench-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let out = dir.join("out.mcap");
    let mut net = KeypointNetwork::load(&card, 2).unwrap();
    let f = frames(&demo, &net);
    let n = f.images.len() as f64;
    network_alone(&mut net, &f); // warm-up
    println!("replay bench: demo bag, {n} frames, 2 onnxruntime threads");
    println!(
        "{:<6} {:>16} {:>16} {:>16}",
        "round", "network alone", "everything on", "no overlays"
    );
    let (mut net_w, mut net_c, mut all_w, mut all_c, mut bare_w, mut bare_c) =
        (vec![], vec![], vec![], vec![], vec![], vec![]);
    for round in 0..3 {
        let (w, c) = network_alone(&mut net, &f);
        let all = replay(&demo, &out, &[]);
        let bare = replay(&demo, &out, &["--no-overlays"]);
        let get = |v: &Value, k: &str| v[k].as_f64().unwrap();
        net_w.push(w);
        net_c.push(c);
        all_w.push(get(&all, "wall_s"));
        all_c.push(get(&all, "cpu_s"));
        bare_w.push(get(&bare, "wall_s"));
        bare_c.push(get(&bare, "cpu_s"));
        println!(
            "{round:<6} {w:>7.2} s {c:>5.2} cpu {:>7.2} s {:>5.2} cpu {:>7.2} s {:>5.2} cpu",
            all_w[round], all_c[round], bare_w[round], bare_c[round]
        );
    }
    let (nw, nc, aw, ac, bw, bc) = (
        median(net_w),
        median(net_c),
        median(all_w),
        median(all_c),
        median(bare_w),
        median(bare_c),
    );
    println!(
        "median wall: network alone {nw:.2} s ({:.1} frames/s); everything on {aw:.2} s ({:.1} \
         frames/s, {:+.1} % over the network); no overlays {bw:.2} s ({:+.1} %)",
        n / nw,
        n / aw,
        100.0 * (aw / nw - 1.0),
        100.0 * (bw / nw - 1.0)
    );
    let decode = median(f.decode_ms.clone());
    let encode = median(
        f.images
            .iter()
            .map(|img| {
                let t = Instant::now();
                metapose::overlay::encode_jpeg(img).unwrap();
                t.elapsed().as_secs_f64() * 1e3
            })
            .collect(),
    );
    println!(
        "CPU per frame: network alone {:.1} ms; everything on {:.1} ms ({:.1} ms outside the \
         network); no overlays {:.1} ms; one thread: JPEG decode of the input {decode:.2} ms, \
         JPEG encode of the overlay {encode:.2} ms",
        1e3 * nc / n,
        1e3 * ac / n,
        1e3 * (ac - nc) / n,
        1e3 * bc / n
    );
    let long = dir.join("demo-x10.mcap");
    repeat_bag(&demo, &long, 10);
    let short = replay(&demo, &out, &[]);
    let ten = replay(&long, &out, &[]);
    let peak = |v: &Value| v["peak_rss_mb"].as_f64().unwrap_or(f64::NAN);
    println!(
        "demo x10: {} frames, {:.1} frames/s; peak RSS {:.1} MB vs {:.1} MB for the demo (ratio \
         {:.3})",
        ten["frames"],
        ten["frames"].as_f64().unwrap() / ten["wall_s"].as_f64().unwrap(),
        peak(&ten),
        peak(&short),
        peak(&ten) / peak(&short)
    );
    std::fs::remove_dir_all(&dir).unwrap();
}
