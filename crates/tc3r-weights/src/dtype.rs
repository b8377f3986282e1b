//! Element types of stored tensors: the workspace's one [`DType`] (crate `tc3r-dtype`),
//! and how the safetensors format spells it.

pub use tc3r_dtype::DType;

/// The dtype of a safetensors header entry; `None` for the types no checkpoint here uses
/// (fp8, complex, ...).
pub(crate) fn from_safetensors(d: safetensors::Dtype) -> Option<DType> {
    use safetensors::Dtype as S;
    Some(match d {
        S::BOOL => DType::Bool,
        S::U8 => DType::U8,
        S::I8 => DType::I8,
        S::U16 => DType::U16,
        S::I16 => DType::I16,
        S::U32 => DType::U32,
        S::I32 => DType::I32,
        S::U64 => DType::U64,
        S::I64 => DType::I64,
        S::F16 => DType::F16,
        S::BF16 => DType::BF16,
        S::F32 => DType::F32,
        S::F64 => DType::F64,
        _ => return None,
    })
}
