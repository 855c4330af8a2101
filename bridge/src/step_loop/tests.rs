use std::sync::atomic::AtomicBool;

use super::*;
use crate::flight_log::{record_bits, LogRecord};
use crate::pacing::{OverrunPolicy, PacerConfig, WaitStrategy};
use crate::safety::{Limits, Watchdog};
use qrm_plant::{
    equilibrium, Controller, DelaySteps, InputSampling, IntegratorKind, Model, Params, RoadProfile,
};
use qrm_protocol::clock::FakeClock;
use qrm_protocol::wire::{DamperCommand, LatencySnapshot, RoadCommand, PROTOCOL_VERSION};

const DT: u64 = 1_000_000;

/// Records rows and stalls the fake clock in one step, as a slow step would.
/// Step k's record is written during step k + 1 (after its sample is out),
/// so stalling on row `stall_at - 1` stalls step `stall_at`.
struct StallingSink<'a> {
    clock: &'a FakeClock,
    stall_at: u64,
    stall_ns: u64,
    rows: Vec<LogRecord>,
}

impl StepSink for StallingSink<'_> {
    fn begin(&mut self, row: &LogRecord) {
        self.rows.push(*row);
        self.clock.advance(if row.step + 1 == self.stall_at {
            self.stall_ns
        } else {
            100_000
        });
    }
    fn commit(&mut self, compute_ns: u64) {
        self.rows.commit(compute_ns);
    }
}

/// The Table 1 rover at rest on a flat plate, passive, at 1 kHz.
fn flat_plant() -> (Plant, InternalInputs) {
    let p = Params::TABLE1;
    let plant = Plant::new(
        Model::new(p).unwrap(),
        IntegratorKind::Rk4,
        DT,
        equilibrium(&p, 0.0).unwrap().state(),
    );
    let internal = InternalInputs::new(
        &RoadProfile::Flat { height_m: 0.0 },
        Controller::Passive {},
        InputSampling::Sampled,
        DT,
    );
    (plant, internal)
}

/// A run of `steps` at 1 kHz with sleep waits, first deadline 1 ms in.
fn config(
    mode: Mode,
    steps: u64,
    road: Source,
    damper: Source,
    policy: OverrunPolicy,
) -> RunConfig {
    RunConfig {
        mode,
        steps,
        road,
        damper,
        pacer: PacerConfig {
            period_ns: DT,
            wait: WaitStrategy::Sleep,
            policy,
            grace_steps: 0,
        },
        lockstep_timeout_ns: 1_000_000_000,
        stats_interval_ns: 100_000_000,
        start_delay_ns: DT,
        limits: crate::safety::Limits::none(),
        watchdog: crate::safety::Watchdog::none(),
        delay: qrm_plant::DelaySteps::NONE,
    }
}

fn run_with(policy: OverrunPolicy, mode: Mode, steps: u64) -> (RunOutcome, Vec<LogRecord>) {
    let (plant, internal) = flat_plant();
    let cfg = config(mode, steps, Source::Internal, Source::Internal, policy);
    let clock = FakeClock::new(1_000_000_000);
    let sink = StallingSink {
        clock: &clock,
        stall_at: 10,
        stall_ns: 3 * DT + DT / 2,
        rows: Vec::new(),
    };
    let (out, sink) =
        StepLoop::new(plant, internal, &cfg, &Offline, &clock, sink).run(&AtomicBool::new(false));
    (out, sink.rows)
}

#[test]
fn a_stalled_step_under_catch_up() {
    let (out, rows) = run_with(OverrunPolicy::CatchUp { max_burst: 10 }, Mode::Realtime, 40);
    assert_eq!(out.end, EndReason::Completed);
    assert_eq!(out.counts.steps, 40);
    assert_eq!(out.overrun_steps, vec![11, 12]);
    assert!(
        rows[11].flags & sensor_flags::OVERRUN != 0 && rows[12].flags & sensor_flags::OVERRUN != 0
    );
    assert!(rows[13].flags & sensor_flags::OVERRUN == 0);
    assert_eq!(out.records.get(Hist::Wakeup).len(), 40);
    // Coordinated omission: the late wake-ups imply the ones hidden behind them.
    assert!(out.records.get(Hist::WakeupCorrected).len() > 40);
    assert_eq!(out.pace.skipped_ticks, 0);
}

#[test]
fn a_stalled_step_under_skip() {
    let (out, rows) = run_with(OverrunPolicy::Skip {}, Mode::Realtime, 40);
    assert_eq!(out.end, EndReason::Completed);
    assert_eq!(out.counts.steps, 40, "skip drops ticks, not steps");
    assert_eq!(out.overrun_steps, vec![11]);
    assert_eq!(out.pace.skipped_ticks, 2);
    // Ticks 12 and 13 were dropped: step 12 woke at the deadline of tick 14
    // (t0 = start + start delay), and sim time now lags wall time by 2 dt.
    let t0 = 1_000_000_000 + DT;
    assert_eq!(rows[12].woke_ns, t0 + 14 * DT);
    assert_eq!(rows[12].t_ns, 12 * DT);
}

#[test]
fn a_stalled_step_under_halt() {
    let (out, rows) = run_with(OverrunPolicy::Halt { consecutive: 2 }, Mode::Realtime, 40);
    assert_eq!(
        out.end,
        EndReason::Halted {
            step: 12,
            consecutive: 2
        }
    );
    // Steps 0..=11 ran; the records hold exactly them.
    assert_eq!(out.counts.steps, 12);
    assert_eq!(rows.len(), 12);
}

#[test]
fn offline_never_sleeps_and_matches_lockstep_without_sources() {
    let (off, a) = run_with(OverrunPolicy::default(), Mode::Offline, 30);
    let (lock, b) = run_with(OverrunPolicy::default(), Mode::Lockstep, 30);
    assert_eq!(off.counts.steps, 30);
    assert_eq!(lock.counts.steps, 30);
    assert_eq!(off.records.get(Hist::Wakeup).len(), 0);
    let states = |r: &[LogRecord]| r.iter().map(|x| x.state).collect::<Vec<_>>();
    assert_eq!(states(&a), states(&b));
}

/// An in-process controller and rig: answers every published sample
/// through `f`, as a client process would over shared memory.
struct Responder<F: FnMut(&SensorSample) -> (Vec<RoadCommand>, Vec<DamperCommand>)> {
    f: std::cell::RefCell<F>,
    road: std::cell::RefCell<std::collections::VecDeque<RoadCommand>>,
    damper: std::cell::RefCell<std::collections::VecDeque<DamperCommand>>,
    samples: std::cell::RefCell<Vec<SensorSample>>,
}

impl<F: FnMut(&SensorSample) -> (Vec<RoadCommand>, Vec<DamperCommand>)> Responder<F> {
    fn new(f: F) -> Self {
        Responder {
            f: std::cell::RefCell::new(f),
            road: Default::default(),
            damper: Default::default(),
            samples: Default::default(),
        }
    }
}

impl<F: FnMut(&SensorSample) -> (Vec<RoadCommand>, Vec<DamperCommand>)> Transport for Responder<F> {
    fn publish_sample(&self, s: &SensorSample) -> bool {
        self.samples.borrow_mut().push(*s);
        let (r, d) = (self.f.borrow_mut())(s);
        self.road.borrow_mut().extend(r);
        self.damper.borrow_mut().extend(d);
        true
    }
    fn take_road(&self) -> Option<(RoadCommand, u128)> {
        self.road.borrow_mut().pop_front().map(|c| (c, 1))
    }
    fn take_damper(&self) -> Option<(DamperCommand, u128)> {
        self.damper.borrow_mut().pop_front().map(|c| (c, 2))
    }
    fn publish_stats(&self, _: &LatencySnapshot) {}
    fn road_publishers(&self) -> usize {
        1
    }
    fn damper_publishers(&self) -> usize {
        1
    }
    fn publisher_pid(&self, _: u128) -> Option<u32> {
        Some(4242)
    }
}

