//! `run`: the ROS 2 node.

use std::path::PathBuf;

use clap::Args;

use super::{CliError, Engine, on_interrupt, resolve_params};
use crate::node::environment::Environment;
use crate::node::{self, NodeError};
use crate::ros_args::RosArgs;

#[derive(Debug, Args)]
pub struct RunArgs {
    /// ROS 2 parameter file, read before any `--ros-args --params-file`.
    #[arg(long)]
    pub params: Option<PathBuf>,
    /// Velocity source (default: the parameter `method`).
    #[arg(long)]
    pub method: Option<String>,
    #[command(flatten)]
    pub engine: Engine,
}

/// Our log lines at `--log-level` (ROS's names), the libraries' at warn; `RUST_LOG` overrides.
fn init_logging(level: Option<&str>) -> Result<(), CliError> {
    let level = match level.unwrap_or("info").to_ascii_lowercase().as_str() {
        "debug" => "debug",
        "info" => "info",
        "warn" => "warn",
        "error" | "fatal" => "error",
        other => {
            return Err(CliError::Usage(format!(
                "--log-level {other}: use debug, info, warn, error or fatal"
            )));
        }
    };
    // RustDDS warns about every interface it may not use, and its UDP listener errors about
    // multicast groups it never joined on loopback-only runs.
    let filters = format!(
        "warn,rustdds=error,rustdds::network::udp_listener=off,\
         ros2_client::distributions=error,inertial_odometry={level}"
    );
    let _ = env_logger::Builder::new()
        .parse_filters(&filters)
        .parse_env("RUST_LOG")
        .try_init();
    Ok(())
}

pub fn run_node(args: &RunArgs, ros: &RosArgs) -> Result<(), CliError> {
    init_logging(ros.log_level.as_deref())?;
    let env = Environment::from_env(ros.enclave.as_deref()).map_err(NodeError::from)?;
    let mut params = resolve_params(args.params.as_ref(), ros)?;
    args.engine.apply(&mut params.inference)?;
    if let Some(m) = &args.method {
        params.method = m.parse()?;
    }
    let (stop, stopped) = smol::channel::bounded(1);
    // The first SIGINT/SIGTERM stops the node cleanly.
    on_interrupt(move || {
        let _ = stop.try_send(());
    })?;
    node::run(&params, ros, env, stopped)?;
    Ok(())
}
