//! Bags end to end with the real binary: `metapose bag from-bop` on a testbed rendered here,
//! `metapose replay` of it (results bag + report), a truncated copy, and interop with PyPI's
//! `rosbags` and `mcap-ros2-support` (tests/interop/bag_peer.py): a bag written by rosbags
//! replays to the same results as metapose's own, and the results bag reads back in both.
//!
//! The network is the tiny random-weight fixture, so most detections are unscored with a
//! reason: what is checked here is the plumbing, every detection accounted for.

mod common;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::OnceLock;

use metapose::bag::BagReader;
use metapose::ros::msgs::metapose_msgs::PoseFailureArray;
use metapose::ros::msgs::vision_msgs::Detection2DArray;
use serde_json::Value;

fn metapose(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_metapose"))
        .args(args)
        .current_dir(common::repo())
        .output()
        .expect("metapose runs")
}

fn ok(args: &[&str]) -> String {
    let out = metapose(args);
    assert!(
        out.status.success(),
        "metapose {args:?} failed:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).to_string()
}

struct Setup {
    dir: PathBuf,
    data: PathBuf,
    bag: PathBuf,
}

/// One testbed and one bag of it (exact boxes), shared by the tests of this file.
fn setup() -> &'static Setup {
    static S: OnceLock<Setup> = OnceLock::new();
    S.get_or_init(|| {
        let dir = std::env::temp_dir().join(format!("metapose-bag-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let data = dir.join("data");
        ok(&[
            "synth", "--out", data.to_str().unwrap(), "--split", "test", "--scenes", "2",
            "--images-per-scene", "3", "--seed", "91",
        ]);
        let bag = dir.join("own.mcap");
        ok(&[
            "bag", "from-bop", "--dataset", data.to_str().unwrap(), "--out",
            bag.to_str().unwrap(), "--box-centre-noise", "0", "--box-scale-noise", "0",
        ]);
        Setup { dir, data, bag }
    })
}

fn replay(bag: &Path, out: &Path, report: Option<&Path>) -> Output {
    let s = setup();
    let mut args = vec![
        "replay".to_string(),
        bag.display().to_string(),
        "--out".into(),
        out.display().to_string(),
        "--dataset".into(),
        s.data.display().to_string(),
        "--model".into(),
        "tests/fixtures/keypoints/tiny.yaml".into(),
        "--folds".into(),
        "2".into(),
    ];
    if let Some(r) = report {
        args.push("--report".into());
        args.push(r.display().to_string());
    }
    let refs: Vec<&str> = args.iter().map(String::as_str).collect();
    metapose(&refs)
}

fn failures(bag: &Path) -> Vec<PoseFailureArray> {
    BagReader::open(bag)
        .unwrap()
        .map(|m| m.unwrap())
        .filter(|m| &*m.topic == "/metapose/pose_failures")
        .map(|m| m.decode::<PoseFailureArray>().unwrap())
        .collect()
}

fn detections_in(bag: &Path) -> Vec<Detection2DArray> {
    BagReader::open(bag)
        .unwrap()
        .map(|m| m.unwrap())
        .filter(|m| &*m.topic == "/detections")
        .map(|m| m.decode::<Detection2DArray>().unwrap())
        .collect()
}

#[test]
fn replay_gives_one_result_per_detection_and_the_eval_report() {
    let s = setup();
    let out = s.dir.join("results.mcap");
    let report = s.dir.join("report");
    let run = replay(&s.bag, &out, Some(&report));
    assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
    let inputs = detections_in(&s.bag);
    assert_eq!(inputs.len(), 6, "one detection array per image");
    let results = failures(&out);
    assert_eq!(results.len(), inputs.len(), "one PoseFailureArray per frame");
    for (i, r) in inputs.iter().zip(&results) {
        assert_eq!(i.header, r.header, "outputs copy the image header");
        let ids: Vec<&str> = i.detections.iter().map(|d| d.id.as_str()).collect();
        let out_ids: Vec<&str> = r.objects.iter().map(|o| o.id.as_str()).collect();
        assert_eq!(ids, out_ids, "every detection, in input order");
        for o in &r.objects {
            assert!(!o.status.is_empty());
        }
    }
    let rep: Value =
        serde_json::from_str(&std::fs::read_to_string(report.join("report.json")).unwrap())
            .unwrap();
    let n: usize = inputs.iter().map(|d| d.detections.len()).sum();
    assert_eq!(rep["detections"].as_u64().unwrap() as usize, n);
    let records = std::fs::read_to_string(report.join("records.jsonl")).unwrap();
    assert_eq!(records.lines().count(), n, "one record per detection");
    // The overlays are there and decode.
    let overlays: Vec<_> = BagReader::open(&out)
        .unwrap()
        .map(|m| m.unwrap())
        .filter(|m| &*m.topic == "/metapose/overlay/compressed")
        .collect();
    assert_eq!(overlays.len(), inputs.len());
}

#[test]
fn a_truncated_bag_keeps_every_result_before_the_cut_and_fails_clearly() {
    let s = setup();
    let bytes = std::fs::read(&s.bag).unwrap();
    let cut = s.dir.join("cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() * 6 / 10]).unwrap();
    let out = s.dir.join("cut-results.mcap");
    let run = replay(&cut, &out, None);
    assert!(!run.status.success(), "a damaged bag must exit non-zero");
    let err = String::from_utf8_lossy(&run.stderr);
    assert!(err.contains("damaged"), "{err}");
    assert!(err.contains("frames before it"), "{err}");
    let kept = failures(&out);
    assert!(!kept.is_empty() && kept.len() < 6, "kept {} frames", kept.len());
    let summary: Value = serde_json::from_str(String::from_utf8_lossy(&run.stdout).trim()).unwrap();
    assert!(summary["damage"].as_str().unwrap().contains("after"));
}

#[test]
fn rosbags_bag_replays_like_our_own_and_results_read_back_in_both_peers() {
    let s = setup();
    let peer_dir = s.dir.join("rosbags-bag");
    let _ = std::fs::remove_dir_all(&peer_dir);
    common::python_peer(
        "bag_peer.py",
        &["write", "--dataset", s.data.to_str().unwrap(), "--out", peer_dir.to_str().unwrap()],
        b"",
    );
    let peer_bag = std::fs::read_dir(&peer_dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .find(|p| p.extension().is_some_and(|e| e == "mcap"))
        .expect("rosbags wrote an .mcap file");
    let ours = s.dir.join("ours-results.mcap");
    let theirs = s.dir.join("theirs-results.mcap");
    for (input, out) in [(&s.bag, &ours), (&peer_bag, &theirs)] {
        let run = replay(input, out, None);
        assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
    }
    let (a, b) = (failures(&ours), failures(&theirs));
    assert_eq!(a.len(), 6);
    assert_eq!(format!("{a:?}"), format!("{b:?}"), "same frames, same results");

    let read = common::python_peer("bag_peer.py", &["read", "--bag", ours.to_str().unwrap()], b"");
    let v: Value = serde_json::from_str(&read).unwrap();
    let mut counts: BTreeMap<String, u64> = BTreeMap::new();
    for m in BagReader::open(&ours).unwrap() {
        *counts.entry(m.unwrap().topic.to_string()).or_default() += 1;
    }
    for peer in ["rosbags", "mcap_ros2"] {
        let topics = v[peer].as_object().unwrap();
        for (topic, n) in &counts {
            assert_eq!(topics[topic]["count"].as_u64(), Some(*n), "{peer} {topic}");
        }
        let fa = &topics["/metapose/pose_failures"];
        assert_eq!(fa["type"], "metapose_msgs/msg/PoseFailureArray");
        for (ours, theirs) in a.iter().zip(fa["failures"].as_array().unwrap()) {
            assert_eq!(theirs["stamp"].as_u64(), Some(ours.header.stamp.to_nanos()));
            for (o, t) in ours.objects.iter().zip(theirs["objects"].as_array().unwrap()) {
                assert_eq!(t["id"], o.id.as_str(), "{peer}");
                assert_eq!(t["verdict"].as_u64(), Some(u64::from(o.verdict)), "{peer}");
                assert_eq!(t["status"], o.status.as_str(), "{peer}");
                assert_eq!(t["z"].as_f64(), Some(o.pose.position.z), "{peer}");
                match t["p"].as_f64() {
                    Some(p) => assert_eq!(p, o.failure_probability),
                    None => assert!(o.failure_probability.is_nan()),
                }
            }
        }
    }
    assert_eq!(
        v["rosbags"]["/metapose/overlay/compressed"]["decoded_jpegs"].as_u64(),
        Some(6),
        "overlays decode in OpenCV"
    );
}
