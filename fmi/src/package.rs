//! The FMU file: a zip with modelDescription.xml at its root, the shared
//! library under `binaries/<platform>/<modelIdentifier>.so`, the model's
//! resources and documentation. Written here (deflate by flate2) rather than
//! through a zip crate: the format a writer needs is three small records.

use std::io::{self, Write};
use std::path::Path;

use flate2::write::DeflateEncoder;
use flate2::Compression;

/// One file of the package.
#[derive(Debug, Clone)]
pub struct Entry {
    /// Its path inside the zip, `/`-separated.
    pub name: String,
    /// Its bytes.
    pub bytes: Vec<u8>,
}

struct Written {
    name: String,
    crc: u32,
    compressed: u32,
    size: u32,
    offset: u32,
}

fn too_big(what: &str) -> io::Error {
    io::Error::new(
        io::ErrorKind::InvalidInput,
        format!("{what} is over 4 GiB, more than a zip without ZIP64 holds"),
    )
}

fn u32_of(n: usize, what: &str) -> io::Result<u32> {
    u32::try_from(n).map_err(|_| too_big(what))
}

/// 1980-01-01 00:00, the zip epoch: the same bytes for the same content.
const DOS_TIME: u16 = 0;
const DOS_DATE: u16 = (1 << 5) | 1;

/// The zip of `entries`, in their order, every one deflated.
pub fn zip(entries: &[Entry]) -> io::Result<Vec<u8>> {
    let mut out = Vec::new();
    let mut written = Vec::with_capacity(entries.len());
    for e in entries {
        let mut enc = DeflateEncoder::new(Vec::new(), Compression::default());
        enc.write_all(&e.bytes)?;
        let data = enc.finish()?;
        let w = Written {
            name: e.name.clone(),
            crc: crc32fast::hash(&e.bytes),
            compressed: u32_of(data.len(), &e.name)?,
            size: u32_of(e.bytes.len(), &e.name)?,
            offset: u32_of(out.len(), "the FMU")?,
        };
        let name_len = u16::try_from(e.name.len()).map_err(|_| too_big(&e.name))?;
        out.extend_from_slice(&0x0403_4b50u32.to_le_bytes());
        for v in [20u16, 0, 8, DOS_TIME, DOS_DATE] {
            out.extend_from_slice(&v.to_le_bytes());
        }
        for v in [w.crc, w.compressed, w.size] {
            out.extend_from_slice(&v.to_le_bytes());
        }
        out.extend_from_slice(&name_len.to_le_bytes());
        out.extend_from_slice(&0u16.to_le_bytes());
        out.extend_from_slice(e.name.as_bytes());
        out.extend_from_slice(&data);
        written.push(w);
    }
    let directory_at = u32_of(out.len(), "the FMU")?;
    for w in &written {
        out.extend_from_slice(&0x0201_4b50u32.to_le_bytes());
        // Made by: Unix (3), spec 2.0; needed 2.0; no flags; deflate.
        for v in [(3u16 << 8) | 20, 20, 0, 8, DOS_TIME, DOS_DATE] {
            out.extend_from_slice(&v.to_le_bytes());
        }
        for v in [w.crc, w.compressed, w.size] {
            out.extend_from_slice(&v.to_le_bytes());
        }
        let name_len = w.name.len() as u16;
        // Name length, extra, comment, disk, internal attributes.
        for v in [name_len, 0, 0, 0, 0] {
            out.extend_from_slice(&v.to_le_bytes());
        }
        // External attributes: a regular file, rw-r--r-- (rwxr-xr-x for the library).
        let mode: u32 = if w.name.ends_with(".so") {
            0o100755
        } else {
            0o100644
        };
        out.extend_from_slice(&(mode << 16).to_le_bytes());
        out.extend_from_slice(&w.offset.to_le_bytes());
        out.extend_from_slice(w.name.as_bytes());
    }
    let directory_len = u32_of(out.len(), "the FMU")? - directory_at;
    let count = u16::try_from(written.len()).map_err(|_| too_big("the file count"))?;
    out.extend_from_slice(&0x0605_4b50u32.to_le_bytes());
    for v in [0u16, 0, count, count] {
        out.extend_from_slice(&v.to_le_bytes());
    }
    out.extend_from_slice(&directory_len.to_le_bytes());
    out.extend_from_slice(&directory_at.to_le_bytes());
    out.extend_from_slice(&0u16.to_le_bytes());
    Ok(out)
}

/// Writes `bytes` to `path` whole or not at all (a temporary file beside it,
/// renamed into place).
pub fn write_file(path: &Path, bytes: &[u8]) -> io::Result<()> {
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "fmu".into());
    let tmp = path.with_file_name(format!(".{name}.{}.tmp", std::process::id()));
    let written = std::fs::write(&tmp, bytes).and_then(|_| std::fs::rename(&tmp, path));
    if written.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    written
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::io::Read;

    /// Reads the zip back with flate2 by its own records, as an unzip would.
    fn read_back(z: &[u8]) -> Vec<(String, Vec<u8>)> {
        let end = z.len() - 22;
        assert_eq!(&z[end..end + 4], &0x0605_4b50u32.to_le_bytes());
        let count = u16::from_le_bytes([z[end + 10], z[end + 11]]) as usize;
        let mut at = u32::from_le_bytes(z[end + 16..end + 20].try_into().unwrap()) as usize;
        let mut out = Vec::new();
        for _ in 0..count {
            let rd = |o: usize| u32::from_le_bytes(z[at + o..at + o + 4].try_into().unwrap());
            let csize = rd(20) as usize;
            let name_len = u16::from_le_bytes([z[at + 28], z[at + 29]]) as usize;
            let local = rd(42) as usize;
            let name = String::from_utf8(z[at + 46..at + 46 + name_len].to_vec()).unwrap();
            let data_at = local + 30 + name_len;
            let mut bytes = Vec::new();
            flate2::read::DeflateDecoder::new(&z[data_at..data_at + csize])
                .read_to_end(&mut bytes)
                .unwrap();
            assert_eq!(crc32fast::hash(&bytes), rd(16));
            out.push((name, bytes));
            at += 46 + name_len;
        }
        out
    }

    #[test]
    fn a_zip_reads_back_entry_by_entry() {
        let entries = vec![
            Entry {
                name: "modelDescription.xml".into(),
                bytes: b"<x/>".repeat(100),
            },
            Entry {
                name: "binaries/linux64/m.so".into(),
                bytes: (0..=255u8).cycle().take(5000).collect(),
            },
            Entry {
                name: "resources/empty".into(),
                bytes: Vec::new(),
            },
        ];
        let z = zip(&entries).unwrap();
        let back = read_back(&z);
        assert_eq!(back.len(), 3);
        for (e, (name, bytes)) in entries.iter().zip(back) {
            assert_eq!(e.name, name);
            assert_eq!(e.bytes, bytes);
        }
        assert_eq!(
            z,
            zip(&entries).unwrap(),
            "the same content, the same bytes"
        );
    }
}
