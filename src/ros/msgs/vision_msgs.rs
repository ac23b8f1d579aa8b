//! `vision_msgs` 4.x: 2D detections in, 3D detections out.

use serde::{Deserialize, Serialize};

use super::geometry_msgs::{Pose, PoseWithCovariance, Vector3};
use super::std_msgs::Header;

/// `vision_msgs/Point2D`, px.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Point2D {
    /// Column, px.
    pub x: f64,
    /// Row, px.
    pub y: f64,
}

/// `vision_msgs/Pose2D`: position (px) and angle (rad).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Pose2D {
    /// Centre, px.
    pub position: Point2D,
    /// Rotation of the box, rad (metapose's boxes are axis-aligned: 0).
    pub theta: f64,
}

/// `vision_msgs/BoundingBox2D`: centre and size, px.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct BoundingBox2D {
    /// Centre and rotation.
    pub center: Pose2D,
    /// Width, px.
    pub size_x: f64,
    /// Height, px.
    pub size_y: f64,
}

impl BoundingBox2D {
    /// From `[x, y, w, h]` (top-left corner and size, px).
    pub fn from_xywh(b: [f64; 4]) -> Self {
        Self {
            center: Pose2D {
                position: Point2D {
                    x: b[0] + 0.5 * b[2],
                    y: b[1] + 0.5 * b[3],
                },
                theta: 0.0,
            },
            size_x: b[2],
            size_y: b[3],
        }
    }

    /// As `[x, y, w, h]`, px (the rotation `theta` is ignored).
    pub fn to_xywh(&self) -> [f64; 4] {
        let c = self.center.position;
        [
            c.x - 0.5 * self.size_x,
            c.y - 0.5 * self.size_y,
            self.size_x,
            self.size_y,
        ]
    }
}

/// `vision_msgs/BoundingBox3D`: centre pose and size, m.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct BoundingBox3D {
    /// Centre pose, m.
    pub center: Pose,
    /// Extent along each axis of the box, m.
    pub size: Vector3,
}

/// `vision_msgs/ObjectHypothesis`.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct ObjectHypothesis {
    /// Object name or id.
    pub class_id: String,
    /// Score in [0, 1].
    pub score: f64,
}

/// `vision_msgs/ObjectHypothesisWithPose`.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct ObjectHypothesisWithPose {
    /// Class and score.
    pub hypothesis: ObjectHypothesis,
    /// Pose, m.
    pub pose: PoseWithCovariance,
}

/// `vision_msgs/Detection2D`.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct Detection2D {
    /// Stamp and frame of the image.
    pub header: Header,
    /// Class hypotheses (the first names the object).
    pub results: Vec<ObjectHypothesisWithPose>,
    /// Box, px.
    pub bbox: BoundingBox2D,
    /// Detection or track id.
    pub id: String,
}

/// `vision_msgs/Detection2DArray`.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct Detection2DArray {
    /// Stamp and frame of the image.
    pub header: Header,
    /// Detections.
    pub detections: Vec<Detection2D>,
}

/// `vision_msgs/Detection3D`.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct Detection3D {
    /// Stamp and frame of the image.
    pub header: Header,
    /// Class hypotheses with poses.
    pub results: Vec<ObjectHypothesisWithPose>,
    /// Box, m.
    pub bbox: BoundingBox3D,
    /// Id copied from the input detection.
    pub id: String,
}

/// `vision_msgs/Detection3DArray`.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct Detection3DArray {
    /// Stamp and frame of the image.
    pub header: Header,
    /// Detections.
    pub detections: Vec<Detection3D>,
}
