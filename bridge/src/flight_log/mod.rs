//! The flight log `steps.qlog`: one fixed-size record per step, written by
//! the step thread into a preallocated, memory-mapped file (copper-rs's
//! "unified logger" does the same). No channel, no syscall per step: a
//! thread of the log's own faults its pages in ahead of the writer and
//! releases them behind it (`keeper.rs`; in lockstep the step thread does,
//! a bounded piece while an answer is in flight); pages written before a
//! SIGKILL belong to the kernel and survive the process. Everything else in a run folder is made from it afterwards
//! (`export`).
//!
//! File layout (little endian):
//!
//! | offset | size | field |
//! |---|---|---|
//! | 0 | 8 | magic `QRMQLOG\0` |
//! | 8 | 4 | format version (2) |
//! | 12 | 4 | record size (256) |
//! | 16 | 4 | offset of the first record (a multiple of 4096) |
//! | 20 | 4 | length of the JSON header that follows at 64 |
//! | 24 | 8 | records preallocated |
//! | 32 | 8 | records complete: a reader takes exactly these |
//! | 40 | 8 | 1 once the writer closed the log after its last step, else 0 |
//! | 48 | 4 | offset of the change table (a multiple of 4096) |
//! | 52 | 4 | changes the table holds |
//! | 56 | 8 | changes complete |
//! | 64 | n | JSON: columns (name, type, unit, offset), dt, the run's identity |
//!
//! The change table (live tuning, [`ChangeRecord`], 64 bytes each) follows
//! the JSON header; the step records follow the table. The writer stores a
//! record (or a change), then its count with release ordering, so a count
//! never covers a torn entry.

mod change;
mod format;
mod keeper;
mod reader;
mod record;
mod writer;

pub use change::{ChangeRecord, CHANGE_BYTES, CHANGE_CAPACITY};
pub use format::{
    available_bytes, check_space, file_bytes, Column, FlightLogError, LogHeader, RunIdentity,
    FILE_NAME, FORMAT_VERSION, MAGIC,
};
pub use reader::FlightLogReader;
pub use record::{record_bits, LogRecord, COLUMNS, NONE_NS, RECORD_BYTES};
pub use writer::{FlightLog, StepSink};

#[cfg(test)]
mod tests;
