//! This process's iceoryx2 configuration, chosen once and never from the
//! working folder, and the checks around iceoryx2's set-up: folders of
//! another user, files another process broke, a set-up that hangs.

use std::fmt;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use iceoryx2::config::Config;
use iceoryx2::prelude::{FilePath, SemanticString};

use super::error::ServiceError;

pub(crate) fn iox<E: fmt::Debug>(what: impl Into<String>) -> impl FnOnce(E) -> ServiceError {
    let what = what.into();
    move |e| match permission_problem(iox_config()) {
        // iceoryx2 often says only "InternalError" when the cause is a
        // folder or file of another user: look, and say which.
        Some(detail) => ServiceError::Permission {
            what,
            detail: format!("{detail} (iceoryx2 said {e:?})"),
        },
        None => ServiceError::Iceoryx {
            what,
            detail: format!("{e:?}"),
        },
    }
}

/// The iceoryx2 configuration of this process and where it came from.
static IOX_CONFIG: OnceLock<(Config, String)> = OnceLock::new();

/// Chooses this process's iceoryx2 configuration: the built-in default
/// (`None`), or `file`. Never a file that happens to be in the working
/// directory or the user's folders, which iceoryx2's own global
/// configuration would pick up. Call it before the first node; a second
/// call with another choice is refused.
pub fn use_iox_config(file: Option<&Path>) -> Result<(), ServiceError> {
    let chosen = match file {
        None => (Config::default(), "built-in".to_string()),
        Some(path) => {
            let fail = |detail: String| ServiceError::IoxConfig {
                path: path.to_path_buf(),
                detail,
            };
            // Read first, so a missing or unreadable file is named plainly.
            std::fs::read_to_string(path).map_err(|e| fail(e.to_string()))?;
            let config = config_file(path).map_err(fail)?;
            (config, path.display().to_string())
        }
    };
    let label = chosen.1.clone();
    let now = IOX_CONFIG.get_or_init(|| chosen);
    if now.1 != label {
        return Err(ServiceError::IoxConfig {
            path: PathBuf::from(label),
            detail: format!(
                "this process already uses the iceoryx2 configuration `{}`",
                now.1
            ),
        });
    }
    Ok(())
}

fn config_file(path: &Path) -> Result<Config, String> {
    let file = FilePath::new(path.as_os_str().as_encoded_bytes())
        .map_err(|e| format!("not a usable path ({e:?})"))?;
    Config::from_file(&file).map_err(|e| format!("{e:?}"))
}

/// This process's iceoryx2 configuration (the built-in one unless
/// [`use_iox_config`] chose a file).
pub fn iox_config() -> &'static Config {
    &IOX_CONFIG
        .get_or_init(|| (Config::default(), "built-in".to_string()))
        .0
}

/// Where this process's iceoryx2 configuration came from: `built-in` or the file.
pub fn iox_config_source() -> &'static str {
    &IOX_CONFIG
        .get_or_init(|| (Config::default(), "built-in".to_string()))
        .1
}

/// iceoryx2's root folder for `config`, e.g. `/tmp/iceoryx2/`.
pub fn iox_root(config: &Config) -> PathBuf {
    PathBuf::from(config.global.root_path().to_string())
}

/// A folder or file of iceoryx2's that this process may not write, with
/// its owner: the usual cause of iceoryx2's bare `InternalError`.
pub fn permission_problem(config: &Config) -> Option<String> {
    use std::os::unix::fs::MetadataExt;
    let root = iox_root(config);
    let me = unsafe { libc::geteuid() };
    let mut paths = vec![root.clone(), root.join("nodes"), root.join("services")];
    for dir in [root.join("services"), root.join("nodes")] {
        if let Ok(entries) = std::fs::read_dir(&dir) {
            paths.extend(entries.flatten().map(|e| e.path()).take(256));
        }
    }
    for path in paths {
        let Ok(meta) = std::fs::metadata(&path) else {
            continue;
        };
        let mode = if meta.is_dir() {
            libc::W_OK | libc::X_OK
        } else {
            libc::R_OK | libc::W_OK
        };
        let Ok(c) = std::ffi::CString::new(path.as_os_str().as_encoded_bytes()) else {
            continue;
        };
        // SAFETY: a NUL-terminated path.
        if unsafe { libc::access(c.as_ptr(), mode) } != 0 {
            return Some(format!(
                "{} belongs to uid {} (mode {:o}) and this process (uid {me}) may not {} it: every \
                 process of one setup must run as the same user, or give this one its own iceoryx2 \
                 root with --iox-config FILE ([global] root-path)",
                path.display(),
                meta.uid(),
                meta.mode() & 0o7777,
                if meta.is_dir() { "create files in" } else { "open" }
            ));
        }
    }
    None
}

