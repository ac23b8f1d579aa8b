//! The serde structs agree with the `.msg` definitions field by field: a sample of every message
//! type (distinct values, one element in every sequence) is serialised to CDR by serde and read
//! back by the definition-driven decoder, which must give the same field names, order, types
//! and values; the schema text written into bags alone is enough to decode it.

use metapose::ros::msgs::builtin_interfaces::Time;
use metapose::ros::msgs::diagnostic_msgs::{DiagnosticArray, DiagnosticStatus, KeyValue};
use metapose::ros::msgs::geometry_msgs::{
    Covariance, Point, Pose, PoseWithCovariance, Quaternion, Vector3,
};
use metapose::ros::msgs::metapose_msgs::{
    GroundTruthArray, ObjectGroundTruth, PoseFailure, PoseFailureArray, ReestimationRequest,
};
use metapose::ros::msgs::sensor_msgs::{CameraInfo, CompressedImage, Image, RegionOfInterest};
use metapose::ros::msgs::std_msgs::Header;
use metapose::ros::msgs::vision_msgs::{
    BoundingBox2D, BoundingBox3D, Detection2D, Detection2DArray, Detection3D, Detection3DArray,
    ObjectHypothesis, ObjectHypothesisWithPose, Point2D, Pose2D,
};
use metapose::ros::schema::{decode_json, Registry};
use metapose::ros::{decode, encode, RosMessage};

fn header() -> Header {
    Header {
        stamp: Time {
            sec: 1_765_000_123,
            nanosec: 456_789,
        },
        frame_id: "camera_color_optical_frame".into(),
    }
}

fn pose(k: f64) -> Pose {
    Pose {
        position: Point {
            x: 0.125 * k,
            y: -0.25,
            z: 0.75,
        },
        orientation: Quaternion {
            x: 0.5,
            y: -0.5,
            z: 0.5,
            w: 0.5,
        },
    }
}

fn bbox() -> BoundingBox2D {
    BoundingBox2D {
        center: Pose2D {
            position: Point2D {
                x: 320.5,
                y: 240.25,
            },
            theta: 0.125,
        },
        size_x: 64.0,
        size_y: 48.5,
    }
}

fn hypothesis() -> ObjectHypothesisWithPose {
    let mut cov = [0.0; 36];
    for (i, c) in cov.iter_mut().enumerate() {
        *c = i as f64 * 0.5;
    }
    ObjectHypothesisWithPose {
        hypothesis: ObjectHypothesis {
            class_id: "drill".into(),
            score: 0.875,
        },
        pose: PoseWithCovariance {
            pose: pose(2.0),
            covariance: Covariance(cov),
        },
    }
}

fn check<T: RosMessage + PartialEq + std::fmt::Debug>(sample: &T) {
    let bytes = encode(sample);
    let back: T = decode(&bytes).unwrap_or_else(|e| panic!("{}: {e}", T::TYPE_NAME));
    assert_eq!(&back, sample, "{} round trip", T::TYPE_NAME);
    let expected = serde_json::to_value(sample).unwrap();
    let by_definition = decode_json(Registry::known(), T::TYPE_NAME, &bytes)
        .unwrap_or_else(|e| panic!("{} by its .msg: {e}", T::TYPE_NAME));
    assert_eq!(
        by_definition,
        expected,
        "{}: struct and .msg disagree",
        T::TYPE_NAME
    );
    let from_bag = Registry::from_schema_text(T::TYPE_NAME, &T::schema_text()).unwrap();
    assert_eq!(
        decode_json(&from_bag, T::TYPE_NAME, &bytes).unwrap(),
        expected,
        "{}: the bag's schema text alone decodes it",
        T::TYPE_NAME
    );
}

#[test]
fn std_and_sensor_messages_match_their_definitions() {
    check(&header());
    check(&Image {
        header: header(),
        height: 2,
        width: 3,
        encoding: "rgb8".into(),
        is_bigendian: 1,
        step: 9,
        data: (0..18).collect(),
    });
    check(&CompressedImage {
        header: header(),
        format: "jpeg".into(),
        data: vec![0xff, 0xd8, 0xff, 7],
    });
    check(&CameraInfo {
        header: header(),
        height: 480,
        width: 640,
        distortion_model: "plumb_bob".into(),
        d: vec![0.1, -0.2, 0.001, 0.002, 0.03],
        k: [572.4, 0.0, 325.2, 0.0, 573.5, 242.0, 0.0, 0.0, 1.0],
        r: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
        p: [
            572.4, 0.0, 325.2, 1.5, 0.0, 573.5, 242.0, 2.5, 0.0, 0.0, 1.0, 3.5,
        ],
        binning_x: 2,
        binning_y: 3,
        roi: RegionOfInterest {
            x_offset: 4,
            y_offset: 5,
            height: 6,
            width: 7,
            do_rectify: true,
        },
    });
}

