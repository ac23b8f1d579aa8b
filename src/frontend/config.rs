//! The front end's settings, one set for the node, the bag replay and the evaluation: the node's
//! ROS parameter names, the defaults of `config/node.yaml` and one validation, whether a value
//! comes from a params file, `-p name:=value` or a `metapose replay` / `eval` flag.
//!
//! Defaults that belong to a lower layer (PnP's inlier threshold, the stamp matcher's slop, the
//! detectors' τ) are read from that layer's `Default`, so that each value is written once.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde_yaml::Value;

use crate::detector::risk::RiskTarget;
use crate::detector::DetectorError;
use crate::frontend::convert::{GatePolicy, InputSettings, OutputSettings};
use crate::keypoints::{KeypointNetwork, NetworkError};
use crate::pipeline::{GateDecision, Pipeline, PipelineConfig};
use crate::pnp::PnpParams;
use crate::pnp::PnpWeights;
use crate::repair::RepairMode;
use crate::sync::SyncConfig;

/// The node's parameters that only a live node uses (transport, QoS, publishing); an offline
/// front end reading the node's params file accepts and ignores them.
pub const LIVE_ONLY: &[&str] = &[
    "image_transport",
    "input_depth",
    "output_depth",
    "frame_queue_depth",
    "overlay",
    "diagnostics_period_s",
    "loopback_only",
    "use_sim_time",
    "camera_info_durability",
];

/// A bad parameter, or a params file that cannot be read.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ConfigError {
    /// A parameter the front end does not have.
    #[error("unknown parameter {0:?} (see config/node.yaml for the list)")]
    Unknown(String),
    /// A parameter with a value of the wrong type or out of range.
    #[error("parameter {name}: {why}")]
    Value {
        /// The parameter.
        name: String,
        /// Why.
        why: String,
    },
    /// A params file that cannot be read, is not a ROS 2 params file, or holds a bad parameter.
    #[error("params file {path}: {why}")]
    File {
        /// The file.
        path: PathBuf,
        /// Why.
        why: String,
    },
}

