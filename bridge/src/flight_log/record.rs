//! One step of the flight log: a fixed-size little-endian record.
//!
//! Everything a run folder is made from afterwards is here: the trajectory
//! row (state, inputs, outputs at t_k), what each command source applied,
//! the sample's flags, and the step's timing, so `qrm export` rebuilds the
//! CSVs and every histogram of a run that was killed.

use qrm_plant::columns::{self, Column};
use qrm_plant::{Inputs, Outputs, Sample, State};

/// A timing field that was not measured (offline, or no fresh command).
pub const NONE_NS: u64 = u64::MAX;

/// Bits of [`LogRecord::bits`].
pub mod record_bits {
    /// The tire touches the plate (the row's own outputs).
    pub const CONTACT: u32 = 1 << 0;
    /// The bristle slides.
    pub const SLIP: u32 = 1 << 1;
    /// A road command was applied for the first time at this step.
    pub const ROAD_FRESH: u32 = 1 << 2;
    /// A damper command was applied for the first time at this step.
    pub const DAMPER_FRESH: u32 = 1 << 3;
    /// The road was in its fallback over this step (no fresh command within its timeout).
    pub const ROAD_FALLBACK: u32 = 1 << 4;
    /// The damper was in its fallback over this step.
    pub const DAMPER_FALLBACK: u32 = 1 << 5;
    /// A live-tuning change acts from this step on.
    pub const TUNED: u32 = 1 << 6;
}

/// One step, 256 bytes, as it lies in `steps.qlog` (little endian).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
#[repr(C)]
pub struct LogRecord {
    /// Step index k.
    pub step: u64,
    /// Sim time k dt \[ns\].
    pub t_ns: u64,
    /// State x_k, MODEL order: z, beta, phi, z_dot, beta_dot, phi_dot, delta.
    pub state: [f64; 7],
    /// Plate u \[m\], plate u_dot \[m/s\], torque T_a \[N m\] at t_k.
    pub inputs: [f64; 3],
    /// F_z, F_x \[N\], z_ddot \[m/s²\], beta_ddot \[rad/s²\], r_s \[m\], v_p \[m/s\], T_s \[N m\].
    pub outputs: [f64; 7],
    /// `seq` of the road command applied (0: none or internal).
    pub road_seq: u64,
    /// The sample it answered.
    pub road_answers_step: u64,
    /// `seq` of the damper command applied.
    pub damper_seq: u64,
    /// The sample it answered.
    pub damper_answers_step: u64,
    /// The wire flags of sample k.
    pub flags: u32,
    /// [`record_bits`].
    pub bits: u32,
    /// Wall clock when the step woke (realtime) or its inputs were complete (lockstep) \[ns\].
    pub woke_ns: u64,
    /// Realtime wake-up latency \[ns\], [`NONE_NS`] otherwise.
    pub wakeup_latency_ns: u64,
    /// Wake-up to the step's record written \[ns\], [`NONE_NS`] offline.
    pub compute_ns: u64,
    /// Round trip of the road command applied fresh here \[ns\], else [`NONE_NS`].
    pub road_round_trip_ns: u64,
    /// Round trip of the damper command applied fresh here \[ns\], else [`NONE_NS`].
    pub damper_round_trip_ns: u64,
    /// Overruns counted up to this step.
    pub overruns: u64,
    /// Housekeeping the step thread did in the slack after this step (the
    /// `stats` snapshot, the log's upkeep, the owners' liveness) \[ns\]; 0: none.
    pub slack_ns: u64,
    /// Zero; room for a later version.
    pub reserved: u64,
}

/// Size of one record on disk.
pub const RECORD_BYTES: usize = std::mem::size_of::<LogRecord>();

/// Name, type and unit of every column, in record order, for the header:
/// `step`, `t_ns`, the plant's quantities from its table (`qrm_plant::columns`:
/// state, inputs, outputs, as the record holds them), then the log's own.
pub const COLUMNS: [(&str, &str, &str); 33] = {
    let quantities: [&[Column]; 3] = [&columns::STATE, &columns::INPUTS, &columns::OUTPUTS];
    let own = [
        ("road_seq", "u64", "1"),
        ("road_answers_step", "u64", "1"),
        ("damper_seq", "u64", "1"),
        ("damper_answers_step", "u64", "1"),
        ("flags", "u32", "bits"),
        ("bits", "u32", "bits"),
        ("woke_ns", "u64", "ns"),
        ("wakeup_latency_ns", "u64", "ns"),
        ("compute_ns", "u64", "ns"),
        ("road_round_trip_ns", "u64", "ns"),
        ("damper_round_trip_ns", "u64", "ns"),
        ("overruns", "u64", "1"),
        ("slack_ns", "u64", "ns"),
        ("reserved", "u64", "1"),
    ];
    let mut out = [("", "", ""); 33];
    out[0] = ("step", "u64", "1");
    out[1] = ("t_ns", "u64", "ns");
    let mut n = 2;
    let mut g = 0;
    while g < quantities.len() {
        let mut i = 0;
        while i < quantities[g].len() {
            let c = quantities[g][i];
            out[n] = (c.name, "f64", c.unit);
            n += 1;
            i += 1;
        }
        g += 1;
    }
    let mut i = 0;
    while i < own.len() {
        out[n] = own[i];
        n += 1;
        i += 1;
    }
    out
};

