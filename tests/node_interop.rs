//! The node against real ROS 2 peers from PyPI (tests/interop/ros_peer.py, in `.venv-ros`):
//! a ROS 2 Jazzy rclpy node (Fast DDS) publishes Image and CameraInfo and subscribes to the
//! overlay (sensor_msgs/CompressedImage); a Cyclone DDS participant publishes
//! Detection2DArray and subscribes to PoseFailureArray, Detection3DArray, /tf and the markers.
//! What the peers receive must equal `metapose replay` of the same frames, field by field,
//! except that after a few frames rclpy's parameter client changes one object's threshold
//! through the node's parameter services: from the next frame its verdicts follow it.

mod common;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

use common::live::{domain, messages, replay_demo, Proc};
use metapose::bag::BagReader;
use metapose::ros::msgs::geometry_msgs::Pose;
use metapose::ros::msgs::metapose_msgs::{PoseFailure, PoseFailureArray};
use metapose::ros::msgs::sensor_msgs::{CameraInfo, CompressedImage};
use metapose::ros::msgs::vision_msgs::{Detection2DArray, Detection3DArray};
use serde_json::{json, Value};

const FRAMES: usize = 6;

fn ros_python() -> PathBuf {
    let p = common::repo().join(".venv-ros/bin/python");
    assert!(
        p.exists(),
        "{} missing: run launch-free-scripts/setup.sh (it installs the ROS 2 peers)",
        p.display()
    );
    p
}

/// The first frames of the demo bag as raw rgb8 files and a manifest for the peer.
fn write_frames(dir: &Path) -> Vec<u64> {
    let demo = common::repo().join("bags/demo.mcap");
    let mut images: BTreeMap<u64, CompressedImage> = BTreeMap::new();
    let mut infos: BTreeMap<u64, CameraInfo> = BTreeMap::new();
    let mut dets: BTreeMap<u64, Detection2DArray> = BTreeMap::new();
    for m in BagReader::open(&demo).unwrap() {
        let m = m.unwrap();
        match &*m.topic {
            "/camera/image_raw/compressed" => {
                let i: CompressedImage = m.decode().unwrap();
                images.insert(i.header.stamp.to_nanos(), i);
            }
            "/camera/camera_info" => {
                let i: CameraInfo = m.decode().unwrap();
                infos.insert(i.header.stamp.to_nanos(), i);
            }
            "/detections" => {
                let d: Detection2DArray = m.decode().unwrap();
                dets.insert(d.header.stamp.to_nanos(), d);
            }
            _ => {}
        }
        if dets.len() >= FRAMES && images.len() >= FRAMES && infos.len() >= FRAMES {
            break;
        }
    }
    let mut frames = Vec::new();
    let mut stamps = Vec::new();
    for (n, (stamp, jpeg)) in images.iter().take(FRAMES).enumerate() {
        let rgb = image::load_from_memory(&jpeg.data).unwrap().to_rgb8();
        let file = format!("frame{n}.rgb");
        std::fs::write(dir.join(&file), rgb.as_raw()).unwrap();
        let info = &infos[stamp];
        let d = &dets[stamp];
        frames.push(json!({
            "stamp": [jpeg.header.stamp.sec, jpeg.header.stamp.nanosec],
            "frame_id": jpeg.header.frame_id,
            "width": rgb.width(),
            "height": rgb.height(),
            "image": file,
            "camera_info": {
                "width": info.width, "height": info.height,
                "distortion_model": info.distortion_model,
                "d": info.d, "k": info.k, "r": info.r, "p": info.p,
            },
            "detections": d.detections.iter().map(|x| {
                let [cx, cy, w, h] = [
                    x.bbox.center.position.x, x.bbox.center.position.y, x.bbox.size_x, x.bbox.size_y,
                ];
                json!({"id": x.id, "class_id": x.results[0].hypothesis.class_id,
                       "score": x.results[0].hypothesis.score, "cx": cx, "cy": cy, "w": w, "h": h})
            }).collect::<Vec<_>>(),
        }));
        stamps.push(*stamp);
    }
    std::fs::write(
        dir.join("manifest.json"),
        serde_json::to_string(&json!({ "frames": frames })).unwrap(),
    )
    .unwrap();
    stamps
}

fn f(v: &Value) -> f64 {
    match v {
        Value::String(s) if s == "NaN" => f64::NAN,
        v => v.as_f64().unwrap(),
    }
}

