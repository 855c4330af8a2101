//! The C ABI of the qrm-hil client: connect, wait for a sample, send a
//! command answering it, close. `include/qrm_client.h` declares it, with
//! static asserts on every payload size and offset; a test compiles a C
//! program against it and checks the offsets against the Rust layout.
//!
//! Every function returns a `qrm_status`; on an error, `qrm_last_error()`
//! gives a message for the calling thread.

use std::cell::RefCell;
use std::ffi::{c_char, c_double, c_int, CStr, CString};
use std::time::Duration;

use qrm_clients::{ClientError, PlantClient, SampleWait};
use qrm_protocol::wire::SensorSample;

/// `QRM_OK`.
pub const QRM_OK: c_int = 0;
/// A null pointer, bad text or an out-of-range value.
pub const QRM_ERR_ARGUMENT: c_int = 1;
/// No plant on the instance within the timeout.
pub const QRM_ERR_NO_PLANT: c_int = 2;
/// No new sample within the timeout.
pub const QRM_ERR_TIMEOUT: c_int = 3;
/// iceoryx2 refused an operation.
pub const QRM_ERR_TRANSPORT: c_int = 4;
/// The plant speaks another protocol version.
pub const QRM_ERR_VERSION: c_int = 5;
/// Another client owns the source, or none does: this client's commands are not applied.
pub const QRM_ERR_NOT_OWNER: c_int = 6;
/// Another client took the source over.
pub const QRM_ERR_TAKEN_OVER: c_int = 7;

thread_local! {
    static LAST_ERROR: RefCell<CString> = RefCell::new(CString::default());
}

fn fail(code: c_int, msg: impl std::fmt::Display) -> c_int {
    let text = CString::new(msg.to_string().replace('\0', " ")).unwrap_or_default();
    LAST_ERROR.with(|e| *e.borrow_mut() = text);
    code
}

fn from_client(e: ClientError) -> c_int {
    let code = match e {
        ClientError::NoPlant { .. } => QRM_ERR_NO_PLANT,
        ClientError::Timeout(_) => QRM_ERR_TIMEOUT,
        ClientError::WrongVersion(_) => QRM_ERR_VERSION,
        ClientError::NotOwner { .. } => QRM_ERR_NOT_OWNER,
        ClientError::TakenOver { .. } => QRM_ERR_TAKEN_OVER,
        _ => QRM_ERR_TRANSPORT,
    };
    fail(code, e)
}

fn duration(field: &str, s: c_double) -> Result<Duration, c_int> {
    if s.is_finite() && (0.0..=86_400.0).contains(&s) {
        Ok(Duration::from_secs_f64(s))
    } else {
        Err(fail(
            QRM_ERR_ARGUMENT,
            format!("{field} = {s} is not allowed: must be in [0, 86400] s"),
        ))
    }
}

/// An opaque connection (`qrm_client` in C).
pub struct QrmClient(PlantClient);

/// Connects to `instance` (wait_mode 0 poll, 1 event, 2 hybrid), waiting up to
/// `timeout_s` for its plant, and enables both command publishers.
///
/// # Safety
/// `instance` is a NUL-terminated string; `out` points to writable storage.
#[no_mangle]
pub unsafe extern "C" fn qrm_connect(
    instance: *const c_char,
    wait_mode: c_int,
    timeout_s: c_double,
    out: *mut *mut QrmClient,
) -> c_int {
    if instance.is_null() || out.is_null() {
        return fail(QRM_ERR_ARGUMENT, "instance and out must not be NULL");
    }
    // SAFETY: checked non-null; the caller promises NUL termination.
    let Ok(name) = (unsafe { CStr::from_ptr(instance) }).to_str() else {
        return fail(QRM_ERR_ARGUMENT, "instance is not UTF-8");
    };
    let wait = match wait_mode {
        0 => SampleWait::Poll,
        1 => SampleWait::Event,
        2 => SampleWait::Hybrid { margin_ns: 150_000 },
        m => {
            return fail(
                QRM_ERR_ARGUMENT,
                format!("wait_mode = {m} is not allowed: 0 poll, 1 event, 2 hybrid"),
            )
        }
    };
    let timeout = match duration("timeout_s", timeout_s) {
        Ok(t) => t,
        Err(c) => return c,
    };
    let node = format!("qrm-c-client-{}", std::process::id());
    let mut client = match PlantClient::connect(name, &node, wait, timeout) {
        Ok(c) => c,
        Err(e) => return from_client(e),
    };
    if let Err(e) = client.enable_damper().and_then(|_| client.enable_road()) {
        return from_client(e);
    }
    // SAFETY: checked non-null.
    unsafe { *out = Box::into_raw(Box::new(QrmClient(client))) };
    QRM_OK
}

