//! Per-object cooldown of re-estimation requests, by image stamp: a persistent failure asks for
//! re-estimation once per period instead of once per frame. Stamps (not wall time) decide, so a
//! bag replayed at any rate, live or through `metapose replay`, asks for the same requests.

use std::collections::HashMap;

use crate::ros::msgs::metapose_msgs::ReestimationRequest;

/// Last request stamp per object.
#[derive(Debug, Clone, Default)]
pub struct Cooldown {
    period_ns: u64,
    last: HashMap<String, u64>,
}

impl Cooldown {
    /// At most one request per object per `period_s` seconds of stamp (0: no limit).
    pub fn new(period_s: f64) -> Self {
        Self {
            period_ns: (period_s.max(0.0) * 1e9) as u64,
            last: HashMap::new(),
        }
    }

    /// Changes the period (from the next request on), s.
    pub fn set_period_s(&mut self, period_s: f64) {
        self.period_ns = (period_s.max(0.0) * 1e9) as u64;
    }

    /// Whether a request for `object` at `stamp_ns` may go out (and if so, records it). A stamp
    /// earlier than the last one (a bag restarted, a clock reset) starts the object afresh.
    pub fn allow(&mut self, object: &str, stamp_ns: u64) -> bool {
        match self.last.get(object) {
            Some(&t) if stamp_ns >= t && stamp_ns - t < self.period_ns => false,
            _ => {
                self.last.insert(object.to_string(), stamp_ns);
                true
            }
        }
    }

    /// Keeps the requests of one frame (stamp from their header) that may go out; the object is
    /// the class name, or `#<BOP id>` when the class is unknown.
    pub fn filter(
        &mut self,
        requests: Vec<ReestimationRequest>,
    ) -> (Vec<ReestimationRequest>, u64) {
        let before = requests.len() as u64;
        let kept: Vec<_> = requests
            .into_iter()
            .filter(|r| {
                let key = if r.class_id.is_empty() {
                    format!("#{}", r.object_id)
                } else {
                    r.class_id.clone()
                };
                self.allow(&key, r.header.stamp.to_nanos())
            })
            .collect();
        let held = before - kept.len() as u64;
        (kept, held)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn one_request_per_object_per_period() {
        let mut c = Cooldown::new(1.0);
        assert!(c.allow("ape", 0));
        assert!(!c.allow("ape", 500_000_000));
        assert!(c.allow("cat", 500_000_000));
        assert!(c.allow("ape", 1_000_000_000));
        assert!(!c.allow("ape", 1_999_999_999));
        assert!(c.allow("ape", 10), "an earlier stamp restarts the object");
        let mut none = Cooldown::new(0.0);
        assert!(none.allow("ape", 5) && none.allow("ape", 5));
    }
}
