//! Memory-mapped safetensors files and name -> (dtype, shape) indices.

use std::borrow::Cow;
use std::collections::BTreeMap;
use std::fs::File;
use std::ops::Range;
use std::path::{Path, PathBuf};

use memmap2::Mmap;

use crate::dtype::DType;
use crate::error::{Result, WeightsError};
use crate::raw::RawTensor;

/// Dtype and shape of one stored tensor.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TensorInfo {
    pub dtype: DType,
    pub shape: Vec<usize>,
}

impl TensorInfo {
    /// Element count (saturating: a manifest's shape may claim anything).
    pub fn numel(&self) -> usize {
        self.shape.iter().fold(1usize, |a, &d| a.saturating_mul(d))
    }
    pub fn nbytes(&self) -> usize {
        self.numel().saturating_mul(self.dtype.size())
    }
}

/// Tensor names with dtype and shape, without any weight bytes. Built from a file
/// ([`TensorFile::index`], [`crate::PthFile::index`]) or from a manifest JSON
/// ([`Index::from_manifest_file`]), so planning works without the data.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Index {
    /// Where the names came from (file path or `manifest:entry`), used in messages.
    pub origin: String,
    pub tensors: BTreeMap<String, TensorInfo>,
}

impl Index {
    pub fn new(origin: impl Into<String>) -> Self {
        Index {
            origin: origin.into(),
            tensors: BTreeMap::new(),
        }
    }

    pub fn insert(&mut self, key: impl Into<String>, dtype: DType, shape: Vec<usize>) {
        self.tensors.insert(key.into(), TensorInfo { dtype, shape });
    }

    pub fn get(&self, key: &str) -> Option<&TensorInfo> {
        self.tensors.get(key)
    }

    pub fn len(&self) -> usize {
        self.tensors.len()
    }

    pub fn is_empty(&self) -> bool {
        self.tensors.is_empty()
    }

    pub fn keys(&self) -> impl Iterator<Item = &str> {
        self.tensors.keys().map(String::as_str)
    }

    /// Parse a manifest JSON text: `{ "<file>": { "<tensor>": [shape...] | {"dtype": .., "shape": [..]} }, ... }`
    /// (other top-level values, e.g. a `notes` string, are ignored). `entry` selects the file:
    /// an exact key, or the unique key ending with `/entry` or containing `entry`.
    /// `default_dtype` is used where the manifest gives only a shape.
    pub fn from_manifest_str(text: &str, origin_path: &Path, entry: &str, default_dtype: DType) -> Result<Index> {
        let err = |reason: String| WeightsError::Manifest {
            path: origin_path.to_path_buf(),
            reason,
        };
        let v: serde_json::Value = serde_json::from_str(text).map_err(|e| err(format!("bad JSON: {e}")))?;
        let obj = v.as_object().ok_or_else(|| err("top level is not an object".into()))?;
        let files: Vec<&String> = obj.keys().filter(|k| obj[*k].is_object()).collect();
        let chosen: Vec<&&String> = if files.iter().any(|k| k.as_str() == entry) {
            files.iter().filter(|k| k.as_str() == entry).collect()
        } else {
            let by_suffix: Vec<&&String> = files.iter().filter(|k| k.ends_with(&format!("/{entry}"))).collect();
            if by_suffix.len() == 1 {
                by_suffix
            } else {
                files.iter().filter(|k| k.contains(entry)).collect()
            }
        };
        let key = match chosen.as_slice() {
            [one] => (**one).clone(),
            [] => return Err(err(format!("no file entry matching `{entry}` (have {files:?})"))),
            many => return Err(err(format!("`{entry}` is ambiguous: {many:?}"))),
        };
        let mut idx = Index::new(format!("{}:{key}", origin_path.display()));
        for (name, val) in obj[&key].as_object().into_iter().flatten() {
            let (dtype, shape_v) = match val {
                serde_json::Value::Array(_) => (default_dtype, val),
                serde_json::Value::Object(o) => {
                    let dt = match o.get("dtype").and_then(|d| d.as_str()) {
                        Some(s) => {
                            DType::parse(s).ok_or_else(|| err(format!("tensor `{name}`: unknown dtype `{s}`")))?
                        }
                        None => default_dtype,
                    };
                    let sh = o
                        .get("shape")
                        .ok_or_else(|| err(format!("tensor `{name}`: no shape")))?;
                    (dt, sh)
                }
                _ => return Err(err(format!("tensor `{name}`: expected a shape list"))),
            };
            let shape = shape_v
                .as_array()
                .ok_or_else(|| err(format!("tensor `{name}`: shape is not a list")))?
                .iter()
                .map(|d| {
                    d.as_u64()
                        .map(|x| x as usize)
                        .ok_or_else(|| err(format!("tensor `{name}`: bad dimension {d}")))
                })
                .collect::<Result<Vec<usize>>>()?;
            idx.insert(name.clone(), dtype, shape);
        }
        Ok(idx)
    }

