//! Pinhole camera intrinsics and the plumb_bob (OpenCV 5-coefficient) distortion model.
//!
//! Pixel convention: OpenCV / BOP, the centre of the top-left pixel is (0, 0); u grows right,
//! v grows down. Camera frame: x right, y down, z forward (optical axis), any length unit (the
//! projection is scale-free). Normalised image coordinates are (x/z, y/z).
//!
//! Parity with OpenCV (`cv2.projectPoints`, `cv2.undistortPoints`) is tested in
//! `tests/opencv_interop.rs`; the one divergence is skew, which OpenCV's `projectPoints` ignores
//! and metapose honours (see `PARITY.md`).

use nalgebra::{Matrix3, Point2, Vector3};

/// Why a set of intrinsics or a distortion model was rejected.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CameraError {
    /// A value of K is NaN or infinite.
    #[error("camera matrix has a non-finite entry at index {index} (row-major)")]
    NonFinite {
        /// Row-major index 0..9 of the offending entry.
        index: usize,
    },
    /// fx or fy is not strictly positive (a singular or mirrored K).
    #[error("camera matrix is singular or mirrored: fx = {fx}, fy = {fy} (both must be > 0)")]
    Singular {
        /// Focal length along u, px.
        fx: f64,
        /// Focal length along v, px.
        fy: f64,
    },
    /// The bottom row of K is not (0, 0, 1) or K[1][0] is not 0.
    #[error("camera matrix is not upper-triangular with K[2] = (0, 0, 1): {k:?}")]
    NotUpperTriangular {
        /// The row-major matrix as given.
        k: [f64; 9],
    },
    /// The distortion model is not one this crate implements.
    #[error("unsupported distortion model {model:?} (supported: plumb_bob, rational_polynomial with zero k4..k6, none)")]
    UnsupportedDistortion {
        /// The model name as given (ROS `distortion_model`).
        model: String,
    },
    /// A distortion coefficient is NaN or infinite.
    #[error("distortion coefficient {index} is not finite")]
    NonFiniteDistortion {
        /// Index into (k1, k2, p1, p2, k3).
        index: usize,
    },
}

/// Pinhole intrinsics in pixels: `K = [[fx, skew, cx], [0, fy, cy], [0, 0, 1]]`.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Intrinsics {
    /// Focal length along u, px.
    pub fx: f64,
    /// Focal length along v, px.
    pub fy: f64,
    /// Principal point u, px (OpenCV convention).
    pub cx: f64,
    /// Principal point v, px (OpenCV convention).
    pub cy: f64,
    /// Skew K[0][1], px (0 for almost every real camera).
    pub skew: f64,
}

impl Intrinsics {
    /// Intrinsics from a 3×3 camera matrix, row-major (`K` of BOP `scene_camera.json`, ROS
    /// `CameraInfo.k`).
    ///
    /// # Errors
    /// [`CameraError`] when an entry is non-finite, fx or fy ≤ 0, or K is not upper-triangular
    /// with last row (0, 0, 1).
    pub fn from_k(k: &[f64; 9]) -> Result<Self, CameraError> {
        if let Some(index) = k.iter().position(|v| !v.is_finite()) {
            return Err(CameraError::NonFinite { index });
        }
        if k[3] != 0.0 || k[6] != 0.0 || k[7] != 0.0 || k[8] != 1.0 {
            return Err(CameraError::NotUpperTriangular { k: *k });
        }
        let intr = Self {
            fx: k[0],
            fy: k[4],
            cx: k[2],
            cy: k[5],
            skew: k[1],
        };
        intr.validate()?;
        Ok(intr)
    }

    /// Intrinsics from a nalgebra matrix; see [`Intrinsics::from_k`].
    ///
    /// # Errors
    /// As [`Intrinsics::from_k`].
    pub fn from_matrix(k: &Matrix3<f64>) -> Result<Self, CameraError> {
        let mut rm = [0.0; 9];
        for r in 0..3 {
            for c in 0..3 {
                rm[3 * r + c] = k[(r, c)];
            }
        }
        Self::from_k(&rm)
    }

