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

use hdrhistogram::Histogram;
use qrm_bridge::clock::{monotonic_ns, Clock, MonotonicClock};
use qrm_bridge::pacing::{OverrunPolicy, Pace, Pacer, PacerConfig, WaitStrategy};
use qrm_bridge::run_folder::Recorder;
use qrm_bridge::runner::run;
use qrm_bridge::services::PlantPorts;

/// cyclictest's loop: sleep to an absolute deadline, record the lateness.
fn cyclictest(h: &mut Histogram<u64>, period_ns: u64, n: u64) {
    let clock = MonotonicClock;
    let mut deadline = clock.now_ns() + period_ns;
    for _ in 0..n {
        clock.sleep_until_ns(deadline);
        h.saturating_record(monotonic_ns().saturating_sub(deadline));
        deadline += period_ns;
    }
}

fn paced(h: &mut Histogram<u64>, wait: WaitStrategy, period_ns: u64, n: u64) {
    let clock = MonotonicClock;
    let cfg = PacerConfig {
        period_ns,
        wait,
        policy: OverrunPolicy::Skip {},
        grace_steps: 0,
    };
    let mut p = Pacer::new(cfg, clock.now_ns() + period_ns);
    for _ in 0..n {
        if let Pace::Run(w) = p.wait(&clock, &mut |_, _| {}) {
            h.saturating_record(w.latency_ns);
        }
    }
}

fn main() {
    println!("machine: {}", common::machine());
    let secs = common::seconds(10.0);
    for (rate, period) in [(1000u64, 1_000_000u64), (10_000, 100_000)] {
        let per_round = rate; // one second per strategy per round
        let rounds = secs.max(1.0) as u64;
        let mut sleep = common::histogram();
        let mut hybrid = common::histogram();
        let mut spin = common::histogram();
        let mut plain = common::histogram();
        for _ in 0..rounds {
            cyclictest(&mut plain, period, per_round);
            paced(&mut sleep, WaitStrategy::Sleep, period, per_round);
            paced(
                &mut hybrid,
                WaitStrategy::Hybrid {
                    margin_ns: 100_000.min(period / 2),
                },
                period,
                per_round,
            );
            paced(&mut spin, WaitStrategy::Spin, period, per_round);
        }
        println!("\nwake-up latency at {rate} Hz, {rounds} interleaved rounds of 1 s per strategy");
        println!("{}", common::header());
        println!(
            "{}",
            common::row("cyclictest method (clock_nanosleep)", &plain)
        );
        println!("{}", common::row("qrm sleep", &sleep));
        println!("{}", common::row("qrm hybrid", &hybrid));
        println!("{}", common::row("qrm spin", &spin));
        let ratio =
            hybrid.value_at_quantile(0.99) as f64 / plain.value_at_quantile(0.99).max(1) as f64;
        println!("hybrid p99 / clock_nanosleep p99 = {ratio:.3} (goal <= 0.5)");
    }

    // 10 kHz, spin, the real loop with the recorder, for QRM_BENCH_10KHZ_SECONDS.
    let secs: f64 = std::env::var("QRM_BENCH_10KHZ_SECONDS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(60.0);
    let steps = (secs * 1e4) as u64;
    let (plant, internal) = common::demo_plant_10khz();
    let ports =
        PlantPorts::create(&format!("bench-pacing-{}", std::process::id())).expect("services");
    let dir = std::env::temp_dir().join(format!("qrm-bench-pacing-{}", std::process::id()));
    let mut recorder = Recorder::create(&dir, None).expect("run folder");
    let cfg = common::spin_10khz(steps, 0);
    let out = run(
        plant,
        internal,
        &ports,
        &cfg,
        &MonotonicClock,
        &AtomicBool::new(false),
        &mut recorder,
    );
    let _ = recorder.finish();
    let _ = std::fs::remove_dir_all(&dir);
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
