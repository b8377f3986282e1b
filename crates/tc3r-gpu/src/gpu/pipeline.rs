//! The compute-pipeline cache keyed by (shader, entry point, overrides); the shaders and how
//! their modules are assembled are `tc3r-shaders`.

use std::collections::HashMap;
use std::sync::{Arc, Mutex};

pub use tc3r_shaders::Shader;

use crate::{Error, Result};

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

/// Parse and validate a shader's [`Shader::wgsl`] with naga (overrides left pending), its
/// failure as [`Error::Shader`].
pub fn validate_wgsl(shader: &Shader) -> Result<naga::Module> {
    tc3r_shaders::validate_wgsl(shader).map_err(|e| Error::Shader {
        shader: e.shader,
        detail: e.detail,
    })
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
    /// The override constants it was made with, `NAME=value` (the profiler's detail).
    pub constants: String,
    pub pipeline: wgpu::ComputePipeline,
    pub layout: wgpu::BindGroupLayout,
    pub binds: Vec<Bind>,
}

fn lock_err<T>(_: T) -> Error {
    Error::Device("pipeline cache poisoned".into())
}

/// Set (to anything) to print each pipeline's creation time to stderr: on lavapipe the LLVM
/// compile of a new variant is most of a GPU test's time that is not arithmetic
/// (docs/development.md, "CI time").
pub(crate) const PIPELINE_LOG_ENV: &str = "TC3R_LOG_PIPELINES";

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
            f16: shader.is_f16(),
            entry,
            constants: constants.iter().map(|(k, v)| (*k, v.to_bits())).collect(),
        };
        if let Some(k) = self.kernels.lock().map_err(lock_err)?.get(&key) {
            return Ok(k.clone());
        }
        let label = constants
            .iter()
            .filter(|(k, _)| !k.starts_with("WG_"))
            .map(|(k, v)| format!("{k}={v}"))
            .collect::<Vec<_>>()
            .join(" ");
        let device = &ctx.device;
        let module = {
            let mut mods = self.modules.lock().map_err(lock_err)?;
            match mods.get(&(shader.name, shader.is_f16())) {
                Some(m) => m.clone(),
                None => {
                    validate_wgsl(&shader)?;
                    let desc = wgpu::ShaderModuleDescriptor {
                        label: Some(shader.name),
                        source: wgpu::ShaderSource::Wgsl(shader.wgsl().into()),
                    };
                    let checks = if ctx.checked_shaders {
                        wgpu::ShaderRuntimeChecks::checked()
                    } else {
                        wgpu::ShaderRuntimeChecks {
                            bounds_checks: !shader.trusted,
                            force_loop_bounding: false,
                            ..wgpu::ShaderRuntimeChecks::checked()
                        }
                    };
                    // SAFETY: two of wgpu's runtime checks are left out.
                    // - Bounds checks, on the `trusted` shaders only: the GPU family's tiled
                    //   shaders (tc3r-shaders' table), whose every storage index is formed inside
                    //   a guard against the bound window's extent or clamped into it, and whose
                    //   workgroup indices are in range by construction: the "Bounds:" part of
                    //   each file's header. The op registry runs them on every edge shape.
                    // - Loop bounding (a counter added to every loop so that one that never ends
                    //   cannot hang the device), on every shader: each loop of tc3r-shaders
                    //   counts up from 0 or a lane index by at most 2 x 256 to a bound that is a
                    //   constant or a tensor extent, counts down to 0, or halves to 0. Extents
                    //   are below 2^31 (a binding holds at most 4 GiB, of elements of 2 or more
                    //   bytes), so no counter wraps and every loop ends. Without the counters
                    //   lavapipe creates the op registry's pipelines in 34% less time and
                    //   compiles them in 23% less (docs/development.md, "CI time").
                    let m = unsafe { device.create_shader_module_trusted(desc, checks) };
                    mods.insert((shader.name, shader.is_f16()), m.clone());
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
        let t0 = std::time::Instant::now();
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
        if std::env::var_os(PIPELINE_LOG_ENV).is_some() {
            eprintln!(
                "tc3r-gpu pipeline: {:.3} s {}{}:{entry} [{label}]",
                t0.elapsed().as_secs_f64(),
                shader.name,
                if shader.is_f16() { " (f16)" } else { "" },
            );
        }
        let k = Arc::new(Kernel {
            name: format!("{}{}:{entry}", shader.name, if shader.is_f16() { " (f16)" } else { "" }),
            constants: label,
            pipeline,
            layout,
            binds: binds.to_vec(),
        });
        self.kernels.lock().map_err(lock_err)?.insert(key, k.clone());
        Ok(k)
    }
}
