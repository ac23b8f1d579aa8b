//! Writes a model card for a user's own keypoint network: from the network's input and output
//! tensors (as the ONNX graph declares them), an objects file (each object's BOP id, name and
//! keypoints in mm, in channel order), the crop rule and the normalisation. The written card is
//! read back through [`ModelCard::load`]'s checks, so a card this writes always loads.

use serde::Deserialize;
use serde_json::{json, Value};

use super::card::ModelExtent;
use crate::bop::ModelInfo;

/// A tensor of the graph: name and shape (`-1` for a dynamic dimension).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct GraphTensor {
    /// Tensor name.
    pub name: String,
    /// Dimensions, `-1` where dynamic.
    pub shape: Vec<i64>,
}

/// One object of an objects file (`models/objects.yaml` layout).
#[derive(Debug, Clone, PartialEq, Deserialize)]
pub struct ObjectKeypoints {
    /// BOP object id.
    pub id: u32,
    /// Object name (`class_id` of the detections).
    pub name: String,
    /// Keypoints in the model frame, mm, in the network's channel order.
    pub keypoints_mm: Vec<[f64; 3]>,
}

/// An objects file: `objects: [{id, name, keypoints_mm}, …]`.
#[derive(Debug, Clone, PartialEq, Deserialize)]
pub struct ObjectsFile {
    /// The objects, in channel order.
    pub objects: Vec<ObjectKeypoints>,
}

/// What the card says beyond the graph.
#[derive(Debug, Clone, PartialEq)]
pub struct CardSettings {
    /// The ONNX file's name, relative to the card.
    pub model_file: String,
    /// Its SHA-256 (hex).
    pub onnx_sha256: String,
    /// Free text: what the network is.
    pub architecture: String,
    /// Input tensor name (`None`: the graph's only input).
    pub input: Option<String>,
    /// Heatmap output name (`None`: the graph's only 4-D output).
    pub output: Option<String>,
    /// Crop side over the box's longer side.
    pub crop_factor: f64,
    /// Per-channel mean of `v / 255`, RGB.
    pub mean: [f64; 3],
    /// Per-channel standard deviation of `v / 255`, RGB.
    pub std: [f64; 3],
}

/// The N × C × H × W shape of `t`, with a dynamic or fixed batch.
fn nchw(t: &GraphTensor) -> Option<[usize; 3]> {
    match t.shape.as_slice() {
        [_, c, h, w] if *c > 0 && *h > 0 && *w > 0 => Some([*c as usize, *h as usize, *w as usize]),
        _ => None,
    }
}

fn pick<'a>(
    tensors: &'a [GraphTensor],
    name: Option<&str>,
    what: &str,
) -> Result<&'a GraphTensor, String> {
    let listed = || {
        tensors
            .iter()
            .map(|t| format!("{} {:?}", t.name, t.shape))
            .collect::<Vec<_>>()
            .join(", ")
    };
    match name {
        Some(n) => tensors
            .iter()
            .find(|t| t.name == n)
            .ok_or_else(|| format!("the graph has no {what} named {n:?} (it has {})", listed())),
        None => {
            let four: Vec<_> = tensors.iter().filter(|t| nchw(t).is_some()).collect();
            match four.as_slice() {
                [one] => Ok(one),
                _ => Err(format!(
                    "name the {what}: the graph's {what}s are {} (one N×C×H×W tensor expected)",
                    listed()
                )),
            }
        }
    }
}

