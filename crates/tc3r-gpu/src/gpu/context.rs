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
    /// The arithmetic of the GPU family's GEMM, convolution and attention
    /// ([`Precision::Auto`]: [`PRECISION_ENV`], else f16 where the GPU family runs on a GPU
    /// with `SHADER_F16`).
    pub precision: Precision,
    /// Create every shader with all of wgpu's runtime checks: bounds checks on the trusted ones
    /// too (the GPU family's tiled kernels, which are created without them: see
    /// `Shader::trusted`), and loop bounding on all (left out otherwise: every loop of the
    /// shaders ends by construction). For debugging a kernel, and for measuring what the checks
    /// cost.
    pub checked_shaders: bool,
    /// Where the load's LoRA merges run ([`MergePlace::Auto`]: [`MERGE_ENV`], else on the host
    /// when the device is the host's CPU).
    pub merge: MergePlace,
}

/// Environment variable that says where LoRA merges run: `device`, `host` or `auto` (see
/// [`MergePlace`]).
pub const MERGE_ENV: &str = "TRACKCRAFT3R_MERGE";

/// Where [`crate::Backend::lora_merge_host`] merges a LoRA pair into its weight when the
/// operands are still in host memory (the model's load).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
pub enum MergePlace {
    /// [`MERGE_ENV`] when set, else [`MergePlace::Host`] on a CPU device (lavapipe, llvmpipe,
    /// SwiftShader: the same cores, where a native SIMD GEMM runs 2-3x faster than the JIT-ed
    /// shader) and [`MergePlace::Device`] on any other.
    #[default]
    Auto,
    /// Upload the weight and the pair, merge with the device's GEMM (`lora_merge`).
    Device,
    /// Merge in f32 on the host (`matrixmultiply`'s threaded SGEMM, the same formula
    /// `w + scale * B A` in another summation order), round once to the weight's dtype, upload
    /// the result.
    Host,
}

impl std::str::FromStr for MergePlace {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        match s.trim().to_ascii_lowercase().as_str() {
            "auto" => Ok(MergePlace::Auto),
            "device" => Ok(MergePlace::Device),
            "host" => Ok(MergePlace::Host),
            other => Err(Error::Device(format!(
                "merge place {other:?}: use \"device\", \"host\" or \"auto\""
            ))),
        }
    }
}

impl MergePlace {
    /// The place merges take on a device of `device_type`: the option when it names one, else
    /// [`MERGE_ENV`], else by device type.
    pub fn resolve(self, device_type: wgpu::DeviceType) -> Result<MergePlace> {
        let asked = match self {
            MergePlace::Auto => match std::env::var(MERGE_ENV) {
                Ok(v) if !v.trim().is_empty() => v
                    .parse::<MergePlace>()
                    .map_err(|e| Error::Device(format!("{MERGE_ENV}: {e}")))?,
                _ => MergePlace::Auto,
            },
            p => p,
        };
        Ok(match asked {
            MergePlace::Auto if device_type == wgpu::DeviceType::Cpu => MergePlace::Host,
            MergePlace::Auto => MergePlace::Device,
            p => p,
        })
    }
}

/// Environment variable that forces the precision: `f32`, `f16` or `auto` (see [`Precision`]).
pub const PRECISION_ENV: &str = "TRACKCRAFT3R_PRECISION";

/// Operand precision of the GPU kernel family's GEMM (linear layers), convolution and
/// attention. Accumulation, softmax, norms, every other op and every stored tensor stay f32.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
pub enum Precision {
    /// [`PRECISION_ENV`] when set, else [`Precision::F16`] where the GPU family runs on a GPU
    /// with `SHADER_F16`, and [`Precision::F32`] elsewhere (CPU devices, whose f16 is no
    /// faster, even with the GPU family forced; the CPU family).
    #[default]
    Auto,
    F32,
    /// Operands rounded to f16 as they are staged in workgroup memory (half its bytes), products
    /// accumulated in f32: a relative error of about 1e-3 on each GEMM, conv and attention
    /// (stated and tested in the op registry and the golden stages). The LoRA merge keeps f32
    /// operands (merged weights are rounded once, to their stored dtype).
    F16,
}

impl std::str::FromStr for Precision {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        match s.trim().to_ascii_lowercase().as_str() {
            "auto" => Ok(Precision::Auto),
            "f32" => Ok(Precision::F32),
            "f16" => Ok(Precision::F16),
            other => Err(Error::Device(format!(
                "precision {other:?}: use \"f32\", \"f16\" or \"auto\""
            ))),
        }
    }
}