    /// [`Index::from_manifest_str`] on a file.
    pub fn from_manifest_file(path: &Path, entry: &str, default_dtype: DType) -> Result<Index> {
        let text = std::fs::read_to_string(path).map_err(|source| WeightsError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        Self::from_manifest_str(&text, path, entry, default_dtype)
    }
}

/// Open a weight file of either format by its content: a torch `.pth` (a zip archive, or the
/// legacy pickle format) as a [`crate::PthFile`], anything else as a safetensors
/// [`TensorFile`]. Both memory-map the file and read no tensor bytes.
pub fn open_tensors(path: impl AsRef<Path>) -> Result<Box<dyn TensorSource + Send + Sync>> {
    use std::io::Read;
    let path = path.as_ref();
    let mut head = [0u8; 4];
    let n = File::open(path)
        .and_then(|mut f| f.read(&mut head))
        .map_err(|source| WeightsError::Io {
            path: path.to_path_buf(),
            source,
        })?;
    let head = &head[..n];
    Ok(if head == b"PK\x03\x04" || head.starts_with(b"\x80\x02\x8a") {
        Box::new(crate::PthFile::open(path)?)
    } else {
        Box::new(TensorFile::open(path)?)
    })
}

/// Something that holds named tensors (a safetensors file, a torch .pth, an in-memory map).
pub trait TensorSource {
    /// The file behind it (for messages).
    fn path(&self) -> &Path;
    /// Names, dtypes and shapes.
    fn index(&self) -> &Index;
    /// The tensor's bytes, borrowed where possible.
    fn raw(&self, key: &str) -> Result<RawTensor<'_>>;
    /// A hint that `key`'s bytes have been consumed (uploaded): a memory-mapped source hands
    /// their pages back to the OS, so loading a multi-GB file keeps only what is being uploaded
    /// resident. Reading the tensor again still works (the pages are read from the file anew).
    fn release(&self, key: &str) {
        let _ = key;
    }
}

/// The bytes behind a [`TensorFile`] or [`crate::PthFile`]: a read-only map of the file,
/// or owned bytes.
pub(crate) enum Bytes {
    Mapped(Mmap),
    Owned(Vec<u8>),
}

impl std::ops::Deref for Bytes {
    type Target = [u8];
    fn deref(&self) -> &[u8] {
        match self {
            Bytes::Mapped(m) => m,
            Bytes::Owned(v) => v,
        }
    }
}

/// A memory-mapped (or in-memory) safetensors file. Opening validates the header and that every
/// tensor's bytes lie inside the file; reading a tensor borrows the map (no copy).
pub struct TensorFile {
    path: PathBuf,
    mmap: Bytes,
    data_start: usize,
    index: Index,
    ranges: BTreeMap<String, Range<usize>>,
    metadata: BTreeMap<String, String>,
}

impl std::fmt::Debug for TensorFile {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("TensorFile")
            .field("path", &self.path)
            .field("tensors", &self.index.len())
            .finish()
    }
}

/// Memory-map a file read-only, with errors naming the path.
pub(crate) fn map_file(path: &Path) -> Result<Mmap> {
    let io = |source| WeightsError::Io {
        path: path.to_path_buf(),
        source,
    };
    let file = File::open(path).map_err(io)?;
    // SAFETY: the map is read-only; the file must not be truncated while it is open
    // (the usual contract of memory-mapped model files).
    unsafe { Mmap::map(&file) }.map_err(io)
}

impl TensorFile {
    pub fn open(path: impl AsRef<Path>) -> Result<TensorFile> {
        let path = path.as_ref().to_path_buf();
        let mmap = map_file(&path)?;
        Self::parse(path, Bytes::Mapped(mmap))
    }

    /// A safetensors file held in memory (e.g. embedded with `include_bytes!` or downloaded
    /// by the host application). `label` names it in messages. Validated like [`TensorFile::open`].
    pub fn from_bytes(bytes: Vec<u8>, label: impl Into<PathBuf>) -> Result<TensorFile> {
        Self::parse(label.into(), Bytes::Owned(bytes))
    }

