//! One FMU instance behind either ABI: the FMI state machine, the checks
//! of every value against the variable table, the logger, and the saved
//! states. The FMI functions of `fmi2.rs` and `fmi3.rs` only translate
//! their arguments and call these methods.

use std::collections::HashMap;
use std::ffi::{c_char, c_void, CString};
use std::path::Path;

use qrm_fmi::variable::{Causality, Kind};
use qrm_fmi::{apply_start_values, CoSimModel, Loaded, ModelError, Variable};

/// The status codes, the same numbers in FMI 2 and FMI 3.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
#[repr(i32)]
pub enum Status {
    /// Done.
    Ok = 0,
    /// Done, with a warning logged.
    Warning = 1,
    /// Not done; the instance stays usable.
    Discard = 2,
    /// Not done; see the log.
    Error = 3,
    /// The instance can no longer be used.
    Fatal = 4,
}

/// Where an instance is in the FMI state machine.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Phase {
    /// After instantiate or reset: parameters may be set.
    Instantiated,
    /// Between enter and exit initialization mode.
    Initialization,
    /// Initialized: doStep advances it.
    Stepping,
    /// After terminate: only reset or free.
    Terminated,
    /// The model went out of its validity (a non-finite state) or panicked:
    /// only reset, a saved state, or free.
    Failed,
}

/// The tool's logger, in its version's calling convention.
pub type Fmi2Logger =
    unsafe extern "C" fn(*mut c_void, *const c_char, i32, *const c_char, *const c_char, ...);

/// FMI 3's logger.
pub type Fmi3Logger = unsafe extern "C" fn(*mut c_void, i32, *const c_char, *const c_char);

/// The logger and its environment pointer.
#[derive(Debug, Clone, Copy)]
pub enum Logger {
    /// FMI 2 (variadic, printf-style: called with "%s").
    Fmi2(Option<Fmi2Logger>, *mut c_void),
    /// FMI 3.
    Fmi3(Option<Fmi3Logger>, *mut c_void),
}

fn c_string(text: &str) -> CString {
    CString::new(text.replace('\0', " ")).unwrap_or_default()
}

/// An FMU instance.
pub struct Instance {
    name: String,
    loaded: Loaded,
    model: Box<dyn CoSimModel>,
    index: HashMap<u32, usize>,
    phase: Phase,
    start_time_s: f64,
    logger: Logger,
    logging_on: bool,
    /// The time the last doStep reached, or started from when it failed.
    pub last_successful_time_s: f64,
    /// The last doStep's status (FMI 2's `fmi2GetStatus`).
    pub last_step_status: Status,
}

/// The description this library writes of the model, against the copy the
/// export left in the resources and, where the tool unpacked it beside them,
/// the FMU's own modelDescription.xml: an FMU exported by another build, or
/// whose XML was edited, is refused rather than run as another model.
fn check_description(
    loaded: &Loaded,
    version: qrm_fmi::FmiVersion,
    resources: &Path,
) -> Result<(), String> {
    let ours = loaded.description.to_xml(version);
    let copy = resources.join(qrm_fmi::manifest::DESCRIPTION_COPY);
    let written = std::fs::read_to_string(&copy).map_err(|e| format!("{}: {e}", copy.display()))?;
    if written != ours {
        return Err(format!(
            "this library (qrm-hil {}, FMI {}) describes the model otherwise than the FMU's export did: the FMU was exported by another build or for the other FMI version; export it again",
            env!("CARGO_PKG_VERSION"),
            version.number()
        ));
    }
    let beside = resources
        .components()
        .as_path()
        .parent()
        .map(|d| d.join("modelDescription.xml"));
    if let Some(Ok(tools)) = beside.map(std::fs::read_to_string) {
        if tools != ours {
            return Err(
                "the modelDescription.xml beside the resources folder is not the one exported with them (edited?): the library would run another model than it says"
                    .into(),
            );
        }
    }
    Ok(())
}

/// A saved FMU state (`fmi2FMUstate`, `fmi3FMUState`).
pub struct SavedState(pub Vec<u8>);

impl Instance {
    /// A new instance of the FMU whose resources are in `resources`, after
    /// checking the tool's token against the folder's.
    pub fn new(
        name: &str,
        token: &str,
        resources: &Path,
        logger: Logger,
        logging_on: bool,
    ) -> Result<Instance, String> {
        let version = match logger {
            Logger::Fmi2(..) => qrm_fmi::FmiVersion::Fmi2,
            Logger::Fmi3(..) => qrm_fmi::FmiVersion::Fmi3,
        };
        let loaded = Loaded::open(resources).map_err(|e| e.to_string())?;
        if loaded.description.token != token {
            return Err(format!(
                "the token {token} is not this FMU's ({}): the modelDescription.xml and the resources folder {} are of different exports",
                loaded.description.token,
                resources.display()
            ));
        }
        check_description(&loaded, version, resources)?;
        let model = loaded.instantiate();
        let index = model
            .variables()
            .iter()
            .enumerate()
            .map(|(i, v)| (v.vr, i))
            .collect();
        Ok(Instance {
            name: name.to_string(),
            loaded,
            model,
            index,
            phase: Phase::Instantiated,
            start_time_s: 0.0,
            logger,
            logging_on,
            last_successful_time_s: 0.0,
            last_step_status: Status::Ok,
        })
    }

