//! The element types every trackcraft3r crate shares: one [`DType`] for stored tensors
//! (safetensors, torch `.pth`, NPY arrays) and for what a compute backend holds, with their
//! sizes and names, and the conversions between the float types.
//!
//! Every widening (bytes of a dtype -> `f32`/`f64`) and narrowing (`f32` -> bytes of a dtype)
//! in the workspace goes through the functions here, so all crates round the same way:
//! narrowing to `f16`/`bf16` rounds to nearest, ties to even (NaN stays NaN, overflow goes to
//! infinity), and widening is exact except `f64` -> `f32` (rounded to nearest).
//! Bytes are little-endian, elements in row-major order.

use std::fmt;

use half::{bf16, f16};

/// Element type of a tensor or array.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum DType {
    Bool,
    U8,
    I8,
    U16,
    I16,
    U32,
    I32,
    U64,
    I64,
    F16,
    BF16,
    F32,
    F64,
}

impl DType {
    /// Every dtype, narrowest first within each kind.
    pub const ALL: [DType; 13] = [
        DType::Bool,
        DType::U8,
        DType::I8,
        DType::U16,
        DType::I16,
        DType::U32,
        DType::I32,
        DType::U64,
        DType::I64,
        DType::F16,
        DType::BF16,
        DType::F32,
        DType::F64,
    ];

    /// Bytes per element.
    pub fn size(self) -> usize {
        match self {
            DType::Bool | DType::U8 | DType::I8 => 1,
            DType::U16 | DType::I16 | DType::F16 | DType::BF16 => 2,
            DType::U32 | DType::I32 | DType::F32 => 4,
            DType::U64 | DType::I64 | DType::F64 => 8,
        }
    }

    /// True for the float types, the ones [`to_f32_vec`] and [`from_f32`] convert.
    pub fn is_float(self) -> bool {
        matches!(self, DType::F16 | DType::BF16 | DType::F32 | DType::F64)
    }

    /// The safetensors spelling (`F32`, `BF16`, `BOOL`, ...).
    pub fn name(self) -> &'static str {
        match self {
            DType::Bool => "BOOL",
            DType::U8 => "U8",
            DType::I8 => "I8",
            DType::U16 => "U16",
            DType::I16 => "I16",
            DType::U32 => "U32",
            DType::I32 => "I32",
            DType::U64 => "U64",
            DType::I64 => "I64",
            DType::F16 => "F16",
            DType::BF16 => "BF16",
            DType::F32 => "F32",
            DType::F64 => "F64",
        }
    }

    /// Parse `F32`, `bf16`, `float32`, `bfloat16`, `torch.float16`, `uint8`, ...
    /// (case-insensitive).
    pub fn parse(s: &str) -> Option<DType> {
        let l = s.trim().trim_start_matches("torch.").to_ascii_lowercase();
        Some(match l.as_str() {
            "bool" => DType::Bool,
            "u8" | "uint8" => DType::U8,
            "i8" | "int8" => DType::I8,
            "u16" | "uint16" => DType::U16,
            "i16" | "int16" => DType::I16,
            "u32" | "uint32" => DType::U32,
            "i32" | "int32" => DType::I32,
            "u64" | "uint64" => DType::U64,
            "i64" | "int64" => DType::I64,
            "f16" | "float16" | "half" => DType::F16,
            "bf16" | "bfloat16" => DType::BF16,
            "f32" | "float32" | "float" => DType::F32,
            "f64" | "float64" | "double" => DType::F64,
            _ => return None,
        })
    }
}

impl fmt::Display for DType {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// Why a conversion was refused.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum DTypeError {
    /// The conversion is defined for the float types only.
    #[error("dtype {dtype} is not a float type; only F16, BF16, F32 and F64 convert {direction} f32")]
    NotFloat { dtype: DType, direction: &'static str },
    /// The byte count is not a whole number of elements.
    #[error("{len} bytes are not a whole number of {dtype} elements ({} bytes each)", dtype.size())]
    Length { dtype: DType, len: usize },
}

fn check(dtype: DType, bytes: &[u8], direction: &'static str) -> Result<(), DTypeError> {
    if !dtype.is_float() {
        return Err(DTypeError::NotFloat { dtype, direction });
    }
    if !bytes.len().is_multiple_of(dtype.size()) {
        return Err(DTypeError::Length {
            dtype,
            len: bytes.len(),
        });
    }
    Ok(())
}

fn u16s(bytes: &[u8]) -> impl Iterator<Item = u16> + '_ {
    bytes.chunks_exact(2).map(|c| u16::from_le_bytes([c[0], c[1]]))
}