impl Precision {
    /// The precision the ops take with `family` on a device of `device_type` with
    /// (`shader_f16`) or without f16 shaders: the option when it names one, else
    /// [`PRECISION_ENV`], else f16 for the GPU family on a GPU with f16 shaders and f32
    /// otherwise. f16 asked for where it cannot run is an error, not a silent f32.
    pub fn resolve(self, family: KernelFamily, device_type: wgpu::DeviceType, shader_f16: bool) -> Result<Precision> {
        let asked = match self {
            Precision::Auto => match std::env::var(PRECISION_ENV) {
                Ok(v) if !v.trim().is_empty() => v
                    .parse::<Precision>()
                    .map_err(|e| Error::Device(format!("{PRECISION_ENV}: {e}")))?,
                _ => Precision::Auto,
            },
            p => p,
        };
        match asked {
            Precision::Auto => Ok(
                if family == KernelFamily::Gpu && device_type != wgpu::DeviceType::Cpu && shader_f16 {
                    Precision::F16
                } else {
                    Precision::F32
                },
            ),
            Precision::F32 => Ok(Precision::F32),
            Precision::F16 if !shader_f16 => Err(Error::Device(
                "f16 precision needs the SHADER_F16 feature, which this device was created without".into(),
            )),
            Precision::F16 if family != KernelFamily::Gpu => Err(Error::Device(
                "f16 precision is the GPU kernel family's (its tiled GEMM, convolution and attention); \
                 the CPU family computes in f32: ask for the GPU family too, or for f32"
                    .into(),
            )),
            Precision::F16 => Ok(Precision::F16),
        }
    }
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
    /// Shaped for GPUs: the GEMM and the convolution tiled through workgroup memory (64 x 64
    /// outputs per workgroup of 256, coalesced cooperative loads), flash attention in
    /// workgroups of 64. The other ops (elementwise, norms, copies) share one kernel.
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
    /// The GPU family's operand precision (resolved: never [`Precision::Auto`]).
    pub precision: Precision,
    /// [`GpuOptions::checked_shaders`].
    pub checked_shaders: bool,
    /// Where the load's LoRA merges run (resolved: never [`MergePlace::Auto`]).
    pub merge: MergePlace,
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
        let f16 = device.features().contains(wgpu::Features::SHADER_F16);
        let precision = opts.precision.resolve(family, info.device_type, f16)?;
        let merge = opts.merge.resolve(info.device_type)?;
        let mut ctx = Self::wrap(device, queue, info, family, precision, merge);
        ctx.checked_shaders = opts.checked_shaders;
        Ok(ctx)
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
        let f16 = device.features().contains(wgpu::Features::SHADER_F16);
        let precision = Precision::Auto.resolve(family, info.device_type, f16)?;
        let merge = MergePlace::Auto.resolve(info.device_type)?;
        Ok(Self::wrap(device, queue, info, family, precision, merge))
    }

    fn wrap(
        device: wgpu::Device,
        queue: wgpu::Queue,
        info: wgpu::AdapterInfo,
        family: KernelFamily,
        precision: Precision,
        merge: MergePlace,
    ) -> Self {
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
            precision,
            checked_shaders: false,
            merge,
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn merge_place_parses_and_resolves_by_device_type() {
        assert_eq!(" Host ".parse::<MergePlace>().unwrap(), MergePlace::Host);
        assert_eq!("device".parse::<MergePlace>().unwrap(), MergePlace::Device);
        assert!("gpu"
            .parse::<MergePlace>()
            .unwrap_err()
            .to_string()
            .contains("\"device\", \"host\""));
        // a named place is kept whatever the device
        for t in [wgpu::DeviceType::Cpu, wgpu::DeviceType::DiscreteGpu] {
            assert_eq!(MergePlace::Device.resolve(t).unwrap(), MergePlace::Device);
            assert_eq!(MergePlace::Host.resolve(t).unwrap(), MergePlace::Host);
        }
        if std::env::var(MERGE_ENV).is_err() {
            assert_eq!(
                MergePlace::Auto.resolve(wgpu::DeviceType::Cpu).unwrap(),
                MergePlace::Host
            );
            assert_eq!(
                MergePlace::Auto.resolve(wgpu::DeviceType::DiscreteGpu).unwrap(),
                MergePlace::Device
            );
            assert_eq!(
                MergePlace::Auto.resolve(wgpu::DeviceType::IntegratedGpu).unwrap(),
                MergePlace::Device
            );
        }
    }
}
