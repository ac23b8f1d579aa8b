//! `visualization_msgs`: markers for RViz and Foxglove.

use serde::{Deserialize, Serialize};

use super::builtin_interfaces::Duration;
use super::geometry_msgs::{Point, Pose, Vector3};
use super::sensor_msgs::CompressedImage;
use super::std_msgs::{ColorRGBA, Header};

/// `visualization_msgs/UVCoordinate`: a location within a texture, each in [0, 1].
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct UVCoordinate {
    /// u.
    pub u: f32,
    /// v.
    pub v: f32,
}

/// `visualization_msgs/MeshFile`: a mesh sent within the message.
#[derive(Debug, Clone, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct MeshFile {
    /// File name (its extension tells the format).
    pub filename: String,
    /// The file's bytes.
    #[serde(with = "serde_bytes")]
    pub data: Vec<u8>,
}

/// `visualization_msgs/Marker`: one shape (`type`) at `pose` in `header.frame_id`, m.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct Marker {
    /// Stamp and frame of `pose`.
    pub header: Header,
    /// Namespace; with `id`, the marker's unique name.
    pub ns: String,
    /// Id within the namespace.
    pub id: i32,
    /// Shape: [`Marker::CUBE`], [`Marker::TEXT_VIEW_FACING`], ….
    #[serde(rename = "type")]
    pub kind: i32,
    /// [`Marker::ADD`], [`Marker::DELETE`] or [`Marker::DELETEALL`].
    pub action: i32,
    /// Pose in `header.frame_id`, m.
    pub pose: Pose,
    /// Size along the shape's axes, m (text: `z` is the letter height).
    pub scale: Vector3,
    /// Colour.
    pub color: ColorRGBA,
    /// Deleted after this long; zero = kept until deleted.
    pub lifetime: Duration,
    /// Re-transformed into its frame every time step.
    pub frame_locked: bool,
    /// Points of list and strip shapes, m.
    pub points: Vec<Point>,
    /// Per-point colours (empty or one per point).
    pub colors: Vec<ColorRGBA>,
    /// Texture URI.
    pub texture_resource: String,
    /// Embedded texture.
    pub texture: CompressedImage,
    /// Texture coordinates per vertex.
    pub uv_coordinates: Vec<UVCoordinate>,
    /// Text of a text marker.
    pub text: String,
    /// Mesh URI of a mesh marker.
    pub mesh_resource: String,
    /// Embedded mesh.
    pub mesh_file: MeshFile,
    /// Use the mesh's own materials.
    pub mesh_use_embedded_materials: bool,
}

impl Marker {
    /// A box.
    pub const CUBE: i32 = 1;
    /// Text facing the viewer.
    pub const TEXT_VIEW_FACING: i32 = 9;
    /// A mesh from `mesh_resource`.
    pub const MESH_RESOURCE: i32 = 10;
    /// Add or replace the marker `(ns, id)`.
    pub const ADD: i32 = 0;
    /// Delete the marker `(ns, id)`.
    pub const DELETE: i32 = 2;
    /// Delete every marker (of `ns`, when given).
    pub const DELETEALL: i32 = 3;
}

/// `visualization_msgs/MarkerArray`.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct MarkerArray {
    /// The markers, applied in order.
    pub markers: Vec<Marker>,
}
