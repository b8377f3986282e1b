//! wgpu backend: every op of [`crate::Backend`] as WGSL compute kernels (`tc3r-shaders`), one
//! module of [`ops`] per op family; the trait impl here only delegates to them.
//!
//! Ops are recorded into one pending command encoder and submitted by [`Backend::flush`] or a
//! download. Tensor buffers come from a size-class pool and return to it when the last
//! [`GpuTensor`] sharing them is dropped.

mod codes;
mod context;
mod ops;
mod pipeline;
mod pool;
mod split;
mod tensor;

use std::collections::HashMap;
use std::sync::{Arc, Mutex};
use std::time::Instant;

pub use context::{
    enumerate_adapters, GpuFeatures, GpuOptions, KernelFamily, MergePlace, Precision, ADAPTER_ENV, KERNELS_ENV,
    MERGE_ENV, PRECISION_ENV,
};
pub use pipeline::{validate_wgsl, Bind};
pub use pool::{size_class, PooledBuffer};
pub use split::{attention_scratch_elems, channel_rms_norm_scratch_elems};
pub use tensor::{conv2d_weight_numel, GpuTensor};

use context::Context;
use pipeline::{Kernel, PipelineCache, Shader};
use pool::{Pool, TENSOR_USAGE};
use split::Win;
use wgpu::util::DeviceExt;

use crate::{Act, Backend, Binary, DType, Error, Result, Stored, TensorLike, Unary};

/// Dispatches recorded before an automatic submit (bounds the per-dispatch uniforms alive).
const MAX_PENDING_DISPATCHES: usize = 2048;

#[derive(Default)]
struct Pending {
    encoder: Option<wgpu::CommandEncoder>,
    /// Per-dispatch uniform buffers, alive until their submission.
    uniforms: Vec<wgpu::Buffer>,
    dispatches: usize,
    /// Per-kernel times while profiling ([`GpuBackend::start_profile`]); kept here so that a
    /// dispatch learns whether to time itself under the lock it already takes.
    profile: Option<ProfileMap>,
    /// Everything dispatched since the backend was made ([`GpuBackend::work`]).
    work: Work,
}

/// The work of dispatches, counted from the shapes each op dispatches with: the count, the
/// FLOPs of their matrix products (2 per multiply-add of the GEMMs, convolutions and the two
/// products of attention; the other ops, elementwise, norms, copies, count none) and the bytes
/// they bind (each distinct buffer or window once: what a dispatch reads or writes at least
/// once, so a lower bound of its memory traffic). A LoRA merge run on the host for a CPU
/// device ([`MergePlace::Host`]) adds its FLOPs and bytes but no dispatch.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Work {
    pub dispatches: u64,
    pub flops: u64,
    pub bytes: u64,
}

impl Work {
    /// What was dispatched between `earlier` (a previous [`GpuBackend::work`]) and `self`.
    pub fn since(self, earlier: Work) -> Work {
        Work {
            dispatches: self.dispatches.saturating_sub(earlier.dispatches),
            flops: self.flops.saturating_sub(earlier.flops),
            bytes: self.bytes.saturating_sub(earlier.bytes),
        }
    }

    fn add(&mut self, flops: u64, bytes: u64) {
        self.dispatches += 1;
        self.flops = self.flops.saturating_add(flops);
        self.bytes = self.bytes.saturating_add(bytes);
    }
}

/// Time spent in one kernel while profiling ([`GpuBackend::start_profile`]).
#[derive(Clone, Debug, PartialEq)]
pub struct KernelTime {
    /// The op that dispatched it (`linear`, `attention`, ...).
    pub op: &'static str,
    /// `shader.wgsl:entry`.
    pub kernel: String,
    /// What this entry's calls shared besides the kernel: its override constants (`ROW3=1`, ...)
    /// and its uniform parameters (the shape, `c=96 h=128 ...`). One entry per distinct detail;
    /// add up the entries of a kernel for its total.
    pub detail: String,
    pub calls: u64,
    /// Wall time from submit to completion, summed over the calls.
    pub seconds: f64,
    /// FLOPs and bytes bound of the calls, as [`Work`] counts them.
    pub flops: u64,
    pub bytes: u64,
}

impl KernelTime {
    /// `times` summed per (op, kernel) over their details (each `detail` empty), longest first.
    pub fn per_kernel(times: &[KernelTime]) -> Vec<KernelTime> {
        let mut out: Vec<KernelTime> = Vec::new();
        for t in times {
            match out.iter_mut().find(|k| k.op == t.op && k.kernel == t.kernel) {
                Some(k) => {
                    k.calls += t.calls;
                    k.seconds += t.seconds;
                    k.flops = k.flops.saturating_add(t.flops);
                    k.bytes = k.bytes.saturating_add(t.bytes);
                }
                None => out.push(KernelTime {
                    detail: String::new(),
                    ..t.clone()
                }),
            }
        }
        out.sort_by(|a, b| b.seconds.total_cmp(&a.seconds).then_with(|| a.kernel.cmp(&b.kernel)));
        out
    }
}

