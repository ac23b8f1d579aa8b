//! Parameters that change while the node runs, through ROS 2's parameter services
//! (`ros2 param set /metapose thresholds.ape 0.3`): `thresholds.<object>`, `tau_deg`,
//! `gate_policy` and `reestimate_cooldown_s`. Each is declared with the value in force at
//! start (a threshold: the detector's t* at τ, or its `thresholds` entry), checked by the same
//! rules as a params file, and takes effect from the next frame; ros2-client publishes each
//! change on `/parameter_events`. Every other parameter is fixed for the node's life.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};

use ros2_client::{NodeOptions, ParameterValue};
use serde_yaml::Value;

use crate::frontend::config::FrontendConfig;
use crate::frontend::convert::GatePolicy;
use crate::pipeline::Pipeline;

/// A change of a live parameter, as the node applies it.
#[derive(Debug, Clone, PartialEq)]
pub enum Change {
    /// `tau_deg`: detectors for this τ from the next frame.
    Tau(f64),
    /// `thresholds.<object>`: the object's decision threshold.
    Threshold(String, f64),
    /// `gate_policy`.
    Gate(GatePolicy),
    /// `reestimate_cooldown_s`.
    Cooldown(f64),
}

/// What a live change is checked against.
#[derive(Debug, Clone)]
pub struct LiveRules {
    config: FrontendConfig,
    taus: Vec<f64>,
    objects: Vec<String>,
}

fn to_yaml(v: &ParameterValue) -> Result<Value, String> {
    Ok(match v {
        ParameterValue::Boolean(b) => Value::from(*b),
        ParameterValue::Integer(i) => Value::from(*i),
        ParameterValue::Double(d) => Value::from(*d),
        ParameterValue::String(s) => Value::from(s.as_str()),
        other => return Err(format!("unsupported value {other:?}")),
    })
}

impl LiveRules {
    /// The rules for a node started with `config` and `pipeline` (its detectors' τ and objects).
    pub fn new(config: &FrontendConfig, pipeline: &Pipeline) -> Self {
        Self::with(
            config,
            pipeline.detector_taus(),
            pipeline.detector_objects(),
        )
    }

    /// The rules for `config`, detectors trained for `taus` (degrees) and for `objects`.
    pub fn with(config: &FrontendConfig, taus: Vec<f64>, objects: Vec<String>) -> Self {
        Self {
            config: config.clone(),
            taus,
            objects,
        }
    }

    /// The live parameters with their values at start.
    pub fn declared(&self, pipeline: &Pipeline) -> Vec<(String, ParameterValue)> {
        let c = &self.config;
        let mut out = vec![
            ("tau_deg".to_string(), ParameterValue::Double(c.tau_deg)),
            (
                "gate_policy".to_string(),
                ParameterValue::String(
                    match c.gate_policy {
                        GatePolicy::AcceptedOnly => "accepted_only",
                        GatePolicy::AllowNoDetector => "allow_no_detector",
                    }
                    .into(),
                ),
            ),
            (
                "reestimate_cooldown_s".to_string(),
                ParameterValue::Double(c.reestimate_cooldown_s),
            ),
        ];
        for object in &self.objects {
            if let Some(t) = pipeline.threshold_in_force(object) {
                out.push((format!("thresholds.{object}"), ParameterValue::Double(t)));
            }
        }
        out
    }

    /// Checks a change of `name` to `value` with the params file's rules; τ must be one the
    /// detectors are trained for, and a threshold must name an object with a detector.
    ///
    /// # Errors
    /// Why the change is refused (the parameter service's reason).
    pub fn check(&self, name: &str, value: &ParameterValue) -> Result<Change, String> {
        let v = to_yaml(value)?;
        let mut scratch = self.config.clone();
        scratch.set(name, &v).map_err(|e| e.to_string())?;
        match name {
            "tau_deg" => {
                if scratch.gate_risk > 0.0 && scratch.tau_deg != self.config.tau_deg {
                    return Err("tau_deg cannot change while gate_risk is set (the risk gate's thresholds are for the τ at start)".into());
                }
                if !self.taus.contains(&scratch.tau_deg) {
                    return Err(format!(
                        "no detector for tau_deg {} (the detectors have {:?})",
                        scratch.tau_deg, self.taus
                    ));
                }
                Ok(Change::Tau(scratch.tau_deg))
            }
            "gate_policy" => Ok(Change::Gate(scratch.gate_policy)),
            "reestimate_cooldown_s" => Ok(Change::Cooldown(scratch.reestimate_cooldown_s)),
            _ => match name.strip_prefix("thresholds.") {
                Some(object) if self.objects.iter().any(|o| o == object) => Ok(Change::Threshold(
                    object.to_string(),
                    scratch.thresholds[object],
                )),
                Some(object) => Err(format!("no detector for object {object:?}")),
                None => Err(format!("{name} cannot change while the node runs")),
            },
        }
    }

