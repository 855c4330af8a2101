//! The FMI 3.0 functions: all 75 of `fmi3Functions.h` (an importer such as
//! FMPy resolves every one), co-simulation implemented, the model-exchange,
//! scheduled-execution, clock and event-mode ones refused with a logged reason.

#![allow(non_snake_case)]
// Every function's safety contract is the FMI standard's: the pointers are
// an instance this library made (or null), and arrays of the lengths given.
#![allow(clippy::missing_safety_doc)]

use std::ffi::{c_char, c_void};

use crate::guard::{arrays, slice, text, with_instance, without_instance};
use crate::instance::{Fmi3Logger, Instance, Logger, Status};
use crate::state;

type Inst = *mut c_void;
type Fmi3Status = i32;
type ValueReference = u32;

#[no_mangle]
pub extern "C" fn fmi3GetVersion() -> *const c_char {
    c"3.0".as_ptr()
}

#[no_mangle]
pub unsafe extern "C" fn fmi3SetDebugLogging(
    inst: Inst,
    logging_on: bool,
    _n_categories: usize,
    _categories: *const *const c_char,
) -> Fmi3Status {
    // SAFETY: `inst` is this library's instance or null.
    unsafe {
        with_instance(inst, "fmi3SetDebugLogging", |i| {
            i.set_logging(logging_on);
            Status::Ok
        })
    }
}

fn log_refusal(logger: Option<Fmi3Logger>, env: *mut c_void, function: &str, why: &str) {
    if let Some(log) = logger {
        let message = std::ffi::CString::new(format!("{function}: {why}").replace('\0', " "))
            .unwrap_or_default();
        // SAFETY: the tool's logger with NUL-terminated strings.
        unsafe {
            log(
                env,
                Status::Error as i32,
                c"logStatusError".as_ptr(),
                message.as_ptr(),
            )
        };
    }
}

#[no_mangle]
pub unsafe extern "C" fn fmi3InstantiateModelExchange(
    _name: *const c_char,
    _token: *const c_char,
    _resource_path: *const c_char,
    _visible: bool,
    _logging_on: bool,
    env: *mut c_void,
    log: Option<Fmi3Logger>,
) -> Inst {
    log_refusal(
        log,
        env,
        "fmi3InstantiateModelExchange",
        "this FMU is co-simulation only",
    );
    std::ptr::null_mut()
}

#[no_mangle]
pub unsafe extern "C" fn fmi3InstantiateCoSimulation(
    name: *const c_char,
    token: *const c_char,
    resource_path: *const c_char,
    _visible: bool,
    logging_on: bool,
    event_mode_used: bool,
    _early_return_allowed: bool,
    _required_intermediate: *const ValueReference,
    _n_required_intermediate: usize,
    env: *mut c_void,
    log: Option<Fmi3Logger>,
    _intermediate_update: *mut c_void,
) -> Inst {
    const F: &str = "fmi3InstantiateCoSimulation";
    without_instance(std::ptr::null_mut(), || {
        if event_mode_used {
            log_refusal(
                log,
                env,
                F,
                "eventModeUsed refused: this FMU has no event mode (hasEventMode is false)",
            );
            return std::ptr::null_mut();
        }
        // SAFETY: the tool's strings are null or NUL-terminated.
        let (name, token, path) = unsafe { (text(name), text(token), text(resource_path)) };
        let Some(path) = path else {
            log_refusal(
                log,
                env,
                F,
                "resourcePath is null: the FMU needs its resources folder",
            );
            return std::ptr::null_mut();
        };
        match Instance::new(
            name.unwrap_or(""),
            token.unwrap_or(""),
            std::path::Path::new(path),
            Logger::Fmi3(log, env),
            logging_on,
        ) {
            Ok(i) => Box::into_raw(Box::new(i)) as Inst,
            Err(why) => {
                log_refusal(log, env, F, &why);
                std::ptr::null_mut()
            }
        }
    })
}