/// Calls, seconds, FLOPs and bytes per (op, kernel, detail) while profiling.
type ProfileMap = HashMap<(&'static str, String, String), (u64, f64, u64, u64)>;

/// The wgpu implementation of [`Backend`].
pub struct GpuBackend {
    ctx: Context,
    pool: Arc<Pool>,
    cache: PipelineCache,
    pending: Mutex<Pending>,
    /// Bound to unused binding slots.
    dummy: wgpu::Buffer,
    /// Cap on the bytes one binding spans ([`GpuBackend::with_binding_limit`]).
    binding_cap: u64,
}

fn lock_err<T>(_: T) -> Error {
    Error::Device("backend state poisoned by an earlier panic".into())
}

impl GpuBackend {
    /// Pick an adapter (see [`GpuOptions`], [`ADAPTER_ENV`]) and open a device.
    pub fn new(options: GpuOptions) -> Result<Self> {
        Ok(Self::with_context(Context::new(&options)?))
    }

    /// Use a device owned by the host application. Fails with [`Error::Device`] listing the
    /// limits the device lacks.
    pub fn from_device(device: wgpu::Device, queue: wgpu::Queue, adapter_info: wgpu::AdapterInfo) -> Result<Self> {
        Ok(Self::with_context(Context::from_device(device, queue, adapter_info)?))
    }

    /// Limits the kernels need; request at least these when creating a device for
    /// [`GpuBackend::from_device`].
    pub fn required_limits() -> wgpu::Limits {
        context::required_limits()
    }

    fn with_context(ctx: Context) -> Self {
        let dummy = ctx.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("dummy"),
            size: 256,
            usage: TENSOR_USAGE | wgpu::BufferUsages::UNIFORM,
            mapped_at_creation: false,
        });
        Self {
            ctx,
            pool: Arc::new(Pool::default()),
            cache: PipelineCache::default(),
            pending: Mutex::default(),
            dummy,
            binding_cap: u64::MAX,
        }
    }

    /// Bind at most `bytes` of a buffer per kernel binding (rounded down to the device's
    /// storage offset alignment), below the device's own storage-buffer binding limit: ops then
    /// split their dispatches as on a device with that limit. For tests of the split paths.
    pub fn with_binding_limit(mut self, bytes: u64) -> Self {
        self.binding_cap = bytes;
        self
    }

    /// Start timing every dispatch: from now on each one is submitted alone and waited for, and
    /// its wall time is added to its kernel's total. That serializes the GPU (no overlap between
    /// dispatches), so a profiled run is slower than a plain one; the split is what it is for.
    /// A driver that compiles a pipeline at its first dispatch puts that time in it too: warm
    /// the work up once before profiling it.
    pub fn start_profile(&self) -> Result<()> {
        self.sync()?;
        self.pending.lock().map_err(lock_err)?.profile = Some(HashMap::new());
        Ok(())
    }

    /// Stop profiling and return the per-kernel times, longest first (empty if
    /// [`GpuBackend::start_profile`] was not called).
    pub fn take_profile(&self) -> Result<Vec<KernelTime>> {
        let map = self
            .pending
            .lock()
            .map_err(lock_err)?
            .profile
            .take()
            .unwrap_or_default();
        let mut v: Vec<KernelTime> = map
            .into_iter()
            .map(|((op, kernel, detail), (calls, seconds, flops, bytes))| KernelTime {
                op,
                kernel,
                detail,
                calls,
                seconds,
                flops,
                bytes,
            })
            .collect();
        v.sort_by(|a, b| {
            b.seconds
                .total_cmp(&a.seconds)
                .then_with(|| a.kernel.cmp(&b.kernel))
                .then_with(|| a.detail.cmp(&b.detail))
        });
        Ok(v)
    }

    /// Everything dispatched since this backend was made (subtract an earlier value with
    /// [`Work::since`] for one stage).
    pub fn work(&self) -> Result<Work> {
        Ok(self.pending.lock().map_err(lock_err)?.work)
    }

    pub fn device(&self) -> &wgpu::Device {
        &self.ctx.device
    }
    pub fn queue(&self) -> &wgpu::Queue {
        &self.ctx.queue
    }
    pub fn adapter_info(&self) -> &wgpu::AdapterInfo {
        &self.ctx.info
    }
    pub fn limits(&self) -> &wgpu::Limits {
        &self.ctx.limits
    }
    /// Optional features enabled on the device.
    pub fn features(&self) -> GpuFeatures {
        self.ctx.features
    }
    /// The kernel family the ops take on this device ([`KernelFamily::Cpu`] or [`KernelFamily::Gpu`]).
    pub fn kernel_family(&self) -> KernelFamily {
        self.ctx.family
    }

    /// Where this backend merges LoRA pairs handed over from the host
    /// ([`Backend::lora_merge_host`]): [`MergePlace::Host`] or [`MergePlace::Device`].
    pub fn merge_place(&self) -> MergePlace {
        self.ctx.merge
    }

    /// The GPU family's operand precision on this device ([`Precision::F32`] or [`Precision::F16`]).
    pub fn precision(&self) -> Precision {
        self.ctx.precision
    }
    /// Largest tensor buffer in bytes (the device's `max_buffer_size`). Tensors may exceed the
    /// storage-buffer binding limit ([`GpuBackend::binding_window`]): ops bind windows of them.
    pub fn max_tensor_bytes(&self) -> u64 {
        self.ctx.limits.max_buffer_size
    }
    /// Alignment of a binding window's offset (`min_storage_buffer_offset_alignment`, at least 16).
    pub(crate) fn window_align(&self) -> u64 {
        u64::from(self.ctx.limits.min_storage_buffer_offset_alignment).max(16)
    }
    /// The most bytes one kernel binding spans: the device's storage-buffer binding limit (and
    /// the cap of [`GpuBackend::with_binding_limit`]), rounded down to the storage offset alignment.
    /// Operands larger than this are bound in windows by ops that split their dispatch; weights
    /// must fit one.
    pub fn binding_window(&self) -> u64 {
        let a = self.window_align();
        let l = self
            .ctx
            .limits
            .max_storage_buffer_binding_size
            .min(self.ctx.limits.max_buffer_size)
            .min(self.binding_cap);
        (l / a * a).max(a)
    }
    /// Reset the peak reported by [`Backend::memory`] to the current usage.
    pub fn reset_peak_memory(&self) {
        self.pool.reset_peak();
    }
    /// Release the pool's free buffers to the driver.
    pub fn trim_pool(&self) {
        self.pool.trim();
    }
    /// Bytes the device holds for tensors (live plus kept in the pool for reuse) and their
    /// peak since creation or [`GpuBackend::reset_peak_memory`]: the real footprint, which
    /// [`Backend::memory`] (live tensors only) does not show.
    pub fn memory_held(&self) -> (u64, u64) {
        self.pool.held()
    }

    fn check_size(&self, op: &'static str, shape: &[usize], dtype: DType) -> Result<u64> {
        let numel = shape.iter().try_fold(1usize, |a, &d| a.checked_mul(d));
        let bytes = numel
            .and_then(|n| n.checked_mul(dtype.size()))
            .map(|b| (b as u64).div_ceil(4) * 4);
        let limit = self.max_tensor_bytes();
        match bytes {
            Some(b) if b <= limit => Ok(b),
            _ => Err(Error::TooLarge {
                op,
                shape: shape.to_vec(),
                bytes: bytes.unwrap_or(u64::MAX),
                limit,
                what: "the device's largest buffer",
            }),
        }
    }

    fn class_for(&self, bytes: u64) -> u64 {
        let c = size_class(bytes);
        if c <= self.max_tensor_bytes() {
            c
        } else {
            bytes.max(16).div_ceil(16) * 16
        }
    }

    /// New uninitialized tensor (from the pool when possible).
    pub(crate) fn alloc(&self, op: &'static str, shape: &[usize], dtype: DType) -> Result<GpuTensor> {
        let bytes = self.check_size(op, shape, dtype)?;
        let class = self.class_for(bytes);
        let buffer = match self.pool.take(class) {
            Some(b) => b,
            None => {
                self.pool.make_room(class);
                let b = self.ctx.device.create_buffer(&wgpu::BufferDescriptor {
                    label: Some(op),
                    size: class,
                    usage: TENSOR_USAGE,
                    mapped_at_creation: false,
                });
                self.ctx.take_error()?;
                self.pool.add_live(class);
                b
            }
        };
        Ok(GpuTensor {
            buffer: Arc::new(PooledBuffer::new(buffer, class, self.pool.clone())),
            shape: shape.to_vec(),
            dtype,
            conv3x3_blocked: false,
        })
    }

    fn upload_bytes(&self, op: &'static str, shape: &[usize], dtype: DType, bytes: &[u8]) -> Result<GpuTensor> {
        crate::backend::check_storable(op, dtype)?;
        let len = self.check_size(op, shape, dtype)?;
        let want = shape.iter().product::<usize>() * dtype.size();
        if bytes.len() != want {
            return Err(Error::Invalid {
                op,
                detail: format!(
                    "{} bytes given for shape {shape:?} of {dtype:?} ({want} bytes expected)",
                    bytes.len()
                ),
            });
        }
        let class = self.class_for(len);
        if let Some(buf) = self.pool.take(class) {
            // A recycled buffer may still be read by recorded work: copy in order, through the encoder.
            let t = GpuTensor {
                buffer: Arc::new(PooledBuffer::new(buf, class, self.pool.clone())),
                shape: shape.to_vec(),
                dtype,
                conv3x3_blocked: false,
            };
            if len > 0 {
                let mut padded = bytes.to_vec();
                padded.resize(len as usize, 0);
                let staging = self.ctx.device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
                    label: Some("upload staging"),
                    contents: &padded,
                    usage: wgpu::BufferUsages::COPY_SRC,
                });
                let mut p = self.pending.lock().map_err(lock_err)?;
                let enc = Self::encoder(&self.ctx.device, &mut p);
                enc.copy_buffer_to_buffer(&staging, 0, t.raw(), 0, len);
                p.uniforms.push(staging);
            }
            self.ctx.take_error()?;
            return Ok(t);
        }
        self.pool.make_room(class);
        let buf = self.ctx.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some(op),
            size: class,
            usage: TENSOR_USAGE,
            mapped_at_creation: true,
        });
        {
            let mut view = buf
                .slice(..)
                .get_mapped_range_mut()
                .map_err(|e| Error::Device(format!("{op}: map: {e}")))?;
            view.slice(..bytes.len()).copy_from_slice(bytes);
        }
        buf.unmap();
        self.ctx.take_error()?;
        self.pool.add_live(class);
        Ok(GpuTensor {
            buffer: Arc::new(PooledBuffer::new(buf, class, self.pool.clone())),
            shape: shape.to_vec(),
            dtype,
            conv3x3_blocked: false,
        })
    }

    fn encoder<'a>(device: &wgpu::Device, p: &'a mut Pending) -> &'a mut wgpu::CommandEncoder {
        p.encoder.get_or_insert_with(|| {
            device.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some("tc3r") })
        })
    }

    /// Kernel from the pipeline cache.
    pub(crate) fn kernel(
        &self,
        shader: Shader,
        entry: &'static str,
        binds: &[Bind],
        constants: &[(&'static str, f64)],
    ) -> Result<Arc<Kernel>> {
        self.cache.get(&self.ctx, shader, entry, binds, constants)
    }

    /// Record one dispatch. `buffers` fill the kernel's storage bindings in order (`None` binds
    /// a dummy); `uniform` (if the kernel has a uniform binding) is copied into a fresh uniform
    /// buffer kept alive until submission.
    pub(crate) fn dispatch(
        &self,
        op: &'static str,
        kernel: &Kernel,
        buffers: &[Option<&GpuTensor>],
        uniform: &impl ops::Params,
        groups: [u32; 3],
    ) -> Result<()> {
        let wins: Vec<Option<Win>> = buffers.iter().map(|b| b.map(Win::whole)).collect();
        self.dispatch_win(op, kernel, &wins, uniform, groups)
    }

    /// [`GpuBackend::dispatch`] binding windows of the buffers: a whole tensor binds the whole
    /// buffer when it fits [`GpuBackend::binding_window`] (its elements when only they fit; an
    /// [`Error::TooLarge`] naming the op and shape when not even they do), a window its range.
    pub(crate) fn dispatch_win(
        &self,
        op: &'static str,
        kernel: &Kernel,
        buffers: &[Option<Win>],
        uniform: &impl ops::Params,
        groups: [u32; 3],
    ) -> Result<()> {
        self.dispatch_flops(op, kernel, buffers, uniform, groups, 0)
    }

    /// [`GpuBackend::dispatch_win`] of a kernel that does `flops` of matrix-product work
    /// (counted in [`Work`]; the GEMM, convolution and attention kernels).
    pub(crate) fn dispatch_flops(
        &self,
        op: &'static str,
        kernel: &Kernel,
        buffers: &[Option<Win>],
        uniform: &impl ops::Params,
        groups: [u32; 3],
        flops: u64,
    ) -> Result<()> {
        let maxg = self.ctx.limits.max_compute_workgroups_per_dimension;
        if groups.iter().any(|&g| g > maxg) {
            return Err(Error::Invalid {
                op,
                detail: format!("dispatch of {groups:?} workgroups exceeds the device limit {maxg}"),
            });
        }
        if groups.contains(&0) {
            return Ok(());
        }
        if op != "conv2d" {
            if let Some(t) = buffers.iter().flatten().map(|w| w.t).find(|t| t.conv3x3_blocked) {
                return Err(Error::Invalid {
                    op,
                    detail: format!(
                        "weight {:?} is in the blocked conv layout; only conv2d reads it",
                        t.shape
                    ),
                });
            }
        }
        let mut ubuf = None;
        if kernel.binds.contains(&Bind::Uniform) {
            let bytes = bytemuck::bytes_of(uniform);
            let mut data = bytes.to_vec();
            data.resize(bytes.len().max(16).div_ceil(16) * 16, 0);
            ubuf = Some(self.ctx.device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
                label: Some(op),
                contents: &data,
                usage: wgpu::BufferUsages::UNIFORM,
            }));
        }
        // Bytes bound: each distinct buffer window once (a kernel may bind one twice).
        let mut seen: Vec<(*const wgpu::Buffer, u64)> = Vec::with_capacity(buffers.len());
        let mut bytes = 0u64;
        for w in buffers.iter().flatten() {
            let key = (w.t.raw() as *const wgpu::Buffer, w.offset);
            if !seen.contains(&key) {
                seen.push(key);
                bytes += if w.offset == u64::MAX { w.t.byte_len() } else { w.size };
            }
        }
        let window = self.binding_window();
        let mut bound = Vec::with_capacity(buffers.len());
        for w in buffers {
            bound.push(match w {
                None => None,
                Some(w) => Some(w.binding(op, window, self.window_align())?),
            });
        }
        let mut storage = bound.iter();
        let mut entries = Vec::with_capacity(kernel.binds.len());
        for (i, b) in kernel.binds.iter().enumerate() {
            let res = match b {
                Bind::Uniform => match &ubuf {
                    Some(u) => u.as_entire_binding(),
                    None => self.dummy.as_entire_binding(),
                },
                Bind::Ro | Bind::Rw => match storage.next().and_then(|b| b.clone()) {
                    Some(b) => b,
                    None => self.dummy.as_entire_binding(),
                },
            };
            entries.push(wgpu::BindGroupEntry {
                binding: i as u32,
                resource: res,
            });
        }
        let bind_group = self.ctx.device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some(op),
            layout: &kernel.layout,
            entries: &entries,
        });
        let (submit, profiling) = {
            let mut p = self.pending.lock().map_err(lock_err)?;
            let enc = Self::encoder(&self.ctx.device, &mut p);
            {
                let mut pass = enc.begin_compute_pass(&wgpu::ComputePassDescriptor {
                    label: Some(op),
                    timestamp_writes: None,
                });
                pass.set_pipeline(&kernel.pipeline);
                pass.set_bind_group(0, &bind_group, &[]);
                pass.dispatch_workgroups(groups[0], groups[1], groups[2]);
            }
            if let Some(u) = ubuf {
                p.uniforms.push(u);
            }
            p.dispatches += 1;
            p.work.add(flops, bytes);
            (p.dispatches >= MAX_PENDING_DISPATCHES, p.profile.is_some())
        };
        self.ctx.take_error().map_err(|e| match e {
            Error::Device(m) => Error::Device(format!("{op}: {m}")),
            e => e,
        })?;
        if profiling {
            let t0 = Instant::now();
            self.sync()?;
            let dt = t0.elapsed().as_secs_f64();
            let detail = match (kernel.constants.is_empty(), uniform.describe()) {
                (true, d) => d,
                (false, d) if d.is_empty() => kernel.constants.clone(),
                (false, d) => format!("{} | {d}", kernel.constants),
            };
            if let Some(map) = self.pending.lock().map_err(lock_err)?.profile.as_mut() {
                let e = map.entry((op, kernel.name.clone(), detail)).or_insert((0, 0.0, 0, 0));
                e.0 += 1;
                e.1 += dt;
                e.2 = e.2.saturating_add(flops);
                e.3 = e.3.saturating_add(bytes);
            }
        } else if submit {
            self.flush()?;
        }
        Ok(())
    }

    fn submit(&self) -> Result<Option<wgpu::SubmissionIndex>> {
        let (enc, uniforms) = {
            let mut p = self.pending.lock().map_err(lock_err)?;
            p.dispatches = 0;
            (p.encoder.take(), std::mem::take(&mut p.uniforms))
        };
        let idx = enc.map(|e| self.ctx.queue.submit([e.finish()]));
        drop(uniforms);
        self.ctx.take_error()?;
        Ok(idx)
    }

    fn wait(&self) -> Result<()> {
        self.ctx
            .device
            .poll(wgpu::PollType::wait_indefinitely())
            .map(|_| ())
            .map_err(|e| Error::Device(format!("poll: {e}")))?;
        self.ctx.take_error()
    }

    /// Submit and wait for all recorded work.
    pub fn sync(&self) -> Result<()> {
        self.submit()?;
        self.wait()
    }

    fn download_bytes(&self, t: &GpuTensor) -> Result<Vec<u8>> {
        let len = t.byte_len();
        if len == 0 {
            return Ok(Vec::new());
        }
        let staging = self.ctx.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("download staging"),
            size: len,
            usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        {
            let mut p = self.pending.lock().map_err(lock_err)?;
            let enc = Self::encoder(&self.ctx.device, &mut p);
            enc.copy_buffer_to_buffer(t.raw(), 0, &staging, 0, len);
        }
        self.submit()?;
        let (tx, rx) = std::sync::mpsc::channel();
        staging.slice(..).map_async(wgpu::MapMode::Read, move |r| {
            let _ = tx.send(r);
        });
        self.wait()?;
        match rx.recv() {
            Ok(Ok(())) => {}
            Ok(Err(e)) => return Err(Error::Device(format!("download: map failed: {e}"))),
            Err(_) => return Err(Error::Device("download: map callback never ran".into())),
        }
        let out = {
            let view = staging
                .slice(..)
                .get_mapped_range()
                .map_err(|e| Error::Device(format!("download: {e}")))?;
            view.to_vec()
        };
        staging.unmap();
        Ok(out)
    }
}

