//! The offline loop recording into the flight log against the bare
//! `Simulation` of the same scenario (class C at 22.2 m/s, 10 s at 10 kHz,
//! sampled and exact inputs), interleaved in one run; then the CSV export
//! of those 100 000 rows on its own.
//!
//! Both sides are built before their clocks start (`Simulation::new`,
//! `StepLoop::new`: the histograms, the buffers) and timed over their
//! steps alone. Beside the ratio, where the loop's time goes: the same
//! loop keeping each record in one place (its own bookkeeping, no memory
//! traffic), into a `Vec`, and the bare run reading every field of every
//! sample (not only the one it sums).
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
        let [mut bare, mut looped, mut created, mut one_slot, mut vec_sink, mut every_field] =
            std::array::from_fn(|_| Vec::with_capacity(rounds));
        for _ in 0..rounds {
            let sim = Simulation::new(Params::TABLE1, &sc).unwrap();
            let t0 = Instant::now();
            black_box(sim.fold(0.0, |acc, s| acc + s.outputs.z_ddot_m_s2));
            bare.push(t0.elapsed().as_secs_f64());

            let t0 = Instant::now();
            let log = common::flight_log("offline", Mode::Offline, sc.dt_ns, sc.steps);
            created.push(t0.elapsed().as_secs_f64());
            let (s, log) = time_loop(&sc, log);
            looped.push(s);
            log.finish().unwrap();

            let (s, slot) = time_loop(&sc, OneSlot(Box::default()));
            one_slot.push(s);
            black_box(slot.0);
            let (s, v) = time_loop(&sc, Vec::<LogRecord>::with_capacity(sc.steps as usize));
            vec_sink.push(s);
            black_box(v);

            let sim = Simulation::new(Params::TABLE1, &sc).unwrap();
            let t0 = Instant::now();
            for s in sim {
                black_box(&s);
            }
            every_field.push(t0.elapsed().as_secs_f64());
        }
        let (b, l, c) = (median(bare), median(looped), median(created));
        println!(
            "run/class_c_10s_at_10khz/{inputs}: bare Simulation {:.2} ms, loop + flight log {:.2} ms: ratio {:.3} (goal <= 1.1), {rounds} rounds, medians",
            b * 1e3,
            l * 1e3,
            l / b
        );
        println!(
            "  (where it goes: the loop keeping each record in one place {:.2} ms, into a preallocated Vec {:.2} ms; \
             the bare run reading every field of every sample {:.2} ms)",
            median(one_slot) * 1e3,
            median(vec_sink) * 1e3,
            median(every_field) * 1e3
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
