//! `qrm`: the qrm-hil command line. A thin layer over the library crates.

mod cli;

use clap::Parser;

fn main() {
    let args = cli::args::Cli::parse();
    if let Err(e) = cli::run(args) {
        eprintln!("qrm: error: {e:#}");
        std::process::exit(2);
    }
}
