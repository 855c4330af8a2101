//! The flight log's upkeep as the step thread sees it: a log with room for
//! `QRM_BENCH_ROOM` records (default 14 400 000: 1 h at 4 kHz, 3.4 GiB of
//! file) written a record every `QRM_BENCH_PACE_NS` (default 100 000 ns, a
//! 10 kHz step) for `QRM_BENCH_STEPS` records (default 6 000 000: 10 min at
//! 10 kHz), while the log's keeper thread faults its pages in ahead and
//! releases them behind. Prints the creation time (before a first step),
//! each record's write time past the head, the writes over 1 ms, the page
//! faults the writing thread took and the process's largest RSS.
//! `QRM_BENCH_PACE_NS=0` writes as fast as an offline run.
//!
//! `cargo bench --bench log_housekeeping` (needs the room's bytes free in
//! the temp folder; the file is removed after).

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

/// This thread's minor and major page faults so far.
fn my_faults() -> (i64, i64) {
    // SAFETY: a zeroed rusage is valid, and the kernel fills it.
    let mut u: libc::rusage = unsafe { std::mem::zeroed() };
    unsafe { libc::getrusage(libc::RUSAGE_THREAD, &mut u) };
    (u.ru_minflt, u.ru_majflt)
}

fn rss_kib() -> u64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|t| {
            let l = t.lines().find(|l| l.starts_with("VmRSS:"))?;
            l.split_whitespace().nth(1)?.parse().ok()
        })
        .unwrap_or(0)
}

fn main() {
    println!("machine: {}", common::machine());
    let steps = env_u64("QRM_BENCH_STEPS", 6_000_000);
    let room = env_u64("QRM_BENCH_ROOM", 14_400_000).max(steps);
    let pace_ns = env_u64("QRM_BENCH_PACE_NS", 100_000) as u128;
    let rss_before = rss_kib();
    let t0 = Instant::now();
    let mut log = common::flight_log("housekeeping", Mode::Realtime, 100_000, room);
    let created = t0.elapsed();
    let head_steps = (16u64 << 20) / RECORD_BYTES as u64;
    let mut writes = common::histogram();
    let mut over_1ms = 0;
    let mut max_rss = 0;
    let mut faults_past_head = (0, 0);
    let t0 = Instant::now();
    let mut next = Instant::now();
    for k in 0..steps {
        if k == head_steps {
            faults_past_head = my_faults();
        }
        let t = Instant::now();
        log.push_with(|| LogRecord {
            step: k,
            ..LogRecord::default()
        });
        let ns = t.elapsed().as_nanos() as u64;
        if k >= head_steps {
            writes.record(ns.max(1)).expect("in range");
            over_1ms += u64::from(ns > 1_000_000);
        }
        if k % 100_000 == 0 {
            max_rss = max_rss.max(rss_kib());
        }
        if pace_ns > 0 {
            next += std::time::Duration::from_nanos(pace_ns as u64);
            while Instant::now() < next {}
        }
    }
    let wall = t0.elapsed();
    let (minor, major) = my_faults();
    let written = log.finish().expect("finish");
    common::remove_log("housekeeping");
    assert_eq!(written, steps);
    println!(
        "{steps} records of a log with room for {room} ({} MiB), one every {pace_ns} ns ({:.1} s)",
        (room * RECORD_BYTES as u64) >> 20,
        wall.as_secs_f64()
    );
    println!(
        "created, its 16 MiB head faulted in: {:.1} ms (goal: a first step within 500 ms)",
        created.as_secs_f64() * 1e3
    );
    println!(
        "largest RSS {max_rss} KiB ({rss_before} KiB before the log; goal under {} KiB)",
        256 * 1024
    );
    println!(
        "page faults of the writing thread past the head: {} minor, {} major (goal 0)",
        minor - faults_past_head.0,
        major - faults_past_head.1
    );
    println!(
        "{} MiB past the head: {over_1ms} writes over 1 ms",
        (steps.saturating_sub(head_steps) * RECORD_BYTES as u64) >> 20
    );
    println!("{}", common::header());
    println!("{}", common::row("a record's write past the head", &writes));
}
