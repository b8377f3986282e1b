//! Array and media I/O: NPY/NPZ (with a restricted unpickler for object arrays), images, videos, EXR, PLY, previews.
//!
//! - [`npy`]: NPY read/write ([`npy::Array`], [`npy::ArrayData`]), object arrays of bytes.
//! - [`npz`]: NPZ read (stored and deflated entries) and atomic write.
//! - [`image`]: decode JPEG/PNG to RGB u8, encode PNG.
//! - [`depth`]: per-frame depth images (EXR, 16-bit PNG); [`exr`]: float EXR read/write.
//! - [`camera`]: intrinsics JSON.
//! - [`ply`]: colored point clouds; [`preview`]: headless drawing and animated GIFs.
//! - [`video`]: video files to RGB frames (H.264 in MP4 natively, anything else through ffmpeg).
//!
//! All fallible functions return [`IoError`], whose messages name the file,
//! the NPZ entry, the dtype or shape at fault.

pub mod camera;
pub mod depth;
pub mod exr;
pub mod image;
pub mod npy;
pub mod npz;
pub mod ply;
pub mod preview;
pub mod video;

use std::path::{Path, PathBuf};

pub use npy::{read_npy, write_npy, Array, ArrayData, DType};
pub use npz::{read_npz, write_npz, NpzCompression, NpzReader};

/// Errors of this crate.
#[derive(Debug, thiserror::Error)]
pub enum IoError {
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{}: {source}", path.display())]
    InFile {
        path: PathBuf,
        #[source]
        source: Box<IoError>,
    },
    #[error("entry `{entry}`: {source}")]
    InEntry {
        entry: String,
        #[source]
        source: Box<IoError>,
    },
    #[error("not an NPY file (missing the \\x93NUMPY magic)")]
    BadMagic,
    #[error("bad NPY header: {0}")]
    BadHeader(String),
    #[error("truncated: {0}")]
    Truncated(String),
    #[error("unsupported dtype '{0}' (supported: u1 i1 u2 i2 u4 i4 u8 i8 b1 f2 f4 f8, and object arrays of bytes)")]
    UnsupportedDtype(String),
    #[error("bad array data: {0}")]
    BadData(String),
    #[error("object array: {0}")]
    BadObjectArray(String),
    #[error("object array pickle refused: {0}")]
    Pickle(#[from] tc3r_pickle::PickleError),
    #[error("shape {shape:?} holds {expected} elements but the data has {got}")]
    ShapeMismatch {
        shape: Vec<usize>,
        expected: usize,
        got: usize,
    },
    #[error("expected shape {expected}, found {found:?}")]
    UnexpectedShape { expected: String, found: Vec<usize> },
    #[error("expected {expected}, found dtype {found}")]
    WrongDtype {
        expected: &'static str,
        found: &'static str,
    },
    #[error("zip archive: {0}")]
    Zip(String),
    #[error("no array `{name}` (the archive holds: {})", available.join(", "))]
    MissingEntry { name: String, available: Vec<String> },
    #[error("image: {0}")]
    Image(String),
    /// Intrinsics JSON that is not one of the accepted forms.
    #[error("{0}")]
    BadIntrinsics(String),
    /// A video file that cannot be read (the error names the file).
    #[error(transparent)]
    Video(#[from] video::VideoError),
}

impl IoError {
    pub(crate) fn io(path: &Path, source: std::io::Error) -> IoError {
        IoError::Io {
            path: path.to_path_buf(),
            source,
        }
    }
    /// Attach the file name, unless the error already names a file.
    pub(crate) fn in_file(self, path: &Path) -> IoError {
        match self {
            e @ (IoError::Io { .. } | IoError::InFile { .. } | IoError::Video(_)) => e,
            e => IoError::InFile {
                path: path.to_path_buf(),
                source: Box::new(e),
            },
        }
    }
    pub(crate) fn in_entry(self, entry: &str) -> IoError {
        IoError::InEntry {
            entry: entry.to_string(),
            source: Box::new(self),
        }
    }
}

/// Removes the temporary file unless the write was committed.
struct TempGuard {
    path: PathBuf,
    committed: bool,
}

impl Drop for TempGuard {
    fn drop(&mut self) {
        if !self.committed {
            let _ = std::fs::remove_file(&self.path);
        }
    }
}

/// Write `path` atomically: `fill` writes into a temporary file in the same
/// folder, which is synced and renamed over `path` only if everything
/// succeeded. On any failure the temporary file is removed and `path` is left
/// as it was.
pub fn atomic_write<F>(path: &Path, fill: F) -> Result<(), IoError>
where
    F: FnOnce(&mut std::io::BufWriter<std::fs::File>) -> std::io::Result<()>,
{
    atomic_write_with(path, |f| {
        let mut w = std::io::BufWriter::new(f);
        fill(&mut w)?;
        use std::io::Write;
        w.flush()?;
        w.into_inner().map_err(|e| e.into_error()).and_then(|f| f.sync_all())?;
        Ok(())
    })
    .map_err(|e| match e {
        AtomicErr::Io(e) => IoError::io(path, e),
        AtomicErr::Other(e) => e,
    })
}

pub(crate) enum AtomicErr {
    Io(std::io::Error),
    Other(IoError),
}

impl From<std::io::Error> for AtomicErr {
    fn from(e: std::io::Error) -> Self {
        AtomicErr::Io(e)
    }
}
impl From<IoError> for AtomicErr {
    fn from(e: IoError) -> Self {
        AtomicErr::Other(e)
    }
}

/// Core of [`atomic_write`]: `fill` gets the open temporary file and must
/// leave it fully written and synced.
pub(crate) fn atomic_write_with<F>(path: &Path, fill: F) -> Result<(), AtomicErr>
where
    F: FnOnce(std::fs::File) -> Result<(), AtomicErr>,
{
    use std::sync::atomic::{AtomicU64, Ordering};
    static COUNTER: AtomicU64 = AtomicU64::new(0);
    let dir = match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    };
    let name = path
        .file_name()
        .ok_or_else(|| {
            AtomicErr::Io(std::io::Error::new(
                std::io::ErrorKind::InvalidInput,
                "path has no file name",
            ))
        })?
        .to_string_lossy()
        .into_owned();
    let (file, tmp) = loop {
        let n = COUNTER.fetch_add(1, Ordering::Relaxed);
        let tmp = dir.join(format!(".{name}.tmp-{}-{n}", std::process::id()));
        match std::fs::OpenOptions::new().write(true).create_new(true).open(&tmp) {
            Ok(f) => break (f, tmp),
            Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => continue,
            Err(e) => return Err(AtomicErr::Io(e)),
        }
    };
    let mut guard = TempGuard {
        path: tmp,
        committed: false,
    };
    fill(file)?;
    std::fs::rename(&guard.path, path)?;
    guard.committed = true;
    Ok(())
}