#[no_mangle]
pub unsafe extern "C" fn fmi3InstantiateScheduledExecution(
    _name: *const c_char,
    _token: *const c_char,
    _resource_path: *const c_char,
    _visible: bool,
    _logging_on: bool,
    env: *mut c_void,
    log: Option<Fmi3Logger>,
    _clock_update: *mut c_void,
    _lock_preemption: *mut c_void,
    _unlock_preemption: *mut c_void,
) -> Inst {
    log_refusal(
        log,
        env,
        "fmi3InstantiateScheduledExecution",
        "this FMU is co-simulation only",
    );
    std::ptr::null_mut()
}

#[no_mangle]
pub unsafe extern "C" fn fmi3FreeInstance(inst: Inst) {
    if !inst.is_null() {
        // SAFETY: a pointer fmi3InstantiateCoSimulation returned, freed once.
        without_instance((), || drop(unsafe { Box::from_raw(inst as *mut Instance) }));
    }
}

#[no_mangle]
pub unsafe extern "C" fn fmi3EnterInitializationMode(
    inst: Inst,
    _tolerance_defined: bool,
    _tolerance: f64,
    start_time: f64,
    _stop_time_defined: bool,
    _stop_time: f64,
) -> Fmi3Status {
    const F: &str = "fmi3EnterInitializationMode";
    // SAFETY: as above.
    unsafe { with_instance(inst, F, |i| i.enter_initialization(F, start_time)) }
}

#[no_mangle]
pub unsafe extern "C" fn fmi3ExitInitializationMode(inst: Inst) -> Fmi3Status {
    const F: &str = "fmi3ExitInitializationMode";
    // SAFETY: as above.
    unsafe { with_instance(inst, F, |i| i.exit_initialization(F)) }
}

#[no_mangle]
pub unsafe extern "C" fn fmi3Terminate(inst: Inst) -> Fmi3Status {
    // SAFETY: as above.
    unsafe { with_instance(inst, "fmi3Terminate", |i| i.terminate("fmi3Terminate")) }
}

#[no_mangle]
pub unsafe extern "C" fn fmi3Reset(inst: Inst) -> Fmi3Status {
    // SAFETY: as above.
    unsafe { with_instance(inst, "fmi3Reset", |i| i.reset()) }
}

/// Functions of the other interface types, of clocks and of event mode.
macro_rules! refused {
    ($($name:ident ( $($arg:ident : $ty:ty),* ) => $why:literal;)*) => {$(
        #[no_mangle]
        pub unsafe extern "C" fn $name(inst: Inst, $($arg: $ty),*) -> Fmi3Status {
            $(let _ = $arg;)*
            // SAFETY: as above.
            unsafe {
                with_instance(inst, stringify!($name), |i| {
                    i.refuse(stringify!($name), Status::Error, $why)
                })
            }
        }
    )*};
}

