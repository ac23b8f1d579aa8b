//! The keypoint network through onnxruntime (`ort`, loaded at run time): all crops of a frame
//! in one batched run; the session, the input buffer and the output decoding reused across
//! frames.

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use ort::session::{HasSelectedOutputs, OutputSelector, RunOptions, Session};
use ort::value::TensorRef;

use super::card::{MaskOutputSpec, ModelCard};
use super::crop::{resample_normalised, CropWindow, RgbView};
use super::decode::Decoder;
use super::model::{CropRequest, KeypointModel, KeypointPrediction, NetworkError};

impl<T> From<ort::Error<T>> for NetworkError {
    fn from(e: ort::Error<T>) -> Self {
        Self::Ort(e.to_string())
    }
}

/// The process-wide onnxruntime environment (one per process, as ort requires).
static ENVIRONMENT: OnceLock<Result<ort::environment::Environment, (String, String)>> =
    OnceLock::new();

/// Finds the onnxruntime library: `ORT_DYLIB_PATH`, else the `onnxruntime` package in the
/// repository's `.venv` (what `launch-free-scripts/setup.sh` installs).
pub fn onnxruntime_library() -> PathBuf {
    if let Some(p) = std::env::var_os("ORT_DYLIB_PATH") {
        return PathBuf::from(p);
    }
    let venv = Path::new(env!("CARGO_MANIFEST_DIR")).join(".venv/lib");
    let found = std::fs::read_dir(&venv).ok().and_then(|dirs| {
        dirs.flatten().find_map(|d| {
            let capi = d.path().join("site-packages/onnxruntime/capi");
            std::fs::read_dir(&capi).ok()?.flatten().find_map(|f| {
                let name = f.file_name().to_string_lossy().to_string();
                name.starts_with("libonnxruntime.so").then(|| f.path())
            })
        })
    });
    found.unwrap_or_else(|| PathBuf::from("libonnxruntime.so"))
}

fn environment() -> Result<&'static ort::environment::Environment, NetworkError> {
    ENVIRONMENT
        .get_or_init(|| {
            let lib = onnxruntime_library();
            let path = lib.display().to_string();
            let builder = ort::init_from(&lib).map_err(|e| (path.clone(), e.to_string()))?;
            builder
                .with_name("metapose")
                .build()
                .map_err(|e| (path, e.to_string()))
        })
        .as_ref()
        .map_err(|(path, message)| NetworkError::Runtime {
            path: path.clone(),
            message: message.clone(),
        })
}

/// The loaded keypoint network.
pub struct KeypointNetwork {
    session: Session,
    card: ModelCard,
    input: Vec<f32>,
    /// The mask head, when the card has a mask output.
    masks: Option<MaskHead>,
    /// Time of the mask head in the last [`KeypointNetwork::predict_with_masks`], µs.
    last_mask_head_us: f64,
    /// The card's heatmap decoding rule, with its buffers.
    decoder: Decoder,
}

/// The visible-mask head: its own small session on the features the heatmap head reads (a
/// second output of the keypoint graph), so that the plain path never pays for it.
struct MaskHead {
    session: Session,
    /// Main-graph outputs: heatmaps only, and heatmaps with the features.
    selections: [RunOptions<HasSelectedOutputs>; 2],
    /// Feature channels.
    channels: usize,
}

