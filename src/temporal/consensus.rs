//! The robust consensus of a track's recent poses in the fixed frame: the largest group of
//! poses that agree with one another (rotation within `agree_deg` up to the object's
//! symmetries, translation within `agree_mm`), each re-expressed by the symmetry that brings it
//! nearest the group's seed, then the geodesic L1 median of their rotations and the
//! per-axis median of their translations.
//!
//! A median alone breaks down once half the poses are wrong, and a weak network gets most
//! rotations wrong: the mode-seeking step first finds the poses that agree (wrong ones rarely
//! agree with each other), and the median then averages within that group only.

use nalgebra::{Matrix3, Rotation3, Vector3};

use crate::geometry::{rotation_error_deg, Pose, Symmetry};

/// The consensus of a set of poses (model → fixed frame, mm).
#[derive(Debug, Clone, PartialEq)]
pub struct Consensus {
    /// The consensus pose (model → fixed frame, mm).
    pub pose: Pose,
    /// Indices (into the given poses) of the agreeing group, ascending.
    pub members: Vec<usize>,
}

/// `pose` re-expressed by the symmetry `S` of `symmetries` (the identity included or not)
/// whose `pose ∘ S` is nearest `reference` in rotation; returns it and that angle, degrees.
pub fn nearest_equivalent(
    pose: &Pose,
    reference: &Matrix3<f64>,
    symmetries: &[Symmetry],
) -> (Pose, f64) {
    let mut best = (*pose, rotation_error_deg(&pose.rotation, reference));
    for s in symmetries {
        let r = pose.rotation * s.rotation;
        let d = rotation_error_deg(&r, reference);
        if d < best.1 {
            best = (
                Pose::new(r, pose.rotation * s.translation_mm + pose.translation_mm),
                d,
            );
        }
    }
    best
}

/// The rotation vector (axis · angle, rad) of a rotation matrix, accurate near the identity
/// (the angle from atan2, as [`rotation_error_deg`]).
fn log_map(m: &Matrix3<f64>) -> Vector3<f64> {
    let v = 0.5
        * Vector3::new(
            m[(2, 1)] - m[(1, 2)],
            m[(0, 2)] - m[(2, 0)],
            m[(1, 0)] - m[(0, 1)],
        );
    let s = v.norm();
    let angle = s.atan2(0.5 * (m.trace() - 1.0));
    if angle < std::f64::consts::PI - 1e-6 {
        if s < 1e-300 {
            return Vector3::zeros();
        }
        return v * (angle / s);
    }
    // Near a half turn the antisymmetric part vanishes: nalgebra's eigen-based form.
    Rotation3::from_matrix_unchecked(*m).scaled_axis()
}

/// Σ geodesic distance (rad) from `r` to each of `rotations`: the L1 median's objective.
fn l1_cost(r: &Matrix3<f64>, rotations: &[Matrix3<f64>]) -> f64 {
    rotations
        .iter()
        .map(|x| rotation_error_deg(r, x).to_radians())
        .sum()
}

/// Geodesic L1 median of rotations (Weiszfeld's iteration in the tangent space at the current
/// estimate, as Hartley et al., "Rotation averaging", IJCV 2013), started at `start`; at most
/// `iterations` steps, stopping when a step is below 1e-12 rad. An L1 median often lies on a
/// sample, where Weiszfeld only creeps: a sample with a clearly lower cost than the iterate
/// wins. With an even count the minimisers can be a whole arc; the start decides then.
pub fn geodesic_median(
    rotations: &[Matrix3<f64>],
    start: &Matrix3<f64>,
    iterations: usize,
) -> Matrix3<f64> {
    let mut estimate = *start;
    for _ in 0..iterations {
        let mut num = Vector3::zeros();
        let mut den = 0.0;
        for r in rotations {
            let delta = log_map(&(estimate.transpose() * r));
            // At a sample the Weiszfeld weight is unbounded: bounded at 1e6 /rad, a sample
            // under the estimate holds it (two samples: the start stays, no oscillation).
            let norm = delta.norm().max(1e-6);
            num += delta / norm;
            den += 1.0 / norm;
        }
        let step = num / den;
        estimate *= Rotation3::new(step).matrix();
        if step.norm() < 1e-12 {
            break;
        }
    }
    let mut best = (l1_cost(&estimate, rotations), estimate);
    for r in rotations {
        let c = l1_cost(r, rotations);
        // Only a clearly lower cost wins: ties (a whole geodesic of minimisers) keep the
        // iterate, whatever rounding says.
        if c < best.0 - 1e-9 {
            best = (c, *r);
        }
    }
    best.1
}