impl Backend for GpuBackend {
    type Tensor = GpuTensor;

    fn name(&self) -> String {
        format!("wgpu {} ({:?})", self.ctx.info.name, self.ctx.info.backend)
    }

    /// The adapter, its driver and the kernel family and precision: the two families order
    /// their sums differently (a merged weight can round to the neighbouring value), and a
    /// driver update can change the generated code.
    fn identity(&self) -> String {
        let info = &self.ctx.info;
        format!(
            "{}, driver {} {}, {:?} kernels, {:?} precision, {:?} merges",
            self.name(),
            info.driver,
            info.driver_info,
            self.ctx.family,
            self.ctx.precision,
            self.ctx.merge
        )
    }

    /// The pool's size class of the 4-byte-aligned buffer ([`size_class`]).
    fn tensor_bytes(numel: usize, dtype: DType) -> u64 {
        size_class(((numel * dtype.size()) as u64).div_ceil(4) * 4)
    }

    /// A 3x3 stride-1 weight is blocked, its output channels padded ([`conv2d_weight_numel`]).
    fn conv2d_weight_numel(shape: &[usize], stride: usize) -> usize {
        conv2d_weight_numel(shape, stride)
    }

    fn attention_scratch_elems(q: &[usize], k: &[usize], v: &[usize], kv: [DType; 2], window: u64) -> usize {
        attention_scratch_elems(q, k, v, kv, window)
    }

