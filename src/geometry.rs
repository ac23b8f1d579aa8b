//! Rigid poses and pose errors: geodesic rotation error (plain and symmetry-aware), translation
//! error, ADD and ADD-S.
//!
//! A [`Pose`] maps model to camera: `x_cam = R · x_model + t`, model points and `t` in mm (BOP).
//!
//! Numerical trap: the textbook `θ = arccos((tr(R̂ Rᵀ) − 1) / 2)` loses half of the significant
//! digits near 0° and 180° (the derivative of arccos is unbounded at ±1: a rounding error of
//! 1e-16 in the trace becomes ~1e-6° near 0°). [`rotation_error_deg`] uses the equivalent
//! `θ = atan2(‖vex(Q − Qᵀ)‖, tr(Q) − 1)`, i.e. `atan2(sin θ, cos θ)` with `sin θ` taken
//! from the skew-symmetric part of `Q = R̂ Rᵀ`: near 0° the sine carries the angle, near 180° the
//! cosine does, so both ends are exact to rounding.
//! `tests::rotation_error_is_stable_near_0_and_180` pins it.

use nalgebra::{Matrix3, Rotation3, Unit, Vector3};

/// A rigid transform `x_target = R · x_source + t`, translation in mm.
///
/// An object's pose maps the model frame to the camera frame (source = model, target =
/// camera), and that is what every `Pose` outside the testbed generator is. The generator
/// also places models and cameras in its world; it names those transforms
/// `<target>_from_<source>` (`world_from_model`, `cam_from_world`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pose {
    /// Rotation source → target (orthonormal, det +1); for an object's pose model → camera.
    pub rotation: Matrix3<f64>,
    /// The source origin in the target frame, mm; for an object's pose the model origin in
    /// the camera frame.
    pub translation_mm: Vector3<f64>,
}

impl Pose {
    /// A pose from a rotation and a translation (mm).
    pub fn new(rotation: Matrix3<f64>, translation_mm: Vector3<f64>) -> Self {
        Self {
            rotation,
            translation_mm,
        }
    }

    /// From BOP / JSON row-major lists: `cam_R_m2c` (9 values) and `cam_t_m2c` (3 values, mm).
    pub fn from_row_major(r: &[f64; 9], t_mm: &[f64; 3]) -> Self {
        Self {
            rotation: Matrix3::from_row_slice(r),
            translation_mm: Vector3::from_column_slice(t_mm),
        }
    }

    /// The rotation as a row-major list (BOP `cam_R_m2c`).
    pub fn rotation_row_major(&self) -> [f64; 9] {
        let r = &self.rotation;
        [
            r[(0, 0)],
            r[(0, 1)],
            r[(0, 2)],
            r[(1, 0)],
            r[(1, 1)],
            r[(1, 2)],
            r[(2, 0)],
            r[(2, 1)],
            r[(2, 2)],
        ]
    }

    /// The translation as a list, mm (BOP `cam_t_m2c`).
    pub fn translation_list_mm(&self) -> [f64; 3] {
        [
            self.translation_mm.x,
            self.translation_mm.y,
            self.translation_mm.z,
        ]
    }

    /// Maps a model point (mm) into the camera frame (mm).
    #[inline]
    pub fn transform(&self, x_model: &Vector3<f64>) -> Vector3<f64> {
        self.rotation * x_model + self.translation_mm
    }

    /// The identity transform.
    pub fn identity() -> Self {
        Self::new(Matrix3::identity(), Vector3::zeros())
    }

    /// `self ∘ inner`: first `inner` (source → middle), then `self` (middle → target).
    pub fn compose(&self, inner: &Pose) -> Pose {
        Pose::new(
            self.rotation * inner.rotation,
            self.rotation * inner.translation_mm + self.translation_mm,
        )
    }

