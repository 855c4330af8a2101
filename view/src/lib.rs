//! qrm-hil's views of a run: PNG plots ([`plot`], and the figures of the
//! commands in [`figures`]), the text tables the commands print ([`table`]
//! and the modules after it), the Foxglove live view of a running plant
//! ([`foxglove`]), and a recorded run as one MCAP file ([`mcap_export`]).
//! The live view and the export share their channels ([`channels`]).
//!
//! The plotting, WebSocket and MCAP libraries stay here: the plant's crates
//! never link them.

pub mod channels;
pub mod equilibrium;
pub mod figures;
pub mod foxglove;
pub mod limits;
pub mod mcap_export;
pub mod params;
pub mod plant_run;
pub mod plot;
pub mod report;
pub mod snapshot;
pub mod studies;
pub mod table;
pub mod viewer;
