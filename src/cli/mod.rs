//! The commands of `qrm`.

// clap prints these doc comments verbatim as --help, so units stay `[s]`
// there instead of rustdoc's escaped `\[s\]`.
#[allow(rustdoc::broken_intra_doc_links, rustdoc::invalid_html_tags)]
pub mod args;
mod bench;
#[cfg(feature = "zenoh")]
mod bench_zenoh;
mod channels;
mod clients;
mod demo;
mod equilibrium;
mod foxglove;
mod latency;
pub mod link;
mod lockstep_run;
mod mcap_export;
mod monitor;
mod output;
mod plant;
mod plot;
mod report;
mod simulate;
mod study;
mod tune;

use std::path::Path;

use anyhow::{Context, Result};
use qrm_plant::Params;

use args::{Cli, Command, RoverArg, StudyCommand};

/// Runs one command; returns the process exit status.
pub fn run(cli: Cli) -> Result<i32> {
    qrm_bridge::ports::use_iox_config(cli.iox_config.as_deref())?;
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
        Command::Replay(a) => replay(&a),
        Command::Export(a) => export(&a).map(|_| 0),
        Command::Monitor(a) => monitor::run(&a).map(|_| 0),
        Command::Link(a) => link::run(&a),
        Command::Set(a) => tune::set(&a),
        Command::Get(a) => tune::get(&a),
        Command::Bench(args::BenchCommand::Loop(a)) => bench::run_loop(&a).map(|_| 0),
        Command::Bench(args::BenchCommand::Serve(a)) => bench::serve(&a).map(|_| 0),
        Command::Bench(args::BenchCommand::Flood(a)) => bench::flood(&a).map(|_| 0),
        Command::Bench(args::BenchCommand::Viewer(a)) => foxglove::viewer(&a).map(|_| 0),
        Command::Bench(args::BenchCommand::Jitter(a)) => bench::jitter(&a).map(|_| 0),
        Command::Bench(args::BenchCommand::Throughput(a)) => bench::throughput(&a).map(|_| 0),
    }
}

/// The rover parameters: the file given, or the paper's Table 1.
/// The longest wait a flag may ask for (one day) \[s\]: longer ones are
/// refused by name, not left to overflow a `Duration`.
pub const MAX_WAIT_S: f64 = 86_400.0;

/// Checks a wait given in seconds by flag `flag`: finite, in
/// \[0, MAX_WAIT_S\] (`zero_ok`) or (0, MAX_WAIT_S\].
pub fn check_wait_s(flag: &str, v: f64, zero_ok: bool) -> Result<()> {
    let above_zero = if zero_ok { v >= 0.0 } else { v > 0.0 };
    anyhow::ensure!(
        v.is_finite() && above_zero && v <= MAX_WAIT_S,
        "{flag} = {} is not allowed: must be in {}0, {MAX_WAIT_S}] s",
        qrm_plant::error::show_number(v),
        if zero_ok { "[" } else { "(" }
    );
    Ok(())
}

pub fn load_rover(arg: &RoverArg) -> Result<(Params, String)> {
    match &arg.rover {
        Some(path) => Ok((
            Params::load(path).context("cannot use the rover file")?,
            path.display().to_string(),
        )),
        None => Ok((Params::TABLE1, "Table 1 (built in)".to_string())),
    }
}

/// Writes `bytes` to `path` through a temporary file and a rename, so a
/// reader never sees half a file.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    qrm_bridge::run_folder::write_atomic(path, bytes)
        .with_context(|| format!("cannot write {}", path.display()))
}

fn export(a: &args::ExportArgs) -> Result<()> {
    if let Some(file) = &a.mcap {
        let r = mcap_export::export_mcap(&a.dir, file)
            .with_context(|| format!("cannot export {} as MCAP", a.dir.display()))?;
        if a.json {
            println!("{}", serde_json::to_string_pretty(&r)?);
        } else {
            println!(
                "qrm export {}: {} steps into {} ({}; attached: {})",
                a.dir.display(),
                r.steps,
                r.file.display(),
                r.messages
                    .iter()
                    .map(|(t, n)| format!("{t} {n}"))
                    .collect::<Vec<_>>()
                    .join(", "),
                r.attachments.join(", ")
            );
        }
        return Ok(());
    }
    let r = qrm_bridge::export::export_run(&a.dir, a.force).context("cannot export")?;
    if a.json {
        println!("{}", serde_json::to_string_pretty(&r)?);
        return Ok(());
    }
    println!(
        "qrm export {}: {} of {} planned steps into trajectory.csv and commands.csv ({})",
        a.dir.display(),
        r.rows,
        r.steps_planned,
        if r.closed {
            "the run ended normally"
        } else {
            "the plant did not close its log: killed, or still running"
        }
    );
    for (name, h) in &r.histograms {
        if h.count > 0 {
            println!(
                "  {name}: count {}, p50 {}, p99 {}, max {}",
                h.count, h.p50, h.p99, h.max
            );
        }
    }
    if let Some(ride) = &r.ride {
        print!("\nRide metrics\n{}", output::ride_table(ride));
    }
    Ok(())
}

fn replay(a: &args::ReplayArgs) -> Result<i32> {
    let r = qrm_bridge::replay::replay(&a.dir, !a.ignore_digests).context("cannot replay")?;
    if a.json {
        println!("{}", serde_json::to_string_pretty(&r)?);
    } else if !r.problems.is_empty() {
        println!(
            "qrm replay {}: NOT REPLAYED: the folder is not what the plant wrote:",
            a.dir.display()
        );
        for p in &r.problems {
            println!("  {p}");
        }
    } else if r.identical {
        println!(
            "qrm replay {}: {} steps replayed, every row identical to trajectory.csv",
            a.dir.display(),
            r.steps
        );
    } else {
        println!(
            "qrm replay {}: {} steps replayed of {} recorded rows: DIFFERENT",
            a.dir.display(),
            r.steps,
            r.recorded_rows
        );
        if let Some(d) = &r.first_difference {
            println!("first differing step {}:", d.step);
            for c in &d.columns {
                println!("  {c}");
            }
        }
    }
    Ok(if r.identical { 0 } else { 1 })
}
