//! Evaluation of failure detectors: metrics (scikit-learn-exact), and later the paper's
//! reverse k-fold protocol, baselines and reports.

pub mod metrics;
pub mod protocol;
pub mod records;
pub mod report;