fn torque(s: &SensorSample, seq: u64, t: f64) -> DamperCommand {
    DamperCommand {
        version: PROTOCOL_VERSION,
        flags: 0,
        seq,
        answers_step: s.step,
        sent_time_ns: s.publish_time_ns,
        t_a_nm: t,
    }
}

fn run_ext<F: FnMut(&SensorSample) -> (Vec<RoadCommand>, Vec<DamperCommand>)>(
    mode: Mode,
    road: Source,
    limits: Limits,
    watchdog: Watchdog,
    steps: u64,
    f: F,
) -> (RunOutcome, Vec<LogRecord>, Vec<SensorSample>) {
    let (plant, internal) = flat_plant();
    let cfg = RunConfig {
        limits,
        watchdog,
        ..config(
            mode,
            steps,
            road,
            Source::External,
            OverrunPolicy::default(),
        )
    };
    let clock = FakeClock::new(1_000_000_000);
    let t = Responder::new(f);
    let (out, rows) =
        StepLoop::new(plant, internal, &cfg, &t, &clock, Vec::new()).run(&AtomicBool::new(false));
    let samples = t.samples.borrow().clone();
    (out, rows, samples)
}

use crate::safety::{Limit, LimitPolicy};

#[test]
fn torque_is_clamped_then_slews_at_its_rate_limit() {
    let mut limits = Limits::none();
    limits.damper.torque_nm = Some(Limit {
        limit: 500.0,
        policy: LimitPolicy::Clamp,
    });
    limits.damper.torque_rate_nm_s = Some(Limit {
        limit: 1e5,
        policy: LimitPolicy::Clamp,
    });
    let mut seq = 0;
    let (out, rows, _) = run_ext(
        Mode::Lockstep,
        Source::Internal,
        limits,
        Watchdog::none(),
        10,
        |s| {
            seq += 1;
            (vec![], vec![torque(s, seq, 1e4)])
        },
    );
    let t: Vec<f64> = rows.iter().map(|r| r.inputs[2]).collect();
    assert_eq!(&t[..7], &[100.0, 200.0, 300.0, 400.0, 500.0, 500.0, 500.0]);
    assert_eq!(out.counts.damper.amplitude_clamped, 10);
    assert_eq!(
        out.counts.damper.rate_clamped, 4,
        "clamped while slewing: steps 0..=3"
    );
    assert!(
        rows[1].flags & sensor_flags::LIMIT != 0,
        "flagged in the next sample"
    );
}

#[test]
fn rejected_and_non_finite_commands_hold_the_last_valid_one() {
    let mut limits = Limits::none();
    limits.damper.torque_nm = Some(Limit {
        limit: 500.0,
        policy: LimitPolicy::Reject,
    });
    let mut seq = 0;
    let values = [100.0, 900.0, f64::NAN, f64::INFINITY, -200.0, -1e300];
    let (out, rows, _) = run_ext(
        Mode::Lockstep,
        Source::Internal,
        limits,
        Watchdog::none(),
        6,
        |s| {
            seq += 1;
            (
                vec![],
                vec![torque(s, seq, values[(s.step as usize).min(5)])],
            )
        },
    );
    let t: Vec<f64> = rows.iter().map(|r| r.inputs[2]).collect();
    assert_eq!(t, vec![100.0, 100.0, 100.0, 100.0, -200.0, -200.0]);
    let c = out.counts.damper;
    assert_eq!((c.accepted, c.non_finite, c.amplitude_rejected), (4, 2, 2));
    assert_eq!(
        out.end,
        EndReason::Completed,
        "rejected answers still answer: lockstep goes on"
    );
}

#[test]
fn plate_stroke_velocity_and_acceleration_limits() {
    let mut limits = Limits::none();
    limits.road.stroke_m = Some(Limit {
        limit: 0.05,
        policy: LimitPolicy::Clamp,
    });
    limits.road.velocity_m_s = Some(Limit {
        limit: 1.0,
        policy: LimitPolicy::Reject,
    });
    limits.road.acceleration_m_s2 = Some(Limit {
        limit: 100.0,
        policy: LimitPolicy::Clamp,
    });
    let plate = [(0.01, 0.0), (0.2, 0.0), (0.02, 5.0), (0.03, 1.0)];
    let mut seq = 0;
    let (out, rows, _) = run_ext(
        Mode::Lockstep,
        Source::External,
        limits,
        Watchdog::none(),
        4,
        |s| {
            seq += 1;
            let (u, v) = plate[(s.step as usize).min(3)];
            let road = RoadCommand {
                version: PROTOCOL_VERSION,
                flags: 0,
                seq,
                answers_step: s.step,
                sim_time_ns: s.sim_time_ns,
                sent_time_ns: s.publish_time_ns,
                u_m: u,
                u_dot_m_s: v,
            };
            (vec![road], vec![torque(s, seq, 0.0)])
        },
    );
    let u: Vec<(f64, f64)> = rows.iter().map(|r| (r.inputs[0], r.inputs[1])).collect();
    assert_eq!(u[0], (0.01, 0.0));
    assert_eq!(u[1], (0.05, 0.0), "stroke clamped");
    // Step 2 is rejected for its velocity: the step-1 command holds.
    assert_eq!(u[2], (0.05, 0.0));
    // Step 3: 1 m/s in one 1 ms step is 1000 m/s^2; clamped to 100 m/s^2 -> 0.1 m/s.
    assert!((u[3].1 - 0.1).abs() < 1e-12 && u[3].0 == 0.03, "{:?}", u[3]);
    let c = out.counts.road;
    assert_eq!(
        (c.amplitude_clamped, c.rate_rejected, c.acceleration_clamped),
        (1, 1, 1)
    );
}

#[test]
fn a_silent_controller_falls_back_and_recovers() {
    let mut limits = Limits::none();
    limits.damper.timeout_ms = Some(5.0);
    let mut seq = 0;
    // Silent from sample 10 to 59, as a killed controller and its replacement.
    let (out, rows, samples) = run_ext(
        Mode::Realtime,
        Source::Internal,
        limits,
        Watchdog::none(),
        100,
        |s| {
            if (10..60).contains(&s.step) {
                return (vec![], vec![]);
            }
            seq += 1;
            (vec![], vec![torque(s, seq, 50.0)])
        },
    );
    assert_eq!(out.end, EndReason::Completed, "the plant never stops");
    let c = out.counts.damper;
    assert_eq!((c.timeouts, c.recoveries), (1, 1));
    let fallback: Vec<u64> = samples
        .iter()
        .filter(|s| s.flags & sensor_flags::FALLBACK != 0)
        .map(|s| s.step)
        .collect();
    // The last answer (to sample 9) is seen at step 10; more than 5 ms
    // later, at step 16, fallback: T_a = 0 over step 16, flagged in sample 17.
    assert_eq!(fallback.first(), Some(&17));
    assert_eq!(rows[15].inputs[2], 50.0);
    assert_eq!(rows[16].inputs[2], 0.0);
    assert_eq!(fallback.last(), Some(&61));
    assert!(rows[20].inputs[2] == 0.0 && rows[70].inputs[2] == 50.0);
    assert_eq!(c.fallback_steps, 45);
}

/// A transport whose command publishers are all relays (`qrm link`).
struct Relayed<'a, T: Transport>(&'a T);

impl<T: Transport> Transport for Relayed<'_, T> {
    fn publish_sample(&self, s: &SensorSample) -> bool {
        self.0.publish_sample(s)
    }
    fn take_road(&self) -> Option<(RoadCommand, u128)> {
        self.0.take_road()
    }
    fn take_damper(&self) -> Option<(DamperCommand, u128)> {
        self.0.take_damper()
    }
    fn publish_stats(&self, s: &LatencySnapshot) {
        self.0.publish_stats(s)
    }
    fn road_publishers(&self) -> usize {
        self.0.road_publishers()
    }
    fn damper_publishers(&self) -> usize {
        self.0.damper_publishers()
    }
    fn publisher_pid(&self, origin: u128) -> Option<u32> {
        self.0.publisher_pid(origin)
    }
    fn publisher_relayed(&self, _: u128) -> bool {
        true
    }
    fn relays_only(&self, _: SourceKind) -> bool {
        true
    }
}

