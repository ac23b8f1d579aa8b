//! The synth's ground truth checked against itself, on tiny runs made inside the tests: model
//! vertices at the GT pose fall inside `mask`, `visib_fract` is the `mask_visib` / `mask` ratio,
//! rendered depth lies on the model surface at the GT pose, the reader reads it all back, and
//! the same seed gives the same bytes (in any scene order).
//!
//! They need a graphics adapter (lavapipe without a GPU: `launch-free-scripts/env-render.sh`).
//! Without one they fail loudly, never skip.
#![cfg(feature = "render")]

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use metapose::bop::{BopDataset, ReadOptions};
use metapose::mesh::Mesh;
use metapose::synth::{self, SynthConfig};
use nalgebra::{Point2, Vector3};

fn models() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("models")
}

fn config(out: &Path, seed: u64) -> SynthConfig {
    let mut c = SynthConfig::new(out);
    c.models_dir = models();
    c.scenes = 2;
    c.images_per_scene = 2;
    c.seed = seed;
    c.motion_blur_fraction = 0.5;
    c
}

fn generate(cfg: &SynthConfig) -> synth::SynthReport {
    match synth::generate(cfg) {
        Ok(r) => r,
        Err(e) => panic!(
            "synth failed: {e}\nThe synth tests need a graphics adapter. Without a GPU run \
             `source launch-free-scripts/env-render.sh` (installs lavapipe) and retry."
        ),
    }
}

/// The shared tiny dataset (2 scenes × 2 images, seed 7).
fn dataset() -> &'static (tempfile::TempDir, synth::SynthReport) {
    static D: OnceLock<(tempfile::TempDir, synth::SynthReport)> = OnceLock::new();
    D.get_or_init(|| {
        let tmp = tempfile::tempdir().unwrap();
        let report = generate(&config(tmp.path(), 7));
        (tmp, report)
    })
}

fn root() -> &'static Path {
    dataset().0.path()
}

fn meshes() -> BTreeMap<u32, Mesh> {
    let info = BopDataset::open(root(), "test")
        .unwrap()
        .models_info()
        .unwrap();
    info.keys()
        .map(|&id| {
            let p = root().join("models").join(format!("obj_{id:06}.ply"));
            (id, Mesh::load_ply(&p).unwrap())
        })
        .collect()
}

fn frames() -> Vec<metapose::bop::BopFrame> {
    BopDataset::open(root(), "test")
        .unwrap()
        .frames(ReadOptions {
            depth: true,
            masks: true,
            scenes: None,
        })
        .map(|f| f.unwrap())
        .collect()
}

#[test]
fn the_reader_reads_the_synth_output() {
    let (_, report) = dataset();
    let ds = BopDataset::open(root(), "test").unwrap();
    assert_eq!(ds.scene_ids(), &[0, 1]);
    let fr = frames();
    assert_eq!(fr.len(), 4);
    let n: usize = fr.iter().map(|f| f.instances.len()).sum();
    assert_eq!(n as u64, report.instances);
    assert!(n >= 4, "too few instances: {n}");
    for f in &fr {
        assert_eq!(f.image.dimensions(), (640, 480));
        assert_eq!(f.depth_scale, Some(0.1));
        assert!((f.intrinsics.fx - 572.4114).abs() < 30.0);
        assert!(f.world_to_camera.is_some());
        for i in &f.instances {
            assert!(i.info.is_some() && i.mask.is_some() && i.mask_visib.is_some());
        }
    }
    let targets = ds.test_targets().unwrap().unwrap();
    assert_eq!(targets.len(), n);
    assert!(root().join("models/keypoints.yaml").exists());
    assert_eq!(ds.models_info().unwrap().len(), 8);
    let hist: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(root().join("test/occlusion_histogram.json")).unwrap(),
    )
    .unwrap();
    assert_eq!(hist["instances"], n as u64);
}

