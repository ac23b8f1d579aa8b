//! `std_msgs`: the header every stamped message carries.

use serde::{Deserialize, Serialize};

use super::builtin_interfaces::Time;

/// `std_msgs/Header`: acquisition time and coordinate frame.
#[derive(Debug, Clone, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct Header {
    /// Acquisition time.
    pub stamp: Time,
    /// Coordinate frame (for images: the camera's optical frame).
    pub frame_id: String,
}
