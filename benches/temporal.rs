//! Cost per frame of self-consistency across time: the TF lookup `world ← camera`, the
//! tracker (association, consensus of each track's window) and the temporal feature rows.
//!
//! `cargo bench --bench temporal`: 8 static objects (two of them symmetric, a half-turn
//! symmetry), a camera orbiting at 15 frames/s on `/tf`, each frame's estimates the true poses
//! with 1° noise, one in three replaced by a random rotation (a weak network); tracks' windows
//! full (20 frames). Medians over rounds of 2 000 frames, per frame and per object.

use std::collections::BTreeMap;
use std::hint::black_box;
use std::time::Instant;

use metapose::camera::Intrinsics;
use metapose::geometry::{axis_angle, Pose, Symmetry};
use metapose::temporal::{ObjectGeometry, Observation, TemporalConfig, Tracker};
use metapose::tf::TransformBuffer;
use nalgebra::{Matrix3, Vector3};
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;

const OBJECTS: usize = 8;
const PERIOD_NS: u64 = 66_666_667;

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// The camera at frame `k`: orbiting the origin at 600 mm, looking at it.
fn camera(k: u64) -> Pose {
    let yaw = axis_angle(Vector3::z(), 0.02 * k as f64);
    let eye = yaw * Vector3::new(0.0, -600.0, 350.0);
    let z = (-eye).normalize();
    let x = Vector3::z().cross(&z).normalize();
    let y = z.cross(&x);
    Pose::new(Matrix3::from_columns(&[x, y, z]), eye)
}

fn main() {
    let mut rng = Pcg64Mcg::seed_from_u64(3);
    let flip = Symmetry {
        rotation: axis_angle(Vector3::z(), std::f64::consts::PI),
        translation_mm: Vector3::zeros(),
    };
    let objects: BTreeMap<u32, ObjectGeometry> = (0..OBJECTS as u32)
        .map(|i| {
            let symmetries = if i < 2 { vec![flip] } else { vec![] };
            (
                i + 1,
                ObjectGeometry::new(
                    120.0,
                    [-50.0, -40.0, -30.0],
                    [100.0, 80.0, 60.0],
                    symmetries,
                ),
            )
        })
        .collect();
    let truth: Vec<Pose> = (0..OBJECTS)
        .map(|i| {
            let a = i as f64 * std::f64::consts::TAU / OBJECTS as f64;
            Pose::new(
                axis_angle(Vector3::new(0.3, 1.0, 0.2), a),
                Vector3::new(180.0 * a.cos(), 180.0 * a.sin(), 0.0),
            )
        })
        .collect();
    let intrinsics =
        Intrinsics::from_k(&[600.0, 0.0, 320.0, 0.0, 600.0, 240.0, 0.0, 0.0, 1.0]).unwrap();
    let frames = 2_000u64;
    // Each frame's estimates, made before timing.
    let estimates: Vec<Vec<Observation>> = (0..frames + 40)
        .map(|k| {
            let c_from_w = camera(k).inverse();
            truth
                .iter()
                .enumerate()
                .map(|(i, t)| {
                    let noise = axis_angle(
                        Vector3::new(rng.random(), rng.random(), rng.random()),
                        1f64.to_radians(),
                    );
                    let rotation = if rng.random_bool(1.0 / 3.0) {
                        axis_angle(
                            Vector3::new(rng.random(), rng.random(), 1.0),
                            rng.random_range(0.3..3.0),
                        )
                    } else {
                        t.rotation * noise
                    };
                    let pose_camera = c_from_w.compose(&Pose::new(rotation, t.translation_mm));
                    let centre = intrinsics.project(&pose_camera.translation_mm).unwrap();
                    Observation {
                        obj_id: i as u32 + 1,
                        pose_camera,
                        bbox_px: [centre.x - 40.0, centre.y - 40.0, 80.0, 80.0],
                    }
                })
                .collect()
        })
        .collect();
    let mut lookup_us = Vec::new();
    let mut track_us = Vec::new();
    let mut rows_us = Vec::new();
    for _round in 0..5 {
        let mut tracker = Tracker::new(TemporalConfig::default(), objects.clone());
        // `/tf` as it arrives: each camera pose before its image (10 s kept).
        let mut tf = TransformBuffer::default();
        let heard = |tf: &mut TransformBuffer, k: u64| {
            tf.insert("world", "camera_optical", k * PERIOD_NS, camera(k), false)
                .unwrap();
        };
        // Fill the windows first.
        for k in 0..20u64 {
            heard(&mut tf, k);
            let w = tf.lookup("world", "camera_optical", k * PERIOD_NS).unwrap();
            tracker.update(k * PERIOD_NS, &w, &intrinsics, &estimates[k as usize]);
        }
        let (mut l, mut t, mut r) = (0.0, 0.0, 0.0);
        for k in 20..frames + 20 {
            let stamp = k * PERIOD_NS;
            heard(&mut tf, k);
            let t0 = Instant::now();
            let w = tf.lookup("world", "camera_optical", stamp).unwrap();
            let t1 = Instant::now();
            let out = tracker.update(stamp, black_box(&w), &intrinsics, &estimates[k as usize]);
            let t2 = Instant::now();
            let rows: Vec<[f64; 7]> = out.iter().flatten().map(|e| e.features.row()).collect();
            black_box(rows);
            let t3 = Instant::now();
            l += (t1 - t0).as_secs_f64();
            t += (t2 - t1).as_secs_f64();
            r += (t3 - t2).as_secs_f64();
        }
        let per = |s: f64| s * 1e6 / frames as f64;
        lookup_us.push(per(l));
        track_us.push(per(t));
        rows_us.push(per(r));
        assert_eq!(
            tracker.tracks_created(),
            OBJECTS as u64,
            "one track per object"
        );
    }
    let (l, t, r) = (median(lookup_us), median(track_us), median(rows_us));
    let total = l + t + r;
    println!("temporal, {OBJECTS} objects per frame (2 symmetric), window 20, medians of 5 rounds of {frames} frames:");
    println!("  TF lookup world <- camera     {l:8.2} µs per frame");
    println!("  tracker update (assoc + consensus) {t:8.2} µs per frame");
    println!("  temporal feature rows         {r:8.2} µs per frame");
    println!(
        "  total                         {total:8.2} µs per frame = {:.2} µs per object (budget 100 µs)",
        total / OBJECTS as f64
    );
}
