//! The plant as an FMU (`qrm fmu export`), judged by FMPy: every kind of
//! FMU validates, the plant FMU's trajectory is `qrm simulate --inputs
//! sampled`'s bit for bit (plate inputs and a baked road, FMI 2 and 3),
//! saved states step the same bits twice, and bad calls are refused with a
//! logged reason while the instance goes on working.

use crate::common;

use std::path::Path;

use common::fmi::{export, fmpy_python, have_fmpy, run_script};
use common::{check, qrm, scratch};

const BUMP: &str = "config/scenarios/cosine_bump_5ms.toml";
const SKYHOOK_CLASS_C: &str = "config/scenarios/skyhook_class_c.toml";
const DRIVE_FILE: &str = "config/scenarios/drive_file_example.toml";

fn scenario(path: &str) -> String {
    format!("{}/{path}", env!("CARGO_MANIFEST_DIR"))
}

/// `qrm simulate --inputs sampled` of `path` into `dir/name`.
fn simulate(dir: &Path, name: &str, path: &str) -> std::path::PathBuf {
    let out = dir.join(name);
    let s = scenario(path);
    check(
        &qrm(&[
            "simulate",
            "--scenario",
            &s,
            "--inputs",
            "sampled",
            "--out",
            out.to_str().unwrap(),
        ]),
        "qrm simulate",
    );
    out
}

fn check_fmu(fmu: &Path, trajectory: &Path) -> String {
    let out = run_script("check_plant_fmu.py", &[fmu, trajectory]);
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        out.status.success(),
        "{} against {}:\n{text}",
        fmu.display(),
        trajectory.display()
    );
    for needle in [
        "rows equal",
        "the same bits, the trajectory's",
        "fmpy.simulate_fmu:",
        "fmpy simulate:",
        "reset: the first 10 rows again",
    ] {
        assert!(text.contains(needle), "no `{needle}` in:\n{text}");
    }
    text
}

#[test]
fn fmpy_validates_every_kind_of_fmu_in_both_versions() {
    if !have_fmpy("fmu_export::fmpy_validates_every_kind_of_fmu_in_both_versions") {
        return;
    }
    let dir = scratch("fmu-validate");
    let baked = scenario(SKYHOOK_CLASS_C);
    for fmi in ["2", "3"] {
        let kinds: [(&str, Vec<&str>); 4] = [
            ("plant", vec![]),
            ("baked", vec!["--scenario", &baked]),
            ("skyhook", vec!["--model", "skyhook"]),
            ("fault", vec!["--model", "fault"]),
        ];
        for (name, args) in kinds {
            let mut a = vec!["--fmi", fmi];
            a.extend(args);
            let fmu = export(&dir, &format!("{name}{fmi}.fmu"), &a);
            let out = std::process::Command::new(fmpy_python().unwrap())
                .args(["-m", "fmpy", "validate"])
                .arg(&fmu)
                .output()
                .unwrap();
            let text = String::from_utf8_lossy(&out.stdout);
            assert!(
                out.status.success(),
                "fmpy validate {name} FMI {fmi}: {text}"
            );
            assert!(text.contains("No problems found"), "{text}");
        }
    }
}

#[test]
fn the_plant_fmu_with_plate_inputs_equals_qrm_simulate_bit_for_bit() {
    if !have_fmpy("fmu_export::the_plant_fmu_with_plate_inputs_equals_qrm_simulate_bit_for_bit") {
        return;
    }
    let dir = scratch("fmu-plate-inputs");
    for (name, path) in [("bump", BUMP), ("class_c", SKYHOOK_CLASS_C)] {
        let trajectory = simulate(&dir, &format!("{name}.csv"), path);
        // Started where `qrm simulate` starts: on the road's plate at t = 0.
        let s = scenario(path);
        for fmi in ["2", "3"] {
            let fmu = export(
                &dir,
                &format!("{name}{fmi}.fmu"),
                &["--fmi", fmi, "--start-as", &s],
            );
            let text = check_fmu(&fmu, &trajectory);
            assert!(text.contains("plate inputs"), "{text}");
        }
    }
}

