//! Self-consistency across time end to end, with the real binary and the shipped network: a
//! camera sequence rendered here (`synth --sequence`), `metapose eval` tracking it in the world
//! frame (camera poses from `scene_camera.json`), `train-detectors` writing the tracking
//! geometry, and `replay` of the sequence's bag with `fixed_frame: world` (camera poses on the
//! bag's `/tf`) tracking it exactly as the evaluation did; the node fed that bag by `bag play`,
//! `/tf` included, answers as the replay does.
#![cfg(all(feature = "render", feature = "onnx"))]

mod common;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use metapose::eval::records::{read_records, Record};
use metapose::ros::msgs::metapose_msgs::PoseFailureArray;
use serde_json::Value;

struct Setup {
    dir: PathBuf,
    report: Value,
    records: Vec<Record>,
    detectors: PathBuf,
    bag: PathBuf,
    params: PathBuf,
}

fn p(p: &Path) -> String {
    p.to_str().unwrap().to_string()
}

/// One scene of 12 consecutive frames, evaluated with exact boxes, its detectors and its bag.
fn setup() -> &'static Setup {
    static S: OnceLock<Setup> = OnceLock::new();
    S.get_or_init(|| {
        let dir = std::env::temp_dir().join(format!("metapose-temporal-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let data = dir.join("data");
        common::metapose(
            &[
                "synth", "--out", &p(&data), "--split", "seq", "--scenes", "1",
                "--images-per-scene", "12", "--sequence", "--seed", "21", "--models", "models",
            ],
            b"",
        );
        let rep = dir.join("report");
        common::metapose(
            &[
                "eval", "--dataset", &p(&data), "--split", "seq", "--report", &p(&rep),
                "--calibration-split", "none", "--folds", "2", "--no-risk-gate",
                "--box-centre-noise", "0", "--box-scale-noise", "0",
            ],
            b"",
        );
        let report: Value =
            serde_json::from_str(&std::fs::read_to_string(rep.join("report.json")).unwrap())
                .unwrap();
        let records = read_records(&rep.join("records.jsonl")).unwrap();
        let detectors = dir.join("detectors");
        common::metapose(
            &[
                "train-detectors", "--records", &p(&rep.join("records.jsonl")), "--models-info",
                &p(&data.join("models/models_info.json")), "--out", &p(&detectors), "--tau", "5",
            ],
            b"",
        );
        let bag = dir.join("seq.mcap");
        common::metapose(
            &[
                "bag", "from-bop", "--dataset", &p(&data), "--split", "seq", "--out", &p(&bag),
                "--box-centre-noise", "0", "--box-scale-noise", "0",
            ],
            b"",
        );
        let params = dir.join("params.yaml");
        std::fs::write(
            &params,
            format!(
                "metapose:\n  ros__parameters:\n    fixed_frame: world\n    tau_deg: 5.0\n    detectors: {}\n",
                detectors.display()
            ),
        )
        .unwrap();
        Setup {
            dir,
            report,
            records,
            detectors,
            bag,
            params,
        }
    })
}

#[test]
fn eval_tracks_the_sequence_in_the_world_frame() {
    let s = setup();
    let t = &s.report["temporal"];
    assert_eq!(t["frames"], 12, "{t}");
    assert_eq!(t["tf_missing"], 0, "{t}");
    let posed: Vec<&Record> = s.records.iter().filter(|r| r.has_pose()).collect();
    assert!(
        posed.len() >= 40,
        "most of the 6 objects × 12 frames are posed"
    );
    // Every posed detection was tracked; each object's first frame starts its track.
    assert!(posed.iter().all(|r| r.temporal.is_some()));
    let objects: std::collections::BTreeSet<u32> = posed.iter().map(|r| r.obj_id).collect();
    let tracks = t["tracks"].as_u64().unwrap() as usize;
    assert!(
        tracks >= objects.len(),
        "{tracks} tracks for {} objects",
        objects.len()
    );
    for r in &posed {
        let f = r.temporal.unwrap();
        assert_eq!(f.consensus_deg.is_finite(), f.history > 0, "{f:?}");
        assert_eq!(r.consensus_err_deg.is_some(), f.history > 0);
    }
    // The report has metapose-temporal rows, and the consensus block.
    let rows = s.report["results"].as_array().unwrap();
    assert!(rows.iter().any(|r| r["method"] == "metapose-temporal"));
    assert!(t["eps_consensus"].as_f64().unwrap() >= 0.0);
    // train-detectors wrote each object's tracking geometry.
    let file = metapose::detector::DetectorFile::load(&s.detectors.join("cat.yaml")).unwrap();
    let geometry = file.temporal.expect("tracking geometry");
    assert!(geometry.diameter_mm > 50.0);
}

#[test]
fn replay_with_fixed_frame_tracks_the_bag_as_eval_tracked_the_split() {
    let s = setup();
    let out = s.dir.join("replayed.mcap");
    let records = s.dir.join("replayed.jsonl");
    let stdout = common::metapose(
        &[
            "replay",
            &p(&s.bag),
            "--out",
            &p(&out),
            "--params-file",
            &p(&s.params),
            "--records",
            &p(&records),
            "--no-overlays",
        ],
        b"",
    );
    let summary = common::live::last_json(&stdout);
    assert_eq!(
        summary["tracks"], s.report["temporal"]["tracks"],
        "{summary}"
    );
    assert!(summary.get("tracking_tf_missing").is_none(), "{summary}");
    // Record for record (by image and object): the same track features as the evaluation's.
    let replayed = read_records(&records).unwrap();
    let key = |r: &Record| (r.im_id, r.obj_id, r.inst);
    let eval: BTreeMap<_, &Record> = s.records.iter().map(|r| (key(r), r)).collect();
    let mut compared = 0;
    for r in replayed.iter().filter(|r| r.has_pose()) {
        let e = eval[&key(r)];
        assert_eq!(r.r, e.r, "same pose in replay and eval");
        let (a, b) = (r.temporal.unwrap(), e.temporal.unwrap());
        assert_eq!((a.track_id, a.history), (b.track_id, b.history));
        for (x, y) in [
            (a.consensus_deg, b.consensus_deg),
            (a.consensus_mm, b.consensus_mm),
            (a.previous_deg, b.previous_deg),
        ] {
            assert!(
                x.is_nan() && y.is_nan() || (x - y).abs() < 1e-6,
                "{a:?} vs {b:?}"
            );
        }
        assert_eq!(a.agreement, b.agreement);
        compared += 1;
    }
    assert!(compared >= 40);
    // ~/pose_failures carries the track and its consensus.
    let failures: Vec<PoseFailureArray> = common::live::messages(&out, "/metapose/pose_failures");
    let tracked: Vec<_> = failures
        .iter()
        .flat_map(|m| &m.objects)
        .filter(|o| o.track_id > 0)
        .collect();
    assert_eq!(tracked.len(), compared);
    assert!(tracked
        .iter()
        .any(|o| o.consensus_valid && o.consensus_rotation_deg.is_finite()));
}

/// The node fed the sequence bag by `bag play`, `/tf` included, with `fixed_frame: world`
/// answers exactly as `replay` does: tracks, consensus, verdicts.
#[cfg(feature = "ros2")]
#[test]
fn node_with_fixed_frame_fed_a_sequence_bag_answers_like_replay() {
    use common::live::{drive_topics, messages, LOSSLESS, PLAYED};
    let s = setup();
    let dir = s.dir.join("node");
    std::fs::create_dir_all(&dir).unwrap();
    let detectors = format!("detectors:={}", s.detectors.display());
    let (summary, recorded) = drive_topics(
        &dir,
        &s.bag,
        &[
            "-p",
            LOSSLESS,
            "-p",
            "fixed_frame:=world",
            "-p",
            "tau_deg:=5.0",
            "-p",
            &detectors,
        ],
        "0.25",
        &format!("{PLAYED},/tf"),
    );
    assert_eq!(summary["frames_scored"], 12, "{summary}");
    assert_eq!(summary["problems"], serde_json::json!({}), "{summary}");
    let replayed = dir.join("replayed.mcap");
    common::metapose(
        &[
            "replay",
            &p(&s.bag),
            "--out",
            &p(&replayed),
            "--params-file",
            &p(&s.params),
            "--no-overlays",
        ],
        b"",
    );
    let topic = "/metapose/pose_failures";
    let live: Vec<PoseFailureArray> = messages(&recorded, topic);
    let offline: Vec<PoseFailureArray> = messages(&replayed, topic);
    assert_eq!(live.len(), 12);
    let mut tracked = 0;
    for (l, o) in live.iter().zip(&offline) {
        let mut l = l.clone();
        l.latency_ms = 0.0;
        tracked += l.objects.iter().filter(|x| x.track_id > 0).count();
        assert_eq!(
            format!("{l:?}"),
            format!("{o:?}"),
            "frame {:?}",
            l.header.stamp
        );
    }
    assert!(tracked >= 40, "{tracked} tracked objects");
}

/// Replays the sequence bag with the shipped detectors (their temporal detectors and tracking
/// geometry), tracking in `world`, with or without the stability gate; returns the results
/// bag's `~/pose_failures` and `~/reestimate`.
fn replay_shipped(
    name: &str,
    stability: bool,
) -> (
    Vec<PoseFailureArray>,
    Vec<metapose::ros::msgs::metapose_msgs::ReestimationRequest>,
) {
    let s = setup();
    let params = s.dir.join(format!("{name}.yaml"));
    std::fs::write(
        &params,
        format!(
            "metapose:\n  ros__parameters:\n    fixed_frame: world\n    tau_deg: 5.0\n    stability_gate: {stability}\n    reestimate_cooldown_s: 0.0\n"
        ),
    )
    .unwrap();
    let out = s.dir.join(format!("{name}.mcap"));
    common::metapose(
        &[
            "replay",
            &p(&s.bag),
            "--out",
            &p(&out),
            "--params-file",
            &p(&params),
            "--no-overlays",
        ],
        b"",
    );
    (
        common::live::messages(&out, "/metapose/pose_failures"),
        common::live::messages(&out, "/metapose/reestimate"),
    )
}

#[test]
fn the_stability_gate_only_holds_back_poses_the_detector_accepted() {
    use metapose::ros::msgs::metapose_msgs::PoseFailure;
    let (open, _) = replay_shipped("open", false);
    let (gated, requests) = replay_shipped("gated", true);
    assert_eq!(open.len(), 12);
    let (mut held, mut accepted, mut temporal) = (0, 0, 0);
    for (o, g) in open.iter().zip(&gated) {
        for (a, b) in o.objects.iter().zip(&g.objects) {
            // Same detector, same probabilities: only the verdict of held poses differs.
            assert_eq!(
                a.failure_probability.to_bits(),
                b.failure_probability.to_bits()
            );
            temporal += usize::from(a.temporal_detector);
            if b.held_by_stability_gate {
                held += 1;
                assert_eq!(
                    (a.verdict, b.verdict),
                    (PoseFailure::ACCEPTED, PoseFailure::REJECTED)
                );
                assert!(requests
                    .iter()
                    .any(|r| r.header == g.header && r.id == b.id && r.reason == "unstable_track"));
            } else {
                assert_eq!(a.verdict, b.verdict, "{a:?}");
            }
            accepted += usize::from(b.verdict == PoseFailure::ACCEPTED);
        }
    }
    // A track's first accepted frames cannot have 3 accepted of the last 5: they are held.
    assert!(held > 0, "nothing held");
    assert!(temporal > 0, "the shipped temporal detectors decided");
    eprintln!("held {held}, accepted with the gate {accepted}, temporal verdicts {temporal}");
}
