//! `qrm demo`: plant, rig and skyhook controller as three processes on a
//! fresh instance; prints the latency table and the ride metrics.

use std::path::PathBuf;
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
    let out_s = out
        .to_str()
        .context("output path is not UTF-8")?
        .to_string();
    let rate = a.rate_hz.to_string();
    let duration = a.duration_s.to_string();
    println!(
        "qrm demo: plant (realtime, {} Hz, {} s, hybrid wait) + rig + skyhook controller on instance {instance}",
        a.rate_hz, a.duration_s
    );
    let mut plant = Command::new(&exe)
        .args([
            "plant",
            "--scenario",
            &scenario,
            "--instance",
            &instance,
            "--mode",
            "realtime",
            "--rate-hz",
            &rate,
            "--duration-s",
            &duration,
            "--road",
            "external",
            "--damper",
            "external",
            "--wait",
            "hybrid",
            "--record",
            &out_s,
        ])
        .stdout(Stdio::piped())
        .spawn()
        .context("cannot start the plant")?;
    // The clients start once the plant's services are up: a plant that
    // refuses its input has said why (once, on stderr), and nobody waits.
    let t0 = std::time::Instant::now();
    loop {
        if let Some(st) = plant.try_wait()? {
            bail!("the plant did not start ({st}); its error is above");
        }
        match qrm_bridge::ports::probe_plant(&instance, "qrm-demo-probe") {
            Ok(()) => break,
            Err(qrm_bridge::ports::ServiceError::NoPlant(_))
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
    let plant_out = plant.wait_with_output()?;
    let rig_out = rig.wait_with_output()?;
    let ctl_out = ctl.wait_with_output()?;
    print!("{}", String::from_utf8_lossy(&plant_out.stdout));
    println!();
    print!("{}", String::from_utf8_lossy(&rig_out.stdout));
    print!("{}", String::from_utf8_lossy(&ctl_out.stdout));
    println!("\nrun folder {}:", out.display());
    for f in super::plant::listing(&PathBuf::from(&out)) {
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
