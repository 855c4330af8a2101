//! The C ABI of the qrm-hil client: connect, wait for a sample, send a
//! command answering it, close; and live tuning (`qrm_tuner_*`). `include/qrm_client.h` declares it, with
//! static asserts on every payload size and offset; a test compiles a C
//! program against it and checks the offsets against the Rust layout.
//!
//! Every function returns a `qrm_status`; on an error, `qrm_last_error()`
//! gives a message for the calling thread.

use std::cell::RefCell;
use std::ffi::{c_char, c_double, c_int, CStr, CString};
use std::time::Duration;

use qrm_clients::{ClientError, PlantClient, SampleWait, TuneError, Tuner};
use qrm_protocol::params::{ParamRequest, ParamResponse};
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
/// The plant refused a tuning request (the response's `reason` says why).
pub const QRM_ERR_REFUSED: c_int = 8;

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

/// An opaque live-tuning connection (`qrm_tuner` in C).
pub struct QrmTuner(Tuner);

fn from_tuner(e: TuneError) -> c_int {
    let code = match e {
        TuneError::NoPlant { .. } => QRM_ERR_NO_PLANT,
        TuneError::Timeout(_) => QRM_ERR_TIMEOUT,
        TuneError::Refused(_) => QRM_ERR_REFUSED,
        _ => QRM_ERR_TRANSPORT,
    };
    fail(code, e)
}

fn text<'a>(p: *const c_char, what: &str) -> Result<&'a str, c_int> {
    if p.is_null() {
        return Err(fail(QRM_ERR_ARGUMENT, format!("{what} must not be NULL")));
    }
    // SAFETY: checked non-null; the caller promises NUL termination.
    (unsafe { CStr::from_ptr(p) })
        .to_str()
        .map_err(|_| fail(QRM_ERR_ARGUMENT, format!("{what} is not UTF-8")))
}

/// Opens the `params` service of `instance`, waiting up to `timeout_s` for
/// its plant; each request then waits up to `timeout_s` for its answer.
///
/// # Safety
/// `instance` is a NUL-terminated string; `out` points to writable storage.
#[no_mangle]
pub unsafe extern "C" fn qrm_tuner_open(
    instance: *const c_char,
    timeout_s: c_double,
    out: *mut *mut QrmTuner,
) -> c_int {
    if out.is_null() {
        return fail(QRM_ERR_ARGUMENT, "out must not be NULL");
    }
    let name = match text(instance, "instance") {
        Ok(n) => n,
        Err(c) => return c,
    };
    let timeout = match duration("timeout_s", timeout_s) {
        Ok(t) => t,
        Err(c) => return c,
    };
    match Tuner::connect(name, timeout) {
        Ok(t) => {
            // SAFETY: checked non-null.
            unsafe { *out = Box::into_raw(Box::new(QrmTuner(t))) };
            QRM_OK
        }
        Err(e) => from_tuner(e),
    }
}

/// Sends `req` and stores the answer in `out` (when not NULL): QRM_OK if
/// accepted, QRM_ERR_REFUSED if refused.
fn tune(t: *mut QrmTuner, req: ParamRequest, out: *mut ParamResponse) -> c_int {
    if t.is_null() {
        return fail(QRM_ERR_ARGUMENT, "tuner must not be NULL");
    }
    // SAFETY: checked non-null; the caller owns the tuner.
    let r = match unsafe { &mut *t }.0.request(req) {
        Ok(r) => r,
        Err(e) => return from_tuner(e),
    };
    if !out.is_null() {
        // SAFETY: checked non-null; ParamResponse is the C struct's twin.
        unsafe { *out = r };
    }
    if r.ok() {
        QRM_OK
    } else {
        fail(QRM_ERR_REFUSED, r.reason())
    }
}

/// Changes `name` to `value` from the plant's next step boundary (flags:
/// `QRM_ALLOW_LOOSER` or 0); `out` (may be NULL) gets the answer, with the
/// step the change acts from.
///
/// # Safety
/// `tuner` comes from `qrm_tuner_open`; `name` is NUL-terminated; `out` is
/// NULL or points to a `qrm_param_response_v2`.
#[no_mangle]
pub unsafe extern "C" fn qrm_tuner_set(
    tuner: *mut QrmTuner,
    name: *const c_char,
    value: c_double,
    flags: u32,
    out: *mut ParamResponse,
) -> c_int {
    match text(name, "name") {
        Ok(n) => tune(tuner, ParamRequest::set(n, value, flags, 0), out),
        Err(c) => c,
    }
}

/// The current value of `name`, with its unit and range, into `out`.
///
/// # Safety
/// As for `qrm_tuner_set`.
#[no_mangle]
pub unsafe extern "C" fn qrm_tuner_get(
    tuner: *mut QrmTuner,
    name: *const c_char,
    out: *mut ParamResponse,
) -> c_int {
    match text(name, "name") {
        Ok(n) => tune(tuner, ParamRequest::get(n, 0), out),
        Err(c) => c,
    }
}

/// Closes a tuning connection (NULL is ignored).
///
/// # Safety
/// `tuner` comes from `qrm_tuner_open` and is not used afterwards.
#[no_mangle]
pub unsafe extern "C" fn qrm_tuner_close(tuner: *mut QrmTuner) {
    if !tuner.is_null() {
        // SAFETY: the pointer came from Box::into_raw in qrm_tuner_open.
        drop(unsafe { Box::from_raw(tuner) });
    }
}

/// The calling thread's last error message ("" when none); valid until the
/// thread's next failing call.
#[no_mangle]
pub extern "C" fn qrm_last_error() -> *const c_char {
    LAST_ERROR.with(|e| e.borrow().as_ptr())
}