/// The pipeline could not be loaded from a [`FrontendConfig`].
#[derive(Debug, thiserror::Error)]
pub enum LoadError {
    /// The model or onnxruntime could not be loaded, or the model has no mask head for `full`.
    #[error(transparent)]
    Network(#[from] NetworkError),
    /// A detector file could not be read.
    #[error(transparent)]
    Detector(#[from] DetectorError),
    /// `thresholds.<object>` names an object the model card does not have.
    #[error("parameter thresholds.{object}: the model card has no such object")]
    UnknownThresholdObject {
        /// The object named.
        object: String,
    },
    /// `classes` or a `class_map` entry names an object the model card does not have.
    #[error("parameter {parameter}: the model card has no object {object:?}")]
    UnknownClassObject {
        /// The parameter.
        parameter: String,
        /// The object named.
        object: String,
    },
    /// Repair scores its hypotheses with render-free detectors only.
    #[error("parameter repair: {0:?} needs render-free detectors (full: false)")]
    RepairWithFull(RepairMode),
    /// Meta Pose-Full's renderer could not be set up.
    #[error("parameter full: {0} (a renderer needs a GPU or lavapipe: launch-free-scripts/env-render.sh)")]
    Renderer(String),
}

/// Every setting of the front end, by its ROS parameter name.
#[derive(Debug, Clone, PartialEq)]
pub struct FrontendConfig {
    /// Model card of the keypoint network (`model`).
    pub model: PathBuf,
    /// Folder of the failure detectors, `<object>.yaml` (`detectors`).
    pub detectors: PathBuf,
    /// onnxruntime intra-op threads (`threads`).
    pub threads: usize,
    /// τ of the detectors applied, degrees (`tau_deg`).
    pub tau_deg: f64,
    /// Per-object thresholds on the failure probability overriding the trained t*
    /// (`thresholds.<object>`).
    pub thresholds: BTreeMap<String, f64>,
    /// Who reaches `~/accepted` (`gate_policy`: `accepted_only` | `allow_no_detector`).
    pub gate_policy: GatePolicy,
    /// The risk gate: the largest failure rate among the poses that reach `~/accepted`
    /// (`gate_risk`, in [0, 1); 0 = off, the detectors' t* or `thresholds` decide). Each
    /// object's threshold is then the largest its detector's calibration data certifies
    /// ([`crate::detector::risk`]); an object that cannot be certified accepts nothing.
    pub gate_risk: f64,
    /// Probability with which the risk gate's bound holds (`gate_confidence`, in (0, 1)).
    pub gate_confidence: f64,
    /// The verdict also needs the translation detector to accept, for objects whose detector
    /// file has one (`gate_translation`).
    pub gate_translation: bool,
    /// Repair of flagged poses (`repair`: `off` | `geometric`; render-free detectors only).
    pub repair: RepairMode,
    /// A repair hypothesis must score at most this multiple of the flagged pose's failure
    /// probability (`repair_max_ratio`, in (0, 1]).
    pub repair_max_ratio: f64,
    /// The images are rectified: intrinsics from the CameraInfo's P, no distortion
    /// (`input_is_rectified`).
    pub input_is_rectified: bool,
    /// Frame id for inputs whose header has none (`frame_id`; "" = keep it empty).
    pub frame_id: String,
    /// Publish each accepted object as a TF frame under the image's frame (`publish_tf`).
    pub publish_tf: bool,
    /// Prefix of those frames: `<tf_prefix><object>_<detection index>` (`tf_prefix`).
    pub tf_prefix: String,
    /// Also publish the accepted objects in this frame through TF (`target_frame`, e.g.
    /// `base_link`; "" = off): `~/accepted_in_target`.
    pub target_frame: String,
    /// Track the objects in this fixed frame through TF (`fixed_frame`, e.g. `world` or
    /// `odom`; with a static camera, the camera's own frame; "" = off): temporal features,
    /// the temporal detector, the consensus pose in `~/pose_failures`.
    pub fixed_frame: String,
    /// With `fixed_frame`: hold back an accepted pose unless its track accepted 3 of its last
    /// 5 frames and the pose is within 10° and 0.1 diameters of the track's consensus
    /// (`stability_gate`).
    pub stability_gate: bool,
    /// Publish `~/markers`: a box and a label per posed object, coloured by verdict
    /// (`publish_markers`).
    pub publish_markers: bool,
    /// Detector class id → model-card object (name or BOP id), e.g. a YOLO's `"0"` →
    /// `"drill"` (`class_map.<id>`); an id neither mapped nor in the card is `unknown_object`.
    pub class_map: BTreeMap<String, String>,
    /// Only these model-card objects are estimated (`classes`; empty = all); any other is
    /// `excluded_class`.
    pub classes: Vec<String>,
    /// Keypoints with a confidence above this take part in PnP (`min_confidence`, in [0, 1]).
    pub min_confidence: f64,
    /// PnP RANSAC inlier threshold on the reprojection error, px (`reprojection_px`).
    pub reprojection_px: f64,
    /// Weights of the keypoints in PnP (`pnp_weights`: `binary` | `confidence` | `confidence^P`).
    pub pnp_weights: PnpWeights,
    /// Largest stamp difference between an image and its detections, ms (`slop_ms`).
    pub slop_ms: f64,
    /// Largest stamp difference to the camera info used, ms (`max_camera_info_age_ms`).
    pub max_camera_info_age_ms: f64,
    /// Inputs waiting for their match, per input (`sync_queue`).
    pub sync_queue: usize,
    /// Least time between two re-estimation requests for one object, s of image stamp
    /// (`reestimate_cooldown_s`; 0 = every failure).
    pub reestimate_cooldown_s: f64,
    /// Run Meta Pose-Full: render at the pose, network on the render, mask consistency
    /// (`full`; needs a model with a mask output, detectors trained with
    /// `train-detectors --method metapose-full` and a renderer).
    pub full: bool,
    /// Folder of the objects' BOP meshes `obj_<id:06>.ply`, mm (`meshes`; for `full`).
    pub meshes: PathBuf,
    /// Take Meta Pose-Full's observed masks from an external segmenter's instance label image
    /// (mono8/mono16, label `i + 1` = detection `i` of the same stamp) instead of the mask head
    /// (`masks`).
    pub masks: bool,
}

impl Default for FrontendConfig {
    fn default() -> Self {
        let pipeline = PipelineConfig::default();
        let sync = SyncConfig::default();
        Self {
            model: "models/keypoints.yaml".into(),
            detectors: "config/detectors".into(),
            threads: 2,
            tau_deg: pipeline.tau_deg,
            thresholds: BTreeMap::new(),
            gate_policy: GatePolicy::default(),
            gate_risk: 0.0,
            gate_confidence: 0.95,
            gate_translation: pipeline.gate_translation,
            repair: pipeline.repair,
            repair_max_ratio: pipeline.repair_max_ratio,
            input_is_rectified: false,
            frame_id: String::new(),
            publish_tf: true,
            tf_prefix: "metapose_".into(),
            target_frame: String::new(),
            fixed_frame: String::new(),
            stability_gate: false,
            publish_markers: true,
            class_map: BTreeMap::new(),
            classes: Vec::new(),
            min_confidence: pipeline.min_confidence,
            reprojection_px: pipeline.pnp.reprojection_px,
            pnp_weights: pipeline.pnp_weights,
            slop_ms: sync.slop_ns as f64 / 1e6,
            max_camera_info_age_ms: sync.max_info_age_ns as f64 / 1e6,
            sync_queue: sync.queue,
            reestimate_cooldown_s: 1.0,
            full: false,
            meshes: "models".into(),
            masks: false,
        }
    }
}

fn bad(name: &str, why: String) -> ConfigError {
    ConfigError::Value {
        name: name.into(),
        why,
    }
}

/// A finite number.
pub fn float(name: &str, v: &Value) -> Result<f64, ConfigError> {
    v.as_f64()
        .filter(|x| x.is_finite())
        .ok_or_else(|| bad(name, format!("expected a finite number, got {}", show(v))))
}

/// A finite number ≥ 0.
pub fn non_negative(name: &str, v: &Value) -> Result<f64, ConfigError> {
    let x = float(name, v)?;
    if x < 0.0 {
        return Err(bad(name, format!("must be ≥ 0, got {x}")));
    }
    Ok(x)
}

/// A number in [0, 1].
pub fn probability(name: &str, v: &Value) -> Result<f64, ConfigError> {
    let x = float(name, v)?;
    if !(0.0..=1.0).contains(&x) {
        return Err(bad(name, format!("must be in [0, 1], got {x}")));
    }
    Ok(x)
}

/// An integer ≥ 1.
pub fn count(name: &str, v: &Value) -> Result<usize, ConfigError> {
    v.as_u64()
        .filter(|&n| n >= 1)
        .map(|n| n as usize)
        .ok_or_else(|| bad(name, format!("expected an integer ≥ 1, got {}", show(v))))
}

/// A string.
pub fn text<'a>(name: &str, v: &'a Value) -> Result<&'a str, ConfigError> {
    v.as_str()
        .ok_or_else(|| bad(name, format!("expected a string, got {}", show(v))))
}

