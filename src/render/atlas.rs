//! The silhouette atlas, planned on the CPU (pure, no GPU): each instance's conservative image
//! window at its pose ([`window`]) and the shelf packing of those windows into one atlas
//! texture ([`pack`]), so that every instance renders alone in one submission.

use super::PixelRect;
use crate::camera::Intrinsics;
use crate::geometry::Pose;
use crate::mesh::BoundingBox;

/// An instance's window and where it sits in the atlas.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) struct Tile {
    /// Index of the instance in the view.
    pub(super) instance: usize,
    /// Its window in the image, px (may reach past the image by the view's margin).
    pub(super) rect: PixelRect,
    /// Top-left corner of the tile in the atlas, px.
    pub(super) at: [u32; 2],
}

/// Windows packed into an atlas.
#[derive(Debug, Clone, PartialEq, Eq)]
pub(super) struct Packing {
    /// One tile per window.
    pub(super) tiles: Vec<Tile>,
    /// Atlas width, px.
    pub(super) width: u32,
    /// Atlas height, px (0 without windows).
    pub(super) height: u32,
}

/// Shelf-packs `(instance, window)` pairs, tallest first (ties in input order), into an atlas
/// `base_width` wide, or `max_side` wide when that would be taller than `max_side`.
///
/// # Errors
/// The `(width, height)` of the packing when even `max_side` wide it is taller than `max_side`.
pub(super) fn pack(
    rects: &[(usize, PixelRect)],
    base_width: u32,
    max_side: u32,
) -> Result<Packing, (u32, u32)> {
    let mut order: Vec<usize> = (0..rects.len()).collect();
    order.sort_by_key(|&j| std::cmp::Reverse(rects[j].1.height));
    let mut tiles = Vec::with_capacity(rects.len());
    for width in [base_width, max_side] {
        tiles.clear();
        let (mut x, mut y, mut shelf) = (0u32, 0u32, 0u32);
        for &j in &order {
            let (instance, rect) = rects[j];
            if x + rect.width > width {
                x = 0;
                y += shelf;
                shelf = 0;
            }
            tiles.push(Tile {
                instance,
                rect,
                at: [x, y],
            });
            x += rect.width;
            shelf = shelf.max(rect.height);
        }
        let height = y + shelf;
        if height <= max_side {
            return Ok(Packing {
                tiles,
                width,
                height,
            });
        }
        if width == max_side {
            return Err((width, height));
        }
    }
    unreachable!("the second width is max_side")
}

