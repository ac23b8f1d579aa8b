//! The node's configuration the ROS way: `--ros-args` (`--params-file FILE`, `-p name:=value`,
//! `-r from:=to`, `__ns`, `__node`) and ROS 2 params files
//! (`<node>: ros__parameters: {…}`, nested maps flattened to dotted names).
//!
//! ros2-client does not parse these; this module does, with an error naming the offending
//! argument, file or parameter (a typo in a parameter name is an error, not a silent default).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde_yaml::Value;

use crate::frontend::convert::GatePolicy;

/// A bad argument, params file or parameter value.
#[derive(Debug, thiserror::Error)]
pub enum ParamError {
    /// A `--ros-args` argument that is not understood or lacks its value.
    #[error("--ros-args: {0}")]
    Args(String),
    /// A params file that cannot be read or is not a ROS 2 params file.
    #[error("params file {path}: {why}")]
    File {
        /// The file.
        path: PathBuf,
        /// Why.
        why: String,
    },
    /// A parameter the node does not have.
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
}

/// What `--ros-args` asked for, before parameters are applied.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct RosArgs {
    /// `--params-file` files, in order (later ones win).
    pub params_files: Vec<PathBuf>,
    /// `-p name:=value`, in order (they win over files).
    pub overrides: Vec<(String, Value)>,
    /// `-r from:=to` topic remappings (names as given; resolved by the node).
    pub remaps: Vec<(String, String)>,
    /// `__ns:=`.
    pub namespace: Option<String>,
    /// `__node:=` (or `__name:=`).
    pub node_name: Option<String>,
    /// `--log-level`.
    pub log_level: Option<String>,
}

fn split_assignment(s: &str) -> Result<(&str, &str), ParamError> {
    s.split_once(":=")
        .filter(|(a, _)| !a.is_empty())
        .ok_or_else(|| ParamError::Args(format!("{s:?} is not name:=value")))
}

impl RosArgs {
    /// Parses the node's arguments: everything between `--ros-args` and `--` (or the end) is a
    /// ROS argument; `__ns:=`/`__node:=` are also taken bare, as rcl does.
    ///
    /// # Errors
    /// [`ParamError::Args`] for an unknown flag or a missing value.
    pub fn parse<S: AsRef<str>>(args: &[S]) -> Result<Self, ParamError> {
        let mut out = RosArgs::default();
        let mut in_ros = false;
        let mut it = args.iter().map(AsRef::as_ref);
        while let Some(a) = it.next() {
            let mut value = |flag: &str| {
                it.next()
                    .map(str::to_string)
                    .ok_or_else(|| ParamError::Args(format!("{flag} needs a value")))
            };
            match a {
                "--ros-args" => in_ros = true,
                "--" => in_ros = false,
                "--params-file" if in_ros => out.params_files.push(value(a)?.into()),
                "-p" | "--param" if in_ros => {
                    let v = value(a)?;
                    let (name, raw) = split_assignment(&v)?;
                    let parsed: Value = serde_yaml::from_str(raw)
                        .unwrap_or_else(|_| Value::String(raw.to_string()));
                    out.overrides.push((name.to_string(), parsed));
                }
                "-r" | "--remap" if in_ros => {
                    let v = value(a)?;
                    out.remap(&v)?;
                }
                "--log-level" if in_ros => out.log_level = Some(value(a)?),
                _ if a.starts_with("__") && a.contains(":=") => out.remap(a)?,
                _ => {
                    return Err(ParamError::Args(format!(
                        "unexpected argument {a:?} (use --ros-args --params-file F, -p name:=value, -r from:=to)"
                    )))
                }
            }
        }
        Ok(out)
    }

    fn remap(&mut self, s: &str) -> Result<(), ParamError> {
        let (from, to) = split_assignment(s)?;
        match from {
            "__ns" => {
                let ns = if to.starts_with('/') {
                    to.to_string()
                } else {
                    format!("/{to}")
                };
                self.namespace = Some(ns);
            }
            "__node" | "__name" => self.node_name = Some(to.to_string()),
            _ => self.remaps.push((from.to_string(), to.to_string())),
        }
        Ok(())
    }
}

