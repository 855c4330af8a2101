//! What a hostile or careless input must not do: write through a planted
//! link, overwrite a run's own files, lose rows, skip the digest check, or
//! read without end. Each case is a finding of a probe; each test failed
//! before its fix.

use crate::common;

use std::path::{Path, PathBuf};
use std::time::Duration;

use common::{check, instance, qrm, scratch, Proc};

/// A plant run with internal sources, in lockstep (so it steps without a
/// clock), recorded in `dir/name`.
fn recorded_run(test: &str, dir: &Path, name: &str, seconds: &str) -> PathBuf {
    let rec = dir.join(name);
    let out = common::demo_plant(&[
        "--instance",
        &instance(test),
        "--mode",
        "lockstep",
        "--duration-s",
        seconds,
        "--record",
        rec.to_str().unwrap(),
    ])
    .finish(Duration::from_secs(120));
    check(&out, "plant");
    rec
}

fn text(o: &std::process::Output) -> String {
    format!(
        "{}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    )
}

fn plant_into(test: &str, rec: &Path, extra: &[&str]) -> std::process::Output {
    let inst = instance(test);
    let mut args = vec![
        "--instance",
        &inst,
        "--mode",
        "lockstep",
        "--duration-s",
        "0.2",
        "--record",
        rec.to_str().unwrap(),
    ];
    args.extend_from_slice(extra);
    common::demo_plant(&args).finish(Duration::from_secs(60))
}

#[test]
fn the_flight_log_is_never_written_through_a_planted_link() {
    let dir = scratch("symlink-log");
    let victim = dir.join("victim");
    std::fs::write(&victim, b"precious").unwrap();
    let rec = dir.join("run");
    std::fs::create_dir(&rec).unwrap();
    std::os::unix::fs::symlink(&victim, rec.join("steps.qlog")).unwrap();
    let out = plant_into("symlink-log", &rec, &["--overwrite"]);
    assert_eq!(out.status.code(), Some(2), "{}", text(&out));
    assert!(text(&out).contains("is a symbolic link"), "{}", text(&out));
    assert_eq!(std::fs::read(&victim).unwrap(), b"precious");
    // A dangling link, no --overwrite: the run is refused as one that
    // exists, and the link's target is not created.
    let target = dir.join("made-by-the-link");
    // The refused run took its own files' names back: the link may be gone.
    let _ = std::fs::remove_file(rec.join("steps.qlog"));
    std::os::unix::fs::symlink(&target, rec.join("steps.qlog")).unwrap();
    let out = plant_into("symlink-dangling", &rec, &[]);
    assert_eq!(out.status.code(), Some(2), "{}", text(&out));
    assert!(text(&out).contains("steps.qlog"), "{}", text(&out));
    assert!(!target.exists());
    // Nor through the run's lock file.
    let _ = std::fs::remove_file(rec.join("steps.qlog"));
    std::os::unix::fs::symlink(&victim, rec.join(".qrm-run.lock")).unwrap();
    let out = plant_into("symlink-lock", &rec, &["--overwrite"]);
    assert_eq!(out.status.code(), Some(2), "{}", text(&out));
    assert!(text(&out).contains("is a symbolic link"), "{}", text(&out));
    assert_eq!(std::fs::read(&victim).unwrap(), b"precious");
}

/// Every file of a run folder, name to bytes (the lock aside).
fn folder_bytes(dir: &Path) -> std::collections::BTreeMap<String, Vec<u8>> {
    std::fs::read_dir(dir)
        .unwrap()
        .flatten()
        .filter(|e| e.file_type().is_ok_and(|t| t.is_file()))
        .map(|e| (e.file_name().to_string_lossy().into_owned(), e.path()))
        .filter(|(n, _)| n != ".qrm-run.lock")
        .map(|(n, p)| (n, std::fs::read(p).unwrap()))
        .collect()
}

#[test]
fn an_overwrite_refused_at_its_start_puts_the_old_run_back_whole() {
    let dir = scratch("overwrite-refused");
    let rec = recorded_run("overwrite-refused", &dir, "run", "0.2");
    std::fs::write(rec.join("notes.txt"), b"the operator's own").unwrap();
    let before = folder_bytes(&rec);
    assert!(before.contains_key("steps.qlog") && before.contains_key("summary.json"));
    // A lockstep start whose controller never comes: refused after the
    // folder was opened and the new log made.
    let out = plant_into(
        "overwrite-refused",
        &rec,
        &[
            "--damper",
            "external",
            "--connect-timeout-s",
            "0.2",
            "--overwrite",
        ],
    );
    assert_eq!(out.status.code(), Some(2), "{}", text(&out));
    assert!(text(&out).contains("SourcesMissing"), "{}", text(&out));
    assert_eq!(folder_bytes(&rec), before, "the old run, byte for byte");
    let left: Vec<String> = std::fs::read_dir(&rec)
        .unwrap()
        .flatten()
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with(".qrm"))
        .collect();
    assert!(
        left.is_empty(),
        "nothing of the refused start left: {left:?}"
    );
    // The old run is still one: it replays.
    check(&qrm(&["replay", rec.to_str().unwrap()]), "replay");
    // An overwrite that starts replaces it, the operator's file kept.
    let out = plant_into("overwrite-done", &rec, &["--overwrite"]);
    assert_eq!(out.status.code(), Some(0), "{}", text(&out));
    let after = folder_bytes(&rec);
    assert_eq!(
        after.get("notes.txt").map(Vec::as_slice),
        Some(&b"the operator's own"[..])
    );
    assert_ne!(after.get("summary.json"), before.get("summary.json"));
}

