//! `trackcraft3r geometry` as a user runs it: the golden DA3 model (random weights, the Hub's
//! folder layout) on its frames gives the official `preprocess_da3.py` arrays; the folder is
//! written atomically and `track`'s loaders read it; bad input fails with a message.

use crate::common;
use common::{golden, run, s, stderr};

use std::path::Path;

use tc3r_weights::TensorFile;
use trackcraft3r::{Clip, ClipFiles};

fn official(name: &str) -> (Vec<usize>, Vec<f32>) {
    let f = TensorFile::open(golden("da3/anyview/expected.safetensors")).unwrap();
    let t = f.tensor(&format!("official.{name}")).unwrap();
    (t.shape.clone(), t.to_f32_vec().unwrap())
}

fn npy(p: &Path) -> (Vec<usize>, Vec<f32>) {
    let a = tc3r_io::read_npy(p).unwrap();
    assert_eq!(a.dtype(), Some(tc3r_io::DType::F32), "{} is f32", p.display());
    (a.shape.clone(), a.to_f32().unwrap())
}

fn geometry_args(model: &Path, input: &Path, out: &Path) -> Vec<String> {
    [
        "geometry",
        "--da3",
        s(model),
        "--input",
        s(input),
        "--output",
        s(out),
        "--process-res",
        "84",
        "--device",
        "cpu",
        "--quiet",
    ]
    .iter()
    .map(|x| x.to_string())
    .collect()
}

#[test]
fn writes_the_official_arrays() {
    let case = golden("da3/anyview");
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("geo");
    let o = run(&geometry_args(&case, &case.join("frames"), &out));
    assert!(o.status.success(), "{}", stderr(&o));
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(
        stdout.contains("geometry: da3-small")
            && stdout.contains("4 views")
            && stdout.contains("63x41 (processed 84x56)"),
        "{stdout}"
    );
    assert!(
        stdout.contains("peak device memory") && stdout.contains("(planned "),
        "{stdout}"
    );
    for name in ["depth", "extrinsics", "intrinsics"] {
        let (shape, got) = npy(&out.join(format!("{name}.npy")));
        let (want_shape, want) = official(name);
        assert_eq!(shape, want_shape, "{name}.npy shape");
        let d = got.iter().zip(&want).fold(0f32, |a, (x, y)| a.max((x - y).abs()));
        let err = d / want.iter().fold(0f32, |a, b| a.max(b.abs()));
        assert!(err <= 1e-5, "{name}.npy: error {err:e}");
    }
    let (shape, conf) = npy(&out.join("conf.npy"));
    assert_eq!(shape, vec![4, 41, 63]);
    assert!(conf.iter().all(|&c| c >= 1.0), "DA3's confidence is exp + 1");
    // Nothing but the output folder beside it (the temporary folder was renamed).
    let entries: Vec<_> = std::fs::read_dir(tmp.path())
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    assert_eq!(entries, vec![std::ffi::OsString::from("geo")]);
    // `track`'s loaders read the depth and extrinsics as they are; its intrinsics loader
    // refuses per-frame intrinsics that vary (DA3's do; build_user_npz.py keeps frame 0's),
    // and says so.
    let files = ClipFiles {
        depth: Some(out.join("depth.npy")),
        intrinsics: Some(out.join("intrinsics.npy")),
        extrinsics: Some(out.join("extrinsics.npy")),
        ..Default::default()
    };
    let err = Clip::from_frames_dir(case.join("frames"), &files).unwrap_err();
    assert!(err.to_string().contains("intrinsics change at frame 1"), "{err}");
    // A second run replaces the folder; this one in two chunks of 3 frames aligned by a Sim(3).
    let mut args = geometry_args(&case, &case.join("frames"), &out);
    args.extend(["--chunk-views", "3", "--chunk-overlap", "1"].map(String::from));
    let o = run(&args);
    assert!(o.status.success(), "{}", stderr(&o));
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(stdout.contains("4 views in 2 chunks of 3"), "{stdout}");
    let (shape, _) = npy(&out.join("extrinsics.npy"));
    assert_eq!(shape, vec![4, 4, 4]);
}

