//! Torch `.pth` (zip + pickle) state dicts: memory-mapped, tensors read in place.
//!
//! The pickle is parsed by the restricted unpickler of `tc3r_pickle` with only these
//! globals allowed: `collections.OrderedDict`, `torch._utils._rebuild_tensor_v2` and
//! `torch.{BFloat16,Half,Float}Storage`. Anything else fails, naming the global.
//!
//! Resource limits: sizes, offsets and strides read from the pickle are checked with
//! checked arithmetic; a storage must fit in its zip entry, every element a view reaches
//! must lie in its storage, and a view may not hold more elements than its storage (a
//! stride-0 view of shape `(2, 2^32)` over one element would otherwise be copied out
//! into 32 GiB), so reading a tensor never allocates more than the file holds.

use std::borrow::Cow;
use std::collections::BTreeMap;
use std::ops::Range;
use std::path::{Path, PathBuf};

use tc3r_pickle::{self as pickle, PickleError, Value};

use crate::dtype::DType;
use crate::error::{fmt_shape, Result, WeightsError};
use crate::file::{Bytes, Index, TensorSource};
use crate::raw::RawTensor;
use crate::zip::ZipIndex;

/// Globals a torch state-dict pickle may reference.
pub const PTH_ALLOWED_GLOBALS: &[(&str, &str)] = &[
    ("collections", "OrderedDict"),
    ("torch._utils", "_rebuild_tensor_v2"),
    ("torch", "BFloat16Storage"),
    ("torch", "HalfStorage"),
    ("torch", "FloatStorage"),
];

#[derive(Debug, Clone)]
struct PthTensor {
    /// Byte range of the tensor's storage entry in the archive.
    storage: Range<usize>,
    dtype: DType,
    shape: Vec<usize>,
    /// Element offset into the storage.
    offset: usize,
    stride: Vec<usize>,
}

impl PthTensor {
    fn contiguous(&self) -> bool {
        let mut expect = 1usize;
        for (d, s) in self.shape.iter().zip(&self.stride).rev() {
            if *d != 1 && *s != expect {
                return false;
            }
            expect *= d;
        }
        true
    }
}

/// A memory-mapped torch `.pth` state dict of tensors.
pub struct PthFile {
    path: PathBuf,
    mmap: Bytes,
    index: Index,
    tensors: BTreeMap<String, PthTensor>,
}

impl std::fmt::Debug for PthFile {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("PthFile")
            .field("path", &self.path)
            .field("tensors", &self.index.len())
            .finish()
    }
}

impl PthFile {
    pub fn open(path: impl AsRef<Path>) -> Result<PthFile> {
        let path = path.as_ref().to_path_buf();
        let mmap = crate::file::map_file(&path)?;
        Self::parse(path, Bytes::Mapped(mmap))
    }

    /// A `.pth` held in memory; `label` names it in messages. Validated like [`PthFile::open`].
    pub fn from_bytes(bytes: Vec<u8>, label: impl Into<PathBuf>) -> Result<PthFile> {
        Self::parse(label.into(), Bytes::Owned(bytes))
    }

    fn parse(path: PathBuf, mmap: Bytes) -> Result<PthFile> {
        let (index, tensors) = parse_pth(&mmap, &path)?;
        Ok(PthFile {
            path,
            mmap,
            index,
            tensors,
        })
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    pub fn index(&self) -> &Index {
        &self.index
    }

    pub fn names(&self) -> impl Iterator<Item = &str> {
        self.index.keys()
    }

    /// One tensor: borrowed from the map when contiguous, else copied into row-major order.
    pub fn tensor(&self, key: &str) -> Result<RawTensor<'_>> {
        let t = self.tensors.get(key).ok_or_else(|| WeightsError::MissingTensor {
            path: self.path.clone(),
            key: key.to_string(),
        })?;
        let es = t.dtype.size();
        let storage = &self.mmap[t.storage.clone()];
        let numel: usize = t.shape.iter().product();
        let bytes: Cow<'_, [u8]> = if numel == 0 {
            Cow::Owned(Vec::new())
        } else if t.contiguous() {
            Cow::Borrowed(&storage[t.offset * es..(t.offset + numel) * es])
        } else {
            let mut out = Vec::with_capacity(numel * es);
            let mut idx = vec![0usize; t.shape.len()];
            for _ in 0..numel {
                let e = t.offset + idx.iter().zip(&t.stride).map(|(i, s)| i * s).sum::<usize>();
                out.extend_from_slice(&storage[e * es..(e + 1) * es]);
                for d in (0..idx.len()).rev() {
                    idx[d] += 1;
                    if idx[d] < t.shape[d] {
                        break;
                    }
                    idx[d] = 0;
                }
            }
            Cow::Owned(out)
        };
        Ok(RawTensor {
            key: key.to_string(),
            dtype: t.dtype,
            shape: t.shape.clone(),
            bytes,
        })
    }
}

