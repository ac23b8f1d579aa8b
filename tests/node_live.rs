//! The live node over real DDS on loopback, driven the way a robot drives it: `metapose bag
//! play` publishes a bag, `metapose node` answers, `metapose bag record` captures its outputs.
//!
//! - The demo bag played into the node gives, frame for frame, the same outputs as `metapose
//!   replay` of the same bag (the shipped network and detectors), also with Meta Pose-Full,
//!   a segmenter's masks and the risk gate.
//! - A bag of bad inputs (wrong encoding, short data, K all zeros or NaN, late camera info,
//!   unknown classes, boxes off the image or NaN, undecodable payloads, a burst faster than the
//!   network): every reason is counted, the node stays up, the next good frame is scored.
//! - The same burst into a node whose frame queue is as deep as the burst: every frame scored,
//!   in arrival order.

mod common;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use common::live::{drive, drive_topics, messages, replay_demo, LOSSLESS, PLAYED};
use metapose::bag::{BagOptions, BagReader, BagWriter, ChannelId};
use metapose::detector::risk::RiskTarget;
use metapose::detector::DetectorFile;
use metapose::ros::msgs::builtin_interfaces::Time;
use metapose::ros::msgs::geometry_msgs::Transform;
use metapose::ros::msgs::metapose_msgs::{PoseFailure, PoseFailureArray, ReestimationRequest};
use metapose::ros::msgs::sensor_msgs::{CameraInfo, CompressedImage, Image};
use metapose::ros::msgs::std_msgs::Header;
use metapose::ros::msgs::tf2_msgs::TFMessage;
use metapose::ros::msgs::vision_msgs::{BoundingBox2D, Detection2DArray, Detection3DArray};
use metapose::ros::msgs::visualization_msgs::MarkerArray;