#[test]
fn the_plant_fmu_with_a_baked_road_equals_qrm_simulate_bit_for_bit() {
    if !have_fmpy("fmu_export::the_plant_fmu_with_a_baked_road_equals_qrm_simulate_bit_for_bit") {
        return;
    }
    let dir = scratch("fmu-baked-road");
    // The ISO 8608 road (its phases from the seed) and a drive file, which
    // the FMU carries in resources/road/.
    for (name, path) in [("class_c", SKYHOOK_CLASS_C), ("drive", DRIVE_FILE)] {
        let trajectory = simulate(&dir, &format!("{name}.csv"), path);
        let s = scenario(path);
        for fmi in ["2", "3"] {
            let fmu = export(
                &dir,
                &format!("{name}{fmi}.fmu"),
                &["--fmi", fmi, "--scenario", &s, "--inputs", "sampled"],
            );
            let text = check_fmu(&fmu, &trajectory);
            assert!(text.contains("baked road"), "{text}");
        }
    }
}

#[test]
fn bad_calls_are_refused_with_a_logged_reason_and_the_instance_goes_on() {
    if !have_fmpy("fmu_export::bad_calls_are_refused_with_a_logged_reason_and_the_instance_goes_on")
    {
        return;
    }
    let dir = scratch("fmu-refusals");
    for fmi in ["2", "3"] {
        let fmu = export(&dir, &format!("plant{fmi}.fmu"), &["--fmi", fmi]);
        let out = run_script("check_refusals.py", &[&fmu]);
        let text = String::from_utf8_lossy(&out.stdout).into_owned();
        assert!(
            out.status.success(),
            "FMI {fmi}:\n{text}{}",
            String::from_utf8_lossy(&out.stderr)
        );
        let lines = |head: &str| text.lines().filter(|l| l.starts_with(head)).count();
        assert_eq!(lines("refused: "), 12, "FMI {fmi}:\n{text}");
        assert_eq!(lines("usable: "), 3, "FMI {fmi}:\n{text}");
        assert_eq!(
            lines("[ERROR] "),
            12,
            "every refusal logged, FMI {fmi}:\n{text}"
        );
        for logged in [
            "c_s_nm_rad = -1 refused: it must be finite and in [0.001, 1000000000]",
            "dt_s = inf refused",
            "valueReference 9999 is no variable of this FMU",
            "z_m is an output: it cannot be set",
            "u_m = NaN refused: it must be finite and in [-10, 10]",
            "m_c_kg is a fixed parameter",
            "is not a whole number (>= 1) of the internal step dt_s = 0.001 s; the instance is unchanged",
            "currentCommunicationPoint = 1 s refused: the FMU is at t = 0 s",
            "not allowed while the instance is Terminated",
            "is not this FMU's",
            "usable: stepped to t = 0.004 after the refusals",
        ] {
            assert!(text.contains(logged), "FMI {fmi}: no `{logged}` in:\n{text}");
        }
    }
}

#[test]
fn qrm_fmu_export_refuses_bad_flags_naming_them() {
    let dir = scratch("fmu-export-flags");
    let out = dir.join("x.fmu");
    let o = out.to_str().unwrap();
    let s = scenario(BUMP);
    let cases: [(&[&str], &str); 7] = [
        (
            &["--start", "c_s_nm_rad=-1"],
            "c_s_nm_rad = -1 refused: it must be finite and in [0.001, 1000000000]",
        ),
        (
            &["--start", "k_nm=1"],
            "k_nm is no variable of this model; the parameters and inputs are: g_m_s2",
        ),
        (&["--start", "z_m=0.1"], "z_m is an output"),
        (&["--start", "mu"], "give NAME=VALUE"),
        (
            &["--model", "skyhook", "--scenario", &s],
            "--scenario is for --model plant",
        ),
        (
            &["--dt-s", "0.0010000005"],
            "`--dt-s` = 0.0010000005 is not allowed: must be a whole number of nanoseconds",
        ),
        (
            &["--library", "/nonexistent/libqrm_fmu.so"],
            "ExportError::Library: /nonexistent/libqrm_fmu.so",
        ),
    ];
    for (args, needle) in cases {
        let mut a = vec!["fmu", "export", "--out", o];
        a.extend_from_slice(args);
        let r = qrm(&a);
        let err = String::from_utf8_lossy(&r.stderr);
        assert_eq!(r.status.code(), Some(2), "{args:?}: {err}");
        assert!(err.contains(needle), "{args:?}: no `{needle}` in {err}");
        assert!(!out.exists(), "{args:?} wrote the FMU");
    }
    check(&qrm(&["fmu", "export", "--out", o]), "a first export");
    let again = qrm(&["fmu", "export", "--out", o]);
    let err = String::from_utf8_lossy(&again.stderr);
    assert!(
        err.contains("exists: choose another --out, or pass --overwrite"),
        "{err}"
    );
    check(
        &qrm(&["fmu", "export", "--out", o, "--overwrite"]),
        "an overwrite",
    );
}

