//! `geometry_msgs`: points, rotations and poses (metres in ROS).

use serde::{Deserialize, Serialize};

use crate::geometry::Pose as PoseMm;

/// `geometry_msgs/Point`, metres.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Point {
    /// x, m.
    pub x: f64,
    /// y, m.
    pub y: f64,
    /// z, m.
    pub z: f64,
}

/// `geometry_msgs/Vector3`.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Vector3 {
    /// x.
    pub x: f64,
    /// y.
    pub y: f64,
    /// z.
    pub z: f64,
}

/// `geometry_msgs/Quaternion` (x, y, z, w); identity is (0, 0, 0, 1).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Quaternion {
    /// x.
    pub x: f64,
    /// y.
    pub y: f64,
    /// z.
    pub z: f64,
    /// w (scalar part).
    pub w: f64,
}

impl Default for Quaternion {
    fn default() -> Self {
        Self {
            x: 0.0,
            y: 0.0,
            z: 0.0,
            w: 1.0,
        }
    }
}

/// `geometry_msgs/Transform`: translation (m) and rotation of a child frame in its parent.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Transform {
    /// Translation, m.
    pub translation: Vector3,
    /// Rotation.
    pub rotation: Quaternion,
}

impl From<&Pose> for Transform {
    /// The transform that places a frame at `pose` (its position and orientation in the parent).
    fn from(pose: &Pose) -> Self {
        Self {
            translation: Vector3 {
                x: pose.position.x,
                y: pose.position.y,
                z: pose.position.z,
            },
            rotation: pose.orientation,
        }
    }
}

impl Transform {
    /// The same transform as a metapose pose (child → parent, mm); `None` for a zero or
    /// non-finite quaternion or translation.
    pub fn to_pose_mm(&self) -> Option<PoseMm> {
        let t = self.translation;
        Pose {
            position: Point {
                x: t.x,
                y: t.y,
                z: t.z,
            },
            orientation: self.rotation,
        }
        .to_pose_mm()
    }

    /// From a metapose pose (child → parent, mm).
    pub fn from_pose_mm(p: &PoseMm) -> Self {
        Self::from(&Pose::from_pose_mm(p))
    }
}

/// `geometry_msgs/TransformStamped`: `child_frame_id` in `header.frame_id` at `header.stamp`.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct TransformStamped {
    /// Parent frame and stamp.
    pub header: super::std_msgs::Header,
    /// Child frame.
    pub child_frame_id: String,
    /// The child in the parent, m.
    pub transform: Transform,
}

/// `geometry_msgs/Pose`: position (m) and orientation.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Pose {
    /// Position, m.
    pub position: Point,
    /// Orientation.
    pub orientation: Quaternion,
}

impl Pose {
    /// From a metapose pose (model → camera, mm): position in metres, unit quaternion.
    pub fn from_pose_mm(p: &PoseMm) -> Self {
        let q = nalgebra::UnitQuaternion::from_matrix(&p.rotation);
        let t = p.translation_mm / 1000.0;
        Self {
            position: Point {
                x: t.x,
                y: t.y,
                z: t.z,
            },
            orientation: Quaternion {
                x: q.i,
                y: q.j,
                z: q.k,
                w: q.w,
            },
        }
    }

    /// To a metapose pose (mm); the quaternion is normalised first.
    ///
    /// Returns `None` for a zero or non-finite quaternion or position.
    pub fn to_pose_mm(&self) -> Option<PoseMm> {
        let o = self.orientation;
        let q = nalgebra::Quaternion::new(o.w, o.x, o.y, o.z);
        let n = q.norm();
        if !(n > 1e-12) || !n.is_finite() {
            return None;
        }
        let p = self.position;
        let t = nalgebra::Vector3::new(p.x, p.y, p.z) * 1000.0;
        if !t.iter().all(|v| v.is_finite()) {
            return None;
        }
        let r = nalgebra::UnitQuaternion::from_quaternion(q).to_rotation_matrix();
        Some(PoseMm::new(*r.matrix(), t))
    }
}

/// A 6×6 row-major covariance (`float64[36]`), serialised as a fixed array.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Covariance(pub [f64; 36]);

impl Default for Covariance {
    fn default() -> Self {
        Self([0.0; 36])
    }
}

impl Serialize for Covariance {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        use serde::ser::SerializeTuple;
        let mut t = s.serialize_tuple(36)?;
        for v in &self.0 {
            t.serialize_element(v)?;
        }
        t.end()
    }
}

impl<'de> Deserialize<'de> for Covariance {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct V;
        impl<'de> serde::de::Visitor<'de> for V {
            type Value = Covariance;
            fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
                f.write_str("36 float64 values")
            }
            fn visit_seq<A: serde::de::SeqAccess<'de>>(
                self,
                mut a: A,
            ) -> Result<Covariance, A::Error> {
                let mut c = [0.0; 36];
                for (i, v) in c.iter_mut().enumerate() {
                    *v = a
                        .next_element()?
                        .ok_or_else(|| serde::de::Error::invalid_length(i, &self))?;
                }
                Ok(Covariance(c))
            }
        }
        d.deserialize_tuple(36, V)
    }
}

/// `geometry_msgs/PoseWithCovariance`.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct PoseWithCovariance {
    /// The pose, m.
    pub pose: Pose,
    /// Row-major 6×6 covariance of (x, y, z, rotation about x, y, z).
    pub covariance: Covariance,
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Rotation3, Vector3 as V3};

    #[test]
    fn pose_mm_round_trips_through_metres_and_quaternion() {
        let r = Rotation3::from_euler_angles(0.3, -1.2, 2.9);
        let p = PoseMm::new(*r.matrix(), V3::new(12.5, -40.0, 731.0));
        let m = Pose::from_pose_mm(&p);
        assert!((m.position.z - 0.731).abs() < 1e-15);
        let back = m.to_pose_mm().unwrap();
        assert!((back.rotation - p.rotation).abs().max() < 1e-14);
        assert!((back.translation_mm - p.translation_mm).abs().max() < 1e-12);
        let bad = Pose {
            orientation: Quaternion {
                x: 0.0,
                y: 0.0,
                z: 0.0,
                w: 0.0,
            },
            ..m
        };
        assert!(bad.to_pose_mm().is_none());
    }
}