    fn parse(path: PathBuf, mmap: Bytes) -> Result<TensorFile> {
        let (header_len, meta) =
            safetensors::SafeTensors::read_metadata(&mmap).map_err(|e| WeightsError::InvalidSafetensors {
                path: path.clone(),
                reason: format!("{e:?}"),
            })?;
        let data_start = 8 + header_len;
        let mut index = Index::new(path.display().to_string());
        let mut ranges = BTreeMap::new();
        for (name, info) in meta.tensors() {
            let dtype = crate::dtype::from_safetensors(info.dtype).ok_or_else(|| WeightsError::UnsupportedDtype {
                path: path.clone(),
                key: name.clone(),
                dtype: format!("{:?}", info.dtype),
            })?;
            let (s, e) = info.data_offsets;
            if data_start + e > mmap.len() || s > e {
                return Err(WeightsError::InvalidSafetensors {
                    path: path.clone(),
                    reason: format!("tensor `{name}` lies outside the file"),
                });
            }
            index.insert(name.clone(), dtype, info.shape.clone());
            ranges.insert(name, data_start + s..data_start + e);
        }
        let metadata = meta
            .metadata()
            .as_ref()
            .map(|m| m.iter().map(|(k, v)| (k.clone(), v.clone())).collect())
            .unwrap_or_default();
        Ok(TensorFile {
            path,
            mmap,
            data_start,
            index,
            ranges,
            metadata,
        })
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Tensor names in sorted order.
    pub fn names(&self) -> impl Iterator<Item = &str> {
        self.index.keys()
    }

    pub fn info(&self, key: &str) -> Option<&TensorInfo> {
        self.index.get(key)
    }

    /// The `__metadata__` map of the header (empty when absent).
    pub fn metadata(&self) -> &BTreeMap<String, String> {
        &self.metadata
    }

    /// Offset of the first data byte (8 + header length).
    pub fn data_start(&self) -> usize {
        self.data_start
    }

    /// Borrowed bytes of one tensor.
    pub fn bytes(&self, key: &str) -> Result<&[u8]> {
        let r = self.ranges.get(key).ok_or_else(|| WeightsError::MissingTensor {
            path: self.path.clone(),
            key: key.to_string(),
        })?;
        Ok(&self.mmap[r.clone()])
    }

    pub fn tensor(&self, key: &str) -> Result<RawTensor<'_>> {
        let info = self.index.get(key).ok_or_else(|| WeightsError::MissingTensor {
            path: self.path.clone(),
            key: key.to_string(),
        })?;
        Ok(RawTensor {
            key: key.to_string(),
            dtype: info.dtype,
            shape: info.shape.clone(),
            bytes: Cow::Borrowed(self.bytes(key)?),
        })
    }

    pub fn index(&self) -> &Index {
        &self.index
    }

    /// See [`TensorSource::release`]: the whole pages inside `key`'s byte range are dropped
    /// from the process (`MADV_DONTNEED`); pages shared with a neighbouring tensor stay.
    pub fn release(&self, key: &str) {
        let (Bytes::Mapped(m), Some(r)) = (&self.mmap, self.ranges.get(key)) else {
            return;
        };
        const PAGE: usize = 4096;
        let start = r.start.div_ceil(PAGE) * PAGE;
        let end = r.end / PAGE * PAGE;
        if end > start {
            // SAFETY: the map is a read-only map of a file; after MADV_DONTNEED a later read
            // faults the same bytes back in from the file, so no borrowed slice ever sees other
            // contents. A failure only means the pages stay resident.
            let _ = unsafe { m.unchecked_advise_range(memmap2::UncheckedAdvice::DontNeed, start, end - start) };
        }
    }
}

impl TensorSource for TensorFile {
    fn path(&self) -> &Path {
        &self.path
    }
    fn index(&self) -> &Index {
        &self.index
    }
    fn raw(&self, key: &str) -> Result<RawTensor<'_>> {
        self.tensor(key)
    }
    fn release(&self, key: &str) {
        TensorFile::release(self, key)
    }
}

/// Tensors held in memory (owned bytes); handy for tests and converted weights.
#[derive(Debug, Clone, Default)]
pub struct MemorySource {
    path: PathBuf,
    index: Index,
    data: BTreeMap<String, Vec<u8>>,
}

impl MemorySource {
    pub fn new(label: impl Into<PathBuf>) -> Self {
        let path = label.into();
        MemorySource {
            index: Index::new(path.display().to_string()),
            path,
            data: BTreeMap::new(),
        }
    }

    pub fn insert(&mut self, t: RawTensor<'_>) {
        self.index.insert(t.key.clone(), t.dtype, t.shape.clone());
        self.data.insert(t.key, t.bytes.into_owned());
    }
}

impl TensorSource for MemorySource {
    fn path(&self) -> &Path {
        &self.path
    }
    fn index(&self) -> &Index {
        &self.index
    }
    fn raw(&self, key: &str) -> Result<RawTensor<'_>> {
        let info = self.index.get(key).ok_or_else(|| WeightsError::MissingTensor {
            path: self.path.clone(),
            key: key.to_string(),
        })?;
        Ok(RawTensor {
            key: key.to_string(),
            dtype: info.dtype,
            shape: info.shape.clone(),
            bytes: Cow::Borrowed(&self.data[key]),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn from_bytes_matches_open_and_rejects_truncation() {
        let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../tests/golden/tiny/null_context.safetensors");
        let bytes = std::fs::read(&p).unwrap();
        let mapped = TensorFile::open(&p).unwrap();
        let owned = TensorFile::from_bytes(bytes.clone(), "in-memory").unwrap();
        assert_eq!(owned.path(), Path::new("in-memory"));
        assert_eq!(
            owned.index().keys().collect::<Vec<_>>(),
            mapped.index().keys().collect::<Vec<_>>()
        );
        assert_eq!(
            owned.bytes("null_context").unwrap(),
            mapped.bytes("null_context").unwrap()
        );
        let cut = TensorFile::from_bytes(bytes[..bytes.len() - 4].to_vec(), "cut");
        assert!(matches!(cut, Err(WeightsError::InvalidSafetensors { .. })), "{cut:?}");
        let garbage = TensorFile::from_bytes(vec![1, 2, 3], "garbage");
        assert!(
            matches!(garbage, Err(WeightsError::InvalidSafetensors { .. })),
            "{garbage:?}"
        );
    }
}