/// The body of docs/fmi.md's fenced block with the info string `tag`.
fn doc_block(doc: &str, tag: &str) -> String {
    let open = format!("```{tag}\n");
    let a = doc
        .find(&open)
        .unwrap_or_else(|| panic!("docs/fmi.md has no ```{tag} block"))
        + open.len();
    doc[a..a + doc[a..].find("```").unwrap()].to_string()
}

/// Runs a shell block's `qrm fmu export` lines (their comments cut, the
/// repository's config/ made absolute, `extra` added) with this build's qrm in `dir`.
fn run_exports(block: &str, dir: &Path, extra: &[&str]) {
    for line in block.lines().filter(|l| l.starts_with("qrm fmu export")) {
        let command = line.split('#').next().unwrap_or(line);
        let config = format!("{}/config/", env!("CARGO_MANIFEST_DIR"));
        let mut words: Vec<String> = command
            .split_whitespace()
            .skip(1)
            .map(|w| w.replace("config/", &config))
            .collect();
        words.extend(extra.iter().map(|w| w.to_string()));
        let out = std::process::Command::new(common::QRM)
            .args(&words)
            .current_dir(dir)
            .output()
            .unwrap();
        check(&out, line);
    }
}

/// docs/fmi.md's variable tables, written from the models' own tables
/// (`QRM_BLESS_FMI_DOC=1` writes them).
#[test]
fn docs_fmi_md_lists_the_variables_the_fmus_have() {
    use qrm_fmi::plant::PlantSpec;
    use qrm_fmi::skyhook::SkyhookSpec;
    use qrm_fmi::variable::markdown_table;
    let plant = PlantSpec {
        rover: qrm_plant::Params::TABLE1,
        dt_s: 0.001,
        integrator: qrm_plant::IntegratorKind::Rk4,
        scenario: None,
        duration_s: 10.0,
    };
    let skyhook = SkyhookSpec {
        c_sky_n_s_m: 2000.0,
        max_torque_nm: 0.0,
        a_m: 0.4,
        faults: true,
    };
    let tables = [
        ("plant", markdown_table(&qrm_fmi::plant::variables(&plant))),
        (
            "skyhook",
            markdown_table(&qrm_fmi::skyhook::variables(&skyhook)),
        ),
    ];
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("docs/fmi.md");
    let mut doc = std::fs::read_to_string(&path).unwrap();
    for (name, table) in tables {
        let open = format!("<!-- variables:{name} -->\n");
        let close = "<!-- /variables -->";
        let a = doc
            .find(&open)
            .unwrap_or_else(|| panic!("docs/fmi.md has no {open}"))
            + open.len();
        let b = a + doc[a..].find(close).expect("a closing marker");
        if std::env::var_os("QRM_BLESS_FMI_DOC").is_some() {
            doc.replace_range(a..b, &table);
        } else {
            assert_eq!(
                doc[a..b],
                table,
                "docs/fmi.md's {name} table is not the model's: QRM_BLESS_FMI_DOC=1 cargo test ... docs_fmi_md"
            );
        }
    }
    if std::env::var_os("QRM_BLESS_FMI_DOC").is_some() {
        std::fs::write(&path, doc).unwrap();
    }
}

