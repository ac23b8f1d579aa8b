//! Interop with scikit-learn (pinned in `tests/interop/requirements.txt`): metrics equal to
//! 1e-12 on random data with ties and on degenerate data, logistic-regression coefficients
//! within 1e-4 of `LogisticRegression(C=1)` on the same standardised data, and the
//! `metapose metrics` command agreeing with both.

mod common;

use metapose::detector::{Detector, TrainingInfo};
use metapose::metrics::{auprc, auroc, Confusion};
use rand::{Rng, SeedableRng};
use serde_json::{json, Value};

fn sklearn(mode: &str, req: &Value) -> Value {
    serde_json::from_str(&common::python_peer(
        "sklearn_peer.py",
        &[mode],
        req.to_string().as_bytes(),
    ))
    .unwrap()
}

fn close(a: f64, b: &Value, tol: f64, what: &str) {
    let b = b
        .as_f64()
        .unwrap_or_else(|| panic!("{what}: sklearn gave {b}"));
    assert!((a - b).abs() <= tol, "{what}: metapose {a} vs sklearn {b}");
}

#[test]
fn metrics_equal_sklearn_with_ties_and_degenerate_data() {
    let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(42);
    let mut cases: Vec<(Vec<bool>, Vec<f64>)> = Vec::new();
    for &(n, levels, rate) in &[
        (50, 5, 0.3),
        (400, 20, 0.5),
        (1000, 1000, 0.1),
        (7, 2, 0.5),
        (300, 3, 0.8),
    ] {
        let labels: Vec<bool> = (0..n).map(|_| rng.random_bool(rate)).collect();
        // Scores correlated with labels, quantised to `levels` values so that ties abound.
        let scores: Vec<f64> = labels
            .iter()
            .map(|&l| {
                let s: f64 = rng.random::<f64>() * 0.7 + if l { 0.3 } else { 0.0 };
                (s * levels as f64).floor() / levels as f64
            })
            .collect();
        cases.push((labels, scores));
    }
    // Degenerate: one class only, all scores tied.
    cases.push((vec![true; 20], (0..20).map(|i| i as f64).collect()));
    cases.push((vec![false; 20], (0..20).map(|i| i as f64).collect()));
    cases.push((vec![true, false, true, false], vec![0.5; 4]));
    for (labels, scores) in &cases {
        let predicted: Vec<bool> = scores.iter().map(|&s| s >= 0.5).collect();
        let req = json!({
            "labels": labels.iter().map(|&l| u8::from(l)).collect::<Vec<_>>(),
            "scores": scores,
            "predicted": predicted.iter().map(|&l| u8::from(l)).collect::<Vec<_>>(),
        });
        let sk = sklearn("metrics", &req);
        let roc = auroc(labels, scores).unwrap();
        if sk["auroc"].is_null() {
            assert!(roc.is_nan(), "sklearn says undefined, metapose {roc}");
        } else {
            close(roc, &sk["auroc"], 1e-12, "auroc");
        }
        close(auprc(labels, scores).unwrap(), &sk["auprc"], 1e-12, "auprc");
        let c = Confusion::new(labels, &predicted);
        close(c.accuracy(), &sk["accuracy"], 1e-12, "accuracy");
        close(c.f1(), &sk["f1"], 1e-12, "f1");
    }
}

#[test]
fn logistic_regression_matches_sklearn() {
    let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(5);
    for &(n, d) in &[(200, 3), (600, 20), (300, 110)] {
        let x: Vec<Vec<f64>> = (0..n)
            .map(|_| {
                (0..d)
                    .map(|j| rng.random::<f64>() * (j + 1) as f64 + j as f64)
                    .collect()
            })
            .collect();
        let labels: Vec<bool> = x
            .iter()
            .map(|r| {
                let z: f64 = r
                    .iter()
                    .enumerate()
                    .map(|(j, v)| v * ((j % 3) as f64 - 1.0) / (j + 1) as f64)
                    .sum();
                z + rng.random::<f64>() * 2.0 - 1.0 > 0.0
            })
            .collect();
        let names = (0..d).map(|j| format!("f{j}")).collect();
        let det = Detector::train("obj", 5.0, names, &x, &labels, TrainingInfo::default()).unwrap();
        let sk = sklearn(
            "lr",
            &json!({"X": x, "y": labels.iter().map(|&l| u8::from(l)).collect::<Vec<_>>(), "C": 1.0}),
        );
        for j in 0..d {
            close(det.mean[j], &sk["mean"][j], 1e-12, "mean");
            close(det.scale[j], &sk["scale"][j], 1e-12, "scale");
            close(
                det.weights[j],
                &sk["coef"][j],
                1e-4,
                &format!("coef[{j}] (n {n}, d {d})"),
            );
        }
        close(det.bias, &sk["intercept"], 1e-4, "intercept");
    }
}

#[test]
fn metrics_command_matches_sklearn() {
    let labels = [1, 0, 1, 1, 0, 0, 1, 0, 0, 1];
    let scores = [0.9, 0.8, 0.8, 0.3, 0.3, 0.1, 0.65, 0.2, 0.8, 0.05];
    let mut csv = String::from("label,score\n");
    for (l, s) in labels.iter().zip(scores) {
        csv += &format!("{l},{s}\n");
    }
    let out: Value = serde_json::from_str(&common::metapose(&["metrics"], csv.as_bytes())).unwrap();
    let sk = sklearn(
        "metrics",
        &json!({"labels": labels, "scores": scores, "predicted": labels}),
    );
    assert_eq!(out["n"], 10);
    assert_eq!(out["positives"], 5);
    close(out["auroc"].as_f64().unwrap(), &sk["auroc"], 1e-12, "auroc");
    close(out["auprc"].as_f64().unwrap(), &sk["auprc"], 1e-12, "auprc");
}
