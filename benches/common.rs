//! Shared by the benchmark targets: the machine line and percentile rows.
#![allow(dead_code)] // each bench target uses part of it

use hdrhistogram::Histogram;

/// CPU model, cores and kernel.
pub fn machine() -> String {
    let cpu = std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|t| {
            t.lines()
                .find(|l| l.starts_with("model name"))
                .map(|l| l.split(':').nth(1).unwrap_or("").trim().to_string())
        })
        .unwrap_or_else(|| "unknown cpu".into());
    let kernel = std::fs::read_to_string("/proc/sys/kernel/osrelease").unwrap_or_default();
    let cores = std::thread::available_parallelism()
        .map(|n| n.get())
        .unwrap_or(0);
    format!("{cpu}, {cores} cores, Linux {}", kernel.trim())
}

/// A fresh histogram, 1 ns to 1 h, 3 significant figures.
pub fn histogram() -> Histogram<u64> {
    Histogram::new_with_bounds(1, 3_600_000_000_000, 3).expect("static bounds")
}

/// One printed row: name, count and p50/p90/p99/p99.9/p99.99/max in us.
pub fn row(name: &str, h: &Histogram<u64>) -> String {
    let us = |q: f64| h.value_at_quantile(q) as f64 / 1000.0;
    format!(
        "{name:<34} {:>9} {:>9.3} {:>9.3} {:>9.3} {:>9.3} {:>9.3} {:>10.3}",
        h.len(),
        us(0.5),
        us(0.9),
        us(0.99),
        us(0.999),
        us(0.9999),
        h.max() as f64 / 1000.0
    )
}

/// The header of [`row`].
pub fn header() -> String {
    format!(
        "{:<34} {:>9} {:>9} {:>9} {:>9} {:>9} {:>9} {:>10}",
        "[us]", "count", "p50", "p90", "p99", "p99.9", "p99.99", "max"
    )
}

/// Seconds from `QRM_BENCH_SECONDS`, or `default`.
pub fn seconds(default: f64) -> f64 {
    std::env::var("QRM_BENCH_SECONDS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

/// A flight log for `steps` steps in a fresh temp folder (removed by [`remove_log`]).
pub fn flight_log(
    name: &str,
    mode: qrm_bridge::step_loop::Mode,
    dt_ns: u64,
    steps: u64,
) -> qrm_bridge::flight_log::FlightLog {
    use qrm_bridge::flight_log::{FlightLog, LogHeader, RunIdentity};
    let dir = log_dir(name);
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("bench folder");
    let sc = qrm_plant::Scenario::load(std::path::Path::new("config/scenarios/demo.toml"))
        .expect("demo scenario");
    let run = RunIdentity {
        instance: name.into(),
        mode,
        dt_ns,
        ..RunIdentity::offline(&sc, steps, "config/scenarios/demo.toml", "Table 1")
    };
    FlightLog::create(&dir.join("steps.qlog"), &LogHeader::new(run), steps).expect("flight log")
}

/// The folder of [`flight_log`].
pub fn log_dir(name: &str) -> std::path::PathBuf {
    std::env::temp_dir().join(format!("qrm-bench-{name}-{}", std::process::id()))
}

/// Removes the folder of [`flight_log`].
pub fn remove_log(name: &str) {
    let _ = std::fs::remove_dir_all(log_dir(name));
}

/// The demo scenario's plant and internal sources at 10 kHz, sampled inputs.
pub fn demo_plant_10khz() -> (qrm_plant::Plant, qrm_plant::InternalInputs) {
    let mut sc = qrm_plant::Scenario::load(std::path::Path::new("config/scenarios/demo.toml"))
        .expect("demo scenario")
        .with_dt(1e-4)
        .expect("10 kHz");
    sc.inputs = qrm_plant::InputSampling::Sampled;
    let s = qrm_plant::Setup::new(qrm_plant::Params::TABLE1, &sc).expect("Table 1 at equilibrium");
    (s.plant, s.inputs)
}

/// Realtime at 10 kHz with spin, internal sources, catch-up overruns.
pub fn spin_10khz(steps: u64, grace_steps: u64) -> qrm_bridge::step_loop::RunConfig {
    use qrm_bridge::pacing::{OverrunPolicy, PacerConfig, WaitStrategy};
    use qrm_bridge::step_loop::{Mode, RunConfig, Source};
    RunConfig {
        mode: Mode::Realtime,
        steps,
        road: Source::Internal,
        damper: Source::Internal,
        pacer: PacerConfig {
            period_ns: 100_000,
            wait: WaitStrategy::Spin,
            policy: OverrunPolicy::CatchUp { max_burst: 10 },
            grace_steps,
        },
        lockstep_timeout_ns: 1_000_000_000,
        stats_interval_ns: 100_000_000,
        start_delay_ns: 10_000_000,
        limits: qrm_bridge::safety::Limits::none(),
        watchdog: qrm_bridge::safety::Watchdog::none(),
        delay: qrm_plant::DelaySteps::NONE,
    }
}