    fn channel_rms_norm_scratch_elems(x: &[usize], window: u64) -> usize {
        channel_rms_norm_scratch_elems(x, window)
    }

    fn upload(&self, shape: &[usize], data: &[f32]) -> Result<GpuTensor> {
        self.upload_bytes("upload", shape, DType::F32, bytemuck::cast_slice(data))
    }

    fn upload_raw(&self, shape: &[usize], dtype: DType, bytes: &[u8]) -> Result<GpuTensor> {
        self.upload_bytes("upload_raw", shape, dtype, bytes)
    }

    fn upload_conv2d_weight(&self, shape: &[usize], dtype: DType, bytes: &[u8], stride: usize) -> Result<GpuTensor> {
        ops::conv2d::upload_weight(self, shape, dtype, bytes, stride)
    }

    fn download_raw(&self, t: &GpuTensor) -> Result<Vec<u8>> {
        if t.conv3x3_blocked {
            return Err(Error::Invalid {
                op: "download_raw",
                detail: format!("tensor {:?} is stored in the blocked conv2d layout", t.shape),
            });
        }
        let mut bytes = self.download_bytes(t)?;
        bytes.truncate(t.numel() * t.dtype.size());
        Ok(bytes)
    }

    fn download(&self, t: &GpuTensor) -> Result<Vec<f32>> {
        let bytes = self.download_bytes(t)?;
        let stored = crate::backend::widen("download", t.dtype, &bytes[..t.stored_numel() * t.dtype.size()])?;
        if t.conv3x3_blocked {
            return Ok(ops::conv2d::unblock_weight(&t.shape, &stored));
        }
        Ok(stored)
    }