impl MaskHead {
    fn load(
        main: &Session,
        card: &ModelCard,
        m: &MaskOutputSpec,
        model_path: &Path,
        env: &ort::environment::Environment,
        threads: usize,
    ) -> Result<Self, NetworkError> {
        let path = model_path
            .parent()
            .unwrap_or_else(|| Path::new("."))
            .join(&m.model);
        let mismatch = |message: String| NetworkError::Mismatch {
            path: path.display().to_string(),
            message,
        };
        if !path.exists() {
            return Err(NetworkError::MissingModel {
                path: path.display().to_string(),
            });
        }
        let feat = main
            .outputs()
            .iter()
            .find(|o| o.name() == m.features)
            .ok_or_else(|| {
                mismatch(format!("the keypoint model has no output {:?}", m.features))
            })?;
        let channels = match feat.dtype().tensor_shape() {
            Some(s) if s.len() == 4 && s[2..] == [m.height as i64, m.width as i64] && s[1] > 0 => {
                s[1] as usize
            }
            other => return Err(mismatch(format!("feature output shape {other:?}"))),
        };
        // The head runs right after the keypoint graph: its threads must not spin against the
        // keypoint session's (still spinning) pool on a small machine.
        let session = Session::builder(env)?
            .with_intra_threads(threads.max(1))?
            .with_inter_threads(1)?
            .with_intra_op_spinning(false)?
            .commit_from_file(&path)?;
        let expect = [m.channels as i64, m.height as i64, m.width as i64];
        check_output(&session, &m.name, "mask output", expect).map_err(mismatch)?;
        // The heatmaps, and the offsets when the decoding rule reads them.
        let main_outputs = || {
            let s = OutputSelector::no_default().with(card.output.name.as_str());
            match offsets_output(card) {
                Some(o) => s.with(o),
                None => s,
            }
        };
        Ok(Self {
            session,
            selections: [
                RunOptions::new()?.with_outputs(main_outputs()),
                RunOptions::new()?.with_outputs(main_outputs().with(m.features.as_str())),
            ],
            channels,
        })
    }
}

/// Checks that `session` has an output `name` (called `what` in the message) of shape
/// N × `expect`.
fn check_output(session: &Session, name: &str, what: &str, expect: [i64; 3]) -> Result<(), String> {
    let out = session
        .outputs()
        .iter()
        .find(|o| o.name() == name)
        .ok_or_else(|| format!("no {what} named {name:?}"))?;
    match out.dtype().tensor_shape() {
        Some(s) if s.len() == 4 && s[1..] == expect => Ok(()),
        other => Err(format!(
            "{what} shape {other:?}, card says [N, {}, {}, {}]",
            expect[0], expect[1], expect[2]
        )),
    }
}

/// The offset output's name when the card's decoding rule reads it.
fn offsets_output(card: &ModelCard) -> Option<&str> {
    card.output
        .offsets
        .as_ref()
        .filter(|_| card.output.decoding.needs_offsets())
        .map(|o| o.name.as_str())
}

impl std::fmt::Debug for KeypointNetwork {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("KeypointNetwork")
            .field("model", &self.card.model)
            .finish_non_exhaustive()
    }
}

/// The inputs and outputs of the ONNX graph at `path` as onnxruntime reads them, with their
/// shapes (`-1` for a dynamic dimension; empty for a non-tensor value).
///
/// # Errors
/// [`NetworkError`] for a missing onnxruntime or a file onnxruntime cannot load.
pub fn graph_tensors(
    path: &Path,
) -> Result<
    (
        Vec<super::card_writer::GraphTensor>,
        Vec<super::card_writer::GraphTensor>,
    ),
    NetworkError,
> {
    let session = Session::builder(environment()?)?
        .with_intra_threads(1)?
        .commit_from_file(path)?;
    let tensor = |name: &str, shape: Option<&[i64]>| super::card_writer::GraphTensor {
        name: name.to_string(),
        shape: shape.map(<[i64]>::to_vec).unwrap_or_default(),
    };
    let inputs = session
        .inputs()
        .iter()
        .map(|i| tensor(i.name(), i.dtype().tensor_shape().map(|s| &s[..])))
        .collect();
    let outputs = session
        .outputs()
        .iter()
        .map(|o| tensor(o.name(), o.dtype().tensor_shape().map(|s| &s[..])))
        .collect();
    Ok((inputs, outputs))
}

