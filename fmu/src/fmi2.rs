//! The FMI 2.0 co-simulation functions (`fmi2Functions.h` without the
//! model-exchange ones).

#![allow(non_snake_case)]
// Every function's safety contract is the FMI standard's: the pointers are
// an instance this library made (or null), and arrays of the lengths given.
#![allow(clippy::missing_safety_doc)]

use std::ffi::{c_char, c_void};

use crate::guard::{arrays, path_of_uri, slice, text, with_instance, without_instance};
use crate::instance::{Fmi2Logger, Instance, Logger, Status};
use crate::state;

type Component = *mut c_void;
type Fmi2Status = i32;
type Fmi2Boolean = i32;
type ValueReference = u32;

/// `fmi2CallbackFunctions`.
#[repr(C)]
pub struct CallbackFunctions {
    logger: Option<Fmi2Logger>,
    allocate_memory: Option<unsafe extern "C" fn(usize, usize) -> *mut c_void>,
    free_memory: Option<unsafe extern "C" fn(*mut c_void)>,
    step_finished: Option<unsafe extern "C" fn(*mut c_void, i32)>,
    component_environment: *mut c_void,
}

const CO_SIMULATION: i32 = 1;

/// Logs an instantiation refusal through the tool's logger (no instance yet).
unsafe fn refuse_instantiation(f: *const CallbackFunctions, name: *const c_char, why: &str) {
    // SAFETY: `f` is the tool's callbacks or null.
    let Some(f) = (unsafe { f.as_ref() }) else {
        return;
    };
    if let Some(log) = f.logger {
        let message = std::ffi::CString::new(format!("fmi2Instantiate: {why}").replace('\0', " "))
            .unwrap_or_default();
        let name = if name.is_null() { c"".as_ptr() } else { name };
        // SAFETY: a printf-style logger called with "%s" and one string.
        unsafe {
            log(
                f.component_environment,
                name,
                Status::Error as i32,
                c"logStatusError".as_ptr(),
                c"%s".as_ptr(),
                message.as_ptr(),
            )
        };
    }
}

#[no_mangle]
pub extern "C" fn fmi2GetTypesPlatform() -> *const c_char {
    c"default".as_ptr()
}

#[no_mangle]
pub extern "C" fn fmi2GetVersion() -> *const c_char {
    c"2.0".as_ptr()
}

#[no_mangle]
pub unsafe extern "C" fn fmi2Instantiate(
    instance_name: *const c_char,
    fmu_type: i32,
    guid: *const c_char,
    resource_location: *const c_char,
    functions: *const CallbackFunctions,
    _visible: Fmi2Boolean,
    logging_on: Fmi2Boolean,
) -> Component {
    without_instance(std::ptr::null_mut(), || {
        // SAFETY: the tool's strings are null or NUL-terminated.
        let (name, guid, location) =
            unsafe { (text(instance_name), text(guid), text(resource_location)) };
        let refuse = |why: &str| {
            // SAFETY: as above.
            unsafe { refuse_instantiation(functions, instance_name, why) };
            std::ptr::null_mut()
        };
        if fmu_type != CO_SIMULATION {
            return refuse("this FMU is co-simulation only (fmuType must be fmi2CoSimulation)");
        }
        let Some(location) = location else {
            return refuse("fmuResourceLocation is null: the FMU needs its resources folder");
        };
        let Some(resources) = path_of_uri(location) else {
            return refuse(&format!(
                "fmuResourceLocation = {location} is not a file: URI"
            ));
        };
        // SAFETY: the tool's callbacks or null.
        let (logger, env) = match unsafe { functions.as_ref() } {
            Some(f) => (f.logger, f.component_environment),
            None => (None, std::ptr::null_mut()),
        };
        match Instance::new(
            name.unwrap_or(""),
            guid.unwrap_or(""),
            &resources,
            Logger::Fmi2(logger, env),
            logging_on != 0,
        ) {
            Ok(i) => Box::into_raw(Box::new(i)) as Component,
            Err(why) => refuse(&why),
        }
    })
}

#[no_mangle]
pub unsafe extern "C" fn fmi2FreeInstance(c: Component) {
    if !c.is_null() {
        // SAFETY: a pointer fmi2Instantiate returned, freed once.
        without_instance((), || drop(unsafe { Box::from_raw(c as *mut Instance) }));
    }
}

