//! SIGINT, SIGTERM and SIGHUP (a closed terminal or SSH connection) end a
//! run cleanly: the handler only sets a flag the step loop checks, so the
//! run folder is still written. SIGPIPE is ignored where a run must finish
//! whoever reads its output ([`ignore_sigpipe`]), and the `note!` and
//! `out!` macros write without panicking when that reader is gone.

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

/// A process that must finish its run (the plant) ignores SIGPIPE: a reader
/// of its output that goes away (`qrm plant | head -1`) costs it the output,
/// not the run. Its writes then fail with EPIPE, which `note!` and
/// `out!` ignore.
pub fn ignore_sigpipe() {
    // SAFETY: setting a signal's disposition to SIG_IGN is always sound.
    unsafe { libc::signal(libc::SIGPIPE, libc::SIG_IGN) };
}

/// `eprintln!` that never panics: a closed stderr loses the line, nothing else.
#[macro_export]
macro_rules! note {
    ($($arg:tt)*) => {{
        use std::io::Write as _;
        let _ = writeln!(std::io::stderr(), $($arg)*);
    }};
}

/// `print!` that never panics: a closed stdout loses the text, nothing else.
#[macro_export]
macro_rules! out {
    ($($arg:tt)*) => {{
        use std::io::Write as _;
        let mut o = std::io::stdout().lock();
        let _ = write!(o, $($arg)*);
        let _ = o.flush();
    }};
}