/// `true` or `false`.
pub fn boolean(name: &str, v: &Value) -> Result<bool, ConfigError> {
    v.as_bool()
        .ok_or_else(|| bad(name, format!("expected true or false, got {}", show(v))))
}

/// A string parsed by `FromStr` (an enum's snake_case name).
pub fn parsed<T: std::str::FromStr<Err = String>>(name: &str, v: &Value) -> Result<T, ConfigError> {
    text(name, v)?.parse().map_err(|why| bad(name, why))
}

fn show(v: &Value) -> String {
    serde_yaml::to_string(v)
        .map(|s| s.trim().to_string())
        .unwrap_or_default()
}

impl FrontendConfig {
    /// Sets one parameter by its ROS name (`thresholds.<object>` for a threshold).
    ///
    /// # Errors
    /// [`ConfigError::Unknown`] for a name the front end does not have, [`ConfigError::Value`]
    /// for a value of the wrong type or out of range.
    pub fn set(&mut self, name: &str, v: &Value) -> Result<(), ConfigError> {
        match name {
            "model" => self.model = text(name, v)?.into(),
            "detectors" => self.detectors = text(name, v)?.into(),
            "threads" => self.threads = count(name, v)?,
            "tau_deg" => self.tau_deg = non_negative(name, v)?,
            "gate_policy" => self.gate_policy = parsed(name, v)?,
            "gate_risk" => {
                let r = probability(name, v)?;
                if r >= 1.0 {
                    return Err(bad(name, "must be below 1 (0 = off)".into()));
                }
                self.gate_risk = r;
            }
            "gate_confidence" => {
                let c = probability(name, v)?;
                if c <= 0.0 || c >= 1.0 {
                    return Err(bad(name, format!("must be in (0, 1), got {c}")));
                }
                self.gate_confidence = c;
            }
            "gate_translation" => self.gate_translation = boolean(name, v)?,
            // YAML 1.1 readers (rcl's among them) read a bare `off` as false.
            "repair" if v.as_bool() == Some(false) => self.repair = RepairMode::Off,
            "repair" => self.repair = parsed(name, v)?,
            "repair_max_ratio" => {
                let r = probability(name, v)?;
                if r == 0.0 {
                    return Err(bad(name, "must be in (0, 1], got 0".into()));
                }
                self.repair_max_ratio = r;
            }
            "input_is_rectified" => self.input_is_rectified = boolean(name, v)?,
            "frame_id" => self.frame_id = text(name, v)?.into(),
            "publish_tf" => self.publish_tf = boolean(name, v)?,
            "tf_prefix" => self.tf_prefix = text(name, v)?.into(),
            "target_frame" => {
                self.target_frame = text(name, v)?.trim_start_matches('/').into();
            }
            "fixed_frame" => {
                self.fixed_frame = text(name, v)?.trim_start_matches('/').into();
            }
            "stability_gate" => self.stability_gate = boolean(name, v)?,
            "publish_markers" => self.publish_markers = boolean(name, v)?,
            "classes" => {
                let list = v.as_sequence().ok_or_else(|| {
                    bad(
                        name,
                        format!("expected a list of object names, got {}", show(v)),
                    )
                })?;
                self.classes = list
                    .iter()
                    .map(|x| text(name, x).map(str::to_string))
                    .collect::<Result<_, _>>()?;
            }
            "min_confidence" => self.min_confidence = probability(name, v)?,
            "reprojection_px" => {
                let px = non_negative(name, v)?;
                if px == 0.0 {
                    return Err(bad(name, "must be > 0".into()));
                }
                self.reprojection_px = px;
            }
            "pnp_weights" => self.pnp_weights = parsed(name, v)?,
            "slop_ms" => self.slop_ms = non_negative(name, v)?,
            "max_camera_info_age_ms" => self.max_camera_info_age_ms = non_negative(name, v)?,
            "sync_queue" => self.sync_queue = count(name, v)?,
            "reestimate_cooldown_s" => self.reestimate_cooldown_s = non_negative(name, v)?,
            "full" => self.full = boolean(name, v)?,
            "meshes" => self.meshes = text(name, v)?.into(),
            "masks" => self.masks = boolean(name, v)?,
            _ => match (
                name.strip_prefix("thresholds."),
                name.strip_prefix("class_map."),
            ) {
                (Some(object), _) if !object.is_empty() => {
                    let t = probability(name, v)?;
                    self.thresholds.insert(object.to_string(), t);
                }
                (_, Some(id)) if !id.is_empty() => {
                    // A detector's numeric id may come as a number.
                    let object = match v {
                        Value::Number(n) => n.to_string(),
                        _ => text(name, v)?.to_string(),
                    };
                    self.class_map.insert(id.to_string(), object);
                }
                _ => return Err(ConfigError::Unknown(name.to_string())),
            },
        }
        Ok(())
    }