#[no_mangle]
pub unsafe extern "C" fn fmi2SetDebugLogging(
    c: Component,
    logging_on: Fmi2Boolean,
    _n_categories: usize,
    _categories: *const *const c_char,
) -> Fmi2Status {
    // SAFETY: `c` is this library's instance or null.
    unsafe {
        with_instance(c, "fmi2SetDebugLogging", |i| {
            i.set_logging(logging_on != 0);
            Status::Ok
        })
    }
}

#[no_mangle]
pub unsafe extern "C" fn fmi2SetupExperiment(
    c: Component,
    _tolerance_defined: Fmi2Boolean,
    _tolerance: f64,
    start_time: f64,
    _stop_time_defined: Fmi2Boolean,
    _stop_time: f64,
) -> Fmi2Status {
    // SAFETY: as above.
    unsafe {
        with_instance(c, "fmi2SetupExperiment", |i| {
            i.setup_experiment("fmi2SetupExperiment", start_time)
        })
    }
}

#[no_mangle]
pub unsafe extern "C" fn fmi2EnterInitializationMode(c: Component) -> Fmi2Status {
    // SAFETY: as above.
    unsafe {
        with_instance(c, "fmi2EnterInitializationMode", |i| {
            let start = i.start_time();
            i.enter_initialization("fmi2EnterInitializationMode", start)
        })
    }
}

#[no_mangle]
pub unsafe extern "C" fn fmi2ExitInitializationMode(c: Component) -> Fmi2Status {
    // SAFETY: as above.
    unsafe {
        with_instance(c, "fmi2ExitInitializationMode", |i| {
            i.exit_initialization("fmi2ExitInitializationMode")
        })
    }
}

#[no_mangle]
pub unsafe extern "C" fn fmi2Terminate(c: Component) -> Fmi2Status {
    // SAFETY: as above.
    unsafe { with_instance(c, "fmi2Terminate", |i| i.terminate("fmi2Terminate")) }
}

#[no_mangle]
pub unsafe extern "C" fn fmi2Reset(c: Component) -> Fmi2Status {
    // SAFETY: as above.
    unsafe { with_instance(c, "fmi2Reset", |i| i.reset()) }
}

#[no_mangle]
pub unsafe extern "C" fn fmi2GetReal(
    c: Component,
    vr: *const ValueReference,
    nvr: usize,
    value: *mut f64,
) -> Fmi2Status {
    // SAFETY: as above.
    unsafe {
        with_instance(c, "fmi2GetReal", |i| {
            let (vrs, out) = arrays!(i, "fmi2GetReal", vr, nvr, value, nvr, slice_mut);
            i.get_reals("fmi2GetReal", vrs, out)
        })
    }
}

#[no_mangle]
pub unsafe extern "C" fn fmi2GetInteger(
    c: Component,
    vr: *const ValueReference,
    nvr: usize,
    value: *mut i32,
) -> Fmi2Status {
    // SAFETY: as above.
    unsafe {
        with_instance(c, "fmi2GetInteger", |i| {
            let (vrs, out) = arrays!(i, "fmi2GetInteger", vr, nvr, value, nvr, slice_mut);
            i.get_integers("fmi2GetInteger", vrs, out)
        })
    }
}

#[no_mangle]
pub unsafe extern "C" fn fmi2GetBoolean(
    c: Component,
    vr: *const ValueReference,
    nvr: usize,
    value: *mut Fmi2Boolean,
) -> Fmi2Status {
    // SAFETY: as above.
    unsafe {
        with_instance(c, "fmi2GetBoolean", |i| {
            let (vrs, out) = arrays!(i, "fmi2GetBoolean", vr, nvr, value, nvr, slice_mut);
            let mut flags = vec![false; vrs.len()];
            let s = i.get_booleans("fmi2GetBoolean", vrs, &mut flags);
            for (o, f) in out.iter_mut().zip(flags) {
                *o = f as i32;
            }
            s
        })
    }
}

#[no_mangle]
pub unsafe extern "C" fn fmi2GetString(
    c: Component,
    vr: *const ValueReference,
    nvr: usize,
    _value: *mut *const c_char,
) -> Fmi2Status {
    // SAFETY: as above.
    unsafe {
        with_instance(c, "fmi2GetString", |i| match slice(vr, nvr) {
            Some(vrs) => i.wrong_type("fmi2GetString", vrs),
            None => i.refuse_null(),
        })
    }
}

#[no_mangle]
pub unsafe extern "C" fn fmi2SetReal(
    c: Component,
    vr: *const ValueReference,
    nvr: usize,
    value: *const f64,
) -> Fmi2Status {
    // SAFETY: as above.
    unsafe {
        with_instance(c, "fmi2SetReal", |i| {
            let (vrs, values) = arrays!(i, "fmi2SetReal", vr, nvr, value, nvr, slice);
            i.set_reals("fmi2SetReal", vrs, values)
        })
    }
}