impl KeypointNetwork {
    /// Loads the card at `card_path` and the model it names (beside the card), with `threads`
    /// intra-op threads, and checks the model's input and output against the card.
    ///
    /// # Errors
    /// [`NetworkError`] for a missing or inconsistent card or model, or a missing onnxruntime.
    pub fn load(card_path: &Path, threads: usize) -> Result<Self, NetworkError> {
        let card = ModelCard::load(card_path)?;
        let model_path = card_path
            .parent()
            .unwrap_or_else(|| Path::new("."))
            .join(&card.model);
        if !model_path.exists() {
            return Err(NetworkError::MissingModel {
                path: model_path.display().to_string(),
            });
        }
        let env = environment()?;
        let session = Session::builder(env)?
            .with_intra_threads(threads.max(1))?
            .with_inter_threads(1)?
            .commit_from_file(&model_path)?;
        let mismatch = |message: String| NetworkError::Mismatch {
            path: model_path.display().to_string(),
            message,
        };
        let input = session
            .inputs()
            .iter()
            .find(|i| i.name() == card.input.name)
            .ok_or_else(|| mismatch(format!("no input named {:?}", card.input.name)))?;
        let expect_in = [3, card.input.height as i64, card.input.width as i64];
        match input.dtype().tensor_shape() {
            Some(s) if s.len() == 4 && s[1..] == expect_in => {}
            other => {
                return Err(mismatch(format!(
                    "input shape {other:?}, card says [N, 3, {}, {}]",
                    card.input.height, card.input.width
                )))
            }
        }
        let (c, m_h, m_w) = (
            card.output.channels as i64,
            card.output.height as i64,
            card.output.width as i64,
        );
        check_output(&session, &card.output.name, "output", [c, m_h, m_w]).map_err(mismatch)?;
        if let Some(spec) = &card.output.offsets {
            check_output(&session, &spec.name, "offset output", [2 * c, m_h, m_w])
                .map_err(mismatch)?;
        }
        let masks = match &card.mask_output {
            None => None,
            Some(m) => Some(MaskHead::load(
                &session,
                &card,
                m,
                &model_path,
                env,
                threads,
            )?),
        };
        Ok(Self {
            decoder: Decoder::new(card.output.decoding),
            session,
            card,
            input: Vec::new(),
            masks,
            last_mask_head_us: 0.0,
        })
    }

    /// Runs the network on a prepared input batch (N×3×H×W, normalised) and returns the
    /// heatmaps (N×C×M×M, row-major).
    ///
    /// # Errors
    /// [`NetworkError::Ort`] when onnxruntime fails.
    pub fn run_raw(&mut self, input: &[f32], batch: usize) -> Result<Vec<f32>, NetworkError> {
        run_batch(
            &mut self.session,
            self.masks.as_mut(),
            &self.card,
            input,
            batch,
            false,
            |h, _, _| h.to_vec(),
        )
        .map(|(h, _)| h)
    }

    fn predict_impl(
        &mut self,
        image: &RgbView<'_>,
        requests: &[CropRequest],
        masks: bool,
    ) -> Result<Vec<KeypointPrediction>, NetworkError> {
        image.check()?;
        if requests.is_empty() {
            return Ok(Vec::new());
        }
        let n = self.card.input.width;
        let per = 3 * n * self.card.input.height;
        let mut input = std::mem::take(&mut self.input);
        input.resize(per * requests.len(), 0.0);
        let mut windows = Vec::with_capacity(requests.len());
        for (r, chunk) in requests.iter().zip(input.chunks_mut(per)) {
            if r.object >= self.card.objects.len() {
                self.input = input;
                return Err(NetworkError::UnknownObject {
                    object: format!("index {}", r.object),
                    known: format!("{} objects", self.card.objects.len()),
                });
            }
            let win =
                CropWindow::from_box(r.bbox_px, self.card.crop.factor, image.width, image.height)?;
            resample_normalised(
                image,
                &win,
                n,
                self.card.input.mean,
                self.card.input.std,
                chunk,
            );
            windows.push(win);
        }
        let (c_total, m_h, m_w) = (
            self.card.output.channels,
            self.card.output.height,
            self.card.output.width,
        );
        let cell = m_h * m_w;
        let objects = &self.card.objects;
        let decoder = &mut self.decoder;
        let mut preds = Vec::with_capacity(requests.len());
        let result = run_batch(
            &mut self.session,
            self.masks.as_mut(),
            &self.card,
            &input,
            requests.len(),
            masks,
            |data, offsets, mask_data| {
                for (b, (r, win)) in requests.iter().zip(&windows).enumerate() {
                    let obj = &objects[r.object];
                    let mut kps = Vec::with_capacity(obj.channel_count);
                    let mut conf = Vec::with_capacity(obj.channel_count);
                    for k in 0..obj.channel_count {
                        let c = b * c_total + obj.channel_start + k;
                        let hm = &data[c * cell..(c + 1) * cell];
                        let peak = match offsets {
                            // Channels 2c, 2c + 1 of the offset output: (dx, dy).
                            Some(o) => decoder.decode_with_offsets(
                                hm,
                                &o[2 * c * cell..(2 * c + 1) * cell],
                                &o[(2 * c + 1) * cell..(2 * c + 2) * cell],
                                m_w,
                                m_h,
                            ),
                            None => decoder.decode(hm, m_w, m_h),
                        };
                        // Square heatmaps: M is the grid size along both axes.
                        kps.push(win.grid_to_image(peak.position, m_w));
                        conf.push(f64::from(peak.value));
                    }
                    let mask = mask_data.map(|m| {
                        let off = (b * objects.len() + r.object) * cell;
                        m[off..off + cell].to_vec()
                    });
                    preds.push(KeypointPrediction {
                        window: *win,
                        keypoints_px: kps,
                        confidences: conf,
                        mask,
                    });
                }
            },
        );
        self.input = input;
        let (_, head_us) = result?;
        self.last_mask_head_us = head_us;
        Ok(preds)
    }
}