#[test]
fn an_export_never_overwrites_the_runs_own_files_nor_loses_rows() {
    let dir = scratch("export-own");
    let rec = recorded_run("export-own", &dir, "run", "1");
    let rec_s = rec.to_str().unwrap();
    for own in [
        "steps.qlog",
        "summary.json",
        "trajectory.csv",
        "scenario.toml",
    ] {
        let target = rec.join(own);
        let before = std::fs::read(&target).unwrap();
        let out = qrm(&["export", rec_s, "--mcap", target.to_str().unwrap()]);
        assert!(!out.status.success(), "{own}: {}", text(&out));
        assert!(
            text(&out).contains("a file of the run itself"),
            "{}",
            text(&out)
        );
        assert_eq!(std::fs::read(&target).unwrap(), before, "{own} untouched");
    }
    // The same file by another path counts too.
    let other = dir.join("other-name.mcap");
    std::fs::hard_link(rec.join("commands.csv"), &other).unwrap();
    let out = qrm(&["export", rec_s, "--mcap", other.to_str().unwrap()]);
    assert!(
        text(&out).contains("a file of the run itself"),
        "{}",
        text(&out)
    );
    // An MCAP beside the run is an output, and may be written again.
    let mcap = rec.join("run.mcap");
    for _ in 0..2 {
        check(
            &qrm(&["export", rec_s, "--mcap", mcap.to_str().unwrap()]),
            "mcap",
        );
    }

    // A log with fewer steps than the CSVs (another, shorter run's): the
    // CSVs are kept unless --force.
    let short = recorded_run("export-short", &dir, "short", "0.3");
    std::fs::copy(short.join("steps.qlog"), rec.join("steps.qlog")).unwrap();
    let traj = std::fs::read(rec.join("trajectory.csv")).unwrap();
    let out = qrm(&["export", rec_s]);
    assert!(!out.status.success(), "{}", text(&out));
    assert!(
        text(&out).contains("trajectory.csv has 1000 rows and the log 300 steps"),
        "{}",
        text(&out)
    );
    assert_eq!(std::fs::read(rec.join("trajectory.csv")).unwrap(), traj);
    check(&qrm(&["export", rec_s, "--force"]), "export --force");
    assert_eq!(
        std::fs::read(rec.join("trajectory.csv")).unwrap(),
        std::fs::read(short.join("trajectory.csv")).unwrap()
    );
}

#[test]
fn a_closed_log_whose_count_was_zeroed_is_refused_and_the_csvs_kept() {
    let dir = scratch("zeroed");
    let rec = recorded_run("zeroed", &dir, "run", "1");
    let log = rec.join("steps.qlog");
    let mut b = std::fs::read(&log).unwrap();
    // The count of complete records, at byte 32 of the fixed header.
    b[32..40].copy_from_slice(&0u64.to_le_bytes());
    std::fs::write(&log, b).unwrap();
    let traj = std::fs::read(rec.join("trajectory.csv")).unwrap();
    for args in [&["export"][..], &["replay"][..]] {
        let mut a = args.to_vec();
        a.push(rec.to_str().unwrap());
        let out = qrm(&a);
        assert!(!out.status.success(), "{args:?}: {}", text(&out));
        assert!(
            text(&out).contains("the count is damaged"),
            "{}",
            text(&out)
        );
    }
    assert_eq!(std::fs::read(rec.join("trajectory.csv")).unwrap(), traj);
}

