//! Every WGSL file of this crate parses and validates with naga, and is part of a shader in the table.

use std::path::Path;

use tc3r_shaders::{validate_wgsl, Shader, ALL_SHADERS};

#[test]
fn every_shader_validates() {
    for s in ALL_SHADERS {
        // The staged operand type is declared by the prelude of a staged shader only, and a
        // staged shader uses it (else its f16 variant would be its f32 self).
        assert_eq!(
            s.staged,
            s.source.contains("stage_vec") || s.source.contains("stage_elem"),
            "{}: staged must be set exactly where the files use stage_vec / stage_elem",
            s.name
        );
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
    let dir = Path::new(env!("CARGO_MANIFEST_DIR"));
    let mut files = Vec::new();
    for entry in std::fs::read_dir(dir).expect("the crate folder") {
        let path = entry.expect("dir entry").path();
        if path.extension().and_then(|e| e.to_str()) != Some("wgsl") {
            continue;
        }
        let name = path
            .file_name()
            .and_then(|n| n.to_str())
            .expect("utf-8 name")
            .to_string();
        let users: Vec<&Shader> = ALL_SHADERS
            .iter()
            .filter(|s| s.parts.contains(&name.as_str()))
            .collect();
        assert!(!users.is_empty(), "{name} is not part of any shader in ALL_SHADERS");
        // A file that is a whole shader must validate alone; parts validate as their shaders
        // (every_shader_validates).
        if users.iter().any(|s| s.parts.len() == 1) {
            let source = std::fs::read_to_string(&path).expect("read shader");
            let leaked: &'static str = Box::leak(source.into_boxed_str());
            let lname: &'static str = Box::leak(name.clone().into_boxed_str());
            validate_wgsl(&Shader::new(lname, leaked, &[])).unwrap_or_else(|e| panic!("{e}"));
        }
        files.push(name);
    }
    // Nothing registered that is not on disk.
    for s in ALL_SHADERS {
        for p in s.parts {
            assert!(
                files.iter().any(|f| f == p),
                "{} names {p}, which is not in the crate folder",
                s.name
            );
        }
    }
}
