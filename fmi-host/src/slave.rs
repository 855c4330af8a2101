//! One co-simulation instance of an opened FMU: instantiate, initialize,
//! set and get reals, step, terminate; freed on drop. Every call is marked
//! for the watchdog and the crash report, and every status worse than
//! Warning becomes an error carrying the FMU's last logged message.

use std::ffi::{c_int, c_void, CString};
use std::fmt;

use crate::description::FmiVersion;
use crate::open::{Api, Fmu};
use crate::watch::InCall;
use crate::{fmi2, fmi3, log};

/// An FMI status (`fmi2Status` / `fmi3Status`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Status {
    /// `OK`.
    Ok,
    /// `Warning`: done, with something logged.
    Warning,
    /// `Discard`: not done (e.g. a step refused).
    Discard,
    /// `Error`: this instance is unusable.
    Error,
    /// `Fatal`: every instance of the FMU is unusable.
    Fatal,
    /// `Pending` (FMI 2 asynchronous steps, never asked for here).
    Pending,
    /// A value outside the standard's.
    Other(c_int),
}

impl Status {
    fn of(code: c_int) -> Status {
        match code {
            0 => Status::Ok,
            1 => Status::Warning,
            2 => Status::Discard,
            3 => Status::Error,
            4 => Status::Fatal,
            5 => Status::Pending,
            c => Status::Other(c),
        }
    }
}

/// A call that returned a status worse than Warning.
#[derive(Debug, Clone, PartialEq)]
pub struct Failure {
    /// The function, e.g. `fmi2DoStep`.
    pub function: &'static str,
    /// Its status.
    pub status: Status,
    /// What the FMU logged last before returning, if anything.
    pub last_message: Option<String>,
}

impl fmt::Display for Failure {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let prefix = self.function.get(..4).unwrap_or("fmi");
        match self.status {
            Status::Other(c) => write!(f, "{} returned status {c}", self.function)?,
            s => write!(f, "{} returned {prefix}{s:?}", self.function)?,
        }
        match &self.last_message {
            Some(m) => write!(f, "; the FMU's last message: {m}"),
            None => f.write_str("; the FMU logged nothing"),
        }
    }
}

/// Why an instance could not be made.
#[derive(Debug, thiserror::Error)]
pub enum InstantiateError {
    /// A name, token or path holds a NUL byte.
    #[error("InstantiateError::Nul: the {0} holds a NUL byte")]
    Nul(&'static str),
    /// The FMU returned no instance.
    #[error("InstantiateError::Refused: {function} returned no instance; the FMU's last message: {}", last_message.as_deref().unwrap_or("none"))]
    Refused {
        /// The function.
        function: &'static str,
        /// What the FMU logged last.
        last_message: Option<String>,
    },
}

/// Why a call on a live instance failed (initialization, set, get, terminate).
#[derive(Debug, thiserror::Error)]
pub enum CallError {
    /// The FMU returned Discard, Error or Fatal.
    #[error("CallError::Failed: {0}")]
    Failed(Failure),
    /// An earlier call failed: the instance takes no more calls.
    #[error("CallError::Unusable: no {function}: the instance failed earlier ({earlier})")]
    Unusable {
        /// The call refused.
        function: &'static str,
        /// The failure that made it unusable.
        earlier: Failure,
    },
    /// Values and references of different lengths.
    #[error("CallError::Lengths: {function} of {refs} references with {values} values")]
    Lengths {
        /// The call refused.
        function: &'static str,
        /// References given.
        refs: usize,
        /// Values given.
        values: usize,
    },
}

/// Why a communication step failed.
#[derive(Debug, thiserror::Error)]
pub enum StepError {
    /// The FMU returned Discard, Error or Fatal.
    #[error("StepError::Failed: {0}")]
    Failed(Failure),
    /// The FMU asked the master to end the simulation (FMI 3 `terminateSimulation`).
    #[error("StepError::TerminateRequested: {function} asked to end the simulation at t = {time_s} s; the FMU's last message: {}", last_message.as_deref().unwrap_or("none"))]
    TerminateRequested {
        /// The function.
        function: &'static str,
        /// The time it reached \[s\].
        time_s: f64,
        /// What the FMU logged last.
        last_message: Option<String>,
    },
    /// An earlier call failed: the instance takes no more calls.
    #[error("StepError::Unusable: no {function}: the instance failed earlier ({earlier})")]
    Unusable {
        /// The call refused.
        function: &'static str,
        /// The failure that made it unusable.
        earlier: Failure,
    },
}

/// A live co-simulation instance.
pub struct Slave {
    instance: *mut c_void,
    /// The first failure; the instance takes no call after it.
    failed: Option<Failure>,
    terminated: bool,
    /// FMI 2's callbacks, which the FMU may point to until freed.
    _callbacks: Option<Box<fmi2::Callbacks>>,
    /// Last: its library outlives the instance.
    fmu: Fmu,
}

impl fmt::Debug for Slave {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Slave")
            .field("fmu", &self.fmu)
            .field("failed", &self.failed)
            .finish()
    }
}