/// Conservative image window of a mesh at a pose: its model bounding box projected, widened by
/// a pixel and clipped to the image grown by `margin` px per side; that whole area when a
/// corner is not in front of the near plane; empty when it misses the area or lies behind.
pub(super) fn window(
    bbox: &BoundingBox,
    pose: &Pose,
    k: &Intrinsics,
    size: [u32; 2],
    margin: u32,
    near_mm: f32,
) -> PixelRect {
    let m = margin as f64;
    let (lo_u, lo_v) = (-m, -m);
    let (hi_u, hi_v) = (size[0] as f64 + m, size[1] as f64 + m);
    let area = PixelRect {
        x: -(margin as i32),
        y: -(margin as i32),
        width: size[0] + 2 * margin,
        height: size[1] + 2 * margin,
    };
    let corners = bbox.corners_mm().map(|c| pose.transform(&c));
    let behind = corners.iter().filter(|p| p.z <= near_mm as f64).count();
    if behind == corners.len() {
        return PixelRect::default();
    }
    if behind > 0 {
        return area;
    }
    let (mut u0, mut v0, mut u1, mut v1) = (f64::MAX, f64::MAX, f64::MIN, f64::MIN);
    for p in &corners {
        let Some(px) = k.project(p) else {
            return area;
        };
        u0 = u0.min(px.x);
        v0 = v0.min(px.y);
        u1 = u1.max(px.x);
        v1 = v1.max(px.y);
    }
    // Pixels whose centres can be covered: ceil(u0)..=floor(u1); one pixel of margin each side.
    let x0 = (u0.floor() - 1.0).max(lo_u);
    let y0 = (v0.floor() - 1.0).max(lo_v);
    let x1 = (u1.ceil() + 2.0).min(hi_u);
    let y1 = (v1.ceil() + 2.0).min(hi_v);
    if !(x1 > x0 && y1 > y0) {
        return PixelRect::default();
    }
    PixelRect {
        x: x0 as i32,
        y: y0 as i32,
        width: (x1 - x0) as u32,
        height: (y1 - y0) as u32,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::Mesh;
    use nalgebra::{Matrix3, Vector3};

    fn rect(width: u32, height: u32) -> PixelRect {
        PixelRect {
            x: 0,
            y: 0,
            width,
            height,
        }
    }

    #[test]
    fn shelves_fill_left_to_right_tallest_first() {
        // Heights 10, 30, 20, 30 in a 50 px wide atlas: shelf 1 = the two 30s (20 + 20 px
        // wide), shelf 2 = the 20 then the 10.
        let rects = [
            (0, rect(20, 10)),
            (1, rect(20, 30)),
            (2, rect(20, 20)),
            (3, rect(20, 30)),
        ];
        let p = pack(&rects, 50, 4096).unwrap();
        let at: Vec<(usize, [u32; 2])> = p.tiles.iter().map(|t| (t.instance, t.at)).collect();
        assert_eq!(
            at,
            vec![(1, [0, 0]), (3, [20, 0]), (2, [0, 30]), (0, [20, 30])]
        );
        assert_eq!((p.width, p.height), (50, 50));
    }

    #[test]
    fn tiles_never_overlap_and_stay_inside_the_atlas() {
        let rects: Vec<(usize, PixelRect)> = (0..40)
            .map(|i| (i, rect(7 + (i as u32 * 13) % 90, 5 + (i as u32 * 29) % 70)))
            .collect();
        let p = pack(&rects, 200, 4096).unwrap();
        assert_eq!(p.tiles.len(), rects.len());
        for (i, a) in p.tiles.iter().enumerate() {
            assert!(a.at[0] + a.rect.width <= p.width && a.at[1] + a.rect.height <= p.height);
            for b in &p.tiles[i + 1..] {
                let apart = a.at[0] + a.rect.width <= b.at[0]
                    || b.at[0] + b.rect.width <= a.at[0]
                    || a.at[1] + a.rect.height <= b.at[1]
                    || b.at[1] + b.rect.height <= a.at[1];
                assert!(apart, "{a:?} overlaps {b:?}");
            }
        }
    }

    #[test]
    fn too_tall_goes_wide_then_fails() {
        // Ten 100×100 windows: 1 per shelf at width 100 is 1000 px tall (> 500); at 500 wide,
        // 5 per shelf, 200 px tall.
        let rects: Vec<_> = (0..10).map(|i| (i, rect(100, 100))).collect();
        let p = pack(&rects, 100, 500).unwrap();
        assert_eq!((p.width, p.height), (500, 200));
        // Sixty: 12 shelves of 100 px even at 500 wide.
        let rects: Vec<_> = (0..60).map(|i| (i, rect(100, 100))).collect();
        assert_eq!(pack(&rects, 100, 500), Err((500, 1200)));
        assert_eq!(pack(&[], 100, 500).unwrap().height, 0);
    }

    #[test]
    fn window_covers_the_projected_box_and_empties_behind_the_camera() {
        let k = Intrinsics {
            fx: 500.0,
            fy: 500.0,
            cx: 320.0,
            cy: 240.0,
            skew: 0.0,
        };
        let bbox = Mesh::cuboid_mm([100.0, 100.0, 100.0]).bounding_box_mm();
        // A 100 mm cube centred 1000 mm ahead: its front face (z = 950) spans
        // 320 ± 500·50/950 = 320 ± 26.3 px, so the window is ⌊293.7⌋ − 1 .. ⌈346.3⌉ + 2.
        let ahead = Pose::new(Matrix3::identity(), Vector3::new(0.0, 0.0, 1000.0));
        let w = window(&bbox, &ahead, &k, [640, 480], 0, 10.0);
        assert_eq!((w.x, w.width), (292, 347 + 2 - 292));
        assert_eq!((w.y, w.height), (212, 267 + 2 - 212));
        let behind = Pose::new(Matrix3::identity(), Vector3::new(0.0, 0.0, -1000.0));
        assert!(window(&bbox, &behind, &k, [640, 480], 0, 10.0).is_empty());
        // Straddling the near plane: the whole image grown by the margin.
        let straddling = Pose::new(Matrix3::identity(), Vector3::new(0.0, 0.0, 30.0));
        let w = window(&bbox, &straddling, &k, [640, 480], 8, 10.0);
        assert_eq!((w.x, w.y, w.width, w.height), (-8, -8, 656, 496));
    }
}
