//! The op set of the runtime as one trait, implemented by the wgpu backend ([`crate::gpu`])
//! and by the naive CPU reference ([`crate::cpu`]). The model is written once against this
//! trait; the op registry test runs every op on both and compares.
//!
//! Conventions shared by every implementation:
//! - tensors are dense, row-major (last axis fastest), f32 unless stated;
//! - weights may be stored as f16 or bf16 ([`Backend::upload_raw`]); only [`Backend::linear`],
//!   [`Backend::conv2d`] and [`Backend::lora_merge`] (its `w`) accept them as weights;
//! - activations may be stored as f16 (f16 stored, f32 computed: every op widens what it reads
//!   exactly and computes in f32, and an f16 output is rounded once, to nearest even). The
//!   DiT's token stream ops take them: [`Backend::linear_as`] (its `x`, and the output dtype
//!   it is asked for), [`Backend::layer_norm_as`] and [`Backend::layer_norm_modulate_as`]
//!   (input and output), [`Backend::rms_norm`] and [`Backend::rope3d`] (output = input dtype),
//!   [`Backend::attention_as`] (each of q, k, v, and the output), [`Backend::binary`] (its
//!   `b`) and [`Backend::gated_residual`] (its `y`; both output f32), and [`Backend::slice`]
//!   and [`Backend::concat`] (f16 tensors whose copied runs have even lengths and starts).
//!   Every other op takes f32. An f16 output needs an even last axis;
//! - every op validates shapes and dtypes and returns [`crate::Error`] naming the op and shapes;
//! - ops are recorded, not executed one by one: a GPU backend encodes dispatches until
//!   [`Backend::flush`] or a download, so a stage is one submission.

use crate::Result;

/// Element type of a tensor: the workspace's one dtype. A backend tensor holds only
/// [`DType::F32`] (activations, and weights kept wide), [`DType::F16`] or [`DType::BF16`]
/// (stored weights); uploads of any other dtype return [`crate::Error::DType`].
pub use tc3r_dtype::DType;

/// Refuse a dtype no backend tensor can hold (everything but F32, F16 and BF16).
pub fn check_storable(op: &'static str, dtype: DType) -> Result<()> {
    if matches!(dtype, DType::F32 | DType::F16 | DType::BF16) {
        Ok(())
    } else {
        Err(crate::Error::DType {
            op,
            dtype,
            detail: "a backend tensor holds f32, f16 or bf16 only; widen it on the host first".into(),
        })
    }
}

/// The dtype an op may store an activation output as: f32, or f16 when the last axis of
/// `shape` is even (f16 activations are stored in pairs, one 32-bit word each).
pub fn check_activation_out(op: &'static str, out: DType, shape: &[usize]) -> Result<()> {
    match out {
        DType::F32 => Ok(()),
        DType::F16 if shape.last().is_some_and(|d| d.is_multiple_of(2)) => Ok(()),
        DType::F16 => Err(crate::Error::Shape {
            op,
            detail: format!("an f16 output {shape:?} needs an even last axis (f16 is stored in pairs)"),
        }),
        other => Err(crate::Error::DType {
            op,
            dtype: other,
            detail: "an activation is stored as f32 or f16".into(),
        }),
    }
}

/// Whether an f16 tensor of `shape` can be sliced `start..end` along `axis`: f16 activations
/// are copied in pairs, so the last axis, and a range on it, must be even.
pub fn f16_slice_ok(shape: &[usize], axis: usize, start: usize, end: usize) -> bool {
    let Some(last) = shape.len().checked_sub(1) else {
        return false;
    };
    shape[last].is_multiple_of(2) && (axis != last || (start.is_multiple_of(2) && end.is_multiple_of(2)))
}

/// Widen little-endian bytes of a storable `dtype` to f32 (the shared conversion of
/// [`tc3r_dtype`]), reporting a refused dtype or length as [`crate::Error::DType`] of `op`.
pub fn widen(op: &'static str, dtype: DType, bytes: &[u8]) -> Result<Vec<f32>> {
    check_storable(op, dtype)?;
    tc3r_dtype::to_f32_vec(dtype, bytes).map_err(|e| crate::Error::DType {
        op,
        dtype,
        detail: e.to_string(),
    })
}

