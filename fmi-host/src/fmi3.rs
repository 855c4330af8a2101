//! FMI 3.0 co-simulation: the functions a master calls, resolved from the
//! FMU's library, and the calls themselves with the standard's C types
//! (`fmi3Functions.h`, `fmi3FunctionTypes.h`).

use std::ffi::{c_char, c_int, c_void, CStr};

use libloading::Library;

use crate::log;
use crate::open::OpenError;

type Instance = *mut c_void;
type Status = c_int;
type LogMessage = unsafe extern "C" fn(*mut c_void, Status, *const c_char, *const c_char);
type IntermediateUpdate =
    unsafe extern "C" fn(*mut c_void, f64, bool, bool, bool, bool, *mut bool, *mut f64);

type InstantiateCoSimulation = unsafe extern "C" fn(
    *const c_char,
    *const c_char,
    *const c_char,
    bool,
    bool,
    bool,
    bool,
    *const u32,
    usize,
    *mut c_void,
    Option<LogMessage>,
    Option<IntermediateUpdate>,
) -> Instance;
type EnterInitializationMode = unsafe extern "C" fn(Instance, bool, f64, f64, bool, f64) -> Status;
type OfInstance = unsafe extern "C" fn(Instance) -> Status;
type SetFloat64 = unsafe extern "C" fn(Instance, *const u32, usize, *const f64, usize) -> Status;
type GetFloat64 = unsafe extern "C" fn(Instance, *const u32, usize, *mut f64, usize) -> Status;
type DoStep = unsafe extern "C" fn(
    Instance,
    f64,
    f64,
    bool,
    *mut bool,
    *mut bool,
    *mut bool,
    *mut f64,
) -> Status;
type FreeInstance = unsafe extern "C" fn(Instance);
type GetVersion = unsafe extern "C" fn() -> *const c_char;

/// The functions a co-simulation master needs, from one library.
pub(crate) struct Api {
    get_version: GetVersion,
    instantiate: InstantiateCoSimulation,
    enter_initialization_mode: EnterInitializationMode,
    exit_initialization_mode: OfInstance,
    set_float64: SetFloat64,
    get_float64: GetFloat64,
    do_step: DoStep,
    terminate: OfInstance,
    free_instance: FreeInstance,
}

/// The names of the calls, for the watchdog and the errors.
pub(crate) mod names {
    pub static INSTANTIATE: &str = "fmi3InstantiateCoSimulation";
    pub static ENTER_INIT: &str = "fmi3EnterInitializationMode";
    pub static EXIT_INIT: &str = "fmi3ExitInitializationMode";
    pub static SET_REAL: &str = "fmi3SetFloat64";
    pub static GET_REAL: &str = "fmi3GetFloat64";
    pub static DO_STEP: &str = "fmi3DoStep";
    pub static TERMINATE: &str = "fmi3Terminate";
    pub static FREE: &str = "fmi3FreeInstance";
}

fn symbol<T: Copy>(lib: &Library, name: &str) -> Result<T, OpenError> {
    let mut cname = name.as_bytes().to_vec();
    cname.push(0);
    // SAFETY: the type is the standard's signature of `name`.
    unsafe { lib.get::<T>(&cname) }
        .map(|s| *s)
        .map_err(|_| OpenError::MissingSymbol(name.to_string()))
}

/// What `fmi3DoStep` says besides its status.
#[derive(Debug, Default, Clone, Copy)]
pub(crate) struct StepOutcome {
    /// The FMU asks the master to stop the simulation.
    pub(crate) terminate: bool,
    /// The time the FMU reached \[s\].
    pub(crate) last_successful_time_s: f64,
}

impl Api {
    pub(crate) fn resolve(lib: &Library) -> Result<Api, OpenError> {
        Ok(Api {
            get_version: symbol(lib, "fmi3GetVersion")?,
            instantiate: symbol(lib, names::INSTANTIATE)?,
            enter_initialization_mode: symbol(lib, names::ENTER_INIT)?,
            exit_initialization_mode: symbol(lib, names::EXIT_INIT)?,
            set_float64: symbol(lib, names::SET_REAL)?,
            get_float64: symbol(lib, names::GET_REAL)?,
            do_step: symbol(lib, names::DO_STEP)?,
            terminate: symbol(lib, names::TERMINATE)?,
            free_instance: symbol(lib, names::FREE)?,
        })
    }

    /// What `fmi3GetVersion` says (`3.0`).
    pub(crate) fn version(&self) -> String {
        // SAFETY: a function of no argument returning a static C string.
        let v = unsafe { (self.get_version)() };
        if v.is_null() {
            return String::new();
        }
        // SAFETY: NUL-terminated, owned by the library.
        unsafe { CStr::from_ptr(v) }.to_string_lossy().into_owned()
    }

    /// `fmi3InstantiateCoSimulation`, invisible, without event mode, early
    /// return or intermediate variables.
    /// SAFETY: the strings are NUL-terminated.
    pub(crate) unsafe fn instantiate(
        &self,
        name: &CStr,
        token: &CStr,
        resource_path: &CStr,
        logging: bool,
    ) -> Instance {
        (self.instantiate)(
            name.as_ptr(),
            token.as_ptr(),
            resource_path.as_ptr(),
            false,
            logging,
            false,
            false,
            std::ptr::null(),
            0,
            std::ptr::null_mut(),
            Some(log::fmi3_logger),
            None,
        )
    }

    /// SAFETY (every call below): `c` is a live instance of this library.
    pub(crate) unsafe fn enter_initialization(&self, c: Instance, start_s: f64) -> Status {
        (self.enter_initialization_mode)(c, false, 0.0, start_s, false, 0.0)
    }

    pub(crate) unsafe fn exit_initialization(&self, c: Instance) -> Status {
        (self.exit_initialization_mode)(c)
    }

    pub(crate) unsafe fn set_reals(&self, c: Instance, refs: &[u32], values: &[f64]) -> Status {
        (self.set_float64)(c, refs.as_ptr(), refs.len(), values.as_ptr(), values.len())
    }

    pub(crate) unsafe fn get_reals(&self, c: Instance, refs: &[u32], values: &mut [f64]) -> Status {
        (self.get_float64)(
            c,
            refs.as_ptr(),
            refs.len(),
            values.as_mut_ptr(),
            values.len(),
        )
    }

    /// `noSetFMUStatePriorToCurrentPoint` is true: this master never rolls back.
    pub(crate) unsafe fn do_step(&self, c: Instance, t_s: f64, h_s: f64) -> (Status, StepOutcome) {
        let (mut event, mut terminate, mut early) = (false, false, false);
        let mut last = t_s;
        let s = (self.do_step)(
            c,
            t_s,
            h_s,
            true,
            &mut event,
            &mut terminate,
            &mut early,
            &mut last,
        );
        (
            s,
            StepOutcome {
                terminate,
                last_successful_time_s: last,
            },
        )
    }

    pub(crate) unsafe fn terminate(&self, c: Instance) -> Status {
        (self.terminate)(c)
    }

    pub(crate) unsafe fn free(&self, c: Instance) {
        (self.free_instance)(c)
    }
}
