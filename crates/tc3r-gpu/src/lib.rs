//! The compute layer of trackcraft3r: one [`Backend`] trait holding every op the model needs,
//! implemented on wgpu compute shaders ([`gpu`]) and as a naive CPU reference ([`cpu`]).

pub mod backend;
pub mod cpu;
mod error;
pub mod gpu;

pub use backend::{Act, Backend, Binary, DType, Stored, TensorLike, Unary};
pub use error::{Error, Result};
