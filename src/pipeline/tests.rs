//! Known-answer tests of the pipeline on a keypoint "network" that places keypoints exactly.

use super::*;
use crate::camera::{Intrinsics, PlumbBob};
use crate::detector::{Calibration, Detector, TrainingInfo};
use crate::features::translation_features;
use crate::features::FeatureError;
use crate::geometry::Pose;
use crate::geometry::{axis_angle, rotation_error_deg, translation_error_mm};
use crate::keypoints::card::{CropSpec, InputSpec, OutputSpec};
use crate::keypoints::CropError;
use crate::keypoints::{CardObject, KeypointPrediction, ModelCard};
use crate::pnp::PnpError;
use crate::sync::DropReason;

const K: usize = 8;

/// A keypoint "network" that places each keypoint where the object's model keypoint projects
/// under a known pose (distorted pixels, as a real network sees them), plus chosen offsets.
#[derive(Debug)]
struct Placed {
    card: ModelCard,
    camera: Camera,
    pose: Pose,
    confidences: Vec<f64>,
    offsets_px: Vec<(usize, [f64; 2])>,
}

impl KeypointModel for Placed {
    fn card(&self) -> &ModelCard {
        &self.card
    }

    fn predict(
        &mut self,
        image: &RgbView<'_>,
        requests: &[CropRequest],
    ) -> Result<Vec<KeypointPrediction>, NetworkError> {
        requests
            .iter()
            .map(|r| {
                let window = CropWindow::from_box(
                    r.bbox_px,
                    self.card.crop.factor,
                    image.width,
                    image.height,
                )?;
                let mut keypoints_px: Vec<Point2<f64>> = self.card.objects[r.object]
                    .keypoints()
                    .iter()
                    .map(|x| self.camera.project(&self.pose.transform(x)).unwrap())
                    .collect();
                for (i, [du, dv]) in &self.offsets_px {
                    keypoints_px[*i] += nalgebra::Vector2::new(*du, *dv);
                }
                Ok(KeypointPrediction {
                    window,
                    keypoints_px,
                    confidences: self.confidences.clone(),
                    mask: None,
                })
            })
            .collect()
    }
}

/// One object, `cube` (BOP id 1): the 8 corners of a 80 mm cube.
fn card() -> ModelCard {
    let corners = (0..K)
        .map(|i| {
            let c = |bit: usize| if i >> bit & 1 == 1 { 40.0 } else { -40.0 };
            [c(0), c(1), c(2)]
        })
        .collect();
    ModelCard {
        model: "placed".into(),
        onnx_sha256: None,
        input: InputSpec {
            name: "input".into(),
            height: 128,
            width: 128,
            channel_order: "rgb".into(),
            mean: [0.0; 3],
            std: [1.0; 3],
        },
        output: OutputSpec {
            name: "heatmaps".into(),
            channels: K,
            height: 32,
            width: 32,
            decoding: Default::default(),
            offsets: None,
        },
        crop: CropSpec { factor: 1.25 },
        objects: vec![CardObject {
            id: 1,
            name: "cube".into(),
            channel_start: 0,
            channel_count: K,
            keypoints_mm: corners,
            extent_mm: None,
        }],
        mask_output: None,
    }
}

fn camera() -> Camera {
    Camera::pinhole(Intrinsics {
        fx: 600.0,
        fy: 600.0,
        cx: 320.0,
        cy: 240.0,
        skew: 0.0,
    })
}

fn pose() -> Pose {
    Pose::new(
        axis_angle(nalgebra::Vector3::new(1.0, 2.0, 0.5), 0.7),
        nalgebra::Vector3::new(20.0, -10.0, 600.0),
    )
}

fn placed(camera: Camera) -> Placed {
    Placed {
        card: card(),
        camera,
        pose: pose(),
        confidences: vec![0.9; K],
        offsets_px: Vec::new(),
    }
}