#[test]
fn a_summary_that_is_not_the_plants_is_an_error_and_digests_are_never_skipped() {
    let dir = scratch("summary");
    let rec = recorded_run("summary", &dir, "run", "1");
    let rec_s = rec.to_str().unwrap();
    let summary = rec.join("summary.json");
    let good = std::fs::read(&summary).unwrap();
    let cases: [(&[u8], &str); 7] = [
        (b"[]", "not a JSON object"),
        (b"null", "not a JSON object"),
        (b"123", "not a JSON object"),
        (b"{}", "no `steps`"),
        (b"{", "summary.json"),
        (b"\xff\xfe{}", "not UTF-8"),
        (b"\x89MCAP0\r\n", "not UTF-8"),
    ];
    for (bytes, says) in cases {
        std::fs::write(&summary, bytes).unwrap();
        for flags in [&[][..], &["--ignore-digests"][..]] {
            let mut a = vec!["replay", rec_s];
            a.extend_from_slice(flags);
            let out = qrm(&a);
            assert!(!out.status.success(), "{bytes:?} {flags:?}: {}", text(&out));
            assert!(
                text(&out).contains("summary.json") && text(&out).contains(says),
                "{bytes:?}: {}",
                text(&out)
            );
        }
        let out = qrm(&["report", rec_s]);
        assert!(!out.status.success(), "report {bytes:?}: {}", text(&out));
        assert!(text(&out).contains("summary.json"), "{}", text(&out));
    }
    // A summary with its steps but no digests, or none at all for a log
    // its plant closed: said, and only --ignore-digests goes past.
    let v: serde_json::Value = serde_json::from_slice(&good).unwrap();
    let mut no_files = v.clone();
    no_files.as_object_mut().unwrap().remove("files");
    std::fs::write(&summary, no_files.to_string()).unwrap();
    let out = qrm(&["replay", rec_s]);
    assert!(
        !out.status.success() && text(&out).contains("no `files` object"),
        "{}",
        text(&out)
    );
    std::fs::remove_file(&summary).unwrap();
    let out = qrm(&["replay", rec_s]);
    assert!(
        !out.status.success() && text(&out).contains("summary.json is missing"),
        "{}",
        text(&out)
    );
    let out = check(&qrm(&["replay", rec_s, "--ignore-digests"]), "replay");
    assert!(out.contains("every row identical"), "{out}");
    // A changed histogram log is found.
    std::fs::write(&summary, &good).unwrap();
    let hlog = rec.join("latency.hlog");
    if hlog.exists() {
        let mut h = std::fs::read(&hlog).unwrap();
        h.push(b'\n');
        std::fs::write(&hlog, h).unwrap();
        let out = qrm(&["replay", rec_s]);
        assert!(text(&out).contains("latency.hlog: "), "{}", text(&out));
    }
}

fn mkfifo(path: &Path) {
    let c = std::ffi::CString::new(path.to_str().unwrap()).unwrap();
    // SAFETY: a valid C string.
    assert_eq!(unsafe { libc::mkfifo(c.as_ptr(), 0o600) }, 0);
}

