//! NPZ archives (zip files of `.npy` entries): read stored and deflated
//! entries, write atomically.
//!
//! Resource limits: an entry is read into memory whole, but never more than its declared
//! uncompressed size, and memory is reserved only up to what the archive can hold (the
//! entry's compressed bytes, times deflate's largest ratio of [`MAX_DEFLATE_RATIO`] for
//! deflated entries); a declared size larger than that is refused before anything is
//! allocated, and data beyond the declared size is an error.

use std::collections::BTreeMap;
use std::io::{Read, Seek, Write};
use std::path::{Path, PathBuf};

use crate::npy::{parse_npy, to_npy_bytes, Array};
use crate::{atomic_write_with, AtomicErr, IoError};

fn zip_err(e: zip::result::ZipError) -> IoError {
    IoError::Zip(e.to_string())
}

/// The largest expansion deflate can achieve (a run of zeros: 258 bytes per 2-bit code,
/// about 1032 to 1); larger declared sizes of a deflated entry cannot be honest.
pub const MAX_DEFLATE_RATIO: u64 = 1032;

/// A lazily read NPZ archive.
pub struct NpzReader<R: Read + Seek> {
    zip: zip::ZipArchive<R>,
    path: Option<PathBuf>,
    /// Length of the whole archive in bytes (bounds every entry's stored size).
    len: u64,
}

impl NpzReader<std::io::BufReader<std::fs::File>> {
    /// Open an NPZ file; arrays are read on demand with [`NpzReader::read`].
    pub fn open(path: impl AsRef<Path>) -> Result<Self, IoError> {
        let path = path.as_ref();
        let f = std::fs::File::open(path).map_err(|e| IoError::io(path, e))?;
        let r = NpzReader::new(std::io::BufReader::new(f)).map_err(|e| e.in_file(path))?;
        Ok(NpzReader {
            path: Some(path.to_path_buf()),
            ..r
        })
    }
}

impl<R: Read + Seek> NpzReader<R> {
    /// Read an NPZ from any seekable reader (e.g. `std::io::Cursor<Vec<u8>>`).
    pub fn new(mut reader: R) -> Result<Self, IoError> {
        let len = reader
            .seek(std::io::SeekFrom::End(0))
            .map_err(|e| IoError::Zip(format!("seeking: {e}")))?;
        let zip = zip::ZipArchive::new(reader).map_err(zip_err)?;
        Ok(NpzReader { zip, path: None, len })
    }

    fn ctx(&self, e: IoError) -> IoError {
        match &self.path {
            Some(p) => e.in_file(p),
            None => e,
        }
    }

    /// Array names (entry names without the `.npy` suffix), in archive order.
    pub fn names(&self) -> Vec<String> {
        self.zip
            .file_names()
            .map(|n| n.strip_suffix(".npy").unwrap_or(n).to_string())
            .collect()
    }

    /// Read one array by name (with or without `.npy`).
    pub fn read(&mut self, name: &str) -> Result<Array, IoError> {
        let entry = if name.ends_with(".npy") {
            name.to_string()
        } else {
            format!("{name}.npy")
        };
        let entry = if self.zip.index_for_name(&entry).is_some() {
            entry
        } else if self.zip.index_for_name(name).is_some() {
            name.to_string()
        } else {
            let e = IoError::MissingEntry {
                name: name.to_string(),
                available: self.names(),
            };
            return Err(self.ctx(e));
        };
        let res = (|| {
            let f = self.zip.by_name(&entry).map_err(zip_err)?;
            let declared = f.size();
            let stored = f.compressed_size().min(self.len);
            let most = match f.compression() {
                zip::CompressionMethod::Stored => stored,
                _ => stored.saturating_mul(MAX_DEFLATE_RATIO),
            };
            if declared > most {
                return Err(IoError::Zip(format!(
                    "entry declares {declared} bytes, more than its {stored} stored bytes can hold"
                )));
            }
            let cap = usize::try_from(declared).map_err(|_| IoError::Zip(format!("entry of {declared} bytes")))?;
            let mut buf = Vec::with_capacity(cap);
            // One byte more than declared, to notice data past the declared size.
            f.take(declared.saturating_add(1))
                .read_to_end(&mut buf)
                .map_err(|e| IoError::Zip(format!("reading entry: {e}")))?;
            if buf.len() as u64 != declared {
                return Err(IoError::Zip(format!(
                    "entry holds {} bytes, its header declares {declared}",
                    buf.len()
                )));
            }
            parse_npy(&buf)
        })();
        res.map_err(|e| self.ctx(e.in_entry(&entry)))
    }

    /// Read every array.
    pub fn read_all(&mut self) -> Result<BTreeMap<String, Array>, IoError> {
        let mut out = BTreeMap::new();
        for n in self.names() {
            let a = self.read(&n)?;
            out.insert(n, a);
        }
        Ok(out)
    }
}

/// Read every array of an NPZ file, keyed by name without `.npy`.
pub fn read_npz(path: impl AsRef<Path>) -> Result<BTreeMap<String, Array>, IoError> {
    NpzReader::open(path)?.read_all()
}

/// Entry compression for [`write_npz`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum NpzCompression {
    /// Like `numpy.savez`.
    #[default]
    Stored,
    /// Like `numpy.savez_compressed`.
    Deflated,
}

/// Serialize arrays into NPZ bytes (to any seekable writer).
pub fn write_npz_to<W: Write + Seek>(
    w: W,
    arrays: &[(&str, &Array)],
    compression: NpzCompression,
) -> Result<W, IoError> {
    let mut z = zip::ZipWriter::new(w);
    let method = match compression {
        NpzCompression::Stored => zip::CompressionMethod::Stored,
        NpzCompression::Deflated => zip::CompressionMethod::Deflated,
    };
    let mut seen = std::collections::BTreeSet::new();
    for (name, a) in arrays {
        if !seen.insert(*name) {
            return Err(IoError::Zip(format!("array name `{name}` given twice")));
        }
        let bytes = to_npy_bytes(a).map_err(|e| e.in_entry(name))?;
        let opts = zip::write::SimpleFileOptions::default()
            .compression_method(method)
            .large_file(bytes.len() as u64 >= 0xFFFF_FFFF);
        let entry = format!("{name}.npy");
        z.start_file(entry.as_str(), opts).map_err(zip_err)?;
        z.write_all(&bytes)
            .map_err(|e| IoError::Zip(format!("writing entry `{entry}`: {e}")))?;
    }
    z.finish().map_err(zip_err)
}

/// Write an NPZ file atomically: the archive is written to a temporary file in
/// the same folder and renamed over `path` only when complete; on failure no
/// partial file is left behind.
pub fn write_npz(
    path: impl AsRef<Path>,
    arrays: &[(&str, &Array)],
    compression: NpzCompression,
) -> Result<(), IoError> {
    let path = path.as_ref();
    atomic_write_with(path, |f| {
        let w = write_npz_to(std::io::BufWriter::new(f), arrays, compression)?;
        let f = w.into_inner().map_err(|e| AtomicErr::Io(e.into_error()))?;
        f.sync_all()?;
        Ok(())
    })
    .map_err(|e| match e {
        AtomicErr::Io(e) => IoError::io(path, e),
        AtomicErr::Other(e) => e.in_file(path),
    })
}