fn cube(bbox_px: [f64; 4]) -> Detection2D {
    Detection2D {
        class_id: "cube".into(),
        bbox_px,
    }
}

const BOX: [f64; 4] = [250.0, 160.0, 140.0, 140.0];

fn run(pipeline: &mut Pipeline, camera: &Camera, detections: &[Detection2D]) -> Vec<ObjectResult> {
    let data = vec![0u8; 640 * 480 * 3];
    let image = RgbView {
        width: 640,
        height: 480,
        stride: 640 * 3,
        data: &data,
    };
    pipeline
        .process(&Frame {
            image,
            camera,
            detections,
            labels: None,
        })
        .expect("no frame-wide failure")
}

fn assert_pose_is(r: &ObjectResult, tolerance_deg: f64, tolerance_mm: f64) {
    let p = r.pose.expect("a pose");
    let rot = rotation_error_deg(&p.rotation, &pose().rotation);
    let trans = translation_error_mm(&p.translation_mm, &pose().translation_mm);
    assert!(rot < tolerance_deg, "rotation error {rot}°");
    assert!(trans < tolerance_mm, "translation error {trans} mm");
}

#[test]
fn placed_keypoints_give_back_the_constructed_pose() {
    let cam = camera();
    let mut pipeline = Pipeline::new(placed(cam), PipelineConfig::default());
    let r = run(&mut pipeline, &cam, &[cube(BOX)]);
    assert_eq!(r.len(), 1);
    // No detectors loaded: posed, not scored.
    assert_eq!(r[0].status, Status::NoDetector);
    assert_eq!(r[0].obj_id, Some(1));
    assert_eq!(r[0].keypoints_used, K);
    assert_eq!(r[0].inliers, (0..K).collect::<Vec<_>>());
    assert_pose_is(&r[0], 1e-6, 1e-6);
    assert!(r[0].keypoints.iter().all(|&(_, s)| s == 0.9));
    assert_eq!((r[0].p_fail, r[0].failed), (None, None));
}

#[test]
fn distorted_keypoints_are_undistorted_before_pnp() {
    let cam = Camera {
        distortion: PlumbBob::from_coefficients(&[-0.25, 0.08, 0.001, -0.0005, 0.0]).unwrap(),
        ..camera()
    };
    let mut pipeline = Pipeline::new(placed(cam), PipelineConfig::default());
    let r = run(&mut pipeline, &cam, &[cube(BOX)]);
    assert_pose_is(&r[0], 1e-4, 1e-3);
    // The result keeps the keypoints as the network saw them (distorted pixels).
    let first = cam.project(&pose().transform(&card().objects[0].keypoints()[0]));
    assert_eq!(r[0].keypoints[0].0, first.unwrap());
}

/// A detector reading only `d_repr[2]` and `u[0]` (unit scale, zero mean):
/// p = σ(−4 + 0.1·d_repr[2] + 10·u[0]).
fn hand_detector() -> DetectorFile {
    let n = crate::features::feature_count(K);
    let mut weights = vec![0.0; n];
    weights[(K * K - K) + 2] = 0.1;
    weights[(K * K - K) + K] = 10.0;
    DetectorFile {
        object: "cube".into(),
        detectors: vec![Detector {
            object: "cube".into(),
            tau_deg: 5.0,
            feature_names: crate::features::feature_names(K),
            mean: vec![0.0; n],
            scale: vec![1.0; n],
            weights,
            bias: -4.0,
            threshold: 0.4,
            c: 1.0,
            trained_on: TrainingInfo {
                dataset: "by hand".into(),
                split: "none".into(),
                samples: 0,
                failures: 0,
            },
            calibration: None,
        }],
        translation: None,
        temporal: None,
    }
}

