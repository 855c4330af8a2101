//! `qrm bench`: the flags checked, the benches of `qrm_probe` run with this
//! binary as their plant, controllers and echo sides, their reports printed.

use std::path::PathBuf;

use anyhow::{bail, Context, Result};
use qrm_plant::error::show_number;
use qrm_probe::child::PlantWait;
use qrm_probe::full_loop::{ClientWait, LoopRun};
use qrm_probe::jitter::{self, RATES_HZ};
use qrm_probe::loop_bench::LoopBench;
use qrm_probe::raw::{iox, socket};
use qrm_probe::report::Report;
use qrm_probe::throughput::ThroughputBench;
use serde_json::json;

use super::args::{
    BenchFloodArgs, BenchJitterArgs, BenchLoopArgs, BenchServeArgs, BenchThroughputArgs, WaitArg,
};
// The one place bench code uses the commands' shared printing helpers.
use qrm_view::table::{percentile_header, table};

/// The `qrm` the benches start: this one.
fn qrm_exe() -> Result<PathBuf> {
    Ok(std::env::current_exe()?)
}

fn check_duration_s(v: f64) -> Result<()> {
    anyhow::ensure!(
        v.is_finite() && v > 0.0 && v <= 3600.0,
        "--duration-s must be in (0, 3600]"
    );
    Ok(())
}

/// `qrm bench serve`: the echo side, in its own process.
pub fn serve(a: &BenchServeArgs) -> Result<()> {
    let poll = a.wait == "poll";
    let mut ready = |line: &str| println!("{line}");
    match a.kind.as_str() {
        "iox" => iox::serve(&a.name, &mut ready)?,
        "udp" => socket::serve_udp(poll, &mut ready)?,
        "unix" => socket::serve_unix(&a.name, poll, &mut ready)?,
        #[cfg(feature = "zenoh")]
        "zenoh" => super::bench_zenoh::serve(a, poll, &mut ready)?,
        other => bail!("`{other}` is not a transport: one of iox, udp, unix, zenoh"),
    }
    Ok(())
}

/// The loop `a` asks for.
fn loop_run(a: &BenchLoopArgs) -> Result<LoopRun> {
    Ok(LoopRun {
        qrm_exe: qrm_exe()?,
        duration_s: a.duration_s,
        lockstep: a.lockstep,
        rate_hz: a.rate_hz,
        plant_wait: match a.plant_wait {
            WaitArg::Sleep => PlantWait::Sleep,
            WaitArg::Spin => PlantWait::Spin,
            WaitArg::Hybrid => PlantWait::Hybrid,
        },
        wait: match a.wait.as_str() {
            "event" => ClientWait::Event,
            "hybrid" => ClientWait::Hybrid,
            _ => ClientWait::Poll,
        },
    })
}

/// `qrm bench loop`.
pub fn run_loop(a: &BenchLoopArgs) -> Result<()> {
    check_duration_s(a.duration_s)?;
    anyhow::ensure!(
        a.flood_hz.is_finite() && (0.0..=1e6).contains(&a.flood_hz),
        "--flood-hz = {} is not allowed: must be in [0, 1e6] Hz",
        show_number(a.flood_hz)
    );
    if a.via.is_some() {
        return via_zenoh(a);
    }
    let bench = LoopBench {
        run: loop_run(a)?,
        monitors: a.monitors,
        flood_hz: a.flood_hz,
        foxglove: a.foxglove,
    };
    let out = bench.run()?;
    if a.json {
        println!("{out}");
    } else {
        print_report(&bench.text(&out));
    }
    Ok(())
}

/// Prints `r`, its table laid out as every command's tables are.
fn print_report(r: &Report) {
    for line in &r.before {
        println!("{line}");
    }
    if let Some((title, rows)) = &r.table {
        let mut all = vec![percentile_header(title)];
        all.extend(rows.iter().cloned());
        print!("{}", table(&all));
    }
    for line in &r.after {
        println!("{line}");
    }
}

