//! The log's table of live-tuning changes: fixed-size little-endian
//! entries between the JSON header and the step records, preallocated like
//! them, written with a copy and a counter like them.

use qrm_protocol::params::{decode, encode, NAME_BYTES};

/// Changes one log holds.
pub const CHANGE_CAPACITY: usize = 4096;
/// Bytes of one entry.
pub const CHANGE_BYTES: usize = std::mem::size_of::<ChangeRecord>();

/// One change as the log stores it.
#[derive(Debug, Clone, Copy, PartialEq)]
#[repr(C)]
pub struct ChangeRecord {
    /// The first step the new value acts over.
    pub step: u64,
    /// The new value.
    pub value: f64,
    /// The value before.
    pub previous: f64,
    /// The tunable's canonical name, NUL-padded UTF-8.
    pub name: [u8; NAME_BYTES],
    /// Who asked: 0 the scenario's schedule, 1 a request, 2 a replayed run.
    pub source: u32,
    /// 1-based number of the change in the run.
    pub seq: u32,
}

impl ChangeRecord {
    /// An entry.
    pub fn new(step: u64, name: &str, value: f64, previous: f64, source: u32, seq: u32) -> Self {
        ChangeRecord {
            step,
            value,
            previous,
            name: encode(name),
            source,
            seq,
        }
    }

    /// The name.
    pub fn name(&self) -> &str {
        decode(&self.name).unwrap_or("")
    }

    /// The bytes as stored.
    pub fn as_bytes(&self) -> &[u8; CHANGE_BYTES] {
        // SAFETY: repr(C) of u64/f64/u8/u32 fields with no padding (the layout test pins it).
        unsafe { &*(self as *const ChangeRecord as *const [u8; CHANGE_BYTES]) }
    }

    /// An entry from stored bytes.
    pub fn from_bytes(b: &[u8]) -> ChangeRecord {
        let u64_at = |at: usize| u64::from_le_bytes(b[at..at + 8].try_into().unwrap_or_default());
        let u32_at = |at: usize| u32::from_le_bytes(b[at..at + 4].try_into().unwrap_or_default());
        let mut name = [0u8; NAME_BYTES];
        name.copy_from_slice(&b[24..24 + NAME_BYTES]);
        ChangeRecord {
            step: u64_at(0),
            value: f64::from_bits(u64_at(8)),
            previous: f64::from_bits(u64_at(16)),
            name,
            source: u32_at(56),
            seq: u32_at(60),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::mem::offset_of;

    #[test]
    fn layout_is_pinned_and_round_trips() {
        assert_eq!(CHANGE_BYTES, 64);
        assert_eq!(offset_of!(ChangeRecord, name), 24);
        assert_eq!(offset_of!(ChangeRecord, source), 56);
        assert_eq!(offset_of!(ChangeRecord, seq), 60);
        let c = ChangeRecord::new(1000, "c_s_nm_rad", 12000.0, 10000.0, 1, 3);
        assert_eq!(ChangeRecord::from_bytes(c.as_bytes()), c);
        assert_eq!(c.name(), "c_s_nm_rad");
    }
}
