//! A minimal read-only zip reader over a byte slice (memory map): central directory,
//! zip64 records, and in-place access to stored (uncompressed) entries. Enough for
//! torch `.pth` archives, which store every entry uncompressed.

use std::collections::BTreeMap;
use std::ops::Range;

/// One archive member.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ZipEntry {
    pub name: String,
    /// 0 = stored, 8 = deflate, ...
    pub method: u16,
    pub compressed_size: u64,
    pub uncompressed_size: u64,
    /// Byte range of the (compressed) data in the archive.
    pub data: Range<usize>,
}

/// Central-directory listing of an archive.
#[derive(Debug, Clone, Default)]
pub struct ZipIndex {
    pub entries: BTreeMap<String, ZipEntry>,
}

fn u16_at(b: &[u8], at: usize) -> Option<u16> {
    Some(u16::from_le_bytes(b.get(at..at + 2)?.try_into().ok()?))
}
fn u32_at(b: &[u8], at: usize) -> Option<u32> {
    Some(u32::from_le_bytes(b.get(at..at + 4)?.try_into().ok()?))
}
fn u64_at(b: &[u8], at: usize) -> Option<u64> {
    Some(u64::from_le_bytes(b.get(at..at + 8)?.try_into().ok()?))
}

const EOCD: u32 = 0x0605_4b50;
const ZIP64_LOCATOR: u32 = 0x0706_4b50;
const ZIP64_EOCD: u32 = 0x0606_4b50;
const CENTRAL: u32 = 0x0201_4b50;
const LOCAL: u32 = 0x0403_4b50;

impl ZipIndex {
    /// Parse the central directory. Errors are plain strings; the caller adds the file name.
    pub fn parse(b: &[u8]) -> Result<ZipIndex, String> {
        let trunc = |what: &str| format!("truncated or corrupt ({what})");
        if b.len() < 22 {
            return Err(trunc("shorter than an end-of-central-directory record"));
        }
        // find the end-of-central-directory record (comment up to 64 KiB)
        let lo = b.len().saturating_sub(22 + 65_535);
        let eocd = (lo..=b.len() - 22)
            .rev()
            .find(|&i| u32_at(b, i) == Some(EOCD))
            .ok_or_else(|| trunc("no end-of-central-directory record"))?;
        let mut n_entries = u64::from(u16_at(b, eocd + 10).ok_or_else(|| trunc("EOCD"))?);
        let mut cd_size = u64::from(u32_at(b, eocd + 12).ok_or_else(|| trunc("EOCD"))?);
        let mut cd_off = u64::from(u32_at(b, eocd + 16).ok_or_else(|| trunc("EOCD"))?);
        if n_entries == 0xFFFF || cd_size == 0xFFFF_FFFF || cd_off == 0xFFFF_FFFF {
            // zip64
            let loc = eocd
                .checked_sub(20)
                .filter(|&l| u32_at(b, l) == Some(ZIP64_LOCATOR))
                .ok_or_else(|| trunc("zip64 locator missing"))?;
            let rec = u64_at(b, loc + 8).ok_or_else(|| trunc("zip64 locator"))? as usize;
            if u32_at(b, rec) != Some(ZIP64_EOCD) {
                return Err(trunc("zip64 end-of-central-directory record missing"));
            }
            n_entries = u64_at(b, rec + 32).ok_or_else(|| trunc("zip64 EOCD"))?;
            cd_size = u64_at(b, rec + 40).ok_or_else(|| trunc("zip64 EOCD"))?;
            cd_off = u64_at(b, rec + 48).ok_or_else(|| trunc("zip64 EOCD"))?;
        }
        let cd_end = cd_off
            .checked_add(cd_size)
            .filter(|&e| e <= b.len() as u64)
            .ok_or_else(|| trunc("central directory outside the file"))?;
        let mut pos = cd_off as usize;
        let mut entries = BTreeMap::new();
        for i in 0..n_entries {
            if pos as u64 >= cd_end || u32_at(b, pos) != Some(CENTRAL) {
                return Err(trunc(&format!("central directory entry {i}")));
            }
            let h = |off: usize| u16_at(b, pos + off).ok_or_else(|| trunc("central entry"));
            let w = |off: usize| u32_at(b, pos + off).ok_or_else(|| trunc("central entry"));
            let flags = h(8)?;
            let method = h(10)?;
            let mut csize = u64::from(w(20)?);
            let mut usize_ = u64::from(w(24)?);
            let name_len = h(28)? as usize;
            let extra_len = h(30)? as usize;
            let comment_len = h(32)? as usize;
            let mut local = u64::from(w(42)?);
            let name_b = b
                .get(pos + 46..pos + 46 + name_len)
                .ok_or_else(|| trunc("entry name"))?;
            let name = String::from_utf8_lossy(name_b).into_owned();
            let extra = b
                .get(pos + 46 + name_len..pos + 46 + name_len + extra_len)
                .ok_or_else(|| trunc("entry extra field"))?;
            // zip64 extended information
            let mut e = 0;
            while e + 4 <= extra.len() {
                let id = u16_at(extra, e).unwrap_or(0);
                let sz = u16_at(extra, e + 2).unwrap_or(0) as usize;
                let body = extra.get(e + 4..e + 4 + sz).unwrap_or(&[]);
                if id == 0x0001 {
                    let mut q = 0;
                    let mut take = |v: &mut u64| {
                        if *v == 0xFFFF_FFFF {
                            if let Some(x) = u64_at(body, q) {
                                *v = x;
                                q += 8;
                            }
                        }
                    };
                    take(&mut usize_);
                    take(&mut csize);
                    take(&mut local);
                }
                e += 4 + sz;
            }
            if flags & 1 != 0 {
                return Err(format!("entry `{name}` is encrypted"));
            }
            // local header: its name/extra lengths can differ from the central copy
            let l = local as usize;
            if u32_at(b, l) != Some(LOCAL) {
                return Err(trunc(&format!("local header of `{name}`")));
            }
            let ln = u16_at(b, l + 26).ok_or_else(|| trunc("local header"))? as usize;
            let le = u16_at(b, l + 28).ok_or_else(|| trunc("local header"))? as usize;
            let start = l + 30 + ln + le;
            let end = (start as u64)
                .checked_add(csize)
                .filter(|&x| x <= b.len() as u64)
                .ok_or_else(|| trunc(&format!("data of `{name}` runs past the end of the file")))?
                as usize;
            entries.insert(
                name.clone(),
                ZipEntry {
                    name,
                    method,
                    compressed_size: csize,
                    uncompressed_size: usize_,
                    data: start..end,
                },
            );
            pos += 46 + name_len + extra_len + comment_len;
        }
        Ok(ZipIndex { entries })
    }
}

