//! Shader sources and the compute-pipeline cache keyed by (shader, entry point, overrides).

use std::collections::HashMap;
use std::sync::{Arc, Mutex};

use crate::{Error, Result};

/// A WGSL shader: one file of the crate's `shaders/`, or a body file with others appended (the
/// shared register tile, an entry point).
#[derive(Clone, Copy, Debug)]
pub struct Shader {
    /// The file name, or `body.wgsl+part.wgsl+...`.
    pub name: &'static str,
    /// The text of its files, without the mode-code constants (see [`Shader::wgsl`]).
    pub source: &'static str,
    /// The files of `shaders/` it is made of, in order.
    pub parts: &'static [&'static str],
    /// The f16-operand variant ([`Shader::f16`]).
    pub f16: bool,
    /// Created without wgpu's injected bounds checks ([`Shader::trusted`]).
    pub trusted: bool,
}

/// The type aliases a GPU-family shader declares for its workgroup tiles, marked so that
/// [`Shader::wgsl`] turns them to f16 for the f16 variant.
const TILE_F32: [(&str, &str); 2] = [
    ("= vec4<f32>; // tile precision", "= vec4<f16>; // tile precision"),
    ("= f32; // tile precision", "= f16; // tile precision"),
];

impl Shader {
    /// The module compiled and validated: [`Shader::source`] completed with the `const`
    /// declarations of the mode codes the Rust side sends (`DTYPE_F32`, `ACT_GELU`, ...; one
    /// table, `gpu::codes`).
    pub fn wgsl(&self) -> String {
        let mut s = String::with_capacity(self.source.len() + 1024);
        if self.f16 {
            s.push_str("enable f16;\n");
            let mut src = self.source.to_string();
            for (from, to) in TILE_F32 {
                src = src.replace(from, to);
            }
            s.push_str(&src);
        } else {
            s.push_str(self.source);
        }
        s.push_str(&super::codes::wgsl_prelude());
        s
    }

    /// The variant whose workgroup tiles hold f16 (the aliases marked `// tile precision`):
    /// operands rounded to f16 as they are staged, products accumulated in f32. Needs
    /// `SHADER_F16`; only the GPU family's tiled shaders declare the aliases.
    pub const fn f16(self) -> Shader {
        Shader { f16: true, ..self }
    }

    /// The shader created without wgpu's injected buffer bounds checks (its other runtime
    /// checks stay on; a Vulkan driver's robust buffer access, where it has one, stays too).
    /// Only for shaders whose every buffer and workgroup index is guarded or proven in range,
    /// each saying why in its header ("Bounds:"); the GPU family's tiled kernels are.
    pub const fn trusted(self) -> Shader {
        Shader { trusted: true, ..self }
    }

    /// Whether the shader has tile aliases for an f16 variant.
    pub fn has_f16_variant(&self) -> bool {
        TILE_F32.iter().all(|(from, _)| self.source.contains(from))
    }
}

macro_rules! shader {
    (@make $trusted:literal, $ident:ident, $file:literal) => {
        pub const $ident: Shader = Shader {
            name: $file,
            source: include_str!(concat!("../../shaders/", $file)),
            parts: &[$file],
            f16: false,
            trusted: $trusted,
        };
    };
    (@make $trusted:literal, $ident:ident, $body:literal $(+ $part:literal)+) => {
        pub const $ident: Shader = Shader {
            name: concat!($body $(, "+", $part)+),
            source: concat!(
                include_str!(concat!("../../shaders/", $body))
                $(, include_str!(concat!("../../shaders/", $part)))+
            ),
            parts: &[$body $(, $part)+],
            f16: false,
            trusted: $trusted,
        };
    };
    // A shader created without injected bounds checks (see Shader::trusted).
    (trusted $ident:ident, $($files:tt)+) => {
        shader!(@make true, $ident, $($files)+);
    };
    ($ident:ident, $($files:tt)+) => {
        shader!(@make false, $ident, $($files)+);
    };
}

