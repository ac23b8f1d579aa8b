//! Renderer tests against geometry computed by hand: where a plane lands in the image (to a
//! pixel), its depth (ray–plane intersection), the principal point, occlusion between ids,
//! vertex colours, the texture orientation, and the silhouettes.
//!
//! They need a graphics adapter; on a machine without a GPU that is lavapipe, installed by
//! `launch-free-scripts/env-render.sh`. Without one they fail (never skip).
#![cfg(feature = "render")]

use metapose::camera::Intrinsics;
use metapose::geometry::{axis_angle, Pose};
use metapose::mesh::Mesh;
use metapose::render::{Instance, Light, RenderError, Renderer, View};
use nalgebra::{Matrix3, Point2, Vector3};

const W: u32 = 320;
const H: u32 = 240;

fn renderer() -> Renderer {
    match Renderer::new(W, H) {
        Ok(r) => {
            eprintln!("adapter: {}", r.adapter_info());
            r
        }
        Err(e) => panic!(
            "no renderer: {e}\n\
             The renderer tests need a graphics adapter. Without a GPU run \
             `source launch-free-scripts/env-render.sh` (installs lavapipe) and retry."
        ),
    }
}

fn k() -> Intrinsics {
    Intrinsics {
        fx: 300.0,
        fy: 310.0,
        cx: 160.3,
        cy: 119.7,
        skew: 0.0,
    }
}

fn view<'a>(k: Intrinsics, instances: &'a [Instance], light: Light) -> View<'a> {
    View {
        intrinsics: k,
        width: W,
        height: H,
        instances,
        light,
        near_mm: 10.0,
        far_mm: 10_000.0,
        background_rgb: [0, 0, 0],
    }
}

fn ambient_only() -> Light {
    Light {
        ambient: 1.0,
        diffuse: 0.0,
        ..Light::default()
    }
}

/// Pixels whose centre lies strictly inside the convex polygon `poly` (pixels), `None` for
/// those within `eps` of an edge (ambiguous by the rasteriser's tie rule).
fn inside_convex(poly: &[Point2<f64>], u: f64, v: f64, eps: f64) -> Option<bool> {
    let mut sign = 0.0;
    let mut near_edge = false;
    for i in 0..poly.len() {
        let a = poly[i];
        let b = poly[(i + 1) % poly.len()];
        let e = b - a;
        let cross = e.x * (v - a.y) - e.y * (u - a.x);
        let dist = cross / e.norm();
        if dist.abs() < eps {
            near_edge = true;
            continue;
        }
        if sign == 0.0 {
            sign = dist.signum();
        } else if dist.signum() != sign {
            return Some(false);
        }
    }
    if near_edge {
        None
    } else {
        Some(true)
    }
}

fn square_corners(half: f64) -> [Vector3<f64>; 4] {
    [
        Vector3::new(-half, -half, 0.0),
        Vector3::new(half, -half, 0.0),
        Vector3::new(half, half, 0.0),
        Vector3::new(-half, half, 0.0),
    ]
}

#[test]
fn fronto_parallel_square_covers_exactly_the_projected_pixels() {
    let mut r = renderer();
    let sq = r.add_mesh(&Mesh::rectangle_mm(100.0, 100.0, 1)).unwrap();
    let pose = Pose::new(Matrix3::identity(), Vector3::new(10.0, -5.0, 500.0));
    let inst = [Instance {
        mesh: sq,
        pose,
        id: 7,
    }];
    let out = r.render(&view(k(), &inst, ambient_only())).unwrap();
    // Projected extent: u in [cx + fx·(−40)/500, cx + fx·60/500], pixels with centres inside.
    let kk = k();
    let (u_lo, u_hi) = (kk.cx + kk.fx * -40.0 / 500.0, kk.cx + kk.fx * 60.0 / 500.0);
    let (v_lo, v_hi) = (kk.cy + kk.fy * -55.0 / 500.0, kk.cy + kk.fy * 45.0 / 500.0);
    let (mut min_u, mut max_u, mut min_v, mut max_v) = (u32::MAX, 0, u32::MAX, 0);
    for v in 0..H {
        for u in 0..W {
            let i = out.index(u, v);
            if out.ids[i] == 7 {
                min_u = min_u.min(u);
                max_u = max_u.max(u);
                min_v = min_v.min(v);
                max_v = max_v.max(v);
                assert!(
                    (out.depth_mm[i] - 500.0).abs() < 0.01,
                    "depth {}",
                    out.depth_mm[i]
                );
            } else {
                assert_eq!(out.ids[i], 0);
                assert_eq!(out.depth_mm[i], 0.0);
            }
        }
    }
    assert_eq!(
        (min_u, max_u, min_v, max_v),
        (
            u_lo.ceil() as u32,
            u_hi.floor() as u32,
            v_lo.ceil() as u32,
            v_hi.floor() as u32
        ),
        "mask extent vs projected corners u [{u_lo}, {u_hi}] v [{v_lo}, {v_hi}]"
    );
}

