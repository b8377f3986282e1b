//! Regression tests for inputs found by fuzzing (issue 19): .pth files and zip containers
//! that panicked or allocated without bound in the reader are typed errors (the plan's
//! findings are in tc3r-model's `tests/untrusted.rs`).

use tc3r_weights::zip::write_stored_zip;
use tc3r_weights::{PthFile, WeightsError};

/// `data.pkl` of one tensor `w` over storage "0": `numel`, `size` and `stride` are pickle
/// opcodes (e.g. `K\x06`, `K\x02K\x03\x86`).
fn tensor_pickle(numel: &[u8], size: &[u8], stride: &[u8]) -> Vec<u8> {
    let mut p = b"\x80\x02}q\x00X\x01\x00\x00\x00wctorch._utils\n_rebuild_tensor_v2\n((X\x07\x00\x00\x00storagectorch\nBFloat16Storage\nX\x01\x00\x00\x000X\x03\x00\x00\x00cpu".to_vec();
    p.extend_from_slice(numel);
    p.extend_from_slice(b"tQK\x00");
    p.extend_from_slice(size);
    p.extend_from_slice(stride);
    p.extend_from_slice(b"\x89ccollections\nOrderedDict\n)RtRs.");
    p
}

fn pth(pkl: &[u8], data: &[u8]) -> Result<PthFile, WeightsError> {
    PthFile::from_bytes(
        write_stored_zip(&[("a/data.pkl", pkl), ("a/data/0", data)]),
        "crafted.pth",
    )
}

/// LONG1 of an 8-byte little-endian integer (below 2^63).
fn long1(v: u64) -> Vec<u8> {
    let mut b = vec![0x8a, 8];
    b.extend_from_slice(&v.to_le_bytes());
    b
}

/// [`tensor_pickle`] with a float32 storage.
fn f32_pickle(numel: &[u8], size: &[u8], stride: &[u8]) -> Vec<u8> {
    let p = tensor_pickle(numel, size, stride);
    let at = p.windows(15).position(|w| w == b"BFloat16Storage").unwrap();
    [&p[..at], b"FloatStorage".as_slice(), &p[at + 15..]].concat()
}

/// Findings 5 and 6: `storage_numel * elem_size` overflowed (then a slice panicked), and a
/// stride-0 view of shape (2, 2^32) over one element reserved 32 GiB.
#[test]
fn pth_sizes_that_overflow_or_exceed_the_storage_are_refused() {
    // sanity: the pickle is well-formed
    let ok = pth(
        &tensor_pickle(b"K\x02", b"K\x02\x85", b"K\x01\x85"),
        &[0, 0, 0x80, 0x3f],
    )
    .unwrap();
    assert_eq!(ok.tensor("w").unwrap().to_f32_vec().unwrap(), vec![0.0, 1.0]);
    // 5: 2^62 f32 elements: the byte count overflows
    let e = pth(&f32_pickle(&long1(1 << 62), b"K\x01\x85", b"K\x01\x85"), &[0, 0, 0, 0])
        .unwrap_err()
        .to_string();
    assert!(e.contains("crafted.pth") && e.contains("truncated"), "{e}");
    // 6: size (2, 2^32), stride (0, 0), one stored element
    let mut size = b"K\x02".to_vec();
    size.extend(long1(1 << 32));
    size.push(0x86);
    let e = pth(&tensor_pickle(b"K\x01", &size, b"K\x00K\x00\x86"), &[0, 0])
        .unwrap_err()
        .to_string();
    assert!(e.contains("`w`") && e.contains("more than its storage"), "{e}");
    // sizes whose product overflows, offsets past the storage through huge strides
    let mut size = long1(1 << 40);
    size.extend(long1(1 << 40));
    size.extend(long1(0)); // zero elements, but the product overflows before the zero
    size.push(b't');
    size.insert(0, b'(');
    assert!(pth(&tensor_pickle(b"K\x01", &size, b"(K\x00K\x00K\x00t"), &[0, 0]).is_err());
    let mut stride = long1(u64::MAX >> 2);
    stride.push(0x85);
    assert!(pth(&tensor_pickle(b"K\x02", b"K\x02\x85", &stride), &[0; 4]).is_err());
}

/// The zip crate's reader replaced the hand-written one: offsets past the end, a bad
/// central directory and a missing data.pkl are zip errors.
#[test]
fn corrupt_zip_offsets_are_zip_errors() {
    let good = write_stored_zip(&[("a/data.pkl", b"\x80\x02}."), ("a/data/0", &[1, 2])]);
    assert!(PthFile::from_bytes(good.clone(), "z.pth").unwrap().index().is_empty());
    let cd = good.windows(4).rposition(|w| w == b"PK\x01\x02").unwrap();
    for (at, v) in [(cd + 42, u32::MAX), (cd + 20, u32::MAX - 8), (cd + 42, 1)] {
        let mut b = good.clone();
        b[at..at + 4].copy_from_slice(&v.to_le_bytes());
        let e = PthFile::from_bytes(b, "z.pth").unwrap_err();
        assert!(
            matches!(e, WeightsError::Zip { .. } | WeightsError::Pickle { .. }),
            "{e:?}"
        );
    }
    let e = PthFile::from_bytes(write_stored_zip(&[("x", b"y")]), "z.pth").unwrap_err();
    assert!(e.to_string().contains("no data.pkl"), "{e}");
}