    /// The inverse transform (target → source); the rotation is taken as orthonormal.
    pub fn inverse(&self) -> Pose {
        let rt = self.rotation.transpose();
        Pose::new(rt, -(rt * self.translation_mm))
    }

    /// True when every entry is finite.
    pub fn is_finite(&self) -> bool {
        self.rotation.iter().all(|v| v.is_finite())
            && self.translation_mm.iter().all(|v| v.is_finite())
    }
}

/// A rigid self-map of a model (BOP `symmetries_discrete` entry, or a sample of a continuous
/// symmetry): `x ↦ R x + t`, t in mm.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Symmetry {
    /// Rotation part.
    pub rotation: Matrix3<f64>,
    /// Translation part, mm.
    pub translation_mm: Vector3<f64>,
}

impl Symmetry {
    /// The identity (every object has it).
    pub fn identity() -> Self {
        Self {
            rotation: Matrix3::identity(),
            translation_mm: Vector3::zeros(),
        }
    }

    /// As a BOP 4×4 row-major flattened transform (16 values, translation in mm).
    pub fn to_bop_4x4(&self) -> [f64; 16] {
        let (r, t) = (&self.rotation, &self.translation_mm);
        [
            r[(0, 0)],
            r[(0, 1)],
            r[(0, 2)],
            t.x,
            r[(1, 0)],
            r[(1, 1)],
            r[(1, 2)],
            t.y,
            r[(2, 0)],
            r[(2, 1)],
            r[(2, 2)],
            t.z,
            0.0,
            0.0,
            0.0,
            1.0,
        ]
    }

    /// From a BOP 4×4 row-major flattened transform (16 values, translation in mm).
    pub fn from_bop_4x4(m: &[f64; 16]) -> Self {
        Self {
            rotation: Matrix3::new(m[0], m[1], m[2], m[4], m[5], m[6], m[8], m[9], m[10]),
            translation_mm: Vector3::new(m[3], m[7], m[11]),
        }
    }
}

/// A BOP continuous symmetry: rotation about `axis` through `offset_mm`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ContinuousSymmetry {
    /// Rotation axis in the model frame (need not be unit length; must be non-zero).
    pub axis: Vector3<f64>,
    /// A point on the axis, mm.
    pub offset_mm: Vector3<f64>,
}

/// Default angular step for sampling continuous symmetries: bop_toolkit's `max_sym_disc_step`
/// of 0.01 rad gives ceil(π / 0.01) = 315 samples per full turn.
pub const CONTINUOUS_SYMMETRY_STEP_RAD: f64 = 0.01;

/// Every symmetry transform of an object, as bop_toolkit's `get_symmetry_transformations`
/// builds them: the identity, the discrete ones, and each continuous symmetry sampled at
/// `ceil(π / max_step_rad)` angles per turn, combined with every discrete one.
pub fn symmetry_transforms(
    discrete: &[Symmetry],
    continuous: &[ContinuousSymmetry],
    max_step_rad: f64,
) -> Vec<Symmetry> {
    let mut discrete_all = vec![Symmetry::identity()];
    discrete_all.extend_from_slice(discrete);
    let mut continuous_all = vec![Symmetry::identity()];
    let steps = (std::f64::consts::PI / max_step_rad).ceil().max(1.0) as usize;
    for sym in continuous {
        let Some(axis) = Unit::try_new(sym.axis, 1e-12) else {
            continue;
        };
        for i in 1..steps {
            let angle = i as f64 * std::f64::consts::TAU / steps as f64;
            let r = *Rotation3::from_axis_angle(&axis, angle).matrix();
            continuous_all.push(Symmetry {
                rotation: r,
                translation_mm: -r * sym.offset_mm + sym.offset_mm,
            });
        }
    }
    let mut out = Vec::with_capacity(discrete_all.len() * continuous_all.len());
    for c in &continuous_all {
        for d in &discrete_all {
            out.push(Symmetry {
                rotation: c.rotation * d.rotation,
                translation_mm: c.rotation * d.translation_mm + c.translation_mm,
            });
        }
    }
    out
}

