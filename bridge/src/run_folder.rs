//! The run folder's summary files, written after every run, also after
//! SIGINT, SIGTERM or SIGHUP: `summary.json`, one `.hgrm` per histogram and
//! `latency.hlog`. (The steps are in `steps.qlog`, the CSVs come from it:
//! `flight_log`, `export`.) Every file is written under a temporary name and
//! renamed when complete.

use std::io;
use std::path::{Path, PathBuf};

use serde::Serialize;

pub use crate::files::{create_temp, open_no_follow, temp_path, write_atomic};
use crate::records::{percentile_distribution, LatencyRecords, SummaryJson};

/// What an output path must be when it already exists.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum OutputKind {
    /// A regular file (replaced through a temporary file and a rename).
    File,
    /// A folder.
    Folder,
}

/// An output path that names something else.
#[derive(Debug, thiserror::Error)]
#[error("OutputPathError::NotA{kind:?}: {} exists and is {found}; nothing was written (give a new path, or a {expected})", path.display(), expected = if *kind == OutputKind::File { "regular file" } else { "folder" })]
pub struct OutputPathError {
    /// The path.
    pub path: PathBuf,
    /// What it had to be.
    pub kind: OutputKind,
    /// What it is.
    pub found: &'static str,
}

/// Refuses an output path that exists and is not a `kind` (a device, a
/// FIFO, a symbolic link, a socket, or a folder for a file): writing there
/// would replace it.
pub fn check_output(path: &Path, kind: OutputKind) -> Result<(), OutputPathError> {
    let Ok(m) = std::fs::symlink_metadata(path) else {
        return Ok(());
    };
    let t = m.file_type();
    let found = qrm_plant::input_file::kind_of(t);
    let ok = match kind {
        OutputKind::File => t.is_file(),
        OutputKind::Folder => t.is_dir(),
    };
    if ok {
        Ok(())
    } else {
        Err(OutputPathError {
            path: path.to_path_buf(),
            kind,
            found,
        })
    }
}

/// An output path that is one of a run folder's own files.
#[derive(Debug, thiserror::Error)]
#[error("OutputPathError::RunFile: {} is {}, a file of the run itself; nothing was written (give a path outside the run's files)", path.display(), file.display())]
pub struct RunFileError {
    /// The output path.
    pub path: PathBuf,
    /// The run's file it is.
    pub file: PathBuf,
}

/// Refuses an output `out` that is one of the files in the run folder
/// `dir` (its log, CSVs, summary, copies, histograms): writing it would
/// replace the run's own input. The same file by any path counts (device
/// and inode). Files named `*.mcap` are outputs, not the run's.
pub fn check_not_a_run_file(dir: &Path, out: &Path) -> Result<(), RunFileError> {
    use std::os::unix::fs::MetadataExt;
    let Ok(o) = std::fs::metadata(out) else {
        return Ok(());
    };
    let Ok(entries) = std::fs::read_dir(dir) else {
        return Ok(());
    };
    for e in entries.flatten() {
        let p = e.path();
        if p.extension().is_some_and(|x| x == "mcap") {
            continue;
        }
        if let Ok(m) = std::fs::metadata(&p) {
            if m.dev() == o.dev() && m.ino() == o.ino() {
                return Err(RunFileError {
                    path: out.to_path_buf(),
                    file: p,
                });
            }
        }
    }
    Ok(())
}

/// Data rows of a CSV file (its lines after the header, a last line
/// without its newline counted too), read as a regular file only.
pub fn csv_rows(path: &Path) -> io::Result<u64> {
    use std::io::Read;
    let mut f = qrm_plant::input_file::open_regular(path)?;
    let mut buf = vec![0u8; 1 << 16];
    let (mut lines, mut last) = (0u64, b'\n');
    loop {
        let n = f.read(&mut buf)?;
        if n == 0 {
            break;
        }
        lines += buf[..n].iter().filter(|&&b| b == b'\n').count() as u64;
        last = buf[n - 1];
    }
    if last != b'\n' {
        lines += 1;
    }
    Ok(lines.saturating_sub(1))
}

/// The lock file of a run folder in use (it names the holder).
pub const LOCK_FILE: &str = ".qrm-run.lock";

/// Writes `summary.json` into `dir`.
pub fn write_summary<S: Serialize>(dir: &Path, summary: &S) -> io::Result<()> {
    let json = serde_json::to_vec_pretty(summary).map_err(io::Error::other)?;
    write_atomic(&dir.join("summary.json"), &json)
}

/// Writes one `.hgrm` per histogram into `dir`.
pub fn write_histograms(dir: &Path, records: &LatencyRecords) -> io::Result<()> {
    for (name, h) in records.named() {
        write_atomic(
            &dir.join(format!("{name}.hgrm")),
            percentile_distribution(h, 1.0).as_bytes(),
        )?;
    }
    Ok(())
}

/// The files of a run folder whose length and SHA-256 `summary.json` records.
pub const DIGESTED: [&str; 7] = [
    "steps.qlog",
    "trajectory.csv",
    "commands.csv",
    "tuning.csv",
    "scenario.toml",
    "rover.toml",
    "latency.hlog",
];

/// Length and SHA-256 of one file.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, serde::Deserialize)]
pub struct FileDigest {
    /// Length \[bytes\].
    pub bytes: u64,
    /// SHA-256, lower-case hex.
    pub sha256: String,
}

