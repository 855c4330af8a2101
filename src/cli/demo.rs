//! `qrm demo`: plant, rig and skyhook controller as three processes on a
//! fresh instance; prints the latency table and the ride metrics.

use std::process::{Command, Stdio};

use anyhow::{bail, Context, Result};
use qrm_probe::scenario::BuiltInScenario;

use super::args::DemoArgs;

pub fn run(a: &DemoArgs) -> Result<()> {
    let exe = std::env::current_exe().context("cannot find the qrm binary")?;
    let instance = format!("demo-{}", std::process::id());
    let out = a
        .out
        .clone()
        .unwrap_or_else(|| qrm_bridge::plant_service::default_record_dir("demo"));
    // Held to the end: the plant and the rig read the file.
    let (scenario_path, _built_in) = match &a.scenario {
        Some(p) => (p.clone(), None),
        None => {
            let b = BuiltInScenario::write()?;
            (b.path(), Some(b))
        }
    };
    let scenario = scenario_path
        .to_str()
        .context("scenario path is not UTF-8")?
        .to_string();
    let out_s = out.to_str().context("output path is not UTF-8")?;
    println!(
        "qrm demo: plant (realtime, {} Hz, {} s, hybrid wait) + rig + skyhook controller on instance {instance}",
        a.rate_hz, a.duration_s
    );
    let mut plant = start_plant(&exe, a, &instance, &scenario, out_s)?;
    wait_for_services(&mut plant, &instance)?;
    let client = |role: &[&str]| -> Result<std::process::Child> {
        Command::new(&exe)
            .args(role)
            .args(["--instance", &instance, "--wait", &a.client_wait])
            .stdout(Stdio::piped())
            .spawn()
            .with_context(|| format!("cannot start {}", role[0]))
    };
    let rig = client(&["rig", "--scenario", &scenario]);
    let ctl = client(&[
        "control",
        "skyhook",
        "--c-sky-n-s-m",
        "2000",
        "--max-torque-nm",
        "400",
    ]);
    let (rig, ctl) = match (rig, ctl) {
        (Ok(r), Ok(c)) => (r, c),
        (r, c) => {
            let _ = plant.kill();
            r?;
            c?;
            unreachable!()
        }
    };
    finish(plant, rig, ctl, &out)
}

/// The plant, realtime with both sources external, recording into `out`.
fn start_plant(
    exe: &std::path::Path,
    a: &DemoArgs,
    instance: &str,
    scenario: &str,
    out: &str,
) -> Result<std::process::Child> {
    let (rate, duration) = (a.rate_hz.to_string(), a.duration_s.to_string());
    Command::new(exe)
        .args(["plant", "--scenario", scenario, "--instance", instance])
        .args([
            "--mode",
            "realtime",
            "--rate-hz",
            &rate,
            "--duration-s",
            &duration,
        ])
        .args([
            "--road", "external", "--damper", "external", "--wait", "hybrid",
        ])
        .args(["--record", out])
        .stdout(Stdio::piped())
        .spawn()
        .context("cannot start the plant")
}

/// Waits until the plant's services are up: the clients start then. A
/// plant that refuses its input has said why (once, on stderr), and nobody
/// waits.
fn wait_for_services(plant: &mut std::process::Child, instance: &str) -> Result<()> {
    let t0 = std::time::Instant::now();
    loop {
        if let Some(st) = plant.try_wait()? {
            bail!("the plant did not start ({st}); its error is above");
        }
        match qrm_protocol::ports::probe_plant(instance, "qrm-demo-probe") {
            Ok(()) => return Ok(()),
            Err(qrm_protocol::ports::ServiceError::NoPlant(_))
                if t0.elapsed() < std::time::Duration::from_secs(30) =>
            {
                std::thread::sleep(std::time::Duration::from_millis(10))
            }
            Err(e) => {
                let _ = plant.kill();
                return Err(e).context("the plant's services did not come up");
            }
        }
    }
}

/// Prints what the three processes said and the run folder's files; fails
/// when one of them did.
fn finish(
    plant: std::process::Child,
    rig: std::process::Child,
    ctl: std::process::Child,
    out: &std::path::Path,
) -> Result<()> {
    let plant_out = plant.wait_with_output()?;
    let rig_out = rig.wait_with_output()?;
    let ctl_out = ctl.wait_with_output()?;
    print!("{}", String::from_utf8_lossy(&plant_out.stdout));
    println!();
    print!("{}", String::from_utf8_lossy(&rig_out.stdout));
    print!("{}", String::from_utf8_lossy(&ctl_out.stdout));
    println!("\nrun folder {}:", out.display());
    for f in super::plant::listing(out) {
        println!("  {}", f.display());
    }
    for (name, st) in [
        ("plant", plant_out.status),
        ("rig", rig_out.status),
        ("controller", ctl_out.status),
    ] {
        if !st.success() {
            bail!("the {name} process failed ({st})");
        }
    }
    Ok(())
}
