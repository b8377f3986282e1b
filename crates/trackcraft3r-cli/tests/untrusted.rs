//! The binary on the files that fuzzing found (issue 19): each used to panic (exit 101) or
//! abort on an allocation (134); each is now a clean failure, exit status 1 with a message.

use crate::common;
use common::{golden, s};

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use tc3r_weights::{write_safetensors, RawTensor, TensorFile};

/// Runs the binary and checks that it failed cleanly: exit status 1, no panic.
fn fails(args: &[&str]) -> String {
    let out: Output = Command::new(env!("CARGO_BIN_EXE_trackcraft3r"))
        .args(args)
        .output()
        .expect("run trackcraft3r");
    let err = String::from_utf8_lossy(&out.stderr).into_owned();
    assert!(!err.contains("panicked"), "the binary panicked: {err}");
    assert_eq!(out.status.code(), Some(1), "{err}");
    err
}

/// The golden file `name` (tiny case) with `edit` applied, written to `dir`.
fn file_with(dir: &Path, name: &str, edit: impl Fn(&mut Vec<RawTensor<'static>>)) -> PathBuf {
    let f = TensorFile::open(golden("tiny").join(name)).unwrap();
    let mut ts: Vec<RawTensor<'static>> = f.names().map(|k| f.tensor(k).unwrap().into_owned()).collect();
    edit(&mut ts);
    let p = dir.join(name);
    write_safetensors(&p, &ts).unwrap();
    p
}

/// The golden checkpoint with `edit` applied, written to `dir`.
fn checkpoint_with(dir: &Path, edit: impl Fn(&mut Vec<RawTensor<'static>>)) -> PathBuf {
    file_with(dir, "trackcraft3r.safetensors", edit)
}

fn model_args(ckpt: &Path) -> Vec<String> {
    let case = golden("tiny");
    [
        "--base".to_string(),
        s(&case.join("base_dit.safetensors")).into(),
        "--checkpoint".into(),
        s(ckpt).into(),
        "--null-context".into(),
        s(&case.join("null_context.safetensors")).into(),
        "--config".into(),
        s(&case.join("config.json")).into(),
        "--device".into(),
        "cpu".into(),
    ]
    .to_vec()
}

/// Finding 1: a 0-d tensor where a matrix is expected (`inspect` and `track` panicked).
#[test]
fn zero_dim_tensor_fails_inspect_and_track() {
    let dir = tempfile::tempdir().unwrap();
    let ckpt = checkpoint_with(dir.path(), |ts| {
        let t = ts
            .iter_mut()
            .find(|t| t.key == "pipe.dit.patch_embedding.weight")
            .unwrap();
        t.shape = vec![];
        t.bytes = std::borrow::Cow::Owned(vec![0; 4]);
    });
    let base = golden("tiny/base_dit.safetensors");
    let err = fails(&["inspect", s(&base), s(&ckpt)]);
    assert!(err.contains("patch_embedding.weight"), "{err}");
    let mut a = vec!["track".to_string()];
    a.extend(model_args(&ckpt));
    a.extend([
        "--input".into(),
        s(&golden("tiny/input.npz")).into(),
        "--output".into(),
        s(&dir.path().join("out.npz")).into(),
    ]);
    let a: Vec<&str> = a.iter().map(String::as_str).collect();
    let err = fails(&a);
    assert!(err.contains("patch_embedding.weight"), "{err}");
    assert!(!dir.path().join("out.npz").exists());
}

/// Finding 2: a layer count from a key name drove an allocation loop (`inspect`: 134).
#[test]
fn huge_layer_index_in_a_key_fails_inspect() {
    let dir = tempfile::tempdir().unwrap();
    let base = file_with(dir.path(), "base_dit.safetensors", |ts| {
        let mut t = ts.iter().find(|t| t.key.ends_with("norm3.weight")).unwrap().clone();
        t.key = "blocks.100000000000.norm3.weight".into();
        ts.push(t);
    });
    let ckpt = golden("tiny/trackcraft3r.safetensors");
    let err = fails(&["inspect", s(&base), s(&ckpt)]);
    assert!(err.contains("num_layers"), "{err}");
}

/// Finding 4: a 1.4 KB NPZ whose object array expands to 64 GB (`track --input`: 134).
#[test]
fn memo_bomb_npz_fails_track() {
    let dir = tempfile::tempdir().unwrap();
    let mut pkl = b"\x80\x02X".to_vec();
    pkl.extend_from_slice(&(1u32 << 20).to_le_bytes());
    pkl.extend(std::iter::repeat_n(b'a', 1 << 20));
    pkl.extend_from_slice(b"q\x00(");
    for _ in 0..65_000 {
        pkl.extend_from_slice(b"h\x00");
    }
    pkl.extend_from_slice(b"l.");
    let h = "{'descr': '|O', 'fortran_order': False, 'shape': (2,), }";
    let h = format!("{h}{}\n", " ".repeat(64 - (10 + h.len() + 1) % 64));
    let mut npy = b"\x93NUMPY\x01\x00".to_vec();
    npy.extend_from_slice(&(h.len() as u16).to_le_bytes());
    npy.extend_from_slice(h.as_bytes());
    npy.extend_from_slice(&pkl);
    let mut z = zip::ZipWriter::new(std::io::Cursor::new(Vec::new()));
    let opts = zip::write::SimpleFileOptions::default().compression_method(zip::CompressionMethod::Deflated);
    z.start_file("images_jpeg_bytes.npy", opts).unwrap();
    z.write_all(&npy).unwrap();
    let bytes = z.finish().unwrap().into_inner();
    let p = dir.path().join("bomb.npz");
    std::fs::write(&p, bytes).unwrap();
    let mut a = vec!["track".to_string()];
    a.extend(model_args(&golden("tiny/trackcraft3r.safetensors")));
    a.extend([
        "--input".into(),
        s(&p).into(),
        "--output".into(),
        s(&dir.path().join("out.npz")).into(),
    ]);
    let a: Vec<&str> = a.iter().map(String::as_str).collect();
    let err = fails(&a);
    assert!(err.contains("memo bomb"), "{err}");
}

/// torch-style data.pkl of one tensor `w` (FloatStorage "0"); `numel`, `size`, `stride`
/// are pickle opcodes.
fn pth_with(numel: &[u8], size: &[u8], stride: &[u8], data: &[u8]) -> Vec<u8> {
    let mut p = b"\x80\x02}q\x00X\x01\x00\x00\x00wctorch._utils\n_rebuild_tensor_v2\n((X\x07\x00\x00\x00storagectorch\nFloatStorage\nX\x01\x00\x00\x000X\x03\x00\x00\x00cpu".to_vec();
    p.extend_from_slice(numel);
    p.extend_from_slice(b"tQK\x00");
    p.extend_from_slice(size);
    p.extend_from_slice(stride);
    p.extend_from_slice(b"\x89ccollections\nOrderedDict\n)RtRs.");
    tc3r_weights::zip::write_stored_zip(&[("a/data.pkl", &p), ("a/data/0", data)])
}

/// Findings 5 and 6 (`null-context`: 101 and 134).
#[test]
fn overflowing_and_stride0_pth_fail_null_context() {
    let dir = tempfile::tempdir().unwrap();
    let mut big = vec![0x8a, 8];
    big.extend_from_slice(&(1u64 << 62).to_le_bytes());
    let mut wide = b"K\x02\x8a\x08".to_vec();
    wide.extend_from_slice(&(1u64 << 32).to_le_bytes());
    wide.push(0x86);
    for (name, bytes) in [
        ("overflow.pth", pth_with(&big, b"K\x01\x85", b"K\x01\x85", &[0; 4])),
        ("stride0.pth", pth_with(b"K\x01", &wide, b"K\x00K\x00\x86", &[0; 4])),
    ] {
        let p = dir.path().join(name);
        std::fs::write(&p, bytes).unwrap();
        let out = dir.path().join("nc.safetensors");
        let err = fails(&["null-context", "--t5", s(&p), "--output", s(&out)]);
        assert!(err.contains(name) && err.contains("`w`"), "{err}");
        assert!(!out.exists());
    }
}

/// Finding 7: a few hundred bytes of EXR asked for gigabytes (`track --depth DIR`: 134).
#[test]
fn exr_depth_with_a_huge_data_window_fails_track() {
    let dir = tempfile::tempdir().unwrap();
    let input = tc3r_io::npz::read_npz(golden("tiny/input.npz")).unwrap();
    let rgb = &input["rgb"];
    let (t, h, w) = (rgb.shape[0], rgb.shape[1], rgb.shape[2]);
    let px = match &rgb.data {
        tc3r_io::ArrayData::U8(v) => v.clone(),
        other => panic!("{}", other.descr()),
    };
    let frames = dir.path().join("frames");
    let depth = dir.path().join("depth");
    std::fs::create_dir_all(&frames).unwrap();
    std::fs::create_dir_all(&depth).unwrap();
    let hw = h * w;
    for f in 0..t {
        let png = tc3r_io::image::encode_png(w as u32, h as u32, 3, &px[f * hw * 3..(f + 1) * hw * 3]).unwrap();
        std::fs::write(frames.join(format!("{f:03}.png")), png).unwrap();
        let z = vec![2.0f32; hw];
        let p = depth.join(format!("{f:03}.exr"));
        tc3r_io::exr::write_exr_f32(&p, w, h, &[("Z", &z)]).unwrap();
        if f == 1 {
            // data window 2^20 x 2 pixels in a few hundred bytes
            let mut b = std::fs::read(&p).unwrap();
            let key = b"dataWindow\0box2i\0";
            let at = b.windows(key.len()).position(|x| x == key).unwrap() + key.len() + 4;
            b[at + 8..at + 12].copy_from_slice(&((1i32 << 20) - 1).to_le_bytes());
            b[at + 12..at + 16].copy_from_slice(&1i32.to_le_bytes());
            std::fs::write(&p, b).unwrap();
        }
    }
    let k = dir.path().join("k.json");
    std::fs::write(&k, br#"{"fx": 60, "fy": 60, "cx": 48, "cy": 32}"#).unwrap();
    let mut a = vec!["track".to_string()];
    a.extend(model_args(&golden("tiny/trackcraft3r.safetensors")));
    a.extend([
        "--frames-dir".into(),
        s(&frames).into(),
        "--depth".into(),
        s(&depth).into(),
        "--intrinsics".into(),
        s(&k).into(),
        "--output".into(),
        s(&dir.path().join("out.npz")).into(),
    ]);
    let a: Vec<&str> = a.iter().map(String::as_str).collect();
    let err = fails(&a);
    assert!(err.contains("001.exr") && err.contains("cannot hold"), "{err}");
}

/// `metrics --variant tapvid3d`: the paper's keys; without --focal a clean error.
#[test]
fn metrics_variant_tapvid3d() {
    let dir = tempfile::tempdir().unwrap();
    let input = golden("tiny/metric_input.npz");
    let out = dir.path().join("m.json");
    let err = fails(&[
        "metrics",
        "--input",
        s(&input),
        "--output",
        s(&out),
        "--variant",
        "tapvid3d",
    ]);
    assert!(err.contains("--focal"), "{err}");
    let err = fails(&[
        "metrics",
        "--input",
        s(&input),
        "--output",
        s(&out),
        "--variant",
        "tapvid3d",
        "--focal",
        "1,x",
    ]);
    assert!(err.contains("FX,FY"), "{err}");
    let r = Command::new(env!("CARGO_BIN_EXE_trackcraft3r"))
        .args(["metrics", "--input", s(&input), "--output", s(&out)])
        .args(["--variant", "tapvid3d", "--focal", "100,100"])
        .output()
        .unwrap();
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    let m: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
    for px in ["1", "2", "4", "8", "16"] {
        for th in ["01", "05", "09"] {
            let v = m[format!("pts_within_{px}_th{th}")].as_f64().unwrap();
            assert!((0.0..=1.0).contains(&v), "{px} {th}: {v}");
        }
    }
    assert!(m.get("pts_within_0.1_th05").is_none());
    // a larger focal length means tighter thresholds: never more points within
    let out2 = dir.path().join("m2.json");
    let r = Command::new(env!("CARGO_BIN_EXE_trackcraft3r"))
        .args(["metrics", "--input", s(&input), "--output", s(&out2)])
        .args(["--variant", "tapvid3d", "--focal", "1000,1000"])
        .output()
        .unwrap();
    assert!(r.status.success());
    let m2: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&out2).unwrap()).unwrap();
    let k = "average_pts_within_thresh_th05";
    assert!(m2[k].as_f64().unwrap() <= m[k].as_f64().unwrap(), "{} {}", m2[k], m[k]);
}
