//! Every WGSL file in `shaders/` parses and validates with naga, and is wired into the crate.

use std::path::Path;

use tc3r_gpu::gpu::{validate_wgsl, Shader, ALL_SHADERS};

#[test]
fn every_shader_validates() {
    for s in ALL_SHADERS {
        let module = validate_wgsl(s).unwrap_or_else(|e| panic!("{e}"));
        assert!(!module.entry_points.is_empty(), "{} has no entry point", s.name);
        println!(
            "{}: ok, entry points {:?}",
            s.name,
            module.entry_points.iter().map(|e| e.name.as_str()).collect::<Vec<_>>()
        );
    }
}

#[test]
fn every_file_in_shaders_dir_validates_and_is_registered() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../shaders");
    let mut n = 0;
    for entry in std::fs::read_dir(&dir).expect("shaders dir") {
        let path = entry.expect("dir entry").path();
        if path.extension().and_then(|e| e.to_str()) != Some("wgsl") {
            continue;
        }
        let name = path
            .file_name()
            .and_then(|n| n.to_str())
            .expect("utf-8 name")
            .to_string();
        let source = std::fs::read_to_string(&path).expect("read shader");
        let leaked: &'static str = Box::leak(source.into_boxed_str());
        let lname: &'static str = Box::leak(name.clone().into_boxed_str());
        validate_wgsl(&Shader {
            name: lname,
            source: leaked,
        })
        .unwrap_or_else(|e| panic!("{e}"));
        assert!(
            ALL_SHADERS.iter().any(|s| s.name == name),
            "{name} is not in ALL_SHADERS"
        );
        n += 1;
    }
    assert_eq!(n, ALL_SHADERS.len());
}