fn tmp(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("metapose-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn by_stamp<T>(items: Vec<T>, header: impl Fn(&T) -> &Header) -> BTreeMap<u64, Vec<T>> {
    let mut out: BTreeMap<u64, Vec<T>> = BTreeMap::new();
    for i in items {
        out.entry(header(&i).stamp.to_nanos()).or_default().push(i);
    }
    out
}

#[test]
fn node_fed_by_bag_play_answers_like_replay() {
    node_answers_like_replay("node-e2e", &[], &[], "0.5");
}

/// With the risk gate and repair on, node and replay agree, and every scored object's
/// threshold is the one its shipped detector's calibration certifies (0 where nothing is
/// certified).
#[test]
fn node_with_the_risk_gate_and_repair_answers_like_replay_with_them() {
    let live = node_answers_like_replay(
        "node-gate",
        &[
            "-p",
            "gate_risk:=0.1",
            "-p",
            "gate_confidence:=0.9",
            "-p",
            "tau_deg:=10.0",
            "-p",
            "repair:=geometric",
        ],
        &[
            "--gate-risk",
            "0.1",
            "--gate-confidence",
            "0.9",
            "--tau-deg",
            "10",
            "--repair",
            "geometric",
        ],
        "0.3",
    );
    let target = RiskTarget {
        risk: 0.1,
        confidence: 0.9,
    };
    let mut checked = 0;
    for arrays in live.values() {
        for f in arrays.iter().flat_map(|a| &a.objects) {
            if f.status != "ok" {
                continue;
            }
            let file = DetectorFile::load(
                &common::repo().join(format!("config/detectors/{}.yaml", f.class_id)),
            )
            .unwrap();
            let det = file.detectors.iter().find(|d| d.tau_deg == 10.0).unwrap();
            let gate = det
                .calibration
                .as_ref()
                .expect("shipped detectors are calibrated");
            assert_eq!(
                f.threshold,
                gate.gate(target).threshold.unwrap_or(0.0),
                "{}",
                f.class_id
            );
            checked += 1;
        }
    }
    assert!(checked > 100, "{checked} scored objects");
}

/// With repair on, node and replay agree; each repaired object carries its flagged PnP pose
/// and a replacement the detector trusts at least twice as much.
#[test]
fn node_with_repair_answers_like_replay_with_it() {
    let live = node_answers_like_replay(
        "node-repair",
        &["-p", "repair:=geometric", "-p", "tau_deg:=10.0"],
        &["--repair", "geometric", "--tau-deg", "10"],
        // Slower than the others: two node tests share the cores with their replays.
        "0.3",
    );
    let objects: Vec<_> = live
        .values()
        .flat_map(|arrays| arrays.iter().flat_map(|a| &a.objects))
        .collect();
    let repaired: Vec<_> = objects.iter().filter(|f| f.repaired).collect();
    assert!(!repaired.is_empty(), "no object repaired");
    for f in &repaired {
        // Accepted, unless the translation detector rejects the repaired pose.
        assert!(
            f.verdict == PoseFailure::ACCEPTED
                || (f.verdict == PoseFailure::REJECTED
                    && f.translation_failure_probability >= f.translation_threshold),
            "{f:?}"
        );
        assert!(f.failure_probability < f.threshold, "{f:?}");
        assert!(f.original_failure_probability >= f.threshold, "{f:?}");
        assert!(f.failure_probability <= 0.5 * f.original_failure_probability);
        assert_ne!(f.original_pose, f.pose);
    }
    for f in objects.iter().filter(|f| !f.repaired && f.pose_valid) {
        assert_eq!(f.original_pose, f.pose);
    }
}

/// Meta Pose-Full (render + network on the render + masks) in the node gives what
/// `replay --full` gives.
#[test]
fn node_with_full_answers_like_replay_full() {
    node_answers_like_replay(
        "node-full",
        &["-p", "full:=true", "-p", "detectors:=config/detectors-full"],
        &["--full", "--detectors", "config/detectors-full"],
        // Five renders per frame on a 2-core CI machine beside the other tests (p99 latency
        // near 1.5 s when the cores are shared): slower input keeps the frame queue short.
        "0.15",
    );
}

/// An external segmenter's masks over DDS: a bag with label images on /segmentation
/// (`bag from-bop --masks`) played into the node with `full` and `masks` gives what
/// `replay --full --masks` gives, every render check using the segmenter's mask.
#[test]
fn node_with_segmenter_masks_answers_like_replay() {
    let dir = tmp("node-masks");
    let data = dir.join("data");
    let bag = dir.join("masks.mcap");
    let s = |p: &Path| p.to_str().unwrap().to_string();
    common::metapose(
        &[
            "synth",
            "--out",
            &s(&data),
            "--split",
            "test",
            "--scenes",
            "1",
            "--images-per-scene",
            "12",
            "--seed",
            "9",
            "--models",
            "models",
        ],
        b"",
    );
    common::metapose(
        &[
            "bag",
            "from-bop",
            "--dataset",
            &s(&data),
            "--out",
            &s(&bag),
            "--compressed",
            "--masks",
        ],
        b"",
    );
    let (summary, recorded) = drive_topics(
        &dir,
        &bag,
        &[
            "-p",
            "image_transport:=compressed",
            "-p",
            LOSSLESS,
            "-p",
            "full:=true",
            "-p",
            "detectors:=config/detectors-full",
            "-p",
            "masks:=true",
            "-r",
            "masks:=/segmentation",
        ],
        "0.25",
        &format!("{PLAYED},/segmentation"),
    );
    assert_eq!(summary["received"]["masks"], 12, "{summary}");
    assert_eq!(summary["frames_scored"], 12, "{summary}");
    assert_eq!(summary["problems"], serde_json::json!({}), "{summary}");
    let replayed = dir.join("replayed.mcap");
    common::metapose(
        &[
            "replay",
            &s(&bag),
            "--out",
            &s(&replayed),
            "--no-overlays",
            "--full",
            "--masks",
            "--detectors",
            "config/detectors-full",
        ],
        b"",
    );
    let topic = "/metapose/pose_failures";
    let mut live = by_stamp(messages::<PoseFailureArray>(&recorded, topic), |m| {
        &m.header
    });
    let offline = by_stamp(messages::<PoseFailureArray>(&replayed, topic), |m| {
        &m.header
    });
    assert_eq!(live.len(), 12);
    for (stamp, l) in live.iter_mut() {
        l[0].latency_ms = 0.0;
        assert_eq!(
            format!("{:?}", l[0]),
            format!("{:?}", offline[stamp][0]),
            "frame {stamp}"
        );
    }
}

/// Plays the demo bag into the node and replays it with the same settings; asserts that the
/// outputs agree frame for frame and returns the node's `~/pose_failures` by stamp.
fn node_answers_like_replay(
    name: &str,
    node_params: &[&str],
    replay_args: &[&str],
    rate: &str,
) -> BTreeMap<u64, Vec<PoseFailureArray>> {
    let dir = tmp(name);
    let demo = common::repo().join("bags/demo.mcap");
    let mut params = vec!["-p", "image_transport:=compressed", "-p", LOSSLESS];
    params.extend_from_slice(node_params);
    let (summary, recorded) = drive(&dir, &demo, &params, rate);
    assert_eq!(summary["received"]["image"], 100, "{summary}");
    assert_eq!(summary["frames_scored"], 100, "{summary}");
    assert_eq!(summary["problems"], serde_json::json!({}), "{summary}");

    let replayed = replay_demo(&dir, replay_args);

    let topic = |t: &str| format!("/metapose/{t}");
    let live = by_stamp(
        messages::<PoseFailureArray>(&recorded, &topic("pose_failures")),
        |m| &m.header,
    );
    let offline = by_stamp(
        messages::<PoseFailureArray>(&replayed, &topic("pose_failures")),
        |m| &m.header,
    );
    assert_eq!(live.len(), 100);
    assert_eq!(
        live.keys().collect::<Vec<_>>(),
        offline.keys().collect::<Vec<_>>()
    );
    let mut objects = 0;
    for (stamp, l) in &live {
        let mut l = l.clone();
        assert_eq!(l.len(), 1, "one PoseFailureArray per frame at {stamp}");
        assert!(l[0].latency_ms > 0.0);
        l[0].latency_ms = 0.0;
        objects += l[0].objects.len();
        // Same verdicts, probabilities, poses, statuses: bit for bit (NaN where unscored).
        assert_eq!(
            format!("{:?}", l[0]),
            format!("{:?}", offline[stamp][0]),
            "frame {stamp} differs"
        );
    }
    assert_eq!(objects, 538);
    for t in ["detections_3d", "accepted"] {
        let live = by_stamp(messages::<Detection3DArray>(&recorded, &topic(t)), |m| {
            &m.header
        });
        let offline = by_stamp(messages::<Detection3DArray>(&replayed, &topic(t)), |m| {
            &m.header
        });
        assert_eq!(
            format!("{live:?}"),
            format!("{offline:?}"),
            "{t} differs between node and replay"
        );
    }
    // One TF frame per accepted object, under the image's frame, at the accepted pose.
    let live_tf = messages::<TFMessage>(&recorded, "/tf");
    let offline_tf = messages::<TFMessage>(&replayed, "/tf");
    assert_eq!(
        format!("{live_tf:?}"),
        format!("{offline_tf:?}"),
        "/tf differs between node and replay"
    );
    let accepted = messages::<Detection3DArray>(&recorded, &topic("accepted"));
    let frames: usize = live_tf.iter().map(|m| m.transforms.len()).sum();
    assert_eq!(
        frames,
        accepted.iter().map(|a| a.detections.len()).sum::<usize>()
    );
    for (tf, a) in live_tf
        .iter()
        .zip(accepted.iter().filter(|a| !a.detections.is_empty()))
    {
        for (t, d) in tf.transforms.iter().zip(&a.detections) {
            assert_eq!(t.header, a.header);
            assert!(t
                .child_frame_id
                .starts_with(&format!("metapose_{}_", d.results[0].hypothesis.class_id)));
            assert_eq!(t.transform, Transform::from(&d.results[0].pose.pose));
        }
    }
    let live_markers = messages::<MarkerArray>(&recorded, &topic("markers"));
    let offline_markers = messages::<MarkerArray>(&replayed, &topic("markers"));
    assert_eq!(live_markers.len(), 100, "one MarkerArray per frame");
    assert_eq!(
        format!("{live_markers:?}"),
        format!("{offline_markers:?}"),
        "markers differ between node and replay"
    );
    let live_requests: Vec<_> = messages::<ReestimationRequest>(&recorded, &topic("reestimate"));
    let offline_requests: Vec<_> = messages::<ReestimationRequest>(&replayed, &topic("reestimate"));
    assert!(!live_requests.is_empty());
    assert_eq!(
        format!("{live_requests:?}"),
        format!("{offline_requests:?}"),
        "reestimate differs"
    );
    let diagnostics = messages::<metapose::ros::msgs::diagnostic_msgs::DiagnosticArray>(
        &recorded,
        "/diagnostics",
    );
    assert!(diagnostics.len() >= 10, "diagnostics once a second");
    let last = &diagnostics.last().unwrap().status[0];
    assert!(last
        .values
        .iter()
        .any(|kv| kv.key == "frames_scored" && kv.value == "100"));
    assert!(
        last.values.iter().any(|kv| kv.key == "latency_p50_ms")
            || diagnostics.iter().any(|d| d.status[0]
                .values
                .iter()
                .any(|kv| kv.key == "latency_p50_ms"))
    );
    live
}

/// The first frame of the demo bag: its JPEG, camera info and detections.
fn demo_frame() -> (CompressedImage, CameraInfo, Detection2DArray) {
    let demo = common::repo().join("bags/demo.mcap");
    let (mut img, mut info, mut dets) = (None, None, None);
    for m in BagReader::open(&demo).unwrap() {
        let m = m.unwrap();
        match &*m.topic {
            "/camera/image_raw/compressed" if img.is_none() => img = Some(m.decode().unwrap()),
            "/camera/camera_info" if info.is_none() => info = Some(m.decode().unwrap()),
            "/detections" if dets.is_none() => dets = Some(m.decode().unwrap()),
            _ => {}
        }
        if img.is_some() && info.is_some() && dets.is_some() {
            break;
        }
    }
    (img.unwrap(), info.unwrap(), dets.unwrap())
}

/// The demo bag's first frame with its JPEG decoded: an rgb8 image, its camera info and its
/// detections.
fn demo_raw_frame() -> (Image, CameraInfo, Detection2DArray) {
    let (jpeg, info, dets) = demo_frame();
    let rgb = image::load_from_memory(&jpeg.data).unwrap().to_rgb8();
    (Image::rgb8(Header::default(), rgb), info, dets)
}

/// A bag being written on the node's raw input topics (`/camera/camera_info`,
/// `/camera/image_raw`, `/detections`).
struct InputBag {
    bag: BagWriter,
    camera_info: ChannelId,
    image: ChannelId,
    detections: ChannelId,
}

impl InputBag {
    fn create(path: &Path) -> Self {
        let mut bag = BagWriter::create(path, BagOptions::default()).unwrap();
        Self {
            camera_info: bag.channel::<CameraInfo>("/camera/camera_info").unwrap(),
            image: bag.channel::<Image>("/camera/image_raw").unwrap(),
            detections: bag.channel::<Detection2DArray>("/detections").unwrap(),
            bag,
        }
    }

    /// `template` with `header` and intrinsics `k` (px, row-major 3×3), at playback time `log` ns.
    fn info(&mut self, template: &CameraInfo, header: Header, k: [f64; 9], log: u64) {
        let mut i = template.clone();
        i.header = header;
        i.k = k;
        self.bag.write(self.camera_info, log, &i).unwrap();
    }

    /// `image` and `detections`, both stamped `header`, at playback time `log` ns.
    fn frame(&mut self, header: Header, image: &Image, detections: &Detection2DArray, log: u64) {
        let mut image = image.clone();
        image.header = header.clone();
        let mut d = detections.clone();
        d.header = header;
        self.bag.write(self.image, log, &image).unwrap();
        self.bag.write(self.detections, log, &d).unwrap();
    }
}

#[test]
fn bad_inputs_are_counted_and_the_next_good_frame_is_scored() {
    let dir = tmp("node-bad");
    let (raw, info, dets) = demo_raw_frame();
    let stamp = |s: f64| Time::from_nanos(1_800_000_000_000_000_000 + (s * 1e9) as u64);
    let hdr = |s: f64| Header {
        stamp: stamp(s),
        frame_id: "camera".into(),
    };
    let bag_path = dir.join("bad.mcap");
    let mut bag = InputBag::create(&bag_path);
    let mut log_ns = 1_000_000_000u64;
    let put_info =
        |bag: &mut InputBag, s: f64, k: [f64; 9], log: u64| bag.info(&info, hdr(s), k, log);
    let frame = |bag: &mut InputBag, s: f64, image: &Image, d: &Detection2DArray, log: u64| {
        bag.frame(hdr(s), image, d, log)
    };
    let step = 200_000_000u64; // 0.2 s of playback between frames: the network keeps up.
                               // 0.0: a good frame.
    put_info(&mut bag, 0.0, info.k, log_ns);
    frame(&mut bag, 0.0, &raw, &dets, log_ns);
    log_ns += step;
    // 0.1: an encoding metapose does not read.
    let mut yuv = raw.clone();
    yuv.encoding = "yuv422".into();
    frame(&mut bag, 0.1, &yuv, &dets, log_ns);
    log_ns += step;
    // 0.2: data shorter than step × height.
    let mut short = raw.clone();
    short.data.truncate(short.data.len() / 2);
    frame(&mut bag, 0.2, &short, &dets, log_ns);
    log_ns += step;
    // 0.3: K all zeros; 0.4: K with NaN.
    put_info(&mut bag, 0.3, [0.0; 9], log_ns);
    frame(&mut bag, 0.3, &raw, &dets, log_ns);
    log_ns += step;
    let mut nan_k = info.k;
    nan_k[0] = f64::NAN;
    put_info(&mut bag, 0.4, nan_k, log_ns);
    frame(&mut bag, 0.4, &raw, &dets, log_ns);
    log_ns += step;
    // 0.5: good K again; an unknown class, a box off the image, a NaN box, one good detection.
    put_info(&mut bag, 0.5, info.k, log_ns);
    let mut odd = dets.clone();
    odd.detections.truncate(1);
    let mut unknown = odd.detections[0].clone();
    unknown.id = "unknown".into();
    unknown.results[0].hypothesis.class_id = "banana".into();
    let mut off = odd.detections[0].clone();
    off.id = "off".into();
    off.bbox = BoundingBox2D::from_xywh([-900.0, -900.0, 20.0, 20.0]);
    let mut nan = odd.detections[0].clone();
    nan.id = "nan".into();
    nan.bbox = BoundingBox2D::from_xywh([f64::NAN, 10.0, 30.0, 30.0]);
    odd.detections.extend([unknown, off, nan]);
    frame(&mut bag, 0.5, &raw, &odd, log_ns);
    log_ns += step;
    // 0.6: a payload that is not an Image at all, and detections that find no image.
    bag.bag
        .write_payload(bag.image, log_ns, &[0, 1, 0, 0, 7, 7, 7])
        .unwrap();
    let mut orphan = dets.clone();
    orphan.header = hdr(0.6);
    bag.bag.write(bag.detections, log_ns, &orphan).unwrap();
    log_ns += step;
    // 3.0: camera info is 2.5 s old: too late.
    frame(&mut bag, 3.0, &raw, &dets, log_ns);
    log_ns += step;
    // 4.5 …: a burst of 12 frames 1 ms apart, far faster than the network.
    put_info(&mut bag, 4.5, info.k, log_ns);
    for i in 0..12 {
        frame(
            &mut bag,
            4.5 + 0.01 * i as f64,
            &raw,
            &dets,
            log_ns + i * 1_000_000,
        );
    }
    log_ns += step * 3;
    // 6.0: a good frame after all of it.
    put_info(&mut bag, 6.0, info.k, log_ns);
    frame(&mut bag, 6.0, &raw, &dets, log_ns);
    bag.bag.finish().unwrap();

    let (summary, recorded) = drive(&dir, &bag_path, &[], "1.0");
    let problems = &summary["problems"];
    for reason in [
        "bad_encoding",
        "bad_image_size",
        "bad_camera_info",
        "no_camera_info",
        "bad_message:image",
        "stale_frame",
        "unknown_object",
        "bad_box",
    ] {
        assert!(
            problems[reason].as_u64().unwrap_or(0) >= 1,
            "{reason} not counted: {summary}"
        );
    }
    let failures = by_stamp(
        messages::<PoseFailureArray>(&recorded, "/metapose/pose_failures"),
        |m| &m.header,
    );
    let status_at = |s: f64| -> Vec<(String, String)> {
        failures[&stamp(s).to_nanos()][0]
            .objects
            .iter()
            .map(|o| {
                (
                    o.status.clone(),
                    o.reason.split(':').next().unwrap_or("").to_string(),
                )
            })
            .collect()
    };
    let n = dets.detections.len();
    assert!(status_at(0.0).iter().all(|(s, _)| s != "bad_input"));
    assert_eq!(
        status_at(0.1),
        vec![("bad_input".into(), "bad_image".into()); n]
    );
    assert_eq!(
        status_at(0.2),
        vec![("bad_input".into(), "bad_image".into()); n]
    );
    assert_eq!(
        status_at(0.3),
        vec![("bad_input".into(), "bad_camera_info".into()); n]
    );
    assert_eq!(
        status_at(0.4),
        vec![("bad_input".into(), "bad_camera_info".into()); n]
    );
    let odd_status: Vec<String> = status_at(0.5).into_iter().map(|(s, _)| s).collect();
    assert_eq!(odd_status[1..], ["unknown_object", "bad_box", "bad_box"]);
    assert_eq!(
        status_at(0.6),
        vec![("bad_input".into(), "no_image".into()); n]
    );
    assert_eq!(
        status_at(3.0),
        vec![("bad_input".into(), "no_camera_info".into()); n]
    );
    let stale = (0..12)
        .filter(|i| {
            status_at(4.5 + 0.01 * *i as f64)
                .iter()
                .any(|(_, r)| r == "stale_frame")
        })
        .count();
    assert!(stale >= 1, "the burst must drop stale frames");
    // Every detection of every frame came out, and the last frame was scored.
    assert_eq!(failures.len(), 7 + 1 + 12 + 1);
    let last = status_at(6.0);
    assert!(last.iter().all(|(s, _)| s != "bad_input"), "{last:?}");
    assert!(last.iter().any(|(s, _)| s == "ok"), "{last:?}");
}

/// With `frame_queue_depth` as deep as a burst, the node scores every frame of it, in arrival
/// order, however far the burst outruns the network (at the default depth 1 the same burst
/// drops frames as `stale_frame`: the test above).
#[test]
fn a_frame_queue_as_deep_as_a_burst_scores_all_of_it_in_order() {
    let dir = tmp("node-queue");
    let (raw, info, dets) = demo_raw_frame();
    let hdr = |i: u64| Header {
        stamp: Time::from_nanos(1_800_000_000_000_000_000 + i * 10_000_000),
        frame_id: "camera".into(),
    };
    let bag_path = dir.join("burst.mcap");
    let mut bag = InputBag::create(&bag_path);
    let t0 = 1_000_000_000u64;
    bag.info(&info, hdr(0), info.k, t0);
    let burst = 12;
    for i in 0..burst {
        // 20 ms apart in playback (several frames per network run), 10 ms apart in stamp.
        bag.frame(hdr(i), &raw, &dets, t0 + 20_000_000 * (i + 1));
    }
    bag.bag.finish().unwrap();

    let (summary, recorded) = drive(
        &dir,
        &bag_path,
        &["-p", "frame_queue_depth:=12", "-p", "input_depth:=12"],
        "1.0",
    );
    assert_eq!(summary["received"]["image"], burst, "{summary}");
    assert_eq!(summary["frames_scored"], burst, "{summary}");
    assert_eq!(summary["problems"], serde_json::json!({}), "{summary}");
    let published: Vec<u64> = messages::<PoseFailureArray>(&recorded, "/metapose/pose_failures")
        .iter()
        .map(|m| m.header.stamp.to_nanos())
        .collect();
    let expected: Vec<u64> = (0..burst).map(|i| hdr(i).stamp.to_nanos()).collect();
    assert_eq!(published, expected, "every frame, in arrival order");
}