    /// Logs through the tool's logger. Warnings, refusals and failures are
    /// always logged; the rest only with logging on.
    pub fn log(&self, status: Status, message: &str) {
        let category = if status >= Status::Warning {
            "logStatusError"
        } else {
            "logEvents"
        };
        if status == Status::Ok && !self.logging_on {
            return;
        }
        let (name, category, message) =
            (c_string(&self.name), c_string(category), c_string(message));
        // SAFETY: the tool gave these callbacks for this instance's life;
        // every string is NUL-terminated and outlives the call.
        unsafe {
            match self.logger {
                Logger::Fmi2(Some(f), env) => f(
                    env,
                    name.as_ptr(),
                    status as i32,
                    category.as_ptr(),
                    c"%s".as_ptr(),
                    message.as_ptr(),
                ),
                Logger::Fmi3(Some(f), env) => {
                    f(env, status as i32, category.as_ptr(), message.as_ptr())
                }
                _ => {}
            }
        }
    }

    /// Logs why `function` refused and returns `status`.
    pub fn refuse(&self, function: &str, status: Status, why: &str) -> Status {
        self.log(status, &format!("{function}: {why}"));
        status
    }

    /// Refuses a null value-reference array with a count > 0.
    pub fn refuse_null(&self) -> Status {
        self.refuse(
            "a getter or setter",
            Status::Error,
            "a null array with a count > 0",
        )
    }

    /// Turns logging on or off.
    pub fn set_logging(&mut self, on: bool) {
        self.logging_on = on;
    }

    /// The start time setupExperiment gave (FMI 2) \[s\].
    pub fn start_time(&self) -> f64 {
        self.start_time_s
    }

    /// The phase.
    pub fn phase(&self) -> Phase {
        self.phase
    }

    /// After a panic: the instance is no longer trusted.
    pub fn mark_failed(&mut self) {
        self.phase = Phase::Failed;
    }

    fn variable(&self, vr: u32) -> Option<&Variable> {
        self.index.get(&vr).map(|&i| &self.model.variables()[i])
    }

    fn unknown(&self, vr: u32) -> String {
        format!(
            "valueReference {vr} is no variable of this FMU (see its modelDescription.xml: {} variables, {})",
            self.model.variables().len(),
            self.model
                .variables()
                .iter()
                .map(|v| format!("{}={}", v.vr, v.name))
                .collect::<Vec<_>>()
                .join(", ")
        )
    }

    /// Whether `v` may be set now, and why not.
    fn settable(&self, v: &Variable) -> Result<(), String> {
        let open = matches!(self.phase, Phase::Instantiated | Phase::Initialization);
        match v.causality {
            Causality::Parameter if open => Ok(()),
            Causality::Parameter => Err(format!(
                "{} is a fixed parameter: it can be set only before exitInitializationMode (or after a reset)",
                v.name
            )),
            Causality::Input if !matches!(self.phase, Phase::Terminated | Phase::Failed) => Ok(()),
            Causality::Input => Err(format!("{} cannot be set: the instance is {:?}", v.name, self.phase)),
            Causality::Output => Err(format!("{} is an output: it cannot be set", v.name)),
            Causality::Independent => Err(format!(
                "{} is the independent variable (the FMU's time): it cannot be set",
                v.name
            )),
        }
    }

    /// Checks each value first: one refused value sets none of them.
    fn check_all<T: Copy>(
        &self,
        vrs: &[u32],
        values: &[T],
        check: impl Fn(&Variable, T) -> Result<(), String>,
    ) -> Result<(), String> {
        if vrs.len() != values.len() {
            return Err(format!(
                "{} value references but {} values",
                vrs.len(),
                values.len()
            ));
        }
        for (&vr, &value) in vrs.iter().zip(values) {
            let v = self.variable(vr).ok_or_else(|| self.unknown(vr))?;
            self.settable(v)?;
            check(v, value)?;
        }
        Ok(())
    }

    /// Sets real variables.
    pub fn set_reals(&mut self, function: &str, vrs: &[u32], values: &[f64]) -> Status {
        if let Err(why) = self.check_all(vrs, values, |v, x| v.check_real(x)) {
            return self.refuse(function, Status::Error, &why);
        }
        for (&vr, &x) in vrs.iter().zip(values) {
            self.model.set_real(vr, x);
        }
        Status::Ok
    }

