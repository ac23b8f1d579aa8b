//! A fleet's bags on a local Ray (launch-free-scripts/fleet.sh, 2 workers): three bags of
//! different scenes, one truncated, give the same merged report.json as one `metapose replay
//! --records` per bag followed by `metapose eval --records`, byte for byte; the truncated bag
//! is reported as damaged and its records before the damage are in the merged records.

mod common;

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use serde_json::Value;

fn run(cmd: &mut Command) -> Output {
    let out = cmd.current_dir(common::repo()).output().expect("runs");
    assert!(
        out.status.success(),
        "{cmd:?} failed:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

fn metapose(args: &[&str]) -> Output {
    run(Command::new(env!("CARGO_BIN_EXE_metapose")).args(args))
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// Three bags from-bop, one scene each; the third cut in the middle.
fn bags(dir: &Path) -> (PathBuf, Vec<PathBuf>) {
    let data = dir.join("data");
    metapose(&[
        "synth",
        "--out",
        s(&data),
        "--split",
        "test",
        "--scenes",
        "3",
        "--images-per-scene",
        "3",
        "--seed",
        "91",
    ]);
    let bags = dir.join("bags");
    std::fs::create_dir_all(&bags).unwrap();
    let mut out = Vec::new();
    for scene in 0..3 {
        let bag = bags.join(format!("scene{scene}.mcap"));
        metapose(&[
            "bag",
            "from-bop",
            "--dataset",
            s(&data),
            "--out",
            s(&bag),
            "--scenes",
            &scene.to_string(),
        ]);
        out.push(bag);
    }
    let bytes = std::fs::read(&out[2]).unwrap();
    let cut = bags.join("scene2-cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() * 2 / 3]).unwrap();
    std::fs::remove_file(&out[2]).unwrap();
    out[2] = cut;
    (data, out)
}

#[test]
fn ray_fleet_report_equals_the_sequential_one_and_reports_the_damaged_bag() {
    let dir = std::env::temp_dir().join(format!("metapose-fleet-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let (data, bags) = bags(&dir);

    // Sequential: one replay per bag, then one merged eval.
    let seq = dir.join("seq");
    std::fs::create_dir_all(&seq).unwrap();
    let mut files = Vec::new();
    for bag in &bags {
        let name = bag.file_stem().unwrap().to_str().unwrap();
        let records = seq.join(format!("{name}.jsonl"));
        let out = Command::new(env!("CARGO_BIN_EXE_metapose"))
            .args([
                "replay",
                s(bag),
                "--out",
                s(&seq.join(format!("{name}-results.mcap"))),
                "--records",
                s(&records),
                "--dataset",
                s(&data),
                "--no-overlays",
                "--threads",
                "1",
            ])
            .current_dir(common::repo())
            .output()
            .unwrap();
        assert_eq!(out.status.success(), !name.ends_with("cut"), "{name}");
        files.push(records);
    }
    let sequential = dir.join("sequential");
    let mut args = vec!["eval", "--records"];
    args.extend(files.iter().rev().map(|f| s(f)));
    args.extend(["--report", s(&sequential), "--folds", "2"]);
    metapose(&args);

    // The same bags on a local Ray with 2 workers (the folder of bags as input).
    let fleet = dir.join("fleet");
    let out = run(
        Command::new(common::repo().join("launch-free-scripts/fleet.sh")).args([
            s(&dir.join("bags")),
            "--report",
            s(&fleet),
            "--workers",
            "2",
            "--threads",
            "1",
            "--metapose",
            env!("CARGO_BIN_EXE_metapose"),
            "--folds",
            "2",
            "--",
            "--dataset",
            s(&data),
        ]),
    );
    let summary: Value = serde_json::from_str(
        String::from_utf8_lossy(&out.stdout)
            .trim()
            .lines()
            .last()
            .unwrap(),
    )
    .unwrap();
    assert_eq!(
        (&summary["bags"], &summary["ok"], &summary["damaged"]),
        (&Value::from(3), &Value::from(2), &Value::from(1)),
        "{summary}"
    );

    let a = std::fs::read(sequential.join("report.json")).unwrap();
    let b = std::fs::read(fleet.join("report.json")).unwrap();
    assert!(
        a == b,
        "the Ray run's report.json differs from the sequential run's"
    );

    let entries: Vec<Value> =
        serde_json::from_str(&std::fs::read_to_string(fleet.join("bags.json")).unwrap()).unwrap();
    assert_eq!(entries.len(), 3);
    let cut = entries
        .iter()
        .find(|e| e["path"].as_str().unwrap().ends_with("scene2-cut.mcap"))
        .unwrap();
    assert_eq!(cut["status"], "damaged", "{cut}");
    assert!(cut["error"].as_str().unwrap().contains("damaged"), "{cut}");
    assert!(cut["frames"].as_u64().unwrap() >= 1, "{cut}");
    for e in entries.iter().filter(|e| e != &cut) {
        assert_eq!(
            (e["status"].as_str(), e["frames"].as_u64()),
            (Some("ok"), Some(3))
        );
    }
    // The damaged bag's records before the damage are in the merged records.
    let merged = std::fs::read_to_string(fleet.join("records.jsonl")).unwrap();
    let from_cut = merged
        .lines()
        .filter(|l| l.contains("\"bag\":\"scene2-cut.mcap\""))
        .count();
    assert_eq!(from_cut as u64, cut["detections"].as_u64().unwrap());
    assert!(from_cut > 0);
    std::fs::remove_dir_all(&dir).unwrap();
}
