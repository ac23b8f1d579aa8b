//! The `metapose` command line: parses arguments, calls the library, prints, and maps every
//! error to an exit code in one place.

use std::process::ExitCode;

use clap::{Parser, Subcommand};

mod cmd;

#[derive(Parser)]
#[command(
    name = "metapose",
    version,
    about = "Flags 6D pose-estimation failures from keypoint self-consistency"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Robust PnP over JSON lines (stdin → stdout).
    Pnp(cmd::pnp::Args),
    /// AUROC and AUPRC of `label,score` CSV on stdin (as scikit-learn computes them).
    Metrics(cmd::metrics::Args),
    /// Run the pipeline over a BOP dataset and the paper's protocol; write the report.
    Eval(Box<cmd::eval::Args>),
    /// Train the failure detectors from evaluation records (config/detectors/<object>.yaml).
    TrainDetectors(cmd::train_detectors::Args),
    /// Render a BOP-format testbed of occluded tabletop scenes.
    Synth(cmd::synth::Args),
    /// Bags: convert a BOP dataset to MCAP; play and record over DDS.
    Bag(cmd::bag::Args),
    /// Replay an MCAP bag through the pipeline; results bag and report.
    Replay(Box<cmd::replay::Args>),
    /// The live ROS 2 node (`--ros-args --params-file config/node.yaml …`).
    Node(cmd::node::Args),
    /// Your own keypoint network: write its model card from the ONNX graph, or check a card.
    Card(cmd::card::Args),
}

/// Log filter unless `RUST_LOG` says otherwise: ours at info; the DDS stack's own chatter
/// (discovery, locators, shutdown) only when asked for.
const DEFAULT_LOG: &str = "info,rustdds=off,ros2_client=error";

fn main() -> ExitCode {
    use tracing_subscriber::layer::SubscriberExt;
    use tracing_subscriber::util::SubscriberInitExt;
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new(DEFAULT_LOG));
    let registry = tracing_subscriber::registry()
        .with(filter)
        .with(tracing_subscriber::fmt::layer().with_writer(std::io::stderr));
    // A running node also puts metapose's own lines on /rosout.
    #[cfg(feature = "ros2")]
    let registry = registry.with(metapose::live::rosout::RosoutLayer);
    registry.init();
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Pnp(args) => cmd::pnp::run(args),
        Command::Metrics(args) => cmd::metrics::run(args),
        Command::Eval(args) => cmd::eval::run(*args),
        Command::TrainDetectors(args) => cmd::train_detectors::run(args),
        Command::Synth(args) => cmd::synth::run(args),
        Command::Bag(args) => cmd::bag::run(args),
        Command::Replay(args) => cmd::replay::run(*args),
        Command::Node(args) => cmd::node::run(args),
        Command::Card(args) => cmd::card::run(args),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("metapose: error: {}", error_chain(&e));
            ExitCode::FAILURE
        }
    }
}

/// The error and its causes joined by ": ", leaving out a cause that the text before it already
/// ends with (our errors name the file and repeat the I/O error in their own message).
fn error_chain(e: &anyhow::Error) -> String {
    let mut text = String::new();
    for cause in e.chain() {
        let c = cause.to_string();
        if text.is_empty() {
            text = c;
        } else if !text.ends_with(&c) {
            text.push_str(": ");
            text.push_str(&c);
        }
    }
    text
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_cause_already_in_the_message_is_not_repeated() {
        let io = std::io::Error::new(std::io::ErrorKind::NotFound, "no such file");
        let e = anyhow::Error::new(metapose::eval::records::RecordsError::Io {
            path: "r.jsonl".into(),
            source: io,
        })
        .context("--records");
        assert_eq!(error_chain(&e), "--records: r.jsonl: no such file");
        let e = anyhow::anyhow!("inner").context("outer");
        assert_eq!(error_chain(&e), "outer: inner");
    }
}
