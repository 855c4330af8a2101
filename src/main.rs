//! `qrm`: the qrm-hil command line. A thin layer over the library crates.

mod cli;

use clap::Parser;

fn main() {
    let args = cli::args::Cli::parse();
    match cli::run(args) {
        Ok(code) => std::process::exit(code),
        Err(e) => {
            eprintln!("qrm: error: {}", error_chain(&e));
            std::process::exit(2);
        }
    }
}

/// The error and its causes on one line, each cause once: the library errors
/// already quote their source in their own message.
fn error_chain(e: &anyhow::Error) -> String {
    let mut out = String::new();
    for cause in e.chain() {
        let text = cause.to_string();
        if !out.contains(&text) {
            if !out.is_empty() {
                out.push_str(": ");
            }
            out.push_str(&text);
        }
    }
    out
}
