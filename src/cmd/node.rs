//! `metapose node`: the live ROS 2 node (arguments the ROS way, after `--ros-args`).

use metapose::node::{run as run_node, NodeSetup};

/// Arguments of `metapose node`: ROS arguments only.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// `--ros-args --params-file FILE -p name:=value -r from:=to -r __ns:=/ns -r __node:=name`.
    #[arg(trailing_var_arg = true, allow_hyphen_values = true)]
    ros_args: Vec<String>,
}

/// Runs the node until SIGINT/SIGTERM and prints its summary as JSON.
pub fn run(args: Args) -> anyhow::Result<()> {
    let setup = NodeSetup::from_args(&args.ros_args)?;
    let summary = run_node(setup)?;
    println!("{}", serde_json::to_string(&summary)?);
    Ok(())
}