fn resource_location(fmu: &Fmu) -> String {
    let dir = fmu.dir.path().join("resources");
    match fmu.description.version {
        // FMI 2: a URI (FMPy's form: no trailing slash).
        FmiVersion::V2 => format!("file://{}", percent_encode(&dir.to_string_lossy())),
        // FMI 3: a path with a trailing separator.
        FmiVersion::V3 => format!("{}/", dir.display()),
    }
}

/// RFC 3986 path encoding: unreserved characters and `/` stay.
fn percent_encode(path: &str) -> String {
    let mut out = String::with_capacity(path.len());
    for b in path.bytes() {
        if b.is_ascii_alphanumeric() || b"-._~/".contains(&b) {
            out.push(char::from(b));
        } else {
            out.push_str(&format!("%{b:02X}"));
        }
    }
    out
}

impl Slave {
    /// Instantiates the FMU for co-simulation under `name`; `logging` is the
    /// FMU's own `loggingOn` (its debug log).
    pub fn instantiate(fmu: Fmu, name: &str, logging: bool) -> Result<Slave, InstantiateError> {
        let c_name = CString::new(name).map_err(|_| InstantiateError::Nul("instance name"))?;
        let token = CString::new(fmu.description.token.as_str())
            .map_err(|_| InstantiateError::Nul("guid / instantiationToken"))?;
        let resources = CString::new(resource_location(&fmu))
            .map_err(|_| InstantiateError::Nul("resource location"))?;
        log::clear();
        let (instance, callbacks, function) = match &fmu.api {
            Api::V2(api) => {
                let callbacks = fmi2::Callbacks::new();
                let _in = InCall::enter(&fmi2::names::INSTANTIATE);
                // SAFETY: NUL-terminated strings; the callbacks are boxed
                // and kept in the slave until the instance is freed.
                let i =
                    unsafe { api.instantiate(&c_name, &token, &resources, &callbacks, logging) };
                (i, Some(callbacks), fmi2::names::INSTANTIATE)
            }
            Api::V3(api) => {
                let _in = InCall::enter(&fmi3::names::INSTANTIATE);
                // SAFETY: NUL-terminated strings.
                let i = unsafe { api.instantiate(&c_name, &token, &resources, logging) };
                (i, None, fmi3::names::INSTANTIATE)
            }
        };
        if instance.is_null() {
            return Err(InstantiateError::Refused {
                function,
                last_message: log::last_message(),
            });
        }
        Ok(Slave {
            instance,
            failed: None,
            terminated: false,
            _callbacks: callbacks,
            fmu,
        })
    }

    /// The FMU it runs.
    pub fn fmu(&self) -> &Fmu {
        &self.fmu
    }

    /// The status as a result; a failure is remembered.
    fn check(&mut self, function: &'static str, code: c_int) -> Result<(), Failure> {
        match Status::of(code) {
            Status::Ok | Status::Warning => Ok(()),
            status => {
                let f = Failure {
                    function,
                    status,
                    last_message: log::last_message(),
                };
                self.failed.get_or_insert_with(|| f.clone());
                Err(f)
            }
        }
    }

    fn usable(&self, function: &'static str) -> Result<(), CallError> {
        match &self.failed {
            Some(earlier) => Err(CallError::Unusable {
                function,
                earlier: earlier.clone(),
            }),
            None => Ok(()),
        }
    }

    /// `fmi2SetupExperiment` + `fmi2EnterInitializationMode`, or
    /// `fmi3EnterInitializationMode`: no tolerance, no stop time.
    pub fn enter_initialization(&mut self, start_time_s: f64) -> Result<(), CallError> {
        let (code, function) = match &self.fmu.api {
            Api::V2(api) => {
                self.usable(fmi2::names::ENTER_INIT)?;
                let _in = InCall::enter(&fmi2::names::ENTER_INIT);
                // SAFETY: a live instance of this library.
                let (code, function) =
                    unsafe { api.enter_initialization(self.instance, start_time_s) };
                (code, *function)
            }
            Api::V3(api) => {
                self.usable(fmi3::names::ENTER_INIT)?;
                let _in = InCall::enter(&fmi3::names::ENTER_INIT);
                // SAFETY: a live instance of this library.
                let code = unsafe { api.enter_initialization(self.instance, start_time_s) };
                (code, fmi3::names::ENTER_INIT)
            }
        };
        self.check(function, code).map_err(CallError::Failed)
    }

    /// `ExitInitializationMode`: stepping may start.
    pub fn exit_initialization(&mut self) -> Result<(), CallError> {
        let (function, name) = self.names(&fmi2::names::EXIT_INIT, &fmi3::names::EXIT_INIT);
        self.usable(function)?;
        let _in = InCall::enter(name);
        // SAFETY: a live instance of this library.
        let code = unsafe {
            match &self.fmu.api {
                Api::V2(api) => api.exit_initialization(self.instance),
                Api::V3(api) => api.exit_initialization(self.instance),
            }
        };
        self.check(function, code).map_err(CallError::Failed)
    }