fn same(a: f64, b: f64) -> bool {
    a.to_bits() == b.to_bits() || (a.is_nan() && b.is_nan())
}

fn pose_vec(p: &Pose) -> [f64; 7] {
    [
        p.position.x,
        p.position.y,
        p.position.z,
        p.orientation.x,
        p.orientation.y,
        p.orientation.z,
        p.orientation.w,
    ]
}

fn stamp_of(v: &Value) -> u64 {
    v["stamp"][0].as_u64().unwrap() * 1_000_000_000 + v["stamp"][1].as_u64().unwrap()
}

/// Frames after which the peer changes a threshold through the parameter service.
const AFTER: usize = 3;

/// A threshold change that flips verdicts: an object accepted in a later frame gets threshold 0
/// (every pose rejected), else a rejected one gets 1 (accepted). The rotation verdict alone
/// decides (the node and the replay run with `gate_translation: false`).
struct LiveChange {
    object: String,
    value: f64,
    before: f64,
}

impl LiveChange {
    /// `frame` as the node answers it once the change is in force; returns the verdicts flipped.
    fn apply(&self, frame: &mut PoseFailureArray) -> usize {
        let mut flipped = 0;
        for o in frame.objects.iter_mut() {
            if o.class_id != self.object || o.status != "ok" {
                continue;
            }
            o.threshold = self.value;
            let verdict = if o.failure_probability >= self.value {
                PoseFailure::REJECTED
            } else {
                PoseFailure::ACCEPTED
            };
            flipped += usize::from(verdict != o.verdict);
            o.verdict = verdict;
        }
        flipped
    }
}

fn live_change(later: &[u64], expected: &BTreeMap<u64, PoseFailureArray>) -> LiveChange {
    let objects: Vec<&PoseFailure> = later
        .iter()
        .flat_map(|s| &expected[s].objects)
        .filter(|o| o.status == "ok")
        .collect();
    let pick = objects
        .iter()
        .find(|o| o.verdict == PoseFailure::ACCEPTED)
        .map(|o| (o, 0.0))
        .or_else(|| objects.first().map(|o| (o, 1.0)))
        .expect("a scored object in the later frames");
    LiveChange {
        object: pick.0.class_id.clone(),
        value: pick.1,
        before: pick.0.threshold,
    }
}

