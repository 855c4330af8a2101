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
        if log.maintenance_due() {
            log.maintain();
        }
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

#[test]
fn the_kernel_faults_the_log_in_ahead_not_the_writes() {
    // A long run: past the head, the log is populated ahead in the slack.
    let steps = 2 * (super::writer::HEAD_BYTES / RECORD_BYTES) as u64;
    let dir = scratch("populate");
    let path = dir.join(FILE_NAME);
    let mut log = FlightLog::create(&path, &LogHeader::new(identity(steps)), steps).unwrap();
    for k in 0..steps {
        log.begin(&record(k));
        log.commit(1);
        if log.maintenance_due() {
            log.maintain();
        }
    }
    if kernel_populates() {
        // Each populate call ends mid-page: the next one's start, not
        // page-aligned, made madvise refuse, and every page fault by hand.
        assert_eq!(log.pages_faulted_by_hand(), 0);
    }
    assert_eq!(log.finish().unwrap(), steps);
    let _ = std::fs::remove_dir_all(&dir);
}
