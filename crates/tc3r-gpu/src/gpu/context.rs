//! Adapter selection and device creation.

use std::sync::{Arc, Mutex};

use crate::{Error, Result};

/// Environment variable naming the adapter to use (case-insensitive substring of its name).
pub const ADAPTER_ENV: &str = "TRACKCRAFT3R_ADAPTER";

/// Options of [`super::GpuBackend::new`].
#[derive(Clone, Debug, Default)]
pub struct GpuOptions {
    /// Pick the adapter whose name contains this (case-insensitive). Overrides
    /// [`ADAPTER_ENV`]; `None` reads the environment variable, then picks the best adapter.
    pub adapter: Option<String>,
    /// Pick the adapter at this position of [`enumerate_adapters`] (e.g. the one a cluster
    /// scheduler assigned, see `trackcraft3r::adapters`). Overrides `adapter` and
    /// [`ADAPTER_ENV`].
    pub adapter_index: Option<usize>,
    /// Do not request optional features (f16, subgroups, timestamps) even when present.
    pub no_optional_features: bool,
    /// Which kernel family the ops take ([`KernelFamily::Auto`]: [`KERNELS_ENV`], else by the
    /// adapter's device type).
    pub kernels: KernelFamily,
}

/// Environment variable that forces a kernel family: `cpu` or `gpu` (see [`KernelFamily`]).
pub const KERNELS_ENV: &str = "TRACKCRAFT3R_KERNELS";

/// The kernels' shape, chosen per device class.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
pub enum KernelFamily {
    /// [`KERNELS_ENV`] when set, else [`KernelFamily::Cpu`] on a CPU device (lavapipe,
    /// llvmpipe, SwiftShader) and [`KernelFamily::Gpu`] on any other.
    #[default]
    Auto,
    /// Shaped for CPU Vulkan: register tiles read straight from storage, no workgroup memory
    /// and no barriers (the CPU caches do the tiling).
    Cpu,
    /// Shaped for GPUs: the GEMM tiled through workgroup memory (64 x 64 outputs per
    /// workgroup of 256, coalesced cooperative loads). The other ops run their CPU-family
    /// kernels on both.
    Gpu,
}

impl KernelFamily {
    /// The family a device of `device_type` runs: the option when it names one, else
    /// [`KERNELS_ENV`], else by device type.
    pub fn resolve(self, device_type: wgpu::DeviceType) -> Result<KernelFamily> {
        match self {
            KernelFamily::Auto => {}
            f => return Ok(f),
        }
        match std::env::var(KERNELS_ENV) {
            Ok(v) if !v.trim().is_empty() => match v.trim().to_ascii_lowercase().as_str() {
                "cpu" => return Ok(KernelFamily::Cpu),
                "gpu" => return Ok(KernelFamily::Gpu),
                "auto" => {}
                other => {
                    return Err(Error::Device(format!(
                        "{KERNELS_ENV}={other:?}: use \"cpu\", \"gpu\" or \"auto\""
                    )))
                }
            },
            _ => {}
        }
        Ok(match device_type {
            wgpu::DeviceType::Cpu => KernelFamily::Cpu,
            _ => KernelFamily::Gpu,
        })
    }
}

/// Optional features that were enabled on the device.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct GpuFeatures {
    pub shader_f16: bool,
    pub subgroup: bool,
    pub timestamp_query: bool,
    /// The subgroup size when subgroups are enabled and the adapter has a single one
    /// (its minimum and maximum agree, as on lavapipe's 8 or NVIDIA's 32); kernels with a
    /// subgroup path use it only then and take their portable path otherwise.
    pub subgroup_size: Option<u32>,
}

/// The device, its queue and what it can do.
pub struct Context {
    pub device: wgpu::Device,
    pub queue: wgpu::Queue,
    pub info: wgpu::AdapterInfo,
    pub limits: wgpu::Limits,
    pub features: GpuFeatures,
    /// The kernel family the ops take (resolved: never [`KernelFamily::Auto`]).
    pub family: KernelFamily,
    /// First uncaptured wgpu error (validation, out of memory, device loss) since last checked.
    pub errors: Arc<Mutex<Option<String>>>,
}

