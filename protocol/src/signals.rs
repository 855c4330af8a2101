//! SIGINT, SIGTERM and SIGHUP (a closed terminal or SSH connection) end a
//! run cleanly: the handler only sets a flag the step loop checks, so the
//! run folder is still written.

use std::sync::atomic::{AtomicBool, AtomicI32, Ordering};

static STOP: AtomicBool = AtomicBool::new(false);
static SIGNAL: AtomicI32 = AtomicI32::new(0);

extern "C" fn on_signal(sig: libc::c_int) {
    SIGNAL.store(sig, Ordering::SeqCst);
    STOP.store(true, Ordering::SeqCst);
}

/// Installs the handlers (once per process) and returns the stop flag.
pub fn install() -> &'static AtomicBool {
    for sig in [libc::SIGINT, libc::SIGTERM, libc::SIGHUP] {
        // SAFETY: the handler only touches atomics, which is async-signal-safe.
        unsafe {
            let mut act: libc::sigaction = std::mem::zeroed();
            act.sa_sigaction = on_signal as *const () as usize;
            libc::sigemptyset(&mut act.sa_mask);
            act.sa_flags = libc::SA_RESTART;
            libc::sigaction(sig, &act, std::ptr::null_mut());
        }
    }
    &STOP
}

/// The signal that set the flag, if any (`SIGINT`, `SIGTERM`, `SIGHUP`).
pub fn received() -> Option<&'static str> {
    match SIGNAL.load(Ordering::SeqCst) {
        0 => None,
        s if s == libc::SIGINT => Some("SIGINT"),
        s if s == libc::SIGTERM => Some("SIGTERM"),
        s if s == libc::SIGHUP => Some("SIGHUP"),
        _ => Some("signal"),
    }
}
