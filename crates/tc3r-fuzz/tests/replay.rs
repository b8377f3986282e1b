//! A short, deterministic run of every fuzz target on the stable toolchain: each committed
//! seed of `fuzz/corpus/<target>/` as it is, then mutations of the seeds (the same seeded
//! generator every run) up to a fixed number of inputs per target. A panic fails the
//! test and names the target and the input. `TC3R_FUZZ_REPLAY=N` changes the number of
//! mutated inputs per target (default 1500).

use std::path::{Path, PathBuf};

use tc3r_fuzz::mutate::{mutate, Rng};
use tc3r_fuzz::TARGETS;

fn corpus(target: &str) -> Vec<(PathBuf, Vec<u8>)> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../fuzz/corpus")
        .join(target);
    let mut files: Vec<PathBuf> = std::fs::read_dir(&dir)
        .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
        .map(|e| e.unwrap().path())
        .collect();
    files.sort();
    files
        .into_iter()
        .map(|p| (p.clone(), std::fs::read(&p).unwrap()))
        .collect()
}

fn replay(name: &str) {
    let &(_, body) = TARGETS.iter().find(|(n, _)| *n == name).expect("a target");
    let seeds = corpus(name);
    assert!(!seeds.is_empty(), "target {name} has no seeds");
    for (p, s) in &seeds {
        body(s);
        let _ = p;
    }
    let n: usize = std::env::var("TC3R_FUZZ_REPLAY")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(1500);
    let mut rng = Rng(0x9E37_79B9_7F4A_7C15 ^ name.len() as u64);
    for i in 0..n {
        let (p, seed) = &seeds[i % seeds.len()];
        let input = mutate(seed, &mut rng);
        let r = std::panic::catch_unwind(|| body(&input));
        if r.is_err() {
            let out = std::env::temp_dir().join(format!("tc3r-fuzz-{name}-{i}.bin"));
            std::fs::write(&out, &input).unwrap();
            panic!(
                "target {name}: mutation {i} of {} panicked; input saved to {}",
                p.display(),
                out.display()
            );
        }
    }
}

#[test]
fn every_target_has_a_test() {
    let names: Vec<&str> = TARGETS.iter().map(|t| t.0).collect();
    assert_eq!(
        names,
        [
            "npy",
            "npz",
            "pickle",
            "pth",
            "safetensors",
            "plan",
            "exr",
            "png",
            "json",
            "hub",
            "da3",
            "mp4"
        ]
    );
    // and a cargo-fuzz binary
    let toml = std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("../../fuzz/Cargo.toml")).unwrap();
    for n in names {
        assert!(
            toml.contains(&format!("name = \"{n}\"")),
            "fuzz/Cargo.toml lacks target {n}"
        );
    }
}

#[test]
fn replay_npy() {
    replay("npy");
}
#[test]
fn replay_npz() {
    replay("npz");
}
#[test]
fn replay_pickle() {
    replay("pickle");
}
#[test]
fn replay_pth() {
    replay("pth");
}
#[test]
fn replay_safetensors() {
    replay("safetensors");
}
#[test]
fn replay_plan() {
    replay("plan");
}
#[test]
fn replay_exr() {
    replay("exr");
}
#[test]
fn replay_png() {
    replay("png");
}
#[test]
fn replay_json() {
    replay("json");
}
#[test]
fn replay_hub() {
    replay("hub");
}
#[test]
fn replay_da3() {
    replay("da3");
}

/// Writes the EXR and PNG seeds (run once by hand: `-- --ignored write_image_seeds`).
#[test]
#[ignore = "regenerates committed seed files"]
fn write_image_seeds() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../fuzz/corpus");
    let exr = root.join("exr");
    let png = root.join("png");
    std::fs::create_dir_all(&exr).unwrap();
    std::fs::create_dir_all(&png).unwrap();
    let z: Vec<f32> = (0..12).map(|i| 1.0 + i as f32 * 0.25).collect();
    tc3r_io::exr::write_exr_f32(exr.join("z_4x3.exr"), 4, 3, &[("Z", &z)]).unwrap();
    tc3r_io::exr::write_exr_f32(
        exr.join("rgb_2x2.exr"),
        2,
        2,
        &[("R", &z[..4]), ("G", &z[4..8]), ("B", &z[8..])],
    )
    .unwrap();
    tc3r_io::exr::write_exr_f32(exr.join("depth_v.exr"), 3, 1, &[("depth.V", &z[..3])]).unwrap();
    let mm: Vec<u16> = vec![0, 1000, 2500, 65535, 7, 1];
    std::fs::write(
        png.join("d16_3x2.png"),
        tc3r_io::depth::encode_png16(3, 2, &mm).unwrap(),
    )
    .unwrap();
    std::fs::write(
        png.join("rgb_2x1.png"),
        tc3r_io::image::encode_png(2, 1, 3, &[1, 2, 3, 4, 5, 6]).unwrap(),
    )
    .unwrap();
    std::fs::write(
        png.join("gray8_1x1.png"),
        tc3r_io::image::encode_png(1, 1, 1, &[9]).unwrap(),
    )
    .unwrap();
}
#[test]
fn replay_mp4() {
    replay("mp4");
}