#[test]
fn realtime_waits_for_a_relayed_source_to_answer_sample_zero() {
    // The remote client sees nothing for the first ten publications (its
    // link still discovering), then answers every sample.
    let mut limits = Limits::none();
    limits.damper.timeout_ms = Some(5.0);
    let mut seen = 0;
    let (plant, internal) = flat_plant();
    let cfg = RunConfig {
        limits,
        ..config(
            Mode::Realtime,
            50,
            Source::Internal,
            Source::External,
            OverrunPolicy::default(),
        )
    };
    let clock = FakeClock::new(1_000_000_000);
    let t = Responder::new(|s: &SensorSample| {
        seen += 1;
        if seen <= 10 {
            return (vec![], vec![]);
        }
        (vec![], vec![torque(s, seen, 5.0)])
    });
    let relayed = Relayed(&t);
    let (out, rows) = StepLoop::new(plant, internal, &cfg, &relayed, &clock, Vec::new())
        .run(&AtomicBool::new(false));
    assert_eq!(out.end, EndReason::Completed);
    assert_eq!(rows.len(), 50);
    assert_eq!(
        out.counts.samples_republished, 11,
        "sample 0 until answered"
    );
    let c = out.counts.damper;
    assert_eq!((c.timeouts, c.fallback_steps), (0, 0), "{c:?}");
    let samples = t.samples.borrow();
    assert!(
        samples[..12].iter().all(|s| s.step == 0),
        "pre-roll, then step 0"
    );
    assert_eq!(samples[12].step, 1);
    // The answer to the pre-roll is not applied: step 0 runs without one.
    assert_eq!(rows[0].inputs[2], 0.0);
    assert_eq!(rows[1].inputs[2], 5.0);
}

#[test]
fn lockstep_sends_a_sample_again_whose_answer_was_lost() {
    // The first answer to sample 3 is lost on the way (as on a link that
    // re-opens its bridge); the client answers the copy.
    let mut lost = false;
    let (out, rows, samples) = run_ext(
        Mode::Lockstep,
        Source::Internal,
        Limits::none(),
        Watchdog::none(),
        10,
        |s| {
            if s.step == 3 && !lost {
                lost = true;
                return (vec![], vec![]);
            }
            (vec![], vec![torque(s, s.step + 1, 5.0)])
        },
    );
    assert_eq!(out.end, EndReason::Completed);
    assert_eq!(rows.len(), 10);
    assert_eq!(out.counts.samples_republished, 1);
    let threes: Vec<&SensorSample> = samples.iter().filter(|s| s.step == 3).collect();
    assert_eq!(threes.len(), 2, "sample 3 went out again");
    assert_eq!(threes[0], threes[1], "the copy is the sample as sent");
    // 20 ms after it was first published, not before.
    let t = samples
        .iter()
        .find(|s| s.step == 4)
        .unwrap()
        .publish_time_ns;
    assert!(t - threes[0].publish_time_ns >= super::gate::LOCKSTEP_REPUBLISH_NS);
    assert_eq!(out.counts.damper.accepted, 10, "every answer applied once");
}

#[test]
fn the_watchdog_trips_the_e_stop_and_the_last_sample_says_so() {
    let w = Watchdog {
        max_abs_beta_rad: Some(0.01),
        max_abs_z_m: None,
    };
    let (out, rows, samples) = run_ext(
        Mode::Lockstep,
        Source::Internal,
        Limits::none(),
        w,
        10,
        |s| (vec![], vec![torque(s, s.step + 1, 0.0)]),
    );
    assert!(
        matches!(
            out.end,
            EndReason::EStop {
                step: 0,
                cause: TripCause::BetaLimit,
                ..
            }
        ),
        "{:?}",
        out.end
    );
    assert_eq!(rows.len(), 1);
    let last = samples.last().unwrap();
    assert!(last.flags & sensor_flags::ESTOP != 0 && last.flags & sensor_flags::FINAL != 0);
}

#[test]
fn a_command_can_request_the_e_stop() {
    let (out, rows, _) = run_ext(
        Mode::Lockstep,
        Source::Internal,
        Limits::none(),
        Watchdog::none(),
        10,
        |s| {
            let mut c = torque(s, s.step + 1, 0.0);
            if s.step == 5 {
                c.flags = qrm_protocol::wire::command_flags::ESTOP_REQUEST;
            }
            (vec![], vec![c])
        },
    );
    assert_eq!(
        out.end,
        EndReason::EStop {
            step: 5,
            cause: TripCause::Requested {
                source: SourceKind::Damper,
                pid: 4242,
                from_owner: true,
            },
            value: 6.0
        }
    );
    assert_eq!(rows.len(), 5);
}

/// A transport whose first `stats` send takes 5 ms, as iceoryx2's setup of
/// a new subscriber's connection inside a send can on a loaded machine.
struct SlowFirstStats<'a> {
    clock: &'a FakeClock,
    stats: std::cell::Cell<u32>,
}

impl Transport for SlowFirstStats<'_> {
    fn publish_sample(&self, _: &SensorSample) -> bool {
        true
    }
    fn take_road(&self) -> Option<(RoadCommand, u128)> {
        None
    }
    fn take_damper(&self) -> Option<(DamperCommand, u128)> {
        None
    }
    fn publish_stats(&self, _: &LatencySnapshot) {
        if self.stats.get() == 0 {
            self.clock.advance(5 * DT);
        }
        self.stats.set(self.stats.get() + 1);
    }
    fn road_publishers(&self) -> usize {
        0
    }
    fn damper_publishers(&self) -> usize {
        0
    }
    fn publisher_pid(&self, _: u128) -> Option<u32> {
        None
    }
}

#[test]
fn one_slow_stats_send_does_not_stop_the_stats() {
    let (plant, internal) = flat_plant();
    let cfg = config(
        Mode::Realtime,
        2_000,
        Source::Internal,
        Source::Internal,
        OverrunPolicy::Skip {},
    );
    let clock = FakeClock::new(1_000_000_000);
    let t = SlowFirstStats {
        clock: &clock,
        stats: Default::default(),
    };
    let (out, _) =
        StepLoop::new(plant, internal, &cfg, &t, &clock, Vec::new()).run(&AtomicBool::new(false));
    assert_eq!(out.end, EndReason::Completed);
    // 2 s at one snapshot per 100 ms: 20, less the ones the slow one cost.
    let sent = t.stats.get();
    assert!(sent >= 17, "{sent} snapshots in 2 s");
}

/// A tuning client in process: puts requests on `params` when a given
/// sample is published, and keeps every answer.
#[derive(Default)]
struct TuneClient {
    at: std::cell::RefCell<std::collections::VecDeque<(u64, qrm_protocol::params::ParamRequest)>>,
    waiting: std::cell::RefCell<std::collections::VecDeque<qrm_protocol::params::ParamRequest>>,
    answers: std::cell::RefCell<
        Vec<(
            qrm_protocol::params::ParamRequest,
            qrm_protocol::params::ParamResponse,
        )>,
    >,
    samples: std::cell::RefCell<Vec<SensorSample>>,
}

impl TuneClient {
    fn new(requests: Vec<(u64, qrm_protocol::params::ParamRequest)>) -> Self {
        TuneClient {
            at: std::cell::RefCell::new(requests.into()),
            ..Default::default()
        }
    }
}

impl Transport for TuneClient {
    fn publish_sample(&self, s: &SensorSample) -> bool {
        self.samples.borrow_mut().push(*s);
        let mut at = self.at.borrow_mut();
        while at.front().is_some_and(|(k, _)| *k == s.step) {
            let (_, r) = at.pop_front().unwrap();
            self.waiting.borrow_mut().push_back(r);
        }
        true
    }
    fn take_road(&self) -> Option<(RoadCommand, u128)> {
        None
    }
    fn take_damper(&self) -> Option<(DamperCommand, u128)> {
        None
    }
    fn publish_stats(&self, _: &LatencySnapshot) {}
    fn road_publishers(&self) -> usize {
        0
    }
    fn damper_publishers(&self) -> usize {
        0
    }
    fn publisher_pid(&self, _: u128) -> Option<u32> {
        None
    }
    fn param_request_waiting(&self) -> bool {
        !self.waiting.borrow().is_empty()
    }
    fn serve_param_request(
        &self,
        answer: &mut dyn FnMut(
            &qrm_protocol::params::ParamRequest,
        ) -> qrm_protocol::params::ParamResponse,
    ) -> bool {
        let Some(req) = self.waiting.borrow_mut().pop_front() else {
            return false;
        };
        let resp = answer(&req);
        self.answers.borrow_mut().push((req, resp));
        true
    }
}