// The register-tiled kernels: a body, the 8 x 8 tile they share (`tile.wgsl`) and one of two
// entry points.
shader!(GEMM, "gemm.wgsl" + "tile.wgsl" + "gemm_entry.wgsl" + "half.wgsl");
// GEMM for devices with subgroups of one fixed size (see `shaders/gemm_subgroup.wgsl`).
shader!(
    GEMM_SUBGROUP,
    "gemm.wgsl" + "tile.wgsl" + "gemm_subgroup.wgsl" + "half.wgsl"
);
// GEMM of the GPU kernel family: workgroup-memory tiles (see `shaders/gemm_tiled.wgsl`).
shader!(
    trusted GEMM_TILED,
    "gemm.wgsl" + "tile.wgsl" + "gemm_entry.wgsl" + "half.wgsl" + "tiled.wgsl" + "gemm_tiled.wgsl"
);
shader!(CONV2D, "conv2d.wgsl" + "tile.wgsl" + "conv2d_entry.wgsl");
// conv2d for devices with subgroups of one fixed size (see `shaders/conv2d_subgroup.wgsl`).
shader!(CONV2D_SUBGROUP, "conv2d.wgsl" + "tile.wgsl" + "conv2d_subgroup.wgsl");
// conv2d of the GPU kernel family: workgroup-memory tiles (see `shaders/conv2d_tiled.wgsl`).
shader!(
    trusted CONV2D_TILED,
    "conv2d.wgsl" + "tile.wgsl" + "conv2d_entry.wgsl" + "tiled.wgsl" + "conv2d_tiled.wgsl"
);
shader!(
    ATTENTION,
    "attention.wgsl" + "attention_entry.wgsl" + "attention_load.wgsl" + "half.wgsl"
);
// Attention for devices with subgroups of exactly 8 (see `shaders/attention_subgroup.wgsl`).
shader!(
    ATTENTION_SUBGROUP,
    "attention.wgsl" + "attention_subgroup.wgsl" + "attention_load.wgsl" + "half.wgsl"
);
// Attention of the GPU kernel family: workgroups of 64, tiles in workgroup memory (see
// `shaders/attention_tiled.wgsl`).
shader!(trusted ATTENTION_TILED, "attention_tiled.wgsl" + "attention_load.wgsl" + "half.wgsl");
shader!(NORM, "norm.wgsl" + "half.wgsl");
shader!(ELEMENTWISE, "elementwise.wgsl");
shader!(CHANNEL, "channel.wgsl");
shader!(COPY, "copy.wgsl");
shader!(ROPE, "rope.wgsl" + "half.wgsl");
shader!(CAST, "cast.wgsl");
shader!(RESIZE, "resize.wgsl");

/// Every shader, for validation tests.
pub const ALL_SHADERS: &[Shader] = &[
    GEMM,
    GEMM_SUBGROUP,
    GEMM_TILED,
    CONV2D,
    CONV2D_SUBGROUP,
    CONV2D_TILED,
    ATTENTION,
    ATTENTION_SUBGROUP,
    ATTENTION_TILED,
    GEMM_TILED.f16(),
    CONV2D_TILED.f16(),
    ATTENTION_TILED.f16(),
    NORM,
    ELEMENTWISE,
    CHANNEL,
    COPY,
    ROPE,
    CAST,
    RESIZE,
];

/// Kind of each binding of a kernel's single bind group, in binding order.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Bind {
    /// `var<storage, read>`
    Ro,
    /// `var<storage, read_write>`
    Rw,
    /// `var<uniform>`
    Uniform,
}

/// Parse and validate a shader's [`Shader::wgsl`] with naga (overrides left pending).
pub fn validate_wgsl(shader: &Shader) -> Result<naga::Module> {
    let source = shader.wgsl();
    let module = naga::front::wgsl::parse_str(&source).map_err(|e| Error::Shader {
        shader: shader.name.into(),
        detail: e.emit_to_string(&source),
    })?;
    naga::valid::Validator::new(naga::valid::ValidationFlags::all(), naga::valid::Capabilities::all())
        .validate(&module)
        .map_err(|e| Error::Shader {
            shader: shader.name.into(),
            detail: e.emit_to_string(&source),
        })?;
    Ok(module)
}