    /// The defaults, then the entries of `path` (a ROS 2 params file, e.g. the node's
    /// `config/node.yaml`) for the node `metapose` (or `/**`): the offline front ends run with the
    /// node's settings. The node's [`LIVE_ONLY`] parameters are accepted and ignored.
    ///
    /// # Errors
    /// [`ConfigError::File`] for an unreadable file, an unknown parameter or a bad value.
    pub fn from_params_file(path: &Path) -> Result<Self, ConfigError> {
        let mut config = Self::default();
        for (name, v) in read_params_file(path, "/", "metapose")? {
            if LIVE_ONLY.contains(&name.as_str()) || name.starts_with("qos_overrides.") {
                continue;
            }
            config.set(&name, &v).map_err(|e| ConfigError::File {
                path: path.to_path_buf(),
                why: e.to_string(),
            })?;
        }
        Ok(config)
    }

    /// The pipeline's settings (PnP's other settings at their defaults).
    pub fn pipeline_config(&self) -> PipelineConfig {
        let defaults = PipelineConfig::default();
        PipelineConfig {
            min_confidence: self.min_confidence,
            pnp_weights: self.pnp_weights,
            pnp: PnpParams {
                reprojection_px: self.reprojection_px,
                ..defaults.pnp
            },
            tau_deg: self.tau_deg,
            thresholds: self.thresholds.clone().into_iter().collect(),
            gate_translation: self.gate_translation,
            repair: self.repair,
            repair_max_ratio: self.repair_max_ratio,
            class_map: self.class_map.clone().into_iter().collect(),
            classes: self.classes.clone(),
        }
    }