/// Commands carry `TAKE_OVER` until the samples show this client as the
/// owner (`take_over` non-zero), or not (0).
///
/// # Safety
/// `client` comes from `qrm_connect`.
#[no_mangle]
pub unsafe extern "C" fn qrm_set_take_over(client: *mut QrmClient, take_over: c_int) -> c_int {
    if client.is_null() {
        return fail(QRM_ERR_ARGUMENT, "client must not be NULL");
    }
    // SAFETY: checked non-null; the caller owns the client.
    unsafe { &mut *client }.0.set_take_over(take_over != 0);
    QRM_OK
}

/// Waits up to `timeout_s` for a sample newer than the last one returned.
///
/// # Safety
/// `client` comes from `qrm_connect`; `out` points to a `qrm_sensor_sample_v2`.
#[no_mangle]
pub unsafe extern "C" fn qrm_wait_sample(
    client: *mut QrmClient,
    timeout_s: c_double,
    out: *mut SensorSample,
) -> c_int {
    if client.is_null() || out.is_null() {
        return fail(QRM_ERR_ARGUMENT, "client and out must not be NULL");
    }
    let timeout = match duration("timeout_s", timeout_s) {
        Ok(t) => t,
        Err(c) => return c,
    };
    // SAFETY: checked non-null; the caller owns the client.
    let c = unsafe { &mut *client };
    match c.0.next_sample(timeout) {
        Ok(s) => {
            // SAFETY: checked non-null; SensorSample is the C struct's twin.
            unsafe { *out = s };
            QRM_OK
        }
        Err(e) => from_client(e),
    }
}

/// Sends a torque answering `answers` (flags: 1 requests the e-stop).
///
/// # Safety
/// `client` comes from `qrm_connect`; `answers` points to a sample it returned.
#[no_mangle]
pub unsafe extern "C" fn qrm_send_damper(
    client: *mut QrmClient,
    answers: *const SensorSample,
    t_a_nm: c_double,
    flags: u32,
) -> c_int {
    if client.is_null() || answers.is_null() {
        return fail(QRM_ERR_ARGUMENT, "client and answers must not be NULL");
    }
    // SAFETY: checked non-null.
    let (c, s) = unsafe { (&mut *client, &*answers) };
    c.0.send_damper(s, t_a_nm, flags)
        .map_or_else(from_client, |_| QRM_OK)
}

/// Sends a plate command answering `answers`: `u_m` at sim time `sim_time_ns`.
///
/// # Safety
/// As for `qrm_send_damper`.
#[no_mangle]
pub unsafe extern "C" fn qrm_send_road(
    client: *mut QrmClient,
    answers: *const SensorSample,
    sim_time_ns: u64,
    u_m: c_double,
    u_dot_m_s: c_double,
) -> c_int {
    if client.is_null() || answers.is_null() {
        return fail(QRM_ERR_ARGUMENT, "client and answers must not be NULL");
    }
    // SAFETY: checked non-null.
    let (c, s) = unsafe { (&mut *client, &*answers) };
    c.0.send_road(s, sim_time_ns, u_m, u_dot_m_s)
        .map_or_else(from_client, |_| QRM_OK)
}

/// Closes a connection (NULL is ignored).
///
/// # Safety
/// `client` comes from `qrm_connect` and is not used afterwards.
#[no_mangle]
pub unsafe extern "C" fn qrm_close(client: *mut QrmClient) {
    if !client.is_null() {
        // SAFETY: the pointer came from Box::into_raw in qrm_connect.
        drop(unsafe { Box::from_raw(client) });
    }
}

/// The calling thread's last error message ("" when none); valid until the
/// thread's next failing call.
#[no_mangle]
pub extern "C" fn qrm_last_error() -> *const c_char {
    LAST_ERROR.with(|e| e.borrow().as_ptr())
}