/// A tensor's stored form as [`Backend::upload_raw`] takes it, borrowed: its shape, element
/// type and little-endian row-major bytes.
#[derive(Clone, Copy, Debug)]
pub struct Stored<'a> {
    pub shape: &'a [usize],
    pub dtype: DType,
    pub bytes: &'a [u8],
}

/// Activation fused into the epilogue of [`Backend::linear`].
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Act {
    None,
    /// GELU, tanh approximation.
    Gelu,
    Silu,
}

/// Elementwise unary ops.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Unary {
    /// GELU, tanh approximation: `0.5 x (1 + tanh(sqrt(2/pi) (x + 0.044715 x^3)))`.
    Gelu,
    /// `x * sigmoid(x)`.
    Silu,
    Sigmoid,
    /// GELU, exact: `0.5 x (1 + erf(x / sqrt(2)))` (PyTorch's `nn.GELU()` default).
    GeluErf,
    /// `max(x, 0)`.
    Relu,
    /// `exp(x)`.
    Exp,
    /// `exp(x) + 1` (DA3's confidence activation).
    ExpPlus1,
}

/// Elementwise binary ops over two tensors of identical shape.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Binary {
    Add,
    Mul,
}

/// What every backend tensor exposes.
pub trait TensorLike: Clone + std::fmt::Debug {
    fn shape(&self) -> &[usize];
    fn dtype(&self) -> DType;
    /// Number of elements.
    fn numel(&self) -> usize {
        self.shape().iter().product()
    }
    /// Same storage, new shape with the same element count (no copy).
    fn reshape(&self, shape: &[usize]) -> Result<Self>;
}

/// The op set. See the module docs for conventions.
pub trait Backend {
    type Tensor: TensorLike;

    /// Human-readable backend / adapter name.
    fn name(&self) -> String;

    /// What decides this backend's results, for the keys of caches that hold them (the
    /// merged-weights cache): two backends with the same identity compute the same bits. The
    /// name, unless the backend has settings that change its arithmetic (the GPU backend's
    /// driver, kernel family and precision).
    fn identity(&self) -> String {
        self.name()
    }

    /// Upload f32 data.
    fn upload(&self, shape: &[usize], data: &[f32]) -> Result<Self::Tensor>;
    /// Upload raw little-endian bytes of `dtype` (weights: f32, f16 or bf16).
    fn upload_raw(&self, shape: &[usize], dtype: DType, bytes: &[u8]) -> Result<Self::Tensor>;
    /// Upload a [`Backend::conv2d`] weight `[O, C, kh, kw]` (raw bytes of `dtype`, as
    /// [`Backend::upload_raw`]) that will only be used with `stride`. A backend may store it in
    /// a layout its convolution reads faster, once at load instead of on every call; the
    /// result is then only valid as the `w` of [`Backend::conv2d`] with that stride (and for
    /// [`Backend::download`]). The default stores it as given.
    fn upload_conv2d_weight(&self, shape: &[usize], dtype: DType, bytes: &[u8], stride: usize) -> Result<Self::Tensor> {
        let _ = stride;
        self.upload_raw(shape, dtype, bytes)
    }
    /// Read back as f32 (converting f16/bf16). Flushes pending work first.
    fn download(&self, t: &Self::Tensor) -> Result<Vec<f32>>;
    /// Read back the values as little-endian bytes of the tensor's own dtype (f16/bf16 stay
    /// two bytes an element), so that `upload_raw(shape, dtype, bytes)` recreates the tensor
    /// bit for bit: how streamed weights leave the device once merged. Flushes pending work
    /// first. Not for a tensor of [`Backend::upload_conv2d_weight`] (its layout is the backend's).
    fn download_raw(&self, t: &Self::Tensor) -> Result<Vec<u8>>;
    /// Submit everything recorded so far (no wait).
    fn flush(&self) -> Result<()>;
    /// Submit everything recorded so far and wait until the device has finished it (so host
    /// staging memory is returned and progress reports mean work done). Default: [`Backend::flush`]
    /// (a backend that executes ops as they are called is always idle).
    fn sync(&self) -> Result<()> {
        self.flush()
    }
    /// Bytes currently allocated for tensors, and the peak since creation (or the last reset).
    fn memory(&self) -> (u64, u64);
    /// Give buffers kept for reuse back to the driver. Called between stages whose tensor
    /// sizes differ (VAE encoders, DiT, decoders), so one stage's freed buffers do not sit
    /// beside the next stage's working set. A no-op where nothing is cached.
    fn release_cached(&self) {}
    /// Bytes a tensor of `numel` elements of `dtype` takes on this backend, as
    /// [`Backend::memory`] counts it: the unit of the memory planner (`tc3r-model`'s `Tally`
    /// and resident-weight predictions), so its predictions match what this backend reports.
    fn tensor_bytes(numel: usize, dtype: DType) -> u64
    where
        Self: Sized;
    /// Elements a weight `shape` uploaded with [`Backend::upload_conv2d_weight`] for `stride`
    /// takes in this backend's layout (the memory planner's count). Default: as given.
    fn conv2d_weight_numel(shape: &[usize], stride: usize) -> usize
    where
        Self: Sized,
    {
        let _ = stride;
        shape.iter().product()
    }
    /// Elements of the scratch tensor [`Backend::attention`] allocates for these shapes when
    /// they exceed a binding `window` of bytes (the memory planner's count). Default: none.
    /// `kv`: the dtypes of `k` and `v` (f32, or f16 activations).
    fn attention_scratch_elems(q: &[usize], k: &[usize], v: &[usize], kv: [DType; 2], window: u64) -> usize
    where
        Self: Sized,
    {
        let _ = (q, k, v, kv, window);
        0
    }
    /// Elements of the scratch tensor [`Backend::channel_rms_norm`] allocates for `x` beyond a
    /// binding `window` of bytes (the memory planner's count). Default: none.
    fn channel_rms_norm_scratch_elems(x: &[usize], window: u64) -> usize
    where
        Self: Sized,
    {
        let _ = (x, window);
        0
    }
    /// The most bytes one kernel binding spans (the device's storage-buffer binding limit, or
    /// the wgpu backend's test cap). Larger activations are bound in windows by ops that split
    /// their dispatches; weights must fit. The memory planner uses it to predict the split ops'
    /// scratch tensors.
    fn max_binding_bytes(&self) -> u64 {
        u64::MAX
    }