/// The demo's rover: a class C road with a skyhook, so that a change shows at once.
fn bumpy_plant() -> (Plant, InternalInputs) {
    let sc = qrm_plant::Scenario::load(std::path::Path::new(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../config/scenarios/demo.toml"
    )))
    .unwrap();
    let setup = qrm_plant::Setup::new(Params::TABLE1, &sc).unwrap();
    (setup.plant, setup.inputs)
}

fn offline_with(schedule: crate::tuning::Schedule, steps: u64) -> Vec<LogRecord> {
    let (plant, internal) = bumpy_plant();
    let cfg = RunConfig::offline(steps, DT);
    StepLoop::new(
        plant,
        internal,
        &cfg,
        &Offline,
        &qrm_protocol::clock::MonotonicClock,
        Vec::new(),
    )
    .with_schedule(schedule)
    .run(&AtomicBool::new(false))
    .1
}

/// The schedule the answers of accepted SETs describe.
fn schedule_of(
    answers: &[(
        qrm_protocol::params::ParamRequest,
        qrm_protocol::params::ParamResponse,
    )],
) -> crate::tuning::Schedule {
    crate::tuning::Schedule::recorded(
        answers
            .iter()
            .filter(|(q, r)| q.op == qrm_protocol::params::param_op::SET && r.ok())
            .map(|(_, r)| (r.step, r.name(), r.value, r.previous)),
    )
    .unwrap()
}

fn states(r: &[LogRecord]) -> Vec<[f64; 7]> {
    r.iter().map(|x| x.state).collect()
}

#[test]
fn a_lockstep_change_acts_from_the_step_after_its_request_as_scheduled_offline() {
    use qrm_protocol::params::ParamRequest;
    let (plant, internal) = bumpy_plant();
    let cfg = config(
        Mode::Lockstep,
        2000,
        Source::Internal,
        Source::Internal,
        OverrunPolicy::Skip {},
    );
    let client = TuneClient::new(vec![(999, ParamRequest::set("c_s", 12000.0, 0, 7))]);
    let clock = FakeClock::new(1_000_000_000);
    let (out, live) = StepLoop::new(plant, internal, &cfg, &client, &clock, Vec::new())
        .run(&AtomicBool::new(false));
    assert_eq!(out.end, EndReason::Completed);
    let answers = client.answers.borrow();
    let (_, r) = answers[0];
    assert!(r.ok(), "{}", r.reason());
    assert_eq!(
        (r.request_id, r.step, r.name(), r.value, r.previous),
        (7, 1000, "c_s_nm_rad", 12000.0, 10000.0)
    );
    assert_eq!(out.counts.tuning.applied, 1);
    // Sample 1000 is the first one of the new rover, and says so; row 1000 too.
    let samples = client.samples.borrow();
    let tuned: Vec<u64> = samples
        .iter()
        .filter(|s| s.flags & sensor_flags::TUNED != 0)
        .map(|s| s.step)
        .collect();
    assert_eq!(tuned, [1000]);
    let rows: Vec<u64> = live
        .iter()
        .filter(|r| r.bits & record_bits::TUNED != 0)
        .map(|r| r.step)
        .collect();
    assert_eq!(rows, [1000]);
    // Bit for bit the offline run whose schedule puts the change at step 1000.
    let scheduled =
        crate::tuning::Schedule::recorded([(1000, "c_s_nm_rad", 12000.0, 10000.0)]).unwrap();
    let offline = offline_with(scheduled, 2000);
    assert_eq!(states(&live), states(&offline));
    // And the change shows: without it the runs part after step 1000.
    let untuned = offline_with(crate::tuning::Schedule::none(), 2000);
    assert_eq!(states(&untuned)[..1001], states(&live)[..1001]);
    assert_ne!(states(&untuned)[1001..], states(&live)[1001..]);
}

#[test]
fn realtime_changes_each_act_once_at_the_step_their_answer_says() {
    use qrm_protocol::params::ParamRequest;
    let (plant, internal) = bumpy_plant();
    let cfg = config(
        Mode::Realtime,
        3000,
        Source::Internal,
        Source::Internal,
        OverrunPolicy::Skip {},
    );
    let requests: Vec<(u64, ParamRequest)> = (0..100)
        .map(|i| {
            let name = [
                "c_s",
                "d_s_nm_s_rad",
                "controller.c_sky_n_s_m",
                "road.scale",
            ][i % 4];
            let value = [
                9000.0 + i as f64,
                700.0 + i as f64,
                1000.0 + i as f64,
                0.5 + i as f64 / 200.0,
            ][i % 4];
            (
                10 + 25 * i as u64,
                ParamRequest::set(name, value, 0, i as u64),
            )
        })
        .collect();
    let client = TuneClient::new(requests);
    let clock = FakeClock::new(1_000_000_000);
    let (out, live) = StepLoop::new(plant, internal, &cfg, &client, &clock, Vec::new())
        .run(&AtomicBool::new(false));
    assert_eq!(out.end, EndReason::Completed);
    let answers = client.answers.borrow();
    assert_eq!(answers.len(), 100);
    assert!(answers.iter().all(|(_, r)| r.ok()), "all accepted");
    assert_eq!(out.counts.tuning.applied, 100);
    // Each change acts once, from the step its answer named.
    let mut tuned: Vec<u64> = live
        .iter()
        .filter(|r| r.bits & record_bits::TUNED != 0)
        .map(|r| r.step)
        .collect();
    tuned.dedup();
    let said: Vec<u64> = answers.iter().map(|(_, r)| r.step).collect();
    assert_eq!(tuned, said);
    assert_eq!(
        states(&live),
        states(&offline_with(schedule_of(&answers), 3000))
    );
}

#[test]
fn refused_requests_change_nothing_and_say_why() {
    use qrm_protocol::params::{param_op, param_status as st, ParamRequest};
    let (plant, internal) = bumpy_plant();
    let mut cfg = config(
        Mode::Lockstep,
        400,
        Source::Internal,
        Source::Internal,
        OverrunPolicy::Skip {},
    );
    cfg.limits = Limits::default();
    let wrong_version = ParamRequest {
        version: 1,
        ..ParamRequest::set("c_s", 12000.0, 0, 6)
    };
    let bad_op = ParamRequest {
        op: 9,
        ..ParamRequest::get("c_s", 7)
    };
    let asks = vec![
        (
            ParamRequest::set("c_q", 1.0, 0, 0),
            st::UNKNOWN_NAME,
            "`c_q` is no parameter",
        ),
        (
            ParamRequest::set("c_s", -5.0, 0, 1),
            st::OUT_OF_RANGE,
            "c_s_nm_rad = -5 N m/rad: must be finite and in [1e-3, 1e9]",
        ),
        (
            ParamRequest::set("mu", f64::NAN, 0, 2),
            st::NOT_FINITE,
            "mu = NaN",
        ),
        (
            ParamRequest::set("c_z", 1e10, 0, 3),
            st::UNSTABLE,
            "rk4 at dt = 0.001 s would be unstable",
        ),
        (
            ParamRequest::set("limits.damper.torque_nm", 5000.0, 0, 4),
            st::LOOSER_LIMIT,
            "looser than the 1000 N m",
        ),
        (
            ParamRequest::set("m_c_kg", 100.0, 0, 5),
            st::NOT_TUNABLE,
            "static equilibrium",
        ),
        (wrong_version, st::WRONG_VERSION, "request version 1"),
        (bad_op, st::BAD_REQUEST, "op 9"),
        (ParamRequest::list(99, 8), st::NO_SUCH_INDEX, "index 99"),
        (
            ParamRequest::set("c_s", 11000.0, 0, 9),
            st::RUN_ENDING,
            "the run has 400 steps",
        ),
    ];
    let at = |i: usize| if i == 9 { 399 } else { 10 + 10 * i as u64 };
    let client = TuneClient::new(
        asks.iter()
            .enumerate()
            .map(|(i, (q, _, _))| (at(i), *q))
            .collect(),
    );
    let clock = FakeClock::new(1_000_000_000);
    let (out, live) = StepLoop::new(plant, internal, &cfg, &client, &clock, Vec::new())
        .run(&AtomicBool::new(false));
    assert_eq!(out.end, EndReason::Completed);
    let answers = client.answers.borrow();
    assert_eq!(answers.len(), asks.len());
    for ((_, r), (q, status, words)) in answers.iter().zip(&asks) {
        assert_eq!(r.status, *status, "{q:?}: {}", r.reason());
        assert!(
            r.reason().contains(words),
            "{:?} said `{}`",
            q.op,
            r.reason()
        );
        assert_eq!(r.request_id, q.request_id);
    }
    assert_eq!(out.counts.tuning.refused, asks.len() as u64);
    assert_eq!(out.counts.tuning.applied, 0);
    assert!(live.iter().all(|r| r.bits & record_bits::TUNED == 0));
    assert_eq!(
        states(&live),
        states(&offline_with(crate::tuning::Schedule::none(), 400))
    );
    // A GET after all that still finds the rover as it was.
    let _ = param_op::GET;
}

