//! Every FMI entry point runs through here: a null instance is refused, and
//! a panic is caught before it crosses the C boundary, logged and turned
//! into `Error` (the instance marked failed).

use std::ffi::{c_char, c_void, CStr};
use std::panic::{catch_unwind, AssertUnwindSafe};

use crate::instance::{Instance, Status};

fn panic_text(payload: &(dyn std::any::Any + Send)) -> String {
    payload
        .downcast_ref::<&str>()
        .map(|s| s.to_string())
        .or_else(|| payload.downcast_ref::<String>().cloned())
        .unwrap_or_else(|| "a panic without a message".into())
}

/// Runs `f` on the instance behind `instance`.
///
/// # Safety
/// `instance` is null or a pointer this library returned from instantiate
/// and has not freed.
pub unsafe fn with_instance(
    instance: *mut c_void,
    function: &str,
    f: impl FnOnce(&mut Instance) -> Status,
) -> i32 {
    if instance.is_null() {
        return Status::Error as i32;
    }
    let inst = instance as *mut Instance;
    // SAFETY: the caller's contract; the borrow ends before the pointer is used again.
    match catch_unwind(AssertUnwindSafe(|| f(unsafe { &mut *inst }))) {
        Ok(status) => status as i32,
        Err(payload) => {
            // SAFETY: as above; the closure's borrow is over.
            let inst = unsafe { &mut *inst };
            inst.mark_failed();
            inst.refuse(
                function,
                Status::Error,
                &format!(
                    "internal error (a panic, caught): {}",
                    panic_text(payload.as_ref())
                ),
            ) as i32
        }
    }
}

/// Catches a panic in a call without an instance (instantiate).
pub fn without_instance<T>(fallback: T, f: impl FnOnce() -> T) -> T {
    catch_unwind(AssertUnwindSafe(f)).unwrap_or(fallback)
}

/// A C string argument, `None` when null or not UTF-8.
///
/// # Safety
/// `s` is null or a NUL-terminated string.
pub unsafe fn text<'a>(s: *const c_char) -> Option<&'a str> {
    if s.is_null() {
        return None;
    }
    // SAFETY: the caller's contract.
    unsafe { CStr::from_ptr(s) }.to_str().ok()
}

/// A C array argument as a slice (empty when `n` is 0, whatever the pointer).
///
/// # Safety
/// `p` points to `n` valid elements when `n > 0`.
pub unsafe fn slice<'a, T>(p: *const T, n: usize) -> Option<&'a [T]> {
    if n == 0 {
        return Some(&[]);
    }
    if p.is_null() {
        return None;
    }
    // SAFETY: the caller's contract.
    Some(unsafe { std::slice::from_raw_parts(p, n) })
}

/// A C output array as a mutable slice.
///
/// # Safety
/// `p` points to `n` writable elements when `n > 0`.
pub unsafe fn slice_mut<'a, T>(p: *mut T, n: usize) -> Option<&'a mut [T]> {
    if n == 0 {
        return Some(&mut []);
    }
    if p.is_null() {
        return None;
    }
    // SAFETY: the caller's contract.
    Some(unsafe { std::slice::from_raw_parts_mut(p, n) })
}

/// The value references and values of a getter or setter as slices
/// (`$get`: [`slice`] or [`slice_mut`]), or the call refused for a null
/// array. Expands inside an entry point's unsafe block, where the tool has
/// passed `$nvr` references and `$n` values.
macro_rules! arrays {
    ($i:ident, $f:expr, $vr:ident, $nvr:ident, $values:ident, $n:ident, $get:ident) => {{
        match (
            $crate::guard::slice($vr, $nvr),
            $crate::guard::$get($values, $n),
        ) {
            (Some(v), Some(x)) => (v, x),
            _ => {
                return $i.refuse(
                    $f,
                    $crate::instance::Status::Error,
                    "a null array with a count > 0",
                )
            }
        }
    }};
}
pub(crate) use arrays;

