//! Plant per-step overhead besides the integration: publish, intake, records.
//!
//! Runs the real step loop (realtime, spin, internal sources, the flight
//! log in a temp folder) at 10 kHz, and in the same process times
//! the integration alone (sample + advance + sample) the same way. The
//! overhead is the difference of the medians.
//!
//! `cargo bench --bench plant_loop` (QRM_BENCH_SECONDS, default 5).

#[path = "common.rs"]
mod common;

use std::sync::atomic::AtomicBool;

use qrm_bridge::records::Hist;
use qrm_bridge::step_loop::{Mode, StepLoop};
use qrm_plant::StageInputs;
use qrm_protocol::clock::{monotonic_ns, MonotonicClock};
use qrm_protocol::ports::PlantPorts;

fn main() {
    println!("machine: {}", common::machine());
    let secs = common::seconds(5.0);
    let dt_ns = 100_000;
    let steps = (secs * 1e9 / dt_ns as f64) as u64;
    let p = qrm_plant::Params::TABLE1;
    // Integration alone, timed as the loop times itself.
    let (mut plant, mut inputs) = common::demo_plant_10khz();
    let mut integrate = common::histogram();
    for k in 0..steps {
        let t0 = monotonic_ns();
        let stage = inputs.stage_inputs(k, &p, plant.state());
        let row = plant.sample(&stage.start);
        plant.advance(&stage);
        let next = plant.sample(&StageInputs::constant(stage.end).start);
        std::hint::black_box((row, next));
        integrate.saturating_record(monotonic_ns() - t0);
    }

    // The loop.
    let instance = format!("bench-loop-{}", std::process::id());
    let ports = PlantPorts::create(&instance).expect("services");
    let log = common::flight_log("loop", Mode::Realtime, 100_000, steps);
    let cfg = common::spin_10khz(steps, 1000);
    let stop = AtomicBool::new(false);
    let (plant, internal) = common::demo_plant_10khz();
    let (out, log) = StepLoop::new(plant, internal, &cfg, &ports, &MonotonicClock, log).run(&stop);
    let _ = log.finish();
    common::remove_log("loop");
    let compute = out.records.get(Hist::Compute);

    println!(
        "{} steps at 10 kHz, spin wait, internal sources, flight log on",
        out.counts.steps
    );
    println!("{}", common::header());
    println!(
        "{}",
        common::row("integration only (sample+advance)", &integrate)
    );
    println!("{}", common::row("loop compute (all of step k)", compute));
    let overhead = compute.value_at_quantile(0.5) as f64 - integrate.value_at_quantile(0.5) as f64;
    println!(
        "per-step overhead besides the integration, p50: {:.3} us (goal <= 1 us)",
        overhead / 1000.0
    );
    println!(
        "overruns: {} of {} steps ({:.4} %)",
        out.pace.overruns,
        out.counts.steps,
        100.0 * out.pace.overruns as f64 / out.counts.steps.max(1) as f64
    );
}
