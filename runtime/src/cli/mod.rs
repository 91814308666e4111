//! Subcommands of the `sahbvh` tool, one file each.

pub mod build;
pub mod tune;

use clap::{Parser, Subcommand};
use std::process::ExitCode;

/// sahbvh: SAH BVH builder for fully dynamic triangle scenes (GPU via wgpu, CPU via rayon).
#[derive(Parser, Debug)]
#[command(name = "sahbvh", version, about)]
pub struct Cli {
    /// The subcommand.
    #[command(subcommand)]
    pub command: Command,
}

/// Every subcommand.
#[derive(Subcommand, Debug)]
pub enum Command {
    /// Build the BVH of a scene and print its figures.
    Build(build::Args),
    /// Build every combination of parameters on a scene, rank them, print the winning --config.
    Tune(tune::Args),
}

/// Runs a parsed command line.
pub fn run(cli: Cli) -> Result<ExitCode, Box<dyn std::error::Error>> {
    match cli.command {
        Command::Build(a) => build::run(a),
        Command::Tune(a) => tune::run(a),
    }
}