    /// The stamp matcher's settings.
    pub fn sync_config(&self) -> SyncConfig {
        SyncConfig {
            slop_ns: (self.slop_ms * 1e6).round() as u64,
            max_info_age_ns: (self.max_camera_info_age_ms * 1e6).round() as u64,
            queue: self.sync_queue,
        }
    }

    /// The frame `~/accepted_in_target` is in, when `target_frame` is set.
    pub fn target_frame(&self) -> Option<&str> {
        (!self.target_frame.is_empty()).then_some(self.target_frame.as_str())
    }

    /// The frame objects are tracked in, when `fixed_frame` is set.
    pub fn fixed_frame(&self) -> Option<&str> {
        (!self.fixed_frame.is_empty()).then_some(self.fixed_frame.as_str())
    }

    /// The stability gate, when `stability_gate` is on.
    pub fn stability(&self) -> Option<crate::temporal::StabilityGate> {
        self.stability_gate
            .then(crate::temporal::StabilityGate::default)
    }

    /// The tracking step, when `fixed_frame` is set (the pipeline's detectors loaded).
    pub fn tracking(&self, pipeline: &Pipeline) -> Option<super::tracking::TrackingStage> {
        self.fixed_frame()
            .map(|f| super::tracking::TrackingStage::new(f, pipeline, self.stability()))
    }

    /// How camera inputs are read.
    pub fn input_settings(&self) -> InputSettings {
        InputSettings {
            rectified: self.input_is_rectified,
            frame_id: self.frame_id.clone(),
        }
    }

    /// How results become output messages.
    pub fn output_settings(&self) -> OutputSettings {
        OutputSettings {
            tau_deg: self.tau_deg,
            gate: self.gate_policy,
            tf_prefix: self.publish_tf.then(|| self.tf_prefix.clone()),
            markers: self.publish_markers,
        }
    }

    /// Loads the network, the renderer (with `full`) and the detectors, and checks that every
    /// `thresholds.<object>` names an object of the model card. A missing detector folder is
    /// not an error (every object is then unscored, `no_detector`), and is logged.
    ///
    /// # Errors
    /// [`LoadError`].
    pub fn load_pipeline(&self) -> Result<Pipeline, LoadError> {
        let network = KeypointNetwork::load(&self.model, self.threads)?;
        let mut pipeline = Pipeline::new(network, self.pipeline_config());
        let card = pipeline.network().card().clone();
        if let Some(object) = self
            .thresholds
            .keys()
            .find(|object| card.objects.iter().all(|o| &o.name != *object))
        {
            return Err(LoadError::UnknownThresholdObject {
                object: object.clone(),
            });
        }
        let known = |name: &str| {
            card.objects
                .iter()
                .any(|o| o.name == name || o.id.to_string() == name)
        };
        if let Some(object) = self.classes.iter().find(|c| !known(c)) {
            return Err(LoadError::UnknownClassObject {
                parameter: "classes".into(),
                object: object.clone(),
            });
        }
        if let Some((id, object)) = self.class_map.iter().find(|(_, o)| !known(o)) {
            return Err(LoadError::UnknownClassObject {
                parameter: format!("class_map.{id}"),
                object: object.clone(),
            });
        }
        if self.full && self.repair != RepairMode::Off {
            return Err(LoadError::RepairWithFull(self.repair));
        }
        if self.full {
            #[cfg(feature = "render")]
            {
                let checker = crate::render_check::RenderChecker::new(&self.meshes, &card)
                    .map_err(|e| LoadError::Renderer(e.to_string()))?;
                pipeline.enable_full(checker)?;
                tracing::info!(meshes = %self.meshes.display(), "Meta Pose-Full: render and mask consistency on");
            }
            #[cfg(not(feature = "render"))]
            return Err(LoadError::Renderer(
                "built without the cargo feature \"render\"".into(),
            ));
        }
        if self.detectors.is_dir() {
            let n = pipeline.load_detectors(&self.detectors)?;
            tracing::info!(detectors = n, dir = %self.detectors.display(), "failure detectors loaded");
        } else {
            tracing::warn!(dir = %self.detectors.display(), "no detectors: every object is unscored (no_detector)");
        }
        if let Some(target) = self.risk_target() {
            for (object, decision) in pipeline.apply_risk_gate(target) {
                log_gate(&object, &decision, target);
            }
        }
        Ok(pipeline)
    }

