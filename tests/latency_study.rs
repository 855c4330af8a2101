//! `qrm study latency`: the sweep's runs, the budget, the linear margin
//! against the modes `qrm equilibrium` prints, and the nonlinear runs after
//! a bump on either side of the margin.

use crate::common;

use common::{check, qrm, scratch};

const BUMP: &str = "config/scenarios/latency_bump_skyhook.toml";

fn study(args: &[&str]) -> serde_json::Value {
    let out = qrm(args);
    serde_json::from_str(&check(&out, "study latency")).unwrap()
}

/// The delay of the sweep whose W_k RMS is nearest `wk` (the first of equals).
fn nearest_delay(study: &serde_json::Value, wk: f64) -> u64 {
    let points = study["points"].as_array().unwrap();
    let distance = |p: &serde_json::Value| (p["wk_rms_m_s2"].as_f64().unwrap() - wk).abs();
    let mut best = &points[0];
    for p in points {
        if distance(p) < distance(best) {
            best = p;
        }
    }
    best["delay_steps"].as_u64().unwrap()
}

#[test]
fn the_linear_radius_without_feedback_is_the_slowest_mode_of_qrm_equilibrium() {
    let dir = scratch("lat-open");
    let out = dir.join("open");
    let v = study(&[
        "study",
        "latency",
        "--scenario",
        BUMP,
        "--delays",
        "0",
        "--gain-n-s",
        "0",
        "--out",
        out.to_str().unwrap(),
        "--json",
    ]);
    let radius = v["study"]["linear"]["radii"][0]["spectral_radius"]
        .as_f64()
        .unwrap();
    let eq: serde_json::Value =
        serde_json::from_str(&check(&qrm(&["equilibrium", "--json"]), "equilibrium")).unwrap();
    let max_re = eq["modes"]
        .as_array()
        .unwrap()
        .iter()
        .flat_map(|m| m["eigenvalues"].as_array().unwrap().clone())
        .map(|e| e[0].as_f64().unwrap())
        .fold(f64::NEG_INFINITY, f64::max);
    let want = (1e-3 * max_re).exp();
    assert!(
        (radius - want).abs() < 1e-9,
        "{radius} vs exp(dt max Re) = {want}"
    );
}

#[test]
fn a_high_gain_skyhook_decays_below_its_delay_margin_and_grows_above_it() {
    let dir = scratch("lat-bump");
    let out = dir.join("study");
    let v = study(&[
        "study",
        "latency",
        "--scenario",
        BUMP,
        "--delays",
        "0..40",
        "--step",
        "2",
        "--out",
        out.to_str().unwrap(),
        "--json",
    ]);
    let s = &v["study"];
    let margin = s["linear"]["first_unstable_delay_steps"]
        .as_u64()
        .expect("the margin lies inside the sweep");
    assert!((4..=30).contains(&margin), "margin {margin}");
    let points = s["points"].as_array().unwrap();
    assert_eq!(points.len(), 21);
    let mut below = 0;
    let mut above = 0;
    for p in points {
        let n = p["delay_steps"].as_u64().unwrap();
        let radius = p["spectral_radius"].as_f64().unwrap();
        assert_eq!(radius >= 1.0, n >= margin, "delay {n}: radius {radius}");
        let ratio = p["decay_ratio"].as_f64();
        if n + 4 <= margin {
            // Well below the margin, the oscillation after the bump dies out.
            assert!(ratio.unwrap() < 0.5, "delay {n}: {p}");
            below += 1;
        }
        if n >= margin + 6 {
            // Well above it, it grows until lift-off or the watchdog bounds it.
            let grew = ratio.is_some_and(|r| r > 1.0) || p["completed"] == false;
            assert!(grew, "delay {n}: {p}");
            above += 1;
        }
    }
    assert!(below >= 2 && above >= 5, "{below} below, {above} above");
    // The budget: every metric, each no larger than the delay where it first breaks.
    let budget = s["budget"].as_array().unwrap();
    assert_eq!(budget.len(), 5);
    for b in budget {
        let n = b["largest_delay_steps"].as_u64().unwrap_or(0);
        assert!(n < margin, "{b}");
        assert_eq!(b["tolerance_pct"], 5.0);
    }
    // The files.
    let csv = std::fs::read_to_string(out.join("latency.csv")).unwrap();
    assert_eq!(csv.lines().count(), 22);
    assert!(csv.starts_with("delay_steps,delay_s,wk_rms_m_s2,"));
    assert!(out.join("latency.png").exists());
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("latency.json")).unwrap()).unwrap();
    assert_eq!(json["study"], *s);
}

#[test]
fn an_external_controller_study_matches_the_internal_one() {
    // The scenario's own skyhook and `qrm control skyhook` with the same law:
    // each point's lockstep run equals the offline one, so the tables agree.
    let dir = scratch("lat-ext");
    let scenario = "config/scenarios/demo.toml";
    let internal = study(&[
        "study",
        "latency",
        "--scenario",
        scenario,
        "--delays",
        "0,3",
        "--out",
        dir.join("internal").to_str().unwrap(),
        "--json",
    ]);
    let external = study(&[
        "study",
        "latency",
        "--scenario",
        scenario,
        "--delays",
        "0,3",
        "--controller-cmd",
        &format!(
            "{} control skyhook --instance {{instance}} --wait poll",
            common::QRM
        ),
        "--out",
        dir.join("external").to_str().unwrap(),
        "--json",
    ]);
    assert_eq!(internal["study"]["points"], external["study"]["points"]);
    assert!(dir.join("external/runs/delay-3/trajectory.csv").exists());
}

