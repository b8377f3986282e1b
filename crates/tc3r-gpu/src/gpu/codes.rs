//! The mode codes that Rust sends to the shaders (as pipeline-override values) and the shaders
//! compare against: defined once here, each with the name of the WGSL `const` that
//! [`wgsl_prelude`] declares for it. The `.wgsl` files use those names, never the numbers.

use crate::{Act, Binary, DType, Unary};

macro_rules! codes {
    ($( $(#[$doc:meta])* enum $name:ident { $( $var:ident = $val:literal => $wgsl:literal ),+ $(,)? } )+) => {
        $(
            $(#[$doc])*
            #[derive(Clone, Copy, Debug, PartialEq, Eq)]
            #[repr(u32)]
            pub(crate) enum $name {
                $( $var = $val ),+
            }

            impl $name {
                /// Every code of this family.
                #[cfg_attr(not(test), allow(dead_code))]
                pub(crate) const ALL: &'static [Self] = &[$( Self::$var ),+];

                /// The code.
                pub(crate) fn code(self) -> u32 {
                    self as u32
                }

                /// The code as a pipeline-override value.
                pub(crate) fn value(self) -> f64 {
                    f64::from(self.code())
                }

                /// The name of its WGSL `const`.
                #[cfg_attr(not(test), allow(dead_code))]
                pub(crate) fn wgsl_name(self) -> &'static str {
                    match self {
                        $( Self::$var => $wgsl ),+
                    }
                }
            }
        )+

        /// Every code as (WGSL `const` name, value): the one table both sides read.
        pub(crate) const WGSL_CODES: &[(&str, u32)] = &[$( $( ($wgsl, $val) ),+ ),+];
    };
}

codes! {
    /// Storage type of an operand (`W_DTYPE`, `C_DTYPE`, `WP_DTYPE`, `DTYPE` overrides).
    enum DtypeCode {
        F32 = 0 => "DTYPE_F32",
        F16 = 1 => "DTYPE_F16",
        BF16 = 2 => "DTYPE_BF16",
    }
    /// GEMM epilogue activation (`ACT` in gemm.wgsl).
    enum ActCode {
        None = 0 => "ACT_NONE",
        Gelu = 1 => "ACT_GELU",
        Silu = 2 => "ACT_SILU",
    }
    /// Elementwise `unary` entry point op (`OP` in elementwise.wgsl).
    enum UnaryCode {
        Gelu = 0 => "UNARY_GELU",
        Silu = 1 => "UNARY_SILU",
        Sigmoid = 2 => "UNARY_SIGMOID",
        GeluErf = 3 => "UNARY_GELU_ERF",
        Relu = 4 => "UNARY_RELU",
        Exp = 5 => "UNARY_EXP",
        ExpPlus1 = 6 => "UNARY_EXP_PLUS1",
    }
    /// Elementwise `binary` entry point op (`OP` in elementwise.wgsl).
    enum BinaryCode {
        Add = 0 => "BINARY_ADD",
        Mul = 1 => "BINARY_MUL",
    }
    /// `layer_norm` variant (`MODE` in norm.wgsl): plain, affine (weight and/or bias), or fused
    /// modulate.
    enum NormMode {
        Plain = 0 => "NORM_PLAIN",
        Affine = 1 => "NORM_AFFINE",
        Modulate = 2 => "NORM_MODULATE",
    }
    /// Attention over key pieces (`SPLIT` in attention.wgsl): all keys at once, the first piece
    /// (stores each row's maximum and sum), or a later piece merged with the earlier ones.
    enum SplitMode {
        None = 0 => "SPLIT_NONE",
        First = 1 => "SPLIT_FIRST",
        Later = 2 => "SPLIT_LATER",
    }
}

impl From<DType> for DtypeCode {
    fn from(d: DType) -> Self {
        // A device tensor is f32, f16 or bf16: uploads refuse every other dtype
        // (`backend::check_storable`), so nothing else reaches a kernel.
        match d {
            DType::F16 => Self::F16,
            DType::BF16 => Self::BF16,
            _ => Self::F32,
        }
    }
}

impl From<Act> for ActCode {
    fn from(a: Act) -> Self {
        match a {
            Act::None => Self::None,
            Act::Gelu => Self::Gelu,
            Act::Silu => Self::Silu,
        }
    }
}

impl From<Unary> for UnaryCode {
    fn from(u: Unary) -> Self {
        match u {
            Unary::Gelu => Self::Gelu,
            Unary::Silu => Self::Silu,
            Unary::Sigmoid => Self::Sigmoid,
            Unary::GeluErf => Self::GeluErf,
            Unary::Relu => Self::Relu,
            Unary::Exp => Self::Exp,
            Unary::ExpPlus1 => Self::ExpPlus1,
        }
    }
}

impl From<Binary> for BinaryCode {
    fn from(b: Binary) -> Self {
        match b {
            Binary::Add => Self::Add,
            Binary::Mul => Self::Mul,
        }
    }
}

/// The WGSL `const` declarations of [`WGSL_CODES`], one line each, that every shader source is
/// completed with (after its own text, so that naga's line numbers stay the file's: module-scope
/// declarations may come in any order).
pub(crate) fn wgsl_prelude() -> String {
    let mut s = String::from("\n// Generated from tc3r-gpu's gpu::codes::WGSL_CODES.\n");
    for (name, value) in WGSL_CODES {
        s.push_str(&format!("const {name}: u32 = {value}u;\n"));
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::gpu::pipeline::{validate_wgsl, ALL_SHADERS};

    /// Every code family's values, through its table entries.
    fn families() -> Vec<Vec<(&'static str, u32)>> {
        macro_rules! fam {
            ($t:ident) => {
                $t::ALL
                    .iter()
                    .map(|c| (c.wgsl_name(), c.code()))
                    .collect::<Vec<_>>()
            };
        }
        vec![
            fam!(DtypeCode),
            fam!(ActCode),
            fam!(UnaryCode),
            fam!(BinaryCode),
            fam!(NormMode),
            fam!(SplitMode),
        ]
    }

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

    #[test]
    fn every_public_mode_maps_to_a_code() {
        // Exhaustive in the op enums (their `From` matches have no catch-all arm); the storable
        // dtypes are the three `check_storable` admits. Their images must be all distinct.
        let d = [DType::F32, DType::F16, DType::BF16].map(|d| DtypeCode::from(d).code());
        let a = [Act::None, Act::Gelu, Act::Silu].map(|a| ActCode::from(a).code());
        let u = [
            Unary::Gelu,
            Unary::Silu,
            Unary::Sigmoid,
            Unary::GeluErf,
            Unary::Relu,
            Unary::Exp,
            Unary::ExpPlus1,
        ]
        .map(|u| UnaryCode::from(u).code());
        let b = [Binary::Add, Binary::Mul].map(|b| BinaryCode::from(b).code());
        for v in [&d[..], &a, &u, &b] {
            let mut s = v.to_vec();
            s.sort_unstable();
            s.dedup();
            assert_eq!(s.len(), v.len(), "{v:?}: two modes share a code");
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

    /// The overrides that carry codes.
    const CODE_OVERRIDES: &[&str] = &["W_DTYPE", "C_DTYPE", "WP_DTYPE", "DTYPE", "ACT", "OP", "MODE", "SPLIT"];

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
}