/// Limits the kernels need beyond the WebGPU defaults' minimums.
pub(crate) fn required_limits() -> wgpu::Limits {
    wgpu::Limits {
        max_storage_buffers_per_shader_stage: 6,
        max_compute_workgroup_storage_size: 16384,
        max_compute_invocations_per_workgroup: 256,
        max_compute_workgroup_size_x: 256,
        max_compute_workgroup_size_y: 16,
        ..wgpu::Limits::downlevel_defaults()
    }
}

fn missing_limits(have: &wgpu::Limits) -> Vec<String> {
    let need = required_limits();
    let mut out = Vec::new();
    let mut chk = |name: &str, h: u64, n: u64| {
        if h < n {
            out.push(format!("{name} {h} < {n}"));
        }
    };
    chk(
        "max_storage_buffers_per_shader_stage",
        have.max_storage_buffers_per_shader_stage.into(),
        need.max_storage_buffers_per_shader_stage.into(),
    );
    chk(
        "max_compute_workgroup_storage_size",
        have.max_compute_workgroup_storage_size.into(),
        need.max_compute_workgroup_storage_size.into(),
    );
    chk(
        "max_compute_invocations_per_workgroup",
        have.max_compute_invocations_per_workgroup.into(),
        need.max_compute_invocations_per_workgroup.into(),
    );
    chk(
        "max_compute_workgroup_size_x",
        have.max_compute_workgroup_size_x.into(),
        need.max_compute_workgroup_size_x.into(),
    );
    chk(
        "max_compute_workgroup_size_y",
        have.max_compute_workgroup_size_y.into(),
        need.max_compute_workgroup_size_y.into(),
    );
    chk(
        "max_compute_workgroups_per_dimension",
        have.max_compute_workgroups_per_dimension.into(),
        65535,
    );
    chk(
        "max_uniform_buffer_binding_size",
        have.max_uniform_buffer_binding_size,
        256,
    );
    out
}

fn describe(info: &wgpu::AdapterInfo) -> String {
    format!(
        "{} ({:?}, {:?}, {})",
        info.name, info.backend, info.device_type, info.driver
    )
}

fn rank(info: &wgpu::AdapterInfo) -> u32 {
    let ty = match info.device_type {
        wgpu::DeviceType::DiscreteGpu => 0,
        wgpu::DeviceType::IntegratedGpu => 1,
        wgpu::DeviceType::VirtualGpu => 2,
        wgpu::DeviceType::Other => 3,
        wgpu::DeviceType::Cpu => 4,
    };
    let be = if info.backend == wgpu::Backend::Vulkan { 0 } else { 1 };
    ty * 2 + be
}

fn instance_adapters() -> Vec<wgpu::Adapter> {
    let instance = wgpu::Instance::new(wgpu::InstanceDescriptor {
        backends: wgpu::Backends::VULKAN | wgpu::Backends::METAL | wgpu::Backends::DX12,
        ..wgpu::InstanceDescriptor::new_without_display_handle()
    });
    pollster::block_on(instance.enumerate_adapters(wgpu::Backends::all()))
}

/// Every adapter the backends offer, in the order [`GpuOptions::adapter_index`] counts them
/// (the drivers' enumeration order, which is stable on one machine).
pub fn enumerate_adapters() -> Vec<wgpu::AdapterInfo> {
    instance_adapters().iter().map(|a| a.get_info()).collect()
}