#[test]
fn an_outlier_is_left_out_and_scored_as_computed_by_hand() {
    let cam = camera();
    let mut net = placed(cam);
    // Keypoint 2 is 50 px off: RANSAC leaves it out, the pose stays exact, and
    // d_repr[2] = t_z · 50 px = 0.6 m · 50 px = 30 px·m; u[0] = 1 − 0.9 = 0.1.
    net.offsets_px = vec![(2, [30.0, 40.0])];
    let mut pipeline = Pipeline::new(net, PipelineConfig::default());
    pipeline.insert_detectors(hand_detector());
    let r = &run(&mut pipeline, &cam, &[cube(BOX)])[0];
    assert_eq!(r.status, Status::Ok);
    assert_eq!(r.inliers, vec![0, 1, 3, 4, 5, 6, 7]);
    assert_pose_is(r, 1e-6, 1e-6);
    // z = −4 + 0.1·30 + 10·0.1 = 0.
    let p = r.p_fail.unwrap();
    assert!((p - 0.5).abs() < 1e-9, "p = {p}");
    assert_eq!((r.threshold, r.failed), (Some(0.4), Some(true)));

    // A robot's own threshold for the object replaces t*.
    let config = PipelineConfig {
        thresholds: HashMap::from([("cube".to_string(), 0.6)]),
        ..Default::default()
    };
    let mut net = placed(cam);
    net.offsets_px = vec![(2, [30.0, 40.0])];
    let mut pipeline = Pipeline::new(net, config);
    pipeline.insert_detectors(hand_detector());
    let r = &run(&mut pipeline, &cam, &[cube(BOX)])[0];
    assert_eq!((r.threshold, r.failed), (Some(0.6), Some(false)));
}

#[test]
fn the_risk_gate_puts_the_certified_threshold_in_force() {
    let cam = camera();
    let target = RiskTarget {
        risk: 0.1,
        confidence: 0.9,
    };
    let gated = |calibration: Option<Calibration>, config: PipelineConfig| {
        let mut net = placed(cam);
        net.offsets_px = vec![(2, [30.0, 40.0])];
        let mut pipeline = Pipeline::new(net, config);
        let mut file = hand_detector();
        file.detectors[0].calibration = calibration;
        pipeline.insert_detectors(file);
        let decision = pipeline.apply_risk_gate(target).remove("cube").unwrap();
        (decision, run(&mut pipeline, &cam, &[cube(BOX)]).remove(0))
    };
    // Calibration as in detector::risk's hand-made case: λ = 0.305 certified; this pose's
    // p = 0.5 is then rejected.
    let p: Vec<f64> = (1..=40).map(|i| f64::from(i) / 100.0).collect();
    let failed: Vec<bool> = (1..=40).map(|i| i > 30).collect();
    let cal = Calibration::new("by hand", &p, &failed);
    let (decision, r) = gated(Some(cal.clone()), PipelineConfig::default());
    assert!(
        matches!(decision, GateDecision::Gated(ref c) if c.accepted == 30),
        "{decision:?}"
    );
    assert_eq!((r.threshold, r.failed), (Some(0.305), Some(true)));
    // No calibration: the object accepts nothing.
    let (decision, r) = gated(None, PipelineConfig::default());
    assert_eq!(decision, GateDecision::NoCalibration);
    assert_eq!((r.threshold, r.failed), (Some(0.0), Some(true)));
    // Too little calibration for the target: nothing certified, nothing accepted.
    let few = Calibration::new("by hand", &p[..20], &failed[..20]);
    let (decision, r) = gated(Some(few), PipelineConfig::default());
    assert!(matches!(decision, GateDecision::Gated(ref c) if c.threshold.is_none()));
    assert_eq!(r.failed, Some(true));
    // An explicit threshold stays in force.
    let config = PipelineConfig {
        thresholds: HashMap::from([("cube".to_string(), 0.6)]),
        ..Default::default()
    };
    let (decision, r) = gated(Some(cal), config);
    assert_eq!(decision, GateDecision::Explicit);
    assert_eq!((r.threshold, r.failed), (Some(0.6), Some(false)));
}

