//! The shared library of qrm-hil's FMUs: the FMI functions, generated here
//! (a cdylib exports only the `#[no_mangle]` functions of its own crate).