#[test]
fn tilted_square_matches_projection_and_ray_plane_depth() {
    let mut r = renderer();
    let sq = r.add_mesh(&Mesh::rectangle_mm(120.0, 120.0, 4)).unwrap();
    let rot = axis_angle(Vector3::x(), 0.5) * axis_angle(Vector3::y(), -0.35);
    let t = Vector3::new(-12.0, 8.0, 450.0);
    let pose = Pose::new(rot, t);
    let mut kk = k();
    kk.skew = 1.5;
    let inst = [Instance {
        mesh: sq,
        pose,
        id: 3,
    }];
    let out = r.render(&view(kk, &inst, Light::default())).unwrap();
    let poly: Vec<Point2<f64>> = square_corners(60.0)
        .iter()
        .map(|c| kk.project(&pose.transform(c)).unwrap())
        .collect();
    let n = rot * Vector3::z();
    let mut checked = 0;
    for v in 0..H {
        for u in 0..W {
            let i = out.index(u, v);
            let Some(inside) = inside_convex(&poly, u as f64, v as f64, 1e-3) else {
                continue;
            };
            assert_eq!(
                out.ids[i] == 3,
                inside,
                "pixel ({u}, {v}): rendered {} vs analytic {inside}",
                out.ids[i]
            );
            if inside {
                let d = kk.back_project(Point2::new(u as f64, v as f64), 1.0);
                let z = n.dot(&t) / n.dot(&d);
                assert!(
                    (out.depth_mm[i] as f64 - z).abs() < 0.5,
                    "pixel ({u}, {v}): depth {} vs ray–plane {z}",
                    out.depth_mm[i]
                );
                checked += 1;
            }
        }
    }
    assert!(checked > 5000, "only {checked} pixels inside");
}

#[test]
fn principal_point_shift_moves_the_image_by_the_same_pixels() {
    let mut r = renderer();
    let sq = r.add_mesh(&Mesh::rectangle_mm(80.0, 60.0, 1)).unwrap();
    let rot = axis_angle(Vector3::new(1.0, 1.0, 0.0).normalize(), 0.4);
    let inst = [Instance {
        mesh: sq,
        pose: Pose::new(rot, Vector3::new(5.0, 3.0, 400.0)),
        id: 1,
    }];
    let a = r.render(&view(k(), &inst, Light::default())).unwrap();
    let mut k2 = k();
    k2.cx += 10.0;
    k2.cy -= 7.0;
    let b = r.render(&view(k2, &inst, Light::default())).unwrap();
    let mut count = 0;
    for v in 7..H {
        for u in 0..W - 10 {
            let ia = a.index(u, v);
            let ib = b.index(u + 10, v - 7);
            assert_eq!(a.ids[ia], b.ids[ib], "pixel ({u}, {v})");
            assert!((a.depth_mm[ia] - b.depth_mm[ib]).abs() < 1e-3);
            assert_eq!(a.color.get_pixel(u, v), b.color.get_pixel(u + 10, v - 7));
            count += (a.ids[ia] == 1) as usize;
        }
    }
    assert!(count > 1000);
}