    fn flush(&self) -> Result<()> {
        self.submit()?;
        // Let the driver retire finished work without blocking.
        let _ = self.ctx.device.poll(wgpu::PollType::Poll);
        self.ctx.take_error()
    }

    fn sync(&self) -> Result<()> {
        GpuBackend::sync(self)
    }

    fn memory(&self) -> (u64, u64) {
        self.pool.memory()
    }

    fn max_binding_bytes(&self) -> u64 {
        self.binding_window()
    }

    fn release_cached(&self) {
        self.pool.trim();
    }

    fn linear_as(
        &self,
        x: &GpuTensor,
        w: &GpuTensor,
        b: Option<&GpuTensor>,
        act: Act,
        out: DType,
    ) -> Result<GpuTensor> {
        ops::gemm::linear(self, x, w, b, act, out)
    }

    fn lora_merge(&self, w: &GpuTensor, bm: &GpuTensor, am: &GpuTensor, scale: f32) -> Result<GpuTensor> {
        ops::gemm::lora_merge(self, w, bm, am, scale)
    }

    fn lora_merge_host(&self, w: Stored<'_>, bm: Stored<'_>, am: Stored<'_>, scale: f32) -> Result<GpuTensor> {
        if self.ctx.merge != MergePlace::Host {
            let w = self.upload_raw(w.shape, w.dtype, w.bytes)?;
            let bm = self.upload_raw(bm.shape, bm.dtype, bm.bytes)?;
            let am = self.upload_raw(am.shape, am.dtype, am.bytes)?;
            return ops::gemm::lora_merge(self, &w, &bm, &am, scale);
        }
        let (shape, dtype) = (w.shape, w.dtype);
        let flops = 2 * bm
            .shape
            .iter()
            .chain(am.shape.last())
            .map(|&d| d as u64)
            .product::<u64>();
        let bytes = (w.bytes.len() + bm.bytes.len() + am.bytes.len()) as u64;
        let merged = ops::gemm::lora_merge_on_host(w, bm, am, scale)?;
        {
            // Counted as work done for the device, though no dispatch ran it (the lock is
            // released before the upload, which takes it too).
            let mut p = self.pending.lock().map_err(lock_err)?;
            p.work.flops = p.work.flops.saturating_add(flops);
            p.work.bytes = p.work.bytes.saturating_add(bytes + merged.len() as u64);
        }
        self.upload_raw(shape, dtype, &merged)
    }