/// Every parameter of the node, with the defaults of `config/node.yaml`.
#[derive(Debug, Clone, PartialEq)]
pub struct NodeParams {
    /// Model card of the keypoint network (`model`).
    pub model: PathBuf,
    /// Folder of the failure detectors, `<object>.yaml` (`detectors`).
    pub detectors: PathBuf,
    /// τ of the detectors applied, degrees (`tau_deg`).
    pub tau_deg: f64,
    /// Per-object thresholds on the failure probability overriding the trained t*
    /// (`thresholds.<object>`).
    pub thresholds: BTreeMap<String, f64>,
    /// Who reaches `~/accepted` (`gate_policy`: `accepted_only` | `allow_no_detector`).
    pub gate_policy: GatePolicy,
    /// `raw` (subscribe `image`) or `compressed` (subscribe `image/compressed`)
    /// (`image_transport`).
    pub image_transport: ImageTransport,
    /// Largest stamp difference between an image and its detections, ms (`slop_ms`).
    pub slop_ms: f64,
    /// Largest stamp difference to the camera info used, ms (`max_camera_info_age_ms`).
    pub max_camera_info_age_ms: f64,
    /// Inputs waiting for their match, per input (`sync_queue`).
    pub sync_queue: usize,
    /// Keep-last depth of the input subscriptions (`input_depth`).
    pub input_depth: usize,
    /// Keep-last depth of the output publishers (`output_depth`).
    pub output_depth: usize,
    /// onnxruntime intra-op threads (`threads`).
    pub threads: usize,
    /// Publish `~/overlay/compressed` (`overlay`).
    pub overlay: bool,
    /// Run Meta Pose-Full: render at the pose, network on the render, mask consistency
    /// (`full`; needs a model with a mask output, detectors trained with
    /// `train-detectors --method metapose-full` and a renderer).
    pub full: bool,
    /// Folder of the objects' BOP meshes `obj_<id:06>.ply`, mm (`meshes`; for `full`).
    pub meshes: PathBuf,
    /// Subscribe `masks` (an external segmenter's instance label image, `sensor_msgs/Image`
    /// mono8/mono16, label `i + 1` = detection `i` of the same stamp) and use it for `full`
    /// instead of the mask head (`masks`).
    pub masks: bool,
    /// Least time between two re-estimation requests for one object, s, by image stamp
    /// (`reestimate_cooldown_s`; 0 = every failure).
    pub reestimate_cooldown_s: f64,
    /// Period of `/diagnostics`, s (`diagnostics_period_s`).
    pub diagnostics_period_s: f64,
    /// Talk on 127.0.0.1 only (`loopback_only`).
    pub loopback_only: bool,
}

/// How images arrive.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ImageTransport {
    /// sensor_msgs/Image on `image`.
    Raw,
    /// sensor_msgs/CompressedImage on `image/compressed`.
    Compressed,
}

impl Default for NodeParams {
    fn default() -> Self {
        Self {
            model: "models/keypoints.yaml".into(),
            detectors: "config/detectors".into(),
            tau_deg: 5.0,
            thresholds: BTreeMap::new(),
            gate_policy: GatePolicy::AcceptedOnly,
            image_transport: ImageTransport::Raw,
            slop_ms: 5.0,
            max_camera_info_age_ms: 1000.0,
            sync_queue: 8,
            input_depth: 5,
            output_depth: 100,
            threads: 2,
            overlay: false,
            full: false,
            meshes: "models".into(),
            masks: false,
            reestimate_cooldown_s: 1.0,
            diagnostics_period_s: 1.0,
            loopback_only: false,
        }
    }
}

fn float(name: &str, v: &Value) -> Result<f64, ParamError> {
    v.as_f64()
        .filter(|x| x.is_finite())
        .ok_or_else(|| ParamError::Value {
            name: name.into(),
            why: format!("expected a finite number, got {}", show(v)),
        })
}