/// Geodesic angle between two rotations, degrees in [0, 180]:
/// `θ = arccos((tr(R_est R_gtᵀ) − 1) / 2)`, computed stably (see the module doc).
pub fn rotation_error_deg(r_est: &Matrix3<f64>, r_gt: &Matrix3<f64>) -> f64 {
    let q = r_est * r_gt.transpose();
    // 2 sin θ · axis = vex(Q − Qᵀ); 2 cos θ = tr(Q) − 1.
    let two_sin = Vector3::new(
        q[(2, 1)] - q[(1, 2)],
        q[(0, 2)] - q[(2, 0)],
        q[(1, 0)] - q[(0, 1)],
    )
    .norm();
    let two_cos = q.trace() - 1.0;
    two_sin.atan2(two_cos).to_degrees()
}

/// Symmetry-aware rotation error, degrees: the minimum of [`rotation_error_deg`] over
/// `R_gt · S` for every symmetry S of the object (include the identity in `symmetries`, as
/// [`symmetry_transforms`] does).
pub fn rotation_error_sym_deg(
    r_est: &Matrix3<f64>,
    r_gt: &Matrix3<f64>,
    symmetries: &[Symmetry],
) -> f64 {
    let mut best = rotation_error_deg(r_est, r_gt);
    for s in symmetries {
        best = best.min(rotation_error_deg(r_est, &(r_gt * s.rotation)));
    }
    best
}

/// Euclidean distance between translations, mm.
pub fn translation_error_mm(t_est: &Vector3<f64>, t_gt: &Vector3<f64>) -> f64 {
    (t_est - t_gt).norm()
}

/// ADD (Hinterstoisser et al. 2012): mean distance between model points transformed by the two
/// poses, mm. NaN for an empty point set.
pub fn add_mm(est: &Pose, gt: &Pose, points_mm: &[Vector3<f64>]) -> f64 {
    let sum: f64 = points_mm
        .iter()
        .map(|x| (est.transform(x) - gt.transform(x)).norm())
        .sum();
    sum / points_mm.len() as f64
}

/// ADD-S: mean over model points under the estimate of the distance to the closest model point
/// under the ground truth, mm (for symmetric objects). Exact nearest neighbour, O(N²): intended
/// for the few thousand vertices of a decimated model. NaN for an empty point set.
pub fn adds_mm(est: &Pose, gt: &Pose, points_mm: &[Vector3<f64>]) -> f64 {
    let gt_pts: Vec<Vector3<f64>> = points_mm.iter().map(|x| gt.transform(x)).collect();
    let sum: f64 = points_mm
        .iter()
        .map(|x| {
            let e = est.transform(x);
            gt_pts
                .iter()
                .map(|g| (e - g).norm_squared())
                .fold(f64::INFINITY, f64::min)
                .sqrt()
        })
        .sum();
    sum / points_mm.len() as f64
}

/// Largest element of `|R Rᵀ − I|`: how far a 3×3 matrix is from orthonormal (0 for a rotation,
/// to rounding).
pub fn orthonormality_error(r: &Matrix3<f64>) -> f64 {
    (r * r.transpose() - Matrix3::identity()).abs().max()
}

/// Whether `r` is a rotation: finite, `|R Rᵀ − I|∞ ≤ tolerance` and `det R > 0` (then
/// `det R = +1` to the same order).
pub fn is_rotation(r: &Matrix3<f64>, tolerance: f64) -> bool {
    r.iter().all(|e| e.is_finite()) && orthonormality_error(r) <= tolerance && r.determinant() > 0.0
}