    fn names(
        &self,
        v2: &'static &'static str,
        v3: &'static &'static str,
    ) -> (&'static str, &'static &'static str) {
        match self.fmu.api {
            Api::V2(_) => (*v2, v2),
            Api::V3(_) => (*v3, v3),
        }
    }

    /// Sets real (`Float64`) variables by value reference.
    pub fn set_reals(&mut self, refs: &[u32], values: &[f64]) -> Result<(), CallError> {
        let (function, name) = self.names(&fmi2::names::SET_REAL, &fmi3::names::SET_REAL);
        self.usable(function)?;
        if refs.len() != values.len() {
            return Err(CallError::Lengths {
                function,
                refs: refs.len(),
                values: values.len(),
            });
        }
        let _in = InCall::enter(name);
        // SAFETY: a live instance; the slices are of equal length.
        let code = unsafe {
            match &self.fmu.api {
                Api::V2(api) => api.set_reals(self.instance, refs, values),
                Api::V3(api) => api.set_reals(self.instance, refs, values),
            }
        };
        self.check(function, code).map_err(CallError::Failed)
    }

    /// Reads real (`Float64`) variables by value reference into `values`.
    pub fn get_reals(&mut self, refs: &[u32], values: &mut [f64]) -> Result<(), CallError> {
        let (function, name) = self.names(&fmi2::names::GET_REAL, &fmi3::names::GET_REAL);
        self.usable(function)?;
        if refs.len() != values.len() {
            return Err(CallError::Lengths {
                function,
                refs: refs.len(),
                values: values.len(),
            });
        }
        let _in = InCall::enter(name);
        // SAFETY: a live instance; the slices are of equal length.
        let code = unsafe {
            match &self.fmu.api {
                Api::V2(api) => api.get_reals(self.instance, refs, values),
                Api::V3(api) => api.get_reals(self.instance, refs, values),
            }
        };
        self.check(function, code).map_err(CallError::Failed)
    }

    /// One communication step from `t_s` over `h_s` \[s\].
    pub fn do_step(&mut self, t_s: f64, h_s: f64) -> Result<(), StepError> {
        let (function, name) = self.names(&fmi2::names::DO_STEP, &fmi3::names::DO_STEP);
        if let Some(earlier) = &self.failed {
            return Err(StepError::Unusable {
                function,
                earlier: earlier.clone(),
            });
        }
        let _in = InCall::enter(name);
        // SAFETY: a live instance of this library.
        let (code, outcome) = unsafe {
            match &self.fmu.api {
                Api::V2(api) => (api.do_step(self.instance, t_s, h_s), None),
                Api::V3(api) => {
                    let (code, o) = api.do_step(self.instance, t_s, h_s);
                    (code, Some(o))
                }
            }
        };
        self.check(function, code).map_err(StepError::Failed)?;
        match outcome {
            Some(o) if o.terminate => Err(StepError::TerminateRequested {
                function,
                time_s: o.last_successful_time_s,
                last_message: log::last_message(),
            }),
            _ => Ok(()),
        }
    }

    /// `Terminate`: the simulation is over (the instance is freed on drop).
    pub fn terminate(&mut self) -> Result<(), CallError> {
        let (function, name) = self.names(&fmi2::names::TERMINATE, &fmi3::names::TERMINATE);
        self.usable(function)?;
        if self.terminated {
            return Ok(());
        }
        let _in = InCall::enter(name);
        // SAFETY: a live instance of this library.
        let code = unsafe {
            match &self.fmu.api {
                Api::V2(api) => api.terminate(self.instance),
                Api::V3(api) => api.terminate(self.instance),
            }
        };
        self.terminated = true;
        self.check(function, code).map_err(CallError::Failed)
    }
}

impl Drop for Slave {
    fn drop(&mut self) {
        // After Fatal the standard allows no call at all, FreeInstance included.
        if matches!(&self.failed, Some(f) if f.status == Status::Fatal) {
            return;
        }
        let (_, name) = self.names(&fmi2::names::FREE, &fmi3::names::FREE);
        let _in = InCall::enter(name);
        // SAFETY: a live instance, freed once; the library is still loaded.
        unsafe {
            match &self.fmu.api {
                Api::V2(api) => api.free(self.instance),
                Api::V3(api) => api.free(self.instance),
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_failure_names_the_function_its_status_and_the_message() {
        let f = Failure {
            function: "fmi2DoStep",
            status: Status::Discard,
            last_message: Some("step refused at t = 1".into()),
        };
        assert_eq!(
            f.to_string(),
            "fmi2DoStep returned fmi2Discard; the FMU's last message: step refused at t = 1"
        );
        let e = StepError::Failed(Failure {
            function: "fmi3DoStep",
            status: Status::Other(9),
            last_message: None,
        });
        assert_eq!(
            e.to_string(),
            "StepError::Failed: fmi3DoStep returned status 9; the FMU logged nothing"
        );
    }

    #[test]
    fn resource_uris_are_percent_encoded() {
        assert_eq!(
            percent_encode("/tmp/a b/résources"),
            "/tmp/a%20b/r%C3%A9sources"
        );
    }
}