/// The length and SHA-256 of `path`, read in 1 MiB pieces.
pub fn digest(path: &Path) -> io::Result<FileDigest> {
    use sha2::{Digest, Sha256};
    use std::io::Read;
    let mut f = qrm_plant::input_file::open_regular(path)?;
    let mut h = Sha256::new();
    let mut buf = vec![0u8; 1 << 20];
    let mut bytes = 0u64;
    loop {
        let n = f.read(&mut buf)?;
        if n == 0 {
            break;
        }
        bytes += n as u64;
        h.update(&buf[..n]);
    }
    let sha256 = h.finalize().iter().map(|b| format!("{b:02x}")).collect();
    Ok(FileDigest { bytes, sha256 })
}

/// The digests of every [`DIGESTED`] file present in `dir`.
pub fn digests(dir: &Path) -> io::Result<std::collections::BTreeMap<String, FileDigest>> {
    let mut out = std::collections::BTreeMap::new();
    for name in DIGESTED {
        let p = dir.join(name);
        if p.exists() {
            out.insert(name.to_string(), digest(&p)?);
        }
    }
    Ok(out)
}

/// Writes `latency.hlog`, an HdrHistogram interval log: for every
/// `interval` of the run's wall time, one entry per histogram (tagged with
/// its name) of the steps that woke in it, rebuilt from the flight log after
/// the run, so the loop spends nothing on it.
pub fn write_interval_log(
    dir: &Path,
    log: &crate::flight_log::FlightLogReader,
    started: std::time::SystemTime,
    interval: std::time::Duration,
) -> io::Result<()> {
    use hdrhistogram::serialization::interval_log::{IntervalLogWriterBuilder, Tag};
    use hdrhistogram::serialization::V2DeflateSerializer;
    use std::time::Duration;
    let interval_ns = (interval.as_nanos() as u64).max(1);
    let dt = log.header().dt_ns;
    let mut bytes = Vec::new();
    let mut serializer = V2DeflateSerializer::new();
    {
        let mut out = IntervalLogWriterBuilder::new()
            .add_comment("[Histogram log format version 1.3]")
            .add_comment(&format!(
                "qrm-hil plant latency records, values in ns (ages in steps), one entry per histogram per {} s of wall time",
                interval.as_secs_f64()
            ))
            .with_start_time(started)
            .with_base_time(started)
            .begin_log_with(&mut bytes, &mut serializer)?;
        let mut h = crate::records::LatencyRecords::new();
        let mut write = |h: &crate::records::LatencyRecords, index: u64, length_ns: u64| {
            for (name, hist) in h.named() {
                out.write_histogram(
                    hist,
                    Duration::from_nanos(index * interval_ns),
                    Duration::from_nanos(length_ns),
                    Tag::new(name),
                )
                .map_err(|e| io::Error::other(format!("{e}")))?;
            }
            Ok::<(), io::Error>(())
        };
        let mut t0 = None;
        let mut current = 0;
        let mut last_ns = 0;
        for r in log.records() {
            let t0 = *t0.get_or_insert(r.woke_ns);
            let index = r.woke_ns.saturating_sub(t0) / interval_ns;
            if index != current {
                write(&h, current, interval_ns)?;
                h.reset();
                current = index;
            }
            crate::records::record_step(&mut h, &r, dt);
            last_ns = r.woke_ns.saturating_sub(t0);
        }
        if t0.is_some() {
            write(&h, current, (last_ns - current * interval_ns).max(1))?;
        }
    }
    // The column legend HdrHistogram's Java writer puts before the entries.
    let text = String::from_utf8_lossy(&bytes);
    let legend = "\"StartTimestamp\",\"Interval_Length\",\"Interval_Max\",\"Interval_Compressed_Histogram\"\n";
    let at = text.find("\nTag=").map_or(text.len(), |i| i + 1);
    let out = format!("{}{legend}{}", &text[..at], &text[at..]);
    write_atomic(&dir.join("latency.hlog"), out.as_bytes())
}

/// Every histogram's summary by name, for `summary.json`.
pub fn histogram_summaries(
    records: &LatencyRecords,
) -> std::collections::BTreeMap<&'static str, SummaryJson> {
    records
        .named()
        .map(|(n, h)| (n, SummaryJson::from(crate::records::summarize(h))))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_file_written_atomically_never_goes_through_a_planted_link() {
        let dir = std::env::temp_dir().join(format!("qrm-atomic-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let victim = dir.join("victim");
        std::fs::write(&victim, b"precious").unwrap();
        let out = dir.join("summary.json");
        // The temporary name is predictable: a link planted there is removed, not followed.
        std::os::unix::fs::symlink(&victim, temp_path(&out)).unwrap();
        write_atomic(&out, b"{}").unwrap();
        assert_eq!(std::fs::read(&out).unwrap(), b"{}");
        assert_eq!(std::fs::read(&victim).unwrap(), b"precious");
        assert!(std::fs::symlink_metadata(temp_path(&out)).is_err());
        // A link at the file itself is replaced by the rename, its target untouched.
        std::fs::remove_file(&out).unwrap();
        std::os::unix::fs::symlink(&victim, &out).unwrap();
        write_atomic(&out, b"[]").unwrap();
        assert!(!std::fs::symlink_metadata(&out)
            .unwrap()
            .file_type()
            .is_symlink());
        assert_eq!(std::fs::read(&victim).unwrap(), b"precious");
        let _ = std::fs::remove_dir_all(&dir);
    }
}
