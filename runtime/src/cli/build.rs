//! `sahbvh build`.

use std::process::ExitCode;

/// Arguments of `sahbvh build`.
#[derive(clap::Args, Debug)]
pub struct Args {}

/// Runs `sahbvh build`.
pub fn run(_a: Args) -> Result<ExitCode, Box<dyn std::error::Error>> {
    Ok(ExitCode::SUCCESS)
}