refused! {
    fmi3EnterEventMode() => "this FMU has no event mode (hasEventMode is false)";
    fmi3EnterStepMode() => "the FMU is in step mode from exitInitializationMode on (no event mode)";
    fmi3EvaluateDiscreteStates() => "this FMU has no event mode";
    fmi3UpdateDiscreteStates(a: *mut bool, b: *mut bool, c: *mut bool, d: *mut bool, e: *mut bool, f: *mut f64) => "this FMU has no event mode";
    fmi3EnterConfigurationMode() => "this FMU has no structural parameters";
    fmi3ExitConfigurationMode() => "this FMU has no structural parameters";
    fmi3GetNumberOfVariableDependencies(vr: ValueReference, n: *mut usize) => "not provided: the ModelStructure of modelDescription.xml lists the dependencies";
    fmi3GetVariableDependencies(d: ValueReference, i: *mut ValueReference, k: *mut i32, n: usize) => "not provided: the ModelStructure of modelDescription.xml lists the dependencies";
    fmi3GetDirectionalDerivative(u: *const ValueReference, nu: usize, k: *const ValueReference, nk: usize, s: *const f64, ns: usize, o: *mut f64, no: usize) => "not provided (providesDirectionalDerivatives is false)";
    fmi3GetAdjointDerivative(u: *const ValueReference, nu: usize, k: *const ValueReference, nk: usize, s: *const f64, ns: usize, o: *mut f64, no: usize) => "not provided (providesAdjointDerivatives is false)";
    fmi3GetIntervalDecimal(v: *const ValueReference, n: usize, x: *mut f64, q: *mut i32) => "this FMU has no clocks";
    fmi3GetIntervalFraction(v: *const ValueReference, n: usize, c: *mut u64, r: *mut u64, q: *mut i32) => "this FMU has no clocks";
    fmi3GetShiftDecimal(v: *const ValueReference, n: usize, x: *mut f64) => "this FMU has no clocks";
    fmi3GetShiftFraction(v: *const ValueReference, n: usize, c: *mut u64, r: *mut u64) => "this FMU has no clocks";
    fmi3SetIntervalDecimal(v: *const ValueReference, n: usize, x: *const f64) => "this FMU has no clocks";
    fmi3SetIntervalFraction(v: *const ValueReference, n: usize, c: *const u64, r: *const u64) => "this FMU has no clocks";
    fmi3SetShiftDecimal(v: *const ValueReference, n: usize, x: *const f64) => "this FMU has no clocks";
    fmi3SetShiftFraction(v: *const ValueReference, n: usize, c: *const u64, r: *const u64) => "this FMU has no clocks";
    fmi3GetClock(v: *const ValueReference, n: usize, x: *mut bool) => "this FMU has no clocks";
    fmi3SetClock(v: *const ValueReference, n: usize, x: *const bool) => "this FMU has no clocks";
    fmi3EnterContinuousTimeMode() => "this FMU is co-simulation only";
    fmi3CompletedIntegratorStep(n: bool, e: *mut bool, t: *mut bool) => "this FMU is co-simulation only";
    fmi3SetTime(t: f64) => "this FMU is co-simulation only";
    fmi3SetContinuousStates(x: *const f64, n: usize) => "this FMU is co-simulation only";
    fmi3GetContinuousStateDerivatives(x: *mut f64, n: usize) => "this FMU is co-simulation only";
    fmi3GetEventIndicators(x: *mut f64, n: usize) => "this FMU is co-simulation only";
    fmi3GetContinuousStates(x: *mut f64, n: usize) => "this FMU is co-simulation only";
    fmi3GetNominalsOfContinuousStates(x: *mut f64, n: usize) => "this FMU is co-simulation only";
    fmi3GetNumberOfEventIndicators(n: *mut usize) => "this FMU is co-simulation only";
    fmi3GetNumberOfContinuousStates(n: *mut usize) => "this FMU is co-simulation only";
    fmi3GetOutputDerivatives(v: *const ValueReference, n: usize, o: *const i32, x: *mut f64, nx: usize) => "not provided (maxOutputDerivativeOrder is 0)";
    fmi3ActivateModelPartition(c: ValueReference, t: f64) => "this FMU is co-simulation only";
}

/// Getters and setters of the types this FMU has no variable of: a call
/// for no variable is fine, any other names the variable's real type.
macro_rules! other_types {
    ($($get:ident, $set:ident, $ty:ty;)*) => {$(
        #[no_mangle]
        pub unsafe extern "C" fn $get(
            inst: Inst,
            vr: *const ValueReference,
            nvr: usize,
            _values: *mut $ty,
            _n: usize,
        ) -> Fmi3Status {
            // SAFETY: as above; `vr` holds `nvr` references.
            unsafe {
                with_instance(inst, stringify!($get), |i| match slice(vr, nvr) {
                    Some(vrs) => i.wrong_type(stringify!($get), vrs),
                    None => i.refuse_null(),
                })
            }
        }

        #[no_mangle]
        pub unsafe extern "C" fn $set(
            inst: Inst,
            vr: *const ValueReference,
            nvr: usize,
            _values: *const $ty,
            _n: usize,
        ) -> Fmi3Status {
            // SAFETY: as above.
            unsafe {
                with_instance(inst, stringify!($set), |i| match slice(vr, nvr) {
                    Some(vrs) => i.wrong_type(stringify!($set), vrs),
                    None => i.refuse_null(),
                })
            }
        }
    )*};
}

