//! Features + detector per object, beside the keypoint network's time per crop.
//!
//! `cargo bench --bench detector` times the render-free features (d_rel, d_repr, u) and the
//! logistic detector for objects with 8 and 11 keypoints (median over 200 000 calls in rounds),
//! and, when `models/keypoints.yaml` (or the card in `$METAPOSE_CARD`) and its ONNX model are present, the network per crop at
//! batch 8 (2 threads) on the same machine in the same run, and prints the ratio.

use std::hint::black_box;
use std::time::Instant;

use metapose::camera::Intrinsics;
use metapose::detector::{Detector, TrainingInfo};
use metapose::features::{feature_names, render_free_into, FeatureInput};
use metapose::geometry::{axis_angle, Pose};
use nalgebra::{Point2, Vector3};

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn bench_object(k: usize) -> f64 {
    let intr = Intrinsics::from_k(&[
        572.4114, 0.0, 325.2611, 0.0, 573.57043, 242.04899, 0.0, 0.0, 1.0,
    ])
    .expect("valid K");
    let pose = Pose::new(
        axis_angle(Vector3::new(0.3, 1.0, 0.2), 1.1),
        Vector3::new(20.0, -30.0, 800.0),
    );
    let model: Vec<Vector3<f64>> = (0..k)
        .map(|i| {
            let a = i as f64 * 2.4;
            Vector3::new(60.0 * a.cos(), 45.0 * a.sin(), 30.0 * (a * 0.7).sin())
        })
        .collect();
    let kps: Vec<Point2<f64>> = model
        .iter()
        .enumerate()
        .map(|(i, m)| {
            intr.project(&pose.transform(m)).expect("in front")
                + nalgebra::Vector2::new(i as f64 * 0.3, -0.2)
        })
        .collect();
    let conf: Vec<f64> = (0..k).map(|i| 0.5 + 0.04 * i as f64).collect();
    // A detector with the right number of columns, trained on jittered copies.
    let mut rows = Vec::new();
    let mut labels = Vec::new();
    let mut f = Vec::new();
    for j in 0..200 {
        let jitter: Vec<Point2<f64>> = kps
            .iter()
            .map(|p| p + nalgebra::Vector2::new((j % 7) as f64, (j % 5) as f64 * 0.5))
            .collect();
        render_free_into(
            &FeatureInput {
                intrinsics: &intr,
                pose: &pose,
                model_keypoints_mm: &model,
                keypoints_px: &jitter,
                confidences: &conf,
            },
            &mut f,
        )
        .expect("features");
        rows.push(f.clone());
        labels.push(j % 7 > 3);
    }
    let det = Detector::train(
        "bench",
        5.0,
        feature_names(k),
        &rows,
        &labels,
        TrainingInfo::default(),
    )
    .expect("trained");
    let input = FeatureInput {
        intrinsics: &intr,
        pose: &pose,
        model_keypoints_mm: &model,
        keypoints_px: &kps,
        confidences: &conf,
    };
    let mut rounds = Vec::new();
    for _ in 0..20 {
        let n = 10_000;
        let t0 = Instant::now();
        for _ in 0..n {
            render_free_into(black_box(&input), &mut f).expect("features");
            black_box(det.probability(&f).expect("width"));
        }
        rounds.push(t0.elapsed().as_secs_f64() * 1e6 / n as f64);
    }
    median(rounds)
}

#[cfg(feature = "onnx")]
fn network_per_crop_us() -> Option<f64> {
    use metapose::keypoints::{KeypointModel, KeypointNetwork};
    let card = std::env::var_os("METAPOSE_CARD").map_or_else(
        || std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("models/keypoints.yaml"),
        std::path::PathBuf::from,
    );
    let mut net = match KeypointNetwork::load(&card, 2) {
        Ok(n) => n,
        Err(e) => {
            println!("keypoint network not measured: {e}");
            return None;
        }
    };
    let (h, w) = (net.card().input.height, net.card().input.width);
    let input = vec![0.1f32; 8 * 3 * h * w];
    let mut times = Vec::new();
    for _ in 0..30 {
        let t0 = Instant::now();
        black_box(net.run_raw(&input, 8).expect("run"));
        times.push(t0.elapsed().as_secs_f64() * 1e6 / 8.0);
    }
    Some(median(times))
}

#[cfg(not(feature = "onnx"))]
fn network_per_crop_us() -> Option<f64> {
    None
}

fn main() {
    let t8 = bench_object(8);
    let t11 = bench_object(11);
    println!("features + detector per object: {t8:.3} µs (8 keypoints, 72 features), {t11:.3} µs (11 keypoints, 132 features)  [target ≤ 2 µs]");
    if let Some(net) = network_per_crop_us() {
        println!("keypoint network per crop (batch 8, 2 threads): {net:.1} µs");
        println!("ratio (features + detector) / network: {:.4} % (11 keypoints)  [target ≤ 0.1 %; the paper's overhead: 13 %]", 100.0 * t11 / net);
    }
}
