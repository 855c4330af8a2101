//! The FMU's log: the logger callbacks both versions call, printing each
//! message on stderr and keeping the last one for the error that follows it.
//!
//! The last message lives in a process-wide buffer of atomics: the watchdog
//! thread and the crash handler read it while the FMU's thread may be
//! stuck in (or dead inside) the FMU, without a lock to wait on.

use std::ffi::{c_char, c_int, c_void, CStr};
use std::sync::atomic::{AtomicBool, AtomicU8, AtomicUsize, Ordering};

/// Longest message kept \[bytes\]; the printed line is never cut.
const KEPT: usize = 512;

static LAST: [AtomicU8; KEPT] = [const { AtomicU8::new(0) }; KEPT];
static LAST_LEN: AtomicUsize = AtomicUsize::new(0);
/// Print messages of status OK too (the FMU's debug log), not only warnings and worse.
static VERBOSE: AtomicBool = AtomicBool::new(false);

/// Prints the FMU's OK-status messages too; warnings and errors always are.
pub fn set_verbose(on: bool) {
    VERBOSE.store(on, Ordering::Relaxed);
}

/// The FMU's last logged message, if it logged any.
pub fn last_message() -> Option<String> {
    let bytes = last_bytes();
    (!bytes.is_empty()).then(|| String::from_utf8_lossy(&bytes).into_owned())
}

/// The last message's bytes (also what the crash handler writes).
pub(crate) fn last_bytes() -> Vec<u8> {
    let n = LAST_LEN.load(Ordering::Acquire).min(KEPT);
    LAST[..n]
        .iter()
        .map(|b| b.load(Ordering::Relaxed))
        .collect()
}

/// Copies `n` bytes of the last message into `out` without allocating (the
/// crash handler's use); returns how many.
pub(crate) fn copy_last(out: &mut [u8]) -> usize {
    let n = LAST_LEN.load(Ordering::Acquire).min(KEPT).min(out.len());
    for (o, b) in out.iter_mut().zip(LAST.iter()).take(n) {
        *o = b.load(Ordering::Relaxed);
    }
    n
}

fn keep(message: &[u8]) {
    let n = message.len().min(KEPT);
    LAST_LEN.store(0, Ordering::Release);
    for (slot, b) in LAST.iter().zip(message) {
        slot.store(*b, Ordering::Relaxed);
    }
    LAST_LEN.store(n, Ordering::Release);
}

/// Forgets the last message (a new instance starts with none).
pub(crate) fn clear() {
    LAST_LEN.store(0, Ordering::Release);
}

/// Status names as FMI writes them, 0..=5.
const STATUS: [&str; 6] = ["OK", "Warning", "Discard", "Error", "Fatal", "Pending"];

/// One message from the FMU: kept, and printed when it is not mere debug chatter.
fn record(prefix: &str, instance: &[u8], status: c_int, category: &[u8], message: &[u8]) {
    keep(message);
    if status == 0 && !VERBOSE.load(Ordering::Relaxed) {
        return;
    }
    let status = usize::try_from(status)
        .ok()
        .and_then(|s| STATUS.get(s))
        .map_or_else(|| format!("status {status}"), |s| format!("{prefix}{s}"));
    // FMI 3's logger gets no instance name: the process runs one instance.
    let who = match String::from_utf8_lossy(instance) {
        name if name.is_empty() => "fmu".to_string(),
        name => format!("fmu {name}"),
    };
    eprintln!(
        "{who} [{status}] {}: {}",
        String::from_utf8_lossy(category),
        String::from_utf8_lossy(message)
    );
}

fn bytes<'a>(s: *const c_char) -> &'a [u8] {
    if s.is_null() {
        return b"";
    }
    // SAFETY: the FMU hands NUL-terminated strings valid for the call.
    unsafe { CStr::from_ptr(s) }.to_bytes()
}

/// What the C shim calls with the formatted FMI 2 message.
unsafe extern "C" fn fmi2_sink(
    _env: *mut c_void,
    instance: *const c_char,
    status: c_int,
    category: *const c_char,
    message: *const c_char,
) {
    // A panic must not unwind into the FMU's C frames.
    let _ = std::panic::catch_unwind(|| {
        record(
            "fmi2",
            bytes(instance),
            status,
            bytes(category),
            bytes(message),
        )
    });
}

/// The FMI 3 `fmi3LogMessageCallback` (not variadic: the FMU formats).
pub(crate) unsafe extern "C" fn fmi3_logger(
    _env: *mut c_void,
    status: c_int,
    category: *const c_char,
    message: *const c_char,
) {
    let _ =
        std::panic::catch_unwind(|| record("fmi3", b"", status, bytes(category), bytes(message)));
}

/// The FMI 2 logger's C signature, variadic (`fmi2CallbackLogger`).
pub(crate) type Fmi2Logger =
    unsafe extern "C" fn(*mut c_void, *const c_char, c_int, *const c_char, *const c_char, ...);

type Fmi2Sink =
    unsafe extern "C" fn(*mut c_void, *const c_char, c_int, *const c_char, *const c_char);

extern "C" {
    fn qrm_fmi2_set_sink(sink: Fmi2Sink);
    fn qrm_fmi2_logger(
        env: *mut c_void,
        instance: *const c_char,
        status: c_int,
        category: *const c_char,
        message: *const c_char,
        ...
    );
}

/// The FMI 2 logger to hand the FMU: the C shim, its sink pointed here.
pub(crate) fn fmi2_logger() -> Fmi2Logger {
    // SAFETY: stores a function pointer in the shim's static; idempotent.
    unsafe { qrm_fmi2_set_sink(fmi2_sink) };
    qrm_fmi2_logger
}

/// Tests that make an FMU log hold this: the last message is the process's.
#[cfg(test)]
pub(crate) static LOGGING_TESTS: std::sync::Mutex<()> = std::sync::Mutex::new(());

#[cfg(test)]
mod tests {
    use super::*;

    /// The shim formats `%` arguments as printf does (one test owns the
    /// process-wide buffer: the others never log).
    #[test]
    fn the_fmi2_shim_formats_and_keeps_the_message() {
        let _alone = LOGGING_TESTS.lock().unwrap_or_else(|e| e.into_inner());
        let logger = fmi2_logger();
        // SAFETY: NUL-terminated literals and a matching argument list.
        unsafe {
            logger(
                std::ptr::null_mut(),
                c"inst".as_ptr(),
                3,
                c"logStatusError".as_ptr(),
                c"step %d of %s: %.2f".as_ptr(),
                7 as c_int,
                c"doStep".as_ptr(),
                1.5f64,
            );
        }
        assert_eq!(last_message().as_deref(), Some("step 7 of doStep: 1.50"));
        let mut buf = [0u8; 4];
        assert_eq!(copy_last(&mut buf), 4);
        assert_eq!(&buf, b"step");
        let long = "x".repeat(3000) + "\0";
        // SAFETY: as above; the message is NUL-terminated.
        unsafe {
            logger(
                std::ptr::null_mut(),
                std::ptr::null(),
                0,
                std::ptr::null(),
                long.as_ptr().cast(),
            );
        }
        assert_eq!(last_bytes().len(), KEPT);
        clear();
        assert_eq!(last_message(), None);
    }
}
