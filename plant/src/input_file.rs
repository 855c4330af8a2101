//! Reading a user's input file: a regular file only, and no more of it than
//! a bound. A device (`/dev/zero`), a FIFO or a socket named as a scenario,
//! rover, drive or log file would otherwise read without end or block the
//! open forever.

use std::fs::File;
use std::io::{self, Read};
use std::path::Path;

/// The most a text input is read \[bytes\]: a scenario, rover, plant
/// config or phases file.
pub const MAX_TEXT_BYTES: u64 = 16 << 20;

/// The most a drive file is read \[bytes\]: about 1 h of 1 kHz rows of three
/// full-precision columns, several times over.
pub const MAX_DRIVE_FILE_BYTES: u64 = 1 << 30;

/// What a file is, in words, for a refusal (a link as such when its own
/// type is given, as `symlink_metadata` reads it).
pub fn kind_of(t: std::fs::FileType) -> &'static str {
    use std::os::unix::fs::FileTypeExt;
    if t.is_symlink() {
        "a symbolic link"
    } else if t.is_dir() {
        "a folder"
    } else if t.is_file() {
        "a regular file"
    } else if t.is_fifo() {
        "a FIFO"
    } else if t.is_char_device() {
        "a character device"
    } else if t.is_block_device() {
        "a block device"
    } else if t.is_socket() {
        "a socket"
    } else {
        "not a regular file"
    }
}

/// Opens `path` for reading if it is a regular file (a symbolic link to one
/// is followed); anything else is refused before a byte is read. The open
/// itself never blocks: a FIFO with no writer would hold it forever.
pub fn open_regular(path: &Path) -> io::Result<File> {
    use std::os::unix::fs::OpenOptionsExt;
    // O_NONBLOCK: only the open of a FIFO or device is affected; a regular
    // file reads the same with it.
    const O_NONBLOCK: i32 = 0o4000;
    let f = std::fs::OpenOptions::new()
        .read(true)
        .custom_flags(O_NONBLOCK)
        .open(path)?;
    let t = f.metadata()?.file_type();
    if !t.is_file() {
        return Err(io::Error::new(
            io::ErrorKind::InvalidInput,
            format!(
                "{} is {}: only a regular file is read",
                path.display(),
                kind_of(t)
            ),
        ));
    }
    Ok(f)
}

/// The text of the regular file `path`, refused if longer than
/// `max_bytes` or not UTF-8.
pub fn read_text(path: &Path, max_bytes: u64) -> io::Result<String> {
    String::from_utf8(read_bytes(path, max_bytes)?).map_err(|e| {
        io::Error::new(
            io::ErrorKind::InvalidData,
            format!("{} is not UTF-8 text ({})", path.display(), e.utf8_error()),
        )
    })
}

/// The bytes of the regular file `path`, refused if longer than `max_bytes`.
pub fn read_bytes(path: &Path, max_bytes: u64) -> io::Result<Vec<u8>> {
    let f = open_regular(path)?;
    let len = f.metadata()?.len();
    let too_long = |n: u64| {
        io::Error::new(
            io::ErrorKind::InvalidData,
            format!(
                "{} is {n} bytes: more than the {max_bytes} read of such a file",
                path.display()
            ),
        )
    };
    if len > max_bytes {
        return Err(too_long(len));
    }
    let mut bytes = Vec::with_capacity(len as usize);
    // A file that grows while it is read is still cut at the bound.
    f.take(max_bytes + 1).read_to_end(&mut bytes)?;
    if bytes.len() as u64 > max_bytes {
        return Err(too_long(bytes.len() as u64));
    }
    Ok(bytes)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_regular_files_of_bounded_size_are_read() {
        let err = read_text(Path::new("/dev/zero"), MAX_TEXT_BYTES).unwrap_err();
        assert!(
            err.to_string().contains("/dev/zero is a character device"),
            "{err}"
        );
        let err = read_text(Path::new("/"), MAX_TEXT_BYTES).unwrap_err();
        assert!(err.to_string().contains("is a folder"), "{err}");
        let dir = std::env::temp_dir().join(format!("qrm-input-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let fifo = dir.join("fifo");
        let c = std::ffi::CString::new(fifo.to_str().unwrap()).unwrap();
        extern "C" {
            fn mkfifo(path: *const std::ffi::c_char, mode: u32) -> i32;
        }
        // SAFETY: a valid C string.
        assert_eq!(unsafe { mkfifo(c.as_ptr(), 0o600) }, 0);
        // No writer: a plain open would block here for ever.
        let err = read_text(&fifo, MAX_TEXT_BYTES).unwrap_err();
        assert!(err.to_string().contains("is a FIFO"), "{err}");
        let big = dir.join("big.csv");
        std::fs::write(&big, vec![b'0'; 101]).unwrap();
        let err = read_text(&big, 100).unwrap_err();
        assert!(
            err.to_string().contains("101 bytes: more than the 100"),
            "{err}"
        );
        assert_eq!(read_text(&big, 101).unwrap().len(), 101);
        let _ = std::fs::remove_dir_all(&dir);
    }
}