/// The rotation closest to `m` in the Frobenius norm (`U diag(1, 1, det(U Vᵀ)) Vᵀ` from the SVD
/// `m = U Σ Vᵀ`, the orthogonal Procrustes solution). `None` when `m` is not finite or its rank is
/// below 2, where that rotation is not unique. For a matrix that is already a rotation to
/// rounding, it returns the same matrix to rounding.
pub fn nearest_rotation(m: &Matrix3<f64>) -> Option<Matrix3<f64>> {
    if !m.iter().all(|e| e.is_finite()) {
        return None;
    }
    let svd = m.svd(true, true);
    let (u, v_t) = (svd.u?, svd.v_t?);
    let s = svd.singular_values;
    // nalgebra does not promise an order: the sign fix goes on the smallest singular value.
    let mut sorted = [s[0], s[1], s[2]];
    sorted.sort_by(|a, b| b.total_cmp(a));
    if !(sorted[0] > 0.0) || !(sorted[1] > 1e-12 * sorted[0]) {
        return None;
    }
    let mut diag = Vector3::new(1.0, 1.0, 1.0);
    diag[s.imin()] = (u * v_t).determinant().signum();
    let r = u * Matrix3::from_diagonal(&diag) * v_t;
    r.iter().all(|e| e.is_finite()).then_some(r)
}

/// Rotation by `angle_rad` about `axis` (any non-zero length).
pub fn axis_angle(axis: Vector3<f64>, angle_rad: f64) -> Matrix3<f64> {
    *Rotation3::from_axis_angle(&Unit::new_normalize(axis), angle_rad).matrix()
}

