//! Live tuning on `qrm/<instance>/params` (request-response): a client asks
//! for a parameter's value, changes one, or lists the tunable ones; the
//! plant answers each request, accepting or refusing it with a reason
//! (`docs/protocol.md`, "Live tuning"). Both payloads are `#[repr(C)]`, made
//! of `u32`/`u64`/`f64` and NUL-padded UTF-8 byte arrays, and versioned like
//! the others.

use iceoryx2::prelude::ZeroCopySend;

use crate::wire::PROTOCOL_VERSION;

/// Bytes of a parameter name, NUL-padded (the longest name is 31 bytes).
pub const NAME_BYTES: usize = 32;
/// Bytes of a unit, NUL-padded.
pub const UNIT_BYTES: usize = 16;
/// Bytes of a refusal's reason, NUL-padded UTF-8 (cut at a character).
pub const REASON_BYTES: usize = 256;

/// What a [`ParamRequest`] asks.
pub mod param_op {
    /// The current value of `name`.
    pub const GET: u32 = 1;
    /// Change `name` to `value` from the next step boundary.
    pub const SET: u32 = 2;
    /// The tunable parameter number `index` (0 ..
    /// [`super::ParamResponse::count`]), with its value, range and unit.
    pub const LIST: u32 = 3;
}

/// Bits of [`ParamRequest::flags`].
pub mod param_flags {
    /// Allow a safety limit to become looser (or a timeout longer) while
    /// running; without it only tighter values are accepted.
    pub const ALLOW_LOOSER: u32 = 1 << 0;
}

/// [`ParamResponse::status`]: 0 accepted, anything else refused (nothing
/// changed) with the reason in [`ParamResponse::reason`].
pub mod param_status {
    /// Done (a SET acts from [`super::ParamResponse::step`]).
    pub const OK: u32 = 0;
    /// No parameter has this name.
    pub const UNKNOWN_NAME: u32 = 1;
    /// A parameter of the run that cannot change while it runs.
    pub const NOT_TUNABLE: u32 = 2;
    /// The value is NaN or infinite.
    pub const NOT_FINITE: u32 = 3;
    /// The value is outside the parameter's range.
    pub const OUT_OF_RANGE: u32 = 4;
    /// The integrator would be unstable at the run's step with this value.
    pub const UNSTABLE: u32 = 5;
    /// A safety limit would become looser without [`super::param_flags::ALLOW_LOOSER`].
    pub const LOOSER_LIMIT: u32 = 6;
    /// The request's `version` is not [`crate::wire::PROTOCOL_VERSION`].
    pub const WRONG_VERSION: u32 = 7;
    /// Not a known `op`, or a name that is not UTF-8.
    pub const BAD_REQUEST: u32 = 8;
    /// LIST: `index` is not below the number of tunables.
    pub const NO_SUCH_INDEX: u32 = 9;
    /// The run ends before the change could act.
    pub const RUN_ENDING: u32 = 10;
    /// The run's log holds no more changes.
    pub const LOG_FULL: u32 = 11;

    /// The status's name, as `qrm set` prints it.
    pub fn name(status: u32) -> &'static str {
        match status {
            OK => "ok",
            UNKNOWN_NAME => "unknown_name",
            NOT_TUNABLE => "not_tunable",
            NOT_FINITE => "not_finite",
            OUT_OF_RANGE => "out_of_range",
            UNSTABLE => "unstable",
            LOOSER_LIMIT => "looser_limit",
            WRONG_VERSION => "wrong_version",
            BAD_REQUEST => "bad_request",
            NO_SUCH_INDEX => "no_such_index",
            RUN_ENDING => "run_ending",
            LOG_FULL => "log_full",
            _ => "unknown_status",
        }
    }
}

/// A request on `params`.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("qrm::ParamRequestV2")]
#[repr(C)]
pub struct ParamRequest {
    /// [`PROTOCOL_VERSION`].
    pub version: u32,
    /// [`param_op`].
    pub op: u32,
    /// [`param_flags`].
    pub flags: u32,
    /// LIST: which tunable.
    pub index: u32,
    /// The client's number for the request, echoed in the response.
    pub request_id: u64,
    /// SET: the new value, in the parameter's unit.
    pub value: f64,
    /// GET and SET: the parameter's name, NUL-padded UTF-8.
    pub name: [u8; NAME_BYTES],
}

/// The plant's answer to one [`ParamRequest`].
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("qrm::ParamResponseV2")]
#[repr(C)]
pub struct ParamResponse {
    /// [`PROTOCOL_VERSION`].
    pub version: u32,
    /// [`param_status`].
    pub status: u32,
    /// The request's `request_id`.
    pub request_id: u64,
    /// The value now (SET accepted: the new one; refused: the one that
    /// stays; `inf` for a limit that is off).
    pub value: f64,
    /// SET: the value before the change; otherwise = `value`.
    pub previous: f64,
    /// Smallest allowed value.
    pub min: f64,
    /// Largest allowed value (while running, a limit's bound is its
    /// current value unless looser ones are allowed).
    pub max: f64,
    /// SET accepted: the first step the new value acts over; otherwise the
    /// plant's next step.
    pub step: u64,
    /// Changes accepted so far in the run.
    pub changes: u32,
    /// LIST: the index answered.
    pub index: u32,
    /// The number of tunable parameters.
    pub count: u32,
    /// 1: a safety limit (tighter only, unless ALLOW_LOOSER).
    pub tighter_only: u32,
    /// The parameter's canonical name, NUL-padded.
    pub name: [u8; NAME_BYTES],
    /// Its SI unit, NUL-padded (`1` for a factor).
    pub unit: [u8; UNIT_BYTES],
    /// Why it was refused (empty when accepted), NUL-padded UTF-8.
    pub reason: [u8; REASON_BYTES],
}

