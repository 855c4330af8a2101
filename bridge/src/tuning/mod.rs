//! Live tuning (docs/design.md, "Live tuning"): what can change while the
//! plant runs, the rules a change must pass (the config files' own ranges,
//! the integrator's stability at the run's dt, limits tighter only), and
//! the schedule of changes a scenario, a request or a recorded run brings.
//!
//! A change is checked against [`Settings`], a copy of everything tunable;
//! the step loop applies an accepted one at a step boundary by writing the
//! changed copy back, so that there is one mapping from a name to a field.

mod refusal;
mod schedule;
mod settings;
mod table;

pub use refusal::{with_unit, Refusal};
pub use schedule::{
    check_change, check_closed_loop, check_stability, Change, ChangeSource, Schedule, ScheduleError,
};
pub use settings::{no_negative_zero, Settings};
pub use table::{lookup, Knob, Tunable, TUNABLES};
