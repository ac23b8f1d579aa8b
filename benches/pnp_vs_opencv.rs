//! PnP RANSAC speed, metapose beside OpenCV on the same problems in one run.
//!
//! `cargo bench --bench pnp_vs_opencv` generates 1000 LM-O-shaped problems with the OpenCV peer
//! (`tests/interop/opencv_peer.py problems`), times `metapose::pnp::solve_ransac` on each of them
//! (single thread, 5 rounds) and `cv2.solvePnPRansac` (P3P, 100 iterations, 8 px, 0.99,
//! `cv2.setNumThreads(1)`, 5 rounds) on the same problems, alternating, and prints medians and
//! the ratio. OpenCV's figure includes the Python binding's call overhead, which the peer
//! measures separately and prints.

use std::path::Path;
use std::process::{Command, Stdio};
use std::time::Instant;

use metapose::camera::Intrinsics;
use metapose::pnp::{solve_ransac, PnpParams, PnpProblem};
use nalgebra::{Point2, Vector3};
use serde_json::Value;

struct Problem {
    k: Intrinsics,
    object: Vec<Vector3<f64>>,
    image: Vec<Point2<f64>>,
}

fn python() -> String {
    std::env::var("METAPOSE_PYTHON").unwrap_or_else(|_| {
        let venv = Path::new(env!("CARGO_MANIFEST_DIR")).join(".venv/bin/python");
        if venv.exists() {
            venv.display().to_string()
        } else {
            "python3".into()
        }
    })
}

fn peer(args: &[&str], stdin: &str) -> String {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/interop/opencv_peer.py");
    let mut child = Command::new(python())
        .arg(script)
        .args(args)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .spawn()
        .expect("python starts (run launch-free-scripts/setup.sh)");
    use std::io::Write;
    child
        .stdin
        .take()
        .expect("piped")
        .write_all(stdin.as_bytes())
        .expect("stdin");
    let out = child.wait_with_output().expect("python runs");
    assert!(out.status.success(), "OpenCV peer failed");
    String::from_utf8(out.stdout).expect("utf-8")
}

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

fn main() {
    let text = peer(&["problems", "--n", "1000", "--seed", "11"], "");
    let problems: Vec<Problem> = text
        .lines()
        .map(|l| {
            let v: Value = serde_json::from_str(l).expect("problem json");
            let f = |v: &Value| v.as_f64().expect("number");
            let k: Vec<f64> = v["K"].as_array().expect("K").iter().map(f).collect();
            Problem {
                k: Intrinsics::from_k(&k.try_into().expect("9 values")).expect("valid K"),
                object: v["object_points"]
                    .as_array()
                    .expect("object points")
                    .iter()
                    .map(|p| Vector3::new(f(&p[0]), f(&p[1]), f(&p[2])))
                    .collect(),
                image: v["image_points"]
                    .as_array()
                    .expect("image points")
                    .iter()
                    .map(|p| Point2::new(f(&p[0]), f(&p[1])))
                    .collect(),
            }
        })
        .collect();
    let params = PnpParams::default();
    let rounds = 5;
    let mut ours_round_means = Vec::new();
    let mut ours_per_problem = vec![Vec::new(); problems.len()];
    let mut cv_round_means = Vec::new();
    let mut cv_medians = Vec::new();
    let mut overhead = 0.0;
    let mut cv_version = String::new();
    for _ in 0..rounds {
        let mut total = 0.0;
        for (i, p) in problems.iter().enumerate() {
            let t0 = Instant::now();
            let sol = solve_ransac(
                &PnpProblem {
                    intrinsics: &p.k,
                    object_points_mm: &p.object,
                    image_points_px: &p.image,
                    weights: None,
                },
                &params,
            );
            let us = t0.elapsed().as_secs_f64() * 1e6;
            std::hint::black_box(&sol);
            total += us;
            ours_per_problem[i].push(us);
        }
        ours_round_means.push(total / problems.len() as f64);
        // OpenCV, one round, on the same problems, right after.
        let cv: Value =
            serde_json::from_str(&peer(&["bench", "--rounds", "1"], &text)).expect("bench json");
        cv_round_means.push(cv["round_mean_us"][0].as_f64().expect("mean"));
        cv_medians.push(cv["median_of_problem_medians_us"].as_f64().expect("median"));
        overhead = cv["binding_overhead_us"].as_f64().expect("overhead");
        cv_version = cv["opencv"].as_str().unwrap_or("?").to_string();
    }
    let mut per_problem_medians: Vec<f64> =
        ours_per_problem.iter_mut().map(|v| median(v)).collect();
    let ours_median = median(&mut per_problem_medians);
    let ours_mean = median(&mut ours_round_means);
    let cv_mean = median(&mut cv_round_means);
    let cv_median = median(&mut cv_medians);
    println!("PnP RANSAC on 1000 LM-O-shaped problems (6–11 points, ≤ 40 % outliers), single thread, {rounds} alternating rounds");
    println!("  metapose           : mean {ours_mean:8.2} µs/problem, median {ours_median:8.2} µs/problem");
    println!("  OpenCV {cv_version:<11} : mean {cv_mean:8.2} µs/problem, median {cv_median:8.2} µs/problem (Python call overhead ≈ {overhead:.2} µs)");
    println!(
        "  ratio metapose / OpenCV: mean {:.3}×, median {:.3}×; against OpenCV minus call overhead: mean {:.3}×",
        ours_mean / cv_mean,
        ours_median / cv_median,
        ours_mean / (cv_mean - overhead)
    );
}
