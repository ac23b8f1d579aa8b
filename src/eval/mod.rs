//! Evaluation of failure detectors: the paper's reverse k-fold protocol, the report, the
//! analyses behind its plots and tables, and the plots (the metrics are [`crate::metrics`]).

pub mod accuracy;
pub mod analysis;
pub mod cache;
pub mod conformal;
pub mod folder;
pub mod plots;
pub mod protocol;
pub mod records;
pub mod repair;
pub mod report;
pub mod risk_gate;
pub mod runtime;
pub mod temporal;
pub mod translation;
