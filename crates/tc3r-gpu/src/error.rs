//! Typed errors of the compute layer. Every message names the op and the shapes involved.

/// Errors returned by every backend operation.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// Operand shapes do not fit the op.
    #[error("{op}: shape mismatch: {detail}")]
    Shape { op: &'static str, detail: String },
    /// An operand has a dtype the op does not accept.
    #[error("{op}: unsupported dtype {dtype:?}: {detail}")]
    DType {
        op: &'static str,
        dtype: crate::DType,
        detail: String,
    },
    /// A buffer, or the part of it one dispatch must bind, would exceed a device limit: the
    /// largest buffer, the storage-buffer binding limit (weights and the smallest piece an op
    /// splits an operand into must fit one binding) or 32-bit indexing (`what` says which).
    #[error("{op}: {bytes} bytes for shape {shape:?} exceed {what} ({limit} bytes)")]
    TooLarge {
        op: &'static str,
        shape: Vec<usize>,
        bytes: u64,
        limit: u64,
        what: &'static str,
    },
    /// No suitable adapter was found.
    #[error("no GPU adapter found{detail}")]
    NoAdapter { detail: String },
    /// Device request failed or the device was lost.
    #[error("GPU device error: {0}")]
    Device(String),
    /// A shader failed naga validation or pipeline creation.
    #[error("shader {shader}: {detail}")]
    Shader { shader: String, detail: String },
    /// Invalid argument other than a shape.
    #[error("{op}: {detail}")]
    Invalid { op: &'static str, detail: String },
}

/// Result alias of the compute layer.
pub type Result<T, E = Error> = std::result::Result<T, E>;

pub(crate) fn shape_err<T>(op: &'static str, detail: impl Into<String>) -> Result<T> {
    Err(Error::Shape {
        op,
        detail: detail.into(),
    })
}