    /// `y[M,N] = act(x[M,K] * w[N,K]^T + b[N])`; `w` f32/f16/bf16; `x` may have any leading dims
    /// (flattened to M), the output keeps them with the last replaced by N. `x` f32 or f16; the
    /// output f32. See [`Backend::linear_as`].
    fn linear(&self, x: &Self::Tensor, w: &Self::Tensor, b: Option<&Self::Tensor>, act: Act) -> Result<Self::Tensor> {
        self.linear_as(x, w, b, act, DType::F32)
    }
    /// [`Backend::linear`] whose output is stored as `out`: f32, or f16 (N even; the f32
    /// result of the epilogue rounded to nearest even).
    fn linear_as(
        &self,
        x: &Self::Tensor,
        w: &Self::Tensor,
        b: Option<&Self::Tensor>,
        act: Act,
        out: DType,
    ) -> Result<Self::Tensor>;
    /// LoRA merge: `w[N,K] + scale * bm[N,r] * am[r,K]`, computed in f32 and returned as a new
    /// tensor of `w`'s dtype (f16/bf16 rounded to nearest even), so merged weights keep their
    /// stored size.
    fn lora_merge(&self, w: &Self::Tensor, bm: &Self::Tensor, am: &Self::Tensor, scale: f32) -> Result<Self::Tensor>;
    /// [`Backend::lora_merge`] of operands still in host memory, as stored, giving the merged
    /// weight on the device. The default uploads the three and merges there; the GPU backend
    /// on a device that is the host's own CPU (lavapipe) merges with the host's SIMD GEMM and
    /// uploads only the result (`gpu::MergePlace`).
    fn lora_merge_host(&self, w: Stored<'_>, bm: Stored<'_>, am: Stored<'_>, scale: f32) -> Result<Self::Tensor> {
        let w = self.upload_raw(w.shape, w.dtype, w.bytes)?;
        let bm = self.upload_raw(bm.shape, bm.dtype, bm.bytes)?;
        let am = self.upload_raw(am.shape, am.dtype, am.bytes)?;
        self.lora_merge(&w, &bm, &am, scale)
    }

