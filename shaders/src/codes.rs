//! The mode codes the Rust side sends to the kernels (as pipeline-override values) and the
//! kernels compare against: defined once here, each with the name of the WGSL `const` that the
//! prelude ([`crate::Shader::prelude`]) declares for it. The `.wgsl` files use those names,
//! never the numbers.

macro_rules! codes {
    ($( $(#[$doc:meta])* enum $name:ident { $( $var:ident = $val:literal => $wgsl:literal ),+ $(,)? } )+) => {
        $(
            $(#[$doc])*
            #[derive(Clone, Copy, Debug, PartialEq, Eq)]
            #[repr(u32)]
            pub enum $name {
                $( $var = $val ),+
            }

            impl $name {
                /// Every code of this family.
                pub const ALL: &'static [Self] = &[$( Self::$var ),+];

                /// The code.
                pub fn code(self) -> u32 {
                    self as u32
                }

                /// The code as a pipeline-override value.
                pub fn value(self) -> f64 {
                    f64::from(self.code())
                }

                /// The name of its WGSL `const`.
                pub fn wgsl_name(self) -> &'static str {
                    match self {
                        $( Self::$var => $wgsl ),+
                    }
                }
            }
        )+

        /// Every code as (WGSL `const` name, value): the one table both sides read.
        pub const WGSL_CODES: &[(&str, u32)] = &[$( $( ($wgsl, $val) ),+ ),+];

        /// Every code family's values as (WGSL name, code), one list per family.
        pub fn families() -> Vec<Vec<(&'static str, u32)>> {
            vec![$( $name::ALL.iter().map(|c| (c.wgsl_name(), c.code())).collect() ),+]
        }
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
    /// Attention over key pieces (`SPLIT` in attention_io.wgsl): all keys at once, the first
    /// piece (stores each row's maximum and sum), or a later piece merged with the earlier ones.
    enum SplitMode {
        None = 0 => "SPLIT_NONE",
        First = 1 => "SPLIT_FIRST",
        Later = 2 => "SPLIT_LATER",
    }
}

/// The overrides that carry codes (a `.wgsl` file compares them with code names only).
pub const CODE_OVERRIDES: &[&str] = &["W_DTYPE", "C_DTYPE", "WP_DTYPE", "DTYPE", "ACT", "OP", "MODE", "SPLIT"];

/// The WGSL `const` declarations of [`WGSL_CODES`], one line each.
pub(crate) fn wgsl_consts() -> String {
    let mut s = String::new();
    for (name, value) in WGSL_CODES {
        s.push_str(&format!("const {name}: u32 = {value}u;\n"));
    }
    s
}