#[test]
fn devices_and_fifos_are_refused_by_name_never_read() {
    let dir = scratch("devices");
    let fifo = dir.join("drive.csv");
    mkfifo(&fifo);
    for (name, path) in [("zero", Path::new("/dev/zero")), ("fifo", fifo.as_path())] {
        let scenario = dir.join(format!("{name}.toml"));
        std::fs::write(
            &scenario,
            format!(
                "duration_s = 1.0\n[road]\nkind = \"drive_file\"\npath = \"{}\"\n",
                path.display()
            ),
        )
        .unwrap();
        let out = common::Proc::spawn(
            "simulate",
            &[
                "simulate",
                "--scenario",
                scenario.to_str().unwrap(),
                "--out",
                dir.join("out.csv").to_str().unwrap(),
            ],
        )
        .finish(Duration::from_secs(60));
        assert!(!out.status.success(), "{name}: {}", text(&out));
        let kind = if name == "zero" {
            "a character device"
        } else {
            "a FIFO"
        };
        assert!(
            text(&out).contains(&format!("{} is {kind}", path.display())),
            "{}",
            text(&out)
        );
        // A scenario that is itself a link to the device.
        if name == "zero" {
            let link = dir.join("link.toml");
            std::os::unix::fs::symlink("/dev/zero", &link).unwrap();
            let out = common::Proc::spawn(
                "simulate",
                &[
                    "simulate",
                    "--scenario",
                    link.to_str().unwrap(),
                    "--out",
                    "-",
                ],
            )
            .finish(Duration::from_secs(60));
            assert!(
                !out.status.success() && text(&out).contains("is a character device"),
                "{}",
                text(&out)
            );
        }
    }
    // A FIFO as a run's log: export and replay refuse it at once.
    let rec = dir.join("run");
    std::fs::create_dir(&rec).unwrap();
    mkfifo(&rec.join("steps.qlog"));
    for cmd in ["export", "replay"] {
        let out =
            common::Proc::spawn(cmd, &[cmd, rec.to_str().unwrap()]).finish(Duration::from_secs(60));
        assert!(
            !out.status.success() && text(&out).contains("is a FIFO"),
            "{cmd}: {}",
            text(&out)
        );
    }
}

#[test]
fn an_iceoryx2_root_folder_of_another_user_is_refused_naming_its_owner() {
    // SAFETY: geteuid cannot fail.
    if unsafe { libc::geteuid() } != 0 {
        common::skip(
            "hardening::an_iceoryx2_root_folder_of_another_user_is_refused_naming_its_owner",
            "needs root (to give a folder to another user)",
        );
        return;
    }
    let dir = scratch("foreign-root");
    let root = dir.join("iox");
    std::fs::create_dir(&root).unwrap();
    let cfg = dir.join("iox.toml");
    let shm = common::ShmPrefix(format!("fr{}_", std::process::id()));
    std::fs::write(
        &cfg,
        format!(
            "[global]\nroot-path = \"{}/\"\nprefix = \"{}\"\n",
            root.display(),
            shm.0
        ),
    )
    .unwrap();
    let nobody = 65534;
    let c = std::ffi::CString::new(root.to_str().unwrap()).unwrap();
    // SAFETY: a valid C string.
    assert_eq!(unsafe { libc::chown(c.as_ptr(), nobody, nobody) }, 0);
    let inst = instance("foreign-root");
    let rec = dir.join("run");
    let args = [
        "--iox-config",
        cfg.to_str().unwrap(),
        "plant",
        "--scenario",
        "config/scenarios/demo.toml",
        "--instance",
        &inst,
        "--duration-s",
        "0.2",
        "--no-plots",
        "--record",
        rec.to_str().unwrap(),
    ];
    let out = common::Proc::spawn("plant", &args).finish(Duration::from_secs(60));
    assert_eq!(out.status.code(), Some(2), "{}", text(&out));
    let want = format!(
        "ServiceError::ForeignRoot: {}/ belongs to uid {nobody}",
        root.display()
    );
    assert!(text(&out).contains(&want), "{}", text(&out));
    // Given back, the same plant runs.
    // SAFETY: a valid C string.
    assert_eq!(unsafe { libc::chown(c.as_ptr(), 0, 0) }, 0);
    check(
        &common::Proc::spawn("plant", &args).finish(Duration::from_secs(60)),
        "plant in its own root",
    );
}

/// A tmpfs of `size` at `mnt`, unmounted on drop; `None` (said as a skip)
/// where this process may not mount.
struct Tmpfs(PathBuf);

impl Tmpfs {
    fn mount(test: &str, mnt: &Path, size: &str) -> Option<Tmpfs> {
        std::fs::create_dir_all(mnt).unwrap();
        let mounted = std::process::Command::new("mount")
            .args(["-t", "tmpfs", "-o", &format!("size={size}"), "tmpfs"])
            .arg(mnt)
            .output();
        match mounted {
            Ok(o) if o.status.success() => Some(Tmpfs(mnt.to_path_buf())),
            Ok(o) => {
                common::skip(
                    test,
                    &format!(
                        "cannot mount a tmpfs here ({})",
                        String::from_utf8_lossy(&o.stderr).trim()
                    ),
                );
                None
            }
            Err(e) => {
                common::skip(test, &format!("no mount command ({e})"));
                None
            }
        }
    }
}