#[test]
fn nearer_object_wins_where_two_overlap_whatever_the_draw_order() {
    let mut r = renderer();
    let sq = r.add_mesh(&Mesh::rectangle_mm(100.0, 100.0, 1)).unwrap();
    let near = Instance {
        mesh: sq,
        pose: Pose::new(Matrix3::identity(), Vector3::new(-20.0, 0.0, 400.0)),
        id: 11,
    };
    let far = Instance {
        mesh: sq,
        pose: Pose::new(Matrix3::identity(), Vector3::new(30.0, 10.0, 600.0)),
        id: 22,
    };
    let kk = k();
    let centre = |t: Vector3<f64>| kk.project(&t).unwrap();
    for order in [[near, far], [far, near]] {
        let out = r.render(&view(kk, &order, ambient_only())).unwrap();
        // Far square centre is hidden behind the near square? Check a pixel inside both.
        let both = kk.project(&Vector3::new(20.0, 10.0, 400.0)).unwrap();
        let i = out.index(both.x.round() as u32, both.y.round() as u32);
        assert_eq!(out.ids[i], 11);
        assert!((out.depth_mm[i] - 400.0).abs() < 0.01);
        // A pixel only the far square covers.
        let only_far = kk.project(&Vector3::new(75.0, 50.0, 600.0)).unwrap();
        let i = out.index(only_far.x.round() as u32, only_far.y.round() as u32);
        assert_eq!(out.ids[i], 22);
        assert!((out.depth_mm[i] - 600.0).abs() < 0.01);
        let c = centre(near.pose.translation_mm);
        assert_eq!(out.ids[out.index(c.x as u32, c.y as u32)], 11);
        let both = out.ids.iter().filter(|&&i| i == 11).count();
        let alone = {
            let solo = r.render(&view(kk, &[near], ambient_only())).unwrap();
            solo.ids.iter().filter(|&&i| i == 11).count()
        };
        assert_eq!(both, alone, "the nearer square is never occluded");
    }
}

#[test]
fn vertex_colours_render_exactly_under_ambient_light() {
    let mut r = renderer();
    let mut red = Mesh::rectangle_mm(60.0, 60.0, 2);
    red.colors = vec![[200, 30, 90]; red.positions_mm.len()];
    let mut green = Mesh::cuboid_mm([50.0, 50.0, 50.0]);
    green.colors = vec![[10, 220, 40]; green.positions_mm.len()];
    let (hr, hg) = (r.add_mesh(&red).unwrap(), r.add_mesh(&green).unwrap());
    let inst = [
        Instance {
            mesh: hr,
            pose: Pose::new(Matrix3::identity(), Vector3::new(-60.0, 0.0, 500.0)),
            id: 1,
        },
        Instance {
            mesh: hg,
            pose: Pose::new(
                axis_angle(Vector3::new(0.3, 1.0, 0.2).normalize(), 0.7),
                Vector3::new(60.0, 0.0, 500.0),
            ),
            id: 2,
        },
    ];
    let mut v = view(k(), &inst, ambient_only());
    v.background_rgb = [5, 6, 7];
    let out = r.render(&v).unwrap();
    let (mut n1, mut n2) = (0, 0);
    for (i, px) in out.color.pixels().enumerate() {
        match out.ids[i] {
            1 => {
                n1 += 1;
                assert_eq!(px.0, [200, 30, 90]);
            }
            2 => {
                n2 += 1;
                assert_eq!(px.0, [10, 220, 40]);
            }
            _ => assert_eq!(px.0, [5, 6, 7]),
        }
    }
    assert!(n1 > 500 && n2 > 500, "{n1} {n2}");
}

#[test]
fn lambertian_shading_follows_the_light() {
    let mut r = renderer();
    let sq = r.add_mesh(&Mesh::rectangle_mm(100.0, 100.0, 1)).unwrap();
    let inst = [Instance {
        mesh: sq,
        pose: Pose::new(Matrix3::identity(), Vector3::new(0.0, 0.0, 500.0)),
        id: 1,
    }];
    let kk = k();
    let c = kk.project(&Vector3::new(0.0, 0.0, 500.0)).unwrap();
    let at = |light: Light, r: &mut Renderer| {
        let out = r.render(&view(kk, &inst, light)).unwrap();
        out.color.get_pixel(c.x as u32, c.y as u32).0[0] as f64
    };
    // Light from the camera: full diffuse; at 60°: half of it; from behind the plane: none.
    let head_on = at(
        Light {
            ambient: 0.2,
            diffuse: 0.8,
            direction_cam: [0.0, 0.0, -1.0],
            color: [1.0; 3],
        },
        &mut r,
    );
    let angle = at(
        Light {
            ambient: 0.2,
            diffuse: 0.8,
            direction_cam: [(60f32).to_radians().sin(), 0.0, -(60f32).to_radians().cos()],
            color: [1.0; 3],
        },
        &mut r,
    );
    let behind = at(
        Light {
            ambient: 0.2,
            diffuse: 0.8,
            direction_cam: [0.0, 0.0, 1.0],
            color: [1.0; 3],
        },
        &mut r,
    );
    assert!((head_on - 255.0).abs() <= 1.0, "{head_on}");
    assert!((angle - 255.0 * 0.6).abs() <= 1.0, "{angle}");
    assert!((behind - 255.0 * 0.2).abs() <= 1.0, "{behind}");
}