#[no_mangle]
pub unsafe extern "C" fn fmi2SetInteger(
    c: Component,
    vr: *const ValueReference,
    nvr: usize,
    value: *const i32,
) -> Fmi2Status {
    // SAFETY: as above.
    unsafe {
        with_instance(c, "fmi2SetInteger", |i| {
            let (vrs, values) = arrays!(i, "fmi2SetInteger", vr, nvr, value, nvr, slice);
            i.set_integers("fmi2SetInteger", vrs, values)
        })
    }
}

#[no_mangle]
pub unsafe extern "C" fn fmi2SetBoolean(
    c: Component,
    vr: *const ValueReference,
    nvr: usize,
    _value: *const Fmi2Boolean,
) -> Fmi2Status {
    // SAFETY: as above.
    unsafe {
        with_instance(c, "fmi2SetBoolean", |i| match slice(vr, nvr) {
            Some(vrs) => i.set_booleans("fmi2SetBoolean", vrs),
            None => i.refuse_null(),
        })
    }
}

#[no_mangle]
pub unsafe extern "C" fn fmi2SetString(
    c: Component,
    vr: *const ValueReference,
    nvr: usize,
    _value: *const *const c_char,
) -> Fmi2Status {
    // SAFETY: as above.
    unsafe {
        with_instance(c, "fmi2SetString", |i| match slice(vr, nvr) {
            Some(vrs) => i.set_other("fmi2SetString", vrs),
            None => i.refuse_null(),
        })
    }
}

#[no_mangle]
pub unsafe extern "C" fn fmi2GetFMUstate(c: Component, state: *mut *mut c_void) -> Fmi2Status {
    // SAFETY: as above.
    unsafe { state::get(c, "fmi2GetFMUstate", state) }
}

#[no_mangle]
pub unsafe extern "C" fn fmi2SetFMUstate(c: Component, state: *mut c_void) -> Fmi2Status {
    // SAFETY: as above; `state` is one this library made.
    unsafe { state::set(c, "fmi2SetFMUstate", state) }
}

#[no_mangle]
pub unsafe extern "C" fn fmi2FreeFMUstate(c: Component, state: *mut *mut c_void) -> Fmi2Status {
    // SAFETY: as above.
    unsafe { state::free(c, "fmi2FreeFMUstate", state) }
}

#[no_mangle]
pub unsafe extern "C" fn fmi2SerializedFMUstateSize(
    c: Component,
    state: *mut c_void,
    size: *mut usize,
) -> Fmi2Status {
    // SAFETY: as above.
    unsafe { state::size(c, "fmi2SerializedFMUstateSize", state, size) }
}

#[no_mangle]
pub unsafe extern "C" fn fmi2SerializeFMUstate(
    c: Component,
    state: *mut c_void,
    bytes: *mut u8,
    size: usize,
) -> Fmi2Status {
    // SAFETY: as above; `bytes` holds `size` bytes.
    unsafe { state::serialize(c, "fmi2SerializeFMUstate", state, bytes, size) }
}

#[no_mangle]
pub unsafe extern "C" fn fmi2DeSerializeFMUstate(
    c: Component,
    bytes: *const u8,
    size: usize,
    state: *mut *mut c_void,
) -> Fmi2Status {
    // SAFETY: as above.
    unsafe { state::deserialize(c, "fmi2DeSerializeFMUstate", bytes, size, state) }
}

#[no_mangle]
pub unsafe extern "C" fn fmi2GetDirectionalDerivative(
    c: Component,
    _unknowns: *const ValueReference,
    _n_unknowns: usize,
    _knowns: *const ValueReference,
    _n_knowns: usize,
    _dv_known: *const f64,
    _dv_unknown: *mut f64,
) -> Fmi2Status {
    // SAFETY: as above.
    unsafe {
        with_instance(c, "fmi2GetDirectionalDerivative", |i| {
            i.refuse(
                "fmi2GetDirectionalDerivative",
                Status::Error,
                "not provided (providesDirectionalDerivative is false)",
            )
        })
    }
}

#[no_mangle]
pub unsafe extern "C" fn fmi2SetRealInputDerivatives(
    c: Component,
    _vr: *const ValueReference,
    _nvr: usize,
    _order: *const i32,
    _value: *const f64,
) -> Fmi2Status {
    // SAFETY: as above.
    unsafe {
        with_instance(c, "fmi2SetRealInputDerivatives", |i| {
            i.refuse(
                "fmi2SetRealInputDerivatives",
                Status::Error,
                "not provided (canInterpolateInputs is false): the plate's velocity is the input u_dot_m_s",
            )
        })
    }
}

