use std::path::PathBuf;

use tc3r_weights::zip::write_stored_zip;
use tc3r_weights::{DType, PthFile, TensorSource, WeightsError};

fn golden(rel: &str) -> PathBuf {
    PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../../tests/golden")).join(rel)
}

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("tc3r-pth-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d.join(name)
}

#[test]
fn t5_tiny_loads() {
    let f = PthFile::open(golden("t5/t5_tiny_bf16.pth")).unwrap();
    assert_eq!(f.index().len(), 22);
    let emb = f.tensor("token_embedding.weight").unwrap();
    assert_eq!(emb.dtype, DType::BF16);
    assert_eq!(emb.shape, vec![64, 32]);
    assert!(matches!(emb.bytes, std::borrow::Cow::Borrowed(_)), "read in place");
    let v = emb.to_f32_vec().unwrap();
    assert!(v.iter().all(|x| x.is_finite()) && v.iter().any(|x| *x != 0.0));
    assert_eq!(f.tensor("blocks.1.ffn.fc2.weight").unwrap().shape, vec![32, 48]);
    assert_eq!(f.raw("norm.weight").unwrap().shape, vec![32]);
    assert!(f.tensor("nope").unwrap_err().to_string().contains("nope"));
}

/// data.pkl of one tensor `w` = storage "0" (6 bf16 values) viewed with the given size/stride.
fn tensor_pickle(global: &[u8], size: &[u8], stride: &[u8], offset: u8) -> Vec<u8> {
    let mut p =
        b"\x80\x02}q\x00X\x01\x00\x00\x00wctorch._utils\n_rebuild_tensor_v2\n((X\x07\x00\x00\x00storagec".to_vec();
    p.extend_from_slice(global);
    p.extend_from_slice(b"X\x01\x00\x00\x000X\x03\x00\x00\x00cpuK\x06tQK");
    p.push(offset);
    p.extend_from_slice(size);
    p.extend_from_slice(stride);
    p.extend_from_slice(b"\x89ccollections\nOrderedDict\n)RtRs.");
    p
}

fn bf16_bytes(v: &[f32]) -> Vec<u8> {
    tc3r_dtype::from_f32(DType::BF16, v).unwrap()
}

#[test]
fn crafted_contiguous_and_strided() {
    let data = bf16_bytes(&[0.0, 1.0, 2.0, 3.0, 4.0, 5.0]);
    // contiguous (2, 3), stride (3, 1)
    let pkl = tensor_pickle(b"torch\nBFloat16Storage\n", b"K\x02K\x03\x86", b"K\x03K\x01\x86", 0);
    let p = tmp("contig.pth");
    std::fs::write(
        &p,
        write_stored_zip(&[
            ("arch/data.pkl", &pkl),
            ("arch/byteorder", b"little"),
            ("arch/data/0", &data),
        ]),
    )
    .unwrap();
    let f = PthFile::open(&p).unwrap();
    let t = f.tensor("w").unwrap();
    assert_eq!(t.shape, vec![2, 3]);
    assert_eq!(t.to_f32_vec().unwrap(), vec![0.0, 1.0, 2.0, 3.0, 4.0, 5.0]);
    // transposed view (3, 2), stride (1, 3): copied in row-major order
    let pkl = tensor_pickle(b"torch\nBFloat16Storage\n", b"K\x03K\x02\x86", b"K\x01K\x03\x86", 0);
    let p = tmp("strided.pth");
    std::fs::write(&p, write_stored_zip(&[("arch/data.pkl", &pkl), ("arch/data/0", &data)])).unwrap();
    let t = PthFile::open(&p).unwrap().tensor("w").unwrap().into_owned();
    assert_eq!(t.to_f32_vec().unwrap(), vec![0.0, 3.0, 1.0, 4.0, 2.0, 5.0]);
    // offset 1, size (5,): elements 1..6
    let pkl = tensor_pickle(b"torch\nBFloat16Storage\n", b"K\x05\x85", b"K\x01\x85", 1);
    let p = tmp("offset.pth");
    std::fs::write(&p, write_stored_zip(&[("arch/data.pkl", &pkl), ("arch/data/0", &data)])).unwrap();
    let t = PthFile::open(&p).unwrap().tensor("w").unwrap().into_owned();
    assert_eq!(t.to_f32_vec().unwrap(), vec![1.0, 2.0, 3.0, 4.0, 5.0]);
    // out of bounds view
    let pkl = tensor_pickle(b"torch\nBFloat16Storage\n", b"K\x07\x85", b"K\x01\x85", 0);
    let p = tmp("oob.pth");
    std::fs::write(&p, write_stored_zip(&[("arch/data.pkl", &pkl), ("arch/data/0", &data)])).unwrap();
    let e = PthFile::open(&p).unwrap_err().to_string();
    assert!(
        e.contains("oob.pth") && e.contains("`w`") && e.contains("past its storage"),
        "{e}"
    );
    // storage entry shorter than its declared size (truncated)
    let pkl = tensor_pickle(b"torch\nBFloat16Storage\n", b"K\x06\x85", b"K\x01\x85", 0);
    let p = tmp("short.pth");
    std::fs::write(
        &p,
        write_stored_zip(&[("arch/data.pkl", &pkl), ("arch/data/0", &data[..8])]),
    )
    .unwrap();
    let e = PthFile::open(&p).unwrap_err().to_string();
    assert!(e.contains("short.pth") && e.contains("truncated"), "{e}");
}