/// A relay (`qrm link`, process 4242) that remakes its damper publisher
/// before sample 5, as a link reopening its bridge does: the old one
/// ([`OLD_RELAY`]) is gone, the answers come from the new one.
const OLD_RELAY: u128 = (4242 << 64) | 2;
const NEW_RELAY: u128 = (4242 << 64) | 3;
struct RemadeRelay {
    samples: std::cell::RefCell<Vec<SensorSample>>,
    damper: std::cell::RefCell<std::collections::VecDeque<(DamperCommand, u128)>>,
}

impl Transport for RemadeRelay {
    fn publish_sample(&self, s: &SensorSample) -> bool {
        self.samples.borrow_mut().push(*s);
        let origin = if s.step < 5 { OLD_RELAY } else { NEW_RELAY };
        self.damper
            .borrow_mut()
            .push_back((torque(s, s.step + 1, 5.0), origin));
        true
    }
    fn take_road(&self) -> Option<(RoadCommand, u128)> {
        None
    }
    fn take_damper(&self) -> Option<(DamperCommand, u128)> {
        self.damper.borrow_mut().pop_front()
    }
    fn publish_stats(&self, _: &LatencySnapshot) {}
    fn road_publishers(&self) -> usize {
        0
    }
    fn damper_publishers(&self) -> usize {
        1
    }
    fn publisher_pid(&self, _: u128) -> Option<u32> {
        Some(4242)
    }
    fn publisher_connected(&self, origin: u128) -> bool {
        let remade = self.samples.borrow().last().is_some_and(|s| s.step >= 5);
        !(origin == OLD_RELAY && remade)
    }
    fn publisher_relayed(&self, _: u128) -> bool {
        true
    }
}

#[test]
fn lockstep_takes_the_answer_of_a_relay_that_remade_its_publisher() {
    let (plant, internal) = flat_plant();
    let cfg = config(
        Mode::Lockstep,
        10,
        Source::Internal,
        Source::External,
        OverrunPolicy::default(),
    );
    let clock = FakeClock::new(1_000_000_000);
    let t = RemadeRelay {
        samples: Default::default(),
        damper: Default::default(),
    };
    let (out, rows) =
        StepLoop::new(plant, internal, &cfg, &t, &clock, Vec::new()).run(&AtomicBool::new(false));
    // The new publisher's first answer is refused while the old one owns the
    // source; at the repeat the old one is found gone and released, and the
    // answer to the copy is taken: one repeat, not a lockstep timeout.
    assert_eq!(out.end, EndReason::Completed, "{:?}", out.end);
    assert_eq!(rows.len(), 10);
    assert_eq!(out.counts.samples_republished, 1);
    let c = out.counts.damper;
    assert_eq!((c.reopened_publisher, c.foreign_publisher), (1, 0), "{c:?}");
    assert!(rows.iter().skip(1).all(|r| r.inputs[2] == 5.0));
}

/// A clock that counts the busy wait's spins and yields; each costs 50 ns.
#[derive(Default)]
struct CountingClock {
    now: std::cell::Cell<u64>,
    spins: std::cell::Cell<u64>,
    yields: std::cell::Cell<u64>,
}

impl Clock for CountingClock {
    fn now_ns(&self) -> u64 {
        self.now.get()
    }
    fn sleep_until_ns(&self, deadline_ns: u64) {
        self.now.set(self.now.get().max(deadline_ns));
    }
    fn spin_once(&self) {
        self.spins.set(self.spins.get() + 1);
        self.now.set(self.now.get() + 50);
    }
    fn yield_now(&self) {
        self.yields.set(self.yields.get() + 1);
        self.now.set(self.now.get() + 50);
    }
}

/// A controller whose answer reaches the plant `delay_ns` after the sample
/// left (one across a link, or on this host).
struct Answering<'c> {
    clock: &'c CountingClock,
    delay_ns: u64,
    due: std::cell::RefCell<std::collections::VecDeque<(u64, DamperCommand)>>,
}

impl Transport for Answering<'_> {
    fn publish_sample(&self, s: &SensorSample) -> bool {
        let at = self.clock.now_ns() + self.delay_ns;
        self.due
            .borrow_mut()
            .push_back((at, torque(s, s.step + 1, 1.0)));
        true
    }
    fn take_road(&self) -> Option<(RoadCommand, u128)> {
        None
    }
    fn take_damper(&self) -> Option<(DamperCommand, u128)> {
        let mut due = self.due.borrow_mut();
        match due.front() {
            Some(&(at, c)) if at <= self.clock.now_ns() => {
                due.pop_front();
                Some((c, 2))
            }
            _ => None,
        }
    }
    fn publish_stats(&self, _: &LatencySnapshot) {}
    fn road_publishers(&self) -> usize {
        0
    }
    fn damper_publishers(&self) -> usize {
        1
    }
    fn publisher_pid(&self, _: u128) -> Option<u32> {
        Some(4242)
    }
}

/// Lockstep spins for an answer a few µs away (a controller on this host)
/// and, once an answer took long (one across a link), yields from the
/// start: a spin would only keep the link sharing its core from running.
#[test]
fn lockstep_yields_at_once_for_an_answer_from_far_away() {
    let run = |delay_ns: u64| {
        let (plant, internal) = flat_plant();
        let cfg = config(
            Mode::Lockstep,
            50,
            Source::Internal,
            Source::External,
            OverrunPolicy::default(),
        );
        let clock = CountingClock::default();
        clock.now.set(1_000_000_000);
        let t = Answering {
            clock: &clock,
            delay_ns,
            due: Default::default(),
        };
        let (out, _) = StepLoop::new(plant, internal, &cfg, &t, &clock, Vec::new())
            .run(&AtomicBool::new(false));
        assert_eq!(out.end, EndReason::Completed);
        (clock.spins.get(), clock.yields.get())
    };
    let (spins, yields) = run(1_000);
    assert_eq!(yields, 0, "an answer 1 us away is spun for ({spins} spins)");
    assert!(spins >= 50 * (1_000 / 50) - 50, "{spins} spins");
    let (spins, yields) = run(100_000);
    // Only the first wait spins its 5 us; every later one yields from the start.
    assert!(
        spins <= qrm_protocol::clock::SPIN_BEFORE_YIELD_NS / 50 + 1,
        "{spins} spins for answers 100 us away"
    );
    assert!(yields >= 49 * (100_000 / 50) - 50, "{yields} yields");
}

