//! An HdrHistogram interval-log reader written from the format's
//! description, independent of the hdrhistogram crate that wrote the log:
//! base64, the V2 compressed envelope (cookie 0x1c849304 | word size,
//! length, zlib), the V2 header (cookie 0x1c849303 | word size, payload
//! length, normalizing offset, significant digits, lowest, highest, ratio)
//! and ZigZag LEB128 counts where a negative value is a run of zeros.

use std::io::Read;

/// One decoded histogram entry.
#[derive(Debug)]
pub struct Entry {
    pub tag: String,
    pub start_s: f64,
    pub length_s: f64,
    pub max: f64,
    pub significant_digits: i32,
    pub lowest: i64,
    pub highest: i64,
    pub total_count: u64,
}

fn base64(s: &str) -> Vec<u8> {
    let val = |c: u8| match c {
        b'A'..=b'Z' => c - b'A',
        b'a'..=b'z' => c - b'a' + 26,
        b'0'..=b'9' => c - b'0' + 52,
        b'+' => 62,
        b'/' => 63,
        _ => panic!("not base64: {c}"),
    } as u32;
    let bytes: Vec<u8> = s.bytes().filter(|&c| c != b'=').collect();
    let mut out = Vec::new();
    for chunk in bytes.chunks(4) {
        let mut acc = 0u32;
        for (i, &c) in chunk.iter().enumerate() {
            acc |= val(c) << (18 - 6 * i);
        }
        for i in 0..chunk.len() - 1 {
            out.push((acc >> (16 - 8 * i)) as u8);
        }
    }
    out
}

fn be32(b: &[u8], at: usize) -> u32 {
    u32::from_be_bytes(b[at..at + 4].try_into().unwrap())
}

fn be64(b: &[u8], at: usize) -> u64 {
    u64::from_be_bytes(b[at..at + 8].try_into().unwrap())
}

/// Decodes every `Tag=...` entry of an interval log.
pub fn read(text: &str) -> Vec<Entry> {
    let mut out = Vec::new();
    for line in text
        .lines()
        .filter(|l| !l.starts_with('#') && !l.starts_with("\"StartTimestamp\"") && !l.is_empty())
    {
        let (tag, rest) = match line.strip_prefix("Tag=") {
            Some(r) => {
                let (t, rest) = r.split_once(',').unwrap();
                (t.to_string(), rest)
            }
            None => (String::new(), line),
        };
        let f: Vec<&str> = rest.split(',').collect();
        let raw = base64(f[3]);
        assert_eq!(be32(&raw, 0) & !0xf0, 0x1c84_9304, "compressed cookie");
        let len = be32(&raw, 4) as usize;
        let mut plain = Vec::new();
        flate2::read::ZlibDecoder::new(&raw[8..8 + len])
            .read_to_end(&mut plain)
            .unwrap();
        assert_eq!(be32(&plain, 0) & !0xf0, 0x1c84_9303, "V2 cookie");
        let payload_len = be32(&plain, 4) as usize;
        let significant_digits = be32(&plain, 12) as i32;
        let lowest = be64(&plain, 16) as i64;
        let highest = be64(&plain, 24) as i64;
        let (mut i, mut total) = (40usize, 0u64);
        while i < 40 + payload_len {
            // LEB128 of up to 9 bytes; the ninth carries 8 bits.
            let (mut v, mut shift) = (0u64, 0);
            loop {
                let b = plain[i];
                i += 1;
                if shift == 56 {
                    v |= (b as u64) << 56;
                    break;
                }
                v |= ((b & 0x7f) as u64) << shift;
                if b & 0x80 == 0 {
                    break;
                }
                shift += 7;
            }
            let n = ((v >> 1) as i64) ^ -((v & 1) as i64);
            // A negative value is a run of empty counters.
            if n > 0 {
                total += n as u64;
            }
        }
        out.push(Entry {
            tag,
            start_s: f[0].parse().unwrap(),
            length_s: f[1].parse().unwrap(),
            max: f[2].parse().unwrap(),
            significant_digits,
            lowest,
            highest,
            total_count: total,
        });
    }
    out
}
