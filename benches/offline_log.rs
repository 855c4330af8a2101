//! The offline loop recording into the flight log against the bare
//! `Simulation` of the same scenario (class C at 22.2 m/s, 10 s at 10 kHz,
//! sampled and exact inputs), interleaved in one run; then the CSV export
//! of those 100 000 rows on its own.
//!
//! Both sides are built before their clocks start (`Simulation::new`,
//! `StepLoop::new`: the histograms, the buffers) and timed over their
//! steps alone, and each is divided by the mean of the bare runs just
//! before and after it (the machine's speed drifts). Beside the ratio,
//! where the loop's time goes: the same loop keeping each record in one
//! place (its own bookkeeping, no memory traffic), into a `Vec`, and the
//! bare run reading every field of every sample (not only the one it sums).
//!
//! `cargo bench --bench offline_log` (QRM_BENCH_ROUNDS, default 11).

#[path = "common.rs"]
mod common;

use std::hint::black_box;
use std::path::Path;
use std::sync::atomic::AtomicBool;
use std::time::Instant;

use qrm_bridge::export::{write_commands, write_trajectory};
use qrm_bridge::flight_log::{FlightLogReader, LogRecord, StepSink};
use qrm_bridge::step_loop::{Mode, RunConfig, StepLoop};
use qrm_plant::{InputSampling, Params, Scenario, Setup, Simulation};

/// Keeps the last record only: the loop's own cost without the log's
/// memory traffic.
struct OneSlot(Box<LogRecord>);

impl StepSink for OneSlot {
    fn begin(&mut self, rec: &LogRecord) {
        *self.0 = *rec;
    }
    #[inline]
    fn push_with(&mut self, make: impl FnOnce() -> LogRecord) {
        *self.0 = make();
    }
    fn commit(&mut self, compute_ns: u64) {
        self.0.compute_ns = compute_ns;
    }
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    v[v.len() / 2]
}

/// Times the run of the loop over `sc` into `sink`, built first [s].
fn time_loop<S: StepSink>(sc: &Scenario, sink: S) -> (f64, S) {
    let setup = Setup::new(Params::TABLE1, sc).unwrap();
    let step_loop = StepLoop::offline(setup, &RunConfig::offline(sc.steps, sc.dt_ns), sink);
    let t0 = Instant::now();
    let (out, sink) = step_loop.run(&AtomicBool::new(false));
    let s = t0.elapsed().as_secs_f64();
    assert_eq!(out.counts.steps, sc.steps);
    (s, sink)
}

/// Times the bare run of `sc`, built first \[s\].
fn time_bare(sc: &Scenario) -> f64 {
    let sim = Simulation::new(Params::TABLE1, sc).unwrap();
    let t0 = Instant::now();
    black_box(sim.fold(0.0, |acc, s| acc + s.outputs.z_ddot_m_s2));
    t0.elapsed().as_secs_f64()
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
        let mut bare: Vec<Vec<f64>> = Vec::with_capacity(rounds);
        let [mut looped, mut created, mut one_slot, mut vec_sink, mut every_field] =
            std::array::from_fn(|_| Vec::with_capacity(rounds));
        for _ in 0..rounds {
            // Bare runs between the others: each other run is divided by the
            // mean of the two bare runs around it, so a change of the
            // machine's speed between rounds (a VM's drifts for seconds at
            // a time) cancels out of its ratio.
            let mut b = vec![time_bare(&sc)];
            let t0 = Instant::now();
            let log = common::flight_log("offline", Mode::Offline, sc.dt_ns, sc.steps);
            created.push(t0.elapsed().as_secs_f64());
            let (s, log) = time_loop(&sc, log);
            looped.push(s);
            log.finish().unwrap();
            b.push(time_bare(&sc));
            let (s, slot) = time_loop(&sc, OneSlot(Box::default()));
            one_slot.push(s);
            black_box(slot.0);
            b.push(time_bare(&sc));
            let (s, v) = time_loop(&sc, Vec::<LogRecord>::with_capacity(sc.steps as usize));
            vec_sink.push(s);
            black_box(v);
            b.push(time_bare(&sc));
            let sim = Simulation::new(Params::TABLE1, &sc).unwrap();
            let t0 = Instant::now();
            for s in sim {
                black_box(&s);
            }
            every_field.push(t0.elapsed().as_secs_f64());
            b.push(time_bare(&sc));
            bare.push(b);
        }
        let ratio = |runs: &[f64], at: usize| {
            median(
                runs.iter()
                    .zip(&bare)
                    .map(|(t, b)| t / ((b[at] + b[at + 1]) / 2.0))
                    .collect(),
            )
        };
        let ms = |runs: &[f64]| median(runs.to_vec()) * 1e3;
        let all_bare: Vec<f64> = bare.iter().flatten().copied().collect();
        println!(
            "run/class_c_10s_at_10khz/{inputs}: loop + flight log / bare Simulation: ratio {:.3} (goal <= 1.1), \
             median of {rounds} rounds (bare {:.2} ms, loop {:.2} ms: medians)",
            ratio(&looped, 0),
            ms(&all_bare),
            ms(&looped),
        );
        println!(
            "  (where it goes, as ratios the same way: the loop keeping each record in one place {:.3}, \
             into a preallocated Vec {:.3}; the bare run reading every field of every sample {:.3})",
            ratio(&one_slot, 1),
            ratio(&vec_sink, 2),
            ratio(&every_field, 3),
        );
        println!(
            "  (before the run: creating the log, preallocated and its head faulted in: {:.2} ms)",
            ms(&created)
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
