//! Zip containers of torch `.pth` files, read with the `zip` crate over a byte slice (a
//! memory map): the central directory (zip64 included) gives each entry's raw data range,
//! so stored (uncompressed) entries, which torch writes, are read in place.
//! Every range is checked against the slice with checked arithmetic.

use std::collections::BTreeMap;
use std::io::{Cursor, Write};
use std::ops::Range;

/// One archive member.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ZipEntry {
    pub name: String,
    /// 0 = stored, 8 = deflate, ...
    pub method: u16,
    pub compressed_size: u64,
    pub uncompressed_size: u64,
    /// Byte range of the (compressed) data in the archive, inside the slice given to
    /// [`ZipIndex::parse`].
    pub data: Range<usize>,
}

/// Central-directory listing of an archive.
#[derive(Debug, Clone, Default)]
pub struct ZipIndex {
    pub entries: BTreeMap<String, ZipEntry>,
}

impl ZipIndex {
    /// Read the central directory and each entry's local header. Errors are plain
    /// strings; the caller adds the file name.
    pub fn parse(b: &[u8]) -> Result<ZipIndex, String> {
        let trunc = |e: zip::result::ZipError| format!("truncated or corrupt ({e})");
        let mut archive = zip::ZipArchive::new(Cursor::new(b)).map_err(trunc)?;
        let mut entries = BTreeMap::new();
        for i in 0..archive.len() {
            let f = archive.by_index_raw(i).map_err(trunc)?;
            let name = f.name().to_string();
            if f.encrypted() {
                return Err(format!("entry `{name}` is encrypted"));
            }
            #[allow(deprecated)]
            let method = f.compression().to_u16();
            let (start, csize) = (f.data_start(), f.compressed_size());
            let data = start
                .checked_add(csize)
                .filter(|&end| end <= b.len() as u64)
                .map(|end| start as usize..end as usize)
                .ok_or_else(|| format!("truncated or corrupt (data of `{name}` runs past the end of the file)"))?;
            entries.insert(
                name.clone(),
                ZipEntry {
                    name,
                    method,
                    compressed_size: csize,
                    uncompressed_size: f.size(),
                    data,
                },
            );
        }
        Ok(ZipIndex { entries })
    }
}

/// CRC-32 (IEEE), for writing test archives by hand.
pub fn crc32(data: &[u8]) -> u32 {
    crc32fast::hash(data)
}

/// Write a zip with stored (uncompressed) entries, as torch does (tests and tools).
pub fn write_stored_zip(entries: &[(&str, &[u8])]) -> Vec<u8> {
    let mut z = zip::ZipWriter::new(Cursor::new(Vec::new()));
    let opts = zip::write::SimpleFileOptions::default().compression_method(zip::CompressionMethod::Stored);
    for (name, data) in entries {
        z.start_file(*name, opts).expect("writing to memory");
        z.write_all(data).expect("writing to memory");
    }
    z.finish().expect("writing to memory").into_inner()
}
