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

/// `std_msgs/ColorRGBA`: a colour, each channel in [0, 1].
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct ColorRGBA {
    /// Red.
    pub r: f32,
    /// Green.
    pub g: f32,
    /// Blue.
    pub b: f32,
    /// Opacity (1 = opaque).
    pub a: f32,
}