#[test]
fn visib_fract_is_the_mask_ratio() {
    let count = |m: &image::GrayImage| m.pixels().filter(|p| p.0[0] > 0).count() as u64;
    for f in frames() {
        for i in &f.instances {
            let info = i.info.as_ref().unwrap();
            let (m, mv) = (i.mask.as_ref().unwrap(), i.mask_visib.as_ref().unwrap());
            let (nm, nv) = (count(m), count(mv));
            assert_eq!(nv, info.px_count_visib);
            assert!(nm <= info.px_count_all);
            assert!(info.px_count_valid <= nm);
            // mask_visib ⊆ mask.
            assert!(m
                .pixels()
                .zip(mv.pixels())
                .all(|(a, b)| b.0[0] == 0 || a.0[0] > 0));
            let ratio = info.px_count_visib as f64 / info.px_count_all as f64;
            assert!((info.visib_fract - ratio).abs() < 1e-12);
            if nm == info.px_count_all {
                // Not truncated: exactly |mask_visib| / |mask|.
                assert!((info.visib_fract - nv as f64 / nm as f64).abs() < 1e-12);
                if nv > 0 {
                    let (mut lo, mut hi) = ((u32::MAX, u32::MAX), (0, 0));
                    for (x, y, p) in m.enumerate_pixels() {
                        if p.0[0] > 0 {
                            lo = (lo.0.min(x), lo.1.min(y));
                            hi = (hi.0.max(x), hi.1.max(y));
                        }
                    }
                    let b = [lo.0, lo.1, hi.0 - lo.0, hi.1 - lo.1].map(i64::from);
                    assert_eq!(info.bbox_obj, b);
                }
            } else {
                // Truncated: the box reaches past the image.
                let b = info.bbox_obj;
                assert!(
                    nv == 0 || b[0] < 0 || b[1] < 0 || b[0] + b[2] >= 640 || b[1] + b[3] >= 480,
                    "{b:?}"
                );
            }
        }
    }
}

#[test]
fn visible_vertices_project_inside_the_mask() {
    let meshes = meshes();
    let (mut visible, mut inside) = (0usize, 0usize);
    for f in frames() {
        let depth = f.depth.as_ref().unwrap();
        for i in &f.instances {
            let mask = i.mask.as_ref().unwrap();
            let mut vis_i = 0usize;
            let mut in_i = 0usize;
            for v in meshes[&i.obj_id].vertices_mm() {
                let p = i.pose.transform(&v);
                let Some(px) = f.intrinsics.project(&p) else {
                    continue;
                };
                let (u, w) = (px.x.round(), px.y.round());
                if u < 0.0 || w < 0.0 || u >= 640.0 || w >= 480.0 {
                    continue;
                }
                let d = f64::from(depth.get(u as u32, w as u32).unwrap());
                // Visible in depth: the surface seen at that pixel is this vertex's (within a
                // tolerance that allows for the slope across a pixel).
                if d <= 0.0 || (d - p.z).abs() > 1.5 + 0.001 * p.z {
                    continue;
                }
                vis_i += 1;
                if mask.get_pixel(u as u32, w as u32).0[0] > 0 {
                    in_i += 1;
                }
            }
            assert!(
                vis_i == 0 || in_i as f64 >= 0.9 * vis_i as f64,
                "scene {} im {} inst {}: {in_i} of {vis_i}",
                f.scene_id,
                f.im_id,
                i.inst
            );
            visible += vis_i;
            inside += in_i;
        }
    }
    eprintln!("{inside} of {visible} visible vertices inside the mask");
    assert!(visible > 200, "only {visible} visible vertices");
    assert!(
        inside as f64 >= 0.99 * visible as f64,
        "{inside} of {visible} visible vertices inside the mask"
    );
}