/// CRC-32 (IEEE), for writing test archives and optional verification.
pub fn crc32(data: &[u8]) -> u32 {
    let mut table = [0u32; 256];
    for (i, t) in table.iter_mut().enumerate() {
        let mut c = i as u32;
        for _ in 0..8 {
            c = if c & 1 != 0 { 0xEDB8_8320 ^ (c >> 1) } else { c >> 1 };
        }
        *t = c;
    }
    let mut crc = 0xFFFF_FFFFu32;
    for &x in data {
        crc = table[((crc ^ u32::from(x)) & 0xFF) as usize] ^ (crc >> 8);
    }
    crc ^ 0xFFFF_FFFF
}

/// Write a zip with stored (uncompressed) entries, as torch does (no zip64; small files only).
pub fn write_stored_zip(entries: &[(&str, &[u8])]) -> Vec<u8> {
    let mut out = Vec::new();
    let mut central = Vec::new();
    for (name, data) in entries {
        let off = out.len() as u32;
        let crc = crc32(data);
        let n = name.len() as u16;
        let sz = data.len() as u32;
        out.extend_from_slice(&LOCAL.to_le_bytes());
        out.extend_from_slice(&[20, 0, 0, 0, 0, 0, 0, 0, 0, 0]); // version, flags, method, time, date
        out.extend_from_slice(&crc.to_le_bytes());
        out.extend_from_slice(&sz.to_le_bytes());
        out.extend_from_slice(&sz.to_le_bytes());
        out.extend_from_slice(&n.to_le_bytes());
        out.extend_from_slice(&0u16.to_le_bytes());
        out.extend_from_slice(name.as_bytes());
        out.extend_from_slice(data);
        central.extend_from_slice(&CENTRAL.to_le_bytes());
        central.extend_from_slice(&[20, 0, 20, 0, 0, 0, 0, 0, 0, 0, 0, 0]);
        central.extend_from_slice(&crc.to_le_bytes());
        central.extend_from_slice(&sz.to_le_bytes());
        central.extend_from_slice(&sz.to_le_bytes());
        central.extend_from_slice(&n.to_le_bytes());
        central.extend_from_slice(&[0; 12]); // extra, comment, disk, int attr, ext attr
        central.extend_from_slice(&off.to_le_bytes());
        central.extend_from_slice(name.as_bytes());
    }
    let cd_off = out.len() as u32;
    let cd_len = central.len() as u32;
    out.extend_from_slice(&central);
    out.extend_from_slice(&EOCD.to_le_bytes());
    out.extend_from_slice(&[0; 4]);
    out.extend_from_slice(&(entries.len() as u16).to_le_bytes());
    out.extend_from_slice(&(entries.len() as u16).to_le_bytes());
    out.extend_from_slice(&cd_len.to_le_bytes());
    out.extend_from_slice(&cd_off.to_le_bytes());
    out.extend_from_slice(&0u16.to_le_bytes());
    out
}
