//! Renderer throughput on a clutter-free grid: 640×480, 8 objects of a few thousand triangles in
//! a 4×2 grid on a support plane, colour + depth + ids + one silhouette per object per image.
//! This is the renderer alone on a synth-sized frame, not `metapose synth`'s throughput: the
//! testbed's images add distractors and occluders, probe candidate views and write files.
//!
//! `cargo bench --bench render` (optionally `-- --frames N`). Meshes: the PLYs in
//! `$METAPOSE_BENCH_MODELS` or `models/obj_*.ply` when present, else procedural spheres of
//! ~3 200 triangles. Prints the adapter and the median over the frames (after a warm-up).

use std::path::PathBuf;
use std::time::Instant;

use metapose::camera::Intrinsics;
use metapose::geometry::{axis_angle, Pose};
use metapose::mesh::Mesh;
use metapose::render::{Instance, Light, Renderer, View};
use nalgebra::Vector3;

fn load_meshes() -> (Vec<Mesh>, String) {
    let dir = std::env::var_os("METAPOSE_BENCH_MODELS")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("models"));
    let mut files: Vec<PathBuf> = std::fs::read_dir(&dir)
        .map(|rd| {
            rd.filter_map(|e| e.ok().map(|e| e.path()))
                .filter(|p| {
                    p.extension().is_some_and(|e| e == "ply")
                        && p.file_name()
                            .is_some_and(|n| n.to_string_lossy().starts_with("obj_"))
                })
                .collect()
        })
        .unwrap_or_default();
    files.sort();
    let meshes: Vec<Mesh> = files
        .iter()
        .filter_map(|p| match Mesh::load_ply(p) {
            Ok(m) => Some(m),
            Err(e) => {
                eprintln!("skipping {}: {e}", p.display());
                None
            }
        })
        .collect();
    if meshes.is_empty() {
        let m = (0..8)
            .map(|i| {
                let mut s = Mesh::uv_sphere_mm(40.0 + 5.0 * i as f32, 40, 40);
                s.colors = vec![[40 + 25 * i as u8, 200 - 20 * i as u8, 120]; s.positions_mm.len()];
                s
            })
            .collect();
        (m, "procedural spheres".into())
    } else {
        (
            meshes,
            format!("{} PLYs from {}", files.len(), dir.display()),
        )
    }
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn main() {
    let frames: usize = std::env::args()
        .skip_while(|a| a != "--frames")
        .nth(1)
        .and_then(|s| s.parse().ok())
        .unwrap_or(60)
        .max(5);
    let (w, h) = (640u32, 480u32);
    let mut r = match Renderer::new(w, h) {
        Ok(r) => r,
        Err(e) => {
            eprintln!("{e}");
            std::process::exit(1);
        }
    };
    let (meshes, source) = load_meshes();
    let handles: Vec<_> = meshes
        .iter()
        .map(|m| r.add_mesh(m).expect("upload"))
        .collect();
    let mut table = Mesh::rectangle_mm(1500.0, 1500.0, 8);
    table.texture = Some(image::RgbImage::from_fn(256, 256, |x, y| {
        let c = if (x / 32 + y / 32) % 2 == 0 { 200 } else { 90 };
        image::Rgb([c, c, c - 20])
    }));
    let table_h = r.add_mesh(&table).expect("upload table");
    let tris: Vec<usize> = (0..8)
        .map(|i| meshes[i % meshes.len()].triangles.len())
        .collect();
    println!("adapter: {}", r.adapter_info());
    println!("meshes: {source}; triangles per object: {tris:?}; {w}x{h}, {frames} frames");
    let k = Intrinsics {
        fx: 572.4114,
        fy: 573.57043,
        cx: 325.2611,
        cy: 242.04899,
        skew: 0.0,
    };
    // Camera looking down at a table 800 mm away, objects on a loose 4×2 grid (some overlap).
    let tilt = axis_angle(Vector3::x(), -0.6);
    let table_t = Vector3::new(0.0, 0.0, 800.0);
    let scene = |f: usize| -> Vec<Instance> {
        let mut v = vec![Instance {
            mesh: table_h,
            pose: Pose::new(tilt, table_t),
            id: 0,
        }];
        for i in 0..8 {
            let (gx, gy) = ((i % 4) as f64 - 1.5, (i / 4) as f64 - 0.5);
            let on_table = Vector3::new(gx * 110.0, gy * 130.0, -60.0);
            let spin = axis_angle(
                Vector3::new(0.3, 1.0, 0.2 * i as f64).normalize(),
                0.1 * f as f64 + i as f64,
            );
            v.push(Instance {
                mesh: handles[i % handles.len()],
                pose: Pose::new(tilt * spin, tilt * on_table + table_t),
                id: i as u16 + 1,
            });
        }
        v
    };
    let light = Light {
        ambient: 0.35,
        diffuse: 0.65,
        direction_cam: [0.3, -0.8, -0.5],
        color: [1.0, 0.97, 0.9],
    };
    let mut run = |what: &str, f: &mut dyn FnMut(&mut Renderer, &View) -> usize| {
        let mut times = Vec::with_capacity(frames);
        let mut px = 0;
        for i in 0..frames + 3 {
            let inst = scene(i);
            let view = View {
                intrinsics: k,
                width: w,
                height: h,
                instances: &inst,
                light,
                near_mm: 50.0,
                far_mm: 5000.0,
                background_rgb: [0, 0, 0],
                silhouette_margin_px: 0,
            };
            let t0 = Instant::now();
            px = f(&mut r, &view);
            if i >= 3 {
                times.push(t0.elapsed().as_secs_f64());
            }
        }
        let med = median(times.clone());
        let min = times.iter().cloned().fold(f64::MAX, f64::min);
        println!(
            "{what:<44} median {:7.2} ms  min {:7.2} ms  -> {:6.1} images/s  ({px} labelled px)",
            med * 1e3,
            min * 1e3,
            1.0 / med
        );
        1.0 / med
    };
    run("colour+depth+ids (render)", &mut |r, v| {
        let o = r.render(v).expect("render");
        o.ids.iter().filter(|&&i| i != 0).count()
    });
    run("8 silhouettes (render_silhouettes)", &mut |r, v| {
        let s = r.render_silhouettes(v).expect("silhouettes");
        s.iter().map(|s| s.pixel_count()).sum()
    });
    run("render, then render_silhouettes", &mut |r, v| {
        let o = r.render(v).expect("render");
        let s = r.render_silhouettes(v).expect("silhouettes");
        o.ids.iter().filter(|&&i| i != 0).count() + s.len()
    });
    let ips = run("all in one (render_with_silhouettes)", &mut |r, v| {
        let (o, s) = r.render_with_silhouettes(v).expect("render");
        o.ids.iter().filter(|&&i| i != 0).count() + s.len()
    });
    println!(
        "grid of 8 objects, all outputs: {ips:.1} images/s (target >= 20): {}",
        if ips >= 20.0 { "ok" } else { "BELOW TARGET" }
    );
}