#[test]
fn unknown_global_is_refused() {
    let data = bf16_bytes(&[0.0; 6]);
    let pkl = tensor_pickle(b"torch\nDoubleStorage\n", b"K\x06\x85", b"K\x01\x85", 0);
    let p = tmp("double.pth");
    std::fs::write(&p, write_stored_zip(&[("arch/data.pkl", &pkl), ("arch/data/0", &data)])).unwrap();
    let e = PthFile::open(&p).unwrap_err();
    assert!(matches!(e, WeightsError::Pickle { .. }), "{e}");
    let msg = e.to_string();
    assert!(
        msg.contains("torch.DoubleStorage") && msg.contains("double.pth"),
        "{msg}"
    );
    // the classic: os.system("ls")
    let pkl = b"\x80\x02cos\nsystem\nq\x00X\x02\x00\x00\x00lsq\x01\x85q\x02Rq\x03.";
    let p = tmp("evil.pth");
    std::fs::write(&p, write_stored_zip(&[("evil/data.pkl", pkl)])).unwrap();
    let msg = PthFile::open(&p).unwrap_err().to_string();
    assert!(
        msg.contains("`os.system`") && msg.contains("evil.pth") && msg.contains("refusing"),
        "{msg}"
    );
}

#[test]
fn ordered_dict_top_level() {
    // torch.save(model.state_dict()) pickles an OrderedDict: GLOBAL, EMPTY_TUPLE, REDUCE, SETITEMS
    let data = bf16_bytes(&[1.0, 2.0]);
    // bytes as Python's pickle writes them (protocol 2, torch-style persistent id)
    let pkl = b"\x80\x02ccollections\nOrderedDict\nq\x00)Rq\x01X\x01\x00\x00\x00wq\x02ctorch._utils\n_rebuild_tensor_v2\nq\x03((X\x07\x00\x00\x00storageq\x04ctorch\nBFloat16Storage\nq\x05X\x01\x00\x00\x000q\x06X\x03\x00\x00\x00cpuq\x07K\x02tq\x08QK\x00K\x02\x85q\tK\x01\x85q\n\x89h\x00)Rq\x0btq\x0cRq\rs.";
    let p = tmp("od.pth");
    std::fs::write(&p, write_stored_zip(&[("od/data.pkl", pkl), ("od/data/0", &data)])).unwrap();
    match PthFile::open(&p) {
        Ok(f) => assert_eq!(f.tensor("w").unwrap().to_f32_vec().unwrap(), vec![1.0, 2.0]),
        Err(e) => panic!("OrderedDict state dict refused: {e}"),
    }
}