#[cfg(not(feature = "zenoh"))]
fn via_zenoh(_: &BenchLoopArgs) -> Result<()> {
    bail!("--via zenoh: this qrm was built without the `zenoh` feature; build it with `cargo build --release --features zenoh`")
}

/// `qrm bench loop --via zenoh`.
#[cfg(feature = "zenoh")]
fn via_zenoh(a: &BenchLoopArgs) -> Result<()> {
    let (out, report) = super::bench_zenoh::via(loop_run(a)?, a.rounds, a.pin_hosts)?;
    if a.json {
        println!("{out}");
    } else {
        print_report(&report);
    }
    Ok(())
}

/// `qrm bench flood`: requests on `params` at a fixed rate, never waiting
/// for an answer (a misbehaving client).
pub fn flood(a: &BenchFloodArgs) -> Result<()> {
    anyhow::ensure!(
        a.rate_hz.is_finite() && a.rate_hz > 0.0 && a.rate_hz <= 1e6,
        "--rate-hz must be in (0, 1e6]"
    );
    let c = qrm_probe::flood::flood(&a.instance, a.rate_hz, a.duration_s, a.dry)?;
    let report = json!({"sent": c.sent, "send_failed": c.send_failed, "rate_hz": a.rate_hz});
    println!("{report}");
    Ok(())
}

/// `qrm bench jitter`.
pub fn jitter(a: &BenchJitterArgs) -> Result<()> {
    anyhow::ensure!(
        (1..=600).contains(&a.rounds),
        "--rounds = {} is not allowed: must be in 1..=600",
        a.rounds
    );
    let mut all = Vec::new();
    for rate in RATES_HZ {
        let r = jitter::at_rate(rate, a.rounds);
        if !a.json {
            print_report(&r.text(a.rounds));
        }
        all.push(r);
    }
    if a.json {
        println!("{}", jitter::to_json(&all));
    }
    Ok(())
}

/// `qrm bench throughput`.
pub fn throughput(a: &BenchThroughputArgs) -> Result<()> {
    check_duration_s(a.duration_s)?;
    anyhow::ensure!(
        (1..=100).contains(&a.rounds),
        "--rounds must be in [1, 100]"
    );
    // Every flag before the first run: a bad one is told at once, not after
    // the rounds.
    let hz = a.python_realtime_hz;
    anyhow::ensure!(
        hz == 0.0 || (hz.is_finite() && (10.0..=100_000.0).contains(&hz)),
        "--python-realtime-hz = {} is not allowed: 0 (off) or in [10, 100000] Hz",
        show_number(hz)
    );
    let s = a.python_realtime_s;
    anyhow::ensure!(
        s.is_finite() && s > 0.0 && s <= 3600.0,
        "--python-realtime-s = {} is not allowed: must be in (0, 3600] s",
        show_number(s)
    );
    anyhow::ensure!(
        a.python.is_some() || hz == 0.0,
        "--python-realtime-hz needs --python PYTHON"
    );
    if let Some(path) = &a.fmu {
        // The FMU must bind by its names, as `qrm control fmu` without a map.
        let fmu = qrm_fmi_host::Fmu::open(path)
            .with_context(|| format!("--fmu {}: cannot use the FMU", path.display()))?;
        let map = qrm_fmi_host::control::MapFile::default();
        qrm_fmi_host::control::Binding::resolve(fmu.description(), &map).with_context(|| {
            format!(
                "--fmu {}: the FMU does not fit qrm control fmu without a map",
                path.display()
            )
        })?;
    }
    let t = ThroughputBench {
        qrm_exe: qrm_exe()?,
        duration_s: a.duration_s,
        rounds: a.rounds,
        python: a.python.clone(),
        pure_python: !a.no_pure_python,
        python_realtime: (hz > 0.0).then_some((hz, s)),
        fmu: a.fmu.clone(),
    }
    .run()?;
    if a.json {
        println!("{}", t.to_json());
    } else {
        print_report(&t.text());
    }
    Ok(())
}
