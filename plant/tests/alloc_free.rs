//! `step()` must not allocate: counted with a global allocator, on the
//! test's own thread (the test harness's threads allocate when they like).

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::path::Path;

use qrm_plant::{InputSampling, IntegratorKind, Params, RideMetrics, Scenario, Simulation};

struct Counting;

thread_local! {
    // const: touching it never allocates, so the allocator may use it.
    static ALLOCATIONS: Cell<usize> = const { Cell::new(0) };
}

fn count() {
    let _ = ALLOCATIONS.try_with(|c| c.set(c.get() + 1));
}

fn allocations() -> usize {
    ALLOCATIONS.with(|c| c.get())
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        count();
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        count();
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

const ROADS: [&str; 4] = [
    "kind = \"iso8608\"\nspeed_m_s = 22.222\nclass = \"E\"",
    "kind = \"cosine_bump\"\nspeed_m_s = 5.0\nheight_m = 0.05\nlength_m = 0.5\nstart_m = 1.0",
    "kind = \"rect_bump\"\nspeed_m_s = 5.0\nheight_m = 0.05\nlength_m = 0.5\nstart_m = 1.0",
    "kind = \"sine_sweep\"\namplitude_m = 0.01\nf_start_hz = 1.0\nf_end_hz = 30.0\ntaper_s = 0.1",
];

#[test]
fn stepping_does_not_allocate() {
    for road in ROADS {
        for integrator in IntegratorKind::ALL {
            for inputs in [InputSampling::Exact, InputSampling::Sampled] {
                let text = format!(
                    "duration_s = 2.5\n[road]\n{road}\n[controller]\nkind = \"skyhook\"\nc_sky_n_s_m = 1500.0\n"
                );
                let mut sc = Scenario::from_toml_str(&text, Path::new(".")).unwrap();
                sc.integrator = integrator;
                sc.inputs = inputs;
                let mut sim = Simulation::new(Params::TABLE1, &sc).unwrap();
                let mut metrics = RideMetrics::new((0.0, 2.5), sc.dt_s(), 0.4, sim.equilibrium());
                // The first step is part of the run too: no warm-up is excluded.
                let before = allocations();
                let mut steps = 0;
                while let Some(s) = sim.step() {
                    metrics.push(&s);
                    steps += 1;
                }
                let after = allocations();
                assert_eq!(steps, 2500);
                assert_eq!(after - before, 0, "{road} {integrator} {inputs}: allocated");
                assert!(metrics.summary().rms_z_ddot_m_s2 > 0.0);
            }
        }
    }
    // The counter works: a Vec allocates.
    let before = allocations();
    let v = std::hint::black_box(vec![1u8; 64]);
    assert!(allocations() > before && v.len() == 64);
}
