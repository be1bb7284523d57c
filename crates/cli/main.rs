//! The `hmmlfm` command line: `fit`, `segment`, `sample` and `score` on CSV and CMU AMC
//! trajectories, with JSON models (`docs/`). See `hmmlfm --help`.
//!
//! Two stages, as in ripgrep: clap derive structs (`app::args`) are turned into one
//! validated configuration per subcommand, which the subcommand's module runs. Only this
//! binary prints: results to stdout (or `-o FILE`), everything human-facing to stderr.

#![allow(clippy::print_stdout, clippy::print_stderr)]

mod app;
mod error;
mod output;

fn main() {
    std::process::exit(app::main());
}