impl Drop for Tmpfs {
    fn drop(&mut self) {
        let _ = std::process::Command::new("umount").arg(&self.0).status();
    }
}

#[test]
fn a_disk_filled_during_the_run_says_the_log_is_intact_and_how_to_recover() {
    let dir = scratch("disk-full");
    let mnt = dir.join("mnt");
    let test = "hardening::a_disk_filled_during_the_run_says_the_log_is_intact_and_how_to_recover";
    let Some(_fs) = Tmpfs::mount(test, &mnt, "4m") else {
        return;
    };
    let rec = mnt.join("run");
    let inst = instance("disk-full");
    // Lockstep with an external damper: the plant has made its folder and
    // waits for the controller, so the disk fills between start and end.
    let plant = common::demo_plant(&[
        "--instance",
        &inst,
        "--mode",
        "lockstep",
        "--damper",
        "external",
        "--duration-s",
        "0.6",
        "--connect-timeout-s",
        "600",
        "--record",
        rec.to_str().unwrap(),
    ]);
    common::wait_for("the plant's flight log", common::START_LIMIT, || {
        rec.join("steps.qlog").exists().then_some(())
    });
    // Every byte left taken by a file of another's.
    let filler = mnt.join("filler");
    let mut f = std::fs::File::create(&filler).unwrap();
    let chunk = vec![7u8; 64 << 10];
    while std::io::Write::write_all(&mut f, &chunk).is_ok() {}
    let _ = std::io::Write::write_all(&mut f, &chunk[..1]);
    drop(f);
    let ctl = common::Proc::spawn(
        "control",
        &["control", "passive", "--instance", &inst, "--wait", "poll"],
    );
    let out = plant.finish(Duration::from_secs(120));
    let _ = ctl.finish(Duration::from_secs(60));
    let err = text(&out);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(
        err.contains("PlantError::AfterRun: the run (completed) and its 600 steps are intact")
            && err.contains(&format!("qrm export {}", rec.display())),
        "{err}"
    );
    // As it says: room made, the export recovers every step, and they replay.
    std::fs::remove_file(&filler).unwrap();
    let exported = check(&qrm(&["export", rec.to_str().unwrap(), "--json"]), "export");
    let v: serde_json::Value = serde_json::from_str(&exported).unwrap();
    assert_eq!(v["rows"], 600);
    // No summary.json vouches for them: said, and replayed when told to.
    let out = qrm(&["replay", rec.to_str().unwrap()]);
    assert!(
        text(&out).contains("summary.json is missing"),
        "{}",
        text(&out)
    );
    let out = check(
        &qrm(&["replay", rec.to_str().unwrap(), "--ignore-digests"]),
        "replay",
    );
    assert!(out.contains("every row identical"), "{out}");
}

#[test]
fn an_estop_gets_through_on_the_other_service_when_one_is_squatted() {
    use qrm_protocol::wire::DamperCommand;
    let dir = scratch("estop-squat");
    let inst = instance("estop-squat");
    let plant = common::demo_plant(&[
        "--instance",
        &inst,
        "--duration-s",
        "60",
        "--record",
        dir.join("run").to_str().unwrap(),
    ]);
    common::wait_steps(&inst, 1);
    // Another process's publishers fill cmd/damper.
    let ports = qrm_protocol::ports::ClientPorts::open(&inst, "squatter", false).unwrap();
    let damper = ports.names.damper.clone();
    let mut held = Vec::new();
    while let Ok(p) = ports.command_publisher::<DamperCommand>(&damper) {
        held.push(p);
        assert!(held.len() <= 64, "cmd/damper takes publishers without end");
    }
    assert!(!held.is_empty());
    let e = common::Proc::spawn(
        "estop",
        &["estop", "--instance", &inst, "--service", "damper"],
    )
    .finish(Duration::from_secs(60));
    assert!(e.status.success(), "{}", text(&e));
    assert!(
        text(&e).contains("sending on cmd/road instead"),
        "says which way it took: {}",
        text(&e)
    );
    let out = plant.finish(Duration::from_secs(60));
    assert_eq!(out.status.code(), Some(1), "{}", text(&out));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["end"]["reason"], "e_stop");
    assert!(
        v["end"]["cause"].as_str().unwrap().contains("cmd/road"),
        "{}",
        v["end"]
    );
    drop(held);
}