#[derive(Clone, Debug, PartialEq, Eq, Hash)]
struct Key {
    shader: &'static str,
    f16: bool,
    entry: &'static str,
    constants: Vec<(&'static str, u64)>,
}

/// A compiled kernel and its bind-group layout.
pub struct Kernel {
    /// `shader.wgsl:entry`, for the profiler and error messages.
    pub name: String,
    pub pipeline: wgpu::ComputePipeline,
    pub layout: wgpu::BindGroupLayout,
    pub binds: Vec<Bind>,
}

fn lock_err<T>(_: T) -> Error {
    Error::Device("pipeline cache poisoned".into())
}

#[derive(Default)]
pub(crate) struct PipelineCache {
    modules: Mutex<HashMap<(&'static str, bool), wgpu::ShaderModule>>,
    kernels: Mutex<HashMap<Key, Arc<Kernel>>>,
}

impl PipelineCache {
    /// Get or build the pipeline of `shader`'s `entry` with these override constants.
    pub(crate) fn get(
        &self,
        ctx: &super::context::Context,
        shader: Shader,
        entry: &'static str,
        binds: &[Bind],
        constants: &[(&'static str, f64)],
    ) -> Result<Arc<Kernel>> {
        let key = Key {
            shader: shader.name,
            f16: shader.f16,
            entry,
            constants: constants.iter().map(|(k, v)| (*k, v.to_bits())).collect(),
        };
        if let Some(k) = self.kernels.lock().map_err(lock_err)?.get(&key) {
            return Ok(k.clone());
        }
        let device = &ctx.device;
        let module = {
            let mut mods = self.modules.lock().map_err(lock_err)?;
            match mods.get(&(shader.name, shader.f16)) {
                Some(m) => m.clone(),
                None => {
                    validate_wgsl(&shader)?;
                    let desc = wgpu::ShaderModuleDescriptor {
                        label: Some(shader.name),
                        source: wgpu::ShaderSource::Wgsl(shader.wgsl().into()),
                    };
                    let m = if shader.trusted && !ctx.checked_shaders {
                        let checks = wgpu::ShaderRuntimeChecks {
                            bounds_checks: false,
                            ..wgpu::ShaderRuntimeChecks::checked()
                        };
                        // SAFETY: `trusted` is set only on the GPU family's tiled shaders
                        // (ALL_SHADERS below), whose every storage index is formed inside a
                        // guard against the bound window's extent or clamped into it, and whose
                        // workgroup indices are in range by construction: the "Bounds:" part of
                        // each file's header. The op registry runs them on every edge shape.
                        unsafe { device.create_shader_module_trusted(desc, checks) }
                    } else {
                        device.create_shader_module(desc)
                    };
                    mods.insert((shader.name, shader.f16), m.clone());
                    m
                }
            }
        };
        let entries: Vec<wgpu::BindGroupLayoutEntry> = binds
            .iter()
            .enumerate()
            .map(|(i, b)| wgpu::BindGroupLayoutEntry {
                binding: i as u32,
                visibility: wgpu::ShaderStages::COMPUTE,
                ty: wgpu::BindingType::Buffer {
                    ty: match b {
                        Bind::Ro => wgpu::BufferBindingType::Storage { read_only: true },
                        Bind::Rw => wgpu::BufferBindingType::Storage { read_only: false },
                        Bind::Uniform => wgpu::BufferBindingType::Uniform,
                    },
                    has_dynamic_offset: false,
                    min_binding_size: None,
                },
                count: None,
            })
            .collect();
        let scope = device.push_error_scope(wgpu::ErrorFilter::Validation);
        let layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some(entry),
            entries: &entries,
        });
        let pl = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
            label: Some(entry),
            bind_group_layouts: &[Some(&layout)],
            immediate_size: 0,
        });
        let pipeline = device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
            label: Some(entry),
            layout: Some(&pl),
            module: &module,
            entry_point: Some(entry),
            compilation_options: wgpu::PipelineCompilationOptions {
                constants,
                zero_initialize_workgroup_memory: false,
            },
            cache: None,
        });
        if let Some(e) = pollster::block_on(scope.pop()) {
            return Err(Error::Shader {
                shader: format!("{}:{entry} {constants:?}", shader.name),
                detail: e.to_string(),
            });
        }
        let k = Arc::new(Kernel {
            name: format!("{}{}:{entry}", shader.name, if shader.f16 { " (f16)" } else { "" }),
            pipeline,
            layout,
            binds: binds.to_vec(),
        });
        self.kernels.lock().map_err(lock_err)?.insert(key, k.clone());
        Ok(k)
    }
}