other_types! {
    fmi3GetFloat32, fmi3SetFloat32, f32;
    fmi3GetInt8, fmi3SetInt8, i8;
    fmi3GetUInt8, fmi3SetUInt8, u8;
    fmi3GetInt16, fmi3SetInt16, i16;
    fmi3GetUInt16, fmi3SetUInt16, u16;
    fmi3GetUInt32, fmi3SetUInt32, u32;
    fmi3GetInt64, fmi3SetInt64, i64;
    fmi3GetUInt64, fmi3SetUInt64, u64;
    fmi3GetString, fmi3SetString, *const c_char;
}

#[no_mangle]
pub unsafe extern "C" fn fmi3GetBinary(
    inst: Inst,
    vr: *const ValueReference,
    nvr: usize,
    _sizes: *mut usize,
    _values: *mut *const u8,
    _n: usize,
) -> Fmi3Status {
    // SAFETY: as above.
    unsafe {
        with_instance(inst, "fmi3GetBinary", |i| match slice(vr, nvr) {
            Some(vrs) => i.wrong_type("fmi3GetBinary", vrs),
            None => i.refuse_null(),
        })
    }
}

#[no_mangle]
pub unsafe extern "C" fn fmi3SetBinary(
    inst: Inst,
    vr: *const ValueReference,
    nvr: usize,
    _sizes: *const usize,
    _values: *const *const u8,
    _n: usize,
) -> Fmi3Status {
    // SAFETY: as above.
    unsafe {
        with_instance(inst, "fmi3SetBinary", |i| match slice(vr, nvr) {
            Some(vrs) => i.wrong_type("fmi3SetBinary", vrs),
            None => i.refuse_null(),
        })
    }
}

#[no_mangle]
pub unsafe extern "C" fn fmi3GetFloat64(
    inst: Inst,
    vr: *const ValueReference,
    nvr: usize,
    values: *mut f64,
    n: usize,
) -> Fmi3Status {
    const F: &str = "fmi3GetFloat64";
    // SAFETY: as above.
    unsafe {
        with_instance(inst, F, |i| {
            let (vrs, out) = arrays!(i, F, vr, nvr, values, n, slice_mut);
            i.get_reals(F, vrs, out)
        })
    }
}

#[no_mangle]
pub unsafe extern "C" fn fmi3SetFloat64(
    inst: Inst,
    vr: *const ValueReference,
    nvr: usize,
    values: *const f64,
    n: usize,
) -> Fmi3Status {
    const F: &str = "fmi3SetFloat64";
    // SAFETY: as above.
    unsafe {
        with_instance(inst, F, |i| {
            let (vrs, values) = arrays!(i, F, vr, nvr, values, n, slice);
            i.set_reals(F, vrs, values)
        })
    }
}

#[no_mangle]
pub unsafe extern "C" fn fmi3GetInt32(
    inst: Inst,
    vr: *const ValueReference,
    nvr: usize,
    values: *mut i32,
    n: usize,
) -> Fmi3Status {
    const F: &str = "fmi3GetInt32";
    // SAFETY: as above.
    unsafe {
        with_instance(inst, F, |i| {
            let (vrs, out) = arrays!(i, F, vr, nvr, values, n, slice_mut);
            i.get_integers(F, vrs, out)
        })
    }
}

#[no_mangle]
pub unsafe extern "C" fn fmi3SetInt32(
    inst: Inst,
    vr: *const ValueReference,
    nvr: usize,
    values: *const i32,
    n: usize,
) -> Fmi3Status {
    const F: &str = "fmi3SetInt32";
    // SAFETY: as above.
    unsafe {
        with_instance(inst, F, |i| {
            let (vrs, values) = arrays!(i, F, vr, nvr, values, n, slice);
            i.set_integers(F, vrs, values)
        })
    }
}

