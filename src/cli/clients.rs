//! `qrm control` and `qrm rig`: the shipped client processes.

use std::time::Duration;

use anyhow::{Context, Result};
use qrm_clients::loops::{run_controller, run_rig, LoopReport};
use qrm_clients::{PlantClient, SampleWait};
use qrm_plant::road::DriveTrace;
use qrm_plant::{Controller, RoadProfile, Scenario};

use super::args::{ClientArgs, ControlArgs, Law, RigArgs};

fn connect(c: &ClientArgs, role: &str) -> Result<PlantClient> {
    let wait: SampleWait = c.wait.parse().map_err(anyhow::Error::msg)?;
    anyhow::ensure!(
        c.connect_timeout_s.is_finite() && c.connect_timeout_s >= 0.0,
        "--connect-timeout-s = {} is not allowed: must be finite and >= 0",
        c.connect_timeout_s
    );
    anyhow::ensure!(
        c.resume_s.is_finite() && c.resume_s >= 0.0,
        "--resume-s = {} is not allowed: must be finite and >= 0",
        c.resume_s
    );
    anyhow::ensure!(
        c.timeout_s.is_finite() && c.timeout_s > 0.0,
        "--timeout-s = {} is not allowed: must be finite and > 0",
        c.timeout_s
    );
    let node = format!("qrm-{role}-{}", std::process::id());
    Ok(PlantClient::connect(
        &c.instance,
        &node,
        wait,
        Duration::from_secs_f64(c.connect_timeout_s),
    )?)
}

fn print_report(role: &str, c: &ClientArgs, r: &LoopReport) -> Result<()> {
    if c.json {
        println!("{}", serde_json::to_string(r)?);
    } else {
        println!(
            "qrm {role}: {} samples answered (last step {}), ended: {}; sample age p50 {:.1} us p99 {:.1} us max {:.1} us; reaction p50 {:.1} us p99 {:.1} us",
            r.samples,
            r.last_step,
            r.ended,
            r.sample_age_ns.p50 as f64 / 1e3,
            r.sample_age_ns.p99 as f64 / 1e3,
            r.sample_age_ns.max as f64 / 1e3,
            r.reaction_ns.p50 as f64 / 1e3,
            r.reaction_ns.p99 as f64 / 1e3
        );
    }
    Ok(())
}

pub fn control(a: &ControlArgs) -> Result<()> {
    let (params, _) = super::load_rover(&a.rover)?;
    let law = match a.law {
        Law::Passive => Controller::Passive {},
        Law::Skyhook => Controller::Skyhook {
            c_sky_n_s_m: a.c_sky_n_s_m,
            max_torque_nm: a.max_torque_nm,
        },
        Law::Constant => Controller::Constant {
            torque_nm: a.torque_nm,
        },
    };
    law.validate().context("bad controller gains")?;
    let stop = qrm_bridge::signals::install();
    let mut client = connect(&a.client, "control")?;
    let r = run_controller(
        &mut client,
        &law,
        &params,
        stop,
        Duration::from_secs_f64(a.client.timeout_s),
        Duration::from_secs_f64(a.client.resume_s),
    )?;
    print_report("control", &a.client, &r)
}

pub fn rig(a: &RigArgs) -> Result<()> {
    let road = match (&a.scenario, &a.drive) {
        (Some(s), _) => Scenario::load(s).context("cannot use the scenario")?.road,
        (None, Some(d)) => {
            RoadProfile::DriveFile(DriveTrace::load(d).context("cannot use the drive file")?)
        }
        (None, None) => anyhow::bail!("give --scenario FILE or --drive FILE.csv"),
    };
    let stop = qrm_bridge::signals::install();
    let mut client = connect(&a.client, "rig")?;
    let r = run_rig(
        &mut client,
        &road,
        stop,
        Duration::from_secs_f64(a.client.timeout_s),
        Duration::from_secs_f64(a.client.resume_s),
    )?;
    print_report("rig", &a.client, &r)
}
