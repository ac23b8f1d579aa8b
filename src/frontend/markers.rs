//! `~/markers`: what RViz and Foxglove draw of a frame's results. Per object with a pose, a box
//! of its model extent at the pose coloured by verdict and a text `class p=0.12` above it; the
//! array starts with DELETEALL, so the markers of earlier frames never linger.

use crate::ros::msgs::builtin_interfaces::Duration;
use crate::ros::msgs::geometry_msgs::{self, Point, Vector3};
use crate::ros::msgs::metapose_msgs::PoseFailure;
use crate::ros::msgs::std_msgs::{ColorRGBA, Header};
use crate::ros::msgs::vision_msgs::BoundingBox3D;
use crate::ros::msgs::visualization_msgs::{Marker, MarkerArray};

/// Marker namespace.
pub const NAMESPACE: &str = "metapose";
/// Letter height of the text markers, m.
const TEXT_HEIGHT_M: f64 = 0.02;

/// One object as the markers show it.
#[derive(Debug, Clone, Copy)]
pub struct MarkedObject<'a> {
    /// Model-card name ("" when unknown).
    pub name: &'a str,
    /// `PoseFailure` verdict.
    pub verdict: u8,
    /// Failure probability (NaN when unscored).
    pub p_fail: f64,
    /// Status name, shown for unscored objects.
    pub status: &'a str,
    /// The object's `Detection3D` box at its estimated pose (camera frame, m; zero-sized
    /// without a model extent); `None` without a pose.
    pub bbox: Option<&'a BoundingBox3D>,
}

/// Green for accepted, red for rejected, grey for unscored.
pub fn verdict_colour(verdict: u8) -> ColorRGBA {
    let (r, g, b, a) = match verdict {
        PoseFailure::ACCEPTED => (0.1, 0.8, 0.2, 0.6),
        PoseFailure::REJECTED => (0.9, 0.1, 0.1, 0.6),
        _ => (0.6, 0.6, 0.6, 0.4),
    };
    ColorRGBA { r, g, b, a }
}

/// The markers of one frame, in `header`'s frame (the camera's): DELETEALL, then per object
/// `i` with a pose a CUBE (id `2i`, only with an extent) and a TEXT_VIEW_FACING (id `2i + 1`).
pub fn frame_markers(header: &Header, objects: &[MarkedObject<'_>]) -> MarkerArray {
    let mut markers = vec![Marker {
        header: header.clone(),
        ns: NAMESPACE.into(),
        action: Marker::DELETEALL,
        ..Default::default()
    }];
    for (i, o) in objects.iter().enumerate() {
        let Some(bbox) = o.bbox else { continue };
        let colour = verdict_colour(o.verdict);
        let size = bbox.size;
        if size.x > 0.0 || size.y > 0.0 || size.z > 0.0 {
            markers.push(Marker {
                header: header.clone(),
                ns: NAMESPACE.into(),
                id: 2 * i as i32,
                kind: Marker::CUBE,
                action: Marker::ADD,
                pose: bbox.center,
                scale: size,
                color: colour,
                lifetime: Duration::default(),
                ..Default::default()
            });
        }
        // Above the box in the image: the optical frame's −y, by half the box's largest side.
        let centre = bbox.center.position;
        let lift_m = size.x.max(size.y).max(size.z) / 2.0 + TEXT_HEIGHT_M;
        let text = if o.verdict == PoseFailure::UNSCORED {
            format!("{} {}", o.name, o.status)
        } else {
            format!("{} p={:.2}", o.name, o.p_fail)
        };
        markers.push(Marker {
            header: header.clone(),
            ns: NAMESPACE.into(),
            id: 2 * i as i32 + 1,
            kind: Marker::TEXT_VIEW_FACING,
            action: Marker::ADD,
            pose: geometry_msgs::Pose {
                position: Point {
                    y: centre.y - lift_m,
                    ..centre
                },
                ..Default::default()
            },
            scale: Vector3 {
                x: 0.0,
                y: 0.0,
                z: TEXT_HEIGHT_M,
            },
            color: ColorRGBA { a: 1.0, ..colour },
            text,
            ..Default::default()
        });
    }
    MarkerArray { markers }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_frame_clears_old_markers_then_draws_each_posed_object() {
        let header = Header {
            frame_id: "cam".into(),
            ..Default::default()
        };
        // A 100 × 40 × 20 mm box centred 1 m ahead, unrotated; the same pose with no extent.
        let at = geometry_msgs::Pose {
            position: Point {
                x: 0.0,
                y: 0.0,
                z: 1.0,
            },
            ..Default::default()
        };
        let boxed = BoundingBox3D {
            center: at,
            size: Vector3 {
                x: 0.1,
                y: 0.04,
                z: 0.02,
            },
        };
        let bare = BoundingBox3D {
            center: at,
            ..Default::default()
        };
        let objects = [
            MarkedObject {
                name: "can",
                verdict: PoseFailure::ACCEPTED,
                p_fail: 0.12,
                status: "ok",
                bbox: Some(&boxed),
            },
            MarkedObject {
                name: "ape",
                verdict: PoseFailure::UNSCORED,
                p_fail: f64::NAN,
                status: "pnp_failed",
                bbox: None,
            },
            MarkedObject {
                name: "cat",
                verdict: PoseFailure::REJECTED,
                p_fail: 0.88,
                status: "ok",
                bbox: Some(&bare),
            },
        ];
        let m = frame_markers(&header, &objects).markers;
        assert_eq!(m.len(), 4, "deleteall, can box + text, cat text");
        assert_eq!(m[0].action, Marker::DELETEALL);
        assert_eq!((m[1].id, m[1].kind), (0, Marker::CUBE));
        assert_eq!(
            (m[1].scale.x, m[1].scale.y, m[1].scale.z),
            (0.1, 0.04, 0.02)
        );
        assert_eq!(m[1].pose.position.z, 1.0);
        assert_eq!(m[1].color, verdict_colour(PoseFailure::ACCEPTED));
        assert_eq!((m[2].id, m[2].text.as_str()), (1, "can p=0.12"));
        // Half the largest side (5 cm) + the letter height above the box centre.
        assert!((m[2].pose.position.y - (-0.07)).abs() < 1e-12);
        assert_eq!((m[3].id, m[3].text.as_str()), (5, "cat p=0.88"));
        assert_eq!(m[3].color.r, verdict_colour(PoseFailure::REJECTED).r);
        assert!(m
            .iter()
            .all(|x| x.header.frame_id == "cam" && x.ns == NAMESPACE));
    }
}