/// Widen little-endian elements of a float `dtype` to f32 (f64 is rounded to nearest).
pub fn to_f32_vec(dtype: DType, bytes: &[u8]) -> Result<Vec<f32>, DTypeError> {
    check(dtype, bytes, "to")?;
    Ok(match dtype {
        DType::F32 if cfg!(target_endian = "little") => bytemuck::pod_collect_to_vec(bytes),
        DType::F32 => bytes
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect(),
        DType::F16 => u16s(bytes).map(|b| f16::from_bits(b).to_f32()).collect(),
        DType::BF16 => u16s(bytes).map(|b| bf16::from_bits(b).to_f32()).collect(),
        DType::F64 => bytes
            .chunks_exact(8)
            .map(|c| f64::from_le_bytes([c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7]]) as f32)
            .collect(),
        _ => unreachable!("check() admits float dtypes only"),
    })
}

/// Widen little-endian elements of a float `dtype` to f64 (exact).
pub fn to_f64_vec(dtype: DType, bytes: &[u8]) -> Result<Vec<f64>, DTypeError> {
    check(dtype, bytes, "to")?;
    Ok(match dtype {
        DType::F64 if cfg!(target_endian = "little") => bytemuck::pod_collect_to_vec(bytes),
        DType::F64 => bytes
            .chunks_exact(8)
            .map(|c| f64::from_le_bytes([c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7]]))
            .collect(),
        _ => to_f32_vec(dtype, bytes)?.into_iter().map(f64::from).collect(),
    })
}

/// Narrow (or widen, for f64) f32 values to little-endian bytes of a float `dtype`;
/// f16 and bf16 round to nearest, ties to even.
pub fn from_f32(dtype: DType, values: &[f32]) -> Result<Vec<u8>, DTypeError> {
    check(dtype, &[], "from")?;
    let mut out = Vec::with_capacity(values.len() * dtype.size());
    match dtype {
        DType::F32 if cfg!(target_endian = "little") => out.extend_from_slice(bytemuck::cast_slice(values)),
        DType::F32 => values.iter().for_each(|&x| out.extend_from_slice(&x.to_le_bytes())),
        DType::F16 => values
            .iter()
            .for_each(|&x| out.extend_from_slice(&f16::from_f32(x).to_le_bytes())),
        DType::BF16 => values
            .iter()
            .for_each(|&x| out.extend_from_slice(&bf16::from_f32(x).to_le_bytes())),
        DType::F64 => values
            .iter()
            .for_each(|&x| out.extend_from_slice(&f64::from(x).to_le_bytes())),
        _ => unreachable!("check() admits float dtypes only"),
    }
    Ok(out)
}

/// Re-encode little-endian elements of one float dtype as another (through f32, so f64
/// sources are rounded to f32 first); the same dtype is copied as is.
pub fn convert(from: DType, bytes: &[u8], to: DType) -> Result<Vec<u8>, DTypeError> {
    if from == to {
        check(from, bytes, "to")?;
        return Ok(bytes.to_vec());
    }
    from_f32(to, &to_f32_vec(from, bytes)?)
}