/// The FMPy example of docs/fmi.md, run as it is written there.
#[test]
fn the_fmpy_example_of_docs_fmi_md_runs() {
    if !have_fmpy("fmu_export::the_fmpy_example_of_docs_fmi_md_runs") {
        return;
    }
    let dir = scratch("fmu-doc-example");
    let doc =
        std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("docs/fmi.md")).unwrap();
    // The shell block's exports, with this build's qrm.
    run_exports(&doc_block(&doc, "sh"), &dir, &[]);
    let script = dir.join("example.py");
    std::fs::write(&script, doc_block(&doc, "python")).unwrap();
    let out = std::process::Command::new(fmpy_python().unwrap())
        .arg(&script)
        .current_dir(&*dir)
        .output()
        .unwrap();
    let text = check(&out, "the docs/fmi.md example");
    assert!(text.contains("peak chassis lift"), "{text}");
    assert!(
        text.contains("the same bits after a rollback: True"),
        "{text}"
    );
}

/// The columns `names` of a CSV, as floats, row by row.
fn columns(path: &Path, names: &[&str]) -> Vec<Vec<f64>> {
    let text = std::fs::read_to_string(path).unwrap();
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let at: Vec<usize> = names
        .iter()
        .map(|n| {
            header
                .iter()
                .position(|h| h == n)
                .unwrap_or_else(|| panic!("{} has no {n}", path.display()))
        })
        .collect();
    lines
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            at.iter().map(|&i| f[i].parse().unwrap()).collect()
        })
        .collect()
}

fn same_bits(a: &Path, b: &Path, what: &str) {
    const NAMES: [&str; 8] = [
        "z_m",
        "beta_rad",
        "phi_rad",
        "z_dot_m_s",
        "beta_dot_rad_s",
        "phi_dot_rad_s",
        "delta_m",
        "t_a_nm",
    ];
    let (x, y) = (columns(a, &NAMES), columns(b, &NAMES));
    assert_eq!(x.len(), y.len(), "{what}: rows");
    for (k, (r, s)) in x.iter().zip(&y).enumerate() {
        for (i, (u, v)) in r.iter().zip(s).enumerate() {
            assert_eq!(
                u.to_bits(),
                v.to_bits(),
                "{what}: row {k} {}: {u} vs {v}",
                NAMES[i]
            );
        }
    }
}

/// docs/fmi.md's co-simulation of the plant FMU and the skyhook FMU by
/// FMPy alone: in the Gauss-Seidel order it is the lockstep run with `qrm
/// control skyhook`, in the Jacobi order `qrm simulate --delay-steps 1`.
#[test]
fn the_cosimulation_of_docs_fmi_md_equals_the_lockstep_run() {
    if !have_fmpy("fmu_export::the_cosimulation_of_docs_fmi_md_equals_the_lockstep_run") {
        return;
    }
    let dir = scratch("fmu-cosim");
    let doc =
        std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("docs/fmi.md")).unwrap();
    let script = dir.join("cosim.py");
    std::fs::write(&script, doc_block(&doc, "python cosim")).unwrap();
    let s = scenario(SKYHOOK_CLASS_C);
    let (record, _) = common::lockstep_run(
        "fmu-cosim",
        &s,
        &["skyhook", "--c-sky-n-s-m", "2000", "--max-torque-nm", "400"],
        &dir,
    );
    let lockstep = record.join("trajectory.csv");
    let delayed = dir.join("delay1.csv");
    check(
        &qrm(&[
            "simulate",
            "--scenario",
            &s,
            "--inputs",
            "sampled",
            "--delay-steps",
            "1",
            "--out",
            delayed.to_str().unwrap(),
        ]),
        "qrm simulate --delay-steps 1",
    );
    for fmi in ["2", "3"] {
        run_exports(
            &doc_block(&doc, "sh cosim"),
            &dir,
            &["--fmi", fmi, "--overwrite"],
        );
        for (order, twin) in [("seidel", &lockstep), ("jacobi", &delayed)] {
            let csv = dir.join(format!("{order}{fmi}.csv"));
            let out = std::process::Command::new(fmpy_python().unwrap())
                .arg(&script)
                .args(["road.fmu", "skyhook.fmu", order])
                .arg(&csv)
                .current_dir(&*dir)
                .output()
                .unwrap();
            check(&out, &format!("cosim.py {order} FMI {fmi}"));
            same_bits(
                &csv,
                twin,
                &format!("{order} FMI {fmi} against {}", twin.display()),
            );
        }
    }
}
