//! The live node under load, over real DDS on loopback: 640×480 rgb8 images at 30 Hz with 8
//! objects per frame (the demo bag's frames, their detections cycled up to 8), published by this
//! process to a `metapose node` process; this process also subscribes to `~/detections_3d`.
//!
//! Reports image-published → `~/detections_3d`-received latency p50/p99 (DDS both ways
//! included) beside the node's own keypoint-network time per frame, drops by reason, the node's
//! RSS sampled over the run (flat = no growth), and the highest sustained rate (inputs at
//! 10/30/45/60 Hz; scored frames per second at each). At 10 Hz the node has spare capacity, so
//! latency there is the pipeline's own; at 30 Hz and above it is saturated on this 2-core CPU
//! and a frame also waits for the one in flight.
//!
//! `cargo bench --bench node` (60 s at 30 Hz); `METAPOSE_BENCH_SECS=600 cargo bench --bench node`
//! for the 10-minute run. Needs the release binary (`cargo build --release`) and onnxruntime.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use futures::StreamExt;
use metapose::bag::BagReader;
use metapose::live::dds::{self, DdsOptions};
use metapose::node::stats::percentiles;
use metapose::ros::msgs::builtin_interfaces::Time;
use metapose::ros::msgs::diagnostic_msgs::DiagnosticArray;
use metapose::ros::msgs::sensor_msgs::{CameraInfo, CompressedImage, Image};
use metapose::ros::msgs::vision_msgs::{Detection2DArray, Detection3DArray};

const OBJECTS: usize = 8;

struct Frame {
    image: Image,
    info: CameraInfo,
    dets: Detection2DArray,
}

fn repo() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

fn load_frames() -> Vec<Frame> {
    let mut images = HashMap::new();
    let mut infos = HashMap::new();
    let mut dets = Vec::new();
    for m in BagReader::open(&repo().join("bags/demo.mcap")).unwrap() {
        let m = m.unwrap();
        match &*m.topic {
            "/camera/image_raw/compressed" => {
                let c: CompressedImage = m.decode().unwrap();
                let rgb = image::load_from_memory(&c.data).unwrap().to_rgb8();
                images.insert(c.header.stamp.to_nanos(), Image::rgb8(c.header, rgb));
            }
            "/camera/camera_info" => {
                let i: CameraInfo = m.decode().unwrap();
                infos.insert(i.header.stamp.to_nanos(), i);
            }
            "/detections" => dets.push(m.decode::<Detection2DArray>().unwrap()),
            _ => {}
        }
    }
    dets.into_iter()
        .filter(|d| !d.detections.is_empty())
        .map(|mut d| {
            let s = d.header.stamp.to_nanos();
            let base = d.detections.clone();
            let mut i = 0;
            while d.detections.len() < OBJECTS {
                let mut extra = base[i % base.len()].clone();
                extra.id = format!("{}-copy{}", extra.id, i);
                d.detections.push(extra);
                i += 1;
            }
            d.detections.truncate(OBJECTS);
            Frame {
                image: images.remove(&s).unwrap(),
                info: infos.remove(&s).unwrap(),
                dets: d,
            }
        })
        .collect()
}

fn rss_mb(pid: u32) -> Option<f64> {
    let s = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    let kb: f64 = s
        .lines()
        .find_map(|l| l.strip_prefix("VmRSS:"))?
        .trim()
        .trim_end_matches("kB")
        .trim()
        .parse()
        .ok()?;
    Some(kb / 1024.0)
}

fn start_node(domain: u16, log: &Path) -> Child {
    let bin: PathBuf = repo().join("target/release/metapose");
    assert!(bin.exists(), "build it first: cargo build --release");
    Command::new(bin)
        .args([
            "node",
            "--ros-args",
            "-p",
            "loopback_only:=true",
            "-p",
            "input_depth:=2",
        ])
        .args([
            "-r",
            "image:=/bench/image_raw",
            "-r",
            "camera_info:=/bench/camera_info",
        ])
        .args(["-r", "detections:=/bench/detections"])
        .current_dir(repo())
        .env("ROS_DOMAIN_ID", domain.to_string())
        .stdin(Stdio::null())
        .stdout(std::fs::File::create(log.with_extension("out")).unwrap())
        .stderr(std::fs::File::create(log).unwrap())
        .spawn()
        .unwrap()
}

