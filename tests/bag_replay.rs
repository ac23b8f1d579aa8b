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
            "synth",
            "--out",
            data.to_str().unwrap(),
            "--split",
            "test",
            "--scenes",
            "2",
            "--images-per-scene",
            "3",
            "--seed",
            "91",
        ]);
        let bag = dir.join("own.mcap");
        ok(&[
            "bag",
            "from-bop",
            "--dataset",
            data.to_str().unwrap(),
            "--out",
            bag.to_str().unwrap(),
            "--box-centre-noise",
            "0",
            "--box-scale-noise",
            "0",
        ]);
        Setup { dir, data, bag }
    })
}

fn replay(bag: &Path, out: &Path, report: Option<&Path>) -> Output {
    replay_with(bag, out, report, &[])
}

fn replay_with(bag: &Path, out: &Path, report: Option<&Path>, extra: &[&str]) -> Output {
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
    args.extend(extra.iter().map(|a| a.to_string()));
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
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    let inputs = detections_in(&s.bag);
    assert_eq!(inputs.len(), 6, "one detection array per image");
    let results = failures(&out);
    assert_eq!(
        results.len(),
        inputs.len(),
        "one PoseFailureArray per frame"
    );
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
fn the_node_params_file_configures_replay_and_flags_override_it() {
    let s = setup();
    let params = s.dir.join("params.yaml");
    std::fs::write(
        &params,
        "metapose:\n  ros__parameters:\n    tau_deg: 10.0\n    overlay: true\n    slop_ms: 2.0\n",
    )
    .unwrap();
    let taus = |extra: &[&str]| {
        let out = s.dir.join("params-results.mcap");
        let run = replay_with(&s.bag, &out, None, extra);
        assert!(
            run.status.success(),
            "{}",
            String::from_utf8_lossy(&run.stderr)
        );
        let taus: std::collections::BTreeSet<String> = failures(&out)
            .iter()
            .flat_map(|a| a.objects.iter().map(|f| f.tau_deg.to_string()))
            .collect();
        taus.into_iter().collect::<Vec<_>>()
    };
    let file = params.to_str().unwrap();
    assert_eq!(taus(&[]), ["5"]);
    assert_eq!(taus(&["--params-file", file]), ["10"]);
    assert_eq!(taus(&["--params-file", file, "--tau-deg", "7.5"]), ["7.5"]);

    // A misspelt parameter in the file and an out-of-range flag are errors that name them.
    std::fs::write(
        &params,
        "metapose:\n  ros__parameters:\n    tua_deg: 10.0\n",
    )
    .unwrap();
    let out = s.dir.join("params-bad.mcap");
    let run = replay_with(&s.bag, &out, None, &["--params-file", file]);
    let err = String::from_utf8_lossy(&run.stderr);
    assert!(
        !run.status.success() && err.contains("tua_deg") && err.contains("params.yaml"),
        "{err}"
    );
    let run = replay_with(&s.bag, &out, None, &["--slop-ms=-1"]);
    let err = String::from_utf8_lossy(&run.stderr);
    assert!(
        !run.status.success() && err.contains("--slop-ms") && err.contains("≥ 0"),
        "{err}"
    );
    let run = replay_with(&s.bag, &out, None, &["--threshold", "no_such_object=0.5"]);
    let err = String::from_utf8_lossy(&run.stderr);
    assert!(
        !run.status.success() && err.contains("no_such_object"),
        "{err}"
    );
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
    assert!(
        !kept.is_empty() && kept.len() < 6,
        "kept {} frames",
        kept.len()
    );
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
        &[
            "write",
            "--dataset",
            s.data.to_str().unwrap(),
            "--out",
            peer_dir.to_str().unwrap(),
        ],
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
        assert!(
            run.status.success(),
            "{}",
            String::from_utf8_lossy(&run.stderr)
        );
    }
    let (a, b) = (failures(&ours), failures(&theirs));
    assert_eq!(a.len(), 6);
    assert_eq!(
        format!("{a:?}"),
        format!("{b:?}"),
        "same frames, same results"
    );

    let read = common::python_peer(
        "bag_peer.py",
        &["read", "--bag", ours.to_str().unwrap()],
        b"",
    );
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
            for (o, t) in ours
                .objects
                .iter()
                .zip(theirs["objects"].as_array().unwrap())
            {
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

#[test]
fn bad_inputs_leave_as_unscored_results_with_reasons_and_are_counted() {
    use metapose::bag::{BagOptions, BagWriter};
    use metapose::ros::msgs::builtin_interfaces::Time;
    use metapose::ros::msgs::sensor_msgs::{CameraInfo, Image};
    use metapose::ros::msgs::std_msgs::Header;
    use metapose::ros::msgs::vision_msgs::{
        BoundingBox2D, Detection2D, ObjectHypothesis, ObjectHypothesisWithPose,
    };
    let s = setup();
    let path = s.dir.join("bad-inputs.mcap");
    let mut w = BagWriter::create(&path, BagOptions::default()).unwrap();
    let img_ch = w.channel::<Image>("/camera/image_raw").unwrap();
    let info_ch = w.channel::<CameraInfo>("/camera/camera_info").unwrap();
    let det_ch = w.channel::<Detection2DArray>("/detections").unwrap();
    let header = |t: u64| Header {
        stamp: Time::from_nanos(t),
        frame_id: "cam".into(),
    };
    let image = |t: u64, encoding: &str| Image {
        header: header(t),
        height: 96,
        width: 128,
        encoding: encoding.into(),
        is_bigendian: 0,
        step: 128 * 3,
        data: (0..128 * 96 * 3).map(|i| (i % 251) as u8).collect(),
    };
    let info = |t: u64| CameraInfo {
        header: header(t),
        height: 96,
        width: 128,
        distortion_model: "plumb_bob".into(),
        d: vec![0.0; 5],
        k: [100.0, 0.0, 64.0, 0.0, 100.0, 48.0, 0.0, 0.0, 1.0],
        ..Default::default()
    };
    let dets = |t: u64, class: &str| Detection2DArray {
        header: header(t),
        detections: vec![Detection2D {
            header: header(t),
            results: vec![ObjectHypothesisWithPose {
                hypothesis: ObjectHypothesis {
                    class_id: class.into(),
                    score: 0.9,
                },
                ..Default::default()
            }],
            bbox: BoundingBox2D::from_xywh([30.0, 20.0, 40.0, 30.0]),
            id: format!("d{t}"),
        }],
    };
    let s1 = 1_000_000_000;
    // 1: a good frame. 2: an image in an encoding metapose does not read.
    // 3: a frame 5 s after the last camera info. 4: detections whose image never comes.
    // 5: a detections payload that is not CDR at all. 6: an object the network does not know.
    w.write(img_ch, s1, &image(s1, "rgb8")).unwrap();
    w.write(info_ch, s1, &info(s1)).unwrap();
    w.write(det_ch, s1, &dets(s1, "1")).unwrap();
    let s2 = 2 * s1;
    w.write(img_ch, s2, &image(s2, "yuv422")).unwrap();
    w.write(info_ch, s2, &info(s2)).unwrap();
    w.write(det_ch, s2, &dets(s2, "2")).unwrap();
    let s3 = 8 * s1;
    w.write(img_ch, s3, &image(s3, "rgb8")).unwrap();
    w.write(det_ch, s3, &dets(s3, "3")).unwrap();
    let s4 = 9 * s1;
    w.write(det_ch, s4, &dets(s4, "4")).unwrap();
    w.write_payload(det_ch, s4 + 1, &[0, 1, 0, 0, 0xff, 0xff, 0xff, 0x7f])
        .unwrap();
    let s5 = 10 * s1;
    w.write(img_ch, s5, &image(s5, "rgb8")).unwrap();
    w.write(info_ch, s5, &info(s5)).unwrap();
    w.write(det_ch, s5, &dets(s5, "no_such_object")).unwrap();
    w.finish().unwrap();

    let out = s.dir.join("bad-inputs-results.mcap");
    let run = replay(&path, &out, None);
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    let summary: Value = serde_json::from_str(String::from_utf8_lossy(&run.stdout).trim()).unwrap();
    assert_eq!(
        summary["skipped"]["bad_message:/detections"], 1,
        "{summary}"
    );
    assert_eq!(
        summary["detections"], 5,
        "every detection array that decodes: {summary}"
    );
    let mut by_id: BTreeMap<String, (String, u8)> = BTreeMap::new();
    for arr in failures(&out) {
        for o in arr.objects {
            by_id.insert(
                o.id.clone(),
                (o.status.clone() + " " + &o.reason, o.verdict),
            );
        }
    }
    let status = |t: u64| by_id[&format!("d{t}")].0.clone();
    assert!(!status(s1).starts_with("bad_input"), "{}", status(s1));
    assert!(
        status(s2).starts_with("bad_input bad_image"),
        "{}",
        status(s2)
    );
    assert!(
        status(s3).starts_with("bad_input no_camera_info"),
        "{}",
        status(s3)
    );
    assert!(
        status(s4).starts_with("bad_input no_image"),
        "{}",
        status(s4)
    );
    assert!(status(s5).starts_with("unknown_object"), "{}", status(s5));
    for t in [s2, s3, s4, s5] {
        assert_eq!(
            by_id[&format!("d{t}")].1,
            2,
            "unscored verdict for {}",
            status(t)
        );
    }
}

/// The camera pose the TF test gives image `k` (in frame order): world → camera.
fn world_to_camera(k: usize) -> metapose::geometry::Pose {
    let axis = nalgebra::Vector3::new(1.0, 2.0, 3.0).normalize();
    metapose::geometry::Pose::new(
        metapose::geometry::axis_angle(axis, (10.0 * (k + 1) as f64).to_radians()),
        nalgebra::Vector3::new(100.0 * k as f64, -50.0, 300.0),
    )
}

#[test]
fn with_target_frame_the_accepted_poses_are_the_camera_poses_moved_by_tf() {
    use metapose::ros::msgs::vision_msgs::Detection3DArray;
    let s = setup();
    // The testbed with camera poses of our own (BOP cam_R_w2c / cam_t_w2c), and none for the
    // very first image: its stamp is before every transform, so it cannot be put in the world.
    let data = s.dir.join("data-tf");
    let _ = std::fs::remove_dir_all(&data);
    let cp = Command::new("cp")
        .args(["-r", s.data.to_str().unwrap(), data.to_str().unwrap()])
        .status()
        .unwrap();
    assert!(cp.success());
    let mut scenes: Vec<PathBuf> = std::fs::read_dir(data.join("test"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.join("scene_camera.json").exists())
        .collect();
    scenes.sort();
    let mut k = 0;
    for scene in &scenes {
        let path = scene.join("scene_camera.json");
        let mut cams: BTreeMap<u32, Value> = serde_json::from_str::<BTreeMap<String, Value>>(
            &std::fs::read_to_string(&path).unwrap(),
        )
        .unwrap()
        .into_iter()
        .map(|(im, v)| (im.parse().unwrap(), v))
        .collect();
        for cam in cams.values_mut() {
            let o = cam.as_object_mut().unwrap();
            if k > 0 {
                let p = world_to_camera(k);
                o.insert(
                    "cam_R_w2c".into(),
                    serde_json::json!(p.rotation_row_major()),
                );
                o.insert(
                    "cam_t_w2c".into(),
                    serde_json::json!(p.translation_list_mm()),
                );
            } else {
                o.remove("cam_R_w2c");
                o.remove("cam_t_w2c");
            }
            k += 1;
        }
        let text: BTreeMap<String, Value> = cams
            .into_iter()
            .map(|(im, v)| (im.to_string(), v))
            .collect();
        std::fs::write(&path, serde_json::to_string(&text).unwrap()).unwrap();
    }
    let bag = s.dir.join("tf.mcap");
    ok(&[
        "bag",
        "from-bop",
        "--dataset",
        data.to_str().unwrap(),
        "--out",
        bag.to_str().unwrap(),
        "--box-centre-noise",
        "0",
        "--box-scale-noise",
        "0",
    ]);
    // The shipped network (it poses most objects) and no detectors: with allow_no_detector
    // every posed object reaches ~/accepted.
    let params = s.dir.join("params-tf.yaml");
    std::fs::write(
        &params,
        "metapose:\n  ros__parameters:\n    target_frame: world\n    gate_policy: allow_no_detector\n    detectors: no-detectors-here\n",
    )
    .unwrap();
    let out = s.dir.join("tf-results.mcap");
    let run = metapose(&[
        "replay",
        bag.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--params-file",
        params.to_str().unwrap(),
    ]);
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    let summary: Value = serde_json::from_slice(&run.stdout).unwrap();

    // Stamp → image order, from the input bag.
    let order: BTreeMap<u64, usize> = detections_in(&bag)
        .iter()
        .enumerate()
        .map(|(k, d)| (d.header.stamp.to_nanos(), k))
        .collect();
    let read = |topic: &str| -> BTreeMap<u64, Detection3DArray> {
        BagReader::open(&out)
            .unwrap()
            .map(|m| m.unwrap())
            .filter(|m| &*m.topic == topic)
            .map(|m| m.decode::<Detection3DArray>().unwrap())
            .map(|a| (a.header.stamp.to_nanos(), a))
            .collect()
    };
    let accepted = read("/metapose/accepted");
    let in_world = read("/metapose/accepted_in_target");
    let first = *order.keys().next().unwrap();
    let n_first = accepted[&first].detections.len();
    assert!(
        accepted.values().map(|a| a.detections.len()).sum::<usize>() > n_first,
        "some accepted objects after the first image"
    );
    let mut checked = 0;
    for (stamp, a) in &accepted {
        let Some(w) = in_world.get(stamp) else {
            assert_eq!(*stamp, first, "only the first image has no transform");
            continue;
        };
        assert_eq!(w.header.frame_id, "world");
        assert_eq!(w.detections.len(), a.detections.len());
        let world_from_camera = world_to_camera(order[stamp]).inverse();
        for (dw, dc) in w.detections.iter().zip(&a.detections) {
            assert_eq!(dw.id, dc.id);
            let pc = dc.results[0].pose.pose.to_pose_mm().unwrap();
            let pw = dw.results[0].pose.pose.to_pose_mm().unwrap();
            let expect = world_from_camera.compose(&pc);
            assert!(
                (pw.translation_mm - expect.translation_mm).norm() < 1e-6,
                "{} vs {} (image {})",
                pw.translation_mm,
                expect.translation_mm,
                order[stamp]
            );
            assert!((pw.rotation - expect.rotation).norm() < 1e-9);
            checked += 1;
        }
    }
    assert!(checked > 0);
    // The first image's objects were accepted but cannot be put in the world: counted, not fatal.
    assert!(n_first > 0);
    assert_eq!(summary["tf_missing"]["tf_extrapolation"], 1);
    // Markers: one array per frame, starting with DELETEALL.
    let markers: Vec<_> = BagReader::open(&out)
        .unwrap()
        .map(|m| m.unwrap())
        .filter(|m| &*m.topic == "/metapose/markers")
        .map(|m| {
            m.decode::<metapose::ros::msgs::visualization_msgs::MarkerArray>()
                .unwrap()
        })
        .collect();
    assert_eq!(markers.len(), order.len());
    assert!(markers.iter().all(|m| m.markers[0].action == 3));
}
