use std::process::ExitCode;

use clap::Parser;
use inertial_odometry::cli::{Cli, CliError, run};
use inertial_odometry::ros_args::RosArgs;

fn main() -> ExitCode {
    let args: Vec<String> = std::env::args().collect();
    // `--ros-args ...` sections are ROS's, as a launch file passes them; clap parses the rest.
    let (own, ros) = match RosArgs::split(&args[1..]) {
        Ok(split) => split,
        Err(e) => {
            eprintln!("error: {e}");
            return ExitCode::FAILURE;
        }
    };
    let cli = Cli::parse_from(args[..1].iter().chain(&own));
    match run(&cli, &ros) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            match e {
                // As a shell reports a process ended by SIGINT.
                CliError::Interrupted | CliError::TrainStopped(_) => ExitCode::from(130),
                _ => ExitCode::FAILURE,
            }
        }
    }
}
