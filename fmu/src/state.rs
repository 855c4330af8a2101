//! FMU states (FMI 2's `fmi2FMUstate`, FMI 3's `fmi3FMUState`, the same
//! thing): a boxed [`SavedState`] behind an opaque pointer, and its bytes.
//! Both versions' functions call these.

use std::ffi::c_void;

use crate::guard::{slice, slice_mut, with_instance};
use crate::instance::{SavedState, Status};

/// Saves the instance's state into `*state` (reusing one given back, as
/// the standard allows).
///
/// # Safety
/// `inst` is this library's instance or null; `state` null or writable,
/// `*state` null or a state this library made.
pub unsafe fn get(inst: *mut c_void, function: &str, state: *mut *mut c_void) -> i32 {
    // SAFETY: the caller's contract.
    unsafe {
        with_instance(inst, function, |i| {
            if state.is_null() {
                return i.refuse(function, Status::Error, "the FMU state pointer is null");
            }
            let saved = i.save();
            if (*state).is_null() {
                *state = Box::into_raw(Box::new(saved)) as *mut c_void;
            } else {
                *(*state as *mut SavedState) = saved;
            }
            Status::Ok
        })
    }
}

/// Sets the instance back to `state`.
///
/// # Safety
/// As [`get`]; `state` null or a state this library made.
pub unsafe fn set(inst: *mut c_void, function: &str, state: *mut c_void) -> i32 {
    // SAFETY: the caller's contract.
    unsafe {
        with_instance(inst, function, |i| {
            if state.is_null() {
                return i.refuse(function, Status::Error, "the FMU state is null");
            }
            let saved = &*(state as *const SavedState);
            i.restore(function, &saved.0)
        })
    }
}

/// Frees `*state` and nulls it.
///
/// # Safety
/// As [`get`].
pub unsafe fn free(inst: *mut c_void, function: &str, state: *mut *mut c_void) -> i32 {
    // SAFETY: the caller's contract.
    unsafe {
        with_instance(inst, function, |_| {
            if !state.is_null() && !(*state).is_null() {
                drop(Box::from_raw(*state as *mut SavedState));
                *state = std::ptr::null_mut();
            }
            Status::Ok
        })
    }
}

/// The serialized size of `state` into `*size`.
///
/// # Safety
/// As [`set`]; `size` null or writable.
pub unsafe fn size(inst: *mut c_void, function: &str, state: *mut c_void, size: *mut usize) -> i32 {
    // SAFETY: the caller's contract.
    unsafe {
        with_instance(inst, function, |i| {
            if state.is_null() || size.is_null() {
                return i.refuse(function, Status::Error, "a null argument");
            }
            *size = (*(state as *const SavedState)).0.len();
            Status::Ok
        })
    }
}

/// Copies `state`'s bytes into `bytes`, which must hold exactly them.
///
/// # Safety
/// As [`set`]; `bytes` holds `len` writable bytes.
pub unsafe fn serialize(
    inst: *mut c_void,
    function: &str,
    state: *mut c_void,
    bytes: *mut u8,
    len: usize,
) -> i32 {
    // SAFETY: the caller's contract.
    unsafe {
        with_instance(inst, function, |i| {
            if state.is_null() {
                return i.refuse(function, Status::Error, "the FMU state is null");
            }
            let saved = &(*(state as *const SavedState)).0;
            match slice_mut(bytes, len) {
                Some(out) if out.len() == saved.len() => {
                    out.copy_from_slice(saved);
                    Status::Ok
                }
                _ => i.refuse(
                    function,
                    Status::Error,
                    &format!("size = {len} bytes, the state has {}", saved.len()),
                ),
            }
        })
    }
}

/// A new state from serialized bytes into `*state` (checked when set).
///
/// # Safety
/// As [`get`]; `bytes` holds `len` bytes.
pub unsafe fn deserialize(
    inst: *mut c_void,
    function: &str,
    bytes: *const u8,
    len: usize,
    state: *mut *mut c_void,
) -> i32 {
    // SAFETY: the caller's contract.
    unsafe {
        with_instance(inst, function, |i| {
            let (Some(b), false) = (slice(bytes, len), state.is_null()) else {
                return i.refuse(function, Status::Error, "a null argument");
            };
            *state = Box::into_raw(Box::new(SavedState(b.to_vec()))) as *mut c_void;
            Status::Ok
        })
    }
}
