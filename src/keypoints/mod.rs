//! The keypoint network's side of the pipeline: the model card, the crop around a detection
//! box, heatmap decoding (pure geometry, always built) and the onnxruntime session (feature
//! `onnx`).

pub mod card;
pub mod card_writer;
pub mod crop;
pub mod decode;
pub mod model;
#[cfg(feature = "onnx")]
pub mod network;

pub use card::{CardError, CardObject, Decoding, ModelCard, ModelExtent};
pub use crop::{CropError, CropWindow, RgbView};
pub use decode::{decode_channel, Decoder, Peak};
pub use model::{CropRequest, KeypointModel, KeypointPrediction, NetworkError};
#[cfg(feature = "onnx")]
pub use network::KeypointNetwork;