#[test]
fn the_demo_runs_from_any_folder_with_its_built_in_scenario() {
    let dir = scratch("demo-anywhere");
    let out = dir.join("run");
    let demo = common::Proc::start(
        "demo",
        std::process::Command::new(common::QRM)
            .args([
                "demo",
                "--duration-s",
                "0.5",
                "--client-wait",
                "event",
                "--out",
            ])
            .arg(&out)
            .current_dir(&dir),
    )
    .finish(Duration::from_secs(120));
    check(&demo, "qrm demo from a folder with no config/");
    let rows = std::fs::read_to_string(out.join("trajectory.csv"))
        .unwrap()
        .lines()
        .count();
    assert_eq!(rows, 501);
    // The built-in scenario is the shipped one: the run's copy says so.
    let copy = std::fs::read_to_string(out.join("scenario.toml")).unwrap();
    for line in [
        "kind = \"iso8608\"",
        "speed_m_s = 22.222",
        "class = \"C\"",
        "c_sky_n_s_m = 2000.0",
        "max_torque_nm = 400.0",
    ] {
        assert!(copy.contains(line), "{line} in {copy}");
    }
}

#[test]
fn a_broken_iceoryx2_management_file_is_named_not_waited_on_for_ever() {
    let dir = scratch("broken-mgmt");
    let shm = common::ShmPrefix(format!("bm{}_", std::process::id()));
    let prefix = shm.0.clone();
    let cfg = dir.join("iox.toml");
    std::fs::write(
        &cfg,
        format!(
            "[global]\nroot-path = \"{}/iox/\"\nprefix = \"{prefix}\"\n",
            dir.display()
        ),
    )
    .unwrap();
    let plant = |run: &str| {
        let rec = dir.join(run);
        let inst = instance("broken-mgmt");
        let args = [
            "--iox-config",
            cfg.to_str().unwrap(),
            "plant",
            "--scenario",
            "config/scenarios/demo.toml",
            "--instance",
            &inst,
            "--duration-s",
            "0.1",
            "--no-plots",
            "--record",
            rec.to_str().unwrap(),
        ];
        common::Proc::spawn("plant", &args).finish(Duration::from_secs(120))
    };
    check(&plant("first"), "a plant that makes iceoryx2's files");
    let ours = |f: &std::fs::DirEntry| f.file_name().to_string_lossy().starts_with(&prefix);
    let mgmt = std::fs::read_dir("/dev/shm")
        .unwrap()
        .flatten()
        .filter(ours)
        .map(|e| e.path())
        .find(|p| p.to_string_lossy().ends_with(".global_mgmt"))
        .expect("iceoryx2's node management file");
    // Truncated (another user may: iceoryx2 makes it writable by all): the
    // node's creation would wait on it for ever; the plant says which file.
    std::fs::write(&mgmt, b"").unwrap();
    let out = plant("truncated");
    assert_eq!(out.status.code(), Some(2), "{}", text(&out));
    assert!(
        text(&out).contains("ServiceError::Stalled")
            && text(&out).contains(&format!("{} (0 bytes", mgmt.display())),
        "{}",
        text(&out)
    );
    // Garbage in it: iceoryx2's error, with the file named beside it.
    std::fs::write(&mgmt, b"garbagegarbagegarbage").unwrap();
    let out = plant("garbage");
    assert_eq!(out.status.code(), Some(2), "{}", text(&out));
    assert!(
        text(&out).contains("UnableToGenerateUniqueNodeId")
            && text(&out).contains(&mgmt.display().to_string()),
        "{}",
        text(&out)
    );
}

#[test]
fn numbers_in_errors_stay_readable() {
    let out = qrm(&["equilibrium", "--torque-nm", "1e300"]);
    assert_eq!(out.status.code(), Some(2), "{}", text(&out));
    assert!(
        text(&out)
            .contains("--torque-nm = 1e300 is not allowed: must be finite and in [-1e6, 1e6]"),
        "{}",
        text(&out)
    );
    // In range, but no rover carries it: the last Newton iterate, short.
    let out = qrm(&["equilibrium", "--torque-nm", "900000"]);
    assert!(!out.status.success(), "{}", text(&out));
    let longest_number = text(&out)
        .split(|c: char| !c.is_ascii_digit())
        .map(str::len)
        .max()
        .unwrap_or(0);
    assert!(
        text(&out).contains("EquilibriumError::NoRoot") && longest_number < 20,
        "{}",
        text(&out)
    );
}

