//! NPY/NPZ/image tests against the golden files and small numpy-made fixtures.

use std::path::PathBuf;

use tc3r_io::npy::{parse_npy, Array, ArrayData, DType};
use tc3r_io::{image, read_npy, read_npz, write_npz, IoError, NpzCompression, NpzReader};

fn golden(rel: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../tests/golden")
        .join(rel)
}
fn data(rel: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/data").join(rel)
}
fn tmpdir(tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("tc3r-io-test-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

#[test]
fn tiny_input_npz() {
    let m = read_npz(golden("tiny/input.npz")).unwrap();
    let rgb = &m["rgb"];
    assert_eq!(rgb.shape, vec![5, 64, 96, 3]);
    assert_eq!(rgb.dtype(), Some(DType::U8));
    assert_eq!(m["depth_map"].shape, vec![5, 64, 96]);
    assert_eq!(m["depth_map"].dtype(), Some(DType::F32));
    assert_eq!(m["fx_fy_cx_cy"].shape, vec![4]);
    assert_eq!(m["fx_fy_cx_cy"].dtype(), Some(DType::F64));
    assert_eq!(m["extrinsics_w2c"].shape, vec![5, 4, 4]);
    let e = m["extrinsics_w2c"].to_f64().unwrap();
    // bottom row of each 4x4 is 0 0 0 1
    for t in 0..5 {
        assert_eq!(&e[t * 16 + 12..t * 16 + 16], &[0.0, 0.0, 0.0, 1.0]);
    }
    let d = m["depth_map"].to_f32().unwrap();
    assert!(d.iter().all(|x| x.is_finite()));
}

#[test]
fn metric_input_npz() {
    for case in ["tiny", "tiny_long"] {
        let m = read_npz(golden(&format!("{case}/metric_input.npz"))).unwrap();
        assert_eq!(m["gt_tracks"].shape, vec![6, 40, 3]);
        assert_eq!(m["pred_tracks"].dtype(), Some(DType::F64));
        assert_eq!(m["gt_visible"].dtype(), Some(DType::Bool));
        assert_eq!(m["gt_visible"].as_bool().unwrap().iter().filter(|&&v| v).count(), 185);
        assert_eq!(m["pred_visibility"].shape, vec![6, 40]);
        let g = m["gt_tracks"].as_f64().unwrap();
        if case == "tiny" {
            assert!((g[0] - 0.31997615).abs() < 1e-7, "{}", g[0]);
        }
    }
}

/// Decode the JPEGs of user_input.npz and compare with OpenCV's decode.
#[test]
fn user_input_jpeg_bytes_decode_close_to_opencv() {
    for case in ["tiny", "tiny_long"] {
        let mut z = NpzReader::open(golden(&format!("{case}/user_input.npz"))).unwrap();
        let names = z.names();
        assert!(names.contains(&"images_jpeg_bytes".to_string()), "{names:?}");
        let jpegs = z.read("images_jpeg_bytes").unwrap();
        assert_eq!(jpegs.dtype(), None);
        let frames = jpegs.as_bytes_list().unwrap();
        let st_bytes = std::fs::read(golden(&format!("{case}/user_input_decoded.safetensors"))).unwrap();
        let st = safetensors::SafeTensors::deserialize(&st_bytes).unwrap();
        let rgb = st.tensor("rgb").unwrap();
        let shape = rgb.shape().to_vec();
        assert_eq!(frames.len(), shape[0]);
        let (h, w) = (shape[1], shape[2]);
        let want = rgb.data();
        let (mut max, mut sum, mut n) = (0i32, 0u64, 0u64);
        for (t, jpeg) in frames.iter().enumerate() {
            assert_eq!(&jpeg[..2], &[0xff, 0xd8], "frame {t} is not a JPEG");
            let img = image::decode_rgb8(jpeg).unwrap();
            assert_eq!((img.height as usize, img.width as usize), (h, w));
            let off = t * h * w * 3;
            for (a, b) in img.data.iter().zip(&want[off..off + h * w * 3]) {
                let d = (*a as i32 - *b as i32).abs();
                max = max.max(d);
                sum += d as u64;
                n += 1;
            }
        }
        let mean = sum as f64 / n as f64;
        eprintln!("{case}: JPEG decode vs OpenCV: max |diff| = {max}, mean |diff| = {mean:.4}");
        assert!(max <= 8 && mean < 1.0, "{case}: max {max} mean {mean}");
        // the other entries
        let d = z.read("depth_map").unwrap();
        assert_eq!(d.shape, vec![shape[0], h, w]);
        assert_eq!(z.read("extrinsics_w2c").unwrap().dtype(), Some(DType::F32));
    }
}

#[test]
fn missing_entry_names_file_and_available() {
    let mut z = NpzReader::open(golden("tiny/input.npz")).unwrap();
    let e = z.read("nope").unwrap_err().to_string();
    assert!(
        e.contains("input.npz") && e.contains("nope") && e.contains("depth_map"),
        "{e}"
    );
    let e = read_npz(golden("tiny/does_not_exist.npz")).unwrap_err().to_string();
    assert!(e.contains("does_not_exist.npz"), "{e}");
}

#[test]
fn npz_roundtrip_stored_and_deflated() {
    let dir = tmpdir("roundtrip");
    let src = read_npz(golden("tiny/input.npz")).unwrap();
    let obj = Array::new(vec![2], ArrayData::Bytes(vec![b"xy".to_vec(), vec![7; 1000]])).unwrap();
    for comp in [NpzCompression::Stored, NpzCompression::Deflated] {
        let path = dir.join(format!("out_{comp:?}.npz"));
        let mut list: Vec<(&str, &Array)> = src.iter().map(|(k, v)| (k.as_str(), v)).collect();
        list.push(("objects", &obj));
        write_npz(&path, &list, comp).unwrap();
        let back = read_npz(&path).unwrap();
        assert_eq!(back.len(), src.len() + 1);
        for (k, v) in &src {
            assert_eq!(&back[k], v, "{k}");
        }
        assert_eq!(back["objects"], obj);
    }
    // nothing but the two files is left in the folder (no temp files)
    let n = std::fs::read_dir(&dir).unwrap().count();
    assert_eq!(n, 2);
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn failed_write_leaves_no_file() {
    let dir = tmpdir("failed");
    let path = dir.join("bad.npz");
    let ok = Array::new(vec![1], ArrayData::F32(vec![1.0])).unwrap();
    // inconsistent array (built by hand, bypassing Array::new)
    let bad = Array {
        shape: vec![3],
        data: ArrayData::F32(vec![1.0]),
    };
    let e = write_npz(&path, &[("ok", &ok), ("bad", &bad)], NpzCompression::Stored).unwrap_err();
    let msg = e.to_string();
    assert!(msg.contains("bad"), "{msg}");
    assert!(!path.exists());
    assert_eq!(std::fs::read_dir(&dir).unwrap().count(), 0, "temp file left behind");
    // an existing file is left untouched by a failed overwrite
    write_npz(&path, &[("ok", &ok)], NpzCompression::Stored).unwrap();
    let before = std::fs::read(&path).unwrap();
    assert!(write_npz(&path, &[("bad", &bad)], NpzCompression::Deflated).is_err());
    assert_eq!(std::fs::read(&path).unwrap(), before);
    assert_eq!(std::fs::read_dir(&dir).unwrap().count(), 1);
    // missing folder: an error naming the path
    let e = write_npz(dir.join("no/such/dir/x.npz"), &[("ok", &ok)], NpzCompression::Stored)
        .unwrap_err()
        .to_string();
    assert!(e.contains("x.npz"), "{e}");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn numpy_made_fixtures() {
    let want = [b"ab\xff".to_vec(), vec![], vec![0u8; 300]];
    for f in ["obj_proto2.npy", "obj_proto2_numpy1.npy", "obj_proto5.npy"] {
        let a = read_npy(data(f)).unwrap();
        assert_eq!(a.shape, vec![3], "{f}");
        assert_eq!(a.as_bytes_list().unwrap(), &want[..], "{f}");
    }
    let a = read_npy(data("obj_2d_fortran.npy")).unwrap();
    assert_eq!(a.shape, vec![2, 3]);
    let got: Vec<&[u8]> = a.as_bytes_list().unwrap().iter().map(|v| v.as_slice()).collect();
    assert_eq!(got, vec![&b"a"[..], b"bb", b"ccc", b"d", b"ee", b"fff"]);

    let a = read_npy(data("fortran_i4.npy")).unwrap();
    assert_eq!(a.shape, vec![2, 3, 4]);
    assert_eq!(a.as_i32().unwrap(), &(0..24).collect::<Vec<i32>>()[..]);
    let a = read_npy(data("big_f8.npy")).unwrap();
    assert_eq!(a.as_f64().unwrap(), &[0.0, 1.5, 3.0, 4.5, 6.0]);
    let a = read_npy(data("f16.npy")).unwrap();
    assert_eq!(a.to_f32().unwrap(), vec![0.5, -1.0, 65504.0]);
    for f in ["v2.npy", "v3.npy"] {
        let a = read_npy(data(f)).unwrap();
        assert_eq!(a.shape, vec![2, 3]);
        assert_eq!(a.as_u8().unwrap(), &[0, 1, 2, 3, 4, 5]);
    }
    let e = read_npy(data("unicode.npy")).unwrap_err().to_string();
    assert!(e.contains("unicode.npy") && e.contains("<U1"), "{e}");
    let e = read_npy(data("obj_str.npy")).unwrap_err().to_string();
    assert!(e.contains("str") && e.contains("only bytes"), "{e}");

    let m = read_npz(data("deflated.npz")).unwrap();
    assert_eq!(m["a"].as_i64().unwrap(), &(0..10).collect::<Vec<i64>>()[..]);
    assert_eq!(m["m"].shape, vec![3, 3]);
    assert_eq!(m["m"].to_f64().unwrap()[4], 1.0);
}

#[test]
fn corrupt_inputs_never_panic() {
    // every prefix and a few byte flips of a real object-array NPY
    let bytes = {
        let mut z = NpzReader::open(golden("tiny/user_input.npz")).unwrap();
        let a = z.read("images_jpeg_bytes").unwrap();
        tc3r_io::npy::to_npy_bytes(&a).unwrap()
    };
    assert!(parse_npy(&bytes).is_ok());
    for n in (0..bytes.len()).step_by(97) {
        let _ = parse_npy(&bytes[..n]);
    }
    let golden_obj = std::fs::read(data("obj_proto2.npy")).unwrap();
    for i in 128..golden_obj.len() {
        for flip in [0x01u8, 0x80, 0xff] {
            let mut b = golden_obj.clone();
            b[i] ^= flip;
            let _ = parse_npy(&b);
        }
    }
    let e = parse_npy(&golden_obj[..golden_obj.len() - 1]).unwrap_err();
    assert!(matches!(e, IoError::Pickle(_)), "{e}");
}