impl LogRecord {
    /// The trajectory part of a record from the plant's sample.
    #[inline]
    pub fn from_sample(s: &Sample) -> LogRecord {
        LogRecord::from_parts(s.step, s.t_ns, &s.state, &s.inputs, &s.outputs)
    }

    /// The trajectory part of a record from step k's parts.
    #[inline]
    pub fn from_parts(step: u64, t_ns: u64, x: &State, i: &Inputs, o: &Outputs) -> LogRecord {
        let bits = (o.contact as u32 * record_bits::CONTACT) | (o.slip as u32 * record_bits::SLIP);
        LogRecord {
            step,
            t_ns,
            state: x.to_array(),
            inputs: [i.u_m, i.u_dot_m_s, i.t_a_nm],
            outputs: [
                o.fz_n,
                o.fx_n,
                o.z_ddot_m_s2,
                o.beta_ddot_rad_s2,
                o.r_s_m,
                o.v_p_m_s,
                o.t_s_nm,
            ],
            bits,
            wakeup_latency_ns: NONE_NS,
            compute_ns: NONE_NS,
            road_round_trip_ns: NONE_NS,
            damper_round_trip_ns: NONE_NS,
            ..LogRecord::default()
        }
    }

    /// The plant's sample back, bit for bit.
    pub fn sample(&self) -> Sample {
        let [u_m, u_dot_m_s, t_a_nm] = self.inputs;
        let [fz_n, fx_n, z_ddot_m_s2, beta_ddot_rad_s2, r_s_m, v_p_m_s, t_s_nm] = self.outputs;
        Sample {
            step: self.step,
            t_ns: self.t_ns,
            state: State::from_array(self.state),
            inputs: Inputs {
                u_m,
                u_dot_m_s,
                t_a_nm,
            },
            outputs: Outputs {
                fz_n,
                fx_n,
                z_ddot_m_s2,
                beta_ddot_rad_s2,
                r_s_m,
                v_p_m_s,
                t_s_nm,
                contact: self.bits & record_bits::CONTACT != 0,
                slip: self.bits & record_bits::SLIP != 0,
            },
        }
    }

    /// The bytes as stored (the crate builds only for little-endian hosts).
    #[inline]
    pub fn as_bytes(&self) -> &[u8; RECORD_BYTES] {
        // SAFETY: repr(C), only u64/u32/f64 fields with no padding (the layout test pins it).
        unsafe { &*(self as *const LogRecord as *const [u8; RECORD_BYTES]) }
    }

    /// A record from stored bytes.
    pub fn from_bytes(b: &[u8]) -> LogRecord {
        let mut r = LogRecord::default();
        // SAFETY: every bit pattern is a valid LogRecord (integers and floats only);
        // the copy is bounded by the record size.
        unsafe {
            std::ptr::copy_nonoverlapping(
                b.as_ptr(),
                &mut r as *mut LogRecord as *mut u8,
                RECORD_BYTES.min(b.len()),
            )
        };
        r
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::mem::offset_of;

    #[test]
    fn layout_is_pinned() {
        assert_eq!(RECORD_BYTES, 256);
        assert_eq!(offset_of!(LogRecord, state), 16);
        assert_eq!(offset_of!(LogRecord, inputs), 72);
        assert_eq!(offset_of!(LogRecord, outputs), 96);
        assert_eq!(offset_of!(LogRecord, road_seq), 152);
        assert_eq!(offset_of!(LogRecord, flags), 184);
        assert_eq!(offset_of!(LogRecord, bits), 188);
        assert_eq!(offset_of!(LogRecord, woke_ns), 192);
        assert_eq!(offset_of!(LogRecord, compute_ns), 208);
        assert_eq!(offset_of!(LogRecord, overruns), 232);
        assert_eq!(offset_of!(LogRecord, slack_ns), 240);
        let named: usize = COLUMNS
            .iter()
            .map(|(_, t, _)| if *t == "u32" { 4 } else { 8 })
            .sum();
        assert_eq!(named, RECORD_BYTES, "the header's columns cover the record");
    }
}