#[test]
fn texture_top_row_is_at_v_one_as_in_bop() {
    let mut r = renderer();
    let mut m = Mesh::rectangle_mm(100.0, 100.0, 1);
    // Texture: top half red, bottom half blue. PLY uv (0,0) is the texture's bottom-left, so the
    // red half sits at model +y, which the identity pose puts at the image bottom (y down).
    m.texture = Some(image::RgbImage::from_fn(8, 8, |_, y| {
        if y < 4 {
            image::Rgb([255, 0, 0])
        } else {
            image::Rgb([0, 0, 255])
        }
    }));
    let h = r.add_mesh(&m).unwrap();
    let inst = [Instance {
        mesh: h,
        pose: Pose::new(Matrix3::identity(), Vector3::new(0.0, 0.0, 500.0)),
        id: 1,
    }];
    let out = r.render(&view(k(), &inst, ambient_only())).unwrap();
    let kk = k();
    let low = kk.project(&Vector3::new(0.0, 35.0, 500.0)).unwrap();
    let high = kk.project(&Vector3::new(0.0, -35.0, 500.0)).unwrap();
    assert_eq!(
        out.color.get_pixel(low.x as u32, low.y as u32).0,
        [255, 0, 0]
    );
    assert_eq!(
        out.color.get_pixel(high.x as u32, high.y as u32).0,
        [0, 0, 255]
    );
}

#[test]
fn silhouettes_equal_each_instance_rendered_alone() {
    let mut r = renderer();
    let sq = r.add_mesh(&Mesh::rectangle_mm(100.0, 100.0, 1)).unwrap();
    let cube = r.add_mesh(&Mesh::cuboid_mm([60.0, 40.0, 80.0])).unwrap();
    let rot = axis_angle(Vector3::new(1.0, 2.0, 0.5).normalize(), 0.9);
    let instances = [
        Instance {
            mesh: sq,
            pose: Pose::new(Matrix3::identity(), Vector3::new(30.0, 10.0, 600.0)),
            id: 5,
        },
        Instance {
            mesh: cube,
            pose: Pose::new(rot, Vector3::new(-10.0, 0.0, 450.0)),
            id: 6,
        },
        // Cut off by the left image edge.
        Instance {
            mesh: cube,
            pose: Pose::new(rot, Vector3::new(-300.0, 20.0, 500.0)),
            id: 8,
        },
        // Unlabelled clutter: drawn, no silhouette.
        Instance {
            mesh: sq,
            pose: Pose::new(Matrix3::identity(), Vector3::new(0.0, 0.0, 900.0)),
            id: 0,
        },
        // Behind the camera.
        Instance {
            mesh: cube,
            pose: Pose::new(rot, Vector3::new(0.0, 0.0, -500.0)),
            id: 9,
        },
    ];
    let v = view(k(), &instances, Light::default());
    let (full, sils) = r.render_with_silhouettes(&v).unwrap();
    assert_eq!(sils.iter().map(|s| s.id).collect::<Vec<_>>(), [5, 6, 8, 9]);
    let sils_only = r.render_silhouettes(&v).unwrap();
    assert_eq!(sils, sils_only);
    for s in &sils {
        let solo = r
            .render(&view(k(), &[instances[s.instance]], Light::default()))
            .unwrap();
        let mask = s.full_mask(W, H);
        for vv in 0..H {
            for u in 0..W {
                let i = solo.index(u, vv);
                assert_eq!(
                    mask[i],
                    solo.ids[i] == s.id,
                    "id {} pixel ({u}, {vv})",
                    s.id
                );
                let (ds, dr) = (s.depth_at(u, vv), solo.depth_mm[i]);
                assert!(
                    (ds - dr).abs() < 1e-3,
                    "id {} ({u}, {vv}): {ds} vs {dr}",
                    s.id
                );
            }
        }
        // Visible pixels in the full render are a subset of the silhouette.
        for (i, &id) in full.ids.iter().enumerate() {
            if id == s.id {
                assert!(mask[i]);
            }
        }
        assert_eq!(s.pixel_count(), mask.iter().filter(|&&m| m).count());
    }
    assert!(sils[3].rect.width == 0 && sils[3].depth_mm.is_empty());
    assert!(sils[2].rect.x == 0 && sils[2].pixel_count() > 100);
    // The square is partly hidden by the cube in the full render.
    let visible5 = full.ids.iter().filter(|&&i| i == 5).count();
    assert!(visible5 < sils[0].pixel_count());
}

