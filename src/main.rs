use std::process::ExitCode;

use clap::Parser;
use inertial_odometry::cli::{Cli, CliError, run};
use inertial_odometry::ros_args::RosArgs;

fn main() -> ExitCode {
    let args: Vec<String> = std::env::args().collect();
    // `--ros-args ...` sections are ROS's, as a launch file passes them; clap parses the rest.
    let result = RosArgs::split(&args[1..])
        .map_err(CliError::from)
        .and_then(|(own, ros)| {
            let cli = Cli::parse_from(args[..1].iter().chain(&own));
            run(&cli, &ros)
        });
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::FAILURE
        }
    }
}