impl Context {
    /// Select an adapter and open a device on it.
    pub fn new(opts: &GpuOptions) -> Result<Self> {
        let filter = opts
            .adapter
            .clone()
            .or_else(|| std::env::var(ADAPTER_ENV).ok().filter(|s| !s.trim().is_empty()))
            .map(|s| s.to_lowercase());
        let adapters = instance_adapters();
        let found: Vec<String> = adapters.iter().map(|a| describe(&a.get_info())).collect();
        if let Some(i) = opts.adapter_index {
            if i >= adapters.len() {
                return Err(Error::NoAdapter {
                    detail: format!(
                        " at index {i} ({} present: {})",
                        adapters.len(),
                        if found.is_empty() {
                            "none".to_string()
                        } else {
                            found.join("; ")
                        }
                    ),
                });
            }
        }
        let mut candidates: Vec<&wgpu::Adapter> = adapters
            .iter()
            .enumerate()
            .filter(|(i, _)| opts.adapter_index.is_none_or(|want| want == *i))
            .map(|(_, a)| a)
            .filter(|a| {
                if opts.adapter_index.is_some() {
                    return true;
                }
                let info = a.get_info();
                match &filter {
                    Some(f) => info.name.to_lowercase().contains(f.as_str()),
                    None => true,
                }
            })
            .filter(|a| {
                a.get_downlevel_capabilities()
                    .flags
                    .contains(wgpu::DownlevelFlags::COMPUTE_SHADERS)
            })
            .collect();
        candidates.sort_by_key(|a| rank(&a.get_info()));
        let Some(adapter) = candidates.first() else {
            let what = match &filter {
                Some(f) => format!(" matching {f:?}"),
                None => String::new(),
            };
            let list = if found.is_empty() {
                "none".to_string()
            } else {
                found.join("; ")
            };
            return Err(Error::NoAdapter {
                detail: format!("{what}; adapters present: {list}"),
            });
        };
        let info = adapter.get_info();
        let have = adapter.limits();
        let missing = missing_limits(&have);
        if !missing.is_empty() {
            return Err(Error::Device(format!(
                "adapter {} lacks required limits: {}",
                describe(&info),
                missing.join(", ")
            )));
        }
        let avail = adapter.features();
        let mut want = wgpu::Features::empty();
        if !opts.no_optional_features {
            for f in [
                wgpu::Features::SHADER_F16,
                wgpu::Features::SUBGROUP,
                wgpu::Features::TIMESTAMP_QUERY,
            ] {
                if avail.contains(f) {
                    want |= f;
                }
            }
        }
        let (device, queue) = pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
            label: Some("trackcraft3r"),
            required_features: want,
            required_limits: have.clone(),
            experimental_features: Default::default(),
            memory_hints: wgpu::MemoryHints::Performance,
            trace: wgpu::Trace::Off,
        }))
        .map_err(|e| Error::Device(format!("request_device on {}: {e}", describe(&info))))?;
        let family = opts.kernels.resolve(info.device_type)?;
        Ok(Self::wrap(device, queue, info, family))
    }

    /// Wrap a device created by the host application, checking what the kernels need.
    pub fn from_device(device: wgpu::Device, queue: wgpu::Queue, info: wgpu::AdapterInfo) -> Result<Self> {
        let missing = missing_limits(&device.limits());
        if !missing.is_empty() {
            return Err(Error::Device(format!(
                "device {} was created with too-low limits (request them in DeviceDescriptor::required_limits): {}",
                describe(&info),
                missing.join(", ")
            )));
        }
        let family = KernelFamily::Auto.resolve(info.device_type)?;
        Ok(Self::wrap(device, queue, info, family))
    }

    fn wrap(device: wgpu::Device, queue: wgpu::Queue, info: wgpu::AdapterInfo, family: KernelFamily) -> Self {
        let errors: Arc<Mutex<Option<String>>> = Arc::new(Mutex::new(None));
        let sink = errors.clone();
        device.on_uncaptured_error(Arc::new(move |e: wgpu::Error| {
            if let Ok(mut g) = sink.lock() {
                if g.is_none() {
                    *g = Some(e.to_string());
                }
            }
        }));
        let lost = errors.clone();
        device.set_device_lost_callback(move |reason, msg| {
            if let Ok(mut g) = lost.lock() {
                if g.is_none() {
                    *g = Some(format!("device lost ({reason:?}): {msg}"));
                }
            }
        });
        let f = device.features();
        let subgroup = f.contains(wgpu::Features::SUBGROUP);
        let fixed = info.subgroup_min_size == info.subgroup_max_size && info.subgroup_min_size > 0;
        let features = GpuFeatures {
            shader_f16: f.contains(wgpu::Features::SHADER_F16),
            subgroup,
            timestamp_query: f.contains(wgpu::Features::TIMESTAMP_QUERY),
            subgroup_size: (subgroup && fixed).then_some(info.subgroup_min_size),
        };
        let limits = device.limits();
        Self {
            device,
            queue,
            info,
            limits,
            features,
            family,
            errors,
        }
    }

    /// Return (and clear) the first wgpu error recorded since the last check.
    pub fn take_error(&self) -> Result<()> {
        let e = self
            .errors
            .lock()
            .map_err(|_| Error::Device("error slot poisoned".into()))?
            .take();
        match e {
            Some(msg) => Err(Error::Device(msg)),
            None => Ok(()),
        }
    }
}
