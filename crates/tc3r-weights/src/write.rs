//! Writing safetensors files: whole from memory ([`write_safetensors`]), or streamed one
//! tensor at a time with a CRC-32 of each recorded in the header
//! ([`write_safetensors_streamed`], checked again by [`verify_crc32`]). Every writer writes a
//! temporary file beside the target and renames it into place, so a file under its final name
//! is always complete.

use std::borrow::Cow;
use std::collections::BTreeMap;
use std::fs::File;
use std::io::{Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};

use crate::dtype::DType;
use crate::error::{fmt_shape, Result, WeightsError};
use crate::file::TensorFile;
use crate::raw::RawTensor;

/// The metadata key prefix of a tensor's CRC-32 (8 lowercase hex digits), written by
/// [`write_safetensors_streamed`].
pub const CRC32_PREFIX: &str = "crc32.";

/// Name, dtype and shape of a tensor to be written by [`write_safetensors_streamed`].
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct TensorSpec {
    pub key: String,
    pub dtype: DType,
    pub shape: Vec<usize>,
}

impl TensorSpec {
    /// Bytes of the tensor's data (checked: a spec may come from anywhere).
    pub fn nbytes(&self) -> Option<usize> {
        self.shape.iter().try_fold(self.dtype.size(), |a, &d| a.checked_mul(d))
    }
}

/// Write f32 tensors as a safetensors file (row-major, little-endian).
pub fn write_safetensors_f32(path: &Path, tensors: &[(&str, &[usize], &[f32])]) -> Result<()> {
    let owned: Vec<RawTensor<'static>> = tensors
        .iter()
        .map(|(k, s, d)| RawTensor::from_f32(*k, s.to_vec(), d))
        .collect();
    write_safetensors(path, &owned)
}

/// Write tensors (any of the supported dtypes) as a safetensors file.
pub fn write_safetensors(path: &Path, tensors: &[RawTensor<'_>]) -> Result<()> {
    let mut sorted: Vec<&RawTensor<'_>> = tensors.iter().collect();
    sorted.sort_by(|a, b| a.key.cmp(&b.key));
    let specs: Vec<(TensorSpec, usize)> = sorted
        .iter()
        .map(|t| {
            let spec = TensorSpec {
                key: t.key.clone(),
                dtype: t.dtype,
                shape: t.shape.clone(),
            };
            (spec, t.bytes.len())
        })
        .collect();
    let header = header_bytes(&specs, &BTreeMap::new());
    atomic_file(path, |f| {
        f.write_all(&(header.len() as u64).to_le_bytes())
            .map_err(io_err(path))?;
        f.write_all(&header).map_err(io_err(path))?;
        for t in &sorted {
            f.write_all(&t.bytes).map_err(io_err(path))?;
        }
        Ok(())
    })
}

/// Write `tensors` as a safetensors file whose data is produced one tensor at a time by
/// `bytes(i)` (so a caller can read each from a device and drop it), in the given order,
/// with `metadata` plus a CRC-32 of each tensor (`crc32.<key>`) in the header. The header's
/// length does not depend on the checksums, so it is written last, over a placeholder of
/// the same length. Each `bytes(i)` must be exactly the tensor's size.
pub fn write_safetensors_streamed<'a>(
    path: &Path,
    tensors: &[TensorSpec],
    metadata: &BTreeMap<String, String>,
    bytes: &mut dyn FnMut(usize) -> Result<Cow<'a, [u8]>>,
) -> Result<()> {
    let mut sized = Vec::with_capacity(tensors.len());
    for t in tensors {
        let n = t.nbytes().ok_or_else(|| WeightsError::BadTensor {
            key: t.key.clone(),
            reason: format!("shape {} is too large to write", fmt_shape(&t.shape)),
        })?;
        sized.push((t.clone(), n));
    }
    let with_crcs = |crcs: &[u32]| {
        let mut meta = metadata.clone();
        for ((t, _), c) in sized.iter().zip(crcs) {
            meta.insert(format!("{CRC32_PREFIX}{}", t.key), format!("{c:08x}"));
        }
        header_bytes(&sized, &meta)
    };
    let placeholder = with_crcs(&vec![0; sized.len()]);
    atomic_file(path, |f| {
        f.write_all(&(placeholder.len() as u64).to_le_bytes())
            .map_err(io_err(path))?;
        f.write_all(&placeholder).map_err(io_err(path))?;
        let mut crcs = Vec::with_capacity(sized.len());
        for (i, (t, n)) in sized.iter().enumerate() {
            let b = bytes(i)?;
            if b.len() != *n {
                return Err(WeightsError::BadTensor {
                    key: t.key.clone(),
                    reason: format!(
                        "{} bytes given for {n} bytes of {} {}",
                        b.len(),
                        t.dtype,
                        fmt_shape(&t.shape)
                    ),
                });
            }
            crcs.push(crc32fast::hash(&b));
            f.write_all(&b).map_err(io_err(path))?;
        }
        let header = with_crcs(&crcs);
        debug_assert_eq!(header.len(), placeholder.len(), "fixed-width checksums");
        f.flush().map_err(io_err(path))?;
        f.get_mut().seek(SeekFrom::Start(8)).map_err(io_err(path))?;
        f.write_all(&header).map_err(io_err(path))?;
        Ok(())
    })
}