#[test]
fn bad_input_fails_with_a_message() {
    let tmp = tempfile::tempdir().unwrap();
    let case = golden("da3/anyview");
    // A folder without model.safetensors.
    let model = tmp.path().join("model");
    std::fs::create_dir(&model).unwrap();
    std::fs::copy(case.join("config.json"), model.join("config.json")).unwrap();
    let out = tmp.path().join("geo");
    let o = run(&geometry_args(&model, &case.join("frames"), &out));
    assert!(!o.status.success());
    assert!(stderr(&o).contains("model.safetensors is missing"), "{}", stderr(&o));
    assert!(!out.exists(), "nothing written on failure");
    // A model without cameras.
    let mono = golden("da3/mono");
    let o = run(&geometry_args(&mono, &mono.join("frames"), &out));
    assert!(!o.status.success());
    assert!(stderr(&o).contains("predicts no cameras"), "{}", stderr(&o));
    assert!(!out.exists(), "nothing written on failure");
    // Chunks that cannot progress, and a budget below the weights.
    let case_frames = case.join("frames");
    for (extra, msg) in [
        (&["--chunk-views", "1"][..], "at least 2 views"),
        (&["--chunk-views", "3", "--chunk-overlap", "3"][..], "at least 2 views"),
        (&["--max-memory", "1K"][..], "below the"),
    ] {
        let mut args = geometry_args(&case, &case_frames, &out);
        args.extend(extra.iter().map(|x| x.to_string()));
        let o = run(&args);
        assert!(!o.status.success(), "{extra:?}");
        assert!(stderr(&o).contains(msg), "{extra:?}: {}", stderr(&o));
        assert!(!out.exists(), "nothing written on failure");
    }
    // No frames.
    let empty = tmp.path().join("empty");
    std::fs::create_dir(&empty).unwrap();
    let o = run(&geometry_args(&case, &empty, &out));
    assert!(!o.status.success());
    assert!(stderr(&o).contains("no PNG or JPEG frames"), "{}", stderr(&o));
}

/// `inspect` on DA3 models as the Hub lays them out: a folder, and a model.safetensors with its
/// config.json beside it, print the preset, each branch's architecture and the parameter
/// count; a file of another preset than its config names fails, naming the differing tensors.
#[test]
fn inspect_reads_da3_models() {
    let any = golden("da3/anyview");
    let r = run(&["inspect", s(&any)]);
    let out = String::from_utf8_lossy(&r.stdout).into_owned();
    assert!(r.status.success(), "{}{out}", stderr(&r));
    assert!(out.contains("Depth Anything 3"), "{out}");
    assert!(out.contains("preset da3-small (AnyView)"), "{out}");
    assert!(out.contains("camera decoder"), "{out}");
    assert!(out.contains("every tensor present with its configured shape"), "{out}");
    assert!(
        out.contains("planned GPU memory for 12 views of 832x480 (processed at 504x294, process_res 504)")
            && out.contains("streamed blocks: peak"),
        "{out}"
    );
    // a budget between the plans of 2 and 12 views: chunks
    let r = run(&["inspect", s(&any), "--frames", "12", "--max-memory", "60M"]);
    let out = String::from_utf8_lossy(&r.stdout).into_owned();
    assert!(r.status.success(), "{}{out}", stderr(&r));
    assert!(
        out.contains("with a budget of 57.2 MiB: ") && out.contains("views overlapping by"),
        "{out}"
    );
    // with the tracker's files: the one command's combined plan
    let r = run(&[
        "inspect",
        s(&any),
        s(&golden("tiny/base_dit.safetensors")),
        s(&golden("tiny/trackcraft3r.safetensors")),
        "--config",
        s(&golden("tiny/config.json")),
        "--frames",
        "4",
    ]);
    let out = String::from_utf8_lossy(&r.stdout).into_owned();
    assert!(r.status.success(), "{}{out}", stderr(&r));
    assert!(
        out.contains("one command (track --input VIDEO: DA3 da3-small, then the tracker"),
        "{out}"
    );
    let r = run(&["inspect", s(&any), "--max-memory", "1M"]);
    assert!(!r.status.success());
    assert!(stderr(&r).contains("below DA3's smallest pass"), "{}", stderr(&r));

    let nested = golden("da3/nested/model.safetensors");
    let r = run(&["inspect", s(&nested)]);
    let out = String::from_utf8_lossy(&r.stdout).into_owned();
    assert!(r.status.success(), "{}{out}", stderr(&r));
    assert!(out.contains("(Nested)"), "{out}");
    assert!(out.contains("model.da3:") && out.contains("model.da3_metric:"), "{out}");
    assert!(out.contains("sky output"), "{out}");
    assert!(out.contains("views attended one at a time"), "the metric branch: {out}");
    assert!(!out.contains("model plan"), "no DiT hint for DA3 files alone: {out}");

    // the any-view weights under the nested model's config.json
    let dir = std::env::temp_dir().join(format!("tc3r-inspect-da3-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::copy(golden("da3/nested/config.json"), dir.join("config.json")).unwrap();
    std::fs::copy(any.join("model.safetensors"), dir.join("model.safetensors")).unwrap();
    let r = run(&["inspect", s(&dir)]);
    let err = stderr(&r);
    let _ = std::fs::remove_dir_all(&dir);
    assert!(!r.status.success(), "a file of another preset is refused");
    assert!(
        err.contains("model.da3.backbone"),
        "the missing tensors are named: {err}"
    );

    // a folder that is not a DA3 model
    let r = run(&["inspect", s(&golden("tiny"))]);
    assert!(!r.status.success());
    assert!(
        stderr(&r).contains("config.json and model.safetensors"),
        "{}",
        stderr(&r)
    );
}
