//! What latency costs: one run of a scenario per injected delay, the ride
//! metrics of each, the latency budget (the largest delay that keeps each
//! metric within a tolerance of its zero-delay value) and, beside them, the
//! linear delay margin of the plant closed with the controller's
//! linearization.
//!
//! Internal controllers run in the offline loop (no processes), the delays
//! spread over the machine's cores; an external controller's points are
//! lockstep runs, one per delay, made by the caller and measured by
//! [`point_from_log`], then put together by [`finish`].

use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::Mutex;

use qrm_plant::delay_margin::{first_unstable, DelayMarginError, DelayedLoop, RadiusAt};
use qrm_plant::{DelaySteps, Params, RideMetrics, Sample, Scenario, Setup};
use serde::Serialize;

use crate::flight_log::{LogRecord, StepSink};
use crate::safety::Watchdog;
use crate::step_loop::{EndReason, RunConfig, StepLoop};

/// Length of the two windows the decay ratio compares \[s\].
pub const DECAY_WINDOW_S: f64 = 2.0;

/// The metrics the budget is taken over, as named in the CSV.
pub const METRICS: [&str; 5] = [
    "wk_rms_m_s2",
    "rms_z_ddot_m_s2",
    "dynamic_tire_load",
    "suspension_travel_m",
    "peak_abs_beta_rad",
];

/// One delay's run.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct LatencyPoint {
    /// Injected delay \[steps\].
    pub delay_steps: u32,
    /// The same \[s\].
    pub delay_s: f64,
    /// ISO 2631-1 W_k weighted RMS chassis acceleration \[m/s²\].
    pub wk_rms_m_s2: f64,
    /// RMS chassis acceleration \[m/s²\].
    pub rms_z_ddot_m_s2: f64,
    /// std(F_z) / F_z,st \[-\].
    pub dynamic_tire_load: f64,
    /// Suspension travel at the wheel \[m\].
    pub suspension_travel_m: f64,
    /// Peak |beta| \[rad\].
    pub peak_abs_beta_rad: f64,
    /// RMS of z - z_st over the last [`DECAY_WINDOW_S`] over that in the
    /// [`DECAY_WINDOW_S`] after a bump (< 1: the oscillation decays); `None`
    /// without a bump, a run too short for both windows, or one that stopped.
    pub decay_ratio: Option<f64>,
    /// The run went to its end (not stopped by the watchdog).
    pub completed: bool,
    /// Sim time the run reached \[s\].
    pub end_s: f64,
    /// Why it stopped, if it stopped early.
    pub stopped_by: Option<String>,
    /// The linear loop's spectral radius at this delay (< 1: stable).
    pub spectral_radius: f64,
}

impl LatencyPoint {
    /// A metric by its CSV name.
    pub fn metric(&self, name: &str) -> Option<f64> {
        Some(match name {
            "wk_rms_m_s2" => self.wk_rms_m_s2,
            "rms_z_ddot_m_s2" => self.rms_z_ddot_m_s2,
            "dynamic_tire_load" => self.dynamic_tire_load,
            "suspension_travel_m" => self.suspension_travel_m,
            "peak_abs_beta_rad" => self.peak_abs_beta_rad,
            _ => return None,
        })
    }
}

/// One metric's latency budget.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Budget {
    /// The metric.
    pub metric: &'static str,
    /// Its zero-delay value.
    pub zero_delay: f64,
    /// The tolerance \[%\].
    pub tolerance_pct: f64,
    /// The largest delay up to which every run of the sweep stayed within
    /// the tolerance and went to its end \[steps\]; `None`: not even the first
    /// delay after 0 did.
    pub largest_delay_steps: Option<u32>,
    /// The same \[s\].
    pub largest_delay_s: Option<f64>,
}

/// The linear delay margin.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct LinearMargin {
    /// The controller's linear gain on z_dot used \[N s\] (`T = gain z_dot`,
    /// the skyhook's linearization, or the one declared).
    pub gain_z_dot_n_s: f64,
    /// The spectral radius at each delay of the sweep.
    pub radii: Vec<RadiusAt>,
    /// The first delay of the sweep at which the radius reaches 1 \[steps\].
    pub first_unstable_delay_steps: Option<u32>,
}

/// A whole study.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct LatencyStudy {
    /// Step \[s\].
    pub dt_s: f64,
    /// Steps per run.
    pub steps_per_run: u64,
    /// One row per delay, in the sweep's order.
    pub points: Vec<LatencyPoint>,
    /// Per metric.
    pub budget: Vec<Budget>,
    /// The linear margin.
    pub linear: LinearMargin,
}