/// Closest distance from p to triangle abc (Ericson, Real-Time Collision Detection, 5.1.5).
fn point_triangle_distance(
    p: Vector3<f64>,
    a: Vector3<f64>,
    b: Vector3<f64>,
    c: Vector3<f64>,
) -> f64 {
    let (ab, ac, ap) = (b - a, c - a, p - a);
    let (d1, d2) = (ab.dot(&ap), ac.dot(&ap));
    if d1 <= 0.0 && d2 <= 0.0 {
        return (p - a).norm();
    }
    let bp = p - b;
    let (d3, d4) = (ab.dot(&bp), ac.dot(&bp));
    if d3 >= 0.0 && d4 <= d3 {
        return (p - b).norm();
    }
    let vc = d1 * d4 - d3 * d2;
    if vc <= 0.0 && d1 >= 0.0 && d3 <= 0.0 {
        let v = d1 / (d1 - d3);
        return (p - (a + v * ab)).norm();
    }
    let cp = p - c;
    let (d5, d6) = (ab.dot(&cp), ac.dot(&cp));
    if d6 >= 0.0 && d5 <= d6 {
        return (p - c).norm();
    }
    let vb = d5 * d2 - d1 * d6;
    if vb <= 0.0 && d2 >= 0.0 && d6 <= 0.0 {
        let w = d2 / (d2 - d6);
        return (p - (a + w * ac)).norm();
    }
    let va = d3 * d6 - d5 * d4;
    if va <= 0.0 && (d4 - d3) >= 0.0 && (d5 - d6) >= 0.0 {
        let w = (d4 - d3) / ((d4 - d3) + (d5 - d6));
        return (p - (b + w * (c - b))).norm();
    }
    let denom = 1.0 / (va + vb + vc);
    let (v, w) = (vb * denom, vc * denom);
    (p - (a + ab * v + ac * w)).norm()
}

#[test]
fn depth_lies_on_the_model_surface_at_the_gt_pose() {
    let meshes = meshes();
    let mut checked = 0usize;
    let mut worst = 0.0f64;
    for f in frames() {
        let depth = f.depth.as_ref().unwrap();
        for i in &f.instances {
            let mesh = &meshes[&i.obj_id];
            let tris: Vec<[Vector3<f64>; 3]> = mesh
                .triangles
                .iter()
                .map(|t| t.map(|k| Vector3::from(mesh.positions_mm[k as usize].map(f64::from))))
                .collect();
            let mv = i.mask_visib.as_ref().unwrap();
            let pixels: Vec<(u32, u32)> = mv
                .enumerate_pixels()
                .filter(|(_, _, p)| p.0[0] > 0)
                .map(|(x, y, _)| (x, y))
                .collect();
            // Interior pixels only (all four neighbours visible): at a silhouette edge the
            // pixel centre may see a grazing facet.
            let interior: Vec<_> = pixels
                .iter()
                .copied()
                .filter(|&(x, y)| {
                    x > 0
                        && y > 0
                        && x < 639
                        && y < 479
                        && [(x - 1, y), (x + 1, y), (x, y - 1), (x, y + 1)]
                            .iter()
                            .all(|&(a, b)| mv.get_pixel(a, b).0[0] > 0)
                })
                .collect();
            let step = (interior.len() / 25).max(1);
            for &(x, y) in interior.iter().step_by(step) {
                let z = f64::from(depth.get(x, y).unwrap());
                assert!(z > 0.0);
                let p_cam = f
                    .intrinsics
                    .back_project(Point2::new(f64::from(x), f64::from(y)), z);
                let p_model = i.pose.rotation.transpose() * (p_cam - i.pose.translation_mm);
                let d = tris
                    .iter()
                    .map(|t| point_triangle_distance(p_model, t[0], t[1], t[2]))
                    .fold(f64::INFINITY, f64::min);
                worst = worst.max(d);
                assert!(
                    d < 1.0,
                    "scene {} im {} inst {} pixel ({x}, {y}): {d:.3} mm off the surface",
                    f.scene_id,
                    f.im_id,
                    i.inst
                );
                checked += 1;
            }
        }
    }
    assert!(checked > 50, "only {checked} pixels checked");
    eprintln!("{checked} pixels, worst {worst:.3} mm");
}

fn files(dir: &Path) -> BTreeMap<PathBuf, Vec<u8>> {
    let mut out = BTreeMap::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else {
                out.insert(
                    p.strip_prefix(dir).unwrap().to_path_buf(),
                    std::fs::read(&p).unwrap(),
                );
            }
        }
    }
    out
}