impl TensorSource for PthFile {
    fn path(&self) -> &Path {
        &self.path
    }
    fn index(&self) -> &Index {
        &self.index
    }
    fn raw(&self, key: &str) -> Result<RawTensor<'_>> {
        self.tensor(key)
    }
}

type Parsed = (Index, BTreeMap<String, PthTensor>);

/// The first bytes of a legacy (pre-zip) `torch.save` file: `PROTO 2`, then the magic
/// number 0x1950a86a20f9469cfc6c as a 10-byte `LONG1`.
const LEGACY_MAGIC: &[u8] = b"\x80\x02\x8a\x0a\x6c\xfc\x9c\x46\xf9\x20\x6a\xa8\x50\x19";
/// The protocol version of the legacy format.
const LEGACY_PROTOCOL: i64 = 1001;

fn parse_pth(b: &[u8], path: &Path) -> Result<Parsed> {
    if b.starts_with(LEGACY_MAGIC) {
        parse_legacy(b, path)
    } else {
        parse_zip(b, path)
    }
}

fn pickle_err(path: &Path) -> impl Fn(String) -> WeightsError + '_ {
    move |reason| WeightsError::Pickle {
        path: path.to_path_buf(),
        reason,
    }
}

/// The pickle `what` at the start of `bytes`, parsed with the torch allow list: its value
/// and its length.
fn parse_state_pickle(bytes: &[u8], what: &str, path: &Path) -> Result<(Value, usize)> {
    let perr = pickle_err(path);
    pickle::parse_prefix(bytes, PTH_ALLOWED_GLOBALS).map_err(|e| match e {
        PickleError::ForbiddenGlobal { module, name, .. } => perr(format!(
            "{what} references the global `{module}.{name}`, which a plain tensor state dict does not need; refusing to load it"
        )),
        other => perr(format!("{what}: {other}")),
    })
}

/// Index the tensors of a state-dict pickle `root`; `storage(tensor, key)` gives the byte
/// range of a storage in the file.
fn index_state_dict(
    root: &Value,
    what: &str,
    path: &Path,
    storage: &dyn Fn(&str, &str) -> Result<Range<usize>>,
) -> Result<Parsed> {
    let perr = pickle_err(path);
    let items = state_dict_items(root).ok_or_else(|| {
        perr(format!(
            "{what} is not a dict of tensors (top level is a {})",
            root.kind()
        ))
    })?;
    let mut index = Index::new(path.display().to_string());
    let mut tensors = BTreeMap::new();
    for (k, v) in items {
        let name = k
            .as_str()
            .ok_or_else(|| perr(format!("state-dict key {k} is not a string")))?
            .to_string();
        let t = rebuild_tensor(v, &name, storage, &perr)?;
        index.insert(name.clone(), t.dtype, t.shape.clone());
        tensors.insert(name, t);
    }
    Ok((index, tensors))
}

/// The zip format of `torch.save` (PyTorch 1.6 and later): `<archive>/data.pkl` and one
/// stored entry `<archive>/data/<key>` per storage.
fn parse_zip(b: &[u8], path: &Path) -> Result<Parsed> {
    let zerr = |reason: String| WeightsError::Zip {
        path: path.to_path_buf(),
        reason,
    };
    let zip = ZipIndex::parse(b).map_err(|reason| {
        if b.starts_with(b"\x80") {
            zerr(format!(
                "{reason}; it is a pickle, but neither torch.save format: load it in Python and save the state dict again with torch.save(state_dict, path)"
            ))
        } else {
            zerr(reason)
        }
    })?;
    let pkl = zip
        .entries
        .values()
        .filter(|e| e.name == "data.pkl" || e.name.ends_with("/data.pkl"))
        .min_by_key(|e| e.name.matches('/').count())
        .ok_or_else(|| zerr("no data.pkl entry: not a torch zip checkpoint".into()))?;
    let archive = pkl.name.strip_suffix("data.pkl").unwrap_or("").to_string();
    if pkl.method != 0 {
        return Err(zerr(format!(
            "entry `{}` is compressed (method {}); torch archives store entries uncompressed",
            pkl.name, pkl.method
        )));
    }
    if let Some(bo) = zip.entries.get(&format!("{archive}byteorder")) {
        let v = &b[bo.data.clone()];
        if v != b"little" {
            return Err(zerr(format!(
                "byte order `{}` is not supported (little only)",
                String::from_utf8_lossy(v)
            )));
        }
    }
    let (root, _) = parse_state_pickle(&b[pkl.data.clone()], "data.pkl", path)?;
    let perr = pickle_err(path);
    let storage = |name: &str, key: &str| -> Result<Range<usize>> {
        let entry_name = format!("{archive}data/{key}");
        let entry = zip
            .entries
            .get(&entry_name)
            .ok_or_else(|| perr(format!("tensor `{name}`: storage entry `{entry_name}` is missing")))?;
        if entry.method != 0 {
            return Err(perr(format!(
                "tensor `{name}`: storage entry `{entry_name}` is compressed (method {})",
                entry.method
            )));
        }
        Ok(entry.data.clone())
    };
    index_state_dict(&root, "data.pkl", path, &storage)
}