impl Default for ParamRequest {
    fn default() -> Self {
        ParamRequest {
            version: PROTOCOL_VERSION,
            op: 0,
            flags: 0,
            index: 0,
            request_id: 0,
            value: 0.0,
            name: [0; NAME_BYTES],
        }
    }
}

impl Default for ParamResponse {
    fn default() -> Self {
        ParamResponse {
            version: PROTOCOL_VERSION,
            status: param_status::OK,
            request_id: 0,
            value: 0.0,
            previous: 0.0,
            min: 0.0,
            max: 0.0,
            step: 0,
            changes: 0,
            index: 0,
            count: 0,
            tighter_only: 0,
            name: [0; NAME_BYTES],
            unit: [0; UNIT_BYTES],
            reason: [0; REASON_BYTES],
        }
    }
}

impl ParamRequest {
    /// GET `name`.
    pub fn get(name: &str, request_id: u64) -> ParamRequest {
        ParamRequest {
            op: param_op::GET,
            request_id,
            name: encode(name),
            ..Default::default()
        }
    }

    /// SET `name` to `value`.
    pub fn set(name: &str, value: f64, flags: u32, request_id: u64) -> ParamRequest {
        ParamRequest {
            op: param_op::SET,
            flags,
            request_id,
            value,
            name: encode(name),
            ..Default::default()
        }
    }

    /// LIST entry `index`.
    pub fn list(index: u32, request_id: u64) -> ParamRequest {
        ParamRequest {
            op: param_op::LIST,
            index,
            request_id,
            ..Default::default()
        }
    }

    /// The name, if it is UTF-8.
    pub fn name(&self) -> Option<&str> {
        decode(&self.name)
    }
}

impl ParamResponse {
    /// The parameter's name.
    pub fn name(&self) -> &str {
        decode(&self.name).unwrap_or("")
    }

    /// Its unit.
    pub fn unit(&self) -> &str {
        decode(&self.unit).unwrap_or("")
    }

    /// Why it was refused ("" when accepted).
    pub fn reason(&self) -> &str {
        decode(&self.reason).unwrap_or("")
    }

    /// Accepted.
    pub fn ok(&self) -> bool {
        self.status == param_status::OK
    }
}

/// `text` NUL-padded into `N` bytes, cut at a character boundary so that
/// at least one NUL ends it.
pub fn encode<const N: usize>(text: &str) -> [u8; N] {
    let mut out = [0u8; N];
    let mut end = text.len().min(N - 1);
    while !text.is_char_boundary(end) {
        end -= 1;
    }
    out[..end].copy_from_slice(&text.as_bytes()[..end]);
    out
}

/// The text before the first NUL, if it is UTF-8.
pub fn decode(bytes: &[u8]) -> Option<&str> {
    let end = bytes.iter().position(|&b| b == 0).unwrap_or(bytes.len());
    std::str::from_utf8(&bytes[..end]).ok()
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::mem::{align_of, offset_of, size_of};

    // The layout is the protocol (docs/protocol.md, the C header, the Python twin).
    #[test]
    fn request_and_response_layouts() {
        assert_eq!(size_of::<ParamRequest>(), 64);
        assert_eq!(align_of::<ParamRequest>(), 8);
        assert_eq!(offset_of!(ParamRequest, op), 4);
        assert_eq!(offset_of!(ParamRequest, flags), 8);
        assert_eq!(offset_of!(ParamRequest, index), 12);
        assert_eq!(offset_of!(ParamRequest, request_id), 16);
        assert_eq!(offset_of!(ParamRequest, value), 24);
        assert_eq!(offset_of!(ParamRequest, name), 32);
        assert_eq!(size_of::<ParamResponse>(), 376);
        assert_eq!(offset_of!(ParamResponse, status), 4);
        assert_eq!(offset_of!(ParamResponse, request_id), 8);
        assert_eq!(offset_of!(ParamResponse, value), 16);
        assert_eq!(offset_of!(ParamResponse, previous), 24);
        assert_eq!(offset_of!(ParamResponse, min), 32);
        assert_eq!(offset_of!(ParamResponse, max), 40);
        assert_eq!(offset_of!(ParamResponse, step), 48);
        assert_eq!(offset_of!(ParamResponse, changes), 56);
        assert_eq!(offset_of!(ParamResponse, index), 60);
        assert_eq!(offset_of!(ParamResponse, count), 64);
        assert_eq!(offset_of!(ParamResponse, tighter_only), 68);
        assert_eq!(offset_of!(ParamResponse, name), 72);
        assert_eq!(offset_of!(ParamResponse, unit), 104);
        assert_eq!(offset_of!(ParamResponse, reason), 120);
    }

    #[test]
    fn type_names_carry_the_version() {
        use iceoryx2::prelude::ZeroCopySend;
        // SAFETY: type_name only reads a constant.
        unsafe {
            assert_eq!(ParamRequest::type_name(), "qrm::ParamRequestV2");
            assert_eq!(ParamResponse::type_name(), "qrm::ParamResponseV2");
        }
    }

    #[test]
    fn text_is_cut_at_a_character_and_always_ends_with_nul() {
        // 5 bytes of room: "é" (2 bytes) would be split after "abcd".
        let b: [u8; 6] = encode("abcdéfgh");
        assert_eq!(decode(&b), Some("abcd"));
        let b: [u8; 4] = encode("ab");
        assert_eq!(decode(&b), Some("ab"));
        assert_eq!(b[3], 0);
    }
}