    fn layer_norm_as(
        &self,
        x: &GpuTensor,
        weight: Option<&GpuTensor>,
        bias: Option<&GpuTensor>,
        eps: f32,
        out: DType,
    ) -> Result<GpuTensor> {
        ops::norm::layer_norm(self, x, weight, bias, eps, out)
    }

    fn rms_norm(&self, x: &GpuTensor, weight: &GpuTensor, eps: f32) -> Result<GpuTensor> {
        ops::norm::rms_norm(self, x, weight, eps)
    }

    fn layer_norm_modulate_as(
        &self,
        x: &GpuTensor,
        shift: &GpuTensor,
        scale: &GpuTensor,
        eps: f32,
        out: DType,
    ) -> Result<GpuTensor> {
        ops::norm::layer_norm_modulate(self, x, shift, scale, eps, out)
    }

    fn modulate(&self, x: &GpuTensor, shift: &GpuTensor, scale: &GpuTensor) -> Result<GpuTensor> {
        ops::elementwise::modulate(self, x, shift, scale)
    }

    fn gated_residual(&self, x: &GpuTensor, gate: &GpuTensor, y: &GpuTensor) -> Result<GpuTensor> {
        ops::elementwise::gated_residual(self, x, gate, y)
    }

    fn unary(&self, x: &GpuTensor, op: Unary) -> Result<GpuTensor> {
        ops::elementwise::unary(self, x, op)
    }

