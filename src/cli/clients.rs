//! `qrm control` and `qrm rig`: the shipped client processes.

use std::time::Duration;

use anyhow::{Context, Result};
use qrm_clients::loops::{run_controller, run_rig, LoopReport};
use qrm_clients::{ClientError, PlantClient, SampleWait};
use qrm_plant::road::DriveTrace;
use qrm_plant::{Controller, RoadProfile, Scenario};

use super::args::{ClientArgs, ControlArgs, EstopArgs, EstopService, Law, RigArgs, RigSource};
use super::shared::{check_wait_s, load_rover};

pub(super) fn connect(c: &ClientArgs, role: &str) -> Result<PlantClient> {
    let wait: SampleWait = c.wait.parse().map_err(anyhow::Error::msg)?;
    check_wait_s("--connect-timeout-s", c.connect_timeout_s, true)?;
    check_wait_s("--resume-s", c.resume_s, true)?;
    check_wait_s("--timeout-s", c.timeout_s, false)?;
    let node = format!("qrm-{role}-{}", std::process::id());
    let mut client = PlantClient::connect(
        &c.instance,
        &node,
        wait,
        Duration::from_secs_f64(c.connect_timeout_s),
    )?;
    client.set_take_over(c.take_over);
    Ok(client)
}

/// The loop's end as an exit status: losing the source to another client
/// is a fault of the run (1), not bad input (2).
pub(super) fn finish(
    role: &str,
    c: &ClientArgs,
    r: Result<LoopReport, ClientError>,
) -> Result<i32> {
    match r {
        Ok(r) => print_report(role, c, &r).map(|_| 0),
        Err(e @ (ClientError::NotOwner { .. } | ClientError::TakenOver { .. })) => {
            eprintln!("qrm {role}: {e}");
            Ok(1)
        }
        Err(e) => Err(e.into()),
    }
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

pub fn control(a: &ControlArgs) -> Result<i32> {
    if a.law != Law::Fmu && (a.fmu.is_some() || a.map.is_some() || a.fmu_logging) {
        anyhow::bail!("an FMU, --map and --fmu-logging are for `qrm control fmu` only");
    }
    let law = match a.law {
        Law::Fmu => return super::fmu_host::control(a),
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
    let (params, _) = load_rover(&a.rover)?;
    let stop = qrm_bridge::signals::install();
    let mut client = connect(&a.client, "control")?;
    let r = run_controller(
        &mut client,
        &law,
        &params,
        stop,
        Duration::from_secs_f64(a.client.timeout_s),
        Duration::from_secs_f64(a.client.resume_s),
    );
    finish("control", &a.client, r)
}

pub fn rig(a: &RigArgs) -> Result<i32> {
    if a.source == Some(RigSource::Fmu) {
        return super::fmu_host::rig(a);
    }
    if a.road_fmu.is_some() || a.fmu_logging {
        anyhow::bail!("an FMU and --fmu-logging are for `qrm rig fmu` only");
    }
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
    );
    finish("rig", &a.client, r)
}

/// Sends one e-stop request and waits for the plant's sample that says it
/// tripped: exit 0 when it did, 1 when the plant ended otherwise or went silent.
pub fn estop(a: &EstopArgs) -> Result<i32> {
    check_wait_s("--timeout-s", a.timeout_s, false)?;
    let timeout = Duration::from_secs_f64(a.timeout_s);
    let node = format!("qrm-estop-{}", std::process::id());
    let mut client = PlantClient::connect(&a.instance, &node, SampleWait::Poll, timeout)?;
    // The e-stop gets through whenever a way is open: the service asked
    // for, else the other one (a process may hold every publisher a
    // service allows), and says which it took.
    let other = match a.service {
        EstopService::Road => EstopService::Damper,
        EstopService::Damper => EstopService::Road,
    };
    let name = |s: EstopService| match s {
        EstopService::Road => "road",
        EstopService::Damper => "damper",
    };
    let mut enable = |s: EstopService| match s {
        EstopService::Road => client.enable_road(),
        EstopService::Damper => client.enable_damper(),
    };
    let service = match enable(a.service) {
        Ok(()) => name(a.service),
        Err(first) => {
            eprintln!(
                "qrm estop: qrm/{}/cmd/{} is closed to this process ({first}); sending on cmd/{} \
                 instead",
                a.instance,
                name(a.service),
                name(other)
            );
            enable(other).map_err(|second| {
                anyhow::anyhow!(
                    "qrm estop: no way to the plant is open: cmd/{}: {first}; cmd/{}: {second}",
                    name(a.service),
                    name(other)
                )
            })?;
            name(other)
        }
    };
    // A request is obeyed from any publisher: this one owns nothing.
    client.ignore_ownership();
    let s = client.next_sample(timeout)?;
    client.send_estop(&s)?;
    eprintln!(
        "qrm estop: e-stop requested on qrm/{}/cmd/{service} at sample {}",
        a.instance, s.step
    );
    loop {
        match client.next_sample(timeout) {
            Ok(s) if s.flags & qrm_protocol::wire::sensor_flags::ESTOP != 0 => {
                println!(
                    "qrm estop: the plant tripped its e-stop; its last sample is step {}",
                    s.step
                );
                return Ok(0);
            }
            Ok(s) if qrm_clients::is_final(&s) => {
                eprintln!(
                    "qrm estop: the plant ended at step {} without tripping (its run was over)",
                    s.step
                );
                return Ok(1);
            }
            Ok(_) => {}
            Err(ClientError::Timeout(_)) => {
                eprintln!("qrm estop: no sample within {timeout:?} and no confirmation: the plant is stalled or gone");
                return Ok(1);
            }
            Err(e) => return Err(e.into()),
        }
    }
}
