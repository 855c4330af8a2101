//! FMI helpers: the venv's python with FMPy, and FMUs exported by `qrm fmu export`.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::OnceLock;

use super::{check, QRM};

/// A python with FMPy: $QRM_PYTHON (`.ci/run` installs FMPy 0.3.32 into its
/// venv; one without FMPy is an error of the set-up), else
/// target/qrm-py-venv when it has FMPy; `None` otherwise (the tests skip).
pub fn fmpy_python() -> Option<&'static PathBuf> {
    static PY: OnceLock<Option<PathBuf>> = OnceLock::new();
    PY.get_or_init(|| {
        let has = |py: &Path| {
            py.exists()
                && Command::new(py)
                    .args(["-c", "import fmpy, numpy"])
                    .output()
                    .is_ok_and(|o| o.status.success())
        };
        if let Some(p) = std::env::var_os("QRM_PYTHON") {
            let p = PathBuf::from(p);
            assert!(
                has(&p),
                "QRM_PYTHON={} cannot import fmpy and numpy",
                p.display()
            );
            return Some(p);
        }
        let target = Path::new(QRM).parent().unwrap().parent().unwrap();
        let py = target.join("qrm-py-venv/bin/python");
        has(&py).then_some(py)
    })
    .as_ref()
}

/// False (after saying so) where there is no FMPy to run `test` with.
pub fn have_fmpy(test: &str) -> bool {
    let there = fmpy_python().is_some();
    if !there {
        super::skip(
            test,
            "no python with FMPy: set QRM_PYTHON, or `target/qrm-py-venv/bin/pip install fmpy==0.3.32` \
             (`bash .ci/run` does)",
        );
    }
    there
}

/// `qrm fmu export ARGS --out DIR/NAME`, which must succeed; the FMU's path.
pub fn export(dir: &Path, name: &str, args: &[&str]) -> PathBuf {
    let out = dir.join(name);
    let mut all = vec!["fmu", "export", "--out", out.to_str().unwrap()];
    all.extend_from_slice(args);
    check(&super::qrm(&all), &format!("qrm {}", all.join(" ")));
    out
}

/// A script of tests/fmu run by the FMPy python, to completion.
pub fn run_script(script: &str, args: &[&Path]) -> Output {
    let py = fmpy_python().expect("checked by have_fmpy");
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fmu")
        .join(script);
    Command::new(py)
        .arg(path)
        .args(args)
        .current_dir(std::env::temp_dir())
        .output()
        .unwrap()
}