#[test]
fn corrupt_zip_fails_naming_file() {
    let bytes = std::fs::read(golden("t5/t5_tiny_bf16.pth")).unwrap();
    let p = tmp("cut.pth");
    std::fs::write(&p, &bytes[..bytes.len() / 2]).unwrap();
    let msg = PthFile::open(&p).unwrap_err().to_string();
    assert!(msg.contains("cut.pth"), "{msg}");
    std::fs::write(&p, b"PK\x03\x04 nonsense").unwrap();
    assert!(PthFile::open(&p).unwrap_err().to_string().contains("cut.pth"));
}

/// A zip64 archive (all 32-bit sizes/offsets set to 0xFFFFFFFF, real values in zip64 extras).
fn write_zip64(entries: &[(String, Vec<u8>)]) -> Vec<u8> {
    let mut out = Vec::new();
    let mut central = Vec::new();
    for (name, data) in entries {
        let off = out.len() as u64;
        let crc = tc3r_weights::zip::crc32(data);
        let sz = data.len() as u64;
        out.extend_from_slice(&0x0403_4b50u32.to_le_bytes());
        out.extend_from_slice(&[45, 0, 0, 0, 0, 0, 0, 0, 0, 0]);
        out.extend_from_slice(&crc.to_le_bytes());
        out.extend_from_slice(&u32::MAX.to_le_bytes());
        out.extend_from_slice(&u32::MAX.to_le_bytes());
        out.extend_from_slice(&(name.len() as u16).to_le_bytes());
        out.extend_from_slice(&20u16.to_le_bytes());
        out.extend_from_slice(name.as_bytes());
        out.extend_from_slice(&1u16.to_le_bytes());
        out.extend_from_slice(&16u16.to_le_bytes());
        out.extend_from_slice(&sz.to_le_bytes());
        out.extend_from_slice(&sz.to_le_bytes());
        out.extend_from_slice(data);
        central.extend_from_slice(&0x0201_4b50u32.to_le_bytes());
        central.extend_from_slice(&[45, 0, 45, 0, 0, 0, 0, 0, 0, 0, 0, 0]);
        central.extend_from_slice(&crc.to_le_bytes());
        central.extend_from_slice(&u32::MAX.to_le_bytes());
        central.extend_from_slice(&u32::MAX.to_le_bytes());
        central.extend_from_slice(&(name.len() as u16).to_le_bytes());
        central.extend_from_slice(&28u16.to_le_bytes());
        central.extend_from_slice(&[0; 10]);
        central.extend_from_slice(&u32::MAX.to_le_bytes());
        central.extend_from_slice(name.as_bytes());
        central.extend_from_slice(&1u16.to_le_bytes());
        central.extend_from_slice(&24u16.to_le_bytes());
        central.extend_from_slice(&sz.to_le_bytes());
        central.extend_from_slice(&sz.to_le_bytes());
        central.extend_from_slice(&off.to_le_bytes());
    }
    let cd_off = out.len() as u64;
    let cd_len = central.len() as u64;
    out.extend_from_slice(&central);
    let rec = out.len() as u64;
    out.extend_from_slice(&0x0606_4b50u32.to_le_bytes());
    out.extend_from_slice(&44u64.to_le_bytes());
    out.extend_from_slice(&[45, 0, 45, 0, 0, 0, 0, 0, 0, 0, 0, 0]);
    out.extend_from_slice(&(entries.len() as u64).to_le_bytes());
    out.extend_from_slice(&(entries.len() as u64).to_le_bytes());
    out.extend_from_slice(&cd_len.to_le_bytes());
    out.extend_from_slice(&cd_off.to_le_bytes());
    out.extend_from_slice(&0x0706_4b50u32.to_le_bytes());
    out.extend_from_slice(&0u32.to_le_bytes());
    out.extend_from_slice(&rec.to_le_bytes());
    out.extend_from_slice(&1u32.to_le_bytes());
    out.extend_from_slice(&0x0605_4b50u32.to_le_bytes());
    out.extend_from_slice(&[0; 4]);
    out.extend_from_slice(&[0xFF; 4]);
    out.extend_from_slice(&[0xFF; 8]);
    out.extend_from_slice(&0u16.to_le_bytes());
    out
}

