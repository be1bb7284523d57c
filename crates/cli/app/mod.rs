//! The binary: parse the command line, run one subcommand, map its error to an exit code.

#![allow(clippy::print_stdout, clippy::print_stderr)]

mod args;
mod classify;
mod common;
mod covariance;
mod fit;
mod plot;
mod predict;
mod progress;
mod sample;
mod score;
mod segment;
mod select;

use std::panic::AssertUnwindSafe;

use crate::error::CliError;
use clap::Parser;

use args::{Cli, Command};

/// Runs the command line and returns the process exit code (0 success, 2 usage or input
/// error, 1 internal failure). Clap exits by itself on `--help` (0) and usage errors (2).
pub fn main() -> i32 {
    let cli = Cli::parse();
    match std::panic::catch_unwind(AssertUnwindSafe(|| run(cli.command))) {
        Ok(Ok(())) => 0,
        Ok(Err(e)) => {
            eprintln!("hmmlfm: error: {e}");
            e.exit_code()
        }
        Err(_) => {
            eprintln!("hmmlfm: internal error (a bug: please report it with the command line)");
            1
        }
    }
}

fn run(command: Command) -> Result<(), CliError> {
    match command {
        Command::Fit(a) => fit::run(fit::Config::new(a)?),
        Command::Segment(a) => segment::run(segment::Config::new(a)?),
        Command::Sample(a) => sample::run(sample::Config::new(a)?),
        Command::Score(a) => score::run(score::Config::new(a)?),
        Command::Predict(a) => predict::run(predict::Config::new(a)?),
        Command::Covariance(a) => covariance::run(a),
        Command::Classify(a) => classify::run(classify::Config::new(a)?),
        Command::Select(a) => select::run(select::Config::new(a)?),
        Command::Plot(a) => plot::run(a),
        Command::Completions(a) => {
            let mut cmd = <args::Cli as clap::CommandFactory>::command();
            let mut out = Vec::new();
            clap_complete::generate(a.shell, &mut cmd, "hmmlfm", &mut out);
            crate::output::Output::Stdout.write(&out)
        }
        Command::Man => {
            let cmd = <args::Cli as clap::CommandFactory>::command();
            let mut out = Vec::new();
            clap_mangen::Man::new(cmd)
                .render(&mut out)
                .map_err(|e| CliError::internal(format!("cannot render the manual page: {e}")))?;
            crate::output::Output::Stdout.write(&out)
        }
    }
}