#[test]
fn every_detection_gets_one_result_in_input_order() {
    let cam = camera();
    let mut pipeline = Pipeline::new(placed(cam), PipelineConfig::default());
    let dets = [
        Detection2D {
            class_id: "sphere".into(),
            bbox_px: BOX,
        },
        cube([100.0, 100.0, f64::NAN, 50.0]),
        cube([2000.0, 100.0, 50.0, 50.0]),
        cube(BOX),
    ];
    let r = run(&mut pipeline, &cam, &dets);
    assert_eq!(
        r.iter().map(|r| r.detection).collect::<Vec<_>>(),
        [0, 1, 2, 3]
    );
    assert_eq!(r[0].status, Status::UnknownObject);
    assert_eq!(r[0].obj_id, None);
    assert!(matches!(
        r[1].status,
        Status::BadBox(CropError::EmptyBox { .. })
    ));
    assert!(matches!(
        r[2].status,
        Status::BadBox(CropError::OffImage { .. })
    ));
    assert_eq!(r[1].obj_id, Some(1));
    assert_eq!(r[3].status, Status::NoDetector);
    assert_pose_is(&r[3], 1e-6, 1e-6);
}

#[test]
fn too_few_confident_keypoints_are_not_posed() {
    let cam = camera();
    let mut net = placed(cam);
    // Three above the default 0.3, one exactly at it (not above), four below.
    net.confidences = vec![0.9, 0.8, 0.31, 0.3, 0.2, 0.1, 0.0, 0.29];
    let mut pipeline = Pipeline::new(net, PipelineConfig::default());
    let r = &run(&mut pipeline, &cam, &[cube(BOX)])[0];
    assert_eq!(r.status, Status::TooFewKeypoints);
    assert_eq!(r.keypoints_used, 3);
    assert!(r.pose.is_none());
    assert_eq!(r.keypoints.len(), K);
}

#[test]
fn collapsed_keypoints_fail_pnp_with_its_typed_error() {
    let cam = camera();
    let mut net = placed(cam);
    // Every keypoint moved onto the first one's pixel.
    let at = |i: usize| {
        let x = card().objects[0].keypoints()[i];
        cam.project(&pose().transform(&x)).unwrap()
    };
    let first = at(0);
    net.offsets_px = (1..K)
        .map(|i| {
            let d = first - at(i);
            (i, [d.x, d.y])
        })
        .collect();
    let mut pipeline = Pipeline::new(net, PipelineConfig::default());
    let r = &run(&mut pipeline, &cam, &[cube(BOX)])[0];
    let Status::PnpFailed(e) = &r.status else {
        panic!("expected pnp_failed, got {:?}", r.status);
    };
    assert_eq!(r.status.reason(), Some(e.to_string()));
    assert!(r.pose.is_none());
}

#[test]
fn statuses_keep_their_wire_names_and_texts() {
    let s = Status::bad_input(InputReason::NoCameraInfo, "no camera info near this stamp");
    assert_eq!(s.name(), "bad_input");
    assert_eq!(s.input_reason(), Some(InputReason::NoCameraInfo));
    assert_eq!(
        s.reason().as_deref(),
        Some("no_camera_info: no camera info near this stamp")
    );
    assert_eq!(
        s.to_string(),
        "bad_input: no_camera_info: no camera info near this stamp"
    );
    let dropped = Status::bad_input(
        InputReason::Dropped(DropReason::QueueFull),
        "no image matched these detections",
    );
    assert_eq!(
        dropped.reason().as_deref(),
        Some("queue_full: no image matched these detections")
    );
    let pnp = Status::PnpFailed(PnpError::Degenerate {
        reason: "collinear points",
    });
    assert_eq!(
        pnp.reason().as_deref(),
        Some("degenerate configuration: collinear points")
    );
    let full = Status::FeatureFailed(FeatureFailure::FullFeatures(
        FeatureError::NonPositiveDepth { t_z_mm: -1.0 },
    ));
    assert_eq!(
        full.reason().as_deref(),
        Some("full features: pose depth t_z = -1 mm is not positive")
    );
    assert_eq!(Status::TooFewKeypoints.reason(), None);
    assert_eq!(Status::Ok.to_string(), "ok");
}

