//! The public op modes as the kernels' mode codes (`tc3r_shaders::codes`, the one table the
//! WGSL `const`s are generated from).

pub(crate) use tc3r_shaders::codes::{ActCode, BinaryCode, DtypeCode, NormMode, SplitMode, UnaryCode};

use crate::{Act, Binary, DType, Unary};

/// The code of a device tensor's dtype. A device tensor is f32, f16 or bf16: uploads refuse
/// every other dtype (`backend::check_storable`), so nothing else reaches a kernel.
pub(crate) fn dtype_code(d: DType) -> DtypeCode {
    match d {
        DType::F16 => DtypeCode::F16,
        DType::BF16 => DtypeCode::BF16,
        _ => DtypeCode::F32,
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_public_mode_maps_to_a_code() {
        // Exhaustive in the op enums (their `From` matches have no catch-all arm); the storable
        // dtypes are the three `check_storable` admits. Their images must be all distinct.
        let d = [DType::F32, DType::F16, DType::BF16].map(|d| dtype_code(d).code());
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
}
