//! Meta Pose-Full's render and mask consistency on the shipped network and meshes, with known
//! answers: on a clean image (the object rendered alone at the ground-truth pose), the render at
//! the ground-truth pose reproduces the image's keypoints (d_render = 0) and the network's
//! visible mask lies on the rendered silhouette; at a wrong pose both consistencies drop.
//!
//! Needs a graphics adapter (lavapipe: `launch-free-scripts/env-render.sh`) and onnxruntime.
#![cfg(all(feature = "render", feature = "onnx"))]

mod common;

use metapose::camera::Intrinsics;
use metapose::geometry::{axis_angle, Pose};
use metapose::keypoints::{CropRequest, KeypointModel, KeypointNetwork, RgbView};
use metapose::mesh::Mesh;
use metapose::render::{Instance, Light, Renderer, View};
use metapose::render_check::{CheckInput, Observed, RenderChecker};
use nalgebra::Vector3;

const W: usize = 640;
const H: usize = 480;

fn intrinsics() -> Intrinsics {
    Intrinsics {
        fx: 572.4114,
        fy: 573.57043,
        cx: 325.2611,
        cy: 242.04899,
        skew: 0.0,
    }
}

/// The object alone at `pose` on black, and its visible box `[x, y, w, h]` (pixel centres).
fn clean_image(obj_id: u32, pose: &Pose) -> (Vec<u8>, [f64; 4]) {
    let mut r = Renderer::new(W as u32, H as u32).expect("a renderer (env-render.sh)");
    let mesh = Mesh::load_ply(&common::repo().join(format!("models/obj_{obj_id:06}.ply"))).unwrap();
    let handle = r.add_mesh(&mesh).unwrap();
    let out = r
        .render(&View {
            intrinsics: intrinsics(),
            width: W as u32,
            height: H as u32,
            instances: &[Instance {
                mesh: handle,
                pose: *pose,
                id: 1,
            }],
            light: Light::default(),
            near_mm: 1.0,
            far_mm: 100_000.0,
            background_rgb: [0, 0, 0],
            silhouette_margin_px: 0,
        })
        .unwrap();
    let (mut u0, mut v0, mut u1, mut v1) = (usize::MAX, usize::MAX, 0, 0);
    for v in 0..H {
        for u in 0..W {
            if out.ids[v * W + u] == 1 {
                (u0, v0, u1, v1) = (u0.min(u), v0.min(v), u1.max(u), v1.max(v));
            }
        }
    }
    assert!(u1 > u0 && v1 > v0, "the object is in view");
    (
        out.color.into_raw(),
        [u0 as f64, v0 as f64, (u1 - u0) as f64, (v1 - v0) as f64],
    )
}

#[test]
fn render_at_the_true_pose_is_consistent_and_a_wrong_pose_is_not() {
    let card_path = common::repo().join("models/keypoints.yaml");
    let mut net = KeypointNetwork::load(&card_path, 2).unwrap();
    assert!(net.has_masks(), "the shipped model has a mask output");
    let card = net.card().clone();
    let mut checker = RenderChecker::new(&common::repo().join("models"), &card)
        .expect("a renderer (env-render.sh)");
    let k = intrinsics();
    for (obj_id, axis) in [(2u32, [0.3, 1.0, 0.2]), (4, [1.0, 0.2, -0.4])] {
        let object = card.objects.iter().position(|o| o.id == obj_id).unwrap();
        let truth = Pose::new(
            axis_angle(Vector3::from(axis), 2.2),
            Vector3::new(15.0, -10.0, 650.0),
        );
        let (rgb, bbox) = clean_image(obj_id, &truth);
        let image = RgbView {
            width: W,
            height: H,
            stride: 3 * W,
            data: &rgb,
        };
        let request = CropRequest {
            object,
            bbox_px: bbox,
        };
        let pred = net
            .predict_with_masks(&image, &[request])
            .unwrap()
            .remove(0);
        let run = |checker: &mut RenderChecker, net: &mut KeypointNetwork, pose: &Pose| {
            checker
                .check(
                    net,
                    &CheckInput {
                        intrinsics: &k,
                        width: W,
                        height: H,
                        request,
                        obj_id,
                        pose,
                        observed: Observed::Grid(pred.mask.as_deref().unwrap()),
                        window: pred.window,
                    },
                )
                .unwrap()
                .0
        };
        let at_truth = run(&mut checker, &mut net, &truth);
        // The render at the true pose is the clean image itself: the network sees the same
        // crop and predicts the same keypoints, so d_render = 0.
        for (a, b) in pred.keypoints_px.iter().zip(&at_truth.keypoints) {
            assert!(
                (a.x - b[0]).abs() < 1e-9 && (a.y - b[1]).abs() < 1e-9,
                "{a} vs {b:?}"
            );
        }
        // The network's mask of a clean object hugs its silhouette.
        let m = at_truth.mask;
        eprintln!("object {obj_id} at the true pose: {m:?}");
        assert!(m.boundary_points > 50, "{m:?}");
        // About a heatmap cell (S/32 px) from the silhouette on average: the mask is predicted
        // on the 32 × 32 grid (the shipped head: 0.9–1.1 cells on these clean renders).
        let cell_px = pred.window.side_px / 32.0;
        eprintln!("cell {cell_px:.1} px");
        assert!(m.chamfer_px < 1.25 * cell_px, "{m:?}");
        // 25° off: the render moves, its keypoints and silhouette with it.
        let wrong = Pose::new(
            axis_angle(Vector3::new(0.0, 1.0, 0.0), 25f64.to_radians()) * truth.rotation,
            truth.translation_mm + Vector3::new(12.0, 0.0, 0.0),
        );
        let off = run(&mut checker, &mut net, &wrong);
        let shift: f64 = pred
            .keypoints_px
            .iter()
            .zip(&off.keypoints)
            .map(|(a, b)| ((a.x - b[0]).powi(2) + (a.y - b[1]).powi(2)).sqrt())
            .sum::<f64>()
            / pred.keypoints_px.len() as f64;
        eprintln!(
            "object {obj_id} 25° off: mean keypoint shift {shift:.1} px, {:?}",
            off.mask
        );
        assert!(shift > 3.0, "{shift}");
        // A 25° turn moves the render away from the observed mask: the Chamfer distance rises and
        // the coverage falls (the shipped head: can 4.24 → 4.85 px and 0.351 → 0.248, drill 7.57
        // → 8.15 px and 0.293 → 0.187). The head's grid is 32 × 32, so the rise is a fraction of
        // a cell.
        assert!(
            off.mask.chamfer_px > m.chamfer_px && off.mask.coverage < m.coverage,
            "{:?} vs {m:?}",
            off.mask
        );
    }
}