    /// Checks that the intrinsics describe a usable camera (finite, fx > 0, fy > 0).
    ///
    /// # Errors
    /// [`CameraError::NonFinite`] or [`CameraError::Singular`].
    pub fn validate(&self) -> Result<(), CameraError> {
        let k = self.to_k();
        if let Some(index) = k.iter().position(|v| !v.is_finite()) {
            return Err(CameraError::NonFinite { index });
        }
        if self.fx <= 0.0 || self.fy <= 0.0 {
            return Err(CameraError::Singular {
                fx: self.fx,
                fy: self.fy,
            });
        }
        Ok(())
    }

    /// The camera matrix, row-major.
    pub fn to_k(&self) -> [f64; 9] {
        [
            self.fx, self.skew, self.cx, 0.0, self.fy, self.cy, 0.0, 0.0, 1.0,
        ]
    }

    /// The camera matrix as a nalgebra matrix.
    pub fn matrix(&self) -> Matrix3<f64> {
        Matrix3::new(
            self.fx, self.skew, self.cx, 0.0, self.fy, self.cy, 0.0, 0.0, 1.0,
        )
    }

    /// Pixel of a normalised image point (x/z, y/z), no distortion.
    #[inline]
    pub fn normalized_to_pixel(&self, n: Point2<f64>) -> Point2<f64> {
        Point2::new(
            self.fx * n.x + self.skew * n.y + self.cx,
            self.fy * n.y + self.cy,
        )
    }

    /// Normalised image point (x/z, y/z) of a pixel, no distortion.
    #[inline]
    pub fn pixel_to_normalized(&self, px: Point2<f64>) -> Point2<f64> {
        let y = (px.y - self.cy) / self.fy;
        let x = (px.x - self.cx - self.skew * y) / self.fx;
        Point2::new(x, y)
    }

    /// Projects a point in the camera frame to pixels; `None` when it is not in front of the
    /// camera (z ≤ 0 or non-finite).
    #[inline]
    pub fn project(&self, p_cam: &Vector3<f64>) -> Option<Point2<f64>> {
        if !(p_cam.z > 0.0) || !p_cam.x.is_finite() || !p_cam.y.is_finite() {
            return None;
        }
        Some(self.normalized_to_pixel(Point2::new(p_cam.x / p_cam.z, p_cam.y / p_cam.z)))
    }

    /// Back-projects a pixel at depth `z` (along the optical axis, any unit) to the camera frame.
    #[inline]
    pub fn back_project(&self, px: Point2<f64>, z: f64) -> Vector3<f64> {
        let n = self.pixel_to_normalized(px);
        Vector3::new(n.x * z, n.y * z, z)
    }

    /// Unit bearing vector of a pixel in the camera frame.
    #[inline]
    pub fn bearing(&self, px: Point2<f64>) -> Vector3<f64> {
        let n = self.pixel_to_normalized(px);
        Vector3::new(n.x, n.y, 1.0).normalize()
    }
}

/// The plumb_bob distortion model (OpenCV's 5-coefficient model, ROS `plumb_bob`), acting on
/// normalised image coordinates:
/// `x_d = x·(1 + k1 r² + k2 r⁴ + k3 r⁶) + 2 p1 x y + p2 (r² + 2x²)`,
/// `y_d = y·(1 + k1 r² + k2 r⁴ + k3 r⁶) + p1 (r² + 2y²) + 2 p2 x y`.
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize, serde::Deserialize)]
pub struct PlumbBob {
    /// Radial coefficient of r².
    pub k1: f64,
    /// Radial coefficient of r⁴.
    pub k2: f64,
    /// First tangential coefficient.
    pub p1: f64,
    /// Second tangential coefficient.
    pub p2: f64,
    /// Radial coefficient of r⁶.
    pub k3: f64,
}

impl PlumbBob {
    /// From OpenCV / ROS order `(k1, k2, p1, p2, k3)`; shorter slices leave the rest 0 (ROS
    /// allows an empty `d` for an undistorted camera).
    ///
    /// # Errors
    /// [`CameraError::NonFiniteDistortion`] when a coefficient is NaN or infinite.
    pub fn from_coefficients(d: &[f64]) -> Result<Self, CameraError> {
        if let Some(index) = d.iter().position(|v| !v.is_finite()) {
            return Err(CameraError::NonFiniteDistortion { index });
        }
        let g = |i: usize| d.get(i).copied().unwrap_or(0.0);
        Ok(Self {
            k1: g(0),
            k2: g(1),
            p1: g(2),
            p2: g(3),
            k3: g(4),
        })
    }