/// Refuses iceoryx2's root folder, or its `nodes` or `services` folder,
/// where another user than this process's (and root) owns it.
pub fn check_root_owner(config: &Config) -> Result<(), ServiceError> {
    use std::os::unix::fs::MetadataExt;
    // SAFETY: geteuid cannot fail.
    let me = unsafe { libc::geteuid() };
    let root = iox_root(config);
    for path in [root.clone(), root.join("nodes"), root.join("services")] {
        // Not followed: a link is judged by its own owner.
        let Ok(meta) = std::fs::symlink_metadata(&path) else {
            continue;
        };
        if meta.uid() != me && meta.uid() != 0 {
            return Err(ServiceError::ForeignRoot {
                path,
                owner: meta.uid(),
                mode: meta.mode() & 0o7777,
                my_uid: me,
            });
        }
    }
    Ok(())
}

/// The longest an iceoryx2 set-up (a node, an instance's services) may
/// take: it is milliseconds, and one that hangs (a management file of
/// iceoryx2's truncated by another user, read in a loop) would otherwise
/// hold the process silently for ever.
pub const SETUP_LIMIT: std::time::Duration = std::time::Duration::from_secs(15);

/// iceoryx2's files of this process's configuration that another process
/// may have broken: in `/dev/shm` under its prefix, empty, not this user's,
/// or writable by every user (iceoryx2 0.10 makes its node management file
/// so), with their size, owner and mode.
pub fn suspect_files(config: &Config) -> Vec<String> {
    use std::os::unix::fs::MetadataExt;
    // SAFETY: geteuid cannot fail.
    let me = unsafe { libc::geteuid() };
    let prefix = config.global.prefix.to_string();
    let Ok(entries) = std::fs::read_dir("/dev/shm") else {
        return Vec::new();
    };
    let mut out: Vec<String> = entries
        .flatten()
        .filter(|e| e.file_name().to_string_lossy().starts_with(&prefix))
        .filter_map(|e| {
            let m = std::fs::symlink_metadata(e.path()).ok()?;
            let open_to_all = m.mode() & 0o002 != 0;
            (m.len() == 0 || m.uid() != me || !m.is_file() || open_to_all).then(|| {
                format!(
                    "{} ({} bytes, uid {}, mode {:o})",
                    e.path().display(),
                    m.len(),
                    m.uid(),
                    m.mode() & 0o7777
                )
            })
        })
        .collect();
    out.sort();
    out
}

/// Runs the iceoryx2 set-up `what`; past [`SETUP_LIMIT`] the process says
/// which files may be broken and exits with status 2 (the call cannot be
/// cancelled, and a process that waits on it forever tells nobody).
pub(crate) fn guarded<T>(what: &str, setup: impl FnOnce() -> T) -> T {
    let (done, finished) = std::sync::mpsc::channel::<()>();
    let what = what.to_string();
    let watch = std::thread::Builder::new()
        .name("qrm-iox-setup".into())
        .spawn(move || {
            if let Err(std::sync::mpsc::RecvTimeoutError::Timeout) =
                finished.recv_timeout(SETUP_LIMIT)
            {
                let config = iox_config();
                let suspects = suspect_files(config);
                eprintln!(
                    "ServiceError::Stalled: {what} has not finished in {} s: one of iceoryx2's \
                     files is likely broken (truncated or changed by another process): {}; \
                     with no iceoryx2 process of this setup running, remove them, or give this \
                     one its own iceoryx2 root with --iox-config FILE",
                    SETUP_LIMIT.as_secs(),
                    if suspects.is_empty() {
                        format!(
                            "none under /dev/shm/{}* is empty or another user's; look under {}",
                            config.global.prefix,
                            iox_root(config).display()
                        )
                    } else {
                        suspects.join(", ")
                    }
                );
                std::process::exit(2);
            }
        });
    let v = setup();
    drop(done);
    if let Ok(w) = watch {
        let _ = w.join();
    }
    v
}
