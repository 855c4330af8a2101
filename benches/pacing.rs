//! Pacing: wake-up latency of each wait strategy at 1 kHz against
//! cyclictest's method (a plain clock_nanosleep(TIMER_ABSTIME) loop, latency
//! = wake - deadline), interleaved in one run so they share conditions; then
//! the overrun fraction of a 10 kHz plant loop with spin.
//!
//! `cargo bench --bench pacing` (QRM_BENCH_SECONDS: seconds per 1 kHz
//! strategy, default 10; QRM_BENCH_10KHZ_SECONDS, default 60).

#[path = "common.rs"]
mod common;

use std::sync::atomic::AtomicBool;

use qrm_bridge::step_loop::{Mode, StepLoop};
use qrm_protocol::clock::MonotonicClock;
use qrm_protocol::ports::PlantPorts;

fn main() {
    println!("machine: {}", common::machine());
    let secs = common::seconds(10.0);
    for rate in [1000u64, 10_000] {
        let rounds = secs.max(1.0) as u64;
        let [plain, sleep, hybrid, spin] = qrm_bridge::jitter::compare(rate, rounds);
        println!("\nwake-up latency at {rate} Hz, {rounds} interleaved rounds of 1 s per strategy");
        println!("{}", common::header());
        for (name, h) in [&plain, &sleep, &hybrid, &spin] {
            println!("{}", common::row(name, h));
        }
        let ratio =
            hybrid.1.value_at_quantile(0.99) as f64 / plain.1.value_at_quantile(0.99).max(1) as f64;
        println!("hybrid p99 / clock_nanosleep p99 = {ratio:.3} (goal <= 0.5)");
    }

    // 10 kHz, spin, the real loop with the flight log, for QRM_BENCH_10KHZ_SECONDS.
    let secs: f64 = std::env::var("QRM_BENCH_10KHZ_SECONDS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(60.0);
    let steps = (secs * 1e4) as u64;
    let (plant, internal) = common::demo_plant_10khz();
    let ports =
        PlantPorts::create(&format!("bench-pacing-{}", std::process::id())).expect("services");
    let log = common::flight_log("pacing", Mode::Realtime, 100_000, steps);
    let cfg = common::spin_10khz(steps, 0);
    let (out, log) = StepLoop::new(plant, internal, &cfg, &ports, &MonotonicClock, log)
        .run(&AtomicBool::new(false));
    let _ = log.finish();
    common::remove_log("pacing");
    println!(
        "\n10 kHz realtime, spin, {secs} s: {} steps",
        out.counts.steps
    );
    println!("{}", common::header());
    println!(
        "{}",
        common::row(
            "wake-up latency",
            out.records.get(qrm_bridge::records::Hist::Wakeup)
        )
    );
    println!(
        "{}",
        common::row(
            "compute",
            out.records.get(qrm_bridge::records::Hist::Compute)
        )
    );
    println!(
        "overruns: {} of {} steps = {:.5} % (longest run {}, skipped ticks {})",
        out.pace.overruns,
        out.counts.steps,
        100.0 * out.pace.overruns as f64 / out.counts.steps.max(1) as f64,
        out.pace.max_consecutive,
        out.pace.skipped_ticks
    );
}
