//! FMI 2.0 co-simulation: the functions a master calls, resolved from the
//! FMU's library, and the calls themselves with the standard's C types
//! (`fmi2Functions.h`, `fmi2FunctionTypes.h`).

use std::ffi::{c_char, c_int, c_void, CStr};

use libloading::Library;

use crate::log::{self, Fmi2Logger};
use crate::open::OpenError;

type Component = *mut c_void;
type Status = c_int;
/// `fmi2Boolean` is an int.
type Boolean = c_int;

/// `fmi2CallbackFunctions`; the FMU may keep a pointer to it, so it lives
/// as long as the instance (boxed in [`crate::Slave`]).
#[repr(C)]
pub(crate) struct Callbacks {
    logger: Fmi2Logger,
    allocate_memory: unsafe extern "C" fn(usize, usize) -> *mut c_void,
    free_memory: unsafe extern "C" fn(*mut c_void),
    step_finished: Option<unsafe extern "C" fn(*mut c_void, Status)>,
    component_environment: *mut c_void,
}

impl Callbacks {
    pub(crate) fn new() -> Box<Callbacks> {
        Box::new(Callbacks {
            logger: log::fmi2_logger(),
            // fmi2CallbackAllocateMemory is calloc's contract (zeroed).
            allocate_memory: libc::calloc,
            free_memory: libc::free,
            step_finished: None,
            component_environment: std::ptr::null_mut(),
        })
    }
}

type Instantiate = unsafe extern "C" fn(
    *const c_char,
    c_int,
    *const c_char,
    *const c_char,
    *const Callbacks,
    Boolean,
    Boolean,
) -> Component;
type SetupExperiment = unsafe extern "C" fn(Component, Boolean, f64, f64, Boolean, f64) -> Status;
type OfComponent = unsafe extern "C" fn(Component) -> Status;
type SetReal = unsafe extern "C" fn(Component, *const u32, usize, *const f64) -> Status;
type GetReal = unsafe extern "C" fn(Component, *const u32, usize, *mut f64) -> Status;
type DoStep = unsafe extern "C" fn(Component, f64, f64, Boolean) -> Status;
type FreeInstance = unsafe extern "C" fn(Component);
type GetVersion = unsafe extern "C" fn() -> *const c_char;

/// `fmi2Type`'s co-simulation value.
const CO_SIMULATION: c_int = 1;

/// The functions a co-simulation master needs, from one library.
pub(crate) struct Api {
    get_version: GetVersion,
    instantiate: Instantiate,
    setup_experiment: SetupExperiment,
    enter_initialization_mode: OfComponent,
    exit_initialization_mode: OfComponent,
    set_real: SetReal,
    get_real: GetReal,
    do_step: DoStep,
    terminate: OfComponent,
    free_instance: FreeInstance,
}

/// The names of the calls, for the watchdog and the errors.
pub(crate) mod names {
    pub static INSTANTIATE: &str = "fmi2Instantiate";
    pub static SETUP: &str = "fmi2SetupExperiment";
    pub static ENTER_INIT: &str = "fmi2EnterInitializationMode";
    pub static EXIT_INIT: &str = "fmi2ExitInitializationMode";
    pub static SET_REAL: &str = "fmi2SetReal";
    pub static GET_REAL: &str = "fmi2GetReal";
    pub static DO_STEP: &str = "fmi2DoStep";
    pub static TERMINATE: &str = "fmi2Terminate";
    pub static FREE: &str = "fmi2FreeInstance";
}

fn symbol<T: Copy>(lib: &Library, name: &str) -> Result<T, OpenError> {
    let mut cname = name.as_bytes().to_vec();
    cname.push(0);
    // SAFETY: the type is the standard's signature of `name`.
    unsafe { lib.get::<T>(&cname) }
        .map(|s| *s)
        .map_err(|_| OpenError::MissingSymbol(name.to_string()))
}

impl Api {
    pub(crate) fn resolve(lib: &Library) -> Result<Api, OpenError> {
        Ok(Api {
            get_version: symbol(lib, "fmi2GetVersion")?,
            instantiate: symbol(lib, names::INSTANTIATE)?,
            setup_experiment: symbol(lib, names::SETUP)?,
            enter_initialization_mode: symbol(lib, names::ENTER_INIT)?,
            exit_initialization_mode: symbol(lib, names::EXIT_INIT)?,
            set_real: symbol(lib, names::SET_REAL)?,
            get_real: symbol(lib, names::GET_REAL)?,
            do_step: symbol(lib, names::DO_STEP)?,
            terminate: symbol(lib, names::TERMINATE)?,
            free_instance: symbol(lib, names::FREE)?,
        })
    }

    /// What `fmi2GetVersion` says (`2.0`).
    pub(crate) fn version(&self) -> String {
        // SAFETY: a function of no argument returning a static C string.
        let v = unsafe { (self.get_version)() };
        if v.is_null() {
            return String::new();
        }
        // SAFETY: NUL-terminated, owned by the library.
        unsafe { CStr::from_ptr(v) }.to_string_lossy().into_owned()
    }

    /// `fmi2Instantiate` for co-simulation, invisible, logging as asked.
    /// SAFETY: the strings are NUL-terminated; `callbacks` outlives the instance.
    pub(crate) unsafe fn instantiate(
        &self,
        name: &CStr,
        token: &CStr,
        resources_uri: &CStr,
        callbacks: &Callbacks,
        logging: bool,
    ) -> Component {
        (self.instantiate)(
            name.as_ptr(),
            CO_SIMULATION,
            token.as_ptr(),
            resources_uri.as_ptr(),
            callbacks,
            0,
            Boolean::from(logging),
        )
    }

    /// SAFETY (every call below): `c` is a live instance of this library.
    pub(crate) unsafe fn enter_initialization(
        &self,
        c: Component,
        start_s: f64,
    ) -> (Status, &'static &'static str) {
        let s = (self.setup_experiment)(c, 0, 0.0, start_s, 0, 0.0);
        if s > 1 {
            return (s, &names::SETUP);
        }
        ((self.enter_initialization_mode)(c), &names::ENTER_INIT)
    }

    pub(crate) unsafe fn exit_initialization(&self, c: Component) -> Status {
        (self.exit_initialization_mode)(c)
    }

    pub(crate) unsafe fn set_reals(&self, c: Component, refs: &[u32], values: &[f64]) -> Status {
        (self.set_real)(c, refs.as_ptr(), refs.len(), values.as_ptr())
    }

    pub(crate) unsafe fn get_reals(
        &self,
        c: Component,
        refs: &[u32],
        values: &mut [f64],
    ) -> Status {
        (self.get_real)(c, refs.as_ptr(), refs.len(), values.as_mut_ptr())
    }

    /// The last argument (`noSetFMUStatePriorToCurrentPoint`) is true: this
    /// master never rolls back.
    pub(crate) unsafe fn do_step(&self, c: Component, t_s: f64, h_s: f64) -> Status {
        (self.do_step)(c, t_s, h_s, 1)
    }

    pub(crate) unsafe fn terminate(&self, c: Component) -> Status {
        (self.terminate)(c)
    }

    pub(crate) unsafe fn free(&self, c: Component) {
        (self.free_instance)(c)
    }
}