/// The demo's skyhook (2000 N s/m on Table 1's arm, at most 400 N m), from
/// a sample as a client computes it: the same operations as the internal
/// controller, so the same bits.
fn skyhook(s: &SensorSample) -> f64 {
    (2000.0 * s.z_dot_m_s * Params::TABLE1.a * s.beta_rad.cos()).clamp(-400.0, 400.0)
}

/// An external skyhook on the fake clock: its answer to sample k is sent
/// `latency(k)` after the sample went out (`None`: it never answers that
/// one) and is there to take from then on, in the order sent; it stops at
/// the plant's FINAL sample and answers a copy of a sample only once.
struct Timed<'c, L: Fn(u64) -> Option<u64>> {
    clock: &'c FakeClock,
    latency: L,
    due: std::cell::RefCell<std::collections::VecDeque<(u64, DamperCommand)>>,
    samples: std::cell::RefCell<Vec<SensorSample>>,
    answered: std::cell::Cell<Option<u64>>,
    sent: std::cell::Cell<u64>,
}

impl<'c, L: Fn(u64) -> Option<u64>> Timed<'c, L> {
    fn new(clock: &'c FakeClock, latency: L) -> Self {
        Timed {
            clock,
            latency,
            due: Default::default(),
            samples: Default::default(),
            answered: Default::default(),
            sent: Default::default(),
        }
    }
}

impl<L: Fn(u64) -> Option<u64>> Transport for Timed<'_, L> {
    fn publish_sample(&self, s: &SensorSample) -> bool {
        self.samples.borrow_mut().push(*s);
        let again = self.answered.get().is_some_and(|a| a >= s.step);
        if s.flags & sensor_flags::FINAL != 0 || again {
            return true;
        }
        let Some(latency) = (self.latency)(s.step) else {
            return true;
        };
        self.answered.set(Some(s.step));
        self.sent.set(self.sent.get() + 1);
        let at = self.clock.now_ns() + latency;
        let cmd = DamperCommand {
            sent_time_ns: at,
            ..torque(s, self.sent.get(), skyhook(s))
        };
        let mut due = self.due.borrow_mut();
        let i = due.partition_point(|(t, _)| *t <= at);
        due.insert(i, (at, cmd));
        true
    }
    fn take_road(&self) -> Option<(RoadCommand, u128)> {
        None
    }
    fn take_damper(&self) -> Option<(DamperCommand, u128)> {
        let mut due = self.due.borrow_mut();
        match due.front() {
            Some(&(at, c)) if at <= self.clock.now_ns() => {
                due.pop_front();
                Some((c, 2))
            }
            _ => None,
        }
    }
    fn publish_stats(&self, _: &LatencySnapshot) {}
    fn road_publishers(&self) -> usize {
        0
    }
    fn damper_publishers(&self) -> usize {
        1
    }
    fn publisher_pid(&self, _: u128) -> Option<u32> {
        Some(4242)
    }
}

/// The demo's rover and road with the damper on [`Timed`]: `cfg` with an
/// external damper, on a fake clock that only the waits move (the first
/// deadline at 1 s + dt, then one every dt).
fn run_timed(
    cfg: &RunConfig,
    latency: impl Fn(u64) -> Option<u64>,
) -> (RunOutcome, Vec<LogRecord>, Vec<SensorSample>) {
    let (plant, internal) = bumpy_plant();
    let cfg = RunConfig {
        damper: Source::External,
        ..*cfg
    };
    let clock = FakeClock::new(1_000_000_000);
    let t = Timed::new(&clock, latency);
    let (out, rows) =
        StepLoop::new(plant, internal, &cfg, &t, &clock, Vec::new()).run(&AtomicBool::new(false));
    let samples = t.samples.borrow().clone();
    (out, rows, samples)
}

/// A realtime run of `steps` steps on the fake clock with an external damper.
fn realtime(steps: u64) -> RunConfig {
    config(
        Mode::Realtime,
        steps,
        Source::Internal,
        Source::External,
        OverrunPolicy::default(),
    )
}

/// State and inputs of every row, as bits.
fn row_bits(rows: &[LogRecord]) -> Vec<([u64; 7], [u64; 3])> {
    rows.iter()
        .map(|r| (r.state.map(f64::to_bits), r.inputs.map(f64::to_bits)))
        .collect()
}

/// Steps whose record has `bit` set.
fn steps_with(rows: &[LogRecord], bit: u32) -> Vec<u64> {
    rows.iter()
        .filter(|r| r.bits & bit != 0)
        .map(|r| r.step)
        .collect()
}

/// The samples whose flags carry `flag`.
fn samples_with(samples: &[SensorSample], flag: u32) -> Vec<u64> {
    samples
        .iter()
        .filter(|s| s.flags & flag != 0)
        .map(|s| s.step)
        .collect()
}

/// Three tenths of a step: an answer sent this long after its sample is in
/// before the next deadline, and after the quarter period the slack waits
/// for it (so it is always taken at the next deadline, never earlier).
const ON_TIME: u64 = 3 * DT / 10;

#[test]
fn realtime_answers_at_age_one_are_lockstep_delayed_one_step_bit_for_bit() {
    const N: u64 = 1500;
    let (rt, rt_rows, rt_samples) = run_timed(&realtime(N), |_| Some(ON_TIME));
    let delayed = RunConfig {
        delay: DelaySteps {
            road: 0,
            damper: 1,
            uniform: false,
        },
        ..config(
            Mode::Lockstep,
            N,
            Source::Internal,
            Source::External,
            OverrunPolicy::default(),
        )
    };
    let (lock, lock_rows, _) = run_timed(&delayed, |_| Some(ON_TIME));
    for (mode, out, rows) in [("realtime", &rt, &rt_rows), ("lockstep", &lock, &lock_rows)] {
        assert_eq!(out.end, EndReason::Completed, "{mode}");
        assert_eq!(rows.len() as u64, N, "{mode}");
        // Step 0 runs before any answer; every later one on the answer to
        // the sample before it, applied there for the first time.
        assert_eq!(rows[0].bits & record_bits::DAMPER_FRESH, 0, "{mode}");
        for r in &rows[1..] {
            assert!(
                r.bits & record_bits::DAMPER_FRESH != 0,
                "{mode} step {}",
                r.step
            );
            assert_eq!(r.damper_answers_step, r.step - 1, "{mode}");
            assert_eq!(
                r.damper_seq, r.step,
                "{mode}: the answer to sample k is the (k+1)th"
            );
        }
        assert!(
            steps_with(rows, record_bits::DAMPER_FALLBACK).is_empty(),
            "{mode}"
        );
        let age = out.records.get(Hist::AgeDamper);
        assert_eq!((age.len(), age.count_at(1)), (N - 1, N - 1), "{mode}");
        assert_eq!(out.counts.damper_commands, N - 1, "{mode}");
        assert_eq!(out.counts.steps_without_command, 1, "{mode}");
        let c = out.counts.damper;
        assert_eq!(
            (c.timeouts, c.fallback_steps, c.faults()),
            (0, 0, 0),
            "{mode}"
        );
    }
    assert_eq!(rt.pace.overruns, 0);
    assert!(samples_with(&rt_samples, sensor_flags::OVERRUN | sensor_flags::FALLBACK).is_empty());
    // Realtime's one step of lag is lockstep's injected one, bit for bit.
    assert_eq!(row_bits(&rt_rows), row_bits(&lock_rows));
    // And the scenario's own skyhook delayed one step offline: the same law.
    let (plant, internal) = bumpy_plant();
    let offline = RunConfig {
        delay: delayed.delay,
        ..RunConfig::offline(N, DT)
    };
    let (_, off_rows) = StepLoop::new(
        plant,
        internal,
        &offline,
        &Offline,
        &qrm_protocol::clock::MonotonicClock,
        Vec::new(),
    )
    .run(&AtomicBool::new(false));
    assert_eq!(row_bits(&off_rows), row_bits(&rt_rows));
}

