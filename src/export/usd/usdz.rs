//! The `.usdz` package: a zip archive whose entries are stored
//! uncompressed with their data 64-byte aligned (the USDZ spec), the root
//! layer first.

use std::io::{Cursor, Write};

use zip::write::SimpleFileOptions;
use zip::{CompressionMethod, DateTime, ZipWriter};

use crate::error::{Error, Result};

/// Data alignment the USDZ spec asks of every entry.
pub const ALIGNMENT: u16 = 64;

/// A package of `entries` (name, bytes), in order; the first is the root layer.
pub fn package(entries: &[(&str, &[u8])]) -> Result<Vec<u8>> {
    let err = |e: &dyn std::fmt::Display| Error::Usage(format!("internal: usdz packaging: {e}"));
    let mut zip = ZipWriter::new(Cursor::new(Vec::new()));
    // Fixed timestamp: the same avatar gives the same bytes.
    let options = SimpleFileOptions::default()
        .compression_method(CompressionMethod::Stored)
        .last_modified_time(DateTime::default())
        .large_file(false)
        .with_alignment(ALIGNMENT);
    for (name, data) in entries {
        if data.len() >= u32::MAX as usize {
            return Err(Error::Usage(format!(
                "usdz entry '{name}' is {} bytes; a package entry must stay below 4 GiB",
                data.len()
            )));
        }
        zip.start_file(*name, options).map_err(|e| err(&e))?;
        zip.write_all(data).map_err(|e| err(&e))?;
    }
    let cursor = zip.finish().map_err(|e| err(&e))?;
    Ok(cursor.into_inner())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Local headers parsed by hand, so the check does not trust the zip crate.
    fn entries(bytes: &[u8]) -> Vec<(String, usize, usize, u16, u32)> {
        let u16at = |o: usize| u16::from_le_bytes([bytes[o], bytes[o + 1]]);
        let u32at = |o: usize| u32::from_le_bytes(bytes[o..o + 4].try_into().unwrap());
        let mut out = Vec::new();
        let mut o = 0;
        while u32at(o) == 0x0403_4b50 {
            let method = u16at(o + 8);
            let flags = u16at(o + 6) as u32;
            let size = u32at(o + 18) as usize;
            let n = u16at(o + 26) as usize;
            let m = u16at(o + 28) as usize;
            let name = String::from_utf8(bytes[o + 30..o + 30 + n].to_vec()).unwrap();
            let data = o + 30 + n + m;
            out.push((name, data, size, method, flags));
            o = data + size;
        }
        out
    }

    #[test]
    fn package_stores_entries_uncompressed_at_64_byte_offsets() {
        let a = b"#usda 1.0\n".repeat(7);
        let b = vec![7u8; 1000];
        let bytes = package(&[("body.usda", &a), ("tex/skin.png", &b)]).unwrap();
        let e = entries(&bytes);
        assert_eq!(e.len(), 2);
        assert_eq!(e[0].0, "body.usda");
        for (name, data, size, method, flags) in &e {
            assert_eq!(data % 64, 0, "{name} data at {data}");
            assert_eq!(*method, 0, "{name} compressed");
            assert_eq!(flags & 0x8, 0, "{name} uses a data descriptor");
            let want: &[u8] = if name == "body.usda" { &a } else { &b };
            assert_eq!(&bytes[*data..data + size], want);
        }
    }

    #[test]
    fn package_is_deterministic() {
        let a = b"x".repeat(100);
        assert_eq!(
            package(&[("a.usda", &a)]).unwrap(),
            package(&[("a.usda", &a)]).unwrap()
        );
    }
}
