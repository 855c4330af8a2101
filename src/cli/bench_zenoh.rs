//! `qrm bench loop --via zenoh` and `qrm bench serve zenoh`: the benches
//! across the link, on the Zenoh sessions `qrm link` would open.

use anyhow::{anyhow, Result};
use qrm_probe::full_loop::LoopRun;
use qrm_probe::report::Report;
use qrm_probe::via_zenoh::bench::ViaZenoh;
use qrm_probe::via_zenoh::hosts::Hosts;
use qrm_probe::via_zenoh::raw;
use qrm_probe::via_zenoh::session::ZenohSetup;
use serde_json::Value;

use super::args::BenchServeArgs;

/// The one place bench code reaches into `link`: its Zenoh configuration
/// and its wording of Zenoh's errors.
const LINK_ZENOH: ZenohSetup = ZenohSetup {
    config: link_config,
    reason: link_reason,
};

fn link_config(connect: &[String], listen: &[String]) -> Result<zenoh::Config, String> {
    qrm_link::zenoh_config(None, connect, listen).map_err(|e| format!("{e:#}"))
}

fn link_reason(e: &dyn std::fmt::Display) -> String {
    qrm_link::zenoh_reason(e)
}

/// `qrm bench serve zenoh`: the echo side, connecting to `--endpoint`.
pub fn serve(a: &BenchServeArgs, poll: bool, ready: &mut dyn FnMut(&str)) -> Result<()> {
    let endpoint = a
        .endpoint
        .as_deref()
        .ok_or_else(|| anyhow!("bench serve zenoh needs --endpoint"))?;
    Ok(raw::serve(&LINK_ZENOH, &a.name, endpoint, poll, ready)?)
}

/// The loop across the link in `rounds` rounds, its hosts pinned with
/// `pin_hosts`: the bench's JSON and its report.
pub fn via(run: LoopRun, rounds: u32, pin_hosts: bool) -> Result<(Value, Report)> {
    let bench = ViaZenoh {
        run,
        rounds,
        hosts: Hosts::new(pin_hosts),
        setup: LINK_ZENOH,
    };
    let out = bench.run()?;
    let report = bench.text(&out);
    Ok((out, report))
}