    /// Node options offering the parameter services with the live parameters declared. An
    /// accepted change of the pipeline or the verdicts joins `worker` (which applies it before
    /// its next frame) before the service answers; a cooldown change goes to `output`. The
    /// values at start change nothing, and nothing changes until the returned flag is set.
    pub fn node_options(
        self,
        declared: Vec<(String, ParameterValue)>,
        worker: Arc<Mutex<Vec<Change>>>,
        output: tokio::sync::mpsc::UnboundedSender<Change>,
    ) -> (NodeOptions, Arc<AtomicBool>) {
        let armed = Arc::new(AtomicBool::new(false));
        let rules = Arc::new(self);
        let mut options = NodeOptions::new()
            .enable_rosout(true)
            .start_parameter_services(true);
        for (name, value) in declared {
            options = options.declare_parameter(&name, value);
        }
        let check = rules.clone();
        let (checking, on) = (armed.clone(), armed.clone());
        // The store checks the declared values at start too: they are the node's own.
        let options = options
            .parameter_validator(Box::new(move |name, value| {
                if !checking.load(Ordering::SeqCst) {
                    return Ok(());
                }
                check.check(name, value).map(|_| ())
            }))
            .parameter_set_action(Box::new(move |name, value| {
                // The store runs the action for the declared values at start: nothing changes.
                if on.load(Ordering::SeqCst) {
                    let change = rules.check(name, value)?;
                    tracing::info!(parameter = name, value = ?value, "parameter changed");
                    match change {
                        Change::Cooldown(_) => {
                            let _ = output.send(change);
                        }
                        other => worker
                            .lock()
                            .map_err(|_| "the worker has stopped".to_string())?
                            .push(other),
                    }
                }
                Ok(())
            }));
        (options, armed)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rules() -> LiveRules {
        LiveRules::with(
            &FrontendConfig::default(),
            vec![5.0, 10.0],
            vec!["ape".into()],
        )
    }

    #[test]
    fn live_changes_are_checked_like_a_params_file() {
        let r = rules();
        assert_eq!(
            r.check("thresholds.ape", &ParameterValue::Double(0.25)),
            Ok(Change::Threshold("ape".into(), 0.25))
        );
        assert!(r
            .check("thresholds.ape", &ParameterValue::Double(1.5))
            .unwrap_err()
            .contains("thresholds.ape"));
        assert!(r
            .check("thresholds.cat", &ParameterValue::Double(0.5))
            .unwrap_err()
            .contains("no detector"));
        assert_eq!(
            r.check("tau_deg", &ParameterValue::Double(10.0)),
            Ok(Change::Tau(10.0))
        );
        assert!(r
            .check("tau_deg", &ParameterValue::Double(7.0))
            .unwrap_err()
            .contains("no detector for tau_deg 7"));
        assert_eq!(
            r.check(
                "gate_policy",
                &ParameterValue::String("allow_no_detector".into())
            ),
            Ok(Change::Gate(GatePolicy::AllowNoDetector))
        );
        assert_eq!(
            r.check("reestimate_cooldown_s", &ParameterValue::Integer(3)),
            Ok(Change::Cooldown(3.0))
        );
        assert!(r
            .check("slop_ms", &ParameterValue::Double(3.0))
            .unwrap_err()
            .contains("cannot change while the node runs"));
        assert!(r
            .check("tua_deg", &ParameterValue::Double(3.0))
            .unwrap_err()
            .contains("unknown parameter"));
    }

    #[test]
    fn tau_is_fixed_under_the_risk_gate() {
        let c = FrontendConfig {
            gate_risk: 0.1,
            ..Default::default()
        };
        let r = LiveRules::with(&c, vec![5.0, 10.0], vec![]);
        assert!(r
            .check("tau_deg", &ParameterValue::Double(10.0))
            .unwrap_err()
            .contains("gate_risk"));
        assert_eq!(
            r.check("tau_deg", &ParameterValue::Double(5.0)),
            Ok(Change::Tau(5.0))
        );
    }
}