/// The legacy format of `torch.save` (before PyTorch 1.6, or
/// `_use_new_zipfile_serialization=False`): five pickles in a row (magic number, protocol
/// version, system info, the state dict, the list of storage keys), then each storage in
/// that list's order as a little-endian i64 element count followed by its bytes.
fn parse_legacy(b: &[u8], path: &Path) -> Result<Parsed> {
    let perr = pickle_err(path);
    let mut at = 0usize;
    let mut next = |what: &str| -> Result<Value> {
        let (v, n) = parse_state_pickle(&b[at..], what, path)?;
        at += n;
        Ok(v)
    };
    next("the magic number")?;
    let version = next("the protocol version")?;
    if version.as_int() != Some(LEGACY_PROTOCOL) {
        return Err(perr(format!(
            "legacy torch.save protocol version {version} is not supported (only {LEGACY_PROTOCOL})"
        )));
    }
    let info = next("the system info")?;
    if info.get("little_endian").and_then(Value::as_bool) != Some(true) {
        return Err(perr(
            "the file was written on a big-endian machine (little-endian only)".into(),
        ));
    }
    let root = next("the state dict")?;
    let keys = next("the storage key list")?;
    let keys = keys
        .as_seq()
        .ok_or_else(|| perr(format!("the storage key list is a {}, not a list", keys.kind())))?;
    // Each storage's element size, from the tensors that use it.
    let mut sizes: BTreeMap<&str, usize> = BTreeMap::new();
    for (_, v) in state_dict_items(&root).unwrap_or(&[]) {
        if let Some((key, dtype)) = storage_of(v) {
            sizes.insert(key, dtype.size());
        }
    }
    let mut ranges: BTreeMap<String, Range<usize>> = BTreeMap::new();
    for k in keys {
        let key = k
            .as_str()
            .ok_or_else(|| perr(format!("storage key {k} is not a string")))?;
        let es = *sizes
            .get(key)
            .ok_or_else(|| perr(format!("storage `{key}` is listed but no tensor uses it")))?;
        let truncated = || {
            perr(format!(
                "storage `{key}` reaches past the end of the file; the file may be truncated"
            ))
        };
        let start = at.checked_add(8).filter(|&s| s <= b.len()).ok_or_else(truncated)?;
        let numel = u64::from_le_bytes(b[at..start].try_into().expect("8 bytes"));
        let end = usize::try_from(numel)
            .ok()
            .and_then(|n| n.checked_mul(es))
            .and_then(|len| start.checked_add(len))
            .filter(|&e| e <= b.len())
            .ok_or_else(truncated)?;
        if ranges.insert(key.to_string(), start..end).is_some() {
            return Err(perr(format!("storage `{key}` is listed twice")));
        }
        at = end;
    }
    let storage = |name: &str, key: &str| -> Result<Range<usize>> {
        ranges.get(key).cloned().ok_or_else(|| {
            perr(format!(
                "tensor `{name}`: storage `{key}` is not in the file's storage list"
            ))
        })
    };
    index_state_dict(&root, "the state dict", path, &storage)
}

/// The storage key and dtype a `_rebuild_tensor_v2` value refers to (to size the legacy
/// format's storages; [`rebuild_tensor`] validates the whole call).
fn storage_of(v: &Value) -> Option<(&str, DType)> {
    let Value::Reduce { args, .. } = v else { return None };
    let Value::PersId(pid) = args.as_seq()?.first()? else {
        return None;
    };
    let pid = pid.as_seq()?;
    Some((pid.get(2)?.as_str()?, storage_dtype(pid.get(1)?)?))
}

fn storage_dtype(v: &Value) -> Option<DType> {
    match v.as_global()? {
        ("torch", "BFloat16Storage") => Some(DType::BF16),
        ("torch", "HalfStorage") => Some(DType::F16),
        ("torch", "FloatStorage") => Some(DType::F32),
        _ => None,
    }
}

