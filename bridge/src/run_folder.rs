//! The run folder (DESIGN §5), written at the end of every run, also after
//! SIGINT or SIGTERM: `trajectory.csv`, `commands.csv`, `summary.json` and
//! one `.hgrm` per histogram. Rows stream to disk from a recorder thread fed
//! by a bounded channel, so the step loop neither allocates nor blocks on
//! I/O and memory stays flat however long the run. Every file is written
//! under a temporary name and renamed when complete.

use std::fs::File;
use std::io::{self, BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::mpsc::{sync_channel, Receiver, SyncSender, TryRecvError, TrySendError};
use std::thread::JoinHandle;

use qrm_plant::trajectory::{format_f64, FloatBuffer, TrajectoryWriter};
use qrm_plant::{RideMetrics, RideSummary};
use serde::Serialize;

use crate::records::{percentile_distribution, LatencyRecords, SummaryJson};
use crate::runner::{RecordSink, StepRecord};

/// Rows the channel holds before the loop has to wait for the disk.
const CHANNEL_ROWS: usize = 1 << 16;

/// Columns of `commands.csv`.
pub const COMMAND_COLUMNS: &str =
    "step,t_s,u_m,u_dot_m_s,t_a_nm,road_seq,road_answers_step,damper_seq,damper_answers_step,flags";

/// Rows written and the ride metrics of them.
type Written = (u64, Option<RideSummary>);

/// Streams step records into a run folder.
pub struct Recorder {
    dir: PathBuf,
    tx: Option<SyncSender<StepRecord>>,
    writer: Option<JoinHandle<io::Result<Written>>>,
    /// Times the channel was full and the loop waited.
    pub waits: u64,
}

fn tmp(path: &Path) -> PathBuf {
    let mut name = path.file_name().unwrap_or_default().to_os_string();
    name.push(".tmp");
    path.with_file_name(name)
}

/// Writes `bytes` to `path` through a temporary file and a rename.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> io::Result<()> {
    let t = tmp(path);
    std::fs::write(&t, bytes)?;
    std::fs::rename(&t, path)
}

impl Recorder {
    /// Creates `dir` and starts the writer; `metrics`, if given, sees every row.
    pub fn create(dir: &Path, metrics: Option<RideMetrics>) -> io::Result<Recorder> {
        std::fs::create_dir_all(dir)?;
        let traj =
            BufWriter::with_capacity(1 << 20, File::create(tmp(&dir.join("trajectory.csv")))?);
        let cmds = BufWriter::with_capacity(1 << 20, File::create(tmp(&dir.join("commands.csv")))?);
        let (tx, rx) = sync_channel::<StepRecord>(CHANNEL_ROWS);
        let writer = std::thread::Builder::new()
            .name("qrm-recorder".into())
            .spawn(move || write_rows(rx, traj, cmds, metrics))?;
        Ok(Recorder {
            dir: dir.to_path_buf(),
            tx: Some(tx),
            writer: Some(writer),
            waits: 0,
        })
    }

    /// The folder.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// Waits for every row to be on disk and renames the CSVs into place.
    /// Returns the rows written and the ride metrics.
    pub fn finish(mut self) -> io::Result<Written> {
        drop(self.tx.take());
        let rows = match self.writer.take().map(|h| h.join()) {
            Some(Ok(r)) => r?,
            Some(Err(_)) => return Err(io::Error::other("the recorder thread panicked")),
            None => (0, None),
        };
        for name in ["trajectory.csv", "commands.csv"] {
            let p = self.dir.join(name);
            std::fs::rename(tmp(&p), &p)?;
        }
        Ok(rows)
    }
}

impl RecordSink for Recorder {
    #[inline]
    fn record(&mut self, row: &StepRecord) {
        if let Some(tx) = &self.tx {
            match tx.try_send(*row) {
                Ok(()) => {}
                Err(TrySendError::Full(r)) => {
                    // The disk fell behind: wait rather than lose a row.
                    self.waits += 1;
                    let _ = tx.send(r);
                }
                Err(TrySendError::Disconnected(_)) => {}
            }
        }
    }
}

fn write_rows(
    rx: Receiver<StepRecord>,
    traj: BufWriter<File>,
    mut cmds: BufWriter<File>,
    mut metrics: Option<RideMetrics>,
) -> io::Result<Written> {
    let mut t = TrajectoryWriter::new(traj)?;
    writeln!(cmds, "{COMMAND_COLUMNS}")?;
    let mut buf = FloatBuffer::new();
    let mut rows = 0u64;
    let mut line = String::with_capacity(256);
    loop {
        // Poll rather than block: a blocked receiver makes every send from
        // the step loop a futex wake-up (microseconds); polling every 2 ms
        // costs the loop nothing and the channel holds 65 536 rows.
        let r = match rx.try_recv() {
            Ok(r) => r,
            Err(TryRecvError::Empty) => {
                std::thread::sleep(std::time::Duration::from_millis(2));
                continue;
            }
            Err(TryRecvError::Disconnected) => break,
        };
        t.write(&r.sample)?;
        if let Some(m) = metrics.as_mut() {
            m.push(&r.sample);
        }
        line.clear();
        let s = &r.sample;
        line.push_str(&s.step.to_string());
        for v in [s.t_s(), s.inputs.u_m, s.inputs.u_dot_m_s, s.inputs.t_a_nm] {
            line.push(',');
            line.push_str(format_f64(&mut buf, v));
        }
        for v in [
            r.road.seq,
            r.road.answers_step,
            r.damper.seq,
            r.damper.answers_step,
            r.flags as u64,
        ] {
            line.push(',');
            line.push_str(&v.to_string());
        }
        line.push('\n');
        cmds.write_all(line.as_bytes())?;
        rows += 1;
    }
    t.finish()?;
    cmds.flush()?;
    Ok((rows, metrics.map(|m| m.summary())))
}

/// Writes `summary.json` and one `.hgrm` per histogram into `dir`.
pub fn write_summary<S: Serialize>(
    dir: &Path,
    summary: &S,
    records: &LatencyRecords,
) -> io::Result<()> {
    let json = serde_json::to_vec_pretty(summary).map_err(io::Error::other)?;
    write_atomic(&dir.join("summary.json"), &json)?;
    for (name, h) in records.named() {
        write_atomic(
            &dir.join(format!("{name}.hgrm")),
            percentile_distribution(h, 1.0).as_bytes(),
        )?;
    }
    Ok(())
}

/// Writes every histogram as one tagged entry of an HdrHistogram interval
/// log (`latency.hlog`: V2 deflate-compressed, base64), which HdrHistogram's
/// own tools (HistogramLogProcessor, the plotters) read. Values are in ns.
pub fn write_interval_log(
    dir: &Path,
    records: &LatencyRecords,
    started: std::time::SystemTime,
    wall: std::time::Duration,
) -> io::Result<()> {
    use hdrhistogram::serialization::interval_log::{IntervalLogWriterBuilder, Tag};
    use hdrhistogram::serialization::V2DeflateSerializer;
    let mut bytes = Vec::new();
    let mut serializer = V2DeflateSerializer::new();
    {
        let mut log = IntervalLogWriterBuilder::new()
            .add_comment("[Histogram log format version 1.3]")
            .add_comment("qrm-hil plant latency records, values in ns, one entry per histogram for the whole run")
            .with_start_time(started)
            .with_base_time(started)
            .begin_log_with(&mut bytes, &mut serializer)?;
        for (name, h) in records.named() {
            log.write_histogram(h, std::time::Duration::ZERO, wall, Tag::new(name))
                .map_err(|e| io::Error::other(format!("{e}")))?;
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