/// Rotation from a Rodrigues vector (axis × angle, rad), as OpenCV's `rvec`.
pub fn rotation_from_rodrigues(rvec: &Vector3<f64>) -> Matrix3<f64> {
    *Rotation3::new(*rvec).matrix()
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn rz(deg: f64) -> Matrix3<f64> {
        axis_angle(Vector3::z(), deg.to_radians())
    }

    #[test]
    fn hand_made_rotations() {
        let i = Matrix3::identity();
        assert_eq!(rotation_error_deg(&i, &i), 0.0);
        assert!((rotation_error_deg(&rz(90.0), &i) - 90.0).abs() < 1e-12);
        assert!((rotation_error_deg(&rz(180.0), &i) - 180.0).abs() < 1e-12);
        let flip = Matrix3::new(1.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, -1.0);
        assert!((rotation_error_deg(&flip, &i) - 180.0).abs() < 1e-12);
        let rx = axis_angle(Vector3::x(), 0.3);
        assert!((rotation_error_deg(&(rx * rz(30.0)), &rx) - 30.0).abs() < 1e-12);
    }

    #[test]
    fn rotation_error_is_stable_near_0_and_180() {
        let i = Matrix3::identity();
        for &deg in &[1e-9, 1e-7, 1e-5, 1e-3] {
            let e = rotation_error_deg(&rz(deg), &i);
            assert!((e - deg).abs() < 1e-3 * deg, "{deg}° gave {e}°");
            let e = rotation_error_deg(&rz(180.0 - deg), &i);
            assert!(
                (e - (180.0 - deg)).abs() < 1e-9,
                "{}° gave {e}°",
                180.0 - deg
            );
        }
        // The arccos formula cannot see 1e-7°: document the trap by showing it.
        let q = rz(1e-7);
        let naive = (((q.trace() - 1.0) / 2.0).clamp(-1.0, 1.0))
            .acos()
            .to_degrees();
        assert!((naive - 1e-7).abs() > 1e-8);
    }

    #[test]
    fn symmetric_object_at_symmetric_pose_gives_zero() {
        // An egg-box-like object: 180° about its z axis maps it onto itself.
        let sym = Symmetry::from_bop_4x4(&[
            -1.0, 0.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0,
        ]);
        let syms = symmetry_transforms(&[sym], &[], CONTINUOUS_SYMMETRY_STEP_RAD);
        assert_eq!(syms.len(), 2);
        let r_gt = axis_angle(Vector3::new(1.0, 2.0, 3.0), 0.7);
        let r_est = r_gt * rz(180.0);
        assert!((rotation_error_deg(&r_est, &r_gt) - 180.0).abs() < 1e-9);
        assert!(rotation_error_sym_deg(&r_est, &r_gt, &syms) < 1e-9);
        // A 10° error on top of the symmetric pose stays 10°.
        let r_est = r_gt * rz(190.0);
        assert!((rotation_error_sym_deg(&r_est, &r_gt, &syms) - 10.0).abs() < 1e-9);
    }

    #[test]
    fn continuous_symmetry_samples() {
        let cont = ContinuousSymmetry {
            axis: Vector3::z(),
            offset_mm: Vector3::new(0.0, 0.0, 0.0),
        };
        let syms = symmetry_transforms(&[], &[cont], CONTINUOUS_SYMMETRY_STEP_RAD);
        assert_eq!(syms.len(), 315);
        let r_gt = axis_angle(Vector3::new(0.2, -1.0, 0.4), 1.1);
        // Any rotation about the axis is within half a step of a sample.
        let r_est = r_gt * rz(123.456);
        let half_step = 180.0 / 315.0;
        assert!(rotation_error_sym_deg(&r_est, &r_gt, &syms) <= half_step + 1e-9);
    }

    #[test]
    fn translation_add_adds() {
        let pts = vec![
            Vector3::new(50.0, 0.0, 0.0),
            Vector3::new(-50.0, 0.0, 0.0),
            Vector3::new(0.0, 30.0, 0.0),
            Vector3::new(0.0, -30.0, 0.0),
        ];
        let gt = Pose::new(Matrix3::identity(), Vector3::new(0.0, 0.0, 800.0));
        let shifted = Pose::new(Matrix3::identity(), Vector3::new(3.0, 4.0, 800.0));
        assert!(
            (translation_error_mm(&shifted.translation_mm, &gt.translation_mm) - 5.0).abs() < 1e-12
        );
        assert!((add_mm(&shifted, &gt, &pts) - 5.0).abs() < 1e-12);
        // 180° about z maps the point set onto itself: ADD is large, ADD-S is zero.
        let flipped = Pose::new(rz(180.0), gt.translation_mm);
        assert!((add_mm(&flipped, &gt, &pts) - 80.0).abs() < 1e-9);
        assert!(adds_mm(&flipped, &gt, &pts) < 1e-9);
    }

    #[test]
    fn row_major_round_trip() {
        let r = axis_angle(Vector3::new(1.0, 0.5, -0.2), 0.9);
        let p = Pose::new(r, Vector3::new(1.0, 2.0, 3.0));
        let q = Pose::from_row_major(&p.rotation_row_major(), &p.translation_list_mm());
        assert_eq!(p, q);
        // Row-major means the first three values are the first row.
        assert_eq!(p.rotation_row_major()[1], r[(0, 1)]);
    }

    proptest! {
        #[test]
        fn error_of_composed_rotation_is_its_angle(
            ax in -1.0f64..1.0, ay in -1.0f64..1.0, az in -1.0f64..1.0,
            bx in -1.0f64..1.0, by in -1.0f64..1.0, bz in -1.0f64..1.0,
            angle in 0.0f64..(std::f64::consts::PI - 1e-6),
        ) {
            prop_assume!(Vector3::new(ax, ay, az).norm() > 1e-3);
            prop_assume!(Vector3::new(bx, by, bz).norm() > 1e-3);
            let base = axis_angle(Vector3::new(bx, by, bz), 1.0);
            let delta = axis_angle(Vector3::new(ax, ay, az), angle);
            let e = rotation_error_deg(&(delta * base), &base);
            prop_assert!((e - angle.to_degrees()).abs() < 1e-9);
            // Symmetric in its arguments.
            let e2 = rotation_error_deg(&base, &(delta * base));
            prop_assert!((e - e2).abs() < 1e-9);
        }
    }
}
