use super::format::*;
use super::*;
use crate::step_loop::{Mode, Source};

fn identity(steps: u64) -> RunIdentity {
    RunIdentity {
        instance: "test".into(),
        mode: Mode::Lockstep,
        dt_ns: 1_000_000,
        steps_planned: steps,
        road: Source::Internal,
        damper: Source::External,
        integrator: "rk4".into(),
        inputs: "sampled".into(),
        scenario: "s.toml".into(),
        rover: "Table 1".into(),
        pid: 1,
        started_unix_ns: 2,
        limits: crate::safety::Limits::default(),
    }
}

fn record(k: u64) -> LogRecord {
    LogRecord {
        step: k,
        t_ns: k * 1_000_000,
        state: [
            k as f64 * 0.1,
            -0.03,
            1.0,
            0.0,
            f64::MIN_POSITIVE,
            -0.0,
            1e-300,
        ],
        damper_seq: k + 1,
        ..LogRecord::default()
    }
}

fn scratch(name: &str) -> std::path::PathBuf {
    let d = std::env::temp_dir().join(format!("qrm-qlog-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

#[test]
fn records_come_back_bit_for_bit_and_the_file_is_trimmed() {
    let dir = scratch("roundtrip");
    let path = dir.join(FILE_NAME);
    let mut log = FlightLog::create(&path, &LogHeader::new(identity(1000)), 1000).unwrap();
    for k in 0..600 {
        log.begin(&record(k));
        log.commit(k * 7);
    }
    assert_eq!(log.finish().unwrap(), 600);
    let r = FlightLogReader::open(&path).unwrap();
    assert!(r.closed());
    assert_eq!(r.len(), 600);
    assert_eq!(r.header().run, identity(1000));
    assert_eq!(r.header().columns.len(), COLUMNS.len());
    for (k, got) in r.records().enumerate() {
        let want = LogRecord {
            compute_ns: k as u64 * 7,
            ..record(k as u64)
        };
        assert_eq!(got.as_bytes(), want.as_bytes(), "record {k}");
    }
    let len = std::fs::metadata(&path).unwrap().len();
    assert_eq!(
        len % 4096,
        600 * 256 % 4096,
        "trimmed to the records written"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_writer_that_dies_leaves_exactly_its_committed_records() {
    let dir = scratch("killed");
    let path = dir.join(FILE_NAME);
    let mut log = FlightLog::create(&path, &LogHeader::new(identity(100)), 100).unwrap();
    for k in 0..10 {
        log.begin(&record(k));
        log.commit(1);
    }
    // Step 10 is stored but never committed, as a SIGKILL between the two would leave it.
    log.begin(&record(10));
    std::mem::forget(log);
    let r = FlightLogReader::open(&path).unwrap();
    assert!(!r.closed());
    assert_eq!(r.len(), 10);
    assert_eq!(r.get(9).step, 9);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn no_room_is_refused_with_the_size_needed() {
    let dir = scratch("space");
    let err = check_space(&dir, u64::MAX).unwrap_err();
    let msg = err.to_string();
    assert!(
        matches!(
            err,
            FlightLogError::NoSpace {
                needed: u64::MAX,
                ..
            }
        ),
        "{msg}"
    );
    assert!(msg.contains("needs 18446744073709551615 bytes"), "{msg}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn foreign_files_are_refused() {
    let dir = scratch("foreign");
    let path = dir.join("x.qlog");
    std::fs::write(&path, b"step,t_s\n0,0\n").unwrap();
    assert!(matches!(
        FlightLogReader::open(&path),
        Err(FlightLogError::Format { .. })
    ));
    let _ = std::fs::remove_dir_all(&dir);
}

/// Linux 5.14 or later: `MADV_POPULATE_WRITE` exists.
fn kernel_populates() -> bool {
    let release = std::fs::read_to_string("/proc/sys/kernel/osrelease").unwrap_or_default();
    let mut v = release
        .split(['.', '-'])
        .map(|p| p.parse::<u32>().unwrap_or(0));
    (v.next().unwrap_or(0), v.next().unwrap_or(0)) >= (5, 14)
}

/// Waits (polling, up to a minute) until `ready` holds.
fn wait_until(what: &str, mut ready: impl FnMut() -> bool) {
    let give_up = std::time::Instant::now() + std::time::Duration::from_secs(60);
    while !ready() {
        assert!(
            std::time::Instant::now() < give_up,
            "{what}: not within 60 s"
        );
        std::thread::sleep(std::time::Duration::from_millis(1));
    }
}

#[test]
fn the_keeper_faults_the_log_in_ahead_and_releases_it_behind() {
    use super::keeper::Pace;
    // identity()'s steps are 1 ms apart: the smallest window, 1 MiB.
    let pace = Pace::thread(1_000_000);
    let ahead_bytes = pace.ahead_bytes;
    // A head of one page: every record past it lies in pages the keeper
    // thread keeps, while the writer stores records (and stages one, the
    // keeper must spare it).
    let ahead_records = (ahead_bytes / RECORD_BYTES) as u64;
    let steps = 4 * ahead_records;
    let dir = scratch("keeper");
    let path = dir.join(FILE_NAME);
    let realtime = RunIdentity {
        mode: Mode::Realtime,
        ..identity(steps)
    };
    let mut log =
        FlightLog::create_with_head(&path, &LogHeader::new(realtime), steps, PAGE).unwrap();
    let written = 2 * ahead_records;
    for k in 0..written {
        log.begin(&record(k));
        log.commit(1);
    }
    let (map_len, at) = log.extent();
    // The keeper catches up with the writer: a window ahead faulted in,
    // everything more than a MiB behind released, up to the last batch.
    let behind = (at - (1 << 20)) / PAGE * PAGE;
    wait_until("the keeper's upkeep", || {
        let kept = log.kept();
        kept.faulted_to >= (at + ahead_bytes).min(map_len)
            && kept.released_to + pace.release_bytes > behind
    });
    assert!(
        log.kept().released_to <= behind,
        "nothing released near the writer"
    );
    assert!(
        log.kept().faulted_to < map_len,
        "no more than the window ahead"
    );
    for k in written..steps {
        log.begin(&record(k));
        log.commit(1);
    }
    if kernel_populates() {
        // The calls start mid-page where the writer is: an unaligned start
        // made madvise refuse, and every page be faulted in by hand.
        assert_eq!(log.pages_faulted_by_hand(), 0);
    }
    assert_eq!(log.finish().unwrap(), steps);
    // The pages faulted in by another thread and released behind the writer hold every record.
    assert_every_record(&path, steps);
    let _ = std::fs::remove_dir_all(&dir);
}

/// The log at `path` holds `record(k)` for every k < `steps`, each
/// committed with a compute time of 1 ns.
fn assert_every_record(path: &std::path::Path, steps: u64) {
    let r = FlightLogReader::open(path).unwrap();
    assert_eq!(r.len(), steps);
    for k in 0..steps {
        let mut want = record(k);
        want.compute_ns = 1;
        assert_eq!(r.get(k), want, "record {k}");
    }
}

#[test]
fn a_lockstep_log_is_kept_by_the_writer_while_answers_are_in_flight() {
    use super::keeper::Pace;
    let steps = 40_000u64; // ~10 MiB, all past a one-page head
    let dir = scratch("in-flight");
    let path = dir.join(FILE_NAME);
    let mut log =
        FlightLog::create_with_head(&path, &LogHeader::new(identity(steps)), steps, PAGE).unwrap();
    for k in 0..steps {
        log.begin(&record(k));
        // Between a record's start and its commit, as the lockstep loop
        // calls it: it must spare the staged record.
        log.upkeep_in_flight();
        log.commit(1);
        let (map_len, at) = log.extent();
        let kept = log.kept();
        // Never behind the writer by more than what one call does, never
        // further ahead than its window.
        assert!(
            kept.faulted_to + Pace::IN_FLIGHT.chunk_bytes
                >= (at + Pace::IN_FLIGHT.ahead_bytes / 2).min(map_len),
            "step {k}: faulted to {} for a writer at {at}",
            kept.faulted_to
        );
        assert!(kept.faulted_to <= (at + Pace::IN_FLIGHT.ahead_bytes + PAGE).min(map_len));
        assert!(
            kept.released_to + (3 << 20) >= at,
            "step {k}: released to {}",
            kept.released_to
        );
    }
    if kernel_populates() {
        assert_eq!(log.pages_faulted_by_hand(), 0);
    }
    assert_eq!(log.finish().unwrap(), steps);
    assert_every_record(&path, steps);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn the_keepers_window_is_two_seconds_of_records_within_bounds() {
    use super::keeper::Pace;
    const MIB: usize = 1 << 20;
    // 1 kHz: 512 KB of records in 2 s, raised to 1 MiB; 10 kHz: 5.1 MB;
    // 100 kHz and offline: 8 MiB.
    assert_eq!(Pace::thread(1_000_000).ahead_bytes, MIB);
    assert_eq!(Pace::thread(100_000).ahead_bytes, 20_000 * RECORD_BYTES);
    assert_eq!(Pace::thread(10_000).ahead_bytes, 8 * MIB);
    assert_eq!(Pace::thread(0).ahead_bytes, 8 * MIB);
}

#[test]
fn the_keeper_is_kept_off_the_step_threads_cpus() {
    let cpus = crate::rt::allowed_cpus();
    if cpus.len() < 2 {
        eprintln!("SKIPPED: one CPU allowed, the keeper has nowhere else to go");
        return;
    }
    let dir = scratch("keep-off");
    let realtime = RunIdentity {
        mode: Mode::Realtime,
        ..identity(100_000)
    };
    let log = FlightLog::create_with_head(
        &dir.join(FILE_NAME),
        &LogHeader::new(realtime),
        100_000,
        PAGE,
    )
    .unwrap();
    let step_cpu = cpus[0];
    // As the plant does it: the step thread pinned first, then the keeper kept off.
    let log = std::thread::spawn(move || {
        crate::rt::set_affinity(&[step_cpu]).unwrap();
        log.keep_upkeep_off(&[step_cpu]).unwrap();
        log
    })
    .join()
    .unwrap();
    let keeper = log.keeper_cpus().expect("a log past its head has a keeper");
    assert!(!keeper.is_empty());
    assert!(!keeper.contains(&step_cpu), "keeper on {keeper:?}");
    drop(log);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn the_keepers_upkeep_goes_a_window_ahead_and_releases_in_batches() {
    use super::keeper::{Kept, Pace, Pages};
    let pace = Pace::thread(0);
    let ahead_bytes = pace.ahead_bytes;
    use std::os::fd::AsRawFd;
    // The keeper's steps by hand, on a map of 64 MiB whose first word is the count.
    let dir = scratch("kept");
    let file = std::fs::OpenOptions::new()
        .read(true)
        .write(true)
        .create(true)
        .truncate(true)
        .open(dir.join("map"))
        .unwrap();
    let len = 64 << 20;
    file.set_len(len as u64).unwrap();
    let mut map = unsafe { memmap2::MmapMut::map_mut(&file) }.unwrap();
    let data = PAGE;
    // SAFETY: the map of `file`, outliving `pages`.
    let pages = unsafe { Pages::new(map.as_mut_ptr(), len, file.as_raw_fd(), 0, data) };
    let set_count = |n: u64| {
        let c = unsafe { &*(map.as_ptr() as *const std::sync::atomic::AtomicU64) };
        c.store(n, std::sync::atomic::Ordering::Release);
    };
    let mut kept = Kept::new(data);
    let upkeep = |kept: &mut Kept| {
        let mut calls = 0;
        while kept.step(&pages, pages_at(&pages), pace) {
            calls += 1;
        }
        calls
    };
    fn pages_at(p: &Pages) -> usize {
        p.writer_at()
    }
    // At the start: the window ahead, a chunk a call, nothing released.
    let calls = upkeep(&mut kept);
    assert_eq!(kept.faulted_to, data + ahead_bytes);
    assert_eq!(calls, ahead_bytes.div_ceil(64 * PAGE));
    assert_eq!(kept.released_to, data);
    // 1.5 MiB written: still under a MiB's batch behind the last MiB.
    let per_mib = (1 << 20) / RECORD_BYTES as u64;
    set_count(3 * per_mib / 2);
    upkeep(&mut kept);
    assert_eq!(kept.released_to, data);
    assert_eq!(kept.faulted_to, data + (3 << 19) + ahead_bytes);
    // 3 MiB: released up to a MiB behind, page-aligned.
    set_count(3 * per_mib);
    upkeep(&mut kept);
    assert_eq!(
        kept.released_to,
        (data + (3 << 20) - (1 << 20)) / PAGE * PAGE
    );
    // The writer ran past the window (a keeper held off the CPU): the
    // keeper goes on from the writer, up to the map's end and no further.
    set_count(60 * per_mib);
    upkeep(&mut kept);
    assert_eq!(kept.faulted_to, len);
    assert_eq!(
        kept.released_to,
        (data + (60 << 20) - (1 << 20)) / PAGE * PAGE
    );
    assert!(!kept.step(&pages, pages_at(&pages), pace));
    drop(map);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn live_tuning_changes_are_kept_beside_the_records_even_when_the_writer_dies() {
    let dir = scratch("changes");
    let path = dir.join(FILE_NAME);
    let mut log = FlightLog::create(&path, &LogHeader::new(identity(100)), 100).unwrap();
    for k in 0..50 {
        if k == 20 || k == 30 {
            assert!(log.change_room());
            log.note_change(&ChangeRecord::new(
                k,
                "c_s_nm_rad",
                1e4 + k as f64,
                1e4,
                1,
                if k == 20 { 1 } else { 2 },
            ));
        }
        log.push_with(|| record(k));
    }
    // Not finished: as a SIGKILLed plant leaves it.
    drop(log);
    let r = FlightLogReader::open(&path).unwrap();
    assert!(!r.closed());
    assert_eq!(r.len(), 50);
    let c = r.changes();
    assert_eq!(c.len(), 2);
    assert_eq!(
        (c[0].step, c[0].name(), c[0].value),
        (20, "c_s_nm_rad", 10020.0)
    );
    assert_eq!(c[1].step, 30);
    // The records after the table are intact.
    assert_eq!(r.get(49), record(49));
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_full_change_table_takes_no_more() {
    let dir = scratch("changes-full");
    let path = dir.join(FILE_NAME);
    let mut log = FlightLog::create(&path, &LogHeader::new(identity(10)), 10).unwrap();
    for i in 0..CHANGE_CAPACITY {
        log.note_change(&ChangeRecord::new(
            i as u64,
            "mu",
            0.5,
            1.0,
            1,
            i as u32 + 1,
        ));
    }
    assert!(!log.change_room());
    log.note_change(&ChangeRecord::new(99, "mu", 0.1, 0.5, 1, 0));
    log.push_with(|| record(0));
    log.finish().unwrap();
    let r = FlightLogReader::open(&path).unwrap();
    assert_eq!(r.changes().len(), CHANGE_CAPACITY);
    assert_eq!(r.get(0), record(0));
    let _ = std::fs::remove_dir_all(&dir);
}

/// A closed log of `n` records at `path`.
fn closed_log(path: &std::path::Path, n: u64) {
    let mut log = FlightLog::create(path, &LogHeader::new(identity(n)), n).unwrap();
    for k in 0..n {
        log.push_with(|| record(k));
    }
    log.finish().unwrap();
}

fn poke_u64(path: &std::path::Path, at: usize, v: u64) {
    let mut b = std::fs::read(path).unwrap();
    b[at..at + 8].copy_from_slice(&v.to_le_bytes());
    std::fs::write(path, b).unwrap();
}

#[test]
fn a_closed_log_whose_count_contradicts_its_records_is_refused() {
    let dir = scratch("count");
    let path = dir.join(FILE_NAME);
    closed_log(&path, 40);
    for (count, says) in [
        (0, "closed with 0 records counted"),
        (39, "record 39 is written"),
    ] {
        poke_u64(&path, OFF_COMMITTED, count);
        let err = FlightLogReader::open(&path)
            .err()
            .expect("refused")
            .to_string();
        assert!(err.contains(says) && err.contains("damaged"), "{err}");
    }
    poke_u64(&path, OFF_COMMITTED, 40);
    poke_u64(&path, OFF_CLOSED, 7);
    let err = FlightLogReader::open(&path)
        .err()
        .expect("refused")
        .to_string();
    assert!(err.contains("closed mark of 7"), "{err}");
    poke_u64(&path, OFF_CLOSED, 1);
    assert_eq!(FlightLogReader::open(&path).unwrap().len(), 40);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_change_table_the_writer_could_not_have_written_is_refused() {
    let dir = scratch("bad-changes");
    let path = dir.join(FILE_NAME);
    let bad = [
        (
            ChangeRecord::new(5, "c_s_nm_rad", f64::NAN, 1e4, 1, 1),
            "not a finite value",
        ),
        (
            ChangeRecord::new(5, "c_s_nm_rad", 1e4, f64::INFINITY, 1, 1),
            "not a finite value",
        ),
        (ChangeRecord::new(5, "", 1e4, 1e4, 1, 1), "no name"),
        (
            ChangeRecord::new(5, "c_s_nm_rad", 1e4, 1e4, 9, 1),
            "source 9",
        ),
        (
            ChangeRecord::new(5, "c_s_nm_rad", 1e4, 1e4, 1, 4),
            "numbered 4",
        ),
    ];
    for (c, says) in bad {
        let mut log = FlightLog::create(&path, &LogHeader::new(identity(10)), 10).unwrap();
        log.note_change(&c);
        log.push_with(|| record(0));
        log.finish().unwrap();
        let err = FlightLogReader::open(&path)
            .err()
            .expect("refused")
            .to_string();
        assert!(
            err.contains("live-tuning change 1 of 1") && err.contains(says),
            "{err}"
        );
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn the_log_is_never_written_through_a_symbolic_link() {
    let dir = scratch("symlink");
    let victim = dir.join("victim");
    std::fs::write(&victim, b"precious").unwrap();
    let path = dir.join(FILE_NAME);
    std::os::unix::fs::symlink(&victim, &path).unwrap();
    let err = FlightLog::create(&path, &LogHeader::new(identity(10)), 10)
        .err()
        .expect("refused")
        .to_string();
    assert!(err.contains("is a symbolic link"), "{err}");
    assert_eq!(std::fs::read(&victim).unwrap(), b"precious");
    // A dangling link: its target is not created.
    std::fs::remove_file(&path).unwrap();
    let target = dir.join("made-by-the-link");
    std::os::unix::fs::symlink(&target, &path).unwrap();
    assert!(FlightLog::create(&path, &LogHeader::new(identity(10)), 10).is_err());
    assert!(!target.exists());
    let _ = std::fs::remove_dir_all(&dir);
}