#[derive(Debug, Default)]
struct Phase {
    rate_hz: f64,
    sent: u64,
    received: u64,
    latencies_ms: Vec<f64>,
    /// The node's per-second network p50 (diagnostics) during the phase, ms.
    network_p50_ms: Vec<f64>,
    wall_s: f64,
}

fn main() {
    let secs: f64 = std::env::var("METAPOSE_BENCH_SECS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(60.0);
    let frames = load_frames();
    eprintln!(
        "{} frames, {OBJECTS} objects each, 640x480 rgb8",
        frames.len()
    );
    let domain = 150 + (std::process::id() % 50) as u16;
    std::env::set_var("ROS_DOMAIN_ID", domain.to_string());
    let dir = std::env::temp_dir().join(format!("metapose-bench-node-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let mut node = start_node(domain, &dir.join("node.err"));
    let pid = node.id();
    let rss: Arc<Mutex<Vec<(f64, f64)>>> = Arc::default();
    let sampler = {
        let rss = rss.clone();
        std::thread::spawn(move || {
            let t0 = Instant::now();
            while let Some(mb) = rss_mb(pid) {
                rss.lock().unwrap().push((t0.elapsed().as_secs_f64(), mb));
                std::thread::sleep(Duration::from_secs(5));
            }
        })
    };
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .unwrap();
    let phases = runtime.block_on(async {
        let ctx = DdsOptions::from_env(true).unwrap().context().unwrap();
        let mut n = dds::new_node(&ctx, "/", "metapose_bench").unwrap();
        let img_pub = dds::publisher::<Image>(&mut n, "/bench/image_raw", dds::sensor_qos(2)).unwrap();
        let info_pub =
            dds::publisher::<CameraInfo>(&mut n, "/bench/camera_info", dds::reliable_qos(10)).unwrap();
        let det_pub =
            dds::publisher::<Detection2DArray>(&mut n, "/bench/detections", dds::reliable_qos(10))
                .unwrap();
        let sub = dds::subscription::<Detection3DArray>(
            &mut n,
            "/metapose/detections_3d",
            dds::reliable_qos(100),
        )
        .unwrap();
        let diag =
            dds::subscription::<DiagnosticArray>(&mut n, "/diagnostics", dds::reliable_qos(10))
                .unwrap();
        tokio::spawn(n.spinner().unwrap().spin());
        // Discovery.
        tokio::time::sleep(Duration::from_secs(4)).await;
        let sent_at: Arc<Mutex<HashMap<u64, Instant>>> = Arc::default();
        let mut phases = Vec::new();
        let mut stream = std::pin::pin!(sub.async_stream());
        let mut diag_stream = std::pin::pin!(diag.async_stream());
        let mut stamp_ns: u64 = 1_900_000_000_000_000_000;
        let mut k = 0usize;
        for (rate, dur) in [(10.0, 20.0), (30.0, secs), (45.0, 15.0), (60.0, 15.0)] {
            let mut phase = Phase {
                rate_hz: rate,
                ..Default::default()
            };
            let period = Duration::from_secs_f64(1.0 / rate);
            let mut tick = tokio::time::interval(period);
            let start = Instant::now();
            let end = start + Duration::from_secs_f64(dur);
            let drain_until = end + Duration::from_secs(2);
            loop {
                tokio::select! {
                    _ = tick.tick(), if Instant::now() < end => {
                        let f = &frames[k % frames.len()];
                        k += 1;
                        stamp_ns += (1e9 / rate) as u64;
                        let stamp = Time::from_nanos(stamp_ns);
                        let mut info = f.info.clone();
                        info.header.stamp = stamp;
                        let mut img = f.image.clone();
                        img.header.stamp = stamp;
                        let mut d = f.dets.clone();
                        d.header.stamp = stamp;
                        let _ = info_pub.publish(info);
                        sent_at.lock().unwrap().insert(stamp_ns, Instant::now());
                        let _ = img_pub.publish(img);
                        let _ = det_pub.publish(d);
                        phase.sent += 1;
                    }
                    got = stream.next() => {
                        if let Some(Ok((m, _))) = got {
                            let s = m.header.stamp.to_nanos();
                            if let Some(t) = sent_at.lock().unwrap().remove(&s) {
                                // Only frames the node scored (a score > 0 or a pose) count for latency.
                                let scored = m.detections.iter().any(|d| d.results.iter().any(|r| r.hypothesis.score > 0.0));
                                phase.received += 1;
                                if scored {
                                    phase.latencies_ms.push(t.elapsed().as_secs_f64() * 1e3);
                                }
                            }
                        }
                    }
                    got = diag_stream.next() => {
                        if let Some(Ok((d, _))) = got {
                            let v = d.status.first().and_then(|s| {
                                s.values.iter().find(|kv| kv.key == "network_p50_ms")
                            });
                            if let Some(x) = v.and_then(|kv| kv.value.parse::<f64>().ok()) {
                                if Instant::now() < end {
                                    phase.network_p50_ms.push(x);
                                }
                            }
                        }
                    }
                    _ = tokio::time::sleep_until(drain_until.into()) => break,
                }
            }
            phase.wall_s = dur;
            phases.push(phase);
        }
        phases
    });
    let _ = Command::new("kill")
        .args(["-INT", &pid.to_string()])
        .status();
    let status = node.wait().unwrap();
    let _ = sampler.join();
    let summary = std::fs::read_to_string(dir.join("node.out")).unwrap_or_default();
    println!("node exit {status}; summary: {}", summary.trim());
    let node_summary: serde_json::Value =
        serde_json::from_str(summary.trim()).unwrap_or(serde_json::Value::Null);
    println!(
        "{:>8} {:>8} {:>10} {:>12} {:>12} {:>12} {:>14}",
        "input Hz", "sent", "answered", "scored fps", "lat p50 ms", "lat p99 ms", "network p50 ms"
    );
    for p in &phases {
        let mut l = p.latencies_ms.clone();
        let (p50, p99) = percentiles(&mut l).unwrap_or((f64::NAN, f64::NAN));
        let mut n = p.network_p50_ms.clone();
        let net = percentiles(&mut n).map_or(f64::NAN, |x| x.0);
        println!(
            "{:>8.0} {:>8} {:>10} {:>12.1} {:>12.2} {:>12.2} {:>14.2}",
            p.rate_hz,
            p.sent,
            p.received,
            p.latencies_ms.len() as f64 / p.wall_s,
            p50,
            p99,
            net
        );
    }
    println!(
        "node: network per frame p50 {} ms / p99 {} ms (all phases); problems {}",
        node_summary["network_p50_ms"], node_summary["network_p99_ms"], node_summary["problems"]
    );
    let rss = rss.lock().unwrap();
    if let (Some(first), Some(last)) = (rss.get(rss.len().min(2).saturating_sub(1)), rss.last()) {
        let max = rss.iter().map(|r| r.1).fold(0.0, f64::max);
        println!(
            "node RSS: {:.1} MB at {:.0} s, {:.1} MB at {:.0} s, max {:.1} MB ({} samples)",
            first.1,
            first.0,
            last.1,
            last.0,
            max,
            rss.len()
        );
        let series: Vec<String> = rss
            .iter()
            .map(|(t, mb)| format!("{t:.0}s:{mb:.0}"))
            .collect();
        println!("node RSS series (MB): {}", series.join(" "));
    }
}
