//! DDS on the wire (cargo feature `ros2`): the participant, names and QoS ([`dds`]), and the
//! bag tools that talk to a live ROS 2 graph, `bag play` ([`play`]) and `bag record`
//! ([`record`]), and the node's log lines on `/rosout` ([`rosout`]). The node itself is
//! [`crate::node`].

pub mod dds;
pub mod play;
pub mod record;
pub mod rosout;
