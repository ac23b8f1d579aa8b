//! TF lookups and target-frame conversion per frame.
//!
//! `cargo bench --bench tf`: a buffer fed as a robot's `/tf` would be (world → base at 100 Hz,
//! base → camera at 30 Hz, a static camera mount, 10 s kept), then per image stamp the lookup
//! `world ← camera_optical` (three links, two interpolated) and `~/accepted_in_target` for 8
//! accepted objects. Medians over rounds of 20 000 frames.

use std::hint::black_box;
use std::time::Instant;

use metapose::frontend::target::accepted_in_target;
use metapose::geometry::{axis_angle, Pose};
use metapose::ros::msgs::builtin_interfaces::Time;
use metapose::ros::msgs::geometry_msgs;
use metapose::ros::msgs::std_msgs::Header;
use metapose::ros::msgs::vision_msgs::{Detection3D, Detection3DArray, ObjectHypothesisWithPose};
use metapose::tf::TransformBuffer;
use nalgebra::Vector3;

const S: u64 = 1_000_000_000;

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn pose(angle: f64, x: f64) -> Pose {
    Pose::new(
        axis_angle(Vector3::new(0.2, 0.3, 1.0), angle),
        Vector3::new(x, 20.0, 300.0),
    )
}

fn main() {
    let mut tf = TransformBuffer::default();
    tf.insert("camera_link", "camera_optical", 0, pose(1.5, 10.0), true)
        .unwrap();
    for i in 0..1000u64 {
        let t = i * S / 100;
        tf.insert("world", "base", t, pose(i as f64 * 1e-3, i as f64), false)
            .unwrap();
        if i % 3 == 0 {
            tf.insert(
                "base",
                "camera_link",
                t,
                pose(0.3 + i as f64 * 1e-4, 100.0),
                false,
            )
            .unwrap();
        }
    }
    let header = |t: u64| Header {
        stamp: Time::from_nanos(t),
        frame_id: "camera_optical".into(),
    };
    let object = geometry_msgs::Pose::from_pose_mm(&pose(0.7, 50.0));
    let accepted = |t: u64| Detection3DArray {
        header: header(t),
        detections: (0..8)
            .map(|i| {
                let mut d = Detection3D {
                    header: header(t),
                    results: vec![ObjectHypothesisWithPose::default()],
                    id: i.to_string(),
                    ..Default::default()
                };
                d.results[0].pose.pose = object;
                d.bbox.center = object;
                d
            })
            .collect(),
    };
    let frames = 20_000u64;
    // Stamps inside the buffered span (2..9 s), between samples.
    let stamps: Vec<u64> = (0..frames)
        .map(|i| 2 * S + (i * 7 * S) / frames + 1_234_567)
        .collect();
    let messages: Vec<Detection3DArray> = stamps.iter().map(|&t| accepted(t)).collect();
    let (mut lookup, mut convert) = (Vec::new(), Vec::new());
    for _ in 0..7 {
        let t0 = Instant::now();
        for &t in &stamps {
            black_box(tf.lookup("world", "camera_optical", black_box(t)).unwrap());
        }
        lookup.push(t0.elapsed().as_secs_f64() * 1e6 / frames as f64);
        let t0 = Instant::now();
        for m in &messages {
            black_box(accepted_in_target(black_box(m), "world", &tf).unwrap());
        }
        convert.push(t0.elapsed().as_secs_f64() * 1e6 / frames as f64);
    }
    let (l, c) = (median(lookup), median(convert));
    println!("TF lookup world <- camera_optical (3 links, 2 interpolated): {l:.2} µs per frame");
    println!(
        "~/accepted_in_target, 8 objects (lookup + conversion): {c:.2} µs per frame, {:.3} µs per object",
        c / 8.0
    );
}