#[test]
fn same_seed_same_bytes_in_any_scene_order() {
    let a = files(root());
    // The same seed again, but only scene 1, generated first.
    let tmp = tempfile::tempdir().unwrap();
    let mut cfg = config(tmp.path(), 7);
    cfg.first_scene_id = 1;
    cfg.scenes = 1;
    generate(&cfg);
    let b = files(tmp.path());
    let mut compared = 0;
    for (p, bytes) in &b {
        let s = p.to_string_lossy();
        if s.starts_with("test/000001/") || s.starts_with("models/") || s == "camera.json" {
            assert_eq!(a.get(p), Some(bytes), "{s} differs");
            compared += 1;
        }
    }
    assert!(compared > 10, "{compared}");

    // A full rerun with the seed: every file identical. Another seed: images and GT differ.
    let tmp2 = tempfile::tempdir().unwrap();
    generate(&config(tmp2.path(), 7));
    assert_eq!(files(tmp2.path()), a);
    let tmp3 = tempfile::tempdir().unwrap();
    generate(&config(tmp3.path(), 8));
    let c = files(tmp3.path());
    for f in ["test/000000/rgb/000000.png", "test/000000/scene_gt.json"] {
        assert_ne!(a.get(Path::new(f)), c.get(Path::new(f)), "{f}");
    }
}

#[test]
fn cli_writes_a_dataset_and_reports_the_histogram() {
    let tmp = tempfile::tempdir().unwrap();
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_metapose"))
        .args(["synth", "--out"])
        .arg(tmp.path())
        .args([
            "--scenes",
            "1",
            "--images-per-scene",
            "1",
            "--seed",
            "3",
            "--models",
        ])
        .arg(models())
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(stdout.contains("| 0-20% | 60 %"), "{stdout}");
    assert!(tmp.path().join("test/000000/rgb/000000.png").exists());
    assert!(tmp.path().join("test_targets_bop19.json").exists());

    // Bad input: a models folder without models_info.json names the file.
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_metapose"))
        .args(["synth", "--out"])
        .arg(tmp.path().join("x"))
        .args(["--models"])
        .arg(tmp.path())
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("models_info.json"));
}

#[test]
fn a_sequence_moves_the_camera_smoothly_around_objects_that_stay_put() {
    let tmp = tempfile::tempdir().unwrap();
    let mut cfg = config(tmp.path(), 11);
    cfg.scenes = 3;
    cfg.images_per_scene = 6;
    cfg.sequence = true;
    generate(&cfg);
    let frames: Vec<_> = BopDataset::open(tmp.path(), "test")
        .unwrap()
        .frames(ReadOptions::default())
        .map(|f| f.unwrap())
        .collect();
    assert_eq!(frames.len(), 18);
    for pair in frames.windows(2).filter(|w| w[0].scene_id == w[1].scene_id) {
        let (a, b) = (&pair[0], &pair[1]);
        let (wa, wb) = (
            a.world_to_camera.expect("camera pose"),
            b.world_to_camera.expect("camera pose"),
        );
        // Consecutive frames, 1/15 s apart: a small step of the camera.
        let turn = metapose::geometry::rotation_error_deg(&wa.rotation, &wb.rotation);
        let (ca, cb) = (wa.inverse().translation_mm, wb.inverse().translation_mm);
        assert!(
            turn < 4.0,
            "scene {} turns {turn}° between frames",
            a.scene_id
        );
        assert!(
            (ca - cb).norm() < 80.0,
            "camera moves {} mm",
            (ca - cb).norm()
        );
        assert!(turn > 0.0 || (ca - cb).norm() > 0.0, "the camera moves");
        // Every object seen in both frames has one pose in the world.
        for ga in &a.instances {
            let Some(gb) = b.instances.iter().find(|g| g.obj_id == ga.obj_id) else {
                continue;
            };
            let in_world_a = wa.inverse().compose(&ga.pose);
            let in_world_b = wb.inverse().compose(&gb.pose);
            assert!(
                metapose::geometry::rotation_error_deg(&in_world_a.rotation, &in_world_b.rotation)
                    < 1e-6
            );
            assert!((in_world_a.translation_mm - in_world_b.translation_mm).norm() < 1e-6);
        }
    }
}