#[no_mangle]
pub unsafe extern "C" fn fmi2GetRealOutputDerivatives(
    c: Component,
    _vr: *const ValueReference,
    _nvr: usize,
    _order: *const i32,
    _value: *mut f64,
) -> Fmi2Status {
    // SAFETY: as above.
    unsafe {
        with_instance(c, "fmi2GetRealOutputDerivatives", |i| {
            i.refuse(
                "fmi2GetRealOutputDerivatives",
                Status::Error,
                "not provided (maxOutputDerivativeOrder is 0)",
            )
        })
    }
}

#[no_mangle]
pub unsafe extern "C" fn fmi2DoStep(
    c: Component,
    current_communication_point: f64,
    communication_step_size: f64,
    _no_set_prior_state: Fmi2Boolean,
) -> Fmi2Status {
    // SAFETY: as above.
    unsafe {
        with_instance(c, "fmi2DoStep", |i| {
            i.do_step(
                "fmi2DoStep",
                current_communication_point,
                communication_step_size,
            )
        })
    }
}

#[no_mangle]
pub unsafe extern "C" fn fmi2CancelStep(c: Component) -> Fmi2Status {
    // SAFETY: as above.
    unsafe {
        with_instance(c, "fmi2CancelStep", |i| {
            i.refuse(
                "fmi2CancelStep",
                Status::Error,
                "doStep never returns pending here",
            )
        })
    }
}

/// Why a status query is not answered.
fn no_status(kind: i32) -> String {
    format!(
        "status kind {kind} is not provided (doStep never returns pending; fmi2DoStepStatus, \
         fmi2LastSuccessfulTime and fmi2Terminated are), or the value pointer is null"
    )
}

const DO_STEP_STATUS: i32 = 0;
const LAST_SUCCESSFUL_TIME: i32 = 2;
const TERMINATED: i32 = 3;

#[no_mangle]
pub unsafe extern "C" fn fmi2GetStatus(
    c: Component,
    kind: i32,
    value: *mut Fmi2Status,
) -> Fmi2Status {
    // SAFETY: as above.
    unsafe {
        with_instance(c, "fmi2GetStatus", |i| match (kind, value.is_null()) {
            (DO_STEP_STATUS, false) => {
                *value = i.last_step_status as i32;
                Status::Ok
            }
            _ => i.refuse("fmi2GetStatus", Status::Discard, &no_status(kind)),
        })
    }
}

#[no_mangle]
pub unsafe extern "C" fn fmi2GetRealStatus(c: Component, kind: i32, value: *mut f64) -> Fmi2Status {
    // SAFETY: as above.
    unsafe {
        with_instance(c, "fmi2GetRealStatus", |i| match (kind, value.is_null()) {
            (LAST_SUCCESSFUL_TIME, false) => {
                *value = i.last_successful_time_s;
                Status::Ok
            }
            _ => i.refuse("fmi2GetRealStatus", Status::Discard, &no_status(kind)),
        })
    }
}

#[no_mangle]
pub unsafe extern "C" fn fmi2GetIntegerStatus(
    c: Component,
    _kind: i32,
    _value: *mut i32,
) -> Fmi2Status {
    // SAFETY: as above.
    unsafe {
        with_instance(c, "fmi2GetIntegerStatus", |i| {
            i.refuse("fmi2GetIntegerStatus", Status::Discard, &no_status(_kind))
        })
    }
}

#[no_mangle]
pub unsafe extern "C" fn fmi2GetBooleanStatus(
    c: Component,
    kind: i32,
    value: *mut Fmi2Boolean,
) -> Fmi2Status {
    // SAFETY: as above.
    unsafe {
        with_instance(c, "fmi2GetBooleanStatus", |_| {
            match (kind, value.is_null()) {
                // The FMU never ends a run by itself.
                (TERMINATED, false) => {
                    *value = 0;
                    Status::Ok
                }
                _ => Status::Discard,
            }
        })
    }
}

#[no_mangle]
pub unsafe extern "C" fn fmi2GetStringStatus(
    c: Component,
    _kind: i32,
    _value: *mut *const c_char,
) -> Fmi2Status {
    // SAFETY: as above.
    unsafe {
        with_instance(c, "fmi2GetStringStatus", |i| {
            i.refuse("fmi2GetStringStatus", Status::Discard, &no_status(_kind))
        })
    }
}