    /// Sets integer variables.
    pub fn set_integers(&mut self, function: &str, vrs: &[u32], values: &[i32]) -> Status {
        if let Err(why) = self.check_all(vrs, values, |v, x| v.check_integer(x)) {
            return self.refuse(function, Status::Error, &why);
        }
        for (&vr, &x) in vrs.iter().zip(values) {
            self.model.set_integer(vr, x);
        }
        Status::Ok
    }

    /// Refuses to set variables of a type this FMU has none of.
    pub fn set_other(&self, function: &str, vrs: &[u32]) -> Status {
        self.wrong_type(function, vrs)
    }

    /// Gets values of one kind, each variable checked to be of it.
    fn get_kind<T: Copy + Default>(
        &mut self,
        function: &str,
        vrs: &[u32],
        out: &mut [T],
        is_kind: fn(&Kind) -> bool,
        read: fn(&mut dyn CoSimModel, u32) -> T,
    ) -> Status {
        if vrs.len() != out.len() {
            let why = format!(
                "{} value references but room for {} values",
                vrs.len(),
                out.len()
            );
            return self.refuse(function, Status::Error, &why);
        }
        let mut outputs = false;
        for &vr in vrs {
            let Some(v) = self.variable(vr) else {
                return self.refuse(function, Status::Error, &self.unknown(vr));
            };
            if !is_kind(&v.kind) {
                let why = self.type_of(vr);
                return self.refuse(function, Status::Error, &why);
            }
            outputs |= v.causality == Causality::Output;
        }
        if outputs && matches!(self.phase, Phase::Instantiated | Phase::Initialization) {
            if let Err(e) = self.model.outputs_ready() {
                let why = format!("the initial outputs cannot be made from these parameters: {e}");
                return self.refuse(function, Status::Error, &why);
            }
        }
        for (&vr, slot) in vrs.iter().zip(out.iter_mut()) {
            *slot = read(self.model.as_mut(), vr);
        }
        Status::Ok
    }

    /// Reads real variables.
    pub fn get_reals(&mut self, function: &str, vrs: &[u32], out: &mut [f64]) -> Status {
        self.get_kind(
            function,
            vrs,
            out,
            |k| matches!(k, Kind::Real { .. }),
            |m, vr| m.get_real(vr),
        )
    }

    /// Reads integer variables.
    pub fn get_integers(&mut self, function: &str, vrs: &[u32], out: &mut [i32]) -> Status {
        self.get_kind(
            function,
            vrs,
            out,
            |k| matches!(k, Kind::Integer { .. }),
            |m, vr| m.get_integer(vr),
        )
    }

    /// Reads boolean variables.
    pub fn get_booleans(&mut self, function: &str, vrs: &[u32], out: &mut [bool]) -> Status {
        self.get_kind(
            function,
            vrs,
            out,
            |k| matches!(k, Kind::Boolean),
            |m, vr| m.get_boolean(vr),
        )
    }

    fn type_of(&self, vr: u32) -> String {
        match self.variable(vr) {
            Some(v) => {
                let (two, three) = v.kind.type_names();
                format!(
                    "{} (valueReference {vr}) is of type {two} in FMI 2, {three} in FMI 3",
                    v.name
                )
            }
            None => self.unknown(vr),
        }
    }

    /// A getter or setter of a type this FMU has no variable of.
    pub fn wrong_type(&self, function: &str, vrs: &[u32]) -> Status {
        match vrs.first() {
            None => Status::Ok,
            Some(&vr) => self.refuse(function, Status::Error, &self.type_of(vr)),
        }
    }

    /// Sets boolean variables (none of this FMU's are inputs or parameters).
    pub fn set_booleans(&self, function: &str, vrs: &[u32]) -> Status {
        match vrs.first() {
            None => Status::Ok,
            Some(&vr) => {
                let why = match self.variable(vr) {
                    Some(v) => self.settable(v).err().unwrap_or_else(|| self.type_of(vr)),
                    None => self.unknown(vr),
                };
                self.refuse(function, Status::Error, &why)
            }
        }
    }

    fn in_phase(&self, function: &str, allowed: &[Phase]) -> Result<(), Status> {
        if allowed.contains(&self.phase) {
            return Ok(());
        }
        let why = format!(
            "not allowed while the instance is {:?} (allowed in: {:?})",
            self.phase, allowed
        );
        Err(self.refuse(function, Status::Error, &why))
    }

