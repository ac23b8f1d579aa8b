//! What the pipeline needs of a keypoint network, whatever runs it: the model card and one
//! batched prediction per frame ([`KeypointModel`]). [`super::KeypointNetwork`] (onnxruntime,
//! feature `onnx`) is the product's implementation; tests can place keypoints by hand.

use nalgebra::Point2;

use super::card::{CardError, ModelCard};
use super::crop::{CropError, CropWindow, RgbView};

/// Why the network could not be loaded or run.
#[derive(Debug, thiserror::Error)]
pub enum NetworkError {
    /// The model card is unusable.
    #[error(transparent)]
    Card(#[from] CardError),
    /// The onnxruntime shared library could not be found or loaded.
    #[error("cannot load onnxruntime from {path}: {message}. Install it with `launch-free-scripts/setup.sh` (pip package onnxruntime into .venv) or point ORT_DYLIB_PATH at libonnxruntime.so")]
    Runtime {
        /// Library path tried.
        path: String,
        /// The loader's message.
        message: String,
    },
    /// The model file is missing.
    #[error("model {path} does not exist")]
    MissingModel {
        /// The model path.
        path: String,
    },
    /// onnxruntime rejected the model or a run.
    #[error("onnxruntime: {0}")]
    Ort(String),
    /// The model's inputs or outputs do not match the card.
    #[error("model {path} does not match its card: {message}")]
    Mismatch {
        /// The model path.
        path: String,
        /// What differs.
        message: String,
    },
    /// The object is not one the network knows.
    #[error("object {object:?} is not in the model card (known: {known})")]
    UnknownObject {
        /// The requested name or id.
        object: String,
        /// The card's object names.
        known: String,
    },
    /// A crop could not be taken.
    #[error(transparent)]
    Crop(#[from] CropError),
    /// Masks were asked of a model without a mask output.
    #[error("model {model} has no mask output (train one with train/train_mask.py and export it with train/export_mask.py)")]
    NoMaskOutput {
        /// The model file.
        model: String,
    },
}

/// One crop to run: the card object (index into [`ModelCard::objects`]) and the box
/// `[x, y, w, h]` in image px.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CropRequest {
    /// Index of the object in the card.
    pub object: usize,
    /// Detection box `[x, y, w, h]`, image px (OpenCV convention).
    pub bbox_px: [f64; 4],
}

/// The network's answer for one crop: every keypoint of the object, in card order.
#[derive(Debug, Clone, PartialEq)]
pub struct KeypointPrediction {
    /// The crop window used, image px.
    pub window: CropWindow,
    /// Keypoints, image px (OpenCV convention).
    pub keypoints_px: Vec<Point2<f64>>,
    /// Confidences s = heatmap peak values.
    pub confidences: Vec<f64>,
    /// The object's visible-mask probabilities on the heatmap grid (M×M, row-major, cell
    /// geometry as the heatmaps'), from [`KeypointModel::predict_with_masks`] only.
    pub mask: Option<Vec<f32>>,
}

/// A keypoint network as the pipeline uses it: a model card naming the objects and their
/// keypoints, and batched predictions on crops of one image.
pub trait KeypointModel: Send + std::fmt::Debug {
    /// The model card.
    fn card(&self) -> &ModelCard;

    /// Predicts the keypoints of every requested crop of one image in one batched run, in
    /// request order.
    ///
    /// # Errors
    /// [`NetworkError::Crop`] for a box without area or off the image (no crop of the batch is
    /// run then: check boxes first with [`CropWindow::from_box`] to skip single ones), or the
    /// back end's failure.
    fn predict(
        &mut self,
        image: &RgbView<'_>,
        requests: &[CropRequest],
    ) -> Result<Vec<KeypointPrediction>, NetworkError>;

    /// True when the model also predicts visible masks ([`KeypointModel::predict_with_masks`]).
    fn has_masks(&self) -> bool {
        false
    }

    /// As [`KeypointModel::predict`], with each crop's visible-mask probabilities
    /// ([`KeypointPrediction::mask`]).
    ///
    /// # Errors
    /// As [`KeypointModel::predict`]; [`NetworkError::NoMaskOutput`] when the model has no
    /// mask output (the default).
    fn predict_with_masks(
        &mut self,
        image: &RgbView<'_>,
        requests: &[CropRequest],
    ) -> Result<Vec<KeypointPrediction>, NetworkError> {
        let _ = (image, requests);
        Err(NetworkError::NoMaskOutput {
            model: self.card().model.clone(),
        })
    }

    /// Time the mask head took in the last [`KeypointModel::predict_with_masks`], µs (0 for a
    /// model without one); included in that call's time, so that callers can book it apart.
    fn last_mask_head_us(&self) -> f64 {
        0.0
    }

    /// Index of an object in the card by name or BOP id.
    ///
    /// # Errors
    /// [`NetworkError::UnknownObject`].
    fn object_index(&self, name_or_id: &str) -> Result<usize, NetworkError> {
        let card = self.card();
        card.objects
            .iter()
            .position(|o| o.name == name_or_id || o.id.to_string() == name_or_id)
            .ok_or_else(|| NetworkError::UnknownObject {
                object: name_or_id.to_string(),
                known: card
                    .objects
                    .iter()
                    .map(|o| o.name.as_str())
                    .collect::<Vec<_>>()
                    .join(", "),
            })
    }
}