/// Column `name` of a CSV file, as numbers.
fn csv_column(path: &Path, name: &str) -> Vec<f64> {
    let text = std::fs::read_to_string(path).unwrap();
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let at = header.iter().position(|h| *h == name).unwrap();
    lines
        .map(|l| l.split(',').nth(at).unwrap().parse().unwrap())
        .collect()
}

fn peak(v: &[f64]) -> f64 {
    v.iter().fold(0.0, |m, x| m.max(x.abs()))
}

#[test]
fn internal_sources_pass_the_limits_the_plant_prints() {
    let dir = scratch("internal-limits");
    // A 0.45 m bump at 20 m/s drives the plate at ~14 m/s (limit 10 m/s)
    // and a skyhook at c_sky 20 000 N s/m asks for more than 1 000 N m.
    let scenario = dir.join("hard.toml");
    std::fs::write(
        &scenario,
        "duration_s = 1.5\ndt_s = 0.001\ninitial = \"equilibrium\"\n\
         [road]\nkind = \"cosine_bump\"\nspeed_m_s = 20.0\nheight_m = 0.45\nlength_m = 2.0\nstart_m = 5.0\n\
         [controller]\nkind = \"skyhook\"\nc_sky_n_s_m = 20000.0\nmax_torque_nm = 5000.0\n",
    )
    .unwrap();
    let sc = scenario.to_str().unwrap();
    let rec = dir.join("run");
    let out = Proc::spawn(
        "plant",
        &[
            "plant",
            "--scenario",
            sc,
            "--instance",
            &instance("int-limits"),
            "--mode",
            "lockstep",
            "--json",
            "--no-plots",
            "--record",
            rec.to_str().unwrap(),
        ],
    )
    .finish(Duration::from_secs(120));
    let said = text(&out);
    // The run may end in the watchdog's e-stop: what counts is that the
    // limits printed at start are the ones the values met.
    assert!(
        said.contains("road: stroke 0.5 m clamp, velocity 10 m/s clamp")
            && said.contains("damper: torque 1000 N m clamp"),
        "{said}"
    );
    let commands = rec.join("commands.csv");
    let torque = peak(&csv_column(&commands, "t_a_nm"));
    let plate_velocity = peak(&csv_column(&commands, "u_dot_m_s"));
    assert!(
        torque <= 1000.0,
        "internal torque {torque} N m past the limit"
    );
    assert!(
        plate_velocity <= 10.0,
        "internal plate at {plate_velocity} m/s past the limit"
    );
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(rec.join("summary.json")).unwrap()).unwrap();
    let counts = &summary["counts"];
    assert!(
        counts["damper"]["amplitude_clamped"].as_u64().unwrap() > 0
            && counts["road"]["rate_clamped"].as_u64().unwrap() > 0,
        "{counts}"
    );
    // The replay applies them again to the internal road: identical.
    let replay = check(&qrm(&["replay", rec.to_str().unwrap()]), "replay");
    assert!(replay.contains("identical"), "{replay}");
    // Offline, the same limits by default: the lockstep run's rows, bit for bit.
    let offline = dir.join("offline.csv");
    check(
        &qrm(&[
            "simulate",
            "--scenario",
            sc,
            "--out",
            offline.to_str().unwrap(),
        ]),
        "simulate",
    );
    let lockstep = std::fs::read_to_string(rec.join("trajectory.csv")).unwrap();
    let offline_text = std::fs::read_to_string(&offline).unwrap();
    let rows = lockstep.lines().count();
    assert!(rows > 100, "{rows} rows");
    assert!(
        offline_text.lines().take(rows).eq(lockstep.lines()),
        "qrm simulate differs from the lockstep run"
    );
    // And without them, the values the limits held back.
    let free = dir.join("free.csv");
    check(
        &qrm(&[
            "simulate",
            "--scenario",
            sc,
            "--no-limits",
            "--out",
            free.to_str().unwrap(),
        ]),
        "simulate",
    );
    let free_text = std::fs::read_to_string(&free).unwrap();
    assert!(free_text.lines().take(rows).ne(lockstep.lines()));
}