/// Median of each coordinate (the mean of the two middle values for an even count).
pub fn coordinate_median(points: &[Vector3<f64>]) -> Vector3<f64> {
    let mut out = Vector3::zeros();
    for axis in 0..3 {
        let mut v: Vec<f64> = points.iter().map(|p| p[axis]).collect();
        v.sort_by(f64::total_cmp);
        let n = v.len();
        out[axis] = match n {
            0 => f64::NAN,
            _ if n % 2 == 1 => v[n / 2],
            _ => 0.5 * (v[n / 2 - 1] + v[n / 2]),
        };
    }
    out
}

/// Rotation distance between two poses up to the object's symmetries, degrees: the minimum
/// over `b ∘ S` (S in `symmetries`, the identity always tried).
pub fn symmetric_distance_deg(a: &Matrix3<f64>, b: &Matrix3<f64>, symmetries: &[Symmetry]) -> f64 {
    symmetries
        .iter()
        .map(|s| rotation_error_deg(a, &(b * s.rotation)))
        .fold(rotation_error_deg(a, b), f64::min)
}

/// The consensus of `poses` (model → fixed frame, mm; oldest first), `None` when empty.
///
/// The seed is the pose with the most others within `agree_deg` (up to `symmetries`) and
/// `agree_mm`; ties go to the most recent. Its group is re-expressed by the symmetry nearest
/// the seed, then averaged (geodesic median, coordinate median).
pub fn consensus(
    poses: &[Pose],
    symmetries: &[Symmetry],
    agree_deg: f64,
    agree_mm: f64,
) -> Option<Consensus> {
    let n = poses.len();
    if n == 0 {
        return None;
    }
    let mut agree = vec![vec![false; n]; n];
    for i in 0..n {
        agree[i][i] = true;
        for j in i + 1..n {
            let near = (poses[i].translation_mm - poses[j].translation_mm).norm() <= agree_mm
                && symmetric_distance_deg(&poses[i].rotation, &poses[j].rotation, symmetries)
                    <= agree_deg;
            agree[i][j] = near;
            agree[j][i] = near;
        }
    }
    let support = |i: usize| agree[i].iter().filter(|&&a| a).count();
    // Later indices win ties (the most recent pose).
    let seed = (0..n).max_by_key(|&i| (support(i), i))?;
    let members: Vec<usize> = (0..n).filter(|&j| agree[seed][j]).collect();
    let aligned: Vec<Pose> = members
        .iter()
        .map(|&j| nearest_equivalent(&poses[j], &poses[seed].rotation, symmetries).0)
        .collect();
    let rotations: Vec<Matrix3<f64>> = aligned.iter().map(|p| p.rotation).collect();
    let translations: Vec<Vector3<f64>> = aligned.iter().map(|p| p.translation_mm).collect();
    Some(Consensus {
        pose: Pose::new(
            geodesic_median(&rotations, &poses[seed].rotation, 20),
            coordinate_median(&translations),
        ),
        members,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::axis_angle;
    use proptest::prelude::*;

    fn pose(axis: [f64; 3], deg: f64, t: [f64; 3]) -> Pose {
        Pose::new(
            axis_angle(Vector3::from(axis), deg.to_radians()),
            Vector3::from(t),
        )
    }

    #[test]
    fn median_of_rotations_about_one_axis_is_the_middle_angle() {
        // Rotations about z by 0, 2, 3, 10 and 50 degrees: the L1 median on a geodesic is the
        // median angle, 3 degrees, whatever the outlier at 50.
        let rs: Vec<Matrix3<f64>> = [0.0, 2.0, 3.0, 10.0, 50.0]
            .iter()
            .map(|&d: &f64| axis_angle(Vector3::z(), d.to_radians()))
            .collect();
        let m = geodesic_median(&rs, &rs[0], 50);
        assert!(rotation_error_deg(&m, &axis_angle(Vector3::z(), 3f64.to_radians())) < 1e-6);
    }

    #[test]
    fn coordinate_median_by_hand() {
        let p = [
            Vector3::new(1.0, 10.0, -3.0),
            Vector3::new(2.0, 40.0, -1.0),
            Vector3::new(9.0, 20.0, -2.0),
            Vector3::new(3.0, 30.0, 100.0),
        ];
        assert_eq!(coordinate_median(&p), Vector3::new(2.5, 25.0, -1.5));
    }

    #[test]
    fn consensus_ignores_scattered_outliers_even_when_they_are_the_majority() {
        // Three poses agree near 20° about x at (0, 0, 500); four scattered wrong ones.
        let mut poses = vec![
            pose([1.0, 0.0, 0.0], 20.0, [0.0, 0.0, 500.0]),
            pose([1.0, 0.0, 0.0], 22.0, [2.0, 0.0, 501.0]),
            pose([1.0, 0.0, 0.0], 18.0, [-1.0, 1.0, 499.0]),
        ];
        poses.push(pose([0.0, 1.0, 0.0], 90.0, [0.0, 0.0, 500.0]));
        poses.push(pose([0.0, 0.0, 1.0], 140.0, [30.0, 0.0, 560.0]));
        poses.push(pose([1.0, 1.0, 0.0], 60.0, [0.0, 50.0, 500.0]));
        poses.push(pose([1.0, 0.0, 1.0], 170.0, [0.0, 0.0, 400.0]));
        let c = consensus(&poses, &[], 5.0, 10.0).unwrap();
        assert_eq!(c.members, vec![0, 1, 2]);
        let truth = axis_angle(Vector3::x(), 20f64.to_radians());
        assert!(rotation_error_deg(&c.pose.rotation, &truth) < 1e-6);
        assert_eq!(c.pose.translation_mm, Vector3::new(0.0, 0.0, 500.0));
    }

    #[test]
    fn a_symmetric_object_flipped_by_its_symmetry_still_agrees() {
        // A 180° symmetry about the model's z axis: a pose and its flipped twin are one pose.
        let flip = Symmetry {
            rotation: axis_angle(Vector3::z(), std::f64::consts::PI),
            translation_mm: Vector3::zeros(),
        };
        let a = pose([1.0, 0.0, 0.0], 30.0, [0.0, 0.0, 600.0]);
        let b = Pose::new(a.rotation * flip.rotation, a.translation_mm);
        assert!(rotation_error_deg(&a.rotation, &b.rotation) > 179.0);
        assert!(symmetric_distance_deg(&a.rotation, &b.rotation, &[flip]) < 1e-6);
        let c = consensus(&[a, b, a], &[flip], 5.0, 10.0).unwrap();
        assert_eq!(c.members, vec![0, 1, 2]);
        // The seed is the most recent pose (a); the flipped one is re-expressed like it.
        assert!(rotation_error_deg(&c.pose.rotation, &a.rotation) < 1e-6);
        let (same, d) = nearest_equivalent(&b, &a.rotation, &[flip]);
        assert!(d < 1e-6 && rotation_error_deg(&same.rotation, &a.rotation) < 1e-6);
    }

    proptest! {
        #[test]
        fn the_median_of_poses_spread_evenly_about_a_centre_is_the_centre(
            ax in -1.0f64..1.0, ay in -1.0f64..1.0, az in 0.1f64..1.0, deg in 0.0f64..170.0,
            spread in 0.5f64..4.0,
        ) {
            // Pairs of rotations ±spread about the three axes around a centre: symmetric about
            // it, so the median is the centre.
            let centre = axis_angle(Vector3::new(ax, ay, az), deg.to_radians());
            let mut rs = vec![centre];
            for axis in [Vector3::x(), Vector3::y(), Vector3::z()] {
                for sign in [-1.0, 1.0] {
                    rs.push(centre * axis_angle(axis, sign * spread.to_radians()));
                }
            }
            let m = geodesic_median(&rs, &rs[1], 50);
            prop_assert!(rotation_error_deg(&m, &centre) < 1e-4);
        }
    }
}
