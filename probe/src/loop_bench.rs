//! `qrm bench loop`: the full loop (plant -> controller process -> plant)
//! beside raw ping-pongs of the same payload sizes between two processes
//! over iceoryx2, UDP loopback and a Unix datagram socket, in one run, with
//! the same wait strategy. The baselines are this repo's own.

use serde_json::{json, Value};

use crate::full_loop::{Company, LoopError, LoopRun};
use crate::machine::machine;
use crate::pace::period_ns;
use crate::raw::socket::Socket;
use crate::raw::{iox, socket, PingError};
use crate::report::{machine_line, round_trip_rows, Report, ROUND_TRIP_TITLE};
use crate::summary::{figure, percentiles};

/// Why the loop bench failed.
#[derive(Debug, thiserror::Error)]
pub enum LoopBenchError {
    /// A run of the loop failed.
    #[error("{0}")]
    Loop(#[from] LoopError),
    /// A raw ping-pong failed.
    #[error("{0}")]
    Ping(#[from] PingError),
}

/// The loop bench: the loop alone, then with each company asked for.
#[derive(Debug, Clone)]
pub struct LoopBench {
    /// The loop.
    pub run: LoopRun,
    /// Also a run with this many monitors watching (0: not).
    pub monitors: u32,
    /// Also runs with a params flood at this rate and with an idle client
    /// paced alike \[Hz\] (0: not).
    pub flood_hz: f64,
    /// Also a run with the Foxglove view and a viewer.
    pub foxglove: bool,
}

/// The runs of the loop: alone, and with each company (null when not asked).
struct Runs {
    alone: Value,
    watched: Value,
    viewed: Value,
    idle: Value,
    flooded: Value,
}

impl LoopBench {
    /// Every run and the baselines, as the bench's JSON: `loop`,
    /// `raw_iceoryx2`, `udp`, `unix`, `machine`, `ratio_loop_to_raw` and
    /// the runs with company (`loop_with_monitors`, ...; null without).
    pub fn run(&self) -> Result<Value, LoopBenchError> {
        let runs = self.runs()?;
        let lp = &runs.alone;
        let (raw, udp, unix) = self.baselines(lp["count"].as_u64().unwrap_or(1000).max(1000))?;
        let (cores, kernel) = machine();
        let r = |k: &str| figure(lp, k) / figure(&raw, k);
        let run = &self.run;
        Ok(json!({
            "loop": lp, "raw_iceoryx2": raw, "udp": udp, "unix": unix,
            "machine": {"cores": cores, "kernel": &kernel},
            "wait": run.wait.flag(), "mode": if run.lockstep { "lockstep" } else { "realtime" },
            "rate_hz": if run.lockstep { Value::Null } else { json!(run.rate_hz) },
            "ratio_loop_to_raw": {"p50": r("p50_ns"), "p99": r("p99_ns")},
            "loop_with_monitors": runs.watched, "monitors": self.monitors,
            "loop_with_flood": runs.flooded, "flood_hz": self.flood_hz,
            "loop_with_idle_client": runs.idle,
            "loop_with_foxglove_viewer": runs.viewed,
        }))
    }

    fn runs(&self) -> Result<Runs, LoopError> {
        let with = |company: Company, wanted: bool| -> Result<Value, LoopError> {
            if wanted {
                self.run.run(company)
            } else {
                Ok(Value::Null)
            }
        };
        let alone = self.run.run(Company::default())?;
        let watched = with(
            Company {
                monitors: self.monitors,
                ..Company::default()
            },
            self.monitors > 0,
        )?;
        let viewed = with(
            Company {
                foxglove: true,
                ..Company::default()
            },
            self.foxglove,
        )?;
        let flood = |dry| Company {
            flood_hz: self.flood_hz,
            dry,
            ..Company::default()
        };
        let idle = with(flood(true), self.flood_hz > 0.0)?;
        let flooded = with(flood(false), self.flood_hz > 0.0)?;
        Ok(Runs {
            alone,
            watched,
            viewed,
            idle,
            flooded,
        })
    }

    /// `n` raw round trips over iceoryx2, UDP and a Unix socket, paced as
    /// the loop was, as percentiles.
    fn baselines(&self, n: u64) -> Result<(Value, Value, Value), PingError> {
        let run = &self.run;
        let period_ns = period_ns(run.lockstep, run.rate_hz);
        let poll = run.wait.baselines_poll();
        let name = format!("b{}", std::process::id());
        let exe = &run.qrm_exe;
        let raw = iox::ping(exe, &name, n, poll, period_ns)?;
        let udp = socket::ping(exe, Socket::Udp, &format!("{name}u"), n, poll, period_ns)?;
        let unix = socket::ping(exe, Socket::Unix, &format!("{name}x"), n, poll, period_ns)?;
        Ok((percentiles(&raw), percentiles(&udp), percentiles(&unix)))
    }
}

impl LoopBench {
    /// The report of `out`, the JSON of [`LoopBench::run`].
    pub fn text(&self, out: &Value) -> Report {
        let run = &self.run;
        let mode = if run.lockstep {
            "lockstep".to_string()
        } else {
            format!(
                "realtime {} Hz, plant wait {:?}",
                run.rate_hz, run.plant_wait
            )
        };
        let header = format!("{}; wait {}; {mode}", machine_line(out), run.wait.flag());
        let with = format!("loop with {} monitors", self.monitors);
        let flooded = format!("loop, params flood {} Hz", self.flood_hz);
        let idle = format!("loop, idle client {} Hz", self.flood_hz);
        let mut named = vec![("loop (plant -> controller -> plant)", &out["loop"])];
        if self.monitors > 0 {
            named.push((with.as_str(), &out["loop_with_monitors"]));
        }
        if self.foxglove {
            named.push((
                "loop, Foxglove view + viewer",
                &out["loop_with_foxglove_viewer"],
            ));
        }
        if self.flood_hz > 0.0 {
            named.push((idle.as_str(), &out["loop_with_idle_client"]));
            named.push((flooded.as_str(), &out["loop_with_flood"]));
        }
        named.extend([
            ("raw iceoryx2", &out["raw_iceoryx2"]),
            ("UDP loopback", &out["udp"]),
            ("Unix datagram", &out["unix"]),
        ]);
        let ratio = &out["ratio_loop_to_raw"];
        let mut after = vec![format!(
            "loop / raw iceoryx2: p50 {:.2}x (goal 1.3x), p99 {:.2}x (goal 2x)",
            figure(ratio, "p50"),
            figure(ratio, "p99")
        )];
        after.extend(self.company_lines(out));
        Report {
            before: vec![header],
            table: Some((ROUND_TRIP_TITLE, round_trip_rows(&named))),
            after,
        }
    }

    /// The loop beside the Foxglove view and the params flood, against it alone.
    fn company_lines(&self, out: &Value) -> Vec<String> {
        let lp = &out["loop"];
        let p99 = |v: &Value| figure(v, "p99_ns");
        let mut lines = Vec::new();
        if self.foxglove {
            let v = &out["loop_with_foxglove_viewer"];
            lines.push(format!(
                "Foxglove live view: the viewer got {}; loop p99 {:.2} us with it, {:.2} us without: {:.2}x (goal <= 1.2x)",
                v["viewer_messages"],
                p99(v) / 1e3,
                p99(lp) / 1e3,
                p99(v) / p99(lp),
            ));
        }
        if self.flood_hz > 0.0 {
            let (f, i) = (&out["loop_with_flood"], &out["loop_with_idle_client"]);
            lines.push(format!(
                "params flood: {} requests sent ({} refused by iceoryx2: the client's queue was full), {} answered by the plant",
                f["flood"]["sent"], f["flood"]["send_failed"], f["tuning_requests_answered"],
            ));
            lines.push(format!(
                "  loop p99: {:.2} us alone, {:.2} us beside the idle client, {:.2} us under the flood: \
                 flood / idle client {:.2}x (the plant's own cost), flood / alone {:.2}x",
                p99(lp) / 1e3,
                p99(i) / 1e3,
                p99(f) / 1e3,
                p99(f) / p99(i),
                p99(f) / p99(lp),
            ));
            let compute = |v: &Value| figure(v, "compute_p99_ns") / 1e3;
            lines.push(format!(
                "  plant compute p99: {:.2} / {:.2} / {:.2} us",
                compute(lp),
                compute(i),
                compute(f),
            ));
        }
        lines
    }
}
