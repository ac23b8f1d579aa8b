//! The node's configuration the ROS way: `--ros-args` (`--params-file FILE`, `-p name:=value`,
//! `-r from:=to`, `__ns`, `__node`) and ROS 2 params files
//! (`<node>: ros__parameters: {…}`, nested maps flattened to dotted names).
//!
//! ros2-client does not parse these; this module does, with an error naming the offending
//! argument, file or parameter (a typo in a parameter name is an error, not a silent default).

use std::path::PathBuf;

use serde_yaml::Value;

use crate::frontend::config::{
    boolean, count, non_negative, read_params_file, text, ConfigError, FrontendConfig,
};

/// A bad argument, params file or parameter value.
#[derive(Debug, thiserror::Error)]
pub enum ParamError {
    /// A `--ros-args` argument that is not understood or lacks its value.
    #[error("--ros-args: {0}")]
    Args(String),
    /// An unknown parameter, a bad value or an unreadable params file.
    #[error(transparent)]
    Config(#[from] ConfigError),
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

/// Every parameter of the node, with the defaults of `config/node.yaml`: the front end's
/// (shared with `metapose replay` and `eval`) and the live node's own.
#[derive(Debug, Clone, PartialEq)]
pub struct NodeParams {
    /// Network, detectors, PnP, verdicts, stamp matching, Meta Pose-Full.
    pub frontend: FrontendConfig,
    /// `raw` (subscribe `image`) or `compressed` (subscribe `image/compressed`)
    /// (`image_transport`).
    pub image_transport: ImageTransport,
    /// Keep-last depth of the input subscriptions (`input_depth`).
    pub input_depth: usize,
    /// Keep-last depth of the output publishers (`output_depth`).
    pub output_depth: usize,
    /// Complete frames that may wait for the network (`frame_queue_depth`, at least 1): 1, the
    /// newest frame wins; N keeps the N newest in arrival order. A frame pushed out is reported
    /// unscored as `stale_frame`.
    pub frame_queue_depth: usize,
    /// Publish `~/overlay/compressed` (`overlay`).
    pub overlay: bool,
    /// Period of `/diagnostics`, s (`diagnostics_period_s`, at least 0.05).
    pub diagnostics_period_s: f64,
    /// Talk on 127.0.0.1 only (`loopback_only`).
    pub loopback_only: bool,
    /// Durability of the `camera_info` subscription (`camera_info_durability`): volatile, or
    /// transient local for a driver that publishes its camera info once, latched.
    pub camera_info_transient_local: bool,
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
            frontend: FrontendConfig::default(),
            image_transport: ImageTransport::Raw,
            input_depth: 5,
            output_depth: 100,
            frame_queue_depth: 1,
            overlay: false,
            diagnostics_period_s: 1.0,
            loopback_only: false,
            camera_info_transient_local: false,
        }
    }
}

impl NodeParams {
    /// Sets one parameter by its ROS name.
    ///
    /// # Errors
    /// [`ConfigError::Unknown`] or [`ConfigError::Value`].
    pub fn set(&mut self, name: &str, v: &Value) -> Result<(), ConfigError> {
        match name {
            "image_transport" => {
                self.image_transport = match text(name, v)? {
                    "raw" => ImageTransport::Raw,
                    "compressed" => ImageTransport::Compressed,
                    other => {
                        return Err(ConfigError::Value {
                            name: name.into(),
                            why: format!("expected raw or compressed, got {other:?}"),
                        })
                    }
                }
            }
            "input_depth" => self.input_depth = count(name, v)?,
            "output_depth" => self.output_depth = count(name, v)?,
            "frame_queue_depth" => self.frame_queue_depth = count(name, v)?,
            "overlay" => self.overlay = boolean(name, v)?,
            "diagnostics_period_s" => {
                self.diagnostics_period_s = non_negative(name, v)?.max(0.05);
            }
            "loopback_only" => self.loopback_only = boolean(name, v)?,
            "camera_info_durability" => {
                self.camera_info_transient_local = match text(name, v)? {
                    "volatile" => false,
                    "transient_local" => true,
                    other => {
                        return Err(ConfigError::Value {
                            name: name.into(),
                            why: format!("expected volatile or transient_local, got {other:?}"),
                        })
                    }
                }
            }
            // ROS 2's standard parameters, so that a params file shared by a robot's nodes
            // loads. metapose stamps every output with its image's stamp and keeps no clock of
            // its own to follow.
            "use_sim_time" => {
                if boolean(name, v)? {
                    return Err(ConfigError::Value {
                        name: name.into(),
                        why: "true is not supported: metapose does not follow /clock (its outputs carry the image stamps)".into(),
                    });
                }
            }
            _ if name.starts_with("qos_overrides.") => {
                tracing::info!(
                    parameter = name,
                    "qos_overrides are not applied: input_depth and output_depth set the QoS"
                );
            }
            _ => self.frontend.set(name, v)?,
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
                params.set(&name, &v).map_err(|e| ConfigError::File {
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

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::Path;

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
        assert_eq!(p.frontend.tau_deg, 10.0);
        assert!(p.overlay);
        assert_eq!(p.frontend.model, PathBuf::from("m.yaml"));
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
        assert!(p.set("image_transport", &Value::from("jpeg")).is_err());
        // ROS 2's standard parameters load; a clock metapose cannot follow is refused.
        let e = p.set("use_sim_time", &Value::from(true)).unwrap_err();
        assert!(e.to_string().contains("/clock"), "{e}");
        p.set(
            "qos_overrides./camera/image_raw.subscription.depth",
            &Value::from(5),
        )
        .unwrap();
    }

    #[test]
    fn live_only_names_are_the_node_s_own() {
        let mut p = NodeParams::default();
        for (name, v) in [
            ("image_transport", Value::from("compressed")),
            ("input_depth", Value::from(3)),
            ("output_depth", Value::from(7)),
            ("frame_queue_depth", Value::from(4)),
            ("overlay", Value::from(true)),
            ("diagnostics_period_s", Value::from(2.0)),
            ("loopback_only", Value::from(true)),
            ("use_sim_time", Value::from(false)),
            ("camera_info_durability", Value::from("transient_local")),
        ] {
            assert!(crate::frontend::config::LIVE_ONLY.contains(&name), "{name}");
            p.set(name, &v).unwrap();
        }
        assert_eq!(crate::frontend::config::LIVE_ONLY.len(), 9);
        assert!(p.camera_info_transient_local);
        assert_eq!(p.frame_queue_depth, 4);
        assert!(p.set("frame_queue_depth", &Value::from(0)).is_err());
        assert!(p
            .set("camera_info_durability", &Value::from("latched"))
            .is_err());
        assert_eq!(p.frontend, FrontendConfig::default());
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
        assert_eq!(p.frontend.tau_deg, 10.0);
        assert_eq!(p.frontend.threads, 1);
        assert_eq!(p.frontend.thresholds.get("ape"), Some(&0.25));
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