/// Why a study could not run.
#[derive(Debug, thiserror::Error)]
pub enum LatencyStudyError {
    /// The scenario or rover could not be set up.
    #[error("LatencyStudyError::Setup: {0}")]
    Setup(#[from] qrm_plant::SimulationError),
    /// A delay is out of range, or the sweep is empty.
    #[error("LatencyStudyError::Delays: {0}")]
    Delays(#[from] qrm_plant::FieldError),
    /// The linear margin could not be computed.
    #[error("LatencyStudyError::Linear: {0}")]
    Linear(#[from] DelayMarginError),
    /// The user stopped it.
    #[error("LatencyStudyError::Stopped: stopped after {done} of {total} runs")]
    Stopped {
        /// Runs finished.
        done: usize,
        /// Runs planned.
        total: usize,
    },
}

/// What the study sweeps and how.
#[derive(Debug, Clone, PartialEq)]
pub struct LatencyStudyOptions {
    /// The delays \[steps\]; 0 is added first when missing (the budget's reference).
    pub delays: Vec<u32>,
    /// Budget tolerance \[%\].
    pub tolerance_pct: f64,
    /// A declared linear gain on z_dot \[N s\] instead of the controller's own.
    pub gain_z_dot_n_s: Option<f64>,
    /// Threads for the offline runs (0: one per core).
    pub threads: usize,
}

impl LatencyStudyOptions {
    /// Checks the sweep; returns it with 0 first.
    pub fn checked_delays(&self) -> Result<Vec<u32>, qrm_plant::FieldError> {
        if !(self.tolerance_pct.is_finite()
            && self.tolerance_pct > 0.0
            && self.tolerance_pct <= 1000.0)
        {
            return Err(qrm_plant::FieldError::new(
                "tolerance_pct",
                self.tolerance_pct,
                "in (0, 1000] %",
            ));
        }
        let mut d = self.delays.clone();
        for &n in &d {
            DelaySteps::uniform(n)?;
        }
        if !d.contains(&0) {
            d.insert(0, 0);
        }
        d.sort_unstable();
        d.dedup();
        Ok(d)
    }
}

/// The ride metrics of one run, fed record by record.
struct MetricsSink {
    metrics: RideMetrics,
    decay: Option<Decay>,
    last_t_s: f64,
}

/// Sums of (z - z_st)^2 over the two windows the decay ratio compares.
struct Decay {
    z_st_m: f64,
    after: (f64, f64),
    last: (f64, f64),
    sums: [(f64, u64); 2],
}

impl StepSink for MetricsSink {
    fn begin(&mut self, rec: &LogRecord) {
        let s: Sample = rec.sample();
        self.metrics.push(&s);
        let t = s.t_ns as f64 / 1e9;
        self.last_t_s = t;
        if let Some(d) = self.decay.as_mut() {
            let dz = s.state.z_m - d.z_st_m;
            for (i, (from, to)) in [d.after, d.last].into_iter().enumerate() {
                if t >= from && t < to {
                    d.sums[i].0 += dz * dz;
                    d.sums[i].1 += 1;
                }
            }
        }
    }
    fn commit(&mut self, _compute_ns: u64) {}
}

impl MetricsSink {
    fn new(p: &Params, scenario: &Scenario) -> Result<MetricsSink, LatencyStudyError> {
        let eq = qrm_plant::initial_state(p, scenario)
            .map_err(qrm_plant::SimulationError::Equilibrium)?
            .1;
        let duration_s = scenario.steps as f64 * scenario.dt_s();
        let decay = scenario.road.bump_end_s().and_then(|end| {
            let after = (end, end + DECAY_WINDOW_S);
            let last = (duration_s - DECAY_WINDOW_S, duration_s);
            (after.1 <= last.0).then_some(Decay {
                z_st_m: eq.z_st_m,
                after,
                last,
                sums: [(0.0, 0); 2],
            })
        });
        Ok(MetricsSink {
            metrics: RideMetrics::new(scenario.metrics_window_s, scenario.dt_s(), p.a, &eq),
            decay,
            last_t_s: 0.0,
        })
    }

    /// The point of a run that reached `end` (`None`: completed).
    fn point(self, n: u32, dt_s: f64, radius: f64, stopped_by: Option<String>) -> LatencyPoint {
        let completed = stopped_by.is_none();
        let m = self.metrics.summary();
        let decay_ratio = self.decay.filter(|_| completed).and_then(|d| {
            let rms = |(sum, n): (f64, u64)| (n > 0).then(|| (sum / n as f64).sqrt());
            Some(rms(d.sums[1])? / rms(d.sums[0])?)
        });
        LatencyPoint {
            delay_steps: n,
            delay_s: n as f64 * dt_s,
            wk_rms_m_s2: m.wk_rms_m_s2,
            rms_z_ddot_m_s2: m.rms_z_ddot_m_s2,
            dynamic_tire_load: m.dynamic_tire_load,
            suspension_travel_m: m.suspension_travel_m,
            peak_abs_beta_rad: m.max_beta_rad.abs().max(m.min_beta_rad.abs()),
            decay_ratio,
            completed,
            end_s: self.last_t_s,
            stopped_by,
            spectral_radius: radius,
        }
    }
}

/// One offline run of `scenario` with every source delayed `n` steps.
fn run_point(
    p: &Params,
    scenario: &Scenario,
    n: u32,
    radius: f64,
) -> Result<LatencyPoint, LatencyStudyError> {
    let setup = Setup::new(*p, scenario)?;
    let sink = MetricsSink::new(p, scenario)?;
    let cfg = RunConfig {
        delay: DelaySteps::uniform(n)?.resolve(true)?,
        // A loop the delay destabilizes is stopped where a rig would stop it.
        watchdog: Watchdog::default(),
        ..RunConfig::offline(scenario.steps, scenario.dt_ns)
    };
    let (out, sink) = StepLoop::offline(setup, &cfg, sink).run(&AtomicBool::new(false));
    let stopped_by = (out.end != EndReason::Completed).then(|| out.end.to_string());
    Ok(sink.point(n, scenario.dt_s(), radius, stopped_by))
}

/// The point of a recorded run (an external controller's lockstep run at
/// delay `n`): its flight log, and why it stopped if it did not complete.
pub fn point_from_log(
    p: &Params,
    scenario: &Scenario,
    n: u32,
    radius: f64,
    log: &crate::flight_log::FlightLogReader,
    stopped_by: Option<String>,
) -> Result<LatencyPoint, LatencyStudyError> {
    let mut sink = MetricsSink::new(p, scenario)?;
    for r in log.records() {
        sink.begin(&r);
    }
    Ok(sink.point(n, scenario.dt_s(), radius, stopped_by))
}

/// The linear margin of `scenario`'s controller on rover `p` over `delays`.
pub fn linear_margin(
    p: &Params,
    scenario: &Scenario,
    delays: &[u32],
    gain_z_dot_n_s: Option<f64>,
) -> Result<LinearMargin, LatencyStudyError> {
    let lp = DelayedLoop::new(p, &scenario.controller, scenario.dt_s(), gain_z_dot_n_s)?;
    let radii = lp.radii(delays);
    Ok(LinearMargin {
        // Index 2 of the kept states (z, beta, z_dot, ...) is z_dot.
        gain_z_dot_n_s: lp.gain[2],
        first_unstable_delay_steps: first_unstable(&radii),
        radii,
    })
}

/// Runs the study with the scenario's internal controller, the delays
/// spread over `opts.threads` threads; `progress(done, total)` after each run.
pub fn run_latency_study(
    p: &Params,
    scenario: &Scenario,
    opts: &LatencyStudyOptions,
    stop: &AtomicBool,
    progress: &(dyn Fn(usize, usize) + Sync),
) -> Result<LatencyStudy, LatencyStudyError> {
    let delays = opts.checked_delays()?;
    if !scenario.tune.is_empty() {
        // The margin is the linear loop of one rover: a schedule changes it.
        return Err(qrm_plant::FieldError::text(
            "tune",
            format!("{} [[tune]] changes", scenario.tune.len()),
            "none: the latency study runs one rover (remove the [[tune]] tables)",
        )
        .into());
    }
    let linear = linear_margin(p, scenario, &delays, opts.gain_z_dot_n_s)?;
    let threads = match opts.threads {
        0 => std::thread::available_parallelism().map_or(1, |n| n.get()),
        n => n,
    }
    .min(delays.len());
    let next = AtomicUsize::new(0);
    let done = AtomicUsize::new(0);
    let results: Mutex<Vec<Option<Result<LatencyPoint, LatencyStudyError>>>> =
        Mutex::new((0..delays.len()).map(|_| None).collect());
    std::thread::scope(|s| {
        for _ in 0..threads {
            s.spawn(|| loop {
                let i = next.fetch_add(1, Ordering::Relaxed);
                if i >= delays.len() || stop.load(Ordering::Relaxed) {
                    return;
                }
                let r = run_point(p, scenario, delays[i], linear.radii[i].spectral_radius);
                results.lock().expect("no panics while held")[i] = Some(r);
                progress(done.fetch_add(1, Ordering::Relaxed) + 1, delays.len());
            });
        }
    });
    let results = results.into_inner().expect("threads joined");
    let finished = results.iter().filter(|r| r.is_some()).count();
    if finished < delays.len() {
        return Err(LatencyStudyError::Stopped {
            done: finished,
            total: delays.len(),
        });
    }
    let points = results
        .into_iter()
        .map(|r| r.expect("every run finished"))
        .collect::<Result<Vec<_>, _>>()?;
    Ok(finish(scenario, points, linear, opts.tolerance_pct))
}

/// The study from its points (internal or external runs) and linear margin.
pub fn finish(
    scenario: &Scenario,
    points: Vec<LatencyPoint>,
    linear: LinearMargin,
    tolerance_pct: f64,
) -> LatencyStudy {
    let budget = METRICS
        .iter()
        .map(|&metric| budget(&points, metric, tolerance_pct, scenario.dt_s()))
        .collect();
    LatencyStudy {
        dt_s: scenario.dt_s(),
        steps_per_run: scenario.steps,
        points,
        budget,
        linear,
    }
}

fn budget(points: &[LatencyPoint], metric: &'static str, tolerance_pct: f64, dt_s: f64) -> Budget {
    let zero = points
        .iter()
        .find(|p| p.delay_steps == 0)
        .and_then(|p| p.metric(metric))
        .unwrap_or(f64::NAN);
    let within = |p: &LatencyPoint| {
        let v = p.metric(metric).unwrap_or(f64::NAN);
        p.completed && (v - zero).abs() <= tolerance_pct / 100.0 * zero.abs()
    };
    let largest = points
        .iter()
        .take_while(|p| within(p))
        .map(|p| p.delay_steps)
        .last()
        .filter(|&n| n > 0);
    Budget {
        metric,
        zero_delay: zero,
        tolerance_pct,
        largest_delay_steps: largest,
        largest_delay_s: largest.map(|n| n as f64 * dt_s),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn point(n: u32, wk: f64, completed: bool) -> LatencyPoint {
        LatencyPoint {
            delay_steps: n,
            delay_s: n as f64 * 1e-3,
            wk_rms_m_s2: wk,
            rms_z_ddot_m_s2: 1.0,
            dynamic_tire_load: 1.0,
            suspension_travel_m: 1.0,
            peak_abs_beta_rad: 1.0,
            decay_ratio: None,
            completed,
            end_s: 1.0,
            stopped_by: None,
            spectral_radius: 0.9,
        }
    }

    #[test]
    fn the_budget_is_the_last_delay_of_an_unbroken_run_within_tolerance() {
        let pts = vec![
            point(0, 1.0, true),
            point(2, 1.02, true),
            point(4, 1.049, true),
            point(6, 1.06, true),
            point(8, 1.01, true),
        ];
        let b = budget(&pts, "wk_rms_m_s2", 5.0, 1e-3);
        assert_eq!(b.largest_delay_steps, Some(4), "not 8: 6 broke it");
        assert_eq!(b.largest_delay_s, Some(4e-3));
        // A run the watchdog stopped is out of budget, whatever its numbers.
        let pts = vec![point(0, 1.0, true), point(1, 1.0, false)];
        assert_eq!(
            budget(&pts, "wk_rms_m_s2", 5.0, 1e-3).largest_delay_steps,
            None
        );
        let opts = LatencyStudyOptions {
            delays: vec![5, 1, 5],
            tolerance_pct: 5.0,
            gain_z_dot_n_s: None,
            threads: 1,
        };
        assert_eq!(opts.checked_delays().unwrap(), vec![0, 1, 5]);
        let bad = LatencyStudyOptions {
            delays: vec![300],
            ..opts.clone()
        };
        assert_eq!(bad.checked_delays().unwrap_err().field, "delay_steps");
        let bad = LatencyStudyOptions {
            tolerance_pct: f64::NAN,
            ..opts
        };
        assert_eq!(bad.checked_delays().unwrap_err().field, "tolerance_pct");
    }
}
