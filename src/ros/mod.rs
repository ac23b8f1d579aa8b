//! ROS 2 messages as metapose reads and writes them: the types ([`msgs`], named by package:
//! `geometry_msgs::Pose`, `vision_msgs::Detection2D`), their definitions ([`schema`]: the `.msg`
//! text bags carry), and CDR serialisation with the 4-byte encapsulation header rosbag2 and DDS
//! put in front of every payload.
//!
//! Units follow ROS: metres and quaternions in messages, pixels in boxes and images. The
//! pipeline works in millimetres; [`crate::frontend::convert`] is the one place that converts.

pub mod msgs;
pub mod schema;

use serde::de::DeserializeOwned;
use serde::Serialize;

/// A ROS 2 message type: a serde struct in `.msg` field order with a known definition.
pub trait RosMessage: Serialize + DeserializeOwned {
    /// Full type name as ROS 2 and rosbag2 write it, `pkg/msg/Type`.
    const TYPE_NAME: &'static str;

    /// The schema text rosbag2 stores for this type (definition + dependencies).
    fn schema_text() -> String {
        schema::schema_text(Self::TYPE_NAME).expect("every RosMessage has an embedded definition")
    }
}

macro_rules! ros_messages {
    ($($ty:path => $name:literal),* $(,)?) => {
        $(impl RosMessage for $ty {
            const TYPE_NAME: &'static str = $name;
        })*
    };
}

ros_messages! {
    msgs::std_msgs::Header => "std_msgs/msg/Header",
    msgs::sensor_msgs::Image => "sensor_msgs/msg/Image",
    msgs::sensor_msgs::CompressedImage => "sensor_msgs/msg/CompressedImage",
    msgs::sensor_msgs::CameraInfo => "sensor_msgs/msg/CameraInfo",
    msgs::vision_msgs::Detection2DArray => "vision_msgs/msg/Detection2DArray",
    msgs::vision_msgs::Detection3DArray => "vision_msgs/msg/Detection3DArray",
    msgs::diagnostic_msgs::DiagnosticArray => "diagnostic_msgs/msg/DiagnosticArray",
    msgs::tf2_msgs::TFMessage => "tf2_msgs/msg/TFMessage",
    msgs::visualization_msgs::MarkerArray => "visualization_msgs/msg/MarkerArray",
    msgs::metapose_msgs::PoseFailureArray => "metapose_msgs/msg/PoseFailureArray",
    msgs::metapose_msgs::ReestimationRequest => "metapose_msgs/msg/ReestimationRequest",
    msgs::metapose_msgs::GroundTruthArray => "metapose_msgs/msg/GroundTruthArray",
}

/// A payload that is not valid CDR for the expected type.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CdrError {
    /// Shorter than the 4-byte encapsulation header.
    #[error("payload of {len} bytes has no CDR encapsulation header")]
    NoHeader {
        /// Payload length.
        len: usize,
    },
    /// An encapsulation other than plain CDR (e.g. XCDR2, parameter lists).
    #[error("unsupported CDR encapsulation {kind:#06x} (only plain CDR, 0x0000/0x0001)")]
    Encapsulation {
        /// The representation identifier.
        kind: u16,
    },
    /// The body does not decode as the type.
    #[error("{type_name}: {why}")]
    Body {
        /// Expected type.
        type_name: &'static str,
        /// The decoder's message.
        why: String,
    },
}

/// Serialises a message as a rosbag2/DDS payload: header `00 01 00 00` (CDR, little-endian),
/// then the CDR body.
pub fn encode<T: RosMessage>(msg: &T) -> Vec<u8> {
    let mut out = vec![0u8, 1, 0, 0];
    cdr_encoding::to_writer::<_, byteorder::LittleEndian, _>(&mut out, msg)
        .expect("serialising into a Vec cannot fail for these types");
    out
}

/// Deserialises a payload written by [`encode`] or any ROS 2 writer (CDR, either endianness).
///
/// # Errors
/// [`CdrError`] for a missing or unsupported header or a body that does not fit the type.
pub fn decode<T: RosMessage>(payload: &[u8]) -> Result<T, CdrError> {
    let header = payload
        .get(..4)
        .ok_or(CdrError::NoHeader { len: payload.len() })?;
    let kind = u16::from_be_bytes([header[0], header[1]]);
    let body = &payload[4..];
    let decoded = match kind {
        0x0001 => cdr_encoding::from_bytes::<T, byteorder::LittleEndian>(body),
        0x0000 => cdr_encoding::from_bytes::<T, byteorder::BigEndian>(body),
        _ => return Err(CdrError::Encapsulation { kind }),
    };
    decoded.map(|(v, _)| v).map_err(|e| CdrError::Body {
        type_name: T::TYPE_NAME,
        why: e.to_string(),
    })
}

#[cfg(test)]
mod tests {
    use super::msgs::builtin_interfaces::Time;
    use super::msgs::std_msgs::Header;
    use super::*;

    #[test]
    fn header_bytes_are_rosbag2_cdr() {
        let h = Header {
            stamp: Time { sec: 1, nanosec: 2 },
            frame_id: "cam".into(),
        };
        let bytes = encode(&h);
        assert_eq!(
            bytes,
            [0, 1, 0, 0, 1, 0, 0, 0, 2, 0, 0, 0, 4, 0, 0, 0, b'c', b'a', b'm', 0]
        );
        assert_eq!(decode::<Header>(&bytes).unwrap(), h);
    }

    #[test]
    fn bad_headers_are_errors() {
        assert!(matches!(
            decode::<Header>(&[0, 1]),
            Err(CdrError::NoHeader { len: 2 })
        ));
        assert!(matches!(
            decode::<Header>(&[0, 7, 0, 0, 0, 0, 0, 0]),
            Err(CdrError::Encapsulation { kind: 7 })
        ));
        assert!(matches!(
            decode::<Header>(&[0, 1, 0, 0, 1, 0]),
            Err(CdrError::Body { .. })
        ));
    }
}
