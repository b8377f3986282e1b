//! The generated prelude: the mode-code table (each code once, distinct within its family,
//! declared in every shader module, compared by name, never by number, in the `.wgsl` files),
//! the tile sizes, and the staged operand type of the f16 variants.

use tc3r_shaders::codes::{families, CODE_OVERRIDES, WGSL_CODES};
use tc3r_shaders::{validate_wgsl, ALL_SHADERS};

#[test]
fn every_code_is_in_the_table_once_and_distinct_within_its_family() {
    let fams = families();
    let total: usize = fams.iter().map(Vec::len).sum();
    assert_eq!(total, WGSL_CODES.len(), "a table entry belongs to no family");
    for fam in &fams {
        for (i, &(name, v)) in fam.iter().enumerate() {
            let hits: Vec<_> = WGSL_CODES.iter().filter(|(n, _)| *n == name).collect();
            assert_eq!(hits, [&(name, v)], "{name} must be in WGSL_CODES once, as {v}");
            for &(other, w) in &fam[i + 1..] {
                assert_ne!(v, w, "{name} and {other} share the value {v}");
            }
        }
    }
}

/// The value of the module-scope `const` named `name`, if declared as a u32 literal.
fn declared(module: &naga::Module, name: &str) -> Option<u32> {
    let (_, c) = module.constants.iter().find(|(_, c)| c.name.as_deref() == Some(name))?;
    match module.global_expressions[c.init] {
        naga::Expression::Literal(naga::Literal::U32(v)) => Some(v),
        _ => None,
    }
}

#[test]
fn every_shader_declares_every_code() {
    for s in ALL_SHADERS {
        let module = validate_wgsl(s).unwrap_or_else(|e| panic!("{e}"));
        for &(name, v) in WGSL_CODES {
            assert_eq!(declared(&module, name), Some(v), "{}: const {name}", s.name);
        }
    }
}

#[test]
fn shaders_compare_codes_by_name_not_number() {
    // `OVERRIDE == 1u`, `OVERRIDE != 0u`, `= 2u;` defaults: a literal where a code belongs.
    for s in ALL_SHADERS {
        for (line_no, line) in s.source.lines().enumerate() {
            let code = line.split("//").next().unwrap_or("");
            for name in CODE_OVERRIDES {
                for (at, _) in code.match_indices(name) {
                    let before = code[..at].chars().next_back();
                    if before.is_some_and(|c| c.is_ascii_alphanumeric() || c == '_') {
                        continue;
                    }
                    let rest = code[at + name.len()..].trim_start();
                    let rest = rest.strip_prefix(": u32").map_or(rest, str::trim_start);
                    let op = ["==", "!=", "="].into_iter().find(|op| rest.starts_with(op));
                    let Some(op) = op else { continue };
                    let operand = rest[op.len()..].trim_start();
                    assert!(
                        !operand.starts_with(|c: char| c.is_ascii_digit()),
                        "{} line {}: `{}` compares {name} with a number; use a WGSL_CODES name",
                        s.name,
                        line_no + 1,
                        line.trim()
                    );
                }
            }
        }
    }
}

/// Each shader's tile sizes are declared by its prelude with the values of `tiles`, and used:
/// a size in the table that the files never name is a stale entry.
#[test]
fn every_tile_size_is_declared_and_used() {
    for s in ALL_SHADERS {
        let module = validate_wgsl(s).unwrap_or_else(|e| panic!("{e}"));
        for &(name, v) in s.tiles {
            assert_eq!(declared(&module, name), Some(v), "{}: const {name}", s.name);
            let used = s
                .source
                .split(|c: char| !(c.is_ascii_alphanumeric() || c == '_'))
                .any(|w| w == name);
            assert!(
                used,
                "{}: tile size {name} is declared but no file of it uses it",
                s.name
            );
        }
    }
}

/// A variant's prelude differs from its f32 self only in the staged type, and the f16 one
/// enables f16.
#[test]
fn the_f16_variant_is_the_f32_one_with_f16_staging() {
    for s in ALL_SHADERS.iter().filter(|s| s.is_f16()) {
        let f32_self = ALL_SHADERS
            .iter()
            .find(|o| o.name == s.name && !o.is_f16())
            .unwrap_or_else(|| panic!("{}: an f16 variant without its f32 shader in the table", s.name));
        let (a, b) = (f32_self.wgsl(), s.wgsl());
        assert!(
            b.starts_with("enable f16;\n") && !a.contains("enable f16"),
            "{}",
            s.name
        );
        let b = b.trim_start_matches("enable f16;\n");
        let differ: Vec<(&str, &str)> = a.lines().zip(b.lines()).filter(|(x, y)| x != y).collect();
        assert_eq!(
            differ,
            [
                ("alias stage_vec = vec4<f32>;", "alias stage_vec = vec4<f16>;"),
                ("alias stage_elem = f32;", "alias stage_elem = f16;")
            ],
            "{}",
            s.name
        );
    }
}