#[test]
fn zip64_archive_reads_the_same() {
    let bytes = std::fs::read(golden("t5/t5_tiny_bf16.pth")).unwrap();
    let idx = tc3r_weights::zip::ZipIndex::parse(&bytes).unwrap();
    let entries: Vec<(String, Vec<u8>)> = idx
        .entries
        .values()
        .map(|e| (e.name.clone(), bytes[e.data.clone()].to_vec()))
        .collect();
    let p = tmp("zip64.pth");
    std::fs::write(&p, write_zip64(&entries)).unwrap();
    let a = PthFile::open(golden("t5/t5_tiny_bf16.pth")).unwrap();
    let b = PthFile::open(&p).unwrap();
    assert_eq!(a.index().tensors, b.index().tensors);
    for k in a.names() {
        assert_eq!(a.tensor(k).unwrap().bytes, b.tensor(k).unwrap().bytes, "{k}");
    }
}

fn data(rel: &str) -> PathBuf {
    PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/tests/data")).join(rel)
}

/// `torch.save` of a one-tensor OrderedDict (one SETITEM), as torch writes it.
#[test]
fn one_entry_ordered_dict_from_torch_save() {
    let f = PthFile::open(data("one_entry.pth")).unwrap();
    assert_eq!(f.index().len(), 1);
    assert_eq!(f.tensor("w").unwrap().to_f32_vec().unwrap(), vec![1.0, 2.0]);
}

/// The legacy (pre-zip) `torch.save` format: five pickles, then the storages.
#[test]
fn legacy_format_loads() {
    let f = PthFile::open(data("legacy.pth")).unwrap();
    assert_eq!(f.names().collect::<Vec<_>>(), vec!["h", "v", "w"]);
    let w = f.tensor("w").unwrap();
    assert_eq!((w.dtype, w.shape.clone()), (DType::BF16, vec![2]));
    assert!(matches!(w.bytes, std::borrow::Cow::Borrowed(_)), "read in place");
    assert_eq!(w.to_f32_vec().unwrap(), vec![1.0, 2.0]);
    // arange(6).reshape(2, 3).t(): a non-contiguous view, copied out row-major
    let v = f.tensor("v").unwrap();
    assert_eq!((v.dtype, v.shape.clone()), (DType::F32, vec![3, 2]));
    assert_eq!(v.to_f32_vec().unwrap(), vec![0.0, 3.0, 1.0, 4.0, 2.0, 5.0]);
    let h = f.tensor("h").unwrap();
    assert_eq!(h.dtype, DType::F16);
    assert_eq!(h.to_f32_vec().unwrap(), vec![0.5, -1.0, 3.0, 4.0]);
}

/// A legacy file cut anywhere is a typed error naming the file, never a panic.
#[test]
fn legacy_format_truncated_is_an_error() {
    let bytes = std::fs::read(data("legacy.pth")).unwrap();
    for cut in [20, 100, 300, bytes.len() - 30, bytes.len() - 1] {
        let p = tmp(&format!("legacy_cut_{cut}.pth"));
        std::fs::write(&p, &bytes[..cut]).unwrap();
        let e = PthFile::open(&p).unwrap_err();
        assert!(matches!(e, WeightsError::Pickle { .. }), "cut {cut}: {e}");
        assert!(e.to_string().contains(&format!("legacy_cut_{cut}.pth")), "{e}");
    }
}
