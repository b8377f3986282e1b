//! The memory planner's ledger, shared by the DiT, the VAE and the whole-model replay
//! ([`crate::model::plan_forward`]), which each count their tensors in it.

use tc3r_gpu::{Backend, DType};

/// [`Backend::attention_scratch_elems`]: q, k, v shapes, the k/v dtypes, the binding window.
type AttentionScratch = fn(&[usize], &[usize], &[usize], [DType; 2], u64) -> usize;

/// A tally of live tensor bytes for memory planning: each tensor counted as the backend
/// counts it ([`Backend::tensor_bytes`]: the wgpu pool's size class, the CPU reference's raw
/// bytes), allocated and freed in the order the code does.
#[derive(Clone, Debug)]
pub struct Tally {
    live: u64,
    peak: u64,
    largest: u64,
    bytes: fn(usize, DType) -> u64,
    attention_scratch: AttentionScratch,
    norm_scratch: fn(&[usize], u64) -> usize,
}

impl Tally {
    /// An empty tally counting tensors as backend `B` does.
    pub fn new<B: Backend>() -> Tally {
        Tally {
            live: 0,
            peak: 0,
            largest: 0,
            bytes: B::tensor_bytes,
            attention_scratch: B::attention_scratch_elems,
            norm_scratch: B::channel_rms_norm_scratch_elems,
        }
    }
    /// Count a new f32 tensor of `elems` elements; returns its bytes (for [`Tally::free`]).
    pub fn alloc(&mut self, elems: usize) -> u64 {
        self.alloc_as(elems, DType::F32)
    }
    /// Count a new tensor of `elems` elements of `dtype` (an f16 activation); returns its
    /// bytes (for [`Tally::free`]).
    pub fn alloc_as(&mut self, elems: usize, dtype: DType) -> u64 {
        let raw = (elems * dtype.size()) as u64;
        self.largest = self.largest.max(raw);
        let c = (self.bytes)(elems, dtype);
        self.live += c;
        self.peak = self.peak.max(self.live);
        c
    }
    /// Count tensors already sized in backend bytes (e.g. a streamed DiT block's weights,
    /// [`crate::dit::block_bytes`]); returns them (for [`Tally::free`]).
    pub fn alloc_bytes(&mut self, bytes: u64) -> u64 {
        self.live += bytes;
        self.peak = self.peak.max(self.live);
        bytes
    }
    /// An op's scratch tensor of `elems` f32 (none when 0), alive only within the op.
    pub fn scratch(&mut self, elems: usize) {
        if elems > 0 {
            let s = self.alloc(elems);
            self.free(s);
        }
    }
    /// The scratch [`Backend::attention`] takes for `q`, `k`, `v` (`k` and `v` stored as `kv`)
    /// under a binding window of `window` bytes, as the backend allocates it.
    pub fn attention_scratch(&mut self, q: &[usize], k: &[usize], v: &[usize], kv: [DType; 2], window: u64) {
        let e = (self.attention_scratch)(q, k, v, kv, window);
        self.scratch(e);
    }
    /// The scratch [`Backend::channel_rms_norm`] takes for `x` under a binding window of
    /// `window` bytes, as the backend allocates it.
    pub fn channel_rms_norm_scratch(&mut self, x: &[usize], window: u64) {
        let e = (self.norm_scratch)(x, window);
        self.scratch(e);
    }
    /// Drop a tensor of `bytes` (a value [`Tally::alloc`] returned).
    pub fn free(&mut self, bytes: u64) {
        self.live = self.live.saturating_sub(bytes);
    }
    /// Bytes alive now.
    pub fn live(&self) -> u64 {
        self.live
    }
    /// The most bytes alive at once since the start or the last [`Tally::reset_peak`].
    pub fn peak(&self) -> u64 {
        self.peak
    }
    /// The largest single tensor counted, unrounded bytes.
    pub fn largest(&self) -> u64 {
        self.largest
    }
    /// Restart the peak at the live bytes.
    pub fn reset_peak(&mut self) {
        self.peak = self.live;
    }
}

/// What the memory planner replays a run on: a clip of `frames` frames at model resolution
/// `height` x `width` (pixels), on a device whose binding window is `max_binding` bytes (it
/// sets the DiT's FFN chunks and the scratch tensors of the ops that split beyond it).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct RunShape {
    /// Frames of the clip.
    pub frames: usize,
    /// Model height in pixels.
    pub height: usize,
    /// Model width in pixels.
    pub width: usize,
    /// The device's binding limit in bytes ([`tc3r_gpu::Backend::max_binding_bytes`]).
    pub max_binding: u64,
}

impl RunShape {
    /// The same shape with `frames` frames (one VAE pass of a frame batch).
    pub fn with_frames(self, frames: usize) -> RunShape {
        RunShape { frames, ..self }
    }
}
