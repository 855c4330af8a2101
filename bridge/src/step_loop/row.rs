//! One step's data as it goes from stage to stage, into the flight log and
//! onto the wire.

use qrm_plant::{Inputs, Model, Sample, State};
use qrm_protocol::wire::{sensor_flags, SensorSample, PROTOCOL_VERSION};

use super::source::Applied;
use crate::flight_log::{record_bits, LogRecord, StepSink, NONE_NS};

/// What a step carries from stage to stage.
#[derive(Debug, Clone, Copy)]
pub struct StepState {
    pub woke_ns: u64,
    /// The plant's own work on the step starts: the wake-up in realtime,
    /// the last answer's arrival in lockstep \[ns\].
    pub computing_from_ns: u64,
    pub wakeup_latency_ns: u64,
    pub flags: u32,
    pub road: Applied,
    pub damper: Applied,
    /// \[ns\], [`NONE_NS`]: no fresh command with a known publish time.
    pub road_round_trip_ns: u64,
    pub damper_round_trip_ns: u64,
    /// A live-tuning change acts from this step.
    pub tuned: bool,
}

impl StepState {
    /// Before the wait of a step.
    pub const START: StepState = StepState {
        woke_ns: 0,
        computing_from_ns: 0,
        wakeup_latency_ns: NONE_NS,
        flags: 0,
        road: Applied::NONE,
        damper: Applied::NONE,
        road_round_trip_ns: NONE_NS,
        damper_round_trip_ns: NONE_NS,
        tuned: false,
    };
}

/// A step done but not yet in the log.
#[derive(Debug, Clone, Copy)]
pub struct Staged {
    pub row: Sample,
    pub st: StepState,
    pub compute_ns: u64,
    pub overruns: u64,
}

/// The trajectory part of one step's record, by reference.
pub struct RowRef<'r> {
    pub step: u64,
    pub t_ns: u64,
    pub state: &'r State,
    pub inputs: &'r Inputs,
}

/// Writes one step's record with its outputs evaluated now, built in place
/// in the sink. `timing`: compute time \[ns\], overruns so far, and the
/// slack work after the previous step \[ns\].
#[inline]
pub fn write_record<S: StepSink>(
    sink: &mut S,
    model: &Model,
    row: RowRef<'_>,
    st: &StepState,
    (compute_ns, overruns, slack_ns): (u64, u64, u64),
) {
    let outputs = model.outputs(row.state, row.inputs);
    sink.push_with(|| {
        let mut rec = LogRecord::from_parts(row.step, row.t_ns, row.state, row.inputs, &outputs);
        rec.road_seq = st.road.seq;
        rec.road_answers_step = st.road.answers_step;
        rec.damper_seq = st.damper.seq;
        rec.damper_answers_step = st.damper.answers_step;
        rec.flags = st.flags;
        rec.slack_ns = slack_ns;
        rec.bits |= (st.road.fresh as u32 * record_bits::ROAD_FRESH)
            | (st.damper.fresh as u32 * record_bits::DAMPER_FRESH)
            | (st.road.fallback as u32 * record_bits::ROAD_FALLBACK)
            | (st.damper.fallback as u32 * record_bits::DAMPER_FALLBACK)
            | (st.tuned as u32 * record_bits::TUNED);
        rec.woke_ns = st.woke_ns;
        rec.wakeup_latency_ns = st.wakeup_latency_ns;
        rec.road_round_trip_ns = st.road_round_trip_ns;
        rec.damper_round_trip_ns = st.damper_round_trip_ns;
        rec.overruns = overruns;
        rec.compute_ns = compute_ns;
        rec
    });
}

/// Fills a wire sample from the plant's sample.
#[inline]
pub fn to_wire(
    s: &Sample,
    dt_ns: u64,
    flags: u32,
    (road_seq, damper_seq): (u64, u64),
    overruns: u64,
    now: u64,
) -> SensorSample {
    let x = &s.state;
    SensorSample {
        version: PROTOCOL_VERSION,
        flags,
        step: s.step,
        sim_time_ns: s.t_ns,
        publish_time_ns: now,
        dt_ns,
        z_m: x.z_m,
        beta_rad: x.beta_rad,
        phi_rad: x.phi_rad,
        z_dot_m_s: x.z_dot_m_s,
        beta_dot_rad_s: x.beta_dot_rad_s,
        phi_dot_rad_s: x.phi_dot_rad_s,
        delta_m: x.delta_m,
        z_ddot_m_s2: s.outputs.z_ddot_m_s2,
        fz_n: s.outputs.fz_n,
        fx_n: s.outputs.fx_n,
        u_m: s.inputs.u_m,
        u_dot_m_s: s.inputs.u_dot_m_s,
        t_a_nm: s.inputs.t_a_nm,
        road_seq,
        damper_seq,
        overruns,
        ..Default::default()
    }
}

pub fn contact_flags(s: &Sample) -> u32 {
    let mut f = 0;
    if s.outputs.contact {
        f |= sensor_flags::CONTACT;
    }
    if s.outputs.slip {
        f |= sensor_flags::SLIP;
    }
    f
}
