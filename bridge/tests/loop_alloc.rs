//! The whole service loop allocates nothing once built, in every mode:
//! realtime and lockstep over real iceoryx2 ports into a real flight log,
//! and offline. Counted by a global allocator on the loop's thread only (the
//! answering controller runs on its own thread and may do as it likes).
//!
//! iceoryx2 0.10 itself allocates: every loaned sample gets an `Arc` of
//! shared state (`ChunkMutSharedState::new`), so each `send_copy` does, and
//! so do some receives. That is inside the transport and cannot be avoided on
//! its public API; the test counts it apart and bounds it, so that our own
//! code is held to zero.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::Arc;

use qrm_bridge::flight_log::{FlightLog, FlightLogReader, LogHeader, RunIdentity};
use qrm_bridge::pacing::{OverrunPolicy, PacerConfig, WaitStrategy};
use qrm_bridge::records::Hist;
use qrm_bridge::step_loop::{
    wait_for_sources, EndReason, Mode, Offline, RunConfig, RunOutcome, Source, StepLoop, Transport,
};
use qrm_plant::{Params, Scenario, Setup};
use qrm_protocol::clock::MonotonicClock;
use qrm_protocol::ports::{ClientPorts, PlantPorts};
use qrm_protocol::wire::{DamperCommand, SensorSample, PROTOCOL_VERSION};

struct Counting;

static ALLOCATIONS: AtomicUsize = AtomicUsize::new(0);

thread_local! {
    static ARMED: Cell<bool> = const { Cell::new(false) };
}

static TRANSPORT_ALLOCATIONS: AtomicUsize = AtomicUsize::new(0);

thread_local! {
    static IN_TRANSPORT: Cell<bool> = const { Cell::new(false) };
}

fn count() {
    if ARMED.with(|a| a.get()) {
        if IN_TRANSPORT.with(|t| t.get()) {
            TRANSPORT_ALLOCATIONS.fetch_add(1, Ordering::SeqCst);
        } else {
            ALLOCATIONS.fetch_add(1, Ordering::SeqCst);
        }
    }
}

/// The plant's ports, with what iceoryx2 allocates inside each call counted apart.
struct Attributed<'a>(&'a PlantPorts);

fn inside<R>(f: impl FnOnce() -> R) -> R {
    IN_TRANSPORT.with(|t| t.set(true));
    let r = f();
    IN_TRANSPORT.with(|t| t.set(false));
    r
}

impl Transport for Attributed<'_> {
    fn publish_sample(&self, s: &SensorSample) -> bool {
        inside(|| self.0.publish_sample(s))
    }
    fn prepare_next_sample(&self) {
        inside(|| self.0.prepare_next_sample())
    }
    fn take_road(&self) -> Option<(qrm_protocol::wire::RoadCommand, u128)> {
        inside(|| self.0.take_road())
    }
    fn take_damper(&self) -> Option<(DamperCommand, u128)> {
        inside(|| self.0.take_damper())
    }
    fn publish_stats(&self, s: &qrm_protocol::wire::LatencySnapshot) {
        inside(|| self.0.publish_stats(s))
    }
    fn road_publishers(&self) -> usize {
        inside(|| self.0.road_publishers())
    }
    fn damper_publishers(&self) -> usize {
        inside(|| self.0.damper_publishers())
    }
    fn param_request_waiting(&self) -> bool {
        inside(|| self.0.param_request_waiting())
    }
    // Not attributed: the owner lookup is the plant's code and must not allocate.
    fn publisher_pid(&self, origin: u128) -> Option<u32> {
        self.0.publisher_pid(origin)
    }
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

const STEPS: u64 = 1500;

