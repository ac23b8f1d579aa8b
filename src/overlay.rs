//! Overlay images for people watching a replay or the node in Foxglove: each object's box in its
//! verdict colour, its predicted keypoints (bright when used for PnP, dim when not) and the
//! model axes of its estimated pose (x red, y green, z blue).

use image::{Rgb, RgbImage};
use nalgebra::{Point2, Vector3};

use crate::camera::Camera;
use crate::geometry::Pose;

/// Colour of an accepted object's box.
pub const ACCEPTED: Rgb<u8> = Rgb([40, 220, 60]);
/// Colour of a rejected object's box.
pub const REJECTED: Rgb<u8> = Rgb([235, 40, 40]);
/// Colour of an object that could not be scored.
pub const UNSCORED: Rgb<u8> = Rgb([240, 200, 0]);

/// What to draw for one object.
#[derive(Debug, Clone, Copy)]
pub struct OverlayObject<'a> {
    /// Box `[x, y, w, h]`, px.
    pub bbox_px: [f64; 4],
    /// Box colour ([`ACCEPTED`], [`REJECTED`], [`UNSCORED`]).
    pub colour: Rgb<u8>,
    /// Keypoints (px) and confidences.
    pub keypoints: &'a [(Point2<f64>, f64)],
    /// Confidence above which a keypoint took part in PnP.
    pub min_confidence: f64,
    /// Estimated pose (model → camera, mm), if any.
    pub pose: Option<&'a Pose>,
    /// Length of the drawn axes, mm.
    pub axis_mm: f64,
}

fn put(img: &mut RgbImage, x: i64, y: i64, c: Rgb<u8>) {
    if x >= 0 && y >= 0 && (x as u32) < img.width() && (y as u32) < img.height() {
        img.put_pixel(x as u32, y as u32, c);
    }
}

/// Draws a line of width ~2 px between two image points (clipped to the image).
pub fn line(img: &mut RgbImage, a: Point2<f64>, b: Point2<f64>, c: Rgb<u8>) {
    if !(a.x.is_finite() && a.y.is_finite() && b.x.is_finite() && b.y.is_finite()) {
        return;
    }
    let d = b - a;
    let n = d.x.abs().max(d.y.abs()).ceil().min(4096.0) as usize;
    for i in 0..=n {
        let t = if n == 0 { 0.0 } else { i as f64 / n as f64 };
        let p = a + d * t;
        let (x, y) = (p.x.round() as i64, p.y.round() as i64);
        put(img, x, y, c);
        put(img, x + 1, y, c);
        put(img, x, y + 1, c);
    }
}

fn dot(img: &mut RgbImage, p: Point2<f64>, r: i64, c: Rgb<u8>) {
    if !(p.x.is_finite() && p.y.is_finite()) {
        return;
    }
    let (cx, cy) = (p.x.round() as i64, p.y.round() as i64);
    for dy in -r..=r {
        for dx in -r..=r {
            if dx * dx + dy * dy <= r * r {
                put(img, cx + dx, cy + dy, c);
            }
        }
    }
}

