//! The flight log's housekeeping past its head: a log too large to be
//! faulted in whole at creation (1.5 GiB of room, the head its first 64
//! MiB) written a record every `QRM_BENCH_PACE_NS` (default 5 000 ns) for
//! `QRM_BENCH_STEPS` steps (default 1 200 000: 228 MiB past the head), with
//! the housekeeping run whenever it is due, a page at a time, as the
//! realtime loop runs it in its slack. Prints how long those calls took
//! past the head: a long one is a step's slack gone (at 10 kHz, a period
//! is 100 us).
//!
//! `cargo bench --bench log_housekeeping` (needs ~1.5 GiB free in the temp
//! folder; the file is removed after).

#[path = "common.rs"]
mod common;

use std::time::Instant;

use qrm_bridge::flight_log::{LogRecord, StepSink, RECORD_BYTES};
use qrm_bridge::step_loop::Mode;

fn env_u64(name: &str, default: u64) -> u64 {
    std::env::var(name)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

fn main() {
    println!("machine: {}", common::machine());
    let steps = env_u64("QRM_BENCH_STEPS", 1_200_000);
    let pace_ns = env_u64("QRM_BENCH_PACE_NS", 5_000) as u128;
    const ROOM: u64 = 6_000_000;
    let t0 = Instant::now();
    let mut log = common::flight_log("housekeeping", Mode::Realtime, 100_000, ROOM.max(steps));
    let created = t0.elapsed();
    let head_steps = (64u64 << 20) / RECORD_BYTES as u64;
    let mut calls = common::histogram();
    let mut over_1ms = 0;
    let t0 = Instant::now();
    for k in 0..steps {
        log.push_with(|| LogRecord {
            step: k,
            ..LogRecord::default()
        });
        if log.maintenance_due() {
            let t = Instant::now();
            // One page a call, as the realtime loop's slack does.
            log.maintain_pages(1);
            let ns = t.elapsed().as_nanos() as u64;
            if k > head_steps {
                calls.record(ns.max(1)).expect("in range");
                over_1ms += u64::from(ns > 1_000_000);
            }
        }
        let t = Instant::now();
        while t.elapsed().as_nanos() < pace_ns {}
    }
    let wall = t0.elapsed();
    let written = log.finish().expect("finish");
    common::remove_log("housekeeping");
    assert_eq!(written, steps);
    println!(
        "{steps} records, one every {pace_ns} ns ({:.1} s; the log created, its head faulted in, in {:.1} ms)",
        wall.as_secs_f64(),
        created.as_secs_f64() * 1e3
    );
    println!(
        "{} MiB past the 64 MiB head: housekeeping calls, {} over 1 ms",
        (steps.saturating_sub(head_steps) * RECORD_BYTES as u64) >> 20,
        over_1ms
    );
    println!("{}", common::header());
    println!("{}", common::row("housekeeping call past the head", &calls));
}
