//! Regression tests for inputs found by fuzzing (issue 19): each was a crash or an
//! allocation abort from a file of a few hundred bytes; each is now a typed error.

use std::io::{Cursor, Write};
use std::path::Path;

use tc3r_io::{IoError, NpzReader};

/// A pickle that memoizes a `len`-byte string once and lists it `refs` times.
fn memo_bomb(len: usize, refs: usize) -> Vec<u8> {
    let mut p = b"\x80\x02X".to_vec();
    p.extend_from_slice(&(len as u32).to_le_bytes());
    p.extend(std::iter::repeat_n(b'a', len));
    p.extend_from_slice(b"q\x00(");
    for _ in 0..refs {
        p.extend_from_slice(b"h\x00");
    }
    p.extend_from_slice(b"l.");
    p
}

/// Finding 4 through the NPZ reader: a 1.4 KB deflated object array.
#[test]
fn npz_object_array_memo_bomb_is_refused() {
    let pkl = memo_bomb(1 << 20, 65_000);
    let header = "{'descr': '|O', 'fortran_order': False, 'shape': (2,), }";
    let mut npy = b"\x93NUMPY\x01\x00".to_vec();
    let pad = 64 - (10 + header.len() + 1) % 64;
    let h = format!("{header}{}\n", " ".repeat(pad % 64));
    npy.extend_from_slice(&(h.len() as u16).to_le_bytes());
    npy.extend_from_slice(h.as_bytes());
    npy.extend_from_slice(&pkl);
    let mut z = zip::ZipWriter::new(Cursor::new(Vec::new()));
    let opts = zip::write::SimpleFileOptions::default().compression_method(zip::CompressionMethod::Deflated);
    z.start_file("jpegs.npy", opts).unwrap();
    z.write_all(&npy).unwrap();
    let bytes = z.finish().unwrap().into_inner();
    assert!(bytes.len() < 8 << 10, "{} bytes", bytes.len());
    let e = NpzReader::new(Cursor::new(bytes)).unwrap().read("jpegs").unwrap_err();
    assert!(e.to_string().contains("memo bomb"), "{e}");
}

/// Patch the 32-bit sizes of a stored zip's first entry (local header and central directory).
fn with_declared_size(mut z: Vec<u8>, compressed: u32, uncompressed: u32) -> Vec<u8> {
    // local header: sizes at 18 and 22
    z[18..22].copy_from_slice(&compressed.to_le_bytes());
    z[22..26].copy_from_slice(&uncompressed.to_le_bytes());
    let cd = z.windows(4).position(|w| w == b"PK\x01\x02").unwrap();
    z[cd + 20..cd + 24].copy_from_slice(&compressed.to_le_bytes());
    z[cd + 24..cd + 28].copy_from_slice(&uncompressed.to_le_bytes());
    z
}

/// Finding 8: an entry's declared size reserved up to 1 GiB before reading.
#[test]
fn npz_declared_size_beyond_the_file_is_refused_before_allocating() {
    let a = tc3r_io::Array::new(vec![3], tc3r_io::ArrayData::F32(vec![1.0, 2.0, 3.0])).unwrap();
    let mut buf = Cursor::new(Vec::new());
    buf = tc3r_io::npz::write_npz_to(buf, &[("a", &a)], tc3r_io::NpzCompression::Stored).unwrap();
    let good = buf.into_inner();
    assert_eq!(NpzReader::new(Cursor::new(good.clone())).unwrap().read("a").unwrap(), a);
    for (c, u) in [(1 << 30, 1 << 30), (140, 1 << 30), (u32::MAX - 1, u32::MAX - 1)] {
        let bad = with_declared_size(good.clone(), c, u);
        let r = NpzReader::new(Cursor::new(bad)).and_then(|mut r| r.read("a"));
        let e = r.unwrap_err();
        assert!(matches!(&e, IoError::InEntry { .. } | IoError::Zip(_)), "{e:?}");
    }
}

/// Set the data window (xmin, ymin, xmax, ymax) of an EXR written by this crate.
fn exr_with_window(w: [i32; 4]) -> Vec<u8> {
    let dir = std::env::temp_dir().join(format!("tc3r-untrusted-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let p = dir.join("z.exr");
    tc3r_io::exr::write_exr_f32(&p, 2, 2, &[("Z", &[1.0, 2.0, 3.0, 4.0])]).unwrap();
    let mut b = std::fs::read(&p).unwrap();
    let key = b"dataWindow\0box2i\0";
    let at = b.windows(key.len()).position(|x| x == key).unwrap() + key.len() + 4;
    for (i, v) in w.iter().enumerate() {
        b[at + 4 * i..at + 4 * i + 4].copy_from_slice(&v.to_le_bytes());
    }
    b
}

/// Finding 7: the data window sized the decoder's buffers before any pixel was read.
#[test]
fn exr_data_window_beyond_the_file_or_ceiling_is_refused() {
    let p = Path::new("depth.exr");
    let ok = exr_with_window([0, 0, 1, 1]);
    let d = tc3r_io::exr::read_exr_depth_from_bytes(&ok, p, 1 << 20).unwrap();
    assert_eq!((d.width, d.height), (2, 2));
    for (window, why) in [
        ([0, 0, (1 << 29) - 1, 0], "ceiling"),      // 2^29 samples in one line
        ([0, 0, (1 << 20) - 1, 1], "cannot hold"),  // 2 Mi samples in a few hundred bytes
        ([0, 0, 0, (1 << 29) - 1], "offset table"), // 2^29 lines: millions of chunks
        ([-(1 << 29), -(1 << 29), (1 << 29) - 2, (1 << 29) - 2], ""), // 2^60 samples: any error
    ] {
        let b = exr_with_window(window);
        assert!(b.len() < 1024);
        let e = tc3r_io::exr::read_exr_depth_from_bytes(&b, p, tc3r_io::exr::DEFAULT_MAX_EXR_SAMPLES).unwrap_err();
        let msg = e.to_string();
        assert!(msg.contains("depth.exr") && msg.contains(why), "{window:?}: {msg}");
    }
}
