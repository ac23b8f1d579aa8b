//! The front-end flags `metapose replay` and `metapose eval` share: `--params-file` (a ROS 2
//! params file such as the node's `config/node.yaml`) and flags named after the node's
//! parameters, applied over it with the node's own checks. Defaults are those of
//! `config/node.yaml` ([`FrontendConfig::default`]).

use std::path::PathBuf;

use anyhow::Context;
use metapose::frontend::config::FrontendConfig;
use serde_yaml::Value;

/// Network and PnP flags, and the params file under every front-end flag.
#[derive(clap::Args, Debug)]
pub struct PipelineArgs {
    /// A ROS 2 params file (e.g. config/node.yaml) for the node `metapose`: run with the node's
    /// settings (its live-only ones ignored); the flags override it.
    #[arg(long)]
    params_file: Option<PathBuf>,
    /// Model card of the keypoint network (the node's `model`; default
    /// models/keypoints.yaml).
    #[arg(long)]
    model: Option<PathBuf>,
    /// onnxruntime intra-op threads (`threads`; default 2).
    #[arg(long)]
    threads: Option<usize>,
    /// Keypoints with confidence above this take part in PnP (`min_confidence`; default 0.3).
    #[arg(long)]
    min_confidence: Option<f64>,
    /// PnP RANSAC inlier threshold, px (`reprojection_px`; default 8).
    #[arg(long)]
    reprojection_px: Option<f64>,
    /// Weights of the keypoints in PnP: binary (1 each, the paper), confidence (s) or confidence^P (s^P)
    /// (`pnp_weights`; default confidence^4).
    #[arg(long)]
    pnp_weights: Option<String>,
    /// Run Meta Pose-Full: render at the pose, network on the render, mask consistency
    /// (`full`; needs a model with a mask output).
    #[arg(long)]
    full: bool,
}

/// One flag's value, set by the node's parameter name.
pub struct Override {
    /// The node's parameter name (`thresholds.<object>` for a threshold).
    pub name: String,
    /// The flag it came from, for the error message.
    pub flag: &'static str,
    /// The value.
    pub value: Value,
}

impl Override {
    /// `Some` when the flag was given.
    pub fn of<T: Into<Value>>(name: &str, flag: &'static str, v: Option<T>) -> Option<Self> {
        v.map(|v| Self {
            name: name.into(),
            flag,
            value: v.into(),
        })
    }

    /// A path flag.
    pub fn path(name: &str, flag: &'static str, v: &Option<PathBuf>) -> Option<Self> {
        Self::of(
            name,
            flag,
            v.as_ref().map(|p| p.to_string_lossy().into_owned()),
        )
    }
}

impl PipelineArgs {
    /// The params file (or the defaults), then these flags, then `more` (the command's own
    /// flags), each checked as the node checks its parameters.
    ///
    /// # Errors
    /// An unreadable params file, or a flag whose value the parameter does not accept.
    pub fn config(
        &self,
        more: impl IntoIterator<Item = Option<Override>>,
    ) -> anyhow::Result<FrontendConfig> {
        let mut config = match &self.params_file {
            Some(path) => FrontendConfig::from_params_file(path)?,
            None => FrontendConfig::default(),
        };
        let own = [
            Override::path("model", "--model", &self.model),
            Override::of("threads", "--threads", self.threads.map(|n| n as u64)),
            Override::of("min_confidence", "--min-confidence", self.min_confidence),
            Override::of("reprojection_px", "--reprojection-px", self.reprojection_px),
            Override::of("pnp_weights", "--pnp-weights", self.pnp_weights.clone()),
            Override::of("full", "--full", self.full.then_some(true)),
        ];
        for o in own.into_iter().chain(more).flatten() {
            config
                .set(&o.name, &o.value)
                .with_context(|| format!("flag {}", o.flag))?;
        }
        Ok(config)
    }
}
