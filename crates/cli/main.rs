//! The `hmmlfm` command line (skeleton: subcommands arrive with the CLI issue).

#![allow(clippy::print_stdout, clippy::print_stderr)]

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    match args.first().map(String::as_str) {
        Some("--version") | Some("-V") => {
            println!("hmmlfm {}", env!("CARGO_PKG_VERSION"));
        }
        _ => {
            eprintln!(
                "hmmlfm {}: the fit/segment/sample/score subcommands are not implemented yet",
                env!("CARGO_PKG_VERSION")
            );
            std::process::exit(2);
        }
    }
}