    /// True when every coefficient is exactly zero.
    pub fn is_identity(&self) -> bool {
        *self == Self::default()
    }

    /// Distorts a normalised point.
    #[inline]
    pub fn distort(&self, n: Point2<f64>) -> Point2<f64> {
        let (x, y) = (n.x, n.y);
        let r2 = x * x + y * y;
        let radial = 1.0 + r2 * (self.k1 + r2 * (self.k2 + r2 * self.k3));
        Point2::new(
            x * radial + 2.0 * self.p1 * x * y + self.p2 * (r2 + 2.0 * x * x),
            y * radial + self.p1 * (r2 + 2.0 * y * y) + 2.0 * self.p2 * x * y,
        )
    }

    /// Inverts [`PlumbBob::distort`] by Newton's method on the 2×2 Jacobian, started at the
    /// distorted point, to 1e-14 in normalised units (at most 50 steps). OpenCV's
    /// `undistortPoints` uses a fixed-point iteration with 5 steps by default, which stops short
    /// for strong distortion; `cv2.undistortPointsIter` with a tight criterion matches this.
    pub fn undistort(&self, d: Point2<f64>) -> Point2<f64> {
        if self.is_identity() {
            return d;
        }
        let (mut x, mut y) = (d.x, d.y);
        for _ in 0..50 {
            let r2 = x * x + y * y;
            let radial = 1.0 + r2 * (self.k1 + r2 * (self.k2 + r2 * self.k3));
            // d radial / d(r2)
            let dradial = self.k1 + r2 * (2.0 * self.k2 + 3.0 * r2 * self.k3);
            let fx = x * radial + 2.0 * self.p1 * x * y + self.p2 * (r2 + 2.0 * x * x) - d.x;
            let fy = y * radial + self.p1 * (r2 + 2.0 * y * y) + 2.0 * self.p2 * x * y - d.y;
            let j00 = radial + 2.0 * x * x * dradial + 2.0 * self.p1 * y + 6.0 * self.p2 * x;
            let j01 = 2.0 * x * y * dradial + 2.0 * self.p1 * x + 2.0 * self.p2 * y;
            let j10 = 2.0 * x * y * dradial + 2.0 * self.p1 * x + 2.0 * self.p2 * y;
            let j11 = radial + 2.0 * y * y * dradial + 6.0 * self.p1 * y + 2.0 * self.p2 * x;
            let det = j00 * j11 - j01 * j10;
            if !det.is_finite() || det.abs() < 1e-300 {
                break;
            }
            let dx = (j11 * fx - j01 * fy) / det;
            let dy = (j00 * fy - j10 * fx) / det;
            x -= dx;
            y -= dy;
            if dx.abs() < 1e-14 && dy.abs() < 1e-14 {
                break;
            }
        }
        Point2::new(x, y)
    }
}

/// A camera: intrinsics plus plumb_bob distortion (identity when undistorted).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Camera {
    /// Pinhole intrinsics, px.
    pub intrinsics: Intrinsics,
    /// Lens distortion on normalised coordinates.
    pub distortion: PlumbBob,
}

/// The fields of a ROS `sensor_msgs/CameraInfo` that define the camera model.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct CameraInfoModel {
    /// Image width, px.
    pub width: u32,
    /// Image height, px.
    pub height: u32,
    /// ROS distortion model name (`plumb_bob`, `rational_polynomial`, or empty for none).
    pub distortion_model: String,
    /// Distortion coefficients in ROS/OpenCV order.
    pub d: Vec<f64>,
    /// Camera matrix, row-major.
    pub k: [f64; 9],
}

impl Camera {
    /// An undistorted camera.
    pub fn pinhole(intrinsics: Intrinsics) -> Self {
        Self {
            intrinsics,
            distortion: PlumbBob::default(),
        }
    }

