//! The keypoint network per crop, Rust (crop + ort inference + decode) beside Python
//! onnxruntime (inference alone) on the same model, 2 threads each, in one run.
//!
//! `cargo bench --bench keypoints` loads `models/keypoints.yaml` (or `$METAPOSE_CARD`), times `KeypointNetwork::predict`
//! on a 640×480 image with 1 and 8 boxes (median of 30 runs), then asks the Python peer
//! (`tests/interop/onnx_peer.py bench`) for onnxruntime's median at the same batch sizes.
//! With a mask output it also times `predict_with_masks` (the mask head on top).

use std::io::Write;
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::Instant;

use metapose::keypoints::{CropRequest, KeypointModel, KeypointNetwork, RgbView};

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn python_ms(model: &Path, batch: usize) -> f64 {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let py = std::env::var("METAPOSE_PYTHON")
        .unwrap_or_else(|_| root.join(".venv/bin/python").display().to_string());
    let mut child = Command::new(py)
        .arg(root.join("tests/interop/onnx_peer.py"))
        .arg("bench")
        .arg(model)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .spawn()
        .expect("python starts (run launch-free-scripts/setup.sh)");
    child
        .stdin
        .take()
        .expect("piped")
        .write_all(format!("{{\"batch\": {batch}, \"rounds\": 30}}").as_bytes())
        .expect("stdin");
    let out = child.wait_with_output().expect("python runs");
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).expect("bench json");
    v["median_ms"].as_f64().expect("median")
}

fn main() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let card = std::env::var_os("METAPOSE_CARD").map_or_else(
        || root.join("models/keypoints.yaml"),
        std::path::PathBuf::from,
    );
    let mut net = KeypointNetwork::load(&card, 2).expect("models/keypoints.yaml loads");
    let model = card.parent().unwrap_or(root).join(&net.card().model);
    let (w, h) = (640usize, 480usize);
    let data: Vec<u8> = (0..w * h * 3).map(|i| ((i * 7919) % 251) as u8).collect();
    let image = RgbView {
        width: w,
        height: h,
        stride: 3 * w,
        data: &data,
    };
    let objects = net.card().objects.len();
    for batch in [1usize, 8] {
        let requests: Vec<CropRequest> = (0..batch)
            .map(|i| CropRequest {
                object: i % objects,
                bbox_px: [40.0 + 60.0 * i as f64, 100.0 + 10.0 * i as f64, 90.0, 120.0],
            })
            .collect();
        net.predict(&image, &requests).expect("warm-up");
        let mut times = Vec::new();
        for _ in 0..30 {
            let t0 = Instant::now();
            std::hint::black_box(net.predict(&image, &requests).expect("predict"));
            times.push(t0.elapsed().as_secs_f64() * 1e3);
        }
        let rust = median(times);
        let py = python_ms(&model, batch);
        println!(
            "batch {batch}: Rust crop+inference+decode {:.2} ms/crop ({rust:.2} ms/run); Python onnxruntime inference {:.2} ms/crop ({py:.2} ms/run); ratio {:.3}",
            rust / batch as f64,
            py / batch as f64,
            rust / py
        );
        if net.has_masks() {
            // Meta Pose-Full also runs the mask head; the plain path does not pay for it.
            let mut times = Vec::new();
            for _ in 0..30 {
                let t0 = Instant::now();
                std::hint::black_box(net.predict_with_masks(&image, &requests).expect("predict"));
                times.push(t0.elapsed().as_secs_f64() * 1e3);
            }
            let with = median(times);
            println!(
                "batch {batch}: Rust with the mask head {:.2} ms/crop ({with:.2} ms/run; {:.3} x heatmaps only)",
                with / batch as f64,
                with / rust
            );
        }
    }
}
