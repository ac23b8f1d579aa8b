//! `~/accepted_in_target`: the accepted objects re-expressed in `target_frame` (e.g.
//! `base_link`) through TF, at the image's stamp. The camera-frame outputs never wait for it:
//! a frame whose transform is missing or outside the buffered span gets no target-frame message
//! and its [`LookupError::reason`] is counted.

use crate::geometry::Pose;
use crate::ros::msgs::geometry_msgs;
use crate::ros::msgs::std_msgs::Header;
use crate::ros::msgs::vision_msgs::Detection3DArray;
use crate::tf::{LookupError, TransformBuffer};

/// `pose` (in some frame `f`, m) mapped by `target_from_f` (mm) into the target frame.
fn moved(pose: &geometry_msgs::Pose, target_from_f: &Pose) -> geometry_msgs::Pose {
    match pose.to_pose_mm() {
        Some(p) => geometry_msgs::Pose::from_pose_mm(&target_from_f.compose(&p)),
        None => *pose,
    }
}

/// `accepted` (camera frame) in `target_frame`, given the camera frame's pose in it
/// (`target_from_camera`, mm): every hypothesis pose and box centre moved, headers renamed,
/// stamps kept.
pub fn in_frame(
    accepted: &Detection3DArray,
    target_frame: &str,
    target_from_camera: &Pose,
) -> Detection3DArray {
    let header = Header {
        stamp: accepted.header.stamp,
        frame_id: target_frame.to_string(),
    };
    let mut out = accepted.clone();
    out.header = header.clone();
    for d in &mut out.detections {
        d.header = header.clone();
        d.bbox.center = moved(&d.bbox.center, target_from_camera);
        for h in &mut d.results {
            h.pose.pose = moved(&h.pose.pose, target_from_camera);
        }
    }
    out
}

/// `accepted` in `target_frame`, looking `target_frame ← accepted.header.frame_id` up in `tf`
/// at the message's stamp. A frame with nothing accepted needs no transform.
///
/// # Errors
/// The lookup's [`LookupError`] when something was accepted and the transform is not known.
pub fn accepted_in_target(
    accepted: &Detection3DArray,
    target_frame: &str,
    tf: &TransformBuffer,
) -> Result<Detection3DArray, LookupError> {
    if accepted.detections.is_empty() {
        return Ok(in_frame(accepted, target_frame, &Pose::identity()));
    }
    let t = tf.lookup(
        target_frame,
        &accepted.header.frame_id,
        accepted.header.stamp.to_nanos(),
    )?;
    Ok(in_frame(accepted, target_frame, &t))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::axis_angle;
    use crate::ros::msgs::builtin_interfaces::Time;
    use crate::ros::msgs::vision_msgs::{Detection3D, ObjectHypothesisWithPose};
    use nalgebra::Vector3;

    fn accepted(frame: &str, stamp_ns: u64, object_in_camera: &Pose) -> Detection3DArray {
        let header = Header {
            stamp: Time::from_nanos(stamp_ns),
            frame_id: frame.into(),
        };
        let p = geometry_msgs::Pose::from_pose_mm(object_in_camera);
        let mut d = Detection3D {
            header: header.clone(),
            results: vec![ObjectHypothesisWithPose::default()],
            ..Default::default()
        };
        d.results[0].pose.pose = p;
        d.bbox.center = p;
        Detection3DArray {
            header,
            detections: vec![d],
        }
    }

    #[test]
    fn an_object_one_metre_ahead_of_a_camera_looking_along_base_x() {
        // The optical frame (z forward, x right, y down) of a camera 0.5 m above base_link,
        // looking along base x: camera z = base x, camera x = −base y, camera y = −base z.
        let r = nalgebra::Matrix3::new(0.0, 0.0, 1.0, -1.0, 0.0, 0.0, 0.0, -1.0, 0.0);
        let base_from_camera = Pose::new(r, Vector3::new(0.0, 0.0, 500.0));
        let mut tf = TransformBuffer::default();
        tf.insert("base_link", "camera_optical", 7, base_from_camera, false)
            .unwrap();
        // The object 1 m ahead of the camera and 0.1 m to its right, turned 30° about camera z.
        let object = Pose::new(
            axis_angle(Vector3::z(), 30f64.to_radians()),
            Vector3::new(100.0, 0.0, 1000.0),
        );
        let out =
            accepted_in_target(&accepted("camera_optical", 7, &object), "base_link", &tf).unwrap();
        assert_eq!(out.header.frame_id, "base_link");
        assert_eq!(out.detections[0].header.frame_id, "base_link");
        let p = out.detections[0].results[0].pose.pose.to_pose_mm().unwrap();
        // 1 m along base x, 0.1 m to base −y, at the camera's height.
        assert!((p.translation_mm - Vector3::new(1000.0, -100.0, 500.0)).norm() < 1e-9);
        assert!((p.rotation - r * object.rotation).norm() < 1e-12);
        let c = out.detections[0].bbox.center.to_pose_mm().unwrap();
        assert!((c.translation_mm - p.translation_mm).norm() < 1e-9);
    }

    #[test]
    fn a_missing_transform_is_an_error_only_when_something_was_accepted() {
        let tf = TransformBuffer::default();
        let one = accepted("cam", 7, &Pose::identity());
        assert_eq!(
            accepted_in_target(&one, "base_link", &tf)
                .unwrap_err()
                .reason(),
            "tf_unknown_frame"
        );
        let none = Detection3DArray {
            header: one.header.clone(),
            detections: vec![],
        };
        let out = accepted_in_target(&none, "base_link", &tf).unwrap();
        assert_eq!(out.header.frame_id, "base_link");
        assert!(out.detections.is_empty());
    }
}