    fn binary(&self, a: &GpuTensor, b: &GpuTensor, op: Binary) -> Result<GpuTensor> {
        ops::elementwise::binary(self, a, b, op)
    }

    fn channel_mean(&self, x: &GpuTensor) -> Result<GpuTensor> {
        ops::channel::channel_mean(self, x)
    }

    fn rope3d(&self, x: &GpuTensor, pos: &GpuTensor, theta: f32) -> Result<GpuTensor> {
        ops::rope::rope3d(self, x, pos, theta)
    }

    fn rope2d(&self, x: &GpuTensor, pos: &GpuTensor, theta: f32) -> Result<GpuTensor> {
        ops::rope::rope2d(self, x, pos, theta)
    }

    fn attention_as(&self, q: &GpuTensor, k: &GpuTensor, v: &GpuTensor, scale: f32, out: DType) -> Result<GpuTensor> {
        ops::attention::attention(self, q, k, v, scale, out)
    }

    fn patchify(&self, x: &GpuTensor, frames: usize, h: usize, w: usize) -> Result<GpuTensor> {
        ops::patch::patchify(self, x, frames, h, w)
    }

    fn unpatchify(&self, x: &GpuTensor, frames: usize, hp: usize, wp: usize) -> Result<GpuTensor> {
        ops::patch::unpatchify(self, x, frames, hp, wp)
    }

    fn conv2d(
        &self,
        x: &GpuTensor,
        w: &GpuTensor,
        b: Option<&GpuTensor>,
        stride: usize,
        pad: [usize; 4],
    ) -> Result<GpuTensor> {
        ops::conv2d::conv2d(self, x, w, b, stride, pad)
    }

    fn channel_rms_norm(&self, x: &GpuTensor, gamma: &GpuTensor, silu: bool) -> Result<GpuTensor> {
        ops::channel::channel_rms_norm(self, x, gamma, silu)
    }

    fn upsample_nearest2(&self, x: &GpuTensor) -> Result<GpuTensor> {
        ops::upsample::upsample_nearest2(self, x)
    }

    fn resize_bilinear(&self, x: &GpuTensor, h: usize, w: usize) -> Result<GpuTensor> {
        ops::resize::resize_bilinear(self, x, h, w)
    }

