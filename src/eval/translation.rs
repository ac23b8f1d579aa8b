//! Translation failures (not in the paper, which leaves them to future work): labels from the
//! translation error or BOP's ADD(-S) against a share of the object's diameter, for a second
//! detector per object beside the rotation one.

use std::collections::BTreeMap;

use nalgebra::{Matrix3, Vector3};

use super::records::Record;

/// Points the ADD(-S) error is averaged over, at most (a regular subsample of the mesh).
pub const ADD_POINTS: usize = 500;

/// What the translation labels need of one object.
#[derive(Debug, Clone, PartialEq)]
pub struct ObjectGeometry {
    /// Largest distance between two model vertices, mm (BOP `diameter`).
    pub diameter_mm: f64,
    /// Model points for ADD(-S), mm, model frame.
    pub points_mm: Vec<Vector3<f64>>,
    /// Symmetric (BOP lists symmetries): ADD-S (closest point) instead of ADD.
    pub symmetric: bool,
}

/// The translation labels of the report: which poses count as translation failures.
#[derive(Debug, Clone, PartialEq)]
pub struct TranslationTruth {
    /// Per BOP object id.
    pub objects: BTreeMap<u32, ObjectGeometry>,
    /// A translation error above this share of the diameter is a failure (0.1).
    pub share: f64,
}

/// The two label sets.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TranslationLabels {
    /// ‖t̂ − t‖ > share · diameter (`labels: "translation"`).
    Translation,
    /// ADD(-S) > 0.1 · diameter, BOP's usual criterion (`labels: "add"`).
    Add,
}

impl TranslationLabels {
    /// Both, in the report's order.
    pub const ALL: [TranslationLabels; 2] =
        [TranslationLabels::Translation, TranslationLabels::Add];

    /// The `labels` value of the report's rows.
    pub fn name(&self) -> &'static str {
        match self {
            TranslationLabels::Translation => "translation",
            TranslationLabels::Add => "add",
        }
    }
}

/// Regular subsample of `points` to at most `n` (every ⌈len / n⌉-th point).
pub fn subsample(points: &[Vector3<f64>], n: usize) -> Vec<Vector3<f64>> {
    let step = points.len().div_ceil(n.max(1)).max(1);
    points.iter().step_by(step).copied().collect()
}

/// ADD (mean distance between corresponding model points under the two poses) or, for a
/// symmetric object, ADD-S (mean distance from each point under the estimate to the closest
/// point under the truth), mm.
pub fn add_mm(
    points: &[Vector3<f64>],
    (r, t): (&Matrix3<f64>, &Vector3<f64>),
    (r_gt, t_gt): (&Matrix3<f64>, &Vector3<f64>),
    symmetric: bool,
) -> f64 {
    if points.is_empty() {
        return f64::NAN;
    }
    let est: Vec<Vector3<f64>> = points.iter().map(|x| r * x + t).collect();
    let gt: Vec<Vector3<f64>> = points.iter().map(|x| r_gt * x + t_gt).collect();
    let total: f64 = if symmetric {
        est.iter()
            .map(|e| {
                gt.iter()
                    .map(|g| (e - g).norm_squared())
                    .fold(f64::INFINITY, f64::min)
                    .sqrt()
            })
            .sum()
    } else {
        est.iter().zip(&gt).map(|(e, g)| (e - g).norm()).sum()
    };
    total / points.len() as f64
}

impl TranslationTruth {
    /// From BOP model infos (diameters, symmetries) and each object's mesh vertices (mm),
    /// subsampled to [`ADD_POINTS`]; objects without vertices are left out.
    pub fn from_models(
        infos: &BTreeMap<u32, crate::bop::ModelInfo>,
        vertices_mm: &BTreeMap<u32, Vec<Vector3<f64>>>,
        share: f64,
    ) -> Self {
        let objects = infos
            .iter()
            .filter_map(|(id, info)| {
                let v = vertices_mm.get(id).filter(|v| !v.is_empty())?;
                Some((
                    *id,
                    ObjectGeometry {
                        diameter_mm: info.diameter,
                        points_mm: subsample(v, ADD_POINTS),
                        symmetric: !info.symmetries_discrete.is_empty()
                            || !info.symmetries_continuous.is_empty(),
                    },
                ))
            })
            .collect();
        Self { objects, share }
    }

    /// Whether the record's pose is a translation failure under `labels`; `None` for an
    /// object without geometry or a record without a pose.
    pub fn label(&self, r: &Record, labels: TranslationLabels) -> Option<bool> {
        let o = self.objects.get(&r.obj_id)?;
        match labels {
            TranslationLabels::Translation => Some(r.trans_err_mm? > self.share * o.diameter_mm),
            TranslationLabels::Add => {
                let pose = r.pose()?;
                let rot_gt = Matrix3::from_row_slice(&r.r_gt);
                let t_gt = Vector3::from(r.t_gt);
                let add = add_mm(
                    &o.points_mm,
                    (&pose.rotation, &pose.translation_mm),
                    (&rot_gt, &t_gt),
                    o.symmetric,
                );
                Some(add > 0.1 * o.diameter_mm)
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::axis_angle;

    fn square() -> Vec<Vector3<f64>> {
        vec![
            Vector3::new(-50.0, -50.0, 0.0),
            Vector3::new(50.0, -50.0, 0.0),
            Vector3::new(50.0, 50.0, 0.0),
            Vector3::new(-50.0, 50.0, 0.0),
        ]
    }

    #[test]
    fn add_of_an_offset_is_its_length_and_add_s_forgives_a_symmetry() {
        let i = Matrix3::identity();
        let t = Vector3::new(0.0, 0.0, 1000.0);
        let off = Vector3::new(3.0, 4.0, 1000.0);
        assert!((add_mm(&square(), (&i, &off), (&i, &t), false) - 5.0).abs() < 1e-12);
        // A quarter turn about z maps the square onto itself: ADD sees each corner 100 mm from
        // its own place, ADD-S sees nothing.
        let quarter = axis_angle(Vector3::z(), std::f64::consts::FRAC_PI_2);
        let add = add_mm(&square(), (&quarter, &t), (&i, &t), false);
        assert!((add - 100.0).abs() < 1e-9, "{add}");
        let adds = add_mm(&square(), (&quarter, &t), (&i, &t), true);
        assert!(adds < 1e-9, "{adds}");
        assert_eq!(subsample(&square(), 2).len(), 2);
        assert_eq!(subsample(&square(), 10).len(), 4);
    }
}