/// Check every tensor of `f` that has a `crc32.<key>` entry against its bytes; a mismatch (or
/// a malformed entry) names the file and the tensor. Returns how many were checked.
pub fn verify_crc32(f: &TensorFile) -> Result<usize> {
    let mut checked = 0;
    for (k, v) in f.metadata() {
        let Some(key) = k.strip_prefix(CRC32_PREFIX) else {
            continue;
        };
        let bad = |reason: String| WeightsError::BadTensor {
            key: format!("{}: {key}", f.path().display()),
            reason,
        };
        let want = u32::from_str_radix(v, 16).map_err(|_| bad(format!("checksum `{v}` is not hex")))?;
        let got = crc32fast::hash(f.bytes(key)?);
        if got != want {
            return Err(bad(format!(
                "CRC-32 {got:08x} differs from the recorded {want:08x}: the file is corrupt"
            )));
        }
        checked += 1;
    }
    Ok(checked)
}

/// The JSON header for `tensors` laid out in order, padded with spaces to a multiple of 8.
fn header_bytes(tensors: &[(TensorSpec, usize)], metadata: &BTreeMap<String, String>) -> Vec<u8> {
    let mut header = serde_json::Map::new();
    if !metadata.is_empty() {
        header.insert("__metadata__".into(), serde_json::json!(metadata));
    }
    let mut offset = 0usize;
    for (t, n) in tensors {
        header.insert(
            t.key.clone(),
            serde_json::json!({"dtype": t.dtype.name(), "shape": t.shape, "data_offsets": [offset, offset + n]}),
        );
        offset += n;
    }
    let mut h = serde_json::Value::Object(header).to_string().into_bytes();
    while !h.len().is_multiple_of(8) {
        h.push(b' ');
    }
    h
}

fn io_err(path: &Path) -> impl Fn(std::io::Error) -> WeightsError + '_ {
    move |source| WeightsError::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// Write `path` through `fill` into a temporary file beside it, synced and renamed into
/// place; on any error the temporary file is removed and `path` is untouched.
fn atomic_file(path: &Path, fill: impl FnOnce(&mut std::io::BufWriter<File>) -> Result<()>) -> Result<()> {
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let tmp: PathBuf = path.with_file_name(format!(".{name}.{}.tmp", std::process::id()));
    let io = io_err(path);
    let result = (|| {
        let mut f = std::io::BufWriter::new(File::create(&tmp).map_err(io_err(&tmp))?);
        fill(&mut f)?;
        f.flush().map_err(io_err(&tmp))?;
        f.get_ref().sync_all().map_err(io_err(&tmp))?;
        drop(f);
        std::fs::rename(&tmp, path).map_err(&io)
    })();
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    result
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tmp(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("tc3r-write-{}", std::process::id()));
        std::fs::create_dir_all(&d).unwrap();
        d.join(name)
    }

    #[test]
    fn streamed_file_reads_back_with_checksums() {
        let p = tmp("streamed.safetensors");
        let specs = vec![
            TensorSpec {
                key: "b".into(),
                dtype: DType::BF16,
                shape: vec![3],
            },
            TensorSpec {
                key: "a".into(),
                dtype: DType::F32,
                shape: vec![2, 2],
            },
        ];
        let data: Vec<Vec<u8>> = vec![
            vec![1, 2, 3, 4, 5, 6],
            bytemuck::cast_slice(&[1f32, 2., 3., 4.]).to_vec(),
        ];
        let meta = BTreeMap::from([("kind".to_string(), "test".to_string())]);
        write_safetensors_streamed(&p, &specs, &meta, &mut |i| Ok(Cow::Borrowed(&data[i]))).unwrap();
        let f = TensorFile::open(&p).unwrap();
        assert_eq!(f.bytes("b").unwrap(), &data[0][..]);
        assert_eq!(f.tensor("a").unwrap().to_f32_vec().unwrap(), vec![1., 2., 3., 4.]);
        assert_eq!(f.metadata()["kind"], "test");
        assert_eq!(verify_crc32(&f).unwrap(), 2);
        // a flipped data byte is found
        let mut bytes = std::fs::read(&p).unwrap();
        let last = bytes.len() - 1;
        bytes[last] ^= 1;
        let g = TensorFile::from_bytes(bytes, "flipped").unwrap();
        let e = verify_crc32(&g).unwrap_err().to_string();
        assert!(e.contains("corrupt") && e.contains("flipped"), "{e}");
    }

    #[test]
    fn failed_stream_leaves_nothing() {
        let p = tmp("failed.safetensors");
        let specs = vec![TensorSpec {
            key: "x".into(),
            dtype: DType::F32,
            shape: vec![2],
        }];
        let e = write_safetensors_streamed(&p, &specs, &BTreeMap::new(), &mut |_| Ok(Cow::Owned(vec![0; 3])));
        assert!(e.unwrap_err().to_string().contains("3 bytes given"));
        assert!(!p.exists());
        let dir: Vec<_> = std::fs::read_dir(p.parent().unwrap()).unwrap().collect();
        assert!(
            dir.iter()
                .all(|e| !e.as_ref().unwrap().file_name().to_string_lossy().contains("failed")),
            "a temporary file was left behind"
        );
    }
}
