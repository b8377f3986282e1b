//! Storage-buffer pool: buffers of dropped tensors are kept by size class and reused.

use std::collections::HashMap;
use std::sync::{Arc, Mutex};

/// Usage of every tensor buffer.
pub(crate) const TENSOR_USAGE: wgpu::BufferUsages = wgpu::BufferUsages::STORAGE
    .union(wgpu::BufferUsages::COPY_SRC)
    .union(wgpu::BufferUsages::COPY_DST);

/// Size class of a request (the bytes a tensor buffer of `bytes` really takes): multiples of 16 bytes up to 4 KiB, then powers of two split in four
/// steps (at most 25 % slack).
pub fn size_class(bytes: u64) -> u64 {
    let b = bytes.max(16).div_ceil(16) * 16;
    if b <= 4096 {
        return b;
    }
    let p = 63 - b.leading_zeros(); // 2^p <= b < 2^(p+1)
    let step = 1u64 << (p - 2);
    b.div_ceil(step) * step
}

#[derive(Default)]
struct PoolState {
    free: HashMap<u64, Vec<wgpu::Buffer>>,
    free_bytes: u64,
    /// Bytes held by live tensors.
    live: u64,
    peak: u64,
    /// Peak of live + free bytes: what the device really holds for tensors.
    peak_held: u64,
    /// The highest live total ever (not reset): cached buffers are evicted so that live + free
    /// never exceeds it, so the pool adds nothing to the footprint the planner predicts.
    high_water: u64,
}

impl PoolState {
    fn note_held(&mut self) {
        self.peak_held = self.peak_held.max(self.live + self.free_bytes);
    }
}

/// Shared between the backend and every live tensor buffer.
#[derive(Default)]
pub(crate) struct Pool {
    state: Mutex<PoolState>,
}

/// Free buffers kept beyond this many bytes are released to the driver.
const MAX_FREE_BYTES: u64 = 1 << 30;

impl Pool {
    /// Take a free buffer of this class, if any, accounting it as live.
    pub(crate) fn take(&self, class: u64) -> Option<wgpu::Buffer> {
        let mut s = self.state.lock().ok()?;
        let b = s.free.get_mut(&class).and_then(|v| v.pop())?;
        s.free_bytes -= class;
        s.live += class;
        s.high_water = s.high_water.max(s.live);
        s.peak = s.peak.max(s.live);
        s.note_held();
        Some(b)
    }

    /// Make room for a buffer of `class` that the free lists could not serve: release cached
    /// buffers (largest first) until live + free + `class` stays within the live high-water
    /// mark that allocation reaches. Call before creating the buffer.
    pub(crate) fn make_room(&self, class: u64) {
        let Ok(mut s) = self.state.lock() else { return };
        let s = &mut *s;
        let allowed = s.high_water.max(s.live + class);
        if s.live + s.free_bytes + class <= allowed {
            return;
        }
        let mut classes: Vec<u64> = s.free.keys().copied().collect();
        classes.sort_unstable_by(|a, b| b.cmp(a));
        for c in classes {
            let Some(list) = s.free.get_mut(&c) else { continue };
            while s.live + s.free_bytes + class > allowed {
                if list.pop().is_none() {
                    break;
                }
                s.free_bytes -= c;
            }
            if list.is_empty() {
                s.free.remove(&c);
            }
            if s.live + s.free_bytes + class <= allowed {
                break;
            }
        }
    }

    /// Account a freshly created buffer as live.
    pub(crate) fn add_live(&self, class: u64) {
        if let Ok(mut s) = self.state.lock() {
            s.live += class;
            s.high_water = s.high_water.max(s.live);
            s.peak = s.peak.max(s.live);
            s.note_held();
        }
    }

    fn give_back(&self, class: u64, buffer: wgpu::Buffer) {
        if let Ok(mut s) = self.state.lock() {
            s.live = s.live.saturating_sub(class);
            if s.free_bytes + class <= MAX_FREE_BYTES {
                s.free_bytes += class;
                s.free.entry(class).or_default().push(buffer);
            }
            s.note_held();
        }
    }

    /// (live bytes, peak live bytes).
    pub(crate) fn memory(&self) -> (u64, u64) {
        self.state.lock().map(|s| (s.live, s.peak)).unwrap_or((0, 0))
    }

    /// (bytes held for tensors, live plus kept for reuse; their peak).
    pub(crate) fn held(&self) -> (u64, u64) {
        self.state
            .lock()
            .map(|s| (s.live + s.free_bytes, s.peak_held))
            .unwrap_or((0, 0))
    }

    pub(crate) fn reset_peak(&self) {
        if let Ok(mut s) = self.state.lock() {
            s.peak = s.live;
            s.peak_held = s.live + s.free_bytes;
        }
    }

    /// Release every free buffer.
    pub(crate) fn trim(&self) {
        if let Ok(mut s) = self.state.lock() {
            s.free.clear();
            s.free_bytes = 0;
        }
    }
}

/// A tensor's storage; returns itself to the pool when the last tensor using it is dropped.
pub struct PooledBuffer {
    buffer: Option<wgpu::Buffer>,
    class: u64,
    pool: Arc<Pool>,
}

impl PooledBuffer {
    pub(crate) fn new(buffer: wgpu::Buffer, class: u64, pool: Arc<Pool>) -> Self {
        Self {
            buffer: Some(buffer),
            class,
            pool,
        }
    }

    /// The wgpu buffer (size = its size class, a multiple of 16 bytes).
    pub fn buffer(&self) -> &wgpu::Buffer {
        // Only `Drop` takes the buffer out.
        self.buffer.as_ref().expect("pooled buffer present until drop")
    }

    /// Allocated bytes.
    pub fn size(&self) -> u64 {
        self.class
    }
}

impl Drop for PooledBuffer {
    fn drop(&mut self) {
        if let Some(b) = self.buffer.take() {
            self.pool.give_back(self.class, b);
        }
    }
}

impl std::fmt::Debug for PooledBuffer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "PooledBuffer({} bytes)", self.class)
    }
}