#[test]
fn renderer_is_reused_across_sizes_and_frames_deterministically() {
    let mut r = renderer();
    let cube = r.add_mesh(&Mesh::cuboid_mm([60.0, 40.0, 80.0])).unwrap();
    let inst = [Instance {
        mesh: cube,
        pose: Pose::new(
            axis_angle(Vector3::new(0.2, 1.0, 0.1).normalize(), 0.6),
            Vector3::new(0.0, 0.0, 400.0),
        ),
        id: 1,
    }];
    let a = r.render(&view(k(), &inst, Light::default())).unwrap();
    let mut big = view(k(), &inst, Light::default());
    big.width = 333;
    big.height = 201;
    let b = r.render(&big).unwrap();
    assert_eq!((b.width, b.height, b.depth_mm.len()), (333, 201, 333 * 201));
    let c = r.render(&view(k(), &inst, Light::default())).unwrap();
    assert_eq!(a, c);
    // Same pixels where both images exist (the camera is the same; only the canvas differs).
    for v in 0..201 {
        for u in 0..W {
            assert_eq!(a.ids[a.index(u, v)], b.ids[b.index(u, v)], "({u}, {v})");
        }
    }
}

#[test]
fn bad_views_are_errors_not_panics() {
    let mut r = renderer();
    let other = {
        let mut r2 = renderer();
        r2.add_mesh(&Mesh::cuboid_mm([1.0; 3])).unwrap();
        r2.add_mesh(&Mesh::cuboid_mm([1.0; 3])).unwrap()
    };
    let inst = [Instance {
        mesh: other,
        pose: Pose::new(Matrix3::identity(), Vector3::new(0.0, 0.0, 400.0)),
        id: 1,
    }];
    assert!(matches!(
        r.render(&view(k(), &inst, Light::default())),
        Err(RenderError::UnknownMesh { .. })
    ));
    let h = r.add_mesh(&Mesh::cuboid_mm([1.0; 3])).unwrap();
    let inst = [Instance {
        mesh: h,
        pose: Pose::new(Matrix3::identity(), Vector3::new(f64::NAN, 0.0, 400.0)),
        id: 1,
    }];
    assert!(matches!(
        r.render(&view(k(), &inst, Light::default())),
        Err(RenderError::BadPose { index: 0, id: 1 })
    ));
    let mut v = view(k(), &[], Light::default());
    v.width = 0;
    assert!(matches!(r.render(&v), Err(RenderError::BadSize { .. })));
    let mut v = view(k(), &[], Light::default());
    v.near_mm = 0.0;
    assert!(matches!(
        r.render(&v),
        Err(RenderError::BadDepthRange { .. })
    ));
    let mut kk = k();
    kk.fx = -1.0;
    assert!(matches!(
        r.render(&view(kk, &[], Light::default())),
        Err(RenderError::BadIntrinsics(_))
    ));
    let bad = Mesh {
        triangles: vec![[0, 1, 99]],
        ..Mesh::cuboid_mm([1.0; 3])
    };
    assert!(matches!(r.add_mesh(&bad), Err(RenderError::BadMesh { .. })));
    // An empty view renders the background.
    let out = r.render(&view(k(), &[], Light::default())).unwrap();
    assert!(out.ids.iter().all(|&i| i == 0) && out.depth_mm.iter().all(|&d| d == 0.0));
}