#[test]
fn full_needs_a_model_with_masks() {
    let mut net = placed(camera());
    assert!(!net.has_masks());
    let err = net
        .predict_with_masks(
            &RgbView {
                width: 1,
                height: 1,
                stride: 3,
                data: &[0, 0, 0],
            },
            &[],
        )
        .unwrap_err();
    assert!(matches!(err, NetworkError::NoMaskOutput { .. }));
}

/// A detector that reads the reprojection residuals of every keypoint but 2 (weight 1 each,
/// px·m): p = σ(−3 + Σ_{j≠2} d_repr[j]); 0.047 for a pose that fits those keypoints exactly.
fn residual_detector() -> DetectorFile {
    let mut file = hand_detector();
    let d = &mut file.detectors[0];
    d.weights.iter_mut().for_each(|w| *w = 0.0);
    for j in (0..K).filter(|&j| j != 2) {
        d.weights[(K * K - K) + j] = 1.0;
    }
    d.bias = -3.0;
    file
}

/// Keypoint 2 is 15 px off, inside an inlier threshold of 20 px: PnP uses it and is bent.
fn bent(config: PipelineConfig) -> Pipeline {
    let mut net = placed(camera());
    net.offsets_px = vec![(2, [12.0, -9.0])];
    let config = PipelineConfig {
        pnp: PnpParams {
            reprojection_px: 20.0,
            ..Default::default()
        },
        ..config
    };
    let mut pipeline = Pipeline::new(net, config);
    pipeline.insert_detectors(residual_detector());
    pipeline
}

#[test]
fn repair_replaces_a_flagged_pose_by_the_subset_the_detector_trusts() {
    let cam = camera();
    let flagged = run(&mut bent(PipelineConfig::default()), &cam, &[cube(BOX)]).remove(0);
    let p0 = flagged.p_fail.unwrap();
    assert_eq!(flagged.failed, Some(true), "p = {p0}");
    assert!(flagged.repair.is_none() && flagged.timings.repair_us == 0.0);
    let bent_deg = rotation_error_deg(&flagged.pose.unwrap().rotation, &pose().rotation);
    assert!(bent_deg > 0.5, "{bent_deg}");

    let config = PipelineConfig {
        repair: RepairMode::Geometric,
        ..Default::default()
    };
    let r = run(&mut bent(config), &cam, &[cube(BOX)]).remove(0);
    assert_eq!(r.status, Status::Ok);
    assert_eq!(r.failed, Some(false));
    let repair = r.repair.as_ref().expect("repaired");
    assert_eq!(repair.left_out, [2]);
    assert_eq!(repair.original_p_fail, p0);
    assert_eq!(repair.original_pose, flagged.pose.unwrap());
    assert_eq!(repair.original_inliers, flagged.inliers);
    assert!(!r.inliers.contains(&2));
    // The repaired pose fits every other keypoint exactly: p = σ(−3).
    assert_pose_is(&r, 1e-6, 1e-6);
    let p = r.p_fail.unwrap();
    assert!((p - 1.0 / (1.0 + 3f64.exp())).abs() < 1e-6, "p = {p}");
    assert!(r.timings.repair_us > 0.0);

    // A hypothesis that does not halve the failure probability does not replace the pose.
    let config = PipelineConfig {
        repair: RepairMode::Geometric,
        repair_max_ratio: 0.9 * p / p0,
        ..Default::default()
    };
    let r = run(&mut bent(config), &cam, &[cube(BOX)]).remove(0);
    assert_eq!((r.failed, r.repair.is_none()), (Some(true), true));
    assert_eq!(r.pose, flagged.pose);
}