fn non_negative(name: &str, v: &Value) -> Result<f64, ParamError> {
    let x = float(name, v)?;
    if x < 0.0 {
        return Err(ParamError::Value {
            name: name.into(),
            why: format!("must be ≥ 0, got {x}"),
        });
    }
    Ok(x)
}

fn count(name: &str, v: &Value) -> Result<usize, ParamError> {
    v.as_u64()
        .filter(|&n| n >= 1)
        .map(|n| n as usize)
        .ok_or_else(|| ParamError::Value {
            name: name.into(),
            why: format!("expected an integer ≥ 1, got {}", show(v)),
        })
}

fn text<'a>(name: &str, v: &'a Value) -> Result<&'a str, ParamError> {
    v.as_str().ok_or_else(|| ParamError::Value {
        name: name.into(),
        why: format!("expected a string, got {}", show(v)),
    })
}

fn boolean(name: &str, v: &Value) -> Result<bool, ParamError> {
    v.as_bool().ok_or_else(|| ParamError::Value {
        name: name.into(),
        why: format!("expected true or false, got {}", show(v)),
    })
}

fn show(v: &Value) -> String {
    serde_yaml::to_string(v)
        .map(|s| s.trim().to_string())
        .unwrap_or_default()
}

impl NodeParams {
    /// Sets one parameter by its ROS name.
    ///
    /// # Errors
    /// [`ParamError::Unknown`] or [`ParamError::Value`].
    pub fn set(&mut self, name: &str, v: &Value) -> Result<(), ParamError> {
        match name {
            "model" => self.model = text(name, v)?.into(),
            "detectors" => self.detectors = text(name, v)?.into(),
            "tau_deg" => self.tau_deg = non_negative(name, v)?,
            "gate_policy" => {
                self.gate_policy = text(name, v)?.parse().map_err(|why| ParamError::Value {
                    name: name.into(),
                    why,
                })?
            }
            "image_transport" => {
                self.image_transport = match text(name, v)? {
                    "raw" => ImageTransport::Raw,
                    "compressed" => ImageTransport::Compressed,
                    other => {
                        return Err(ParamError::Value {
                            name: name.into(),
                            why: format!("expected raw or compressed, got {other:?}"),
                        })
                    }
                }
            }
            "slop_ms" => self.slop_ms = non_negative(name, v)?,
            "max_camera_info_age_ms" => self.max_camera_info_age_ms = non_negative(name, v)?,
            "sync_queue" => self.sync_queue = count(name, v)?,
            "input_depth" => self.input_depth = count(name, v)?,
            "output_depth" => self.output_depth = count(name, v)?,
            "threads" => self.threads = count(name, v)?,
            "overlay" => self.overlay = boolean(name, v)?,
            "full" => self.full = boolean(name, v)?,
            "meshes" => self.meshes = text(name, v)?.into(),
            "masks" => self.masks = boolean(name, v)?,
            "reestimate_cooldown_s" => self.reestimate_cooldown_s = non_negative(name, v)?,
            "diagnostics_period_s" => {
                self.diagnostics_period_s = non_negative(name, v)?.max(0.05);
            }
            "loopback_only" => self.loopback_only = boolean(name, v)?,
            _ => match name.strip_prefix("thresholds.") {
                Some(object) if !object.is_empty() => {
                    let t = float(name, v)?;
                    if !(0.0..=1.0).contains(&t) {
                        return Err(ParamError::Value {
                            name: name.into(),
                            why: format!("a probability threshold must be in [0, 1], got {t}"),
                        });
                    }
                    self.thresholds.insert(object.to_string(), t);
                }
                _ => return Err(ParamError::Unknown(name.to_string())),
            },
        }
        Ok(())
    }

