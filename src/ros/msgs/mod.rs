//! The ROS 2 messages metapose speaks, as serde structs whose field order is the `.msg` field
//! order (CDR is positional). One module per ROS package; each type names its definition through
//! [`RosMessage`](super::RosMessage), and the tests check both agree field by field.

pub mod builtin_interfaces;
pub mod diagnostic_msgs;
pub mod geometry_msgs;
pub mod metapose_msgs;
pub mod sensor_msgs;
pub mod std_msgs;
pub mod tf2_msgs;
pub mod vision_msgs;
pub mod visualization_msgs;
