//! `qrm export RUN_DIR --mcap FILE`: the run's flight log as one MCAP file
//! (zstd chunks) with the live view's channels at the full step rate, the
//! latency percentiles every 100 ms of sim time, the run's identity as
//! metadata and its summary, scenario, rover and tuning as attachments.

use std::collections::BTreeMap;
use std::io::BufWriter;
use std::path::Path;

use anyhow::{Context, Result};
use qrm_bridge::export::record_step;
use qrm_bridge::flight_log::{FlightLogReader, FILE_NAME};
use qrm_bridge::records::LatencyRecords;
use qrm_bridge::run_folder::{check_not_a_run_file, check_output, create_temp, OutputKind};
use qrm_plant::input_file::{read_bytes, MAX_TEXT_BYTES};
use serde::Serialize;

use super::channels::{
    latency_message, latency_schema, messages, schema, Row, LATENCY_TOPIC, STEP_TOPICS,
};

/// What the export wrote.
#[derive(Debug, Clone, Serialize)]
pub struct McapReport {
    /// The file.
    pub file: std::path::PathBuf,
    /// Messages per topic.
    pub messages: BTreeMap<String, u64>,
    /// Steps in the log.
    pub steps: u64,
    /// Attachments written.
    pub attachments: Vec<String>,
}

/// Latency snapshots every this much sim time \[ns\], as the plant's `stats`.
const LATENCY_EVERY_NS: u64 = 100_000_000;

pub fn export_mcap(dir: &Path, out: &Path) -> Result<McapReport> {
    let log = FlightLogReader::open(&dir.join(FILE_NAME)).context("cannot read the run's log")?;
    check_output(out, OutputKind::File).context("--mcap")?;
    check_not_a_run_file(dir, out).context("--mcap")?;
    let (tmp, file) =
        create_temp(out).with_context(|| format!("cannot write {}", out.display()))?;
    let written = write(&log, dir, BufWriter::new(file));
    match written {
        Ok(mut r) => {
            std::fs::rename(&tmp, out)
                .with_context(|| format!("cannot write {}", out.display()))?;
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
) -> Result<McapReport> {
    let opts = mcap::WriteOptions::new()
        .compression(Some(mcap::Compression::Zstd))
        .profile("")
        .library(format!("qrm-hil {}", env!("CARGO_PKG_VERSION")));
    let mut mc = opts.create(w)?;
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
    for r in log.records() {
        let row = Row::of_record(&r);
        for (i, data) in messages(&row).iter().enumerate() {
            let header = mcap::records::MessageHeader {
                channel_id: ids[i],
                sequence: counts[i] as u32,
                log_time: row.t_ns,
                publish_time: row.t_ns,
            };
            mc.write_to_known_channel(&header, data)?;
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
            let header = mcap::records::MessageHeader {
                channel_id: lat,
                sequence: lat_count as u32,
                log_time: row.t_ns,
                publish_time: row.t_ns,
            };
            mc.write_to_known_channel(&header, &data)?;
            lat_count += 1;
        }
        last = Some(row.t_ns);
    }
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
            Err(e) => return Err(e).with_context(|| format!("cannot attach {}", path.display())),
        };
        mc.attach(&mcap::Attachment {
            log_time: last.unwrap_or(0),
            create_time: last.unwrap_or(0),
            name: name.into(),
            media_type: media.into(),
            data: std::borrow::Cow::Owned(data),
        })?;
        attachments.push(name.to_string());
    }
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