#[test]
fn vision_and_diagnostic_messages_match_their_definitions() {
    check(&Detection2DArray {
        header: header(),
        detections: vec![Detection2D {
            header: header(),
            results: vec![hypothesis()],
            bbox: bbox(),
            id: "3".into(),
        }],
    });
    check(&Detection3DArray {
        header: header(),
        detections: vec![Detection3D {
            header: header(),
            results: vec![hypothesis()],
            bbox: BoundingBox3D {
                center: pose(3.0),
                size: Vector3 {
                    x: 0.1,
                    y: 0.2,
                    z: 0.3,
                },
            },
            id: "7".into(),
        }],
    });
    check(&DiagnosticArray {
        header: header(),
        status: vec![DiagnosticStatus {
            level: DiagnosticStatus::WARN,
            name: "metapose: pipeline".into(),
            message: "dropping frames".into(),
            hardware_id: "cam0".into(),
            values: vec![KeyValue {
                key: "dropped.stale".into(),
                value: "12".into(),
            }],
        }],
    });
}

#[test]
fn tf_messages_match_their_definitions() {
    use metapose::ros::msgs::geometry_msgs::{Transform, TransformStamped};
    use metapose::ros::msgs::tf2_msgs::TFMessage;
    check(&TFMessage {
        transforms: vec![TransformStamped {
            header: header(),
            child_frame_id: "metapose_can_2".into(),
            transform: Transform::from(&pose(3.0)),
        }],
    });
}

#[test]
fn marker_messages_match_their_definitions() {
    use metapose::ros::msgs::std_msgs::ColorRGBA;
    use metapose::ros::msgs::visualization_msgs::{Marker, MarkerArray, MeshFile, UVCoordinate};
    check(&MarkerArray {
        markers: vec![
            Marker {
                header: header(),
                ns: "metapose".into(),
                action: Marker::DELETEALL,
                ..Default::default()
            },
            Marker {
                header: header(),
                ns: "metapose".into(),
                id: 3,
                kind: Marker::CUBE,
                action: Marker::ADD,
                pose: pose(2.0),
                scale: Vector3 {
                    x: 0.1,
                    y: 0.2,
                    z: 0.3,
                },
                color: ColorRGBA {
                    r: 0.5,
                    g: 0.25,
                    b: 0.125,
                    a: 1.0,
                },
                lifetime: metapose::ros::msgs::builtin_interfaces::Duration { sec: 1, nanosec: 5 },
                frame_locked: true,
                points: vec![Default::default()],
                colors: vec![ColorRGBA::default()],
                texture_resource: "embedded://t".into(),
                uv_coordinates: vec![UVCoordinate { u: 0.5, v: 0.25 }],
                text: "can p=0.12".into(),
                mesh_resource: "package://m/can.ply".into(),
                mesh_file: MeshFile {
                    filename: "can.ply".into(),
                    data: vec![1, 2, 3],
                },
                mesh_use_embedded_materials: true,
                ..Default::default()
            },
        ],
    });
}

#[test]
fn metapose_messages_match_their_definitions() {
    check(&PoseFailureArray {
        header: header(),
        objects: vec![PoseFailure {
            id: "2".into(),
            class_id: "can".into(),
            object_id: 2,
            bbox: bbox(),
            pose_valid: true,
            pose: pose(1.0),
            failure_probability: 0.625,
            threshold: 0.375,
            tau_deg: 5.0,
            verdict: PoseFailure::REJECTED,
            status: "ok".into(),
            reason: String::new(),
            keypoints_used: 7,
            inliers: 6,
            translation_failure_probability: 0.125,
            translation_threshold: 0.25,
            repaired: true,
            original_pose: pose(2.0),
            original_failure_probability: 0.875,
            track_id: 3,
            consensus_valid: true,
            consensus_pose: pose(3.0),
            consensus_rotation_deg: 2.5,
            consensus_translation_m: 0.0125,
            track_agreement: 0.75,
            temporal_detector: true,
            single_frame_failure_probability: 0.5,
            held_by_stability_gate: true,
        }],
        latency_ms: 12.5,
    });
    check(&ReestimationRequest {
        header: header(),
        id: "2".into(),
        class_id: "can".into(),
        object_id: 2,
        bbox: bbox(),
        pose_valid: true,
        rejected_pose: pose(4.0),
        failure_probability: 0.625,
        reason: "predicted_failure".into(),
    });
    check(&GroundTruthArray {
        header: header(),
        scene_id: 4,
        im_id: 17,
        objects: vec![ObjectGroundTruth {
            object_id: 8,
            instance: 1,
            pose: pose(5.0),
            visib_fract: 0.4375,
            bbox_visib: bbox(),
        }],
    });
}

#[test]
fn nan_probabilities_of_unscored_objects_survive_cdr() {
    let msg = PoseFailureArray {
        header: header(),
        objects: vec![PoseFailure {
            failure_probability: f64::NAN,
            threshold: f64::NAN,
            verdict: PoseFailure::UNSCORED,
            status: "too_few_keypoints".into(),
            ..Default::default()
        }],
        latency_ms: 0.0,
    };
    let back: PoseFailureArray = decode(&encode(&msg)).unwrap();
    assert!(back.objects[0].failure_probability.is_nan());
    assert_eq!(back.objects[0].status, "too_few_keypoints");
}