#[test]
fn a_model_without_masks_is_refused_with_a_reason() {
    let card = common::repo().join("tests/fixtures/keypoints/tiny.yaml");
    let mut net = KeypointNetwork::load(&card, 1).unwrap();
    assert!(!net.has_masks());
    let rgb = vec![0u8; 3 * 64 * 64];
    let err = net
        .predict_with_masks(
            &RgbView {
                width: 64,
                height: 64,
                stride: 192,
                data: &rgb,
            },
            &[CropRequest {
                object: 0,
                bbox_px: [10.0, 10.0, 20.0, 20.0],
            }],
        )
        .unwrap_err();
    assert!(err.to_string().contains("train/train_mask.py"), "{err}");
}

/// An external segmenter's masks: `bag from-bop --masks` writes the detections' visible masks
/// as label images; `replay --full --masks` uses them instead of the mask head for every
/// render check, and the masks agree with renders at good poses far better than at bad ones.
#[test]
fn segmenter_masks_replace_the_mask_head() {
    let dir = std::env::temp_dir().join(format!("metapose-segmenter-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let data = dir.join("data");
    let p = |x: &std::path::Path| x.to_str().unwrap().to_string();
    common::metapose(
        &[
            "synth",
            "--out",
            &p(&data),
            "--split",
            "test",
            "--scenes",
            "1",
            "--images-per-scene",
            "6",
            "--seed",
            "5",
            "--models",
            &p(&common::repo().join("models")),
        ],
        b"",
    );
    let bag = dir.join("masks.mcap");
    common::metapose(
        &[
            "bag",
            "from-bop",
            "--dataset",
            &p(&data),
            "--out",
            &p(&bag),
            "--compressed",
            "--masks",
        ],
        b"",
    );
    let run = |name: &str, extra: &[&str]| -> Vec<serde_json::Value> {
        let report = dir.join(name);
        let repo = common::repo();
        let mut args = vec![
            "replay".to_string(),
            p(&bag),
            "--out".into(),
            p(&dir.join(format!("{name}.mcap"))),
            "--no-overlays".into(),
            "--full".into(),
            "--model".into(),
            p(&repo.join("models/keypoints.yaml")),
            "--meshes".into(),
            p(&repo.join("models")),
            "--detectors".into(),
            p(&repo.join("config/detectors-full")),
            "--dataset".into(),
            p(&data),
            "--report".into(),
            p(&report),
        ];
        args.extend(extra.iter().map(|s| s.to_string()));
        let args: Vec<&str> = args.iter().map(String::as_str).collect();
        common::metapose(&args, b"");
        std::fs::read_to_string(report.join("records.jsonl"))
            .unwrap()
            .lines()
            .map(|l| serde_json::from_str(l).unwrap())
            .collect()
    };
    let with = run("segmenter", &["--masks"]);
    let without = run("head", &[]);
    let sources = |recs: &[serde_json::Value]| -> Vec<String> {
        recs.iter()
            .filter(|r| r["render"].is_object())
            .map(|r| r["render"]["mask"]["source"].as_str().unwrap().to_string())
            .collect()
    };
    let (s_with, s_without) = (sources(&with), sources(&without));
    assert!(!s_with.is_empty());
    assert!(s_with.iter().all(|s| s == "segmenter"), "{s_with:?}");
    assert!(s_without.iter().all(|s| s == "head"), "{s_without:?}");
    // Same keypoints and poses either way: only the observed mask differs.
    assert_eq!(s_with.len(), s_without.len());
    // With the true visible masks, the better half of the poses (by rotation error) has a
    // smaller Chamfer distance to its render than the worse half, on average.
    let mut scored: Vec<(f64, f64)> = with
        .iter()
        .filter(|r| r["render"].is_object())
        .map(|r| {
            (
                r["rot_err_deg"].as_f64().unwrap(),
                r["render"]["mask"]["chamfer_px"].as_f64().unwrap(),
            )
        })
        .collect();
    assert!(scored.len() >= 4, "{} render checks", scored.len());
    scored.sort_by(|a, b| a.0.total_cmp(&b.0));
    let half = scored.len() / 2;
    let mean = |v: &[(f64, f64)]| v.iter().map(|x| x.1).sum::<f64>() / v.len() as f64;
    let (good, bad) = (mean(&scored[..half]), mean(&scored[scored.len() - half..]));
    eprintln!(
        "segmenter masks: Chamfer {good:.2} px over the {half} best poses (rotation error ≤ {:.1}°), {bad:.2} px over the {half} worst (≥ {:.1}°)",
        scored[half - 1].0,
        scored[scored.len() - half].0
    );
    assert!(good < bad, "{good} vs {bad}");
    std::fs::remove_dir_all(&dir).unwrap();
}