#[test]
fn rclpy_and_cyclone_drive_the_node_and_read_its_outputs() {
    let python = ros_python();
    let dir = std::env::temp_dir().join(format!("metapose-interop-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let stamps = write_frames(&dir);
    let d = domain();
    let mut node = Proc::start(
        "node",
        &dir,
        d,
        &[
            "node",
            "--ros-args",
            "-p",
            "loopback_only:=true",
            "-p",
            "overlay:=true",
            "-p",
            "gate_translation:=false",
            "-p",
            common::live::LOSSLESS,
            "-r",
            "image:=/camera/image_raw",
            "-r",
            "camera_info:=/camera/camera_info",
        ],
    );
    node.wait_for_log("metapose node running", Duration::from_secs(60));
    // What the node should answer, and the live change the peer makes at frame AFTER.
    let replayed = replay_demo(&dir, &["--no-gate-translation"]);
    let expected: BTreeMap<u64, PoseFailureArray> =
        messages::<PoseFailureArray>(&replayed, "/metapose/pose_failures")
            .into_iter()
            .map(|m| (m.header.stamp.to_nanos(), m))
            .collect();
    let change = live_change(&stamps[AFTER..], &expected);
    let interop = common::repo().join("tests/interop");
    let out_json = dir.join("received.json");
    let peer = Command::new(&python)
        .arg(interop.join("ros_peer.py"))
        .args(["--frames", dir.to_str().unwrap()])
        .args(["--out", out_json.to_str().unwrap()])
        .args(["--domain", &d.to_string(), "--timeout", "90"])
        .args([
            "--set-threshold",
            &format!("{}={}", change.object, change.value),
            "--after",
            &AFTER.to_string(),
        ])
        .env("ROS_DOMAIN_ID", d.to_string())
        .env("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp")
        .env("ROS_AUTOMATIC_DISCOVERY_RANGE", "SYSTEM_DEFAULT")
        .env(
            "FASTRTPS_DEFAULT_PROFILES_FILE",
            interop.join("fastdds_loopback.xml"),
        )
        .env(
            "CYCLONEDDS_URI",
            format!(
                "file://{}",
                interop.join("cyclonedds_loopback.xml").display()
            ),
        )
        .output()
        .unwrap();
    node.interrupt();
    let (status, node_out, node_err) = node.wait(Duration::from_secs(60));
    assert!(
        peer.status.success(),
        "ROS peer failed:\n{}\n{}\nnode:\n{node_err}",
        String::from_utf8_lossy(&peer.stdout),
        String::from_utf8_lossy(&peer.stderr)
    );
    assert!(status.success(), "node failed:\n{node_err}");
    let summary = common::live::last_json(&node_out);
    assert_eq!(summary["problems"], json!({}), "{summary}");
    let got: Value = serde_json::from_str(&std::fs::read_to_string(&out_json).unwrap()).unwrap();

    let expected_3d: BTreeMap<u64, Detection3DArray> =
        messages::<Detection3DArray>(&replayed, "/metapose/detections_3d")
            .into_iter()
            .map(|m| (m.header.stamp.to_nanos(), m))
            .collect();

    // Cyclone: PoseFailureArray, every field.
    let failures = got["pose_failures"].as_array().unwrap();
    let received: Vec<u64> = failures.iter().map(stamp_of).collect();
    assert_eq!(received, stamps, "one PoseFailureArray per frame, in order");
    let mut objects = 0;
    let mut changed = 0;
    for (k, m) in failures.iter().enumerate() {
        let mut e = expected[&stamp_of(m)].clone();
        if k >= AFTER {
            changed += change.apply(&mut e);
        }
        let e = &e;
        assert_eq!(m["frame_id"], e.header.frame_id.as_str());
        assert!(f(&m["latency_ms"]) > 0.0);
        let objs = m["objects"].as_array().unwrap();
        assert_eq!(objs.len(), e.objects.len());
        for (o, x) in objs.iter().zip(&e.objects) {
            objects += 1;
            assert_eq!(o["id"], x.id.as_str());
            assert_eq!(o["class_id"], x.class_id.as_str());
            assert_eq!(o["object_id"], x.object_id);
            assert_eq!(o["verdict"], x.verdict);
            assert_eq!(o["status"], x.status.as_str());
            assert_eq!(o["reason"], x.reason.as_str());
            assert_eq!(o["pose_valid"], x.pose_valid);
            assert_eq!(o["keypoints_used"], x.keypoints_used);
            assert_eq!(o["inliers"], x.inliers);
            assert!(
                same(f(&o["failure_probability"]), x.failure_probability),
                "{o} vs {x:?}"
            );
            assert!(same(f(&o["threshold"]), x.threshold));
            assert!(same(f(&o["tau_deg"]), x.tau_deg));
            assert_eq!(o["repaired"], x.repaired);
            for (name, v) in [
                (
                    "translation_failure_probability",
                    x.translation_failure_probability,
                ),
                ("translation_threshold", x.translation_threshold),
                (
                    "original_failure_probability",
                    x.original_failure_probability,
                ),
            ] {
                assert!(same(f(&o[name]), v), "{name}: {o} vs {x:?}");
            }
            let original: Vec<f64> = o["original_pose"]
                .as_array()
                .unwrap()
                .iter()
                .map(f)
                .collect();
            assert!(original
                .iter()
                .zip(pose_vec(&x.original_pose))
                .all(|(a, b)| same(*a, b)));
            let pose: Vec<f64> = o["pose"].as_array().unwrap().iter().map(f).collect();
            assert!(
                pose.iter().zip(pose_vec(&x.pose)).all(|(a, b)| same(*a, b)),
                "{o}"
            );
            let bbox: Vec<f64> = o["bbox"].as_array().unwrap().iter().map(f).collect();
            let eb = [
                x.bbox.center.position.x,
                x.bbox.center.position.y,
                x.bbox.size_x,
                x.bbox.size_y,
            ];
            assert!(bbox.iter().zip(eb).all(|(a, b)| same(*a, b)));
        }
    }
    assert!(objects >= FRAMES, "{objects} objects");
    assert!(changed > 0, "the threshold change flipped a verdict");

    // rclpy's parameter client: the declared value is the trained t*, an out-of-range value is
    // refused with a reason, the new one is in force (the verdicts above) and reads back.
    let params = &got["parameters"];
    assert!(same(f(&params["before"]), change.before), "{params}");
    assert_eq!(params["refused"]["successful"], false, "{params}");
    assert!(params["refused"]["reason"]
        .as_str()
        .unwrap()
        .contains("thresholds."));
    assert_eq!(params["set"]["successful"], true, "{params}");
    assert!(same(f(&params["after"]), change.value), "{params}");
    // rclpy on /rosout: the node's own log line about the change, at INFO (20).
    let logs = got["rosout"].as_array().unwrap();
    assert!(
        logs.iter().any(|l| l["name"] == "metapose"
            && l["level"] == 20
            && l["msg"].as_str().unwrap().contains(&format!(
                "parameter changed parameter=thresholds.{}",
                change.object
            ))),
        "{logs:?}"
    );

    // Cyclone: /tf, one frame per accepted object, at the image's stamp under its frame, the
    // transform = the accepted pose (m, quaternion).
    let mut accepted_frames = 0;
    let tf_by_stamp: BTreeMap<u64, &Value> = got["tf"]
        .as_array()
        .unwrap()
        .iter()
        .map(|m| (stamp_of(&m[0]), m))
        .collect();
    for m in failures {
        let accepted: Vec<(usize, &Value)> = m["objects"]
            .as_array()
            .unwrap()
            .iter()
            .enumerate()
            .filter(|(_, o)| o["verdict"] == PoseFailure::ACCEPTED)
            .collect();
        let Some(tf) = tf_by_stamp.get(&stamp_of(m)) else {
            assert!(
                accepted.is_empty(),
                "no /tf for a frame with accepted objects: {m}"
            );
            continue;
        };
        accepted_frames += 1;
        let tf = tf.as_array().unwrap();
        assert_eq!(tf.len(), accepted.len());
        for (t, (i, o)) in tf.iter().zip(&accepted) {
            assert_eq!(t["parent"], m["frame_id"]);
            assert_eq!(
                t["child"].as_str().unwrap(),
                format!("metapose_{}_{i}", o["class_id"].as_str().unwrap())
            );
            let pose: Vec<f64> = o["pose"].as_array().unwrap().iter().map(f).collect();
            let tr: Vec<f64> = t["transform"].as_array().unwrap().iter().map(f).collect();
            assert!(
                tr.iter().zip(&pose).all(|(a, b)| same(*a, *b)),
                "{t} vs {o}"
            );
        }
    }
    assert!(
        accepted_frames > 0,
        "some frame had accepted objects on /tf"
    );

    // Cyclone: ~/markers, per frame DELETEALL then a label per posed object.
    let markers = got["markers"].as_array().unwrap();
    assert_eq!(markers.len(), FRAMES);
    for (mk, m) in markers.iter().zip(failures) {
        let mk = mk.as_array().unwrap();
        assert_eq!(mk[0]["action"], 3, "DELETEALL first");
        let posed = m["objects"]
            .as_array()
            .unwrap()
            .iter()
            .filter(|o| o["pose_valid"] == true)
            .count();
        let labels = mk.iter().filter(|x| x["type"] == 9).count();
        assert_eq!(labels, posed);
        assert!(mk.iter().all(|x| x["frame_id"] == m["frame_id"]));
    }

    // Cyclone: Detection3DArray.
    let dets3 = got["detections_3d"].as_array().unwrap();
    assert_eq!(dets3.iter().map(stamp_of).collect::<Vec<_>>(), stamps);
    for m in dets3 {
        let e = &expected_3d[&stamp_of(m)];
        let ds = m["detections"].as_array().unwrap();
        assert_eq!(ds.len(), e.detections.len());
        for (a, b) in ds.iter().zip(&e.detections) {
            assert_eq!(a["id"], b.id.as_str());
            assert_eq!(a["class_id"], b.results[0].hypothesis.class_id.as_str());
            assert!(same(f(&a["score"]), b.results[0].hypothesis.score));
            let pose: Vec<f64> = a["pose"].as_array().unwrap().iter().map(f).collect();
            assert!(pose
                .iter()
                .zip(pose_vec(&b.results[0].pose.pose))
                .all(|(x, y)| same(*x, y)));
        }
    }

    // rclpy: the overlay, a JPEG of the image's size with the image's header.
    let overlays = got["overlays"].as_array().unwrap();
    assert_eq!(overlays.iter().map(stamp_of).collect::<Vec<_>>(), stamps);
    for o in overlays {
        assert_eq!(o["format"], "jpeg");
        assert_eq!(o["jpeg_magic"], "ffd8ff");
    }
    let first = image::open(dir.join("overlay.jpg")).unwrap();
    assert_eq!((first.width(), first.height()), (640, 480));
}