/// Draws every object onto `img` (the image the pipeline saw, same pixel grid).
pub fn draw(img: &mut RgbImage, camera: &Camera, objects: &[OverlayObject<'_>]) {
    for o in objects {
        let [x, y, w, h] = o.bbox_px;
        let corners = [
            Point2::new(x, y),
            Point2::new(x + w, y),
            Point2::new(x + w, y + h),
            Point2::new(x, y + h),
        ];
        for i in 0..4 {
            line(img, corners[i], corners[(i + 1) % 4], o.colour);
        }
        if let Some(pose) = o.pose {
            let to_px =
                |v: Vector3<f64>| camera.project(&(pose.rotation * v + pose.translation_mm));
            if let Some(origin) = to_px(Vector3::zeros()) {
                let axes = [
                    (Vector3::x(), Rgb([255, 0, 0])),
                    (Vector3::y(), Rgb([0, 255, 0])),
                    (Vector3::z(), Rgb([0, 80, 255])),
                ];
                for (axis, c) in axes {
                    if let Some(end) = to_px(axis * o.axis_mm) {
                        line(img, origin, end, c);
                    }
                }
            }
        }
        for (p, s) in o.keypoints {
            let c = if *s > o.min_confidence {
                Rgb([0, 255, 255])
            } else {
                Rgb([150, 0, 150])
            };
            dot(img, *p, 2, c);
        }
    }
}

/// Quality of the overlay JPEGs (jpeg-encoder uses 4:2:0 chroma below 90).
pub const JPEG_QUALITY: u8 = 85;

/// Encodes an overlay image as baseline JPEG ([`JPEG_QUALITY`]).
///
/// jpeg-encoder (SIMD) rather than image's encoder: overlays run beside inference on the same
/// cores, and encoding is, with decoding the input, the largest single cost of the replay
/// outside the network (`cargo bench --bench replay` prints both per frame).
///
/// # Errors
/// A message when the image is larger than JPEG allows (65535 px a side) or encoding fails.
pub fn encode_jpeg(img: &RgbImage) -> Result<Vec<u8>, String> {
    let (w, h) = (img.width(), img.height());
    let (Ok(w16), Ok(h16)) = (u16::try_from(w), u16::try_from(h)) else {
        return Err(format!("{w}x{h} is too large for JPEG"));
    };
    let mut data = Vec::new();
    jpeg_encoder::Encoder::new(&mut data, JPEG_QUALITY)
        .encode(img.as_raw(), w16, h16, jpeg_encoder::ColorType::Rgb)
        .map_err(|e| e.to_string())?;
    Ok(data)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::camera::Intrinsics;

    #[test]
    fn draws_box_axes_and_keypoints_where_they_project() {
        let mut img = RgbImage::new(64, 48);
        let cam = Camera::pinhole(Intrinsics {
            fx: 50.0,
            fy: 50.0,
            cx: 32.0,
            cy: 24.0,
            skew: 0.0,
        });
        let pose = Pose::new(nalgebra::Matrix3::identity(), Vector3::new(0.0, 0.0, 500.0));
        let kps = [(Point2::new(5.0, 5.0), 0.9), (Point2::new(60.0, 40.0), 0.1)];
        draw(
            &mut img,
            &cam,
            &[OverlayObject {
                bbox_px: [10.0, 10.0, 20.0, 10.0],
                colour: REJECTED,
                keypoints: &kps,
                min_confidence: 0.3,
                pose: Some(&pose),
                axis_mm: 100.0,
            }],
        );
        assert_eq!(*img.get_pixel(20, 10), REJECTED, "top edge of the box");
        // x axis from the principal point (32, 24) to (42, 24).
        assert_eq!(*img.get_pixel(37, 24), Rgb([255, 0, 0]));
        assert_eq!(*img.get_pixel(5, 5), Rgb([0, 255, 255]));
        assert_eq!(*img.get_pixel(60, 40), Rgb([150, 0, 150]));
        // Off-image and non-finite geometry is clipped, not a panic.
        line(
            &mut img,
            Point2::new(-1e9, 0.0),
            Point2::new(f64::NAN, 3.0),
            ACCEPTED,
        );
        line(
            &mut img,
            Point2::new(-100.0, -5.0),
            Point2::new(200.0, 30.0),
            ACCEPTED,
        );
    }

    #[test]
    fn overlay_jpeg_decodes_back_to_the_image() {
        // Flat colour blocks of 16 px (whole 4:2:0 MCUs).
        let img = RgbImage::from_fn(64, 48, |x, y| match (x / 16 + y / 16) % 3 {
            0 => ACCEPTED,
            1 => REJECTED,
            _ => Rgb([128, 128, 128]),
        });
        let data = encode_jpeg(&img).unwrap();
        assert_eq!(&data[..2], &[0xFF, 0xD8], "JPEG start of image");
        let back = image::load_from_memory(&data).unwrap().into_rgb8();
        assert_eq!(back.dimensions(), (64, 48));
        // Chroma is subsampled and smoothed across block edges, so compare block centres.
        for (x, y) in [(8, 8), (24, 8), (40, 24), (56, 40)] {
            let (a, b) = (img.get_pixel(x, y), back.get_pixel(x, y));
            let worst = a.0.iter().zip(b.0).map(|(p, q)| p.abs_diff(q)).max();
            assert!(worst <= Some(12), "({x}, {y}): {a:?} became {b:?}");
        }
        assert!(encode_jpeg(&RgbImage::new(70_000, 1))
            .unwrap_err()
            .contains("too large"));
    }
}