/// The (key, value) pairs of a dict, an `OrderedDict(...)` reduce, or either with a BUILD state.
fn state_dict_items(v: &Value) -> Option<&[(Value, Value)]> {
    match v {
        Value::Dict(items) => Some(items),
        Value::Build { obj, .. } => state_dict_items(obj),
        Value::Reduce { func, args } if func.is_global("collections", "OrderedDict") => match args.as_seq()? {
            [] => Some(&[]),
            [Value::Dict(items)] => Some(items),
            _ => None,
        },
        _ => None,
    }
}

fn to_usizes(v: &Value) -> Option<Vec<usize>> {
    v.as_seq()?
        .iter()
        .map(|x| x.as_int().and_then(|i| usize::try_from(i).ok()))
        .collect()
}

fn rebuild_tensor(
    v: &Value,
    name: &str,
    storage: &dyn Fn(&str, &str) -> Result<Range<usize>>,
    perr: &dyn Fn(String) -> WeightsError,
) -> Result<PthTensor> {
    let bad = |what: &str| perr(format!("tensor `{name}`: {what} (found {v})"));
    let Value::Reduce { func, args } = v else {
        return Err(bad("not a _rebuild_tensor_v2 call"));
    };
    if !func.is_global("torch._utils", "_rebuild_tensor_v2") {
        return Err(bad("not a _rebuild_tensor_v2 call"));
    }
    let args = args.as_seq().ok_or_else(|| bad("arguments are not a tuple"))?;
    if args.len() < 4 {
        return Err(bad("too few arguments"));
    }
    let Value::PersId(pid) = &args[0] else {
        return Err(bad("storage is not a persistent id"));
    };
    let pid = pid.as_seq().ok_or_else(|| bad("persistent id is not a tuple"))?;
    if pid.len() < 5 || pid[0].as_str() != Some("storage") {
        return Err(bad("persistent id is not ('storage', type, key, location, numel)"));
    }
    let dtype = storage_dtype(&pid[1]).ok_or_else(|| bad("unsupported storage type"))?;
    if pid.get(5).is_some_and(|m| *m != Value::None) {
        return Err(bad("a storage view (legacy view metadata) is not supported"));
    }
    let key = pid[2].as_str().ok_or_else(|| bad("storage key is not a string"))?;
    let storage_numel = pid[4]
        .as_int()
        .and_then(|n| usize::try_from(n).ok())
        .ok_or_else(|| bad("storage size is not an integer"))?;
    let offset = args[1]
        .as_int()
        .and_then(|n| usize::try_from(n).ok())
        .ok_or_else(|| bad("storage offset is not an integer"))?;
    let shape = to_usizes(&args[2]).ok_or_else(|| bad("size is not a tuple of integers"))?;
    let stride = to_usizes(&args[3]).ok_or_else(|| bad("stride is not a tuple of integers"))?;
    if stride.len() != shape.len() {
        return Err(bad("size and stride differ in length"));
    }
    let range = storage(name, key)?;
    let es = dtype.size();
    let have = range.len();
    if storage_numel.checked_mul(es).is_none_or(|n| n > have) {
        return Err(perr(format!(
            "tensor `{name}`: storage `{key}` holds {have} bytes, too few for {storage_numel} {dtype} elements; the file may be truncated"
        )));
    }
    let too_big = || {
        perr(format!(
            "tensor `{name}`: size {} stride {} offset {offset} reaches past its storage of {storage_numel} elements",
            fmt_shape(&shape),
            fmt_shape(&stride)
        ))
    };
    let numel = shape
        .iter()
        .try_fold(1usize, |a, &d| a.checked_mul(d))
        .ok_or_else(too_big)?;
    if numel > 0 {
        let last = shape
            .iter()
            .zip(&stride)
            .try_fold(offset, |a, (&d, &s)| a.checked_add((d - 1).checked_mul(s)?))
            .ok_or_else(too_big)?;
        if last >= storage_numel {
            return Err(perr(format!(
                "tensor `{name}`: size {} stride {} offset {offset} reaches past its storage of {storage_numel} elements",
                fmt_shape(&shape),
                fmt_shape(&stride)
            )));
        }
    }
    if numel > storage_numel {
        return Err(perr(format!(
            "tensor `{name}`: size {} holds {numel} elements, more than its storage `{key}` of {storage_numel} (overlapping stride-0 views are not supported)",
            fmt_shape(&shape)
        )));
    }
    Ok(PthTensor {
        storage: range,
        dtype,
        shape,
        offset,
        stride,
    })
}