#[test]
fn the_verdict_needs_the_translation_detector_too() {
    let cam = camera();
    let model = card().objects[0].keypoints();
    // p_t = σ(−1 + 2·log_box_scale) of the right pose; t* just below it: a failure.
    let translation_file = |threshold_offset: f64, pose: &Pose| {
        let mut file = hand_detector();
        let n = crate::features::feature_count(K);
        let input = FeatureInput {
            intrinsics: &cam.intrinsics,
            pose,
            model_keypoints_mm: &model,
            keypoints_px: &model
                .iter()
                .map(|x| cam.project(&pose.transform(x)).unwrap())
                .collect::<Vec<_>>(),
            confidences: &[0.9; K],
        };
        let f = translation_features(&input, BOX).unwrap();
        let p = 1.0 / (1.0 + (-(-1.0 + 2.0 * f[0])).exp());
        let mut d = file.detectors[0].clone();
        d.tau_deg = 0.0;
        d.feature_names
            .extend(crate::features::TRANSLATION_FEATURE_NAMES.map(String::from));
        d.mean = vec![0.0; n + 6];
        d.scale = vec![1.0; n + 6];
        d.weights = vec![0.0; n + 6];
        d.weights[n] = 2.0;
        d.bias = -1.0;
        d.threshold = p + threshold_offset;
        file.translation = Some(crate::detector::TranslationDetector {
            share_of_diameter: 0.1,
            diameter_mm: 139.0,
            detector: d,
        });
        (file, p)
    };
    let pose = pose();
    for (offset, gate, failed) in [
        (-1e-3, true, true),
        (-1e-3, false, false),
        (1e-3, true, false),
    ] {
        let config = PipelineConfig {
            gate_translation: gate,
            ..Default::default()
        };
        let mut pipeline = Pipeline::new(placed(cam), config);
        let (file, p) = translation_file(offset, &pose);
        pipeline.insert_detectors(file);
        let r = run(&mut pipeline, &cam, &[cube(BOX)]).remove(0);
        assert_eq!(r.status, Status::Ok);
        // The rotation detector accepts: σ(−4 + 10·0.1) = 0.047 < 0.4.
        assert!(r.p_fail.unwrap() < r.threshold.unwrap());
        let t = r.translation.expect("translation scored");
        assert!((t.p_fail - p).abs() < 1e-9, "{} vs {p}", t.p_fail);
        assert_eq!(t.failed, offset < 0.0);
        assert_eq!(r.failed, Some(failed), "offset {offset}, gate {gate}");
    }
}

#[test]
fn class_map_names_detector_ids_and_classes_excludes_the_rest() {
    let cam = camera();
    let config = PipelineConfig {
        class_map: HashMap::from([("0".to_string(), "cube".to_string())]),
        ..Default::default()
    };
    let yolo = |class: &str| Detection2D {
        class_id: class.into(),
        bbox_px: BOX,
    };
    let mut pipeline = Pipeline::new(placed(cam), config.clone());
    let r = run(&mut pipeline, &cam, &[yolo("0"), yolo("7")]);
    assert_eq!(
        (r[0].status.clone(), r[0].obj_id),
        (Status::NoDetector, Some(1))
    );
    assert_pose_is(&r[0], 1e-6, 1e-6);
    assert_eq!(r[1].status, Status::UnknownObject);
    for (classes, status) in [
        (vec!["cube"], Status::NoDetector),
        (vec!["1"], Status::NoDetector),
        (vec!["sphere"], Status::ExcludedClass),
    ] {
        let config = PipelineConfig {
            classes: classes.iter().map(|c| c.to_string()).collect(),
            ..config.clone()
        };
        let r = run(&mut Pipeline::new(placed(cam), config), &cam, &[yolo("0")]);
        assert_eq!(r[0].status, status, "{classes:?}");
        assert_eq!(
            r[0].status.name(),
            if status == Status::ExcludedClass {
                "excluded_class"
            } else {
                "no_detector"
            }
        );
    }
}