    /// Enters initialization mode at `start_time_s`.
    pub fn enter_initialization(&mut self, function: &str, start_time_s: f64) -> Status {
        if let Err(s) = self.in_phase(function, &[Phase::Instantiated]) {
            return s;
        }
        if !start_time_s.is_finite() {
            let why = format!("startTime = {start_time_s} refused: it must be finite");
            return self.refuse(function, Status::Error, &why);
        }
        self.start_time_s = start_time_s;
        self.phase = Phase::Initialization;
        Status::Ok
    }

    /// Sets the start time before initialization (FMI 2's setupExperiment).
    pub fn setup_experiment(&mut self, function: &str, start_time_s: f64) -> Status {
        if let Err(s) = self.in_phase(function, &[Phase::Instantiated]) {
            return s;
        }
        if !start_time_s.is_finite() {
            let why = format!("startTime = {start_time_s} refused: it must be finite");
            return self.refuse(function, Status::Error, &why);
        }
        self.start_time_s = start_time_s;
        Status::Ok
    }

    /// Ends initialization: the model is built from its parameters.
    pub fn exit_initialization(&mut self, function: &str) -> Status {
        if let Err(s) = self.in_phase(function, &[Phase::Initialization]) {
            return s;
        }
        match self.model.initialize(self.start_time_s) {
            Ok(()) => {
                self.phase = Phase::Stepping;
                self.last_successful_time_s = self.start_time_s;
                self.log(
                    Status::Ok,
                    &format!("{function}: initialized at t = {} s", self.start_time_s),
                );
                Status::Ok
            }
            Err(e) => self.refuse(
                function,
                Status::Error,
                &format!("{e}; the parameters can be changed and initialization left again"),
            ),
        }
    }

    /// One communication step from `t_s` over `h_s`.
    pub fn do_step(&mut self, function: &str, t_s: f64, h_s: f64) -> Status {
        if let Err(s) = self.in_phase(function, &[Phase::Stepping]) {
            return s;
        }
        let now = self.model.time_s();
        let tolerance = 1e-9 * now.abs().max(1.0);
        if !(t_s.is_finite() && (t_s - now).abs() <= tolerance) {
            let why = format!(
                "currentCommunicationPoint = {t_s} s refused: the FMU is at t = {now} s (set a saved state to go back)"
            );
            return self.refuse(function, Status::Error, &why);
        }
        if !(h_s.is_finite() && h_s > 0.0) {
            let why = format!("communicationStepSize = {h_s} s refused: it must be finite and > 0");
            return self.refuse(function, Status::Error, &why);
        }
        if let Some(note) = self.model.before_step() {
            self.log(Status::Warning, &format!("{function}: {note}"));
        }
        let status = match self.model.do_step(h_s) {
            Ok(()) => {
                self.last_successful_time_s = self.model.time_s();
                Status::Ok
            }
            Err(e) => {
                self.last_successful_time_s = now;
                let status = match e {
                    ModelError::Discard(_) => Status::Discard,
                    ModelError::Diverged(_) => {
                        self.phase = Phase::Failed;
                        Status::Error
                    }
                    _ => Status::Error,
                };
                let hint = if self.phase == Phase::Failed {
                    "; the instance can only be reset, set to a saved state, or freed"
                } else {
                    "; the instance is unchanged"
                };
                self.refuse(function, status, &format!("{e}{hint}"))
            }
        };
        self.last_step_status = status;
        status
    }

    /// Terminates the run.
    pub fn terminate(&mut self, function: &str) -> Status {
        if let Err(s) = self.in_phase(
            function,
            &[Phase::Stepping, Phase::Initialization, Phase::Failed],
        ) {
            return s;
        }
        self.phase = Phase::Terminated;
        Status::Ok
    }

    /// Back to the instantiated state, every start value again.
    pub fn reset(&mut self) -> Status {
        self.model.reset();
        apply_start_values(self.model.as_mut(), &self.loaded.description.variables);
        self.phase = Phase::Instantiated;
        self.start_time_s = 0.0;
        self.last_successful_time_s = 0.0;
        self.last_step_status = Status::Ok;
        self.log(Status::Ok, "reset: back to the start values");
        Status::Ok
    }

    /// The whole state, saved.
    pub fn save(&self) -> SavedState {
        SavedState(self.model.save())
    }

    /// Sets a saved state back; a failed instance runs again from it.
    pub fn restore(&mut self, function: &str, saved: &[u8]) -> Status {
        if let Err(s) = self.in_phase(
            function,
            &[
                Phase::Instantiated,
                Phase::Initialization,
                Phase::Stepping,
                Phase::Failed,
            ],
        ) {
            return s;
        }
        match self.model.restore(saved) {
            Ok(()) => {
                if self.phase == Phase::Failed {
                    self.phase = Phase::Stepping;
                }
                self.last_successful_time_s = self.model.time_s();
                Status::Ok
            }
            Err(e) => self.refuse(function, Status::Error, &e.to_string()),
        }
    }
}
