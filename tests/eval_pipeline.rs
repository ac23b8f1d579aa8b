//! `metapose eval` end to end on a small testbed rendered inside the test, with the tiny fixture
//! network (`tests/fixtures/keypoints/`: random weights, so most detections are unscored with a
//! reason, which is what this test checks the plumbing of): one record per
//! detection (scored or with its reason), a report.json of the DESIGN.md schema, and cached
//! records reused on the second run.

mod common;

use std::path::PathBuf;
use std::process::Command;

use serde_json::Value;

/// Runs metapose; returns (stdout, stderr).
fn run_logged(args: &[&str]) -> (String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_metapose"))
        .args(args)
        .current_dir(common::repo())
        .env("RUST_LOG", "metapose=info")
        .output()
        .expect("metapose runs");
    let err = String::from_utf8_lossy(&out.stderr).to_string();
    assert!(out.status.success(), "metapose {args:?} failed:\n{err}");
    (String::from_utf8_lossy(&out.stdout).to_string(), err)
}

fn run(args: &[&str]) -> String {
    run_logged(args).0
}

#[test]
fn eval_scores_every_detection_and_caches_records() {
    let dir: PathBuf = std::env::temp_dir().join(format!("metapose-eval-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let data = dir.join("data");
    let report = dir.join("report");
    run(&[
        "synth",
        "--out",
        data.to_str().unwrap(),
        "--split",
        "test",
        "--scenes",
        "2",
        "--images-per-scene",
        "6",
        "--seed",
        "77",
    ]);
    // A calibration split for the conformal baseline (held apart from the evaluated one); an
    // object needs ≥ 9 instances there for coverage 0.9.
    run(&[
        "synth",
        "--out",
        data.to_str().unwrap(),
        "--split",
        "val",
        "--scenes",
        "3",
        "--images-per-scene",
        "10",
        "--seed",
        "78",
    ]);
    let eval_args = [
        "eval",
        "--dataset",
        data.to_str().unwrap(),
        "--report",
        report.to_str().unwrap(),
        "--folds",
        "2",
        "--seed",
        "1",
        "--model",
        "tests/fixtures/keypoints/tiny.yaml",
    ];
    run(&eval_args);
    let rep: Value =
        serde_json::from_str(&std::fs::read_to_string(report.join("report.json")).unwrap())
            .unwrap();
    let records: Vec<Value> = std::fs::read_to_string(report.join("records.jsonl"))
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    // Every GT instance with a visible box entered the pipeline and left it as one record.
    let mut visible = 0;
    for scene in ["000000", "000001"] {
        let info: Value = serde_json::from_str(
            &std::fs::read_to_string(data.join("test").join(scene).join("scene_gt_info.json"))
                .unwrap(),
        )
        .unwrap();
        for (_, insts) in info.as_object().unwrap() {
            visible += insts
                .as_array()
                .unwrap()
                .iter()
                .filter(|i| {
                    i["bbox_visib"][2].as_i64().unwrap() > 0
                        && i["bbox_visib"][3].as_i64().unwrap() > 0
                })
                .count();
        }
    }
    assert_eq!(records.len(), visible);
    assert_eq!(rep["detections"].as_u64().unwrap() as usize, visible);
    let unscored: u64 = rep["unscored"]
        .as_object()
        .unwrap()
        .values()
        .map(|v| v.as_u64().unwrap())
        .sum();
    assert_eq!(rep["scored"].as_u64().unwrap() + unscored, visible as u64);
    for r in &records {
        assert!(r["status"].is_string());
        if r["status"] == "ok" {
            assert!(r["rot_err_deg"].as_f64().unwrap() >= 0.0);
            assert!(r["keypoints"].as_array().unwrap().len() >= 8);
        }
    }
    assert_eq!(rep["protocol"]["name"], "reverse-k-fold");
    let methods: Vec<&str> = rep["results"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| r["method"].as_str().unwrap())
        .collect();
    assert!(methods.contains(&"metapose") && methods.contains(&"max-confidence"));
    // The conformal baseline: calibrated on the val split, coverage measured on this one, and
    // each posed record carries its pose-spread features.
    let conformal = &rep["conformal"];
    assert!(conformal["calibration"]
        .as_str()
        .unwrap()
        .ends_with("(val)"));
    assert_eq!(conformal["poses"], 50);
    let coverage = conformal["coverage"].as_f64().unwrap();
    assert!((0.0..=1.0).contains(&coverage) && conformal["test_instances"].as_u64().unwrap() > 0);
    let posed: Vec<&Value> = records.iter().filter(|r| r["R"].is_array()).collect();
    let spread: Vec<&Value> = posed
        .iter()
        .filter(|r| r["conformal"].is_object())
        .copied()
        .collect();
    // Objects too rare in the one-scene calibration split get no sets; the others do.
    assert!(posed.is_empty() || !spread.is_empty());
    for r in spread {
        let c = &r["conformal"];
        let (mean, max) = (
            c["mean_deg"].as_f64().unwrap(),
            c["max_deg"].as_f64().unwrap(),
        );
        assert!(
            (0.0..=180.0).contains(&mean) && mean <= max && max <= 180.0,
            "{c}"
        );
    }
    // The risk gate, assessed on the val split: per τ the four targets for `all`, with the
    // fields of the contract, and an achieved risk only where something was accepted.
    if !posed.is_empty() {
        let gate = rep["risk_gate"].as_array().expect("a risk_gate list");
        let all: Vec<f64> = gate
            .iter()
            .filter(|g| g["object"] == "all" && g["tau_deg"] == 5.0)
            .map(|g| g["target"].as_f64().unwrap())
            .collect();
        assert_eq!(all, [0.01, 0.02, 0.05, 0.1]);
        for g in gate {
            for key in [
                "object",
                "target",
                "confidence",
                "achieved",
                "coverage",
                "accepted",
                "calibration_n",
            ] {
                assert!(g.get(key).is_some(), "{key} missing in {g}");
            }
            assert_eq!(g["confidence"], 0.95);
            assert_eq!(g["achieved"].is_null(), g["accepted"] == 0, "{g}");
        }
    }
    // Repair of flagged poses: per τ, counts that add up.
    if !posed.is_empty() {
        let repair = rep["repair"].as_array().expect("a repair list");
        assert_eq!(repair.len(), 2);
        for r in repair {
            let n = |k: &str| r[k].as_u64().unwrap();
            assert_eq!(r["object"], "all");
            assert!(
                n("replaced") <= n("flagged") && n("flagged") <= n("posed"),
                "{r}"
            );
            assert!(n("repaired") + n("harmed") <= n("replaced"), "{r}");
            let (before, after) = (
                r["eps_before"].as_f64().unwrap(),
                r["eps_after"].as_f64().unwrap(),
            );
            let change = (n("harmed") as f64 - n("repaired") as f64) / n("posed").max(1) as f64;
            assert!((after - before - change).abs() < 1e-9, "{r}");
            assert!(r["ms_per_flagged"].as_f64().unwrap() >= 0.0);
        }
    }
    // Translation failures beside rotation: both label sets, with the diameter share that
    // defines them and no rotation threshold.
    if !posed.is_empty() {
        let rows: Vec<&Value> = rep["results"]
            .as_array()
            .unwrap()
            .iter()
            .filter(|r| r["method"] == "metapose-translation" && r["object"] == "all")
            .collect();
        let labels: Vec<&str> = rows.iter().map(|r| r["labels"].as_str().unwrap()).collect();
        assert_eq!(labels, ["translation", "add"]);
        for r in rows {
            assert!(
                r["tau_deg"].is_null() && r["share_of_diameter"] == 0.1,
                "{r}"
            );
            let rate = r["failure_rate"].as_f64().unwrap();
            assert!((0.0..=1.0).contains(&rate), "{r}");
        }
    }
    // Runtime per image for every method the records have timings of.
    if !posed.is_empty() {
        let rt: Vec<&str> = rep["runtime"]["methods"]
            .as_array()
            .unwrap()
            .iter()
            .map(|m| m["method"].as_str().unwrap())
            .collect();
        assert!(
            rt.contains(&"metapose") && rt.contains(&"max-confidence"),
            "{rt:?}"
        );
    }
    // Second run reuses the records: a logged cache hit, the cache key left untouched (a miss
    // rewrites it), and the same report.
    let modified = |name: &str| {
        std::fs::metadata(report.join(name))
            .unwrap()
            .modified()
            .unwrap()
    };
    let before = modified("cache/records.key.json");
    let t0 = std::time::Instant::now();
    let (_, log) = run_logged(&eval_args);
    assert!(log.contains("records cache hit"), "{log}");
    assert!(!log.contains("records cache miss"), "{log}");
    assert_eq!(modified("cache/records.key.json"), before);
    let again: Value =
        serde_json::from_str(&std::fs::read_to_string(report.join("report.json")).unwrap())
            .unwrap();
    assert_eq!(again["results"], rep["results"]);
    println!("cached re-run took {:?}", t0.elapsed());
    std::fs::remove_dir_all(&dir).unwrap();
}
