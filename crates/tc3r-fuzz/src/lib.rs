//! The bodies of the fuzz targets: one function per parser of untrusted bytes. Each must
//! return (an `Err` is fine) for every input, without panicking, aborting, allocating
//! past the documented limits or hanging.
//!
//! `fuzz/` (cargo-fuzz, libFuzzer) calls them with coverage-guided inputs; the test
//! `tests/replay.rs` calls them on the committed seed corpora (`fuzz/corpus/<target>/`)
//! plus a bounded number of deterministic mutations of each seed ([`mutate`]), so every
//! `cargo test` gives each target a short run on the stable toolchain.

use std::io::Cursor;
use std::path::Path;

use tc3r_model::checkpoint::Config;
use tc3r_model::da3::{tensors, Da3Config};
use tc3r_pickle as pickle;
use tc3r_weights::{DType, Index, PthFile, TensorFile, TensorSource};

/// A target: its name (the corpus folder and the cargo-fuzz binary) and its body.
pub type Target = (&'static str, fn(&[u8]));

/// Every target, by name.
pub const TARGETS: &[Target] = &[
    ("npy", npy),
    ("npz", npz),
    ("pickle", pickle_target),
    ("pth", pth),
    ("safetensors", safetensors),
    ("plan", plan),
    ("exr", exr),
    ("png", png),
    ("json", json),
    ("hub", hub),
    ("da3", da3),
    ("mp4", mp4),
];

/// Depth/EXR ceiling used under fuzzing: 4 Mi samples (16 MiB as f32).
pub const FUZZ_MAX_EXR_SAMPLES: usize = 1 << 22;

/// NPY: header, data, conversion (object arrays go through the unpickler).
pub fn npy(data: &[u8]) {
    if let Ok(a) = tc3r_io::npy::parse_npy(data) {
        let _ = a.to_f32();
        let _ = a.to_bool();
        let _ = tc3r_io::npy::to_npy_bytes(&a);
    }
}

/// NPZ: the zip container and every entry.
pub fn npz(data: &[u8]) {
    if let Ok(mut r) = tc3r_io::NpzReader::new(Cursor::new(data)) {
        for n in r.names() {
            if let Ok(a) = r.read(&n) {
                let _ = a.to_f64();
            }
        }
    }
}

/// Globals torch state dicts and numpy object arrays use.
const PICKLE_GLOBALS: &[(&str, &str)] = &[
    ("collections", "OrderedDict"),
    ("torch._utils", "_rebuild_tensor_v2"),
    ("torch", "*"),
    ("numpy.core.multiarray", "_reconstruct"),
    ("numpy", "ndarray"),
    ("numpy", "dtype"),
    ("_codecs", "encode"),
];

/// The restricted unpickler.
pub fn pickle_target(data: &[u8]) {
    if let Ok(v) = pickle::parse(data, PICKLE_GLOBALS) {
        let _ = v.to_string();
    }
}

/// A torch .pth (zip + pickle) held in memory: index, then every tensor.
pub fn pth(data: &[u8]) {
    if let Ok(f) = PthFile::from_bytes(data.to_vec(), "fuzz.pth") {
        let names: Vec<String> = f.names().map(str::to_string).collect();
        for k in names {
            if let Ok(t) = f.tensor(&k) {
                let _ = t.to_f32_vec();
            }
        }
    }
}

/// A safetensors file held in memory: header, then every tensor.
pub fn safetensors(data: &[u8]) {
    if let Ok(f) = TensorFile::from_bytes(data.to_vec(), "fuzz.safetensors") {
        let names: Vec<String> = f.names().map(str::to_string).collect();
        for k in names {
            if let Ok(t) = f.raw(&k) {
                let _ = t.to_f32_vec();
            }
        }
    }
}

/// Largest data section [`plan`] builds behind a header (zeroed, so it costs nothing
/// until touched; the plan never reads it).
const PLAN_MAX_DATA: u64 = 64 << 20;

/// A safetensors file from a header JSON and a zeroed data section as long as the
/// header's largest end offset.
fn safetensors_from_header(header: &[u8]) -> Option<Vec<u8>> {
    let v: serde_json::Value = serde_json::from_slice(header).ok()?;
    let end = v
        .as_object()?
        .values()
        .filter_map(|t| t.get("data_offsets")?.get(1)?.as_u64())
        .max()
        .unwrap_or(0);
    if end > PLAN_MAX_DATA {
        return None;
    }
    let mut out = vec![0u8; 8 + header.len() + end as usize];
    out[..8].copy_from_slice(&(header.len() as u64).to_le_bytes());
    out[8..8 + header.len()].copy_from_slice(header);
    Some(out)
}

/// The load plan over two in-memory files and an optional config. Input:
/// `config.json \0 base header JSON \0 checkpoint header JSON` (an empty config part:
/// no config).
pub fn plan(data: &[u8]) {
    let mut parts = data.splitn(3, |&b| b == 0);
    let (Some(cfg), Some(base), Some(ckpt)) = (parts.next(), parts.next(), parts.next()) else {
        return;
    };
    let cfg = if cfg.is_empty() {
        None
    } else {
        let Ok(text) = std::str::from_utf8(cfg) else { return };
        match Config::from_json_str(text, Path::new("config.json")) {
            Ok(c) => Some(c),
            Err(_) => return,
        }
    };
    let (Some(base), Some(ckpt)) = (safetensors_from_header(base), safetensors_from_header(ckpt)) else {
        return;
    };
    let (Ok(base), Ok(ckpt)) = (
        TensorFile::from_bytes(base, "base.safetensors"),
        TensorFile::from_bytes(ckpt, "model.safetensors"),
    ) else {
        return;
    };
    if let Ok(p) = tc3r_model::checkpoint::plan(base.index(), ckpt.index(), cfg.as_ref()) {
        let _ = p.weight_bytes(DType::F32);
        let _ = p.lora_source_bytes();
    }
}

/// DA3's config.json and a model file's header: the config resolved (preset or explicit
/// arch) and the file's tensors checked against it. Input: `config.json \0 header JSON`.
pub fn da3(data: &[u8]) {
    let mut parts = data.splitn(2, |&b| b == 0);
    let (Some(cfg), Some(header)) = (parts.next(), parts.next()) else {
        return;
    };
    let Ok(text) = std::str::from_utf8(cfg) else { return };
    let Ok(cfg) = Da3Config::from_json(text, Path::new("config.json")) else {
        return;
    };
    let _ = tensors::num_params(&cfg.arch);
    let Some(file) = safetensors_from_header(header) else {
        return;
    };
    if let Ok(f) = TensorFile::from_bytes(file, "model.safetensors") {
        let _ = tensors::check_index(&cfg.arch, f.index(), "model.safetensors");
    }
}

/// EXR depth maps.
pub fn exr(data: &[u8]) {
    let _ = tc3r_io::exr::read_exr_depth_from_bytes(data, Path::new("fuzz.exr"), FUZZ_MAX_EXR_SAMPLES);
}

/// 16-bit PNG depth maps and RGB frames (PNG / JPEG).
pub fn png(data: &[u8]) {
    let _ = tc3r_io::depth::decode_depth_png16(data, Path::new("fuzz.png"), 0.001);
    let _ = tc3r_io::image::decode_rgb8(data);
}

/// MP4: the box parser (the `mp4` crate), the sample table and the H.264 decoder entry
/// (openh264), on at most 4 frames.
pub fn mp4(data: &[u8]) {
    let o = tc3r_io::video::VideoOptions {
        max_frames: Some(4),
        ..Default::default()
    };
    let _ = tc3r_io::video::read_mp4_bytes(data.to_vec(), &o, Path::new("fuzz.mp4"));
}

/// config.json (TrackCraft3R's and DA3's), the tensor manifest and intrinsics JSON.
pub fn json(data: &[u8]) {
    let Ok(text) = std::str::from_utf8(data) else { return };
    let _ = Config::from_json_str(text, Path::new("config.json"));
    let _ = Da3Config::from_json(text, Path::new("config.json"));
    let _ = Index::from_manifest_str(text, Path::new("manifest.json"), "model", DType::BF16);
    let _ = tc3r_io::camera::parse_intrinsics_json(text);
}

/// The Hub protocol (`tc3r_hub::proto`): the input as response headers (`Name: value`
/// lines), as a repository listing JSON and as a ref file; each of its lines as a
/// `Content-Range`, an etag, a redirect target, a URL and a Hub reference.
pub fn hub(data: &[u8]) {
    use tc3r_hub::proto;
    let _ = proto::parse_listing(data);
    let _ = proto::parse_ref(data);
    let text = String::from_utf8_lossy(data);
    let headers: Vec<(String, String)> = text
        .lines()
        .filter_map(|l| l.split_once(':'))
        .map(|(k, v)| (k.trim().to_string(), v.trim().to_string()))
        .collect();
    for redirect in [false, true] {
        let _ = proto::parse_file_metadata(&headers, redirect);
    }
    let _ = proto::error_code(&headers);
    for line in text.lines().take(256) {
        let _ = proto::parse_content_range(line);
        let _ = proto::Checksum::from_etag(proto::normalize_etag(line));
        if let Ok(u) = proto::join_location("https://huggingface.co/o/n/resolve/main/f.bin?x=1", line) {
            let _ = proto::origin(&u);
        }
        let _ = proto::join_location(line, "/a/b");
        let _ = proto::origin(line);
        let _ = proto::encode_path(line, true);
        if let Ok(r) = tc3r_hub::HubRef::parse(line) {
            let _ = r.repo.folder_name();
        }
    }
}

/// Deterministic mutations for the replay test: a small xorshift generator drives the
/// same kinds of edits libFuzzer makes (bit flips, byte sets to boundary values,
/// inserted/erased/duplicated runs, overwritten little-endian integers).
pub mod mutate {
    /// xorshift64*.
    pub struct Rng(pub u64);

    impl Rng {
        pub fn next_u64(&mut self) -> u64 {
            let mut x = self.0;
            x ^= x >> 12;
            x ^= x << 25;
            x ^= x >> 27;
            self.0 = x;
            x.wrapping_mul(0x2545_F491_4F6C_DD1D)
        }
        pub fn below(&mut self, n: usize) -> usize {
            if n == 0 {
                0
            } else {
                (self.next_u64() % n as u64) as usize
            }
        }
    }

    const INTERESTING: [u64; 10] = [
        0,
        1,
        0x7F,
        0xFF,
        0xFFFF,
        0x7FFF_FFFF,
        0xFFFF_FFFF,
        0x1_0000_0000,
        i64::MAX as u64,
        u64::MAX,
    ];

    /// One to four edits of `seed`.
    pub fn mutate(seed: &[u8], rng: &mut Rng) -> Vec<u8> {
        let mut v = seed.to_vec();
        for _ in 0..1 + rng.below(4) {
            let at = rng.below(v.len().max(1));
            match rng.below(6) {
                0 if !v.is_empty() => v[at] ^= 1 << rng.below(8),
                1 if !v.is_empty() => v[at] = INTERESTING[rng.below(INTERESTING.len())] as u8,
                2 => {
                    let n = 1 + rng.below(8);
                    let b = rng.next_u64() as u8;
                    let at = at.min(v.len());
                    v.splice(at..at, std::iter::repeat_n(b, n));
                }
                3 if !v.is_empty() => {
                    let n = (1 + rng.below(16)).min(v.len() - at);
                    v.drain(at..at + n);
                }
                4 if !v.is_empty() => {
                    let n = (1 + rng.below(32)).min(v.len() - at);
                    let run: Vec<u8> = v[at..at + n].to_vec();
                    let to = rng.below(v.len() + 1);
                    v.splice(to..to, run);
                }
                _ => {
                    let x = INTERESTING[rng.below(INTERESTING.len())].to_le_bytes();
                    let w = [1, 2, 4, 8][rng.below(4)];
                    for (i, b) in x.iter().take(w).enumerate() {
                        if let Some(d) = v.get_mut(at + i) {
                            *d = *b;
                        }
                    }
                }
            }
        }
        v
    }
}
