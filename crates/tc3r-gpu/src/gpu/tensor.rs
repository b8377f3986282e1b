//! The GPU tensor: a shared pooled buffer plus shape and dtype.

use std::sync::Arc;

use super::pool::PooledBuffer;
use crate::{DType, Error, Result, TensorLike};

/// A dense row-major tensor in a storage buffer. Cloning shares the buffer.
///
/// f32 tensors hold one f32 per element; f16/bf16 tensors hold packed pairs (element `2i` in
/// the low half of u32 word `i`). Buffers are padded to 16 bytes.
#[derive(Clone, Debug)]
pub struct GpuTensor {
    pub buffer: Arc<PooledBuffer>,
    pub shape: Vec<usize>,
    pub dtype: DType,
}

impl GpuTensor {
    /// The underlying wgpu buffer.
    pub fn raw(&self) -> &wgpu::Buffer {
        self.buffer.buffer()
    }

    /// Bytes of the elements (unpadded, rounded up to 4).
    pub fn byte_len(&self) -> u64 {
        ((self.numel() * self.dtype.size()) as u64).div_ceil(4) * 4
    }
}

impl TensorLike for GpuTensor {
    fn shape(&self) -> &[usize] {
        &self.shape
    }
    fn dtype(&self) -> DType {
        self.dtype
    }
    fn reshape(&self, shape: &[usize]) -> Result<Self> {
        let n: usize = shape.iter().product();
        if n != self.numel() {
            return Err(Error::Shape {
                op: "reshape",
                detail: format!(
                    "cannot reshape {:?} ({} elements) to {:?} ({} elements)",
                    self.shape,
                    self.numel(),
                    shape,
                    n
                ),
            });
        }
        Ok(Self {
            buffer: self.buffer.clone(),
            shape: shape.to_vec(),
            dtype: self.dtype,
        })
    }
}
