//! One module per subcommand; each exposes `Args` (clap) and `run(args) -> anyhow::Result<()>`.

pub mod bag;
pub mod card;
pub mod config;
pub mod eval;
pub mod metrics;
pub mod node;
pub mod pnp;
pub mod replay;
pub mod synth;
pub mod train_detectors;