    fn permute(&self, x: &GpuTensor, perm: &[usize]) -> Result<GpuTensor> {
        ops::copy::permute(self, x, perm)
    }

    fn slice(&self, x: &GpuTensor, axis: usize, start: usize, end: usize) -> Result<GpuTensor> {
        ops::copy::slice(self, x, axis, start, end)
    }

    fn concat(&self, parts: &[&GpuTensor], axis: usize) -> Result<GpuTensor> {
        ops::copy::concat(self, parts, axis)
    }

    fn timestep_embedding(&self, t: f32, dim: usize) -> Result<GpuTensor> {
        ops::embedding::timestep_embedding(self, t, dim)
    }
}

impl Drop for GpuBackend {
    fn drop(&mut self) {
        let _ = self.sync();
    }
}

#[cfg(test)]
mod work_tests {
    use super::*;

    fn zeros(be: &GpuBackend, shape: &[usize]) -> GpuTensor {
        be.upload(shape, &vec![0.25; shape.iter().product()]).unwrap()
    }

    /// The counted FLOPs are the matrix products' from the shapes, whatever the kernel family
    /// or how a call is split into dispatches; elementwise ops add dispatches and bytes only;
    /// a host merge adds FLOPs and no dispatch.
    #[test]
    fn work_counts_the_dispatched_shapes() {
        for (kernels, cap) in [
            (KernelFamily::Cpu, None),
            (KernelFamily::Gpu, None),
            (KernelFamily::Cpu, Some(6144)),
        ] {
            let mut be = GpuBackend::new(GpuOptions {
                kernels,
                ..Default::default()
            })
            .expect("a wgpu adapter");
            if let Some(c) = cap {
                be = be.with_binding_limit(c);
            }
            let (x, w, b) = (zeros(&be, &[37, 45]), zeros(&be, &[29, 45]), zeros(&be, &[29]));
            let w0 = be.work().unwrap();
            let y = be.linear(&x, &w, Some(&b), Act::None).unwrap();
            let lin = be.work().unwrap().since(w0);
            assert_eq!(lin.flops, 2 * 37 * 29 * 45, "{kernels:?} {cap:?}");
            // split by rows under the small binding limit: several dispatches, the same FLOPs
            assert!(
                if cap.is_some() {
                    lin.dispatches > 1
                } else {
                    lin.dispatches >= 1
                },
                "{lin:?}"
            );
            assert!(lin.bytes >= ((37 + 29) * 45 + 29 + 37 * 29) as u64 * 4, "{lin:?}");

            let w1 = be.work().unwrap();
            drop(be.binary(&y, &y, Binary::Add).unwrap());
            let add = be.work().unwrap().since(w1);
            assert_eq!(add.flops, 0);
            assert!(add.dispatches >= 1 && add.bytes >= 2 * 37 * 29 * 4, "{add:?}");

            // conv2d 3x3, stride 1, pad 1: 2 * B * O * Ho * Wo * C * 9
            let (img, k) = (zeros(&be, &[2, 3, 10, 12]), zeros(&be, &[5, 3, 3, 3]));
            let w2 = be.work().unwrap();
            drop(be.conv2d(&img, &k, None, 1, [1, 1, 1, 1]).unwrap());
            assert_eq!(be.work().unwrap().since(w2).flops, 2 * 2 * 5 * 10 * 12 * 3 * 9);

            // attention: 2 * B * H * Nq * Nk * (d + dv)
            let (q, kk, v) = (
                zeros(&be, &[2, 7, 3, 8]),
                zeros(&be, &[2, 11, 3, 8]),
                zeros(&be, &[2, 11, 3, 8]),
            );
            let w3 = be.work().unwrap();
            drop(be.attention(&q, &kk, &v, 0.5).unwrap());
            assert_eq!(be.work().unwrap().since(w3).flops, 2 * 2 * 3 * 7 * 11 * 16);
        }
        let be = GpuBackend::new(GpuOptions {
            merge: MergePlace::Host,
            ..Default::default()
        })
        .expect("a wgpu adapter");
        let f = tc3r_dtype::from_f32(DType::F32, &[0.5; 6 * 4]).unwrap();
        let st = |shape: &'static [usize], n: usize| Stored {
            shape,
            dtype: DType::F32,
            bytes: &f[..n * 4],
        };
        // twice: the second result lands in the first's recycled buffer, whose upload goes
        // through the pending encoder (the counter's lock must be released by then)
        for _ in 0..2 {
            let w0 = be.work().unwrap();
            let merged = be.lora_merge_host(st(&[3, 4], 12), st(&[3, 2], 6), st(&[2, 4], 8), 1.0);
            drop(merged.unwrap());
            let m = be.work().unwrap().since(w0);
            assert_eq!((m.flops, m.dispatches), (2 * 3 * 2 * 4, 0), "{m:?}");
        }
    }
}
