//! The reading side: a log of a finished or a killed run.

use std::path::{Path, PathBuf};

use memmap2::Mmap;

use super::change::{ChangeRecord, CHANGE_BYTES};
use super::format::{
    FlightLogError, LogHeader, FIXED_HEADER, FORMAT_VERSION, MAGIC, OFF_CAPACITY, OFF_CHANGES,
    OFF_CHANGES_AT, OFF_CHANGES_CAPACITY, OFF_CLOSED, OFF_COMMITTED,
};
use super::record::{LogRecord, RECORD_BYTES};

/// `steps.qlog` open for reading.
pub struct FlightLogReader {
    path: PathBuf,
    map: Mmap,
    header: LogHeader,
    data_offset: usize,
    records: u64,
    closed: bool,
    changes_offset: usize,
    changes: u64,
}

fn u32_at(b: &[u8], at: usize) -> u32 {
    u32::from_le_bytes(b[at..at + 4].try_into().unwrap_or_default())
}

fn u64_at(b: &[u8], at: usize) -> u64 {
    u64::from_le_bytes(b[at..at + 8].try_into().unwrap_or_default())
}

impl FlightLogReader {
    /// Opens and checks a log; takes the records its count says are complete.
    pub fn open(path: &Path) -> Result<FlightLogReader, FlightLogError> {
        let format = |what: String| FlightLogError::Format {
            path: path.to_path_buf(),
            what,
        };
        let file =
            qrm_plant::input_file::open_regular(path).map_err(|source| FlightLogError::Io {
                path: path.to_path_buf(),
                source,
            })?;
        // SAFETY: read-only; a writer still running only appends past the count we read.
        let map = unsafe { Mmap::map(&file) }.map_err(|source| FlightLogError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        let (data_offset, json_len) = check_fixed(&map).map_err(format)?;
        let header: LogHeader = serde_json::from_slice(&map[FIXED_HEADER..FIXED_HEADER + json_len])
            .map_err(|e| format(format!("JSON header: {e}")))?;
        let Tables {
            committed,
            changes_offset,
            changes,
            closed,
        } = check_tables(&map, data_offset, json_len).map_err(format)?;
        let reader = FlightLogReader {
            changes_offset,
            changes,
            path: path.to_path_buf(),
            closed,
            map,
            header,
            data_offset,
            records: committed,
        };
        reader.check_changes().map_err(format)?;
        Ok(reader)
    }

    /// Every change in the table as the writer makes them: a known
    /// source, numbered 1, 2, ... in order, at non-decreasing steps, with a
    /// name and finite values (a NaN acting in a replay would be dropped or
    /// blow the run up, never reproduce it).
    fn check_changes(&self) -> Result<(), String> {
        let mut step = 0;
        for (i, c) in self.changes().iter().enumerate() {
            let bad = |what: String| {
                Err(format!(
                    "live-tuning change {} of {}: {what}",
                    i + 1,
                    self.changes
                ))
            };
            if c.name().is_empty() {
                return bad("no name (or not UTF-8)".into());
            }
            if !c.value.is_finite() || !c.previous.is_finite() {
                return bad(format!(
                    "{} = {} (before: {}): not a finite value",
                    c.name(),
                    c.value,
                    c.previous
                ));
            }
            if c.source > 2 {
                return bad(format!(
                    "source {} (0 schedule, 1 request, 2 recorded)",
                    c.source
                ));
            }
            if c.seq as usize != i + 1 {
                return bad(format!(
                    "numbered {} (changes are numbered in order)",
                    c.seq
                ));
            }
            if c.step < step {
                return bad(format!("at step {} after a change at step {step}", c.step));
            }
            step = c.step;
        }
        Ok(())
    }

    /// The file.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The JSON header.
    pub fn header(&self) -> &LogHeader {
        &self.header
    }

    /// Complete records.
    pub fn len(&self) -> u64 {
        self.records
    }

    /// No complete record.
    pub fn is_empty(&self) -> bool {
        self.records == 0
    }

    /// The writer closed the log after its last step (false: it was killed, or still runs).
    pub fn closed(&self) -> bool {
        self.closed
    }

    /// Record `i` (< `len`).
    pub fn get(&self, i: u64) -> LogRecord {
        let at = self.data_offset + i as usize * RECORD_BYTES;
        LogRecord::from_bytes(&self.map[at..at + RECORD_BYTES])
    }

    /// The live-tuning changes, in the order they acted.
    pub fn changes(&self) -> Vec<ChangeRecord> {
        (0..self.changes as usize)
            .map(|i| {
                let at = self.changes_offset + i * CHANGE_BYTES;
                ChangeRecord::from_bytes(&self.map[at..at + CHANGE_BYTES])
            })
            .collect()
    }

    /// Every complete record in order.
    pub fn records(&self) -> impl Iterator<Item = LogRecord> + '_ {
        (0..self.records).map(|i| self.get(i))
    }
}