    /// The camera described by a ROS CameraInfo. `rational_polynomial` is accepted when its
    /// extra coefficients k4..k6 are zero (it then equals plumb_bob).
    ///
    /// # Errors
    /// [`CameraError`] for an unusable K, an unknown model or non-finite coefficients.
    pub fn from_camera_info(info: &CameraInfoModel) -> Result<Self, CameraError> {
        let intrinsics = Intrinsics::from_k(&info.k)?;
        let distortion = match info.distortion_model.as_str() {
            "" | "none" => {
                if info.d.iter().any(|&v| v != 0.0) {
                    return Err(CameraError::UnsupportedDistortion {
                        model: info.distortion_model.clone(),
                    });
                }
                PlumbBob::default()
            }
            "plumb_bob" => PlumbBob::from_coefficients(&info.d)?,
            "rational_polynomial" if info.d.iter().skip(5).all(|&v| v == 0.0) => {
                PlumbBob::from_coefficients(&info.d[..info.d.len().min(5)])?
            }
            other => {
                return Err(CameraError::UnsupportedDistortion {
                    model: other.to_string(),
                })
            }
        };
        Ok(Self {
            intrinsics,
            distortion,
        })
    }

    /// Projects a camera-frame point to (distorted) pixels; `None` behind the camera.
    #[inline]
    pub fn project(&self, p_cam: &Vector3<f64>) -> Option<Point2<f64>> {
        if !(p_cam.z > 0.0) {
            return None;
        }
        let n = Point2::new(p_cam.x / p_cam.z, p_cam.y / p_cam.z);
        Some(
            self.intrinsics
                .normalized_to_pixel(self.distortion.distort(n)),
        )
    }

    /// Removes lens distortion from a pixel, returning the pixel an ideal pinhole camera with the
    /// same K would see (what `cv2.undistortPoints(..., P=K)` returns).
    pub fn undistort_pixel(&self, px: Point2<f64>) -> Point2<f64> {
        if self.distortion.is_identity() {
            return px;
        }
        let n = self
            .distortion
            .undistort(self.intrinsics.pixel_to_normalized(px));
        self.intrinsics.normalized_to_pixel(n)
    }

