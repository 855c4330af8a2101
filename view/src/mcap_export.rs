//! `qrm export RUN_DIR --mcap FILE`: the run's flight log as one MCAP file
//! (zstd chunks) with the live view's channels at the full step rate, the
//! latency percentiles every 100 ms of sim time, the run's identity as
//! metadata and its summary, scenario, rover and tuning as attachments.

use std::collections::BTreeMap;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use qrm_bridge::export::record_step;
use qrm_bridge::flight_log::{FlightLogError, FlightLogReader, FILE_NAME};
use qrm_bridge::records::LatencyRecords;
use qrm_bridge::run_folder::{
    check_not_a_run_file, check_output, create_temp, OutputKind, OutputPathError, RunFileError,
};
use qrm_plant::input_file::{read_bytes, MAX_TEXT_BYTES};
use serde::Serialize;

use crate::channels::{
    latency_message, latency_schema, messages, schema, Row, LATENCY_TOPIC, STEP_TOPICS,
};

/// Why a run was not exported as MCAP.
#[derive(Debug, thiserror::Error)]
pub enum McapExportError {
    /// The run's flight log could not be read.
    #[error("cannot read the run's log: {0}")]
    Log(#[source] FlightLogError),
    /// The output path names something that is not a regular file.
    #[error("{0}")]
    NotAFile(#[source] OutputPathError),
    /// The output path is one of the run's own files.
    #[error("{0}")]
    RunFile(#[source] RunFileError),
    /// The file could not be created or put in place.
    #[error("cannot write {}: {source}", path.display())]
    Write {
        /// The MCAP file.
        path: PathBuf,
        /// What the system said.
        source: std::io::Error,
    },
    /// A file of the run folder could not be read to attach.
    #[error("cannot attach {}: {source}", path.display())]
    Attach {
        /// The run's file.
        path: PathBuf,
        /// What the system said.
        source: std::io::Error,
    },
    /// The MCAP writer failed.
    #[error("{0}")]
    Mcap(#[from] mcap::McapError),
}

impl McapExportError {
    /// The error is about the output path (not the run, nor the writing).
    pub fn is_output_path(&self) -> bool {
        matches!(self, Self::NotAFile(_) | Self::RunFile(_))
    }
}

/// What the export wrote.
#[derive(Debug, Clone, Serialize)]
pub struct McapReport {
    /// The file.
    pub file: PathBuf,
    /// Messages per topic.
    pub messages: BTreeMap<String, u64>,
    /// Steps in the log.
    pub steps: u64,
    /// Attachments written.
    pub attachments: Vec<String>,
}

/// Latency snapshots every this much sim time \[ns\], as the plant's `stats`.
const LATENCY_EVERY_NS: u64 = 100_000_000;

/// Writes the run in folder `dir` as the MCAP file `out`, through a
/// temporary file (a reader never sees half a file).
pub fn export_mcap(dir: &Path, out: &Path) -> Result<McapReport, McapExportError> {
    let log = FlightLogReader::open(&dir.join(FILE_NAME)).map_err(McapExportError::Log)?;
    check_output(out, OutputKind::File).map_err(McapExportError::NotAFile)?;
    check_not_a_run_file(dir, out).map_err(McapExportError::RunFile)?;
    let cannot_write = |source| McapExportError::Write {
        path: out.to_path_buf(),
        source,
    };
    let (tmp, file) = create_temp(out).map_err(cannot_write)?;
    match write(&log, dir, BufWriter::new(file)) {
        Ok(mut r) => {
            std::fs::rename(&tmp, out).map_err(cannot_write)?;
            r.file = out.to_path_buf();
            Ok(r)
        }
        Err(e) => {
            let _ = std::fs::remove_file(&tmp);
            Err(e)
        }
    }
}

fn write<W: std::io::Write + std::io::Seek>(
    log: &FlightLogReader,
    dir: &Path,
    w: W,
) -> Result<McapReport, McapExportError> {
    let opts = mcap::WriteOptions::new()
        .compression(Some(mcap::Compression::Zstd))
        .profile("")
        .library(format!("qrm-hil {}", env!("CARGO_PKG_VERSION")));
    let mut mc = opts.create(w)?;
    let (counts, lat_count, last) = write_steps(&mut mc, log)?;
    write_metadata(&mut mc, log)?;
    let attachments = attach(&mut mc, dir, last.unwrap_or(0))?;
    mc.finish()?;
    let mut messages: BTreeMap<String, u64> = STEP_TOPICS
        .iter()
        .zip(&counts)
        .map(|(t, c)| (t.topic.to_string(), *c))
        .collect();
    messages.insert(LATENCY_TOPIC.into(), lat_count);
    Ok(McapReport {
        file: Default::default(),
        messages,
        steps: log.len(),
        attachments,
    })
}

/// The channels' messages of every step, and the latency percentiles every
/// [`LATENCY_EVERY_NS`]: the messages per step topic, the latency messages,
/// the last step's time.
fn write_steps<W: std::io::Write + std::io::Seek>(
    mc: &mut mcap::Writer<W>,
    log: &FlightLogReader,
) -> Result<(Vec<u64>, u64, Option<u64>), McapExportError> {
    let none = BTreeMap::new();
    let mut ids = Vec::new();
    for t in &STEP_TOPICS {
        let schema_id = mc.add_schema(t.schema_name, "jsonschema", &schema(t))?;
        ids.push(mc.add_channel(schema_id, t.topic, "json", &none)?);
    }
    let lat_schema = mc.add_schema("qrm.Latency", "jsonschema", &latency_schema())?;
    let lat = mc.add_channel(lat_schema, LATENCY_TOPIC, "json", &none)?;
    let dt = log.header().dt_ns;
    let every = (LATENCY_EVERY_NS / dt.max(1)).max(1);
    let mut hist = LatencyRecords::new();
    let mut counts = vec![0u64; STEP_TOPICS.len()];
    let mut lat_count = 0u64;
    let mut last = None;
    let header = |channel_id, sequence: u64, t_ns| mcap::records::MessageHeader {
        channel_id,
        sequence: sequence as u32,
        log_time: t_ns,
        publish_time: t_ns,
    };
    for r in log.records() {
        let row = Row::of_record(&r);
        for (i, data) in messages(&row).iter().enumerate() {
            mc.write_to_known_channel(&header(ids[i], counts[i], row.t_ns), data)?;
            counts[i] += 1;
        }
        record_step(&mut hist, &r, dt);
        if (r.step + 1) % every == 0 {
            let data = latency_message(
                r.step + 1,
                row.t_ns,
                // The log has the overruns; rate, skips and faults are the live view's.
                &[("overruns", r.overruns as f64)],
                &hist.summaries(),
            );
            mc.write_to_known_channel(&header(lat, lat_count, row.t_ns), &data)?;
            lat_count += 1;
        }
        last = Some(row.t_ns);
    }
    Ok((counts, lat_count, last))
}

/// The run's identity as the metadata `qrm.run`.
fn write_metadata<W: std::io::Write + std::io::Seek>(
    mc: &mut mcap::Writer<W>,
    log: &FlightLogReader,
) -> Result<(), McapExportError> {
    let run = &log.header().run;
    let mut meta = BTreeMap::new();
    for (k, v) in [
        ("instance", run.instance.clone()),
        ("mode", format!("{:?}", run.mode).to_lowercase()),
        ("dt_ns", run.dt_ns.to_string()),
        ("steps", log.len().to_string()),
        ("steps_planned", run.steps_planned.to_string()),
        ("integrator", run.integrator.clone()),
        ("inputs", run.inputs.clone()),
        ("scenario", run.scenario.clone()),
        ("rover", run.rover.clone()),
        ("started_unix_ns", run.started_unix_ns.to_string()),
        ("closed", log.closed().to_string()),
        ("tuning_changes", log.changes().len().to_string()),
    ] {
        meta.insert(k.to_string(), v);
    }
    mc.write_metadata(&mcap::records::Metadata {
        name: "qrm.run".into(),
        metadata: meta,
    })?;
    Ok(())
}

/// The run folder's summary, scenario, rover and tuning, those it has,
/// attached at time `t_ns`; their names.
fn attach<W: std::io::Write + std::io::Seek>(
    mc: &mut mcap::Writer<W>,
    dir: &Path,
    t_ns: u64,
) -> Result<Vec<String>, McapExportError> {
    let mut attachments = Vec::new();
    for (name, media) in [
        ("summary.json", "application/json"),
        ("scenario.toml", "application/toml"),
        ("rover.toml", "application/toml"),
        ("tuning.csv", "text/csv"),
    ] {
        let path = dir.join(name);
        let data = match read_bytes(&path, MAX_TEXT_BYTES) {
            Ok(d) => d,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => continue,
            Err(source) => return Err(McapExportError::Attach { path, source }),
        };
        mc.attach(&mcap::Attachment {
            log_time: t_ns,
            create_time: t_ns,
            name: name.into(),
            media_type: media.into(),
            data: std::borrow::Cow::Owned(data),
        })?;
        attachments.push(name.to_string());
    }
    Ok(attachments)
}