    /// The risk gate's target, when `gate_risk` is on.
    pub fn risk_target(&self) -> Option<RiskTarget> {
        (self.gate_risk > 0.0).then_some(RiskTarget {
            risk: self.gate_risk,
            confidence: self.gate_confidence,
        })
    }
}

fn log_gate(object: &str, decision: &GateDecision, target: RiskTarget) {
    match decision {
        GateDecision::Gated(c) => match c.threshold {
            Some(t) => tracing::info!(
                object,
                threshold = t,
                risk = target.risk,
                confidence = target.confidence,
                calibration_accepted = c.accepted,
                calibration_failures = c.failures,
                upper_bound = c.upper_bound,
                "risk gate: threshold certified"
            ),
            None => tracing::warn!(
                object,
                risk = target.risk,
                confidence = target.confidence,
                calibration_n = c.calibration_n,
                needs_accepted = c.min_accepted,
                upper_bound = c.upper_bound,
                "risk gate: no threshold certified; the object accepts nothing"
            ),
        },
        GateDecision::NoCalibration => tracing::warn!(
            object,
            "risk gate: the detector has no calibration data (train-detectors --calibration); the object accepts nothing"
        ),
        GateDecision::Explicit => tracing::info!(
            object,
            "risk gate: an explicit thresholds entry stays in force"
        ),
    }
}

/// The parameters a ROS 2 params file gives the node `namespace`/`node`: entries under the
/// node's name, its fully qualified name, `/**` or `/**/<node>`, each `ros__parameters`
/// flattened (`a: {b: 1}` → `a.b`), in file order.
///
/// # Errors
/// [`ConfigError::File`] for an unreadable file or one that is not a params file.
pub fn read_params_file(
    path: &Path,
    namespace: &str,
    node: &str,
) -> Result<Vec<(String, Value)>, ConfigError> {
    let fail = |why: String| ConfigError::File {
        path: path.to_path_buf(),
        why,
    };
    let text = std::fs::read_to_string(path).map_err(|e| fail(e.to_string()))?;
    let doc: Value = serde_yaml::from_str(&text).map_err(|e| fail(e.to_string()))?;
    let Value::Mapping(top) = doc else {
        return Err(fail("expected a mapping of node names".into()));
    };
    let ns = namespace.trim_end_matches('/');
    let fqn = format!("{ns}/{node}");
    let matches = |key: &str| {
        key == node
            || key == fqn
            || key == "/**"
            || key.strip_prefix("/**/") == Some(node)
            || key.trim_start_matches('/') == fqn.trim_start_matches('/')
    };
    let mut out = Vec::new();
    for (key, body) in &top {
        let Some(key) = key.as_str() else { continue };
        if !matches(key) {
            continue;
        }
        let params = body
            .get("ros__parameters")
            .ok_or_else(|| fail(format!("{key}: no ros__parameters")))?;
        flatten("", params, &mut out);
    }
    Ok(out)
}

