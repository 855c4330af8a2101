//! Files written safely: through a temporary name and a rename, never
//! through a symbolic link planted where a run file goes. A leaf: the flight
//! log, the run folder and the exports all write this way.

use std::io;
use std::path::{Path, PathBuf};

/// A temporary name beside `path`, unique to this process.
pub fn temp_path(path: &Path) -> PathBuf {
    let mut name = path.file_name().unwrap_or_default().to_os_string();
    name.push(format!(".tmp-{}", std::process::id()));
    path.with_file_name(name)
}

/// Opens `path` as `opts` say, never through a symbolic link at its end: a
/// link planted where a run file goes would make the writer (often root)
/// write, or create, wherever it points. A link is refused by name.
pub fn open_no_follow(path: &Path, opts: &mut std::fs::OpenOptions) -> io::Result<std::fs::File> {
    use std::os::unix::fs::OpenOptionsExt;
    opts.custom_flags(libc::O_NOFOLLOW)
        .open(path)
        .map_err(|e| match e.raw_os_error() {
            Some(libc::ELOOP) => io::Error::other(format!(
                "{} is a symbolic link: refused, nothing is written through it (remove the link)",
                path.display()
            )),
            _ => e,
        })
}

/// Creates the temporary file of `path` ([`temp_path`]) as a new file of
/// this process's: one left by a killed run is removed first, and a link
/// or anything else planted under that name is never written through.
pub fn create_temp(path: &Path) -> io::Result<(PathBuf, std::fs::File)> {
    let t = temp_path(path);
    let create = || open_no_follow(&t, std::fs::OpenOptions::new().write(true).create_new(true));
    let file = match create() {
        Err(e) if e.kind() == io::ErrorKind::AlreadyExists => {
            std::fs::remove_file(&t)?;
            create()?
        }
        other => other?,
    };
    Ok((t, file))
}

/// Writes `bytes` to `path` through a temporary file and a rename.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> io::Result<()> {
    use std::io::Write;
    let (t, mut f) = create_temp(path)?;
    let r = f.write_all(bytes).and_then(|_| {
        drop(f);
        std::fs::rename(&t, path)
    });
    if r.is_err() {
        let _ = std::fs::remove_file(&t);
    }
    r
}