    /// Defaults, then every params file (entries for this node), then `-p` overrides.
    ///
    /// # Errors
    /// [`ParamError`] for an unreadable file, an unknown parameter or a bad value.
    pub fn resolve(args: &RosArgs, namespace: &str, node: &str) -> Result<Self, ParamError> {
        let mut params = NodeParams::default();
        for path in &args.params_files {
            for (name, v) in read_params_file(path, namespace, node)? {
                params.set(&name, &v).map_err(|e| ParamError::File {
                    path: path.clone(),
                    why: e.to_string(),
                })?;
            }
        }
        for (name, v) in &args.overrides {
            params.set(name, v)?;
        }
        Ok(params)
    }
}

/// The parameters a ROS 2 params file gives the node `namespace`/`node`: entries under the
/// node's name, its fully qualified name, `/**` or `/**/<node>`, each `ros__parameters`
/// flattened (`a: {b: 1}` → `a.b`), in file order.
///
/// # Errors
/// [`ParamError::File`] for an unreadable file or one that is not a params file.
pub fn read_params_file(
    path: &Path,
    namespace: &str,
    node: &str,
) -> Result<Vec<(String, Value)>, ParamError> {
    let fail = |why: String| ParamError::File {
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
    fn ros_args_parse_files_params_and_remaps() {
        let a = RosArgs::parse(&[
            "--ros-args",
            "--params-file",
            "config/node.yaml",
            "-p",
            "tau_deg:=10",
            "-p",
            "overlay:=true",
            "-p",
            "model:=m.yaml",
            "-r",
            "image:=/cam/image_raw",
            "-r",
            "__ns:=robot",
            "-r",
            "__node:=mp",
        ])
        .unwrap();
        assert_eq!(a.params_files, vec![PathBuf::from("config/node.yaml")]);
        assert_eq!(a.remaps, vec![("image".into(), "/cam/image_raw".into())]);
        assert_eq!(a.namespace.as_deref(), Some("/robot"));
        assert_eq!(a.node_name.as_deref(), Some("mp"));
        let mut p = NodeParams::default();
        for (n, v) in &a.overrides {
            p.set(n, v).unwrap();
        }
        assert_eq!(p.tau_deg, 10.0);
        assert!(p.overlay);
        assert_eq!(p.model, PathBuf::from("m.yaml"));
    }

    #[test]
    fn bad_arguments_and_parameters_are_named() {
        assert!(RosArgs::parse(&["--ros-args", "-p"]).is_err());
        assert!(RosArgs::parse(&["--ros-args", "-p", "tau_deg"]).is_err());
        assert!(RosArgs::parse(&["--bogus"]).is_err());
        let mut p = NodeParams::default();
        let e = p.set("tua_deg", &Value::from(5.0)).unwrap_err();
        assert!(e.to_string().contains("tua_deg"), "{e}");
        assert!(p.set("threads", &Value::from(0)).is_err());
        assert!(p.set("thresholds.ape", &Value::from(1.5)).is_err());
        assert!(p.set("gate_policy", &Value::from("maybe")).is_err());
        assert!(p.set("tau_deg", &Value::from(".nan")).is_err());
    }

    #[test]
    fn params_file_entries_for_this_node_are_flattened() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("p.yaml");
        std::fs::write(
            &path,
            "other:\n  ros__parameters:\n    tau_deg: 1.0\n\
             /**:\n  ros__parameters:\n    threads: 3\n\
             /robot/metapose:\n  ros__parameters:\n    tau_deg: 10.0\n    thresholds:\n      ape: 0.25\n",
        )
        .unwrap();
        let args = RosArgs {
            params_files: vec![path],
            overrides: vec![("threads".into(), Value::from(1))],
            ..Default::default()
        };
        let p = NodeParams::resolve(&args, "/robot", "metapose").unwrap();
        assert_eq!(p.tau_deg, 10.0);
        assert_eq!(p.threads, 1);
        assert_eq!(p.thresholds.get("ape"), Some(&0.25));
    }

    #[test]
    fn shipped_config_is_the_defaults() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("config/node.yaml");
        let args = RosArgs {
            params_files: vec![path],
            ..Default::default()
        };
        assert_eq!(
            NodeParams::resolve(&args, "/", "metapose").unwrap(),
            NodeParams::default()
        );
    }
}
