//! The bench across the link: the loop and the raw Zenoh ping-pong in
//! interleaved rounds, beside a one-host iceoryx2 reference.

use serde_json::{json, Value};

use super::hosts::Hosts;
use super::link_loop::{full_loop, LinkLoopError};
use super::raw;
use super::session::ZenohSetup;
use crate::full_loop::LoopRun;
use crate::machine::machine;
use crate::pace::period_ns;
use crate::raw::{iox, PingError};
use crate::report::{machine_line, round_trip_rows, Report, ROUND_TRIP_TITLE};
use crate::summary::{figure, percentiles};

/// Why the bench across the link failed.
#[derive(Debug, thiserror::Error)]
pub enum ViaZenohError {
    /// A run of the loop across the link failed.
    #[error("{0}")]
    Loop(#[from] LinkLoopError),
    /// A raw ping-pong failed.
    #[error("{0}")]
    Ping(#[from] PingError),
}

/// The bench across the link.
#[derive(Debug, Clone)]
pub struct ViaZenoh {
    /// The loop (its plant waits as it does by default).
    pub run: LoopRun,
    /// Rounds of the loop and the raw Zenoh ping-pong, interleaved.
    pub rounds: u32,
    /// The two hosts.
    pub hosts: Hosts,
    /// The link's Zenoh configuration.
    pub setup: ZenohSetup,
}

/// One round: the ratio of the loop's p50 to the raw one, the loop, the raw.
type Round = (f64, Value, Value);

impl ViaZenoh {
    /// The bench's JSON: the round of the median p50 ratio
    /// (`loop_via_zenoh`, `raw_zenoh`), the one-host `raw_iceoryx2`, every
    /// round's ratio and steps per second (`rounds`), the ratios, the machine.
    pub fn run(&self) -> Result<Value, ViaZenohError> {
        let run = &self.run;
        let period_ns = period_ns(run.lockstep, run.rate_hz);
        let poll = run.wait.baselines_poll();
        // The one-host reference first, before any Zenoh runtime thread of
        // this process exists.
        let steps = if run.lockstep {
            (run.duration_s * 1000.0) as u64
        } else {
            (run.duration_s * run.rate_hz) as u64
        };
        let name = format!("z{}i", std::process::id());
        let n = steps.clamp(1000, 100_000);
        let iox = percentiles(&iox::ping(&run.qrm_exe, &name, n, poll, period_ns)?);
        // A machine's figures drift from one second to the next:
        // the loop and its baseline alternate, and the round of the median
        // ratio is the one shown.
        let rounds = (0..self.rounds)
            .map(|r| self.round(r, poll, period_ns))
            .collect::<Result<Vec<_>, _>>()?;
        Ok(self.to_json(rounds, iox))
    }

    fn round(&self, r: u32, poll: bool, period_ns: u64) -> Result<Round, ViaZenohError> {
        let lp = full_loop(&self.run, self.hosts)?;
        let n = lp["count"].as_u64().unwrap_or(1000).max(1000);
        let name = format!("z{}r{r}", std::process::id());
        let exe = &self.run.qrm_exe;
        let raw = percentiles(&raw::ping(
            &self.setup,
            exe,
            &name,
            n,
            poll,
            period_ns,
            self.hosts,
        )?);
        Ok((figure(&lp, "p50_ns") / figure(&raw, "p50_ns"), lp, raw))
    }

    fn to_json(&self, rounds: Vec<Round>, iox: Value) -> Value {
        let all_ratios: Vec<f64> = rounds.iter().map(|r| r.0).collect();
        let steps_per_s = |lp: &Value| lp["steps"].as_f64().unwrap_or(0.0) / figure(lp, "wall_s");
        let all_steps_per_s: Vec<f64> = rounds.iter().map(|r| steps_per_s(&r.1)).collect();
        let mut ratios = all_ratios.clone();
        ratios.sort_by(f64::total_cmp);
        let median = ratios[ratios.len() / 2];
        let (_, lp, raw) = rounds
            .into_iter()
            .find(|r| r.0 == median || (r.0.is_nan() && median.is_nan()))
            .expect("the median is one of them");
        let (cores, kernel) = machine();
        let r = |k: &str| figure(&lp, k) / figure(&raw, k);
        let run = &self.run;
        json!({
            "ratio_loop_to_raw_zenoh": {"p50": r("p50_ns"), "p99": r("p99_ns")},
            "lockstep_steps_per_s": if run.lockstep { json!(steps_per_s(&lp)) } else { Value::Null },
            "loop_via_zenoh": lp, "raw_zenoh": raw, "raw_iceoryx2": iox,
            "machine": {"cores": cores, "kernel": &kernel}, "hosts": self.hosts.describe(),
            "wait": run.wait.flag(), "mode": if run.lockstep { "lockstep" } else { "realtime" },
            "rate_hz": if run.lockstep { Value::Null } else { json!(run.rate_hz) },
            "rounds": {"ratio_p50": all_ratios, "steps_per_s": all_steps_per_s},
        })
    }
}

/// The floats of a JSON array (NaN for each null).
fn floats(v: &Value) -> Vec<f64> {
    let all = v.as_array().into_iter().flatten();
    all.map(|x| x.as_f64().unwrap_or(f64::NAN)).collect()
}

impl ViaZenoh {
    /// The report of `out`, the JSON of [`ViaZenoh::run`].
    pub fn text(&self, out: &Value) -> Report {
        let run = &self.run;
        let mode = if run.lockstep {
            "lockstep".to_string()
        } else {
            format!("realtime {} Hz", run.rate_hz)
        };
        let header = format!(
            "{}; wait {}; {mode}; two iceoryx2 domains, a `qrm link` each, Zenoh over tcp loopback; {}",
            machine_line(out),
            run.wait.flag(),
            self.hosts.describe()
        );
        let named = [
            (
                "loop across the link (plant -> link -> link -> controller -> back)",
                &out["loop_via_zenoh"],
            ),
            ("raw Zenoh pub/sub ping-pong", &out["raw_zenoh"]),
            ("raw iceoryx2 (one host)", &out["raw_iceoryx2"]),
        ];
        let (ratio, rounds) = (&out["ratio_loop_to_raw_zenoh"], &out["rounds"]);
        let ratios = floats(&rounds["ratio_p50"]);
        let ratio_line = format!(
            "loop across the link / raw Zenoh: p50 {:.2}x (goal <= 1.5x), p99 {:.2}x; the median of {} rounds, p50 ratios {:.2?}",
            figure(ratio, "p50"),
            figure(ratio, "p99"),
            ratios.len(),
            ratios
        );
        Report {
            before: vec![header],
            table: Some((ROUND_TRIP_TITLE, round_trip_rows(&named))),
            after: vec![ratio_line, self.rate_line(out)],
        }
    }

    /// Lockstep: the steps per second; realtime: the commands' age.
    fn rate_line(&self, out: &Value) -> String {
        let lp = &out["loop_via_zenoh"];
        if self.run.lockstep {
            return format!(
                "lockstep across the link: {:.0} steps/s in this round (every round: {:.0?}; goal >= 10000); \
                 one raw Zenoh round trip alone allows {:.0}/s here",
                figure(out, "lockstep_steps_per_s"),
                floats(&out["rounds"]["steps_per_s"]),
                1e9 / figure(&out["raw_zenoh"], "p50_ns")
            );
        }
        let (age, applied) = (&lp["command_age_steps"], &lp["counts"]["damper"]);
        format!(
            "command age (steps): p50 {} p99 {} max {} over {} commands applied, {:.2} % with age <= 2 (goal >= 99 %); {} received, {} timeouts",
            age["p50"],
            age["p99"],
            age["max"],
            age["count"].as_f64().unwrap_or(0.0),
            figure(lp, "share_age_at_most_2") * 100.0,
            applied["received"],
            applied["timeouts"]
        )
    }
}
