//! Determinism: a committed hash of reference trajectories (rapier's habit).
//! Any change to the model, the integrators, the road generator or the
//! input sampling changes these bits and must be a deliberate update.

use std::path::Path;

use qrm_plant::{InputSampling, IntegratorKind, Params, Scenario, Simulation};

fn trajectory_hash(
    road: &str,
    controller: &str,
    integrator: IntegratorKind,
    inputs: InputSampling,
) -> u64 {
    let text =
        format!("duration_s = 3.0\ndt_s = 0.001\n[road]\n{road}\n[controller]\n{controller}\n");
    let mut sc = Scenario::from_toml_str(&text, Path::new(".")).unwrap();
    sc.integrator = integrator;
    sc.inputs = inputs;
    let sim = Simulation::new(Params::TABLE1, &sc).unwrap();
    let mut h: u64 = 0xcbf29ce484222325;
    for s in sim {
        let x = s.state.to_array();
        let extra = [
            s.outputs.fz_n,
            s.outputs.fx_n,
            s.inputs.u_m,
            s.inputs.t_a_nm,
        ];
        for v in x.iter().chain(&extra) {
            for b in v.to_bits().to_le_bytes() {
                h ^= b as u64;
                h = h.wrapping_mul(0x100000001b3);
            }
        }
    }
    h
}

const CLASS_C: &str = "kind = \"iso8608\"\nspeed_m_s = 22.222\nclass = \"C\"\nseed = 1";
const BUMP: &str =
    "kind = \"cosine_bump\"\nspeed_m_s = 5.0\nheight_m = 0.05\nlength_m = 0.5\nstart_m = 1.0";
const PASSIVE: &str = "kind = \"passive\"";
const SKYHOOK: &str = "kind = \"skyhook\"\nc_sky_n_s_m = 1500.0";

#[test]
fn runs_repeat_bit_for_bit() {
    for inputs in [InputSampling::Exact, InputSampling::Sampled] {
        let a = trajectory_hash(CLASS_C, SKYHOOK, IntegratorKind::Rk4, inputs);
        let b = trajectory_hash(CLASS_C, SKYHOOK, IntegratorKind::Rk4, inputs);
        assert_eq!(a, b);
    }
    // Sampled and exact inputs are different laws: they must differ.
    assert_ne!(
        trajectory_hash(CLASS_C, PASSIVE, IntegratorKind::Rk4, InputSampling::Exact),
        trajectory_hash(
            CLASS_C,
            PASSIVE,
            IntegratorKind::Rk4,
            InputSampling::Sampled
        )
    );
}

#[test]
fn golden_trajectory_hashes() {
    let cases = [
        (
            "bump rk4 exact passive",
            BUMP,
            PASSIVE,
            IntegratorKind::Rk4,
            InputSampling::Exact,
            GOLDEN[0],
        ),
        (
            "class C rk4 exact passive",
            CLASS_C,
            PASSIVE,
            IntegratorKind::Rk4,
            InputSampling::Exact,
            GOLDEN[1],
        ),
        (
            "class C rk4 sampled skyhook",
            CLASS_C,
            SKYHOOK,
            IntegratorKind::Rk4,
            InputSampling::Sampled,
            GOLDEN[2],
        ),
        (
            "class C heun sampled passive",
            CLASS_C,
            PASSIVE,
            IntegratorKind::Heun,
            InputSampling::Sampled,
            GOLDEN[3],
        ),
        (
            "bump semi-implicit euler exact",
            BUMP,
            PASSIVE,
            IntegratorKind::SemiImplicitEuler,
            InputSampling::Exact,
            GOLDEN[4],
        ),
    ];
    let mut report = String::new();
    let mut ok = true;
    for (name, road, ctl, integ, inputs, want) in cases {
        let got = trajectory_hash(road, ctl, integ, inputs);
        report.push_str(&format!("    {got:#018x}, // {name}\n"));
        ok &= got == want;
    }
    assert!(
        ok,
        "trajectory hashes changed; if deliberate, commit:\n{report}"
    );
}

/// x86_64 Linux (glibc libm sin/cos); another libm may differ in the last bit.
const GOLDEN: [u64; 5] = [
    0x7d42440575aee406, // bump rk4 exact passive
    0x423c609aab1e98ee, // class C rk4 exact passive
    0xe8e8afb737ba03b3, // class C rk4 sampled skyhook
    0xa3783dd63045518b, // class C heun sampled passive
    0xa17b58ce284b5ded, // bump semi-implicit euler exact
];
