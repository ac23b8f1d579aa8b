//! Synth throughput: images per second for 640 × 480 scenes with 8 target objects (plus table,
//! clutter, view probing, post-processing and PNG writing), written to a temporary folder.
//!
//! `cargo bench --bench synth` (needs a graphics adapter: lavapipe without a GPU, see
//! `launch-free-scripts/env-render.sh`). Environment: `SYNTH_BENCH_SCENES` (default 4),
//! `SYNTH_BENCH_IMAGES` (per scene, default 10).

use std::path::Path;

use metapose::synth::{self, SynthConfig};

fn env(name: &str, default: u32) -> u32 {
    std::env::var(name)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

fn main() {
    let scenes = env("SYNTH_BENCH_SCENES", 4);
    let images = env("SYNTH_BENCH_IMAGES", 10);
    let models = Path::new(env!("CARGO_MANIFEST_DIR")).join("models");
    for (label, candidates) in [
        ("with view probing (default, 6 candidates)", 6),
        ("without probing", 1),
    ] {
        let tmp = tempfile::tempdir().expect("temp dir");
        let mut cfg = SynthConfig::new(tmp.path());
        cfg.models_dir = models.clone();
        cfg.scenes = scenes;
        cfg.images_per_scene = images;
        cfg.seed = 1;
        cfg.objects_per_scene = Some(8);
        cfg.view_candidates = candidates;
        let report = match synth::generate(&cfg) {
            Ok(r) => r,
            Err(e) => {
                eprintln!("synth bench: {e}");
                std::process::exit(1);
            }
        };
        println!(
            "synth 640x480, 8 objects, {label}: {} images in {:.2} s = {:.1} images/s (incl. startup)",
            report.images, report.seconds, report.images_per_second
        );
    }
}