/// The card's YAML for a graph with `inputs` and `outputs`, the `objects` (in channel order)
/// and `settings`; `models_info` adds each object's extent (for boxes and markers).
///
/// # Errors
/// The graph disagrees with the objects or the crop: no N×3×H×W input, no N×C×h×w output, C
/// not the objects' keypoint count, an object with fewer than 4 keypoints (PnP needs them), a
/// duplicate name or id, or an object missing from `models_info`.
pub fn card_yaml(
    inputs: &[GraphTensor],
    outputs: &[GraphTensor],
    objects: &[ObjectKeypoints],
    models_info: Option<&std::collections::BTreeMap<u32, ModelInfo>>,
    settings: &CardSettings,
) -> Result<String, String> {
    let input = pick(inputs, settings.input.as_deref(), "input")?;
    let output = pick(outputs, settings.output.as_deref(), "output")?;
    let [c_in, h_in, w_in] = nchw(input)
        .ok_or_else(|| format!("input {} {:?} is not N×3×H×W", input.name, input.shape))?;
    if c_in != 3 {
        return Err(format!(
            "input {} has {c_in} channels, an RGB crop needs 3",
            input.name
        ));
    }
    let [channels, h, w] = nchw(output)
        .ok_or_else(|| format!("output {} {:?} is not N×C×H×W", output.name, output.shape))?;
    let keypoints: usize = objects.iter().map(|o| o.keypoints_mm.len()).sum();
    if keypoints != channels {
        return Err(format!(
            "the objects have {keypoints} keypoints but output {} has {channels} channels",
            output.name
        ));
    }
    let mut start = 0;
    let mut listed = Vec::new();
    for (i, o) in objects.iter().enumerate() {
        if o.keypoints_mm.len() < 4 {
            return Err(format!(
                "object {} has {} keypoints: PnP needs at least 4",
                o.name,
                o.keypoints_mm.len()
            ));
        }
        if objects[..i]
            .iter()
            .any(|p| p.name == o.name || p.id == o.id)
        {
            return Err(format!("object {} (id {}) is listed twice", o.name, o.id));
        }
        let extent = match models_info {
            None => Value::Null,
            Some(info) => {
                let m = info.get(&o.id).ok_or_else(|| {
                    format!("object {} (id {}) is not in models_info", o.name, o.id)
                })?;
                let e = ModelExtent {
                    min: [m.min_x, m.min_y, m.min_z],
                    size: [m.size_x, m.size_y, m.size_z],
                };
                json!({"min": e.min, "size": e.size})
            }
        };
        let mut entry = json!({
            "id": o.id,
            "name": o.name,
            "channel_start": start,
            "channel_count": o.keypoints_mm.len(),
            "keypoints_mm": o.keypoints_mm,
        });
        if !extent.is_null() {
            entry["extent_mm"] = extent;
        }
        listed.push(entry);
        start += o.keypoints_mm.len();
    }
    let card = json!({
        "format": "metapose-keypoint-card/1",
        "model": settings.model_file,
        "onnx_sha256": settings.onnx_sha256,
        "architecture": settings.architecture,
        "input": {
            "name": input.name, "layout": "NCHW", "dtype": "float32", "batch": "dynamic",
            "height": h_in, "width": w_in, "channel_order": "RGB",
            "normalisation": "x = (v / 255 - mean[c]) / std[c], v = resampled 8-bit value",
            "mean": settings.mean, "std": settings.std,
        },
        "output": {
            "name": output.name, "layout": "NCHW", "dtype": "float32",
            "channels": channels, "height": h, "width": w,
            "confidence": "s = peak (maximum) value of the keypoint's heatmap channel",
        },
        "crop": {
            "factor": settings.crop_factor,
            "rule": format!(
                "square of side {} * max(w, h) centred on the box, resampled bilinearly to {w_in}x{h_in} (zero outside the image)",
                settings.crop_factor
            ),
        },
        "channels_total": channels,
        "objects": listed,
    });
    let text = serde_yaml::to_string(&card).map_err(|e| e.to_string())?;
    Ok(format!(
        "# Model card of {} (written by `metapose card write`).\n# Objects' keypoints are listed in channel order: channel = channel_start + k.\n{text}",
        settings.model_file
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn t(name: &str, shape: &[i64]) -> GraphTensor {
        GraphTensor {
            name: name.into(),
            shape: shape.to_vec(),
        }
    }

    fn objects(counts: &[usize]) -> Vec<ObjectKeypoints> {
        counts
            .iter()
            .enumerate()
            .map(|(i, &k)| ObjectKeypoints {
                id: i as u32 + 1,
                name: format!("obj{i}"),
                keypoints_mm: (0..k).map(|j| [j as f64, 0.0, 1.0]).collect(),
            })
            .collect()
    }

    fn settings() -> CardSettings {
        CardSettings {
            model_file: "net.onnx".into(),
            onnx_sha256: "ab".into(),
            architecture: "test".into(),
            input: None,
            output: None,
            crop_factor: 1.25,
            mean: [0.5; 3],
            std: [0.25; 3],
        }
    }

    #[test]
    fn a_card_written_for_a_graph_loads_with_its_shapes_and_channels() {
        let dir = tempfile::tempdir().unwrap();
        let yaml = card_yaml(
            &[t("image", &[-1, 3, 96, 96])],
            &[t("heatmaps", &[-1, 11, 24, 24]), t("logits", &[-1, 5])],
            &objects(&[5, 6]),
            None,
            &settings(),
        )
        .unwrap();
        let path = dir.path().join("card.yaml");
        std::fs::write(&path, yaml).unwrap();
        let card = crate::keypoints::ModelCard::load(&path).unwrap();
        assert_eq!((card.input.name.as_str(), card.input.height), ("image", 96));
        assert_eq!((card.output.channels, card.output.height), (11, 24));
        assert_eq!(card.objects[1].channel_start, 5);
        assert_eq!(card.objects[1].channel_count, 6);
        assert_eq!(card.input.std, [0.25; 3]);
    }

    #[test]
    fn a_graph_that_disagrees_with_the_objects_is_refused() {
        let s = settings();
        let input = [t("image", &[-1, 3, 96, 96])];
        let e = card_yaml(
            &input,
            &[t("h", &[-1, 12, 24, 24])],
            &objects(&[5, 6]),
            None,
            &s,
        )
        .unwrap_err();
        assert!(
            e.contains("11 keypoints") && e.contains("12 channels"),
            "{e}"
        );
        let e = card_yaml(
            &input,
            &[t("h", &[-1, 3, 24, 24])],
            &objects(&[3]),
            None,
            &s,
        )
        .unwrap_err();
        assert!(e.contains("at least 4"), "{e}");
        let e = card_yaml(
            &[t("image", &[-1, 1, 96, 96])],
            &[t("h", &[-1, 5, 24, 24])],
            &objects(&[5]),
            None,
            &s,
        )
        .unwrap_err();
        assert!(e.contains("needs 3"), "{e}");
        let two = [t("a", &[-1, 5, 24, 24]), t("b", &[-1, 5, 12, 12])];
        let e = card_yaml(&input, &two, &objects(&[5]), None, &s).unwrap_err();
        assert!(e.contains("name the output"), "{e}");
        let named = CardSettings {
            output: Some("b".into()),
            ..s.clone()
        };
        assert!(card_yaml(&input, &two, &objects(&[5]), None, &named).is_ok());
        let info = std::collections::BTreeMap::new();
        let e = card_yaml(&input, &two[..1], &objects(&[5]), Some(&info), &s).unwrap_err();
        assert!(e.contains("not in models_info"), "{e}");
    }
}
