//! The offline loop recording into the flight log against the bare
//! `Simulation` of the same scenario (class C at 22.2 m/s, 10 s at 10 kHz,
//! sampled and exact inputs), interleaved in one run; then the CSV export
//! of those 100 000 rows on its own.
//!
//! `cargo bench --bench offline_log` (QRM_BENCH_ROUNDS, default 11).

#[path = "common.rs"]
mod common;

use std::hint::black_box;
use std::path::Path;
use std::sync::atomic::AtomicBool;
use std::time::Instant;

use qrm_bridge::clock::MonotonicClock;
use qrm_bridge::export::{write_commands, write_trajectory};
use qrm_bridge::flight_log::FlightLogReader;
use qrm_bridge::step_loop::{Mode, Offline, RunConfig, StepLoop};
use qrm_plant::{InputSampling, Params, Scenario, Setup, Simulation};

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    v[v.len() / 2]
}

fn main() {
    println!("machine: {}", common::machine());
    let rounds: usize = std::env::var("QRM_BENCH_ROUNDS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(11);
    let text = "duration_s = 10.0\ndt_s = 0.0001\n[road]\nkind = \"iso8608\"\nspeed_m_s = 22.222\nclass = \"C\"\n";
    for inputs in [InputSampling::Sampled, InputSampling::Exact] {
        let mut sc = Scenario::from_toml_str(text, Path::new(".")).unwrap();
        sc.inputs = inputs;
        let (mut bare, mut looped, mut created) = (Vec::new(), Vec::new(), Vec::new());
        for _ in 0..rounds {
            let sim = Simulation::new(Params::TABLE1, &sc).unwrap();
            let t0 = Instant::now();
            black_box(sim.fold(0.0, |acc, s| acc + s.outputs.z_ddot_m_s2));
            bare.push(t0.elapsed().as_secs_f64());

            let setup = Setup::new(Params::TABLE1, &sc).unwrap();
            let t0 = Instant::now();
            let log = common::flight_log("offline", Mode::Offline, sc.dt_ns, sc.steps);
            created.push(t0.elapsed().as_secs_f64());
            let cfg = RunConfig::offline(sc.steps, sc.dt_ns);
            let t0 = Instant::now();
            let (out, log) = StepLoop::new(
                setup.plant,
                setup.inputs,
                &cfg,
                &Offline,
                &MonotonicClock,
                log,
            )
            .run(&AtomicBool::new(false));
            looped.push(t0.elapsed().as_secs_f64());
            assert_eq!(out.counts.steps, sc.steps);
            log.finish().unwrap();
        }
        let mut vec_sink = Vec::new();
        for _ in 0..rounds {
            let setup = Setup::new(Params::TABLE1, &sc).unwrap();
            let cfg = RunConfig::offline(sc.steps, sc.dt_ns);
            let sink: Vec<qrm_bridge::flight_log::LogRecord> =
                Vec::with_capacity(sc.steps as usize);
            let t0 = Instant::now();
            let (_, sink) = StepLoop::new(
                setup.plant,
                setup.inputs,
                &cfg,
                &Offline,
                &MonotonicClock,
                sink,
            )
            .run(&AtomicBool::new(false));
            vec_sink.push(t0.elapsed().as_secs_f64());
            black_box(sink);
        }
        println!(
            "  (loop into a preallocated Vec: {:.2} ms)",
            median(vec_sink) * 1e3
        );
        let (b, l, c) = (median(bare), median(looped), median(created));
        println!(
            "run/class_c_10s_at_10khz/{inputs}: bare Simulation {:.2} ms, loop + flight log {:.2} ms: ratio {:.3} (goal <= 1.1), {rounds} rounds, medians",
            b * 1e3,
            l * 1e3,
            l / b
        );
        println!(
            "  (before the run: creating the log, preallocated and its head faulted in: {:.2} ms; with it the ratio is {:.3})",
            c * 1e3,
            (l + c) / b
        );
    }
    // The export of the last log: trajectory.csv and commands.csv of 100 000 rows.
    let dir = common::log_dir("offline");
    let reader = FlightLogReader::open(&dir.join("steps.qlog")).unwrap();
    let mut times = Vec::new();
    for _ in 0..5 {
        let t0 = Instant::now();
        write_trajectory(&reader, &dir.join("trajectory.csv"), &mut |_| {}).unwrap();
        write_commands(&reader, &dir.join("commands.csv")).unwrap();
        times.push(t0.elapsed().as_secs_f64());
    }
    println!(
        "CSV export of {} rows (trajectory.csv + commands.csv): {:.1} ms median of 5",
        reader.len(),
        median(times) * 1e3
    );
    common::remove_log("offline");
}
