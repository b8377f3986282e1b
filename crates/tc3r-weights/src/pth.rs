//! Torch `.pth` (zip + pickle) state dicts: memory-mapped, tensors read in place.
//!
//! The pickle is parsed by the restricted unpickler of `tc3r_io::pickle` with only these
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

use tc3r_io::pickle::{self, PickleError, Value};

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

fn parse_pth(b: &[u8], path: &Path) -> Result<Parsed> {
    let zerr = |reason: String| WeightsError::Zip {
        path: path.to_path_buf(),
        reason,
    };
    let perr = |reason: String| WeightsError::Pickle {
        path: path.to_path_buf(),
        reason,
    };
    let zip = ZipIndex::parse(b).map_err(zerr)?;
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
    let root = pickle::parse(&b[pkl.data.clone()], PTH_ALLOWED_GLOBALS).map_err(|e| match e {
        PickleError::ForbiddenGlobal { module, name, .. } => perr(format!(
            "data.pkl references the global `{module}.{name}`, which a plain tensor state dict does not need; refusing to load it"
        )),
        other => perr(format!("data.pkl: {other}")),
    })?;
    let items = state_dict_items(&root).ok_or_else(|| {
        perr(format!(
            "data.pkl is not a dict of tensors (top level is a {})",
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
        let t = rebuild_tensor(v, &name, &archive, &zip, &perr)?;
        index.insert(name.clone(), t.dtype, t.shape.clone());
        tensors.insert(name, t);
    }
    Ok((index, tensors))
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
    archive: &str,
    zip: &ZipIndex,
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
    let dtype = match pid[1].as_global() {
        Some(("torch", "BFloat16Storage")) => DType::BF16,
        Some(("torch", "HalfStorage")) => DType::F16,
        Some(("torch", "FloatStorage")) => DType::F32,
        _ => return Err(bad("unsupported storage type")),
    };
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
    let es = dtype.size();
    let have = entry.data.len();
    if storage_numel.checked_mul(es).is_none_or(|n| n > have) {
        return Err(perr(format!(
            "tensor `{name}`: storage `{entry_name}` holds {have} bytes, too few for {storage_numel} {dtype} elements; the file may be truncated"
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
            "tensor `{name}`: size {} holds {numel} elements, more than its storage `{entry_name}` of {storage_numel} (overlapping stride-0 views are not supported)",
            fmt_shape(&shape)
        )));
    }
    Ok(PthTensor {
        storage: entry.data.clone(),
        dtype,
        shape,
        offset,
        stride,
    })
}