/// Round f32 values in place to what `dtype` can hold (f16/bf16: nearest, ties to even;
/// f32 and f64 hold every f32 value, so nothing changes).
pub fn round_to(dtype: DType, values: &mut [f32]) -> Result<(), DTypeError> {
    check(dtype, &[], "from")?;
    match dtype {
        DType::F16 => values.iter_mut().for_each(|x| *x = f16::from_f32(*x).to_f32()),
        DType::BF16 => values.iter_mut().for_each(|x| *x = bf16::from_f32(*x).to_f32()),
        _ => {}
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sizes_names_and_parsing_agree() {
        for d in DType::ALL {
            assert_eq!(DType::parse(d.name()), Some(d), "{d}");
            assert!(d.size() >= 1 && d.size() <= 8);
        }
        assert_eq!(DType::parse("torch.bfloat16"), Some(DType::BF16));
        assert_eq!(DType::parse(" Half "), Some(DType::F16));
        assert_eq!(DType::parse("complex64"), None);
        assert_eq!(DType::BF16.size(), 2);
        assert_eq!(DType::F64.size(), 8);
    }

    #[test]
    fn narrowing_rounds_to_nearest_even() {
        // 1 + 2^-8 is exactly halfway between two bf16 values (1 and 1 + 2^-7): ties to even
        // gives 1; 1 + 3 * 2^-8 is halfway between 1 + 2^-7 and 1 + 2^-6: ties to even gives
        // 1 + 2^-6.
        let v = [1.0 + 2f32.powi(-8), 1.0 + 3.0 * 2f32.powi(-8), -0.0, f32::INFINITY];
        let b = from_f32(DType::BF16, &v).unwrap();
        let back = to_f32_vec(DType::BF16, &b).unwrap();
        assert_eq!(back[0], 1.0);
        assert_eq!(back[1], 1.0 + 2f32.powi(-6));
        assert!(back[2] == 0.0 && back[2].is_sign_negative());
        assert_eq!(back[3], f32::INFINITY);
        // f16: 1 + 2^-11 is halfway between 1 and 1 + 2^-10.
        let h = from_f32(DType::F16, &[1.0 + 2f32.powi(-11), 65520.0, f32::NAN]).unwrap();
        let back = to_f32_vec(DType::F16, &h).unwrap();
        assert_eq!(back[0], 1.0);
        assert_eq!(back[1], f32::INFINITY, "above the largest f16 rounds to infinity");
        assert!(back[2].is_nan());
        let mut r = [1.0 + 2f32.powi(-8), 3.0];
        round_to(DType::BF16, &mut r).unwrap();
        assert_eq!(r, [1.0, 3.0]);
    }

    #[test]
    fn float_round_trips_are_exact_where_representable() {
        let v = [0.5f32, -2.0, 1024.0, 3.140625, 0.0];
        for d in [DType::F16, DType::BF16, DType::F32, DType::F64] {
            let b = from_f32(d, &v).unwrap();
            assert_eq!(b.len(), v.len() * d.size());
            assert_eq!(to_f32_vec(d, &b).unwrap(), v, "{d}");
            let w: Vec<f64> = v.iter().map(|&x| f64::from(x)).collect();
            assert_eq!(to_f64_vec(d, &b).unwrap(), w, "{d}");
        }
        let x = from_f32(DType::F64, &[0.1]).unwrap();
        assert_eq!(to_f64_vec(DType::F64, &x).unwrap(), [f64::from(0.1f32)]);
        let as_bf16 = convert(DType::F32, &from_f32(DType::F32, &v).unwrap(), DType::BF16).unwrap();
        assert_eq!(as_bf16, from_f32(DType::BF16, &v).unwrap());
    }

    #[test]
    fn non_float_and_ragged_input_are_refused() {
        assert_eq!(
            to_f32_vec(DType::I64, &[0; 8]),
            Err(DTypeError::NotFloat {
                dtype: DType::I64,
                direction: "to"
            })
        );
        assert!(matches!(from_f32(DType::U8, &[1.0]), Err(DTypeError::NotFloat { .. })));
        assert_eq!(
            to_f32_vec(DType::BF16, &[0; 3]),
            Err(DTypeError::Length {
                dtype: DType::BF16,
                len: 3
            })
        );
        assert!(to_f64_vec(DType::F64, &[0; 7]).is_err());
        assert!(convert(DType::F32, &[0; 5], DType::F32).is_err());
        let e = to_f32_vec(DType::Bool, &[1]).unwrap_err().to_string();
        assert!(e.contains("BOOL"), "{e}");
    }
}