#[test]
fn bad_sweeps_are_refused_by_name() {
    let dir = scratch("lat-bad");
    for (args, words) in [
        (vec!["--delays", "0..300"], vec!["--delays", "[0, 255]"]),
        (vec!["--delays", "5..1"], vec!["backwards"]),
        (vec!["--delays", "0..4", "--step", "0"], vec!["--step"]),
        (vec!["--tolerance-pct=-1"], vec!["tolerance_pct"]),
        (vec!["--gain-n-s", "inf"], vec!["--gain-n-s"]),
    ] {
        let out_dir = dir.join("x");
        let mut a = vec![
            "study",
            "latency",
            "--scenario",
            BUMP,
            "--out",
            out_dir.to_str().unwrap(),
        ];
        a.extend_from_slice(&args);
        let out = qrm(&a);
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{args:?} accepted");
        assert!(words.iter().all(|w| err.contains(w)), "{args:?}: {err}");
    }
}

#[test]
fn a_recorded_runs_delay_profile_takes_its_place_among_the_fixed_delays() {
    let dir = scratch("lat-profile");
    let inst = common::instance("lat-profile");
    let run = dir.join("realtime");
    let plant = common::Proc::spawn(
        "plant",
        &[
            "plant",
            "--scenario",
            "config/scenarios/demo.toml",
            "--instance",
            &inst,
            "--damper",
            "external",
            "--record",
            run.to_str().unwrap(),
            "--no-plots",
            "--json",
        ],
    );
    let ctl = common::Proc::spawn(
        "control",
        &[
            "control",
            "skyhook",
            "--max-torque-nm",
            "400",
            "--instance",
            &inst,
            // Beside a realtime plant: asleep on `tick` between samples.
            "--wait",
            "event",
        ],
    );
    check(&plant.finish(std::time::Duration::from_secs(60)), "plant");
    check(&ctl.finish(std::time::Duration::from_secs(30)), "control");
    let v = study(&[
        "study",
        "latency",
        "--scenario",
        "config/scenarios/demo.toml",
        "--delays",
        "0..8",
        "--profile",
        run.to_str().unwrap(),
        "--out",
        dir.join("study").to_str().unwrap(),
        "--json",
    ]);
    let p = &v["profile"];
    // The replay is the run again, and it sits at the fixed delay of the
    // sweep nearest it.
    assert_eq!(
        p["point"]["wk_rms_m_s2"], p["realtime_run"]["wk_rms_m_s2"],
        "{p}"
    );
    let n = p["equivalent_delay_steps"].as_u64().expect("a fixed delay");
    let wk = p["point"]["wk_rms_m_s2"].as_f64().unwrap();
    assert_eq!(n, nearest_delay(&v["study"], wk), "{p}");
}

#[test]
fn a_profile_of_commands_three_steps_old_sits_at_the_fixed_delay_of_three() {
    // A lockstep run with --delay-steps 3, as a realtime run: every command
    // acted three steps after its sample, so its replay is the sweep's point
    // at 3, bit for bit.
    let dir = scratch("lat-profile3");
    let inst = common::instance("lat-profile3");
    let lock = dir.join("lockstep");
    let plant = common::Proc::spawn(
        "plant",
        &[
            "plant",
            "--scenario",
            "config/scenarios/demo.toml",
            "--instance",
            &inst,
            "--mode",
            "lockstep",
            "--damper",
            "external",
            "--delay-steps",
            "3",
            "--record",
            lock.to_str().unwrap(),
            "--no-plots",
            "--json",
        ],
    );
    let ctl = common::Proc::spawn(
        "control",
        &[
            "control",
            "skyhook",
            "--max-torque-nm",
            "400",
            "--instance",
            &inst,
            "--wait",
            "poll",
        ],
    );
    check(&plant.finish(std::time::Duration::from_secs(120)), "plant");
    check(&ctl.finish(std::time::Duration::from_secs(30)), "control");
    let run = dir.join("as-realtime");
    common::as_realtime_run(&lock, &run);
    let v = study(&[
        "study",
        "latency",
        "--scenario",
        "config/scenarios/demo.toml",
        "--delays",
        "0..8",
        "--profile",
        run.to_str().unwrap(),
        "--out",
        dir.join("study").to_str().unwrap(),
        "--json",
    ]);
    let p = &v["profile"];
    assert_eq!(p["equivalent_delay_steps"], 3, "{p}");
    let three = v["study"]["points"]
        .as_array()
        .unwrap()
        .iter()
        .find(|q| q["delay_steps"] == 3)
        .unwrap();
    assert_eq!(p["point"]["wk_rms_m_s2"], three["wk_rms_m_s2"], "{p}");
    assert_eq!(p["point"]["wk_rms_m_s2"], p["realtime_run"]["wk_rms_m_s2"]);
}
