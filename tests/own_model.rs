//! A user's own network end to end, as docs/own-model.md walks it, with the second network
//! fixture (tests/fixtures/second_model: 96×96 crops on input "image", 6 keypoints per object on
//! output "keypoint_heatmaps"): `metapose card write` and `card check` (and their refusals),
//! `eval` on a split of its objects, `train-detectors` on those records, and the node with
//! those detectors fed a bag of the split by `bag play`, answering exactly as `replay` does.

mod common;

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::OnceLock;

use common::live::{drive, messages, LOSSLESS};
use metapose::ros::msgs::metapose_msgs::PoseFailureArray;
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

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

struct Setup {
    dir: PathBuf,
    card: PathBuf,
    data: PathBuf,
    detectors: PathBuf,
}

/// The card written for the second network, a small testbed, and detectors trained on it.
fn setup() -> &'static Setup {
    static S: OnceLock<Setup> = OnceLock::new();
    S.get_or_init(|| {
        let dir = std::env::temp_dir().join(format!("metapose-own-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let fixture = common::repo().join("tests/fixtures/second_model");
        std::fs::copy(fixture.join("second.onnx"), dir.join("second.onnx")).unwrap();
        let card = dir.join("second.yaml");
        let checked = ok(&[
            "card",
            "write",
            "--onnx",
            s(&dir.join("second.onnx")),
            "--objects",
            s(&fixture.join("objects.yaml")),
            "--models-info",
            "models/models_info.json",
            "--architecture",
            "second network fixture",
        ]);
        let summary: Value = serde_json::from_str(checked.trim()).unwrap();
        assert_eq!(summary["inference"], "ok");
        let data = dir.join("data");
        ok(&[
            "synth",
            "--out",
            s(&data),
            "--split",
            "val",
            "--scenes",
            "2",
            "--images-per-scene",
            "5",
            "--seed",
            "77",
        ]);
        let report = dir.join("rep-val");
        ok(&[
            "eval",
            "--dataset",
            s(&data),
            "--split",
            "val",
            "--model",
            s(&card),
            "--report",
            s(&report),
            "--calibration-split",
            "none",
            "--folds",
            "2",
        ]);
        let detectors = dir.join("detectors");
        ok(&[
            "train-detectors",
            "--records",
            s(&report.join("records.jsonl")),
            "--model",
            s(&card),
            "--models-info",
            "models/models_info.json",
            "--out",
            s(&detectors),
        ]);
        Setup {
            dir,
            card,
            data,
            detectors,
        }
    })
}

#[test]
fn card_write_describes_the_graph_and_check_refuses_what_does_not_match_it() {
    let st = setup();
    let out = ok(&["card", "check", s(&st.card)]);
    let summary: Value = serde_json::from_str(out.trim()).unwrap();
    assert_eq!(
        summary["input"],
        serde_json::json!(["image", 3, 96, 96]),
        "{summary}"
    );
    assert_eq!(
        summary["output"],
        serde_json::json!(["keypoint_heatmaps", 48, 32, 32])
    );
    let objects = summary["objects"].as_array().unwrap();
    assert_eq!(objects.len(), 8);
    assert!(objects
        .iter()
        .all(|o| o["keypoints"] == 6 && o["extent"] == true));

    // A card whose shapes are not the graph's is refused, naming both.
    let text = std::fs::read_to_string(&st.card).unwrap();
    let bad = st.dir.join("bad.yaml");
    std::fs::write(&bad, text.replace("height: 96", "height: 128")).unwrap();
    let run = metapose(&["card", "check", s(&bad)]);
    let err = String::from_utf8_lossy(&run.stderr);
    assert!(
        !run.status.success() && err.contains("input shape"),
        "{err}"
    );
    // A card of another network (its SHA-256) is refused.
    let sha = summary["onnx_sha256"].as_str().unwrap();
    std::fs::write(&bad, text.replace(sha, &"0".repeat(64))).unwrap();
    let run = metapose(&["card", "check", s(&bad)]);
    let err = String::from_utf8_lossy(&run.stderr);
    assert!(
        !run.status.success() && err.contains("onnx_sha256"),
        "{err}"
    );
    // An objects file whose keypoints are not the graph's channels is refused at write.
    let objects_file = common::repo().join("tests/fixtures/second_model/objects.yaml");
    let objects = std::fs::read_to_string(objects_file).unwrap();
    let fewer = st.dir.join("objects-fewer.yaml");
    let cut = objects.find("- id: 2").unwrap();
    std::fs::write(&fewer, &objects[..cut]).unwrap();
    let run = metapose(&[
        "card",
        "write",
        "--onnx",
        s(&st.dir.join("second.onnx")),
        "--objects",
        s(&fewer),
        "--out",
        s(&st.dir.join("fewer.yaml")),
    ]);
    let err = String::from_utf8_lossy(&run.stderr);
    assert!(
        !run.status.success() && err.contains("6 keypoints but output keypoint_heatmaps has 48"),
        "{err}"
    );
}

#[test]
fn eval_reports_on_the_second_network_and_detectors_train_on_its_records() {
    let st = setup();
    let report = st.dir.join("rep-val");
    let rep: Value =
        serde_json::from_str(&std::fs::read_to_string(report.join("report.json")).unwrap())
            .unwrap();
    assert!(
        rep["detections"].as_u64().unwrap() > 20,
        "{}",
        rep["detections"]
    );
    let methods: Vec<&str> = rep["results"]
        .as_array()
        .unwrap()
        .iter()
        .filter_map(|r| r["method"].as_str())
        .collect();
    assert!(methods.contains(&"metapose"), "{methods:?}");
    // Every record carries the second network's six keypoints.
    let records = std::fs::read_to_string(report.join("records.jsonl")).unwrap();
    for line in records.lines() {
        let r: Value = serde_json::from_str(line).unwrap();
        assert_eq!(r["keypoints"].as_array().unwrap().len(), 6, "{r}");
    }
    // Detector files were trained from them, for the card's objects.
    let trained: Vec<String> = std::fs::read_dir(&st.detectors)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert!(!trained.is_empty());
    assert!(trained.iter().all(|f| f.ends_with(".yaml")), "{trained:?}");
}

#[test]
fn the_node_runs_the_second_network_and_answers_like_replay() {
    let st = setup();
    let bag = st.dir.join("val.mcap");
    ok(&[
        "bag",
        "from-bop",
        "--dataset",
        s(&st.data),
        "--split",
        "val",
        "--out",
        s(&bag),
        "--compressed",
    ]);
    let model = format!("model:={}", s(&st.card));
    let detectors = format!("detectors:={}", s(&st.detectors));
    let (summary, recorded) = drive(
        &st.dir,
        &bag,
        &[
            "-p",
            "image_transport:=compressed",
            "-p",
            LOSSLESS,
            "-p",
            &model,
            "-p",
            &detectors,
        ],
        "0.5",
    );
    assert_eq!(summary["frames_scored"], 10, "{summary}");
    assert_eq!(summary["problems"], serde_json::json!({}), "{summary}");
    let replayed = st.dir.join("replayed.mcap");
    ok(&[
        "replay",
        s(&bag),
        "--out",
        s(&replayed),
        "--no-overlays",
        "--model",
        s(&st.card),
        "--detectors",
        s(&st.detectors),
    ]);
    let mut live = messages::<PoseFailureArray>(&recorded, "/metapose/pose_failures");
    let offline = messages::<PoseFailureArray>(&replayed, "/metapose/pose_failures");
    assert_eq!(live.len(), 10);
    let mut scored = 0;
    for (l, o) in live.iter_mut().zip(&offline) {
        l.latency_ms = 0.0;
        scored += l.objects.iter().filter(|x| x.status == "ok").count();
        assert_eq!(format!("{l:?}"), format!("{o:?}"));
    }
    assert!(scored > 0, "the second network's poses were scored");
}