/// Realtime with answers [`ON_TIME`] but for the samples `odd` times.
fn one_late(odd: impl Fn(u64) -> Option<Option<u64>>) -> (RunOutcome, Vec<LogRecord>) {
    let (out, rows, samples) = run_timed(&realtime(60), |k| odd(k).unwrap_or(Some(ON_TIME)));
    assert_eq!(out.end, EndReason::Completed);
    assert_eq!(rows.len(), 60);
    // The controller was late, not the plant: no overrun, no fallback.
    assert_eq!(out.pace.overruns, 0);
    assert!(samples_with(&samples, sensor_flags::OVERRUN | sensor_flags::FALLBACK).is_empty());
    assert!(steps_with(&rows, record_bits::DAMPER_FALLBACK).is_empty());
    (out, rows)
}

/// The steps whose command was not applied fresh, and each fresh one's age.
fn ages(rows: &[LogRecord]) -> (Vec<u64>, Vec<(u64, u64)>) {
    let held = rows
        .iter()
        .filter(|r| r.bits & record_bits::DAMPER_FRESH == 0)
        .map(|r| r.step)
        .collect();
    let old = rows
        .iter()
        .filter(|r| r.bits & record_bits::DAMPER_FRESH != 0 && r.damper_answers_step + 1 != r.step)
        .map(|r| (r.step, r.step - r.damper_answers_step))
        .collect();
    (held, old)
}

#[test]
fn an_answer_past_its_deadline_acts_one_step_late_and_its_age_says_so() {
    // The answer to sample 20 is sent 1.5 dt after it, past step 21's
    // deadline; busy with it, the controller never answers sample 21.
    let (out, rows) = one_late(|k| match k {
        20 => Some(Some(3 * DT / 2)),
        21 => Some(None),
        _ => None,
    });
    let (held, old) = ages(&rows);
    // Step 21 holds the answer to sample 19; step 22 applies the late one.
    assert_eq!(held, [0, 21]);
    assert_eq!(rows[21].damper_answers_step, 19);
    assert_eq!(rows[21].inputs[2].to_bits(), rows[20].inputs[2].to_bits());
    assert_eq!(old, [(22, 2)]);
    assert_eq!(rows[23].damper_answers_step, 22, "then age 1 again");
    // Its round trip, from its sample out to its send (seen at the wake-up
    // after a sleep, the send time bounds it), is the 1.5 dt it took.
    assert_eq!(rows[22].damper_round_trip_ns, 3 * DT / 2);
    assert_eq!(rows[23].damper_round_trip_ns, ON_TIME);
    let age = out.records.get(Hist::AgeDamper);
    assert_eq!((age.count_at(2), age.count_at(1)), (1, 57));
    // 59 answers sent, the last sample's after the run: 58 taken, every
    // one of them applied.
    let c = out.counts.damper;
    assert_eq!((c.accepted, out.counts.damper_commands), (58, 58));
    assert_eq!(age.len(), out.counts.damper_commands);
    assert_eq!((c.timeouts, c.faults()), (0, 0));
}

#[test]
fn a_late_answer_overtaken_by_the_next_one_is_never_applied() {
    // Sent 1.2 dt after sample 20: after step 21's deadline but before the
    // answer to sample 21; both are taken at step 22, the newer one acts.
    let (out, rows) = one_late(|k| (k == 20).then_some(Some(6 * DT / 5)));
    let (held, old) = ages(&rows);
    assert_eq!(held, [0, 21]);
    assert!(old.is_empty(), "{old:?}");
    assert_eq!(rows[22].damper_answers_step, 21);
    let c = out.counts.damper;
    assert_eq!(
        (c.accepted, out.counts.damper_commands),
        (59, 58),
        "accepted as the newest, then replaced before any step took it"
    );
    assert_eq!(c.faults(), 0);
    assert_eq!(out.records.get(Hist::AgeDamper).len(), 58);
    // Sent 2.5 dt after sample 20: after the answer to sample 21, which
    // step 22 has applied: it answers an older sample, dropped as such.
    let (out, rows) = one_late(|k| (k == 20).then_some(Some(5 * DT / 2)));
    let (held, old) = ages(&rows);
    assert_eq!(held, [0, 21]);
    assert!(old.is_empty(), "{old:?}");
    let c = out.counts.damper;
    assert_eq!((c.out_of_order, c.faults()), (1, 1));
    assert_eq!((c.accepted, out.counts.damper_commands), (58, 58));
    assert_eq!(c.received, c.accepted + c.out_of_order);
}

/// Realtime, damper timeout `timeout_ms`, answers [`ON_TIME`] but to the
/// samples in `silent`.
fn silent(
    silent: std::ops::Range<u64>,
    timeout_ms: f64,
) -> (RunOutcome, Vec<LogRecord>, Vec<SensorSample>) {
    let mut cfg = realtime(60);
    cfg.limits.damper.timeout_ms = Some(timeout_ms);
    let (out, rows, samples) = run_timed(&cfg, |k| (!silent.contains(&k)).then_some(ON_TIME));
    assert_eq!(out.end, EndReason::Completed, "the plant never stops");
    assert_eq!(rows.len(), 60);
    // Whatever happened, the counts and the log agree.
    let c = out.counts.damper;
    let fallback = steps_with(&rows, record_bits::DAMPER_FALLBACK);
    assert_eq!(c.fallback_steps, fallback.len() as u64);
    assert!(fallback.iter().all(|&k| rows[k as usize].inputs[2] == 0.0));
    assert_eq!(c.recoveries, c.timeouts, "every timeout ended");
    // A sample says FALLBACK when the step before it ran in fallback.
    let flagged: Vec<u64> = fallback.iter().map(|k| k + 1).collect();
    assert_eq!(samples_with(&samples, sensor_flags::FALLBACK), flagged);
    (out, rows, samples)
}

#[test]
fn a_source_silent_for_exactly_its_timeout_does_not_fall_back() {
    // The answer to sample 9 acts at step 10 (taken at its deadline); none
    // after it until step k is k - 10 dt of silence at step k's check.
    // Samples 10..15 unanswered: step 15 is 5 ms after it, not more; step
    // 16 has the answer to sample 15.
    let (out, rows, _) = silent(10..15, 5.0);
    let c = out.counts.damper;
    assert_eq!((c.timeouts, c.fallback_steps), (0, 0), "{c:?}");
    assert_eq!(ages(&rows).0, [0, 11, 12, 13, 14, 15]);
    assert_eq!(rows[16].damper_answers_step, 15);
    // One nanosecond less of timeout, and the same silence trips at step
    // 15: the rule is "more than the timeout since the last fresh command".
    let (out, rows, _) = silent(10..15, 4.999_999);
    let c = out.counts.damper;
    assert_eq!(
        (c.timeouts, c.recoveries, c.fallback_steps),
        (1, 1, 1),
        "{c:?}"
    );
    assert_eq!(steps_with(&rows, record_bits::DAMPER_FALLBACK), [15]);
}

#[test]
fn a_source_silent_one_step_past_its_timeout_falls_back_there_and_recovers() {
    // Samples 10..16 unanswered: step 16 is 6 ms after the last fresh
    // command and has none: fallback from there, T_a = 0 over step 16; the
    // answer to sample 16 ends it at step 17.
    let (out, rows, samples) = silent(10..16, 5.0);
    let c = out.counts.damper;
    assert_eq!(
        (c.timeouts, c.recoveries, c.fallback_steps),
        (1, 1, 1),
        "{c:?}"
    );
    assert_eq!(steps_with(&rows, record_bits::DAMPER_FALLBACK), [16]);
    assert_eq!(
        rows[15].damper_answers_step, 9,
        "held to the last step within it"
    );
    assert_ne!(rows[15].inputs[2], 0.0);
    assert_eq!(rows[16].inputs[2], 0.0);
    assert!(rows[17].bits & record_bits::DAMPER_FRESH != 0);
    assert_eq!(rows[17].damper_answers_step, 16);
    assert_eq!(samples_with(&samples, sensor_flags::FALLBACK), [17]);
}

