//! Checks against `spec/reference_values.json` (an independent DOP853
//! reference, computed apart from this code) and the exact checks of docs/model.md §12: equilibrium,
//! linear modes, energy conservation, integrator stability, bump summaries.

use std::path::{Path, PathBuf};

use qrm_plant::road::CosineBump;
use qrm_plant::{
    equilibrium, linearize, Inputs, Integrator, IntegratorKind, Model, Params, RideMetrics,
    RoadProfile, Scenario, Simulation, StageInputs, State,
};
use serde_json::Value;

fn reference() -> Value {
    // The repository's copy; QRM_SPEC_DIR points at another one.
    let dir = std::env::var("QRM_SPEC_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|_| Path::new(env!("CARGO_MANIFEST_DIR")).join("../spec"));
    let f = dir.join("reference_values.json");
    let text = std::fs::read_to_string(&f)
        .unwrap_or_else(|e| panic!("{}: {e} (set QRM_SPEC_DIR to its folder)", f.display()));
    serde_json::from_str(&text).expect("reference_values.json parses")
}

fn f(v: &Value, path: &str) -> f64 {
    let mut cur = v;
    for key in path.split('/') {
        cur = &cur[key];
    }
    cur.as_f64()
        .unwrap_or_else(|| panic!("{path} is not a number"))
}

#[test]
fn table1_matches_reference_params() {
    let r = reference();
    let p = Params::TABLE1;
    let pairs = [
        ("g", p.g),
        ("s", p.s),
        ("a", p.a),
        ("b", p.b),
        ("h", p.h),
        ("r0", p.r0),
        ("mC", p.m_c),
        ("mK", p.m_k),
        ("mW", p.m_w),
        ("thK", p.theta_k),
        ("thW", p.theta_w),
        ("Ts0", p.t_s0),
        ("cs", p.c_s),
        ("ds", p.d_s),
        ("cx", p.c_x),
        ("cz", p.c_z),
        ("dx", p.d_x),
        ("mu", p.mu),
    ];
    for (k, v) in pairs {
        assert_eq!(f(&r, &format!("params/{k}")), v, "{k}");
    }
}

#[test]
fn equilibrium_matches_reference_to_1e_12() {
    let r = reference();
    let eq = equilibrium(&Params::TABLE1, 0.0).unwrap();
    let checks = [
        ("beta_st_rad", eq.beta_st_rad),
        ("z_st_m", eq.z_st_m),
        ("Fz_st_N", eq.fz_st_n),
        ("rs_st_m", eq.rs_st_m),
        ("tire_deflection_m", eq.tire_deflection_m),
        ("Ts_st_Nm", eq.ts_st_nm),
        ("wheel_centre_x_behind_B_m", eq.wheel_centre_behind_b_m),
    ];
    for (k, v) in checks {
        let want = f(&r, &format!("equilibrium/{k}"));
        assert!(
            (v - want).abs() <= 1e-12 * want.abs().max(1.0),
            "{k}: {v} vs {want}"
        );
    }
    assert!(eq.iterations <= 6, "{} Newton steps", eq.iterations);
}

#[test]
fn linear_modes_match_reference_to_1e_6() {
    let r = reference();
    let p = Params::TABLE1;
    let m = Model::new(p).unwrap();
    let eq = equilibrium(&p, 0.0).unwrap();
    let lin = linearize(&m, &eq.state(), &Inputs::default());
    let rel = |a: f64, b: f64| ((a - b) / b).abs();
    let modes = r["linear"]["modes"].as_array().unwrap();
    // Complex modes: body and wheel spin.
    for (name, idx) in [("body", 0usize), ("wheel_spin", 3)] {
        let ours = lin.modes.iter().find(|m| m.name == name).expect(name);
        let theirs = &modes[idx];
        assert!(
            rel(ours.f_n_hz, f(theirs, "f_n_Hz")) < 1e-6,
            "{name} f_n {}",
            ours.f_n_hz
        );
        assert!(
            rel(ours.zeta, f(theirs, "zeta")) < 1e-6,
            "{name} zeta {}",
            ours.zeta
        );
        assert!(
            rel(ours.f_damped_hz, f(theirs, "f_damped_Hz")) < 1e-6,
            "{name} f_d"
        );
    }
    // Wheel hop: an overdamped real pair.
    let hop = lin.modes.iter().find(|m| m.name == "wheel_hop").unwrap();
    let l1 = f(&modes[1], "eig_re");
    let l2 = f(&modes[2], "eig_re");
    let mut ours: Vec<f64> = hop.eigenvalues.iter().map(|e| e[0]).collect();
    ours.sort_by(|a, b| b.total_cmp(a));
    assert!(
        rel(ours[0], l1) < 1e-6 && rel(ours[1], l2) < 1e-6,
        "{ours:?}"
    );
    assert!(hop.eigenvalues.iter().all(|e| e[1] == 0.0));
    assert!(rel(hop.zeta, 1.1046) < 1e-3, "equivalent zeta {}", hop.zeta);
    assert!(
        rel(hop.f_n_hz, 12.04) < 1e-3,
        "equivalent f_n {}",
        hop.f_n_hz
    );
    // phi is cyclic: one eigenvalue is 0.
    assert!(lin
        .eigenvalues
        .iter()
        .any(|e| e[0].abs() < 1e-6 && e[1].abs() < 1e-6));
    assert_eq!(lin.modes.len(), 3);
}

#[test]
fn undamped_frequencies_match_reference() {
    let r = reference();
    let mut p = Params::TABLE1;
    p.d_s = 0.0;
    p.d_x = 0.0;
    let m = Model::new(p).unwrap();
    let eq = equilibrium(&p, 0.0).unwrap();
    let lin = linearize(&m, &eq.state(), &Inputs::default());
    let want = r["linear"]["undamped_f_Hz"].as_array().unwrap();
    for (name, w) in ["body", "wheel_hop", "wheel_spin"].iter().zip(want) {
        let mode = lin.modes.iter().find(|m| m.name == *name).unwrap();
        let w = w.as_f64().unwrap();
        assert!(
            ((mode.f_n_hz - w) / w).abs() < 1e-6,
            "{name}: {} vs {w}",
            mode.f_n_hz
        );
        assert!(mode.zeta.abs() < 1e-6, "{name} zeta {}", mode.zeta);
    }
}

#[test]
fn energy_is_conserved_without_damping() {
    let mut p = Params::TABLE1;
    p.d_s = 0.0;
    p.d_x = 0.0;
    let m = Model::new(p).unwrap();
    let eq = equilibrium(&p, 0.0).unwrap();
    // Perturbed from rest: chassis 1 cm up, arm kicked, wheel spinning.
    let mut x = State {
        z_m: eq.z_st_m + 0.01,
        beta_rad: eq.beta_st_rad - 0.02,
        z_dot_m_s: 0.05,
        beta_dot_rad_s: 0.3,
        phi_dot_rad_s: 0.2,
        ..eq.state()
    };
    let inputs = StageInputs::constant(Inputs::default());
    let e0 = m.energy(&x, 0.0);
    let (mut kmin, mut kmax) = (f64::INFINITY, 0.0f64);
    let dt = 1e-4;
    let mut worst = 0.0f64;
    for _ in 0..20_000 {
        IntegratorKind::Rk4.step(&m, &mut x, &inputs, dt);
        let out = m.outputs(&x, &Inputs::default());
        assert!(out.contact && !out.slip, "must stay in contact and stick");
        let e = m.energy(&x, 0.0);
        worst = worst.max((e.total_j() - e0.total_j()).abs());
        kmin = kmin.min(e.kinetic_j);
        kmax = kmax.max(e.kinetic_j);
    }
    let rel = worst / e0.total_j().abs();
    assert!(rel < 1e-9, "relative energy drift {rel:e}");
    // Not a trivial run: energy moves between kinetic and potential.
    assert!(kmax - kmin > 1.0, "kinetic energy range {kmin}..{kmax}");

    // With damping on, energy must drop: the check can fail.
    let md = Model::new(Params::TABLE1).unwrap();
    let mut y = State {
        z_m: eq.z_st_m + 0.01,
        ..eq.state()
    };
    let ed0 = md.energy(&y, 0.0).total_j();
    for _ in 0..20_000 {
        IntegratorKind::Rk4.step(&md, &mut y, &inputs, dt);
    }
    assert!(ed0 - md.energy(&y, 0.0).total_j() > 1.0);
}

/// Spectral radius of the step map linearized at equilibrium (the cyclic
/// phi root, amplification exactly 1, left out): the library's own.
fn spectral_radius(kind: IntegratorKind, dt: f64, p: Params) -> f64 {
    let m = Model::new(p).unwrap();
    let eq = equilibrium(&p, 0.0).unwrap();
    qrm_plant::stability::step_spectral_radius(&m, kind, &eq.state(), &Inputs::default(), dt)
}

#[test]
fn integrators_have_the_reference_spectral_radius() {
    let r = reference();
    for (kind, key) in [
        (IntegratorKind::Rk4, "rk4"),
        (IntegratorKind::Heun, "heun"),
        (IntegratorKind::SemiImplicitEuler, "symplectic_euler"),
    ] {
        for dt in ["0.001", "0.0001"] {
            let want = f(
                &r,
                &format!("stiffness/contact_stick/dt={dt}/spectral_radius/{key}"),
            );
            let got = spectral_radius(kind, dt.parse().unwrap(), Params::TABLE1);
            assert!((got - want).abs() < 1e-7, "{key} dt={dt}: {got} vs {want}");
        }
    }
}

fn bump_run(v: f64, dt: f64, kind: IntegratorKind) -> qrm_plant::RideSummary {
    let text = format!(
        "duration_s = 3.0\ndt_s = {dt}\n[road]\nkind = \"cosine_bump\"\nspeed_m_s = {v}\nheight_m = 0.05\nlength_m = 0.5\nstart_m = 1.0\n"
    );
    let mut sc = Scenario::from_toml_str(&text, Path::new(".")).unwrap();
    sc.integrator = kind;
    let mut sim = Simulation::new(Params::TABLE1, &sc).unwrap();
    let mut metrics = RideMetrics::new((0.0, 3.0), dt, Params::TABLE1.a, sim.equilibrium());
    while let Some(s) = sim.step() {
        metrics.push(&s);
    }
    metrics.summary()
}

#[test]
fn cosine_bump_summaries_within_rk4_error_band() {
    let r = reference();
    for (v, key) in [(5.0, "v=5"), (22.222, "v=22.222")] {
        let ours = bump_run(v, 0.001, IntegratorKind::Rk4);
        let refs = &r["cosine_bump"][key]["summary_grid_1e-3"];
        let err = &r["cosine_bump"][key]["fixed_step_max_error_vs_dop853"]["rk4_dt=0.001"];
        // "within about 2x the errors of the table" (docs/model.md §12).
        let band_zdd = 2.0 * f(err, "zdd");
        let band_beta = 2.0 * f(err, "beta");
        let band_z = 2.0 * f(err, "z");
        let checks = [
            ("peak_abs_zdd", ours.peak_abs_z_ddot_m_s2, band_zdd),
            ("max_zdd", ours.max_z_ddot_m_s2, band_zdd),
            ("min_zdd", ours.min_z_ddot_m_s2, band_zdd),
            ("max_beta", ours.max_beta_rad, band_beta),
            ("min_beta", ours.min_beta_rad, band_beta),
            ("peak_abs_dbeta", ours.peak_abs_dbeta_rad, band_beta),
            ("max_dz", ours.max_dz_m, band_z),
            ("min_dz", ours.min_dz_m, band_z),
            ("max_Fz", ours.max_fz_n, 2.0 * f(err, "Fz")),
        ];
        for (name, got, band) in checks {
            let want = f(refs, name);
            assert!(
                (got - want).abs() <= band,
                "{key} {name}: {got} vs {want} (band {band})"
            );
        }
        // Airborne time on the 1 ms grid: within two samples.
        let air = f(refs, "airborne_time_s");
        assert!(
            (ours.airborne_s - air).abs() <= 0.002,
            "{key} airborne {} vs {air}",
            ours.airborne_s
        );
        let rms = f(err, "rms_zdd_ref");
        assert!(
            (ours.rms_z_ddot_m_s2 - rms).abs() < 2e-3 * rms,
            "{key} rms {}",
            ours.rms_z_ddot_m_s2
        );
    }
}

#[test]
fn cosine_bump_converges_at_1e_4() {
    let r = reference();
    let ours = bump_run(5.0, 0.0001, IntegratorKind::Rk4);
    let refs = &r["cosine_bump"]["v=5"]["summary_grid_1e-4"];
    let err = &r["cosine_bump"]["v=5"]["fixed_step_max_error_vs_dop853"]["rk4_dt=0.0001"];
    assert!((ours.peak_abs_z_ddot_m_s2 - f(refs, "peak_abs_zdd")).abs() <= 2.0 * f(err, "zdd"));
    assert!((ours.max_beta_rad - f(refs, "max_beta")).abs() <= 2.0 * f(err, "beta"));
    assert!((ours.min_beta_rad - f(refs, "min_beta")).abs() <= 2.0 * f(err, "beta"));
}

#[test]
fn heun_and_semi_implicit_euler_are_less_accurate_than_rk4() {
    // docs/model.md §12: at 1 ms on the 22 m/s bump Heun is 40-100x RK4's error.
    let r = reference();
    let want = f(&r, "cosine_bump/v=22.222/summary_grid_1e-3/max_beta");
    let err = |k| (bump_run(22.222, 0.001, k).max_beta_rad - want).abs();
    let (e_rk4, e_heun, e_sie) = (
        err(IntegratorKind::Rk4),
        err(IntegratorKind::Heun),
        err(IntegratorKind::SemiImplicitEuler),
    );
    assert!(e_heun > 5.0 * e_rk4, "rk4 {e_rk4:e} heun {e_heun:e}");
    assert!(e_sie > 5.0 * e_rk4, "rk4 {e_rk4:e} sie {e_sie:e}");
}

#[test]
fn reference_bump_is_the_scenario_bump() {
    let b = CosineBump::reference(5.0).unwrap();
    let road = RoadProfile::CosineBump(b);
    assert_eq!(road.sample(0.25).u_m, 0.05);
}

#[test]
fn linear_theory_rms_on_random_roads_matches_reference() {
    use qrm_plant::linearize::linear_rms_z_ddot;
    use qrm_plant::road::{Iso8608Road, Iso8608Spec};
    let r = reference();
    let p = Params::TABLE1;
    let m = Model::new(p).unwrap();
    let eq = equilibrium(&p, 0.0).unwrap();
    for (phi0, key) in [
        (1e-6, "phi0=1e-06"),
        (16e-6, "phi0=1.6e-05"),
        (256e-6, "phi0=0.000256"),
    ] {
        let road = Iso8608Road::seeded(Iso8608Spec::reference(22.222, phi0), 1).unwrap();
        let got = linear_rms_z_ddot(&m, &eq.state(), &road);
        let want = f(
            &r,
            &format!("random_road_linear_theory/rms_zdd_linear/{key}/discrete_sum"),
        );
        assert!(((got - want) / want).abs() < 1e-6, "{key}: {got} vs {want}");
    }
}
