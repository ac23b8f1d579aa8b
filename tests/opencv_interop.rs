//! Interop with OpenCV (`opencv-python-headless`, pinned in `requirements.txt`): the camera
//! model agrees with `cv2.projectPoints` / `cv2.undistortPointsIter`, and `metapose pnp` is no
//! worse than `cv2.solvePnPRansac` (P3P, 100 iterations, 8 px, 0.99) on LM-O-shaped problems.

mod common;

use metapose::camera::{Camera, Intrinsics, PlumbBob};
use metapose::geometry::rotation_error_deg;
use nalgebra::{Matrix3, Point2, Vector3};
use rand::{Rng, SeedableRng};
use serde_json::{json, Value};

const K_LMO: [f64; 9] = [
    572.4114, 0.0, 325.2611, 0.0, 573.57043, 242.04899, 0.0, 0.0, 1.0,
];

#[test]
fn projection_and_undistortion_match_opencv() {
    let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(3);
    let distortions = [
        [0.0, 0.0, 0.0, 0.0, 0.0],
        [-0.28, 0.07, 0.0008, -0.0005, -0.008],
        [0.12, -0.25, -0.002, 0.0015, 0.1],
        [-0.05, 0.01, 0.0, 0.0, 0.0],
    ];
    for d in distortions {
        let cam = Camera {
            intrinsics: Intrinsics::from_k(&K_LMO).unwrap(),
            distortion: PlumbBob::from_coefficients(&d).unwrap(),
        };
        let points: Vec<[f64; 3]> = (0..300)
            .map(|_| {
                let z = rng.random_range(300.0..1500.0);
                [
                    rng.random_range(-0.5..0.5) * z,
                    rng.random_range(-0.4..0.4) * z,
                    z,
                ]
            })
            .collect();
        let pixels: Vec<[f64; 2]> = (0..300)
            .map(|_| [rng.random_range(20.0..620.0), rng.random_range(20.0..460.0)])
            .collect();
        let req = json!({"K": K_LMO, "D": d, "points_cam": points, "pixels": pixels});
        let out: Value = serde_json::from_str(&common::python_peer(
            "opencv_peer.py",
            &["camera"],
            req.to_string().as_bytes(),
        ))
        .unwrap();
        let mut worst_proj: f64 = 0.0;
        for (p, cv) in points.iter().zip(out["projected"].as_array().unwrap()) {
            let ours = cam.project(&Vector3::from(*p)).unwrap();
            let (u, v) = (cv[0].as_f64().unwrap(), cv[1].as_f64().unwrap());
            worst_proj = worst_proj.max((ours.x - u).abs().max((ours.y - v).abs()));
        }
        let mut worst_undist: f64 = 0.0;
        for (p, cv) in pixels.iter().zip(out["undistorted"].as_array().unwrap()) {
            let ours = cam.undistort_pixel(Point2::new(p[0], p[1]));
            let (u, v) = (cv[0].as_f64().unwrap(), cv[1].as_f64().unwrap());
            worst_undist = worst_undist.max((ours.x - u).abs().max((ours.y - v).abs()));
        }
        println!(
            "D = {d:?}: max |Δ| projection {worst_proj:.2e} px, undistortion {worst_undist:.2e} px"
        );
        assert!(
            worst_proj < 1e-12,
            "projection differs from OpenCV by {worst_proj} px"
        );
        assert!(
            worst_undist < 1e-12,
            "undistortion differs from OpenCV by {worst_undist} px"
        );
    }
}

/// Rotation errors (degrees, +∞ for a failed solve) of answers against the problems' truth.
fn rotation_errors(problems: &[Value], answers: &str) -> Vec<f64> {
    let answers: Vec<Value> = answers
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(answers.len(), problems.len(), "one answer per problem");
    problems
        .iter()
        .zip(&answers)
        .map(|(p, a)| {
            assert_eq!(p["id"], a["id"], "answers keep the input order");
            if a["ok"] != Value::Bool(true) {
                return f64::INFINITY;
            }
            let m = |v: &Value| {
                let f: Vec<f64> = v
                    .as_array()
                    .unwrap()
                    .iter()
                    .map(|x| x.as_f64().unwrap())
                    .collect();
                Matrix3::from_row_slice(&f)
            };
            rotation_error_deg(&m(&a["R"]), &m(&p["R_gt"]))
        })
        .collect()
}

fn percentile(sorted: &[f64], q: f64) -> f64 {
    // numpy's default (linear) percentile.
    let pos = q * (sorted.len() - 1) as f64;
    let (lo, hi) = (pos.floor() as usize, pos.ceil() as usize);
    if sorted[hi].is_infinite() || sorted[lo].is_infinite() {
        return f64::INFINITY;
    }
    sorted[lo] + (sorted[hi] - sorted[lo]) * (pos - lo as f64)
}

#[test]
fn pnp_is_no_worse_than_opencv_on_lmo_shaped_problems() {
    let problems_text = common::python_peer(
        "opencv_peer.py",
        &["problems", "--n", "1000", "--seed", "7"],
        b"",
    );
    let problems: Vec<Value> = problems_text
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(problems.len(), 1000);
    let cv = rotation_errors(
        &problems,
        &common::python_peer(
            "opencv_peer.py",
            &["solve", "--seed", "7"],
            problems_text.as_bytes(),
        ),
    );
    let ours = rotation_errors(
        &problems,
        &common::metapose(&["pnp"], problems_text.as_bytes()),
    );
    let stats = |e: &[f64]| {
        let mut s = e.to_vec();
        s.sort_by(f64::total_cmp);
        let failed = s.iter().filter(|v| v.is_infinite()).count();
        let over10 = s.iter().filter(|v| **v > 10.0).count();
        (percentile(&s, 0.5), percentile(&s, 0.95), failed, over10)
    };
    let (cv_med, cv_p95, cv_fail, cv_10) = stats(&cv);
    let (mp_med, mp_p95, mp_fail, mp_10) = stats(&ours);
    println!(
        "1000 LM-O-shaped problems (seed 7): rotation error median / p95 / failed solves / > 10°"
    );
    println!("  OpenCV solvePnPRansac P3P: {cv_med:.3}° / {cv_p95:.3}° / {cv_fail} / {cv_10}");
    println!("  metapose pnp             : {mp_med:.3}° / {mp_p95:.3}° / {mp_fail} / {mp_10}");
    assert!(
        mp_med <= cv_med,
        "median {mp_med}° worse than OpenCV's {cv_med}°"
    );
    assert!(
        mp_p95 <= cv_p95,
        "95th percentile {mp_p95}° worse than OpenCV's {cv_p95}°"
    );
    assert!(
        mp_fail <= cv_fail,
        "{mp_fail} failed solves, OpenCV {cv_fail}"
    );
}