impl KeypointModel for KeypointNetwork {
    fn card(&self) -> &ModelCard {
        &self.card
    }

    fn predict(
        &mut self,
        image: &RgbView<'_>,
        requests: &[CropRequest],
    ) -> Result<Vec<KeypointPrediction>, NetworkError> {
        self.predict_impl(image, requests, false)
    }

    fn has_masks(&self) -> bool {
        self.masks.is_some()
    }

    fn predict_with_masks(
        &mut self,
        image: &RgbView<'_>,
        requests: &[CropRequest],
    ) -> Result<Vec<KeypointPrediction>, NetworkError> {
        if !self.has_masks() {
            return Err(NetworkError::NoMaskOutput {
                model: self.card.model.clone(),
            });
        }
        self.predict_impl(image, requests, true)
    }

    fn last_mask_head_us(&self) -> f64 {
        self.last_mask_head_us
    }
}

/// One onnxruntime run over a prepared batch (heatmaps only, and with `masks` also the
/// features, then the mask head on them); `read` sees the heatmaps (N×C×M×M), the offsets
/// (N×2C×M×M) when the decoding rule reads them and, when run, the masks (N×objects×M×M), in
/// place.
fn run_batch<R>(
    session: &mut Session,
    head: Option<&mut MaskHead>,
    card: &ModelCard,
    input: &[f32],
    batch: usize,
    masks: bool,
    read: impl FnOnce(&[f32], Option<&[f32]>, Option<&[f32]>) -> R,
) -> Result<(R, f64), NetworkError> {
    let (h, w) = (card.input.height, card.input.width);
    let tensor = TensorRef::from_array_view(([batch, 3, h, w], input))?;
    let inputs = ort::inputs![card.input.name.as_str() => tensor];
    // The mask head's session and feature channels, apart from its output selection (which the
    // keypoint run borrows).
    let head = head.filter(|_| card.mask_output.is_some()).map(|h| {
        let MaskHead {
            session,
            selections,
            channels,
        } = h;
        (session, &selections[usize::from(masks)], *channels)
    });
    let outputs = match head.as_ref().map(|h| h.1) {
        Some(selection) => session.run_with_options(inputs, selection)?,
        None => session.run(inputs)?,
    };
    let (_, data) = outputs[card.output.name.as_str()].try_extract_tensor::<f32>()?;
    let offsets = match offsets_output(card) {
        Some(o) => Some(outputs[o].try_extract_tensor::<f32>()?.1),
        None => None,
    };
    let (Some((head_session, _, channels)), Some(spec), true) =
        (head, card.mask_output.as_ref(), masks)
    else {
        return Ok((read(data, offsets, None), 0.0));
    };
    let t0 = std::time::Instant::now();
    let (_, features) = outputs[spec.features.as_str()].try_extract_tensor::<f32>()?;
    let f = TensorRef::from_array_view(([batch, channels, spec.height, spec.width], features))?;
    let mask_out = head_session.run(ort::inputs![spec.features_input.as_str() => f])?;
    let (_, m) = mask_out[spec.name.as_str()].try_extract_tensor::<f32>()?;
    let head_us = t0.elapsed().as_secs_f64() * 1e6;
    Ok((read(data, offsets, Some(m)), head_us))
}
