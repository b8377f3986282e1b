//! NPZ archives (zip files of `.npy` entries): read stored and deflated
//! entries, write atomically.

use std::collections::BTreeMap;
use std::io::{Read, Seek, Write};
use std::path::{Path, PathBuf};

use crate::npy::{parse_npy, to_npy_bytes, Array};
use crate::{atomic_write_with, AtomicErr, IoError};

fn zip_err(e: zip::result::ZipError) -> IoError {
    IoError::Zip(e.to_string())
}

/// A lazily read NPZ archive.
pub struct NpzReader<R: Read + Seek> {
    zip: zip::ZipArchive<R>,
    path: Option<PathBuf>,
}

impl NpzReader<std::io::BufReader<std::fs::File>> {
    /// Open an NPZ file; arrays are read on demand with [`NpzReader::read`].
    pub fn open(path: impl AsRef<Path>) -> Result<Self, IoError> {
        let path = path.as_ref();
        let f = std::fs::File::open(path).map_err(|e| IoError::io(path, e))?;
        let zip = zip::ZipArchive::new(std::io::BufReader::new(f)).map_err(|e| zip_err(e).in_file(path))?;
        Ok(NpzReader {
            zip,
            path: Some(path.to_path_buf()),
        })
    }
}

impl<R: Read + Seek> NpzReader<R> {
    /// Read an NPZ from any seekable reader (e.g. `std::io::Cursor<Vec<u8>>`).
    pub fn new(reader: R) -> Result<Self, IoError> {
        let zip = zip::ZipArchive::new(reader).map_err(zip_err)?;
        Ok(NpzReader { zip, path: None })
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
            let mut f = self.zip.by_name(&entry).map_err(zip_err)?;
            let mut buf = Vec::with_capacity(f.size().min(1 << 30) as usize);
            f.read_to_end(&mut buf)
                .map_err(|e| IoError::Zip(format!("reading entry: {e}")))?;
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