/// The fixed header's checks: magic, version, record size, lengths.
/// Returns the records' offset and the JSON header's length.
fn check_fixed(map: &[u8]) -> Result<(usize, usize), String> {
    if map.len() < FIXED_HEADER || map[0..8] != MAGIC {
        return Err("not a qrm steps log (no QRMQLOG magic)".into());
    }
    let version = u32_at(map, 8);
    if version != FORMAT_VERSION {
        return Err(format!(
            "format version {version}; this qrm reads version {FORMAT_VERSION}"
        ));
    }
    let record = u32_at(map, 12) as usize;
    if record != RECORD_BYTES {
        return Err(format!(
            "records of {record} bytes, expected {RECORD_BYTES}"
        ));
    }
    let data_offset = u32_at(map, 16) as usize;
    let json_len = u32_at(map, 20) as usize;
    if FIXED_HEADER + json_len > data_offset || data_offset > map.len() {
        return Err("header lengths do not fit the file".into());
    }
    Ok((data_offset, json_len))
}

/// What the counts and the change table say, checked against the file.
struct Tables {
    committed: u64,
    changes_offset: usize,
    changes: u64,
    closed: bool,
}

fn check_tables(map: &[u8], data_offset: usize, json_len: usize) -> Result<Tables, String> {
    let capacity = u64_at(map, OFF_CAPACITY);
    let committed = u64_at(map, OFF_COMMITTED);
    let fit = ((map.len() - data_offset) / RECORD_BYTES) as u64;
    if committed > capacity || committed > fit {
        return Err(format!(
            "{committed} records counted, but room for {} only",
            capacity.min(fit)
        ));
    }
    let changes_offset = u32_at(map, OFF_CHANGES_AT) as usize;
    let changes_capacity = u32_at(map, OFF_CHANGES_CAPACITY) as u64;
    let changes = u64_at(map, OFF_CHANGES);
    if changes > changes_capacity
        || changes_offset < FIXED_HEADER + json_len
        || changes_offset + changes_capacity as usize * CHANGE_BYTES > data_offset
    {
        return Err(format!(
            "a change table of {changes} of {changes_capacity} at {changes_offset} does not fit before the records at {data_offset}"
        ));
    }
    let closed = match u64_at(map, OFF_CLOSED) {
        0 => false,
        1 => true,
        other => return Err(format!("a closed mark of {other} (0 or 1)")),
    };
    // A closed log's records end at its count: the writer trims the
    // file to them, and a slot it never wrote stays zero. A written slot
    // past the count means the count was damaged, and reading by it
    // would drop those steps.
    if closed && committed < fit {
        let at = data_offset + committed as usize * RECORD_BYTES;
        if map[at..at + RECORD_BYTES].iter().any(|&b| b != 0) {
            return Err(format!(
                "closed with {committed} records counted, but record {committed} is written \
                 ({fit} fit in the file): the count is damaged"
            ));
        }
    }
    Ok(Tables {
        committed,
        changes_offset,
        changes,
        closed,
    })
}