#[no_mangle]
pub unsafe extern "C" fn fmi3GetBoolean(
    inst: Inst,
    vr: *const ValueReference,
    nvr: usize,
    values: *mut bool,
    n: usize,
) -> Fmi3Status {
    const F: &str = "fmi3GetBoolean";
    // SAFETY: as above.
    unsafe {
        with_instance(inst, F, |i| {
            let (vrs, out) = arrays!(i, F, vr, nvr, values, n, slice_mut);
            i.get_booleans(F, vrs, out)
        })
    }
}

#[no_mangle]
pub unsafe extern "C" fn fmi3SetBoolean(
    inst: Inst,
    vr: *const ValueReference,
    nvr: usize,
    _values: *const bool,
    _n: usize,
) -> Fmi3Status {
    // SAFETY: as above.
    unsafe {
        with_instance(inst, "fmi3SetBoolean", |i| match slice(vr, nvr) {
            Some(vrs) => i.set_booleans("fmi3SetBoolean", vrs),
            None => i.refuse_null(),
        })
    }
}

#[no_mangle]
pub unsafe extern "C" fn fmi3GetFMUState(inst: Inst, state: *mut *mut c_void) -> Fmi3Status {
    // SAFETY: as above.
    unsafe { state::get(inst, "fmi3GetFMUState", state) }
}

#[no_mangle]
pub unsafe extern "C" fn fmi3SetFMUState(inst: Inst, state: *mut c_void) -> Fmi3Status {
    // SAFETY: as above; `state` is one this library made.
    unsafe { state::set(inst, "fmi3SetFMUState", state) }
}

#[no_mangle]
pub unsafe extern "C" fn fmi3FreeFMUState(inst: Inst, state: *mut *mut c_void) -> Fmi3Status {
    // SAFETY: as above.
    unsafe { state::free(inst, "fmi3FreeFMUState", state) }
}

#[no_mangle]
pub unsafe extern "C" fn fmi3SerializedFMUStateSize(
    inst: Inst,
    state: *mut c_void,
    size: *mut usize,
) -> Fmi3Status {
    // SAFETY: as above.
    unsafe { state::size(inst, "fmi3SerializedFMUStateSize", state, size) }
}

#[no_mangle]
pub unsafe extern "C" fn fmi3SerializeFMUState(
    inst: Inst,
    state: *mut c_void,
    bytes: *mut u8,
    size: usize,
) -> Fmi3Status {
    // SAFETY: as above; `bytes` holds `size` bytes.
    unsafe { state::serialize(inst, "fmi3SerializeFMUState", state, bytes, size) }
}

#[no_mangle]
pub unsafe extern "C" fn fmi3DeserializeFMUState(
    inst: Inst,
    bytes: *const u8,
    size: usize,
    state: *mut *mut c_void,
) -> Fmi3Status {
    // SAFETY: as above.
    unsafe { state::deserialize(inst, "fmi3DeserializeFMUState", bytes, size, state) }
}

#[no_mangle]
pub unsafe extern "C" fn fmi3DoStep(
    inst: Inst,
    current_communication_point: f64,
    communication_step_size: f64,
    _no_set_prior_state: bool,
    event_handling_needed: *mut bool,
    terminate_simulation: *mut bool,
    early_return: *mut bool,
    last_successful_time: *mut f64,
) -> Fmi3Status {
    const F: &str = "fmi3DoStep";
    // SAFETY: as above; the flags are null or writable.
    unsafe {
        with_instance(inst, F, |i| {
            let status = i.do_step(F, current_communication_point, communication_step_size);
            for flag in [event_handling_needed, terminate_simulation, early_return] {
                if !flag.is_null() {
                    *flag = false;
                }
            }
            if !last_successful_time.is_null() {
                *last_successful_time = i.last_successful_time_s;
            }
            status
        })
    }
}
