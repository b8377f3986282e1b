//! What identifies a weight source's content cheaply: the digest that keys caches of results
//! derived from weights (merged weights, a null context), so a cache made from other files,
//! or from the same file since rewritten, is never taken for this one.

use sha2::{Digest, Sha256};

use crate::error::Result;
use crate::file::TensorSource;

/// Bytes read from each end of every tensor for [`fingerprint`].
pub const FINGERPRINT_SAMPLE_BYTES: usize = 256;

/// A SHA-256 over every tensor's name, dtype and shape and the first and last
/// [`FINGERPRINT_SAMPLE_BYTES`] bytes of its data, plus the file's length and modification time
/// when the source is a file. Reads a few pages per tensor, not the weights: two files that
/// differ only inside their tensors' middles (never the case for different checkpoints, whose
/// every tensor differs) would share a fingerprint. Hex, 64 characters.
pub fn fingerprint(src: &dyn TensorSource) -> Result<String> {
    let mut h = Sha256::new();
    if let Ok(meta) = std::fs::metadata(src.path()) {
        h.update(meta.len().to_le_bytes());
        if let Ok(t) = meta.modified() {
            let ns = t.duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_nanos());
            h.update(ns.to_le_bytes());
        }
    }
    for (key, info) in &src.index().tensors {
        h.update((key.len() as u64).to_le_bytes());
        h.update(key.as_bytes());
        h.update(info.dtype.name().as_bytes());
        for d in &info.shape {
            h.update((*d as u64).to_le_bytes());
        }
        let t = src.raw(key)?;
        let b = &t.bytes[..];
        let n = b.len().min(FINGERPRINT_SAMPLE_BYTES);
        h.update(&b[..n]);
        h.update(&b[b.len() - n..]);
        src.release(key);
    }
    Ok(hex(&h.finalize()))
}

/// A SHA-256 of `bytes`, hex.
pub fn sha256_hex(bytes: &[u8]) -> String {
    hex(&Sha256::digest(bytes))
}

fn hex(b: &[u8]) -> String {
    b.iter().map(|x| format!("{x:02x}")).collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::file::MemorySource;
    use crate::raw::RawTensor;

    #[test]
    fn fingerprint_follows_content() {
        let source = |shape: Vec<usize>, data: &[f32]| {
            let mut m = MemorySource::new("a");
            m.insert(RawTensor::from_f32("w", shape, data));
            m
        };
        let a = source(vec![2, 2], &[1.0, 2.0, 3.0, 4.0]);
        let b = source(vec![2, 2], &[1.0, 2.0, 3.0, 5.0]);
        let c = source(vec![4], &[1.0, 2.0, 3.0, 4.0]);
        let fa = fingerprint(&a).unwrap();
        assert_eq!(fa.len(), 64);
        assert_eq!(fa, fingerprint(&a).unwrap());
        assert_ne!(fa, fingerprint(&b).unwrap(), "data");
        assert_ne!(fa, fingerprint(&c).unwrap(), "shape");
    }
}