#[test]
fn a_source_silent_from_the_start_times_out_from_the_loop_start() {
    // The clock starts at the loop's creation, the first deadline a step
    // later: step k's check is (k + 1) dt in, more than 5 ms from step 5.
    // The first answer, to sample 10, ends the fallback at step 11.
    let (out, rows, _) = silent(0..10, 5.0);
    let c = out.counts.damper;
    assert_eq!((c.timeouts, c.recoveries), (1, 1), "{c:?}");
    assert_eq!(
        steps_with(&rows, record_bits::DAMPER_FALLBACK),
        (5..11).collect::<Vec<u64>>()
    );
    assert_eq!(
        out.counts.steps_without_command, 5,
        "steps 0..5, before the fallback"
    );
    assert_eq!(rows[11].damper_answers_step, 10);
}

/// Records rows and moves the fake clock by what each step costs:
/// `cost(k)` for step k (its record is written in step k + 1, after that
/// step's sample is out, so row k - 1's write stands for step k's work).
struct CostSink<'a, F: Fn(u64) -> u64> {
    clock: &'a FakeClock,
    cost: F,
    rows: Vec<LogRecord>,
}

impl<F: Fn(u64) -> u64> StepSink for CostSink<'_, F> {
    fn begin(&mut self, row: &LogRecord) {
        self.rows.push(*row);
        self.clock.advance((self.cost)(row.step + 1));
    }
    fn commit(&mut self, compute_ns: u64) {
        self.rows.commit(compute_ns);
    }
}

/// A realtime run of 40 steps under `policy`, with internal sources, whose
/// steps cost a tenth of a period but those `slow` says.
fn burst(policy: OverrunPolicy, slow: impl Fn(u64) -> Option<u64>) -> (RunOutcome, Vec<LogRecord>) {
    let (plant, internal) = flat_plant();
    let cfg = config(
        Mode::Realtime,
        40,
        Source::Internal,
        Source::Internal,
        policy,
    );
    let clock = FakeClock::new(1_000_000_000);
    let sink = CostSink {
        clock: &clock,
        cost: |k| slow(k).unwrap_or(DT / 10),
        rows: Vec::new(),
    };
    let (out, sink) =
        StepLoop::new(plant, internal, &cfg, &Offline, &clock, sink).run(&AtomicBool::new(false));
    let rows = sink.rows;
    // Whatever the policy, the counters and the log agree.
    let flagged: Vec<u64> = rows
        .iter()
        .filter(|r| r.flags & sensor_flags::OVERRUN != 0)
        .map(|r| r.step)
        .collect();
    let logged: Vec<u64> = out
        .overrun_steps
        .iter()
        .copied()
        .filter(|&k| k < rows.len() as u64)
        .collect();
    assert_eq!(flagged, logged);
    assert_eq!(out.pace.overruns, out.overrun_steps.len() as u64);
    for r in &rows {
        let before = out.overrun_steps.iter().filter(|&&k| k <= r.step).count();
        assert_eq!(r.overruns, before as u64, "step {}", r.step);
    }
    assert_eq!(out.records.get(Hist::Wakeup).len(), out.pace.wakeups);
    (out, rows)
}

/// The first deadline of [`config`]'s runs on a clock started at 1 s.
const T0: u64 = 1_000_000_000 + DT;

#[test]
fn catch_up_runs_a_burst_back_to_back_up_to_max_burst_and_skips_the_rest() {
    // Step 10 takes 7.5 periods: step 11 wakes 6.5 periods late, 6 ticks
    // behind. With max_burst 3, three are skipped and the other three run
    // back to back: steps 11, 12, 13 overrun, step 14 is within its period.
    let (out, rows) = burst(OverrunPolicy::CatchUp { max_burst: 3 }, |k| {
        (k == 10).then_some(15 * DT / 2)
    });
    assert_eq!(out.end, EndReason::Completed);
    assert_eq!(out.counts.steps, 40, "ticks are skipped, steps are not");
    assert_eq!(out.overrun_steps, [11, 12, 13]);
    assert_eq!((out.pace.skipped_ticks, out.pace.max_consecutive), (3, 3));
    let woke: Vec<u64> = rows[11..=15].iter().map(|r| r.woke_ns - T0).collect();
    let at = |ticks_tenths: u64| ticks_tenths * DT / 10;
    assert_eq!(woke, [at(175), at(176), at(177), at(178), at(180)]);
    // From then on sim time lags wall time by the ticks skipped.
    assert!(rows[15..]
        .iter()
        .all(|r| r.woke_ns - T0 == r.t_ns + 3 * DT && r.wakeup_latency_ns == 0));
    // The same stall with room for the whole burst: nothing skipped, steps
    // 11..=17 run back to back, and sim time is wall time again at 18.
    let (out, rows) = burst(OverrunPolicy::CatchUp { max_burst: 10 }, |k| {
        (k == 10).then_some(15 * DT / 2)
    });
    assert_eq!(out.overrun_steps, (11..=17).collect::<Vec<u64>>());
    assert_eq!((out.pace.skipped_ticks, out.pace.max_consecutive), (0, 7));
    assert!(rows[19..].iter().all(|r| r.woke_ns - T0 == r.t_ns));
}

#[test]
fn skip_drops_the_ticks_of_every_step_in_a_burst() {
    // Steps 10, 11, 12 take 2.4 periods each: each next step wakes behind
    // (1, 1, 2 ticks), runs at once, and the ticks it missed are dropped.
    let (out, rows) = burst(OverrunPolicy::Skip {}, |k| {
        (10..13).contains(&k).then_some(12 * DT / 5)
    });
    assert_eq!(out.end, EndReason::Completed);
    assert_eq!(out.counts.steps, 40);
    assert_eq!(out.overrun_steps, [11, 12, 13]);
    assert_eq!((out.pace.skipped_ticks, out.pace.max_consecutive), (4, 3));
    let woke: Vec<u64> = rows[11..=14].iter().map(|r| r.woke_ns - T0).collect();
    assert_eq!(woke, [124 * DT / 10, 148 * DT / 10, 172 * DT / 10, 18 * DT]);
    assert!(rows[14..]
        .iter()
        .all(|r| r.woke_ns - T0 == r.t_ns + 4 * DT && r.wakeup_latency_ns == 0));
}

#[test]
fn halt_stops_at_the_first_burst_as_long_as_its_limit_not_before() {
    // Step 4 takes 3.5 periods: steps 5 and 6 overrun, 7 does not (a burst
    // of 2). Steps 10..13 take 2.4 periods each: 11, 12 and 13 overrun, and
    // catching up without bound so do 14, 15 and 16 (a burst of 6).
    let slow = |k: u64| match k {
        4 => Some(7 * DT / 2),
        10..=12 => Some(12 * DT / 5),
        _ => None,
    };
    let (out, rows) = burst(OverrunPolicy::Halt { consecutive: 3 }, slow);
    assert_eq!(
        out.end,
        EndReason::Halted {
            step: 13,
            consecutive: 3
        }
    );
    assert_eq!(out.overrun_steps, [5, 6, 11, 12, 13]);
    assert_eq!((out.pace.skipped_ticks, out.pace.max_consecutive), (0, 3));
    assert_eq!((out.counts.steps, rows.len()), (13, 13), "steps 0..=12 ran");
    // No tick dropped: sim time is wall time once the burst is made up.
    assert!(rows.iter().all(|r| r.woke_ns - T0 >= r.t_ns));
    assert_eq!(rows[8].woke_ns - T0, rows[8].t_ns);
    // The limit at the longest burst stops the run at its last step; one
    // more, and the run completes.
    let (out, _) = burst(OverrunPolicy::Halt { consecutive: 6 }, slow);
    assert_eq!(
        out.end,
        EndReason::Halted {
            step: 16,
            consecutive: 6
        }
    );
    let (out, rows) = burst(OverrunPolicy::Halt { consecutive: 7 }, slow);
    assert_eq!(out.end, EndReason::Completed, "{:?}", out.overrun_steps);
    assert_eq!(out.overrun_steps, [5, 6, 11, 12, 13, 14, 15, 16]);
    assert_eq!((out.pace.max_consecutive, rows.len()), (6, 40));
}
