//! The GPU tensor: a shared pooled buffer plus shape and dtype.

use std::sync::Arc;

use super::pool::PooledBuffer;
use crate::{DType, Error, Result, TensorLike};

/// A dense row-major tensor in a storage buffer. Cloning shares the buffer.
///
/// f32 tensors hold one f32 per element; f16/bf16 tensors hold packed pairs (element `2i` in
/// the low half of u32 word `i`). Buffers are padded to 16 bytes.
///
/// A 3x3 convolution weight from [`crate::Backend::upload_conv2d_weight`] (stride 1) keeps its
/// logical shape `[O, C, 3, 3]` and dtype but is stored in the conv kernel's blocked layout
/// (see [`conv2d_weight_numel`]); only `conv2d` and `download` accept it.
#[derive(Clone, Debug)]
pub struct GpuTensor {
    pub buffer: Arc<PooledBuffer>,
    pub shape: Vec<usize>,
    pub dtype: DType,
    /// Stored in the blocked 3x3 conv layout (not row-major).
    pub(crate) conv3x3_blocked: bool,
}

/// Output channels per block of the blocked 3x3 conv weight layout: the rows of the conv
/// kernel's register tile.
pub(crate) const CONV_BLOCK: usize = tc3r_shaders::tiles::tile::TM as usize;

/// Elements a conv2d weight `[O, C, kh, kw]` uploaded with
/// [`crate::Backend::upload_conv2d_weight`] for `stride` occupies on the wgpu backend: a 3x3
/// weight for stride 1 or 2 is stored blocked, `wp[((ob * C + c) * 9 + k) * 8 + r] = w[8 ob + r, c, k]`,
/// its O padded to a multiple of 8 (zeros); any other weight is stored as given.
pub fn conv2d_weight_numel(shape: &[usize], stride: usize) -> usize {
    match *shape {
        [o, c, 3, 3] if stride == 1 || stride == 2 => o.div_ceil(CONV_BLOCK) * CONV_BLOCK * c * 9,
        _ => shape.iter().product(),
    }
}

impl GpuTensor {
    /// The underlying wgpu buffer.
    pub fn raw(&self) -> &wgpu::Buffer {
        self.buffer.buffer()
    }

    /// Bytes of the elements as stored (unpadded, rounded up to 4).
    pub fn byte_len(&self) -> u64 {
        ((self.stored_numel() * self.dtype.size()) as u64).div_ceil(4) * 4
    }

    /// Whether this is a 3x3 conv weight in the blocked layout of
    /// [`crate::Backend::upload_conv2d_weight`].
    pub fn is_conv3x3_blocked(&self) -> bool {
        self.conv3x3_blocked
    }

    /// Elements in the buffer (more than [`TensorLike::numel`] for a padded blocked weight).
    pub(crate) fn stored_numel(&self) -> usize {
        if self.conv3x3_blocked {
            conv2d_weight_numel(&self.shape, 1)
        } else {
            self.numel()
        }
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
        if self.conv3x3_blocked {
            return Err(Error::Invalid {
                op: "reshape",
                detail: format!("a blocked conv weight {:?} cannot be reshaped", self.shape),
            });
        }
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
            conv3x3_blocked: false,
        })
    }
}