fn scratch(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("qrm-alloc-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn scenario() -> Scenario {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    Scenario::load(&root.join("config/scenarios/skyhook_class_c.toml")).unwrap()
}

fn setup() -> Setup {
    Setup::new(Params::TABLE1, &scenario()).unwrap()
}

fn config(mode: Mode, damper: Source) -> RunConfig {
    RunConfig {
        mode,
        damper,
        pacer: PacerConfig {
            period_ns: 1_000_000,
            wait: WaitStrategy::Hybrid { margin_ns: 100_000 },
            policy: OverrunPolicy::default(),
            grace_steps: 100,
        },
        lockstep_timeout_ns: 5_000_000_000,
        // Often, so the slack's snapshots are part of what is counted.
        stats_interval_ns: 10_000_000,
        start_delay_ns: 1_000_000,
        // Lockstep passes its commands through a delay line: counted too.
        delay: if mode == Mode::Lockstep {
            qrm_plant::DelaySteps::uniform(3).unwrap()
        } else {
            qrm_plant::DelaySteps::NONE
        },
        ..RunConfig::offline(STEPS, 1_000_000)
    }
}

fn log(dir: &Path, mode: Mode) -> FlightLog {
    let run = RunIdentity {
        mode,
        ..RunIdentity::offline(&scenario(), STEPS, "skyhook_class_c.toml", "Table 1")
    };
    FlightLog::create(&dir.join("steps.qlog"), &LogHeader::new(run), STEPS).unwrap()
}

/// Runs the loop with counting armed on this thread only.
fn counted<T: Transport>(cfg: &RunConfig, ports: &T, dir: &Path) -> (RunOutcome, u64, usize) {
    let s = setup();
    let lp = StepLoop::new(
        s.plant,
        s.inputs,
        cfg,
        ports,
        &MonotonicClock,
        log(dir, cfg.mode),
    );
    let before = ALLOCATIONS.load(Ordering::SeqCst);
    let before_transport = TRANSPORT_ALLOCATIONS.load(Ordering::SeqCst);
    ARMED.with(|a| a.set(true));
    let (out, log) = lp.run(&AtomicBool::new(false));
    ARMED.with(|a| a.set(false));
    let allocations = ALLOCATIONS.load(Ordering::SeqCst) - before;
    let transport = TRANSPORT_ALLOCATIONS.load(Ordering::SeqCst) - before_transport;
    eprintln!(
        "{:?}: {allocations} allocations in the loop, {transport} inside iceoryx2 over {} samples published",
        cfg.mode, out.counts.samples_published
    );
    // One Arc per loaned sample (sensors and stats), some per receive: bounded.
    assert!(
        transport as u64 <= 3 * (out.counts.samples_published + 1),
        "iceoryx2 allocated {transport} times"
    );
    let records = log.finish().unwrap();
    assert_eq!(
        FlightLogReader::open(&dir.join("steps.qlog"))
            .unwrap()
            .len(),
        records
    );
    (out, records, allocations)
}

/// A controller thread answering every sample with a torque, until FINAL.
fn controller(instance: String, stop: Arc<AtomicBool>) -> std::thread::JoinHandle<u64> {
    std::thread::spawn(move || {
        let ports = ClientPorts::open(&instance, "alloc-ctl", false).unwrap();
        let publ = ports
            .command_publisher::<DamperCommand>(&ports.names.damper)
            .unwrap();
        let (mut seq, mut last) = (0u64, u64::MAX);
        while !stop.load(Ordering::Relaxed) {
            let Ok(Some(s)) = ports.sensors.receive() else {
                std::thread::yield_now();
                continue;
            };
            let s: SensorSample = *s.payload();
            if s.step == last {
                continue;
            }
            last = s.step;
            seq += 1;
            let _ = publ.send_copy(DamperCommand {
                version: PROTOCOL_VERSION,
                flags: 0,
                seq,
                answers_step: s.step,
                sent_time_ns: qrm_protocol::clock::monotonic_ns(),
                t_a_nm: -(s.beta_dot_rad_s * 10.0),
            });
            if s.flags & qrm_protocol::wire::sensor_flags::FINAL != 0 {
                break;
            }
        }
        seq
    })
}

fn over_ports(mode: Mode, name: &str) {
    let dir = scratch(name);
    let instance = format!("alloc-{name}-{}", std::process::id());
    let ports = PlantPorts::create(&instance).unwrap();
    let stop = Arc::new(AtomicBool::new(false));
    let ctl = controller(instance, stop.clone());
    let cfg = config(mode, Source::External);
    let missing = wait_for_sources(&ports, &cfg, &MonotonicClock, 10_000_000_000, &stop);
    assert!(missing.is_empty(), "the controller did not connect");
    let (out, records, allocations) = counted(&cfg, &Attributed(&ports), &dir);
    stop.store(true, Ordering::Relaxed);
    let answered = ctl.join().unwrap();
    assert_eq!(out.end, EndReason::Completed, "{mode:?}");
    assert_eq!(out.counts.steps, STEPS);
    assert_eq!(records, STEPS, "one record per step");
    assert!(
        answered > 0 && out.counts.damper_commands > 0,
        "{mode:?}: the controller answered"
    );
    if mode == Mode::Realtime {
        assert_eq!(
            out.records.get(Hist::Wakeup).len(),
            STEPS,
            "one wake-up per step"
        );
    }
    assert_eq!(
        allocations, 0,
        "{mode:?}: the loop allocated {allocations} times"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn the_realtime_loop_does_not_allocate() {
    over_ports(Mode::Realtime, "rt");
}

#[test]
fn the_lockstep_loop_does_not_allocate() {
    over_ports(Mode::Lockstep, "ls");
}

#[test]
fn the_offline_loop_does_not_allocate() {
    let dir = scratch("off");
    // The internal controller delayed 5 steps: its delay line is counted too.
    let cfg = RunConfig {
        delay: qrm_plant::DelaySteps::uniform(5).unwrap(),
        ..RunConfig::offline(STEPS, 1_000_000)
    };
    let (out, records, allocations) = counted(&cfg, &Offline, &dir);
    assert_eq!(out.end, EndReason::Completed);
    assert_eq!((out.counts.steps, records), (STEPS, STEPS));
    assert_eq!(
        out.records.get(Hist::Wakeup).len(),
        0,
        "offline has no wake-ups"
    );
    assert_eq!(
        allocations, 0,
        "offline: the loop allocated {allocations} times"
    );
    let _ = std::fs::remove_dir_all(&dir);
}