    /// LayerNorm over the last axis (biased variance), optional affine `weight`, `bias` ([D]).
    fn layer_norm(
        &self,
        x: &Self::Tensor,
        weight: Option<&Self::Tensor>,
        bias: Option<&Self::Tensor>,
        eps: f32,
    ) -> Result<Self::Tensor> {
        self.layer_norm_as(x, weight, bias, eps, DType::F32)
    }
    /// [`Backend::layer_norm`] with `x` f32 or f16 and the output stored as `out` (f32, or f16
    /// with D even).
    fn layer_norm_as(
        &self,
        x: &Self::Tensor,
        weight: Option<&Self::Tensor>,
        bias: Option<&Self::Tensor>,
        eps: f32,
        out: DType,
    ) -> Result<Self::Tensor>;
    /// RMSNorm over the full last axis: `x * rsqrt(mean(x^2) + eps) * weight`; `x` f32 or f16,
    /// the output of `x`'s dtype.
    fn rms_norm(&self, x: &Self::Tensor, weight: &Self::Tensor, eps: f32) -> Result<Self::Tensor>;
    /// Fused `LayerNorm(x, no affine) * (1 + scale) + shift` with `shift`, `scale` of shape [D]
    /// broadcast over the rows of `x` [.., D].
    fn layer_norm_modulate(
        &self,
        x: &Self::Tensor,
        shift: &Self::Tensor,
        scale: &Self::Tensor,
        eps: f32,
    ) -> Result<Self::Tensor> {
        self.layer_norm_modulate_as(x, shift, scale, eps, DType::F32)
    }
    /// [`Backend::layer_norm_modulate`] with `x` f32 or f16 and the output stored as `out`
    /// (f32, or f16 with D even).
    fn layer_norm_modulate_as(
        &self,
        x: &Self::Tensor,
        shift: &Self::Tensor,
        scale: &Self::Tensor,
        eps: f32,
        out: DType,
    ) -> Result<Self::Tensor>;
    /// `x * (1 + scale) + shift`, `shift`/`scale` [D] broadcast over rows of `x` [.., D].
    fn modulate(&self, x: &Self::Tensor, shift: &Self::Tensor, scale: &Self::Tensor) -> Result<Self::Tensor>;
    /// Gated residual `x + gate * y`, `gate` [D] broadcast over rows; `x`, `y` same shape [.., D]
    /// (`y` f32 or f16; the output f32).
    fn gated_residual(&self, x: &Self::Tensor, gate: &Self::Tensor, y: &Self::Tensor) -> Result<Self::Tensor>;

    fn unary(&self, x: &Self::Tensor, op: Unary) -> Result<Self::Tensor>;
    fn binary(&self, a: &Self::Tensor, b: &Self::Tensor, op: Binary) -> Result<Self::Tensor>;
    /// Mean over the channel axis: `x` [B, C, P] -> [B, P].
    fn channel_mean(&self, x: &Self::Tensor) -> Result<Self::Tensor>;

    /// 3D RoPE on `x` [N, H, d] (N tokens, H heads; f32 or f16, the output of its dtype).
    /// `pos` [N, 3] f32 holds each token's
    /// (frame, row, column) position. The head dim splits into consecutive parts of sizes
    /// `d - 2*(d/3)`, `d/3`, `d/3` (each must be even); within a part of size m, pair
    /// (2i, 2i+1) rotates by `pos * theta^(-2i/m)`: `(a, b) -> (a cos - b sin, a sin + b cos)`.
    fn rope3d(&self, x: &Self::Tensor, pos: &Self::Tensor, theta: f32) -> Result<Self::Tensor>;
    /// 2D RoPE on `x` [N, H, d] (N tokens, H heads; f32; d a multiple of 4), rotate-half form
    /// (DA3 / VGGT). `pos` [N, 2] f32 holds each token's (row, column) position. The first half
    /// of the head dim rotates with the row, the second half with the column; within a half of
    /// size `m = d / 2`, element `j < m/2` pairs with `j + m/2` and both turn by the angle
    /// `pos * theta^(-2j/m)`: `(a, b) -> (a cos - b sin, b cos + a sin)`.
    fn rope2d(&self, x: &Self::Tensor, pos: &Self::Tensor, theta: f32) -> Result<Self::Tensor>;