/// The resources folder from FMI 2's `fmuResourceLocation`, a `file:` URI
/// (`file:///a/b`, `file:/a/b`, `file://localhost/a/b`, percent-encoded).
pub fn path_of_uri(uri: &str) -> Option<std::path::PathBuf> {
    let rest = uri.strip_prefix("file:")?;
    let rest = rest
        .strip_prefix("//localhost")
        .or_else(|| rest.strip_prefix("//"))
        .unwrap_or(rest);
    let mut bytes = Vec::with_capacity(rest.len());
    let raw = rest.as_bytes();
    let mut i = 0;
    while i < raw.len() {
        if raw[i] == b'%' {
            if i + 2 >= raw.len() {
                return None;
            }
            let hex = std::str::from_utf8(&raw[i + 1..i + 3]).ok()?;
            bytes.push(u8::from_str_radix(hex, 16).ok()?);
            i += 3;
        } else {
            bytes.push(raw[i]);
            i += 1;
        }
    }
    let text = String::from_utf8(bytes).ok()?;
    Some(std::path::PathBuf::from(text))
}

#[cfg(test)]
mod tests {
    use super::path_of_uri;
    use std::path::PathBuf;

    #[test]
    fn resource_uris_become_paths() {
        for (uri, path) in [
            ("file:///tmp/x/resources", "/tmp/x/resources"),
            ("file:/tmp/x/resources/", "/tmp/x/resources/"),
            ("file://localhost/tmp/a%20b", "/tmp/a b"),
        ] {
            assert_eq!(path_of_uri(uri), Some(PathBuf::from(path)), "{uri}");
        }
        assert_eq!(path_of_uri("http://x/y"), None);
        assert_eq!(path_of_uri("file:///a%zz"), None);
    }
}

#[cfg(test)]
mod panic_tests {
    use super::with_instance;
    use crate::instance::{Instance, Logger, Phase};
    use std::ffi::{c_char, c_void, CStr};
    use std::sync::Mutex;

    static LOGGED: Mutex<Vec<String>> = Mutex::new(Vec::new());

    unsafe extern "C" fn logger(
        _env: *mut c_void,
        status: i32,
        _cat: *const c_char,
        msg: *const c_char,
    ) {
        // SAFETY: the library passes a NUL-terminated message.
        let text = unsafe { CStr::from_ptr(msg) }
            .to_string_lossy()
            .into_owned();
        LOGGED.lock().unwrap().push(format!("{status} {text}"));
    }

    /// A skyhook FMU's resources, as an export writes them.
    fn resources() -> std::path::PathBuf {
        let dir = std::env::temp_dir().join(format!("qrm-fmu-guard-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let manifest = qrm_fmi::Manifest {
            model: qrm_fmi::ModelKind::Skyhook,
            dt_s: 0.001,
            duration_s: 1.0,
            integrator: None,
            scenario: None,
            rover: None,
            skyhook: Some(qrm_fmi::manifest::SkyhookStarts {
                c_sky_n_s_m: 2000.0,
                max_torque_nm: 0.0,
                a_m: 0.4,
            }),
            starts: Default::default(),
        };
        std::fs::write(dir.join(qrm_fmi::manifest::MANIFEST), manifest.to_toml()).unwrap();
        let loaded = qrm_fmi::Loaded::open(&dir).unwrap();
        let xml = loaded.description.to_xml(qrm_fmi::FmiVersion::Fmi3);
        std::fs::write(dir.join(qrm_fmi::manifest::DESCRIPTION_COPY), xml).unwrap();
        dir
    }

    #[test]
    fn a_panic_becomes_error_with_its_message_logged() {
        let dir = resources();
        let token = qrm_fmi::Loaded::open(&dir).unwrap().description.token;
        let instance = Instance::new(
            "t",
            &token,
            &dir,
            Logger::Fmi3(Some(logger), std::ptr::null_mut()),
            false,
        )
        .unwrap();
        let ptr = Box::into_raw(Box::new(instance)) as *mut c_void;
        // SAFETY: a pointer made just above, freed below.
        let status = unsafe { with_instance(ptr, "fmi3DoStep", |_| panic!("boom in the model")) };
        assert_eq!(status, 3, "Error");
        // SAFETY: as above.
        let inst = unsafe { Box::from_raw(ptr as *mut Instance) };
        assert_eq!(inst.phase(), Phase::Failed);
        let logged = LOGGED.lock().unwrap().clone();
        assert!(
            logged
                .iter()
                .any(|l| l == "3 fmi3DoStep: internal error (a panic, caught): boom in the model"),
            "{logged:?}"
        );
        // A token of another export is refused.
        let other = Instance::new(
            "t",
            "{0}",
            &dir,
            Logger::Fmi3(None, std::ptr::null_mut()),
            false,
        );
        assert!(other.err().unwrap().contains("is not this FMU's"));
        let _ = std::fs::remove_dir_all(&dir);
    }
}