fn flatten(prefix: &str, v: &Value, out: &mut Vec<(String, Value)>) {
    match v {
        Value::Mapping(m) => {
            for (k, v) in m {
                let k = match k {
                    Value::String(s) => s.clone(),
                    other => show(other),
                };
                let name = if prefix.is_empty() {
                    k
                } else {
                    format!("{prefix}.{k}")
                };
                flatten(&name, v, out);
            }
        }
        _ => out.push((prefix.to_string(), v.clone())),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_the_lower_layers_defaults() {
        let c = FrontendConfig::default();
        assert_eq!(c.sync_config(), SyncConfig::default());
        assert_eq!(
            c.pipeline_config().fingerprint(),
            PipelineConfig::default().fingerprint()
        );
        assert_eq!(c.slop_ms, 5.0);
        assert_eq!(c.max_camera_info_age_ms, 1000.0);
        assert_eq!(c.reprojection_px, 8.0);
        assert_eq!(c.min_confidence, 0.3);
    }

    #[test]
    fn set_converts_units_and_checks_ranges() {
        let mut c = FrontendConfig::default();
        c.set("slop_ms", &Value::from(2.5)).unwrap();
        c.set("max_camera_info_age_ms", &Value::from(40)).unwrap();
        c.set("reprojection_px", &Value::from(4.0)).unwrap();
        c.set("pnp_weights", &Value::from("confidence")).unwrap();
        c.set("thresholds.ape", &Value::from(0.25)).unwrap();
        c.set("repair", &Value::from("geometric")).unwrap();
        c.set("class_map.0", &Value::from(2)).unwrap();
        c.set("class_map.mug", &Value::from("can")).unwrap();
        c.set("classes", &serde_yaml::from_str("[can, drill]").unwrap())
            .unwrap();
        c.set("input_is_rectified", &Value::from(true)).unwrap();
        c.set("frame_id", &Value::from("camera_optical")).unwrap();
        let input = c.input_settings();
        assert!(input.rectified && input.frame_id == "camera_optical");
        c.set("gate_translation", &Value::from(false)).unwrap();
        let s = c.sync_config();
        assert_eq!((s.slop_ns, s.max_info_age_ns), (2_500_000, 40_000_000));
        let p = c.pipeline_config();
        assert_eq!(p.pnp.reprojection_px, 4.0);
        assert_eq!(p.pnp_weights, PnpWeights::Confidence { power: 1.0 });
        assert_eq!(p.thresholds.get("ape"), Some(&0.25));
        assert_eq!(
            (p.repair, p.gate_translation),
            (RepairMode::Geometric, false)
        );
        for (name, v) in [
            ("min_confidence", Value::from(1.5)),
            ("reprojection_px", Value::from(0.0)),
            ("pnp_weights", Value::from("heavy")),
            ("slop_ms", Value::from(-1.0)),
            ("sync_queue", Value::from(0)),
            ("thresholds.ape", Value::from(2.0)),
            ("full", Value::from("yes")),
            ("gate_risk", Value::from(1.0)),
            ("gate_confidence", Value::from(1.0)),
            ("gate_translation", Value::from(1)),
            ("repair", Value::from("recrop")),
            ("repair_max_ratio", Value::from(0.0)),
            ("classes", Value::from("can")),
            ("class_map.0", Value::from(true)),
        ] {
            let e = c.set(name, &v).unwrap_err();
            assert!(
                matches!(&e, ConfigError::Value { name: n, .. } if n == name),
                "{name}: {e}"
            );
        }
        assert_eq!(
            c.set("tua_deg", &Value::from(5.0)),
            Err(ConfigError::Unknown("tua_deg".into()))
        );
        assert_eq!(
            c.set("thresholds.", &Value::from(0.5)),
            Err(ConfigError::Unknown("thresholds.".into()))
        );
    }

    #[test]
    fn the_node_params_file_configures_the_offline_front_ends() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("p.yaml");
        std::fs::write(
            &path,
            "metapose:\n  ros__parameters:\n    tau_deg: 10.0\n    overlay: true\n    \
             image_transport: compressed\n    thresholds:\n      ape: 0.25\n",
        )
        .unwrap();
        let c = FrontendConfig::from_params_file(&path).unwrap();
        assert_eq!(c.tau_deg, 10.0);
        assert_eq!(c.thresholds.get("ape"), Some(&0.25));
        // A params file shared by a robot's nodes, with ROS 2's standard parameters, loads.
        std::fs::write(
            &path,
            "/**:\n  ros__parameters:\n    use_sim_time: false\n    qos_overrides:\n      \
             /tf:\n        publisher:\n          depth: 100\nmetapose:\n  ros__parameters:\n    \
             tau_deg: 10.0\n",
        )
        .unwrap();
        assert_eq!(
            FrontendConfig::from_params_file(&path).unwrap().tau_deg,
            10.0
        );
        std::fs::write(&path, "metapose:\n  ros__parameters:\n    slop_sm: 1.0\n").unwrap();
        let e = FrontendConfig::from_params_file(&path).unwrap_err();
        assert!(e.to_string().contains("slop_sm"), "{e}");
        let shipped = Path::new(env!("CARGO_MANIFEST_DIR")).join("config/node.yaml");
        assert_eq!(
            FrontendConfig::from_params_file(&shipped).unwrap(),
            FrontendConfig::default()
        );
    }

    #[test]
    fn live_only_names_are_not_front_end_parameters() {
        let mut c = FrontendConfig::default();
        for name in LIVE_ONLY {
            assert!(matches!(
                c.set(name, &Value::from(1)),
                Err(ConfigError::Unknown(_))
            ));
        }
    }
}
