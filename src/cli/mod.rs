//! The commands of `qrm`: which function runs each. Dispatch only: what the
//! commands share is in `shared`, a leaf they use.

// clap prints these doc comments verbatim as --help, so units stay `[s]`
// there instead of rustdoc's escaped `\[s\]`.
#[allow(rustdoc::broken_intra_doc_links, rustdoc::invalid_html_tags)]
pub mod args;
mod bench;
#[cfg(feature = "zenoh")]
mod bench_zenoh;
mod clients;
mod demo;
mod equilibrium;
mod export;
mod fmu;
mod fmu_host;
mod latency;
mod link;
mod lockstep_run;
mod monitor;
mod plant;
mod replay;
mod report;
mod shared;
mod simulate;
mod study;
mod tune;

use anyhow::Result;

use args::{BenchCommand, Cli, Command, FmuCommand, StudyCommand};

/// Runs one command; returns the process exit status.
pub fn run(cli: Cli) -> Result<i32> {
    qrm_protocol::ports::use_iox_config(cli.iox_config.as_deref())?;
    match cli.command {
        Command::Equilibrium(a) => equilibrium::run(&a).map(|_| 0),
        Command::Simulate(a) => simulate::run(&a),
        Command::Report(a) => report::run(&a),
        Command::Study(StudyCommand::Latency(a)) => latency::run(&a).map(|_| 0),
        Command::Study(s) => {
            let (kind, a) = s.parametric().expect("the latency study is matched above");
            study::run(kind, a).map(|_| 0)
        }
        Command::Plant(a) => plant::run(&a),
        Command::Control(a) => clients::control(&a),
        Command::Rig(a) => clients::rig(&a),
        Command::Estop(a) => clients::estop(&a),
        Command::Demo(a) => demo::run(&a).map(|_| 0),
        Command::Replay(a) => replay::run(&a),
        Command::Export(a) => export::run(&a).map(|_| 0),
        Command::Monitor(a) => monitor::run(&a).map(|_| 0),
        Command::Link(a) => link::run(&a),
        Command::Set(a) => tune::set(&a),
        Command::Get(a) => tune::get(&a),
        Command::Bench(BenchCommand::Loop(a)) => bench::run_loop(&a).map(|_| 0),
        Command::Bench(BenchCommand::Serve(a)) => bench::serve(&a).map(|_| 0),
        Command::Bench(BenchCommand::Flood(a)) => bench::flood(&a).map(|_| 0),
        Command::Bench(BenchCommand::Viewer(a)) => monitor::viewer(&a).map(|_| 0),
        Command::Bench(BenchCommand::Jitter(a)) => bench::jitter(&a).map(|_| 0),
        Command::Bench(BenchCommand::Throughput(a)) => bench::throughput(&a).map(|_| 0),
        Command::Fmu(FmuCommand::Export(a)) => fmu::export(&a).map(|_| 0),
    }
}
