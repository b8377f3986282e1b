//! Each op's uniform struct against the WGSL `Params` that naga reflects from its shader: the
//! same fields, in the same order, of the same types at the same offsets, and the same size.
//! A field moved, renamed or retyped on one side only fails here instead of feeding the kernel
//! wrong numbers.

use super::attention::AttentionParams;
use super::cast::CastParams;
use super::channel::ChannelParams;
use super::conv2d::Conv2dParams;
use super::copy::CopyParams;
use super::elementwise::ElementwiseParams;
use super::embedding::EmbeddingParams;
use super::gemm::GemmParams;
use super::norm::NormParams;
use super::resize::ResizeParams;
use super::rope::RopeParams;
use super::upsample::UpsampleParams;
use super::{Field, Params};
use crate::gpu::pipeline::validate_wgsl;
use tc3r_shaders::{self as pipeline, Shader, ALL_SHADERS};

/// A field as the WGSL declares it.
#[derive(Debug, PartialEq, Eq)]
struct Member {
    name: String,
    offset: usize,
    wgsl: String,
}

fn type_name(module: &naga::Module, ty: naga::Handle<naga::Type>) -> String {
    fn scalar(s: naga::Scalar) -> String {
        match (s.kind, s.width) {
            (naga::ScalarKind::Uint, 4) => "u32".into(),
            (naga::ScalarKind::Sint, 4) => "i32".into(),
            (naga::ScalarKind::Float, 4) => "f32".into(),
            other => format!("{other:?}"),
        }
    }
    match &module.types[ty].inner {
        naga::TypeInner::Scalar(s) => scalar(*s),
        naga::TypeInner::Vector { size, scalar: s } => format!("vec{}<{}>", *size as u8, scalar(*s)),
        naga::TypeInner::Array {
            base,
            size: naga::ArraySize::Constant(n),
            ..
        } => format!("array<{}, {n}>", type_name(module, *base)),
        other => format!("{other:?}"),
    }
}

/// The members and span of the struct behind the shader's `var<uniform>`.
fn reflected(shader: &Shader) -> Option<(Vec<Member>, usize)> {
    let module = validate_wgsl(shader).unwrap_or_else(|e| panic!("{e}"));
    let uniforms: Vec<_> = module
        .global_variables
        .iter()
        .filter(|(_, g)| g.space == naga::AddressSpace::Uniform)
        .collect();
    assert!(uniforms.len() <= 1, "{}: more than one uniform", shader.name);
    let (_, g) = uniforms.first()?;
    let naga::TypeInner::Struct { members, span } = &module.types[g.ty].inner else {
        panic!("{}: the uniform is not a struct", shader.name);
    };
    let members = members
        .iter()
        .map(|m| Member {
            name: m.name.clone().unwrap_or_default(),
            offset: m.offset as usize,
            wgsl: type_name(&module, m.ty),
        })
        .collect();
    Some((members, *span as usize))
}

fn rust_side<P: Params>() -> (Vec<Member>, usize) {
    let members = P::FIELDS
        .iter()
        .map(|&Field { name, offset, wgsl }| Member {
            name: name.into(),
            offset,
            wgsl: wgsl.into(),
        })
        .collect();
    (members, std::mem::size_of::<P>())
}

/// The uniform struct each shader is dispatched with.
fn uniform_of(shader: &Shader) -> Option<(Vec<Member>, usize)> {
    Some(match shader.name {
        n if n == pipeline::GEMM.name || n == pipeline::GEMM_SUBGROUP.name || n == pipeline::GEMM_TILED.name => {
            rust_side::<GemmParams>()
        }
        n if n == pipeline::CAST.name => rust_side::<CastParams>(),
        n if n == pipeline::CONV2D.name || n == pipeline::CONV2D_SUBGROUP.name || n == pipeline::CONV2D_TILED.name => {
            rust_side::<Conv2dParams>()
        }
        n if n == pipeline::ATTENTION.name
            || n == pipeline::ATTENTION_SUBGROUP.name
            || n == pipeline::ATTENTION_TILED.name =>
        {
            rust_side::<AttentionParams>()
        }
        n if n == pipeline::NORM.name => rust_side::<NormParams>(),
        n if n == pipeline::ELEMENTWISE.name => rust_side::<ElementwiseParams>(),
        n if n == pipeline::EMBEDDING.name => rust_side::<EmbeddingParams>(),
        n if n == pipeline::UPSAMPLE.name => rust_side::<UpsampleParams>(),
        n if n == pipeline::CHANNEL.name => rust_side::<ChannelParams>(),
        n if n == pipeline::COPY.name => rust_side::<CopyParams>(),
        n if n == pipeline::ROPE.name => rust_side::<RopeParams>(),
        n if n == pipeline::RESIZE.name => rust_side::<ResizeParams>(),
        _ => return None,
    })
}

#[test]
fn every_uniform_struct_matches_its_wgsl_params() {
    for s in ALL_SHADERS {
        let wgsl = reflected(s);
        let rust = uniform_of(s);
        match (wgsl, rust) {
            (None, None) => {}
            (Some(_), None) => panic!("{}: has a uniform but no Rust struct in uniform_of", s.name),
            (None, Some(_)) => panic!("{}: has no uniform but uniform_of names a struct", s.name),
            (Some((wm, wspan)), Some((rm, rsize))) => {
                assert_eq!(rm, wm, "{}: fields (Rust left, WGSL right)", s.name);
                assert_eq!(rsize, wspan, "{}: struct size (Rust left, WGSL right)", s.name);
                assert!(
                    rsize.is_multiple_of(16),
                    "{}: size {rsize} is not a multiple of 16",
                    s.name
                );
            }
        }
    }
}

#[test]
fn the_reflection_sees_a_swapped_field() {
    // The comparison above is only as good as the reflection: swap two u32 fields of a shader's
    // Params and the reflected order must differ from the Rust struct's.
    let swapped = pipeline::ROPE
        .source
        .replacen("    n: u32,\n    h: u32,", "    h: u32,\n    n: u32,", 1);
    assert_ne!(
        swapped,
        pipeline::ROPE.source,
        "rope.wgsl's Params no longer starts n, h"
    );
    let shader = Shader::new("rope.wgsl (n, h swapped)", Box::leak(swapped.into_boxed_str()), &[]);
    let (wm, _) = reflected(&shader).expect("rope has a uniform");
    let (rm, _) = rust_side::<RopeParams>();
    assert_ne!(rm, wm);
}