    /// Normalised, undistorted image point of a pixel (what `cv2.undistortPoints` returns without
    /// `P`).
    pub fn pixel_to_normalized(&self, px: Point2<f64>) -> Point2<f64> {
        self.distortion
            .undistort(self.intrinsics.pixel_to_normalized(px))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    const LMO_K: [f64; 9] = [
        572.4114, 0.0, 325.2611, 0.0, 573.57043, 242.04899, 0.0, 0.0, 1.0,
    ];

    #[test]
    fn principal_point_projects_to_cx_cy() {
        let k = Intrinsics::from_k(&LMO_K).unwrap();
        let p = k.project(&Vector3::new(0.0, 0.0, 1000.0)).unwrap();
        assert_eq!((p.x, p.y), (325.2611, 242.04899));
    }

    #[test]
    fn hand_computed_projection_with_skew() {
        let k = Intrinsics::from_k(&[500.0, 2.0, 320.0, 0.0, 400.0, 240.0, 0.0, 0.0, 1.0]).unwrap();
        // x/z = 0.1, y/z = -0.05: u = 500·0.1 + 2·(-0.05) + 320 = 369.9, v = 400·(-0.05) + 240 = 220.
        let p = k.project(&Vector3::new(100.0, -50.0, 1000.0)).unwrap();
        assert!((p.x - 369.9).abs() < 1e-12 && (p.y - 220.0).abs() < 1e-12);
        let back = k.back_project(p, 1000.0);
        assert!((back - Vector3::new(100.0, -50.0, 1000.0)).norm() < 1e-9);
    }

    #[test]
    fn behind_camera_is_none() {
        let k = Intrinsics::from_k(&LMO_K).unwrap();
        assert!(k.project(&Vector3::new(0.0, 0.0, -1.0)).is_none());
        assert!(k.project(&Vector3::new(0.0, 0.0, 0.0)).is_none());
        assert!(k.project(&Vector3::new(0.0, 0.0, f64::NAN)).is_none());
    }

    #[test]
    fn bad_k_is_rejected_with_reason() {
        let mut k = LMO_K;
        k[0] = 0.0;
        assert!(matches!(
            Intrinsics::from_k(&k),
            Err(CameraError::Singular { .. })
        ));
        k = LMO_K;
        k[4] = f64::NAN;
        assert_eq!(
            Intrinsics::from_k(&k),
            Err(CameraError::NonFinite { index: 4 })
        );
        k = LMO_K;
        k[8] = 0.0;
        assert!(matches!(
            Intrinsics::from_k(&k),
            Err(CameraError::NotUpperTriangular { .. })
        ));
        assert!(Intrinsics::from_k(&[0.0; 9]).is_err());
    }

    #[test]
    fn camera_info_models() {
        let mut info = CameraInfoModel {
            width: 640,
            height: 480,
            distortion_model: "plumb_bob".into(),
            d: vec![-0.2, 0.05, 0.001, -0.002, 0.0],
            k: LMO_K,
        };
        let cam = Camera::from_camera_info(&info).unwrap();
        assert_eq!(cam.distortion.k1, -0.2);
        info.distortion_model = "equidistant".into();
        assert!(matches!(
            Camera::from_camera_info(&info),
            Err(CameraError::UnsupportedDistortion { .. })
        ));
        info.distortion_model = "rational_polynomial".into();
        info.d = vec![-0.2, 0.05, 0.001, -0.002, 0.0, 0.0, 0.0, 0.0];
        assert!(Camera::from_camera_info(&info).is_ok());
        info.d[6] = 0.1;
        assert!(Camera::from_camera_info(&info).is_err());
        info.distortion_model = String::new();
        info.d.clear();
        assert!(Camera::from_camera_info(&info)
            .unwrap()
            .distortion
            .is_identity());
    }

    #[test]
    fn distortion_hand_computed() {
        let d = PlumbBob::from_coefficients(&[0.1, 0.0, 0.0, 0.0, 0.0]).unwrap();
        // r² = 0.25 → factor 1.025.
        let p = d.distort(Point2::new(0.3, 0.4));
        assert!((p.x - 0.3075).abs() < 1e-15 && (p.y - 0.41).abs() < 1e-15);
    }

    proptest! {
        #[test]
        fn distortion_round_trip(
            k1 in -0.3f64..0.3, k2 in -0.05f64..0.05, p1 in -0.005f64..0.005,
            p2 in -0.005f64..0.005, k3 in -0.01f64..0.01,
            x in -0.55f64..0.55, y in -0.45f64..0.45,
        ) {
            // Only where the model is invertible: the radial map r ↦ r·(1 + k1 r² + …) must be
            // increasing out to this radius (real lenses are, over their field of view).
            let r2 = x * x + y * y;
            let slope = |t: f64| 1.0 + 3.0 * k1 * t + 5.0 * k2 * t * t + 7.0 * k3 * t * t * t;
            prop_assume!((0..=20).all(|i| slope(r2 * 1.3 * i as f64 / 20.0) > 0.3));
            let cam = Camera {
                intrinsics: Intrinsics::from_k(&LMO_K).unwrap(),
                distortion: PlumbBob { k1, k2, p1, p2, k3 },
            };
            // Distort then undistort returns the pixel to 1e-6 px, both ways round.
            let px = cam.project(&Vector3::new(x, y, 1.0)).unwrap();
            let n = cam.pixel_to_normalized(px);
            prop_assert!((n.x - x).abs() * LMO_K[0] < 1e-6 && (n.y - y).abs() * LMO_K[4] < 1e-6,
                "({x}, {y}) → {px:?} → {n:?}");
            let ideal = cam.undistort_pixel(px);
            let expect = cam.intrinsics.normalized_to_pixel(Point2::new(x, y));
            prop_assert!((ideal - expect).norm() < 1e-6);
        }

        #[test]
        fn pinhole_round_trip(x in -500.0f64..500.0, y in -500.0f64..500.0, z in 100.0f64..3000.0,
                              skew in -1.0f64..1.0) {
            let mut k = LMO_K;
            k[1] = skew;
            let intr = Intrinsics::from_k(&k).unwrap();
            let p = Vector3::new(x, y, z);
            let px = intr.project(&p).unwrap();
            prop_assert!((intr.back_project(px, z) - p).norm() < 1e-9 * z);
            let b = intr.bearing(px);
            prop_assert!((b - p.normalize()).norm() < 1e-12);
        }
    }
}
