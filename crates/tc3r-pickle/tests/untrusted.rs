//! The restricted unpickler on hostile and on real inputs: memo bombs found by fuzzing
//! (each was an allocation abort from a few hundred bytes, now a typed error) and the
//! pickle of a real `torch.save` file.

use std::path::PathBuf;

use tc3r_pickle::{parse, PickleError, Value};

fn golden(rel: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../tests/golden")
        .join(rel)
}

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

/// Finding 4: a str copy cost one budget unit whatever its length (1 MiB x 65,000 = 64 GB).
#[test]
fn pickle_memo_bomb_of_long_strings_is_refused() {
    let p = memo_bomb(1 << 20, 65_000);
    let e = parse(&p, &[]).unwrap_err();
    assert!(matches!(e, PickleError::Malformed { .. }), "{e}");
    assert!(e.to_string().contains("memo bomb"), "{e}");
    // the same sharing at a small size is fine
    let v = parse(&memo_bomb(16, 100), &[]).unwrap();
    assert_eq!(v.as_seq().unwrap().len(), 100);
}

/// Finding 4's cousin: a memoized long key set in many dicts must not be copied per dict.
#[test]
fn pickle_long_key_in_many_dicts_is_not_copied() {
    let mut p = b"\x80\x02X".to_vec();
    p.extend_from_slice(&((1u32 << 20).to_le_bytes()));
    p.extend(std::iter::repeat_n(b'k', 1 << 20));
    p.extend_from_slice(b"q\x000(");
    for _ in 0..20_000 {
        p.extend_from_slice(b"}h\x00Ns"); // {key: None}
    }
    p.extend_from_slice(b"l.");
    // 20,000 dicts sharing one 1 MiB key: parsing is cheap, copying out is a memo bomb
    let e = parse(&p, &[]).unwrap_err();
    assert!(e.to_string().contains("memo bomb"), "{e}");
    // equal keys still replace, across distinct nodes and memo references
    let p = b"\x80\x02}(X\x01\x00\x00\x00aK\x01X\x01\x00\x00\x00aK\x02K\x01K\x03\x88K\x04u.";
    let v = parse(p, &[]).unwrap();
    let d = v.as_dict().unwrap();
    assert_eq!(d.len(), 2, "{v}");
    assert_eq!(d[0].1.as_int(), Some(2));
    assert_eq!(d[1].1.as_int(), Some(4), "True == 1 replaces: {v}");
}

/// The torch `.pth` pickle (protocol 2) parses with the torch allow list, and
/// refuses when a needed global is missing from it.
#[test]
fn torch_data_pkl_parses() {
    use std::io::Read;
    let f = std::fs::File::open(golden("t5/t5_tiny_bf16.pth")).unwrap();
    let mut z = zip::ZipArchive::new(f).unwrap();
    let mut pkl = Vec::new();
    z.by_name("t5_tiny_bf16/data.pkl")
        .unwrap()
        .read_to_end(&mut pkl)
        .unwrap();
    let allow = [
        ("collections", "OrderedDict"),
        ("torch._utils", "_rebuild_tensor_v2"),
        ("torch", "BFloat16Storage"),
    ];
    let v = parse(&pkl, &allow).unwrap();
    // OrderedDict() REDUCE, then SETITEMS; Python records that as the dict
    // being filled after the Reduce: the top value is Reduce{OrderedDict, ()}
    // with the entries set on it, or a Build. Find tensors anywhere.
    fn count_tensors(v: &Value, n: &mut usize, storages: &mut Vec<String>) {
        match v {
            Value::Reduce { func, args } => {
                if func.is_global("torch._utils", "_rebuild_tensor_v2") {
                    *n += 1;
                    let a = args.as_seq().unwrap();
                    let Value::PersId(id) = &a[0] else {
                        panic!("storage is not a persistent id: {}", a[0])
                    };
                    let id = id.as_seq().unwrap();
                    assert_eq!(id[0].as_str(), Some("storage"));
                    assert!(id[1].is_global("torch", "BFloat16Storage"));
                    storages.push(id[2].as_str().unwrap().to_string());
                }
                count_tensors(func, n, storages);
                count_tensors(args, n, storages);
            }
            Value::Build { obj, state } => {
                count_tensors(obj, n, storages);
                count_tensors(state, n, storages);
            }
            Value::Tuple(x) | Value::List(x) => x.iter().for_each(|x| count_tensors(x, n, storages)),
            Value::Dict(x) => x.iter().for_each(|(k, x)| {
                count_tensors(k, n, storages);
                count_tensors(x, n, storages)
            }),
            _ => {}
        }
    }
    let (mut n, mut storages) = (0, Vec::new());
    count_tensors(&v, &mut n, &mut storages);
    assert!(n > 0, "no tensors found in {v}");
    eprintln!("data.pkl: {n} tensors, top value kind {}", v.kind());
    let e = parse(&pkl, &allow[..2]).unwrap_err().to_string();
    assert!(e.contains("torch.BFloat16Storage"), "{e}");
}