    /// Attention `softmax(q k^T * scale) v` per batch and head, computed flash-style (no
    /// Nq x Nk buffer). `q` [B, Nq, H, d], `k` [B, Nk, H, d], `v` [B, Nk, H, dv] -> [B, Nq, H, dv]
    /// (each input f32 or f16, the output f32; see [`Backend::attention_as`]).
    fn attention(&self, q: &Self::Tensor, k: &Self::Tensor, v: &Self::Tensor, scale: f32) -> Result<Self::Tensor> {
        self.attention_as(q, k, v, scale, DType::F32)
    }
    /// [`Backend::attention`] with the output stored as `out`: f32, or f16 (dv even).
    fn attention_as(
        &self,
        q: &Self::Tensor,
        k: &Self::Tensor,
        v: &Self::Tensor,
        scale: f32,
        out: DType,
    ) -> Result<Self::Tensor>;

    /// Patchify for a Conv3d with kernel = stride = (1, 2, 2): `x` [C, F, h, w] (h, w even) ->
    /// [F * h/2 * w/2, C * 4], tokens ordered (frame, row, col), features ordered (c, ph, pw)
    /// (the flattening of a Conv3d weight [D, C, 1, 2, 2]).
    fn patchify(&self, x: &Self::Tensor, frames: usize, h: usize, w: usize) -> Result<Self::Tensor>;
    /// Inverse layout of the DiT head: `x` [F * hp * wp, 4 * C] with features ordered
    /// (ph, pw, c), c fastest -> [C, F, 2 hp, 2 wp].
    fn unpatchify(&self, x: &Self::Tensor, frames: usize, hp: usize, wp: usize) -> Result<Self::Tensor>;

    /// 2D convolution, zero padding `pad = [top, bottom, left, right]`, square stride.
    /// `x` [B, C, H, W], `w` [O, C, kh, kw] (f32/f16/bf16), `b` [O] -> [B, O, Ho, Wo] with
    /// `Ho = (H + top + bottom - kh) / stride + 1` (likewise Wo).
    fn conv2d(
        &self,
        x: &Self::Tensor,
        w: &Self::Tensor,
        b: Option<&Self::Tensor>,
        stride: usize,
        pad: [usize; 4],
    ) -> Result<Self::Tensor>;
    /// Channel RMS norm of `x` [B, C, H, W]: `x / max(||x||_C, 1e-12) * sqrt(C) * gamma[C]`,
    /// optionally followed by SiLU.
    fn channel_rms_norm(&self, x: &Self::Tensor, gamma: &Self::Tensor, silu: bool) -> Result<Self::Tensor>;
    /// Nearest-neighbour x2 upsampling of `x` [B, C, H, W] -> [B, C, 2H, 2W].
    fn upsample_nearest2(&self, x: &Self::Tensor) -> Result<Self::Tensor>;
    /// Bilinear resize with aligned corners (`F.interpolate(mode="bilinear",
    /// align_corners=True)`) of `x` [B, C, H, W] (f32) to [B, C, h, w], any sizes >= 1: output
    /// row `y` samples `src = y * ((H - 1) / (h - 1))` (0 when h = 1; the step and the product in
    /// f32, as PyTorch forms them) between rows `floor(src)` and `min(floor(src) + 1, H - 1)` with
    /// weights `1 - f`, `f` (likewise columns); the row blend of the two column blends.
    fn resize_bilinear(&self, x: &Self::Tensor, h: usize, w: usize) -> Result<Self::Tensor>;

    /// Axis permutation (up to 6 axes): output axis i is input axis `perm[i]`.
    fn permute(&self, x: &Self::Tensor, perm: &[usize]) -> Result<Self::Tensor>;
    /// `x` restricted to `start..end` along `axis` (a copy).
    fn slice(&self, x: &Self::Tensor, axis: usize, start: usize, end: usize) -> Result<Self::Tensor>;
    /// Concatenation along `axis`; every other axis must agree.
    fn concat(&self, parts: &[&Self::Tensor], axis: usize) -> Result<Self::Tensor>;

    /// Sinusoidal timestep embedding of size `dim` (even): `[cos(t f_i), sin(t f_i)]`,
    /// `f_i = 10000^(-i / (dim/2))`, i < dim/2.
    fn timestep_embedding(&self, t: f32, dim: usize) -> Result<Self::Tensor>;
}
