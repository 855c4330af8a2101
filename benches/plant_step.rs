//! Plant step cost: one RK4 step (sampled and exact inputs), the other
//! integrators, one ISO 8608 road evaluation (N = 200) by phasor and
//! directly, a 10 s run at 10 kHz, and one step's record written into the
//! flight log.
//!
//! `cargo bench --bench plant_step` (criterion prints the median as the
//! middle figure of `time: [lo median hi]`).

#[path = "common.rs"]
mod common;

use std::hint::black_box;
use std::path::Path;

use criterion::{BatchSize, Criterion};
use qrm_plant::road::{Iso8608Road, Iso8608Spec, RoadClass};
use qrm_plant::{
    equilibrium, InputSampling, IntegratorKind, Model, Params, Plant, RoadProfile, Scenario,
    Simulation, StageInputs,
};

fn plant_with(kind: IntegratorKind) -> (Plant, f64) {
    let p = Params::TABLE1;
    let eq = equilibrium(&p, 0.0).unwrap();
    let plant = Plant::new(Model::new(p).unwrap(), kind, 1_000_000, eq.state());
    (plant, 1e-3)
}

fn bench_steps(c: &mut Criterion) {
    for kind in IntegratorKind::ALL {
        let (mut plant, dt) = plant_with(kind);
        let mut k = 0u64;
        c.bench_function(&format!("step/{kind}/sampled"), |b| {
            b.iter(|| {
                // A moving plate and torque, so no branch is trivially predicted away.
                k += 1;
                let u = 0.01 * ((k % 1000) as f64 * 1e-3);
                let inputs = StageInputs::hold(black_box(u), black_box(0.01), black_box(5.0), dt);
                plant.advance(&inputs);
                black_box(plant.state().z_m)
            })
        });
    }
    let sc = Scenario::from_toml_str(
        "duration_s = 1000000.0\n[road]\nkind = \"cosine_bump\"\nspeed_m_s = 5.0\nheight_m = 0.05\nlength_m = 0.5\nstart_m = 1.0\n",
        Path::new("."),
    )
    .unwrap();
    let mut sim = Simulation::new(Params::TABLE1, &sc).unwrap();
    c.bench_function("step/rk4/exact_cosine_bump_with_sample", |b| {
        b.iter(|| black_box(sim.step()))
    });
}

fn bench_road(c: &mut Criterion) {
    let road = Iso8608Road::seeded(Iso8608Spec::reference(22.222, RoadClass::C.phi0()), 1).unwrap();
    let profile = RoadProfile::Iso8608(road.clone());
    let mut sampler = profile.sampler(0.0005);
    let mut j = 0u64;
    c.bench_function("road/iso8608_n200/phasor", |b| {
        b.iter(|| {
            j += 1;
            black_box(sampler.sample(black_box(j)))
        })
    });
    let mut t = 0.0;
    c.bench_function("road/iso8608_n200/direct", |b| {
        b.iter(|| {
            t += 0.0005;
            black_box(road.sample(black_box(t)))
        })
    });
}

fn bench_run(c: &mut Criterion) {
    let text = "duration_s = 10.0\ndt_s = 0.0001\ninputs = \"exact\"\n[road]\nkind = \"iso8608\"\nspeed_m_s = 22.222\nclass = \"C\"\n";
    let sc = Scenario::from_toml_str(text, Path::new(".")).unwrap();
    let mut group = c.benchmark_group("run");
    group.sample_size(10);
    for inputs in [InputSampling::Sampled, InputSampling::Exact] {
        let mut sc = sc.clone();
        sc.inputs = inputs;
        group.bench_function(format!("class_c_10s_at_10khz/{inputs}"), |b| {
            b.iter_batched(
                || Simulation::new(Params::TABLE1, &sc).unwrap(),
                |sim| black_box(sim.fold(0.0, |acc, s| acc + s.outputs.z_ddot_m_s2)),
                BatchSize::LargeInput,
            )
        });
    }
    group.finish();
}

/// One step's record into a memory-mapped flight log: the copy and the
/// count, with the pages faulted in beforehand (a log of 2^16 records is its head).
fn bench_record(c: &mut Criterion) {
    use qrm_bridge::flight_log::{LogRecord, StepSink};
    use qrm_bridge::step_loop::Mode;
    const CAP: u64 = 1 << 16;
    let (mut plant, _) = plant_with(IntegratorKind::Rk4);
    let inputs = StageInputs::hold(0.01, 0.0, 5.0, 1e-3);
    plant.advance(&inputs);
    let rec = LogRecord::from_sample(&plant.sample(&inputs.start));
    c.bench_function("record/write_one_step", |b| {
        b.iter_custom(|iters| {
            let mut total = std::time::Duration::ZERO;
            let mut left = iters;
            while left > 0 {
                let mut log = common::flight_log("record", Mode::Offline, 1_000_000, CAP);
                let n = left.min(CAP);
                let mut done = 0;
                while done < n {
                    let chunk = (n - done).min(256);
                    let t0 = std::time::Instant::now();
                    // As the step loop writes it: one complete record, in place.
                    for _ in 0..chunk {
                        log.push_with(|| black_box(rec));
                    }
                    total += t0.elapsed();
                    done += chunk;
                }
                left -= n;
            }
            common::remove_log("record");
            total
        })
    });
}

fn main() {
    println!("machine: {}", common::machine());
    let mut c = Criterion::default().configure_from_args();
    bench_steps(&mut c);
    bench_road(&mut c);
    bench_run(&mut c);
    bench_record(&mut c);
    c.final_summary();
}
