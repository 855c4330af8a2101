//! `qrm`: the qrm-hil command line. A thin layer over the library crates.

mod cli;

use clap::Parser;

fn main() {
    // Like any Unix tool, end quietly when the reader of our output goes
    // away (`qrm monitor | head`), instead of panicking on a broken pipe.
    // SAFETY: restoring the default disposition of a signal is always sound.
    unsafe { libc::signal(libc::SIGPIPE, libc::SIG_DFL) };
    let args = cli::args::Cli::try_parse().unwrap_or_else(|e| {
        // An unknown subcommand: say which exist, as clap lists values for a flag.
        if e.kind() == clap::error::ErrorKind::InvalidSubcommand {
            let words: Vec<String> = std::env::args().skip(1).collect();
            if let Some(list) = cli::args::subcommands_of(&words) {
                let _ = e.print();
                eprintln!("  [possible values: {list}]");
                std::process::exit(2);
            }
        }
        e.exit()
    });
    if let Some(file) = &args.iox_config {
        // The processes this one starts (`qrm demo`, the benches) use the
        // same iceoryx2 configuration. Set before any thread exists.
        std::env::set_var(
            "QRM_IOX_CONFIG",
            std::path::absolute(file).unwrap_or(file.clone()),
        );
    }
    // Before any thread: Zenoh reads it when its first runtime starts.
    qrm_link::lean_zenoh_runtime();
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
