//! The DA3 memory plan (`tc3r_model::da3::plan`) against the wgpu backend (lavapipe in CI):
//! the bytes the loaded golden networks keep equal `weight_bytes`, and the peak a forward pass
//! measures equals `plan_forward`'s, byte for byte, for the any-view network (its f32 and bf16
//! files, with and without the ray branch; four views, so the reference view is chosen and the
//! views reordered), the mono network with its sky head and the nested pair; the plan made
//! without knowing the reference view bounds every choice.

use std::path::PathBuf;

use tc3r_gpu::gpu::{GpuBackend, GpuOptions};
use tc3r_gpu::Backend;
use tc3r_model::da3::config::preset;
use tc3r_model::da3::plan::{block_bytes, plan, plan_forward, weight_bytes, PassShape};
use tc3r_model::da3::tensors::expected;
use tc3r_model::da3::{Da3, Da3Arch, Da3Config, Da3Input, Da3Options};
use tc3r_model::{Tally, WeightsMode};
use tc3r_weights::{DType, MemorySource, RawTensor, TensorFile, TensorSource};

fn dir(case: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../tests/golden/da3")
        .join(case)
}

/// Deterministic pixels in [-2, 2] for `views` views of `h x w`.
fn pixels(views: usize, h: usize, w: usize, seed: u32) -> Vec<f32> {
    let mut s = seed.wrapping_mul(2_654_435_761).max(1);
    (0..views * 3 * h * w)
        .map(|_| {
            s ^= s << 13;
            s ^= s >> 17;
            s ^= s << 5;
            (s as f32 / u32::MAX as f32) * 4.0 - 2.0
        })
        .collect()
}

/// Load the network of `cfg` from `file` on a fresh backend with its blocks kept as `mode`
/// says, check its resident bytes against the plan, run `views` views of `h x w` and check the
/// measured peak against the plan for the chosen reference view, and the view-agnostic plan
/// against it. Returns (weights, peak, depth).
fn measure_source(
    name: &str,
    cfg: &Da3Config,
    file: &dyn TensorSource,
    views: usize,
    (h, w): (usize, usize),
    rays: bool,
    mode: WeightsMode,
) -> (u64, u64, Vec<f32>) {
    let be = GpuBackend::new(GpuOptions::default()).expect("a Vulkan adapter (lavapipe in CI)");
    let index = file.index().clone();
    let dtype_of = |k: &str| index.get(k).map_or(DType::F32, |t| t.dtype);
    let model = Da3::from_tensor_source_with(&be, cfg, file, mode).unwrap();
    let resident = be.memory().0;
    let planned_weights = weight_bytes::<GpuBackend>(&cfg.arch, &dtype_of, mode);
    assert_eq!(
        resident, planned_weights,
        "{name}: the loaded model keeps {resident} bytes, planned {planned_weights}"
    );
    be.reset_peak_memory();
    let input = Da3Input::new(h, w, pixels(views, h, w, views as u32 + h as u32)).unwrap();
    let opts = Da3Options {
        rays,
        ..Da3Options::default()
    };
    let out = model.forward_with(&be, &input, &opts).unwrap();
    assert!(out.depth.iter().all(|d| d.is_finite()), "{name}: depth not finite");
    let measured = be.memory().1 - resident;
    assert_eq!(be.memory().0, resident, "{name}: the pass left tensors alive");
    let pass = PassShape {
        views,
        height: h,
        width: w,
        rays,
        ref_view: out.ref_view,
        max_binding: be.max_binding_bytes(),
    };
    let mut t = Tally::new::<GpuBackend>();
    let streamed = match mode {
        WeightsMode::Resident => Vec::new(),
        WeightsMode::Streamed => block_bytes::<GpuBackend>(&cfg.arch, &dtype_of),
    };
    let planned = plan_forward(&mut t, &cfg.arch, &pass, &streamed);
    println!(
        "{name}: {views} x {h} x {w}, rays {rays}, {mode} blocks, reference view {:?}: weights {resident} B, \
         pass peak measured {measured} B, planned {planned} B",
        out.ref_view
    );
    assert_eq!(
        measured, planned,
        "{name}: measured pass peak {measured} B, planned {planned} B"
    );
    let any = plan::<GpuBackend>(&cfg.arch, &dtype_of, &PassShape { ref_view: None, ..pass }, mode);
    assert!(
        any.activations >= planned && any.weights == resident,
        "{name}: the plan for any reference view ({} B) is below the chosen one's ({planned} B)",
        any.activations
    );
    (resident, measured, out.depth)
}

/// [`measure_source`] on a golden case's files.
fn measure(
    case: &str,
    model_file: &str,
    views: usize,
    h: usize,
    w: usize,
    rays: bool,
    mode: WeightsMode,
) -> (u64, u64, Vec<f32>) {
    let cfg = Da3Config::from_file(dir(case).join("config.json")).unwrap();
    let file = TensorFile::open(dir(case).join(model_file)).unwrap();
    measure_source(&format!("{case}/{model_file}"), &cfg, &file, views, (h, w), rays, mode)
}

const RESIDENT: WeightsMode = WeightsMode::Resident;
const STREAMED: WeightsMode = WeightsMode::Streamed;

#[test]
fn anyview_plan_is_the_measured_peak() {
    // 3 x 5 patches: the stride-2 level rounds up; four views: the reference view reorders.
    let (w32, p_norays, depth) = measure("anyview", "model.safetensors", 4, 42, 70, false, RESIDENT);
    let (_, p_rays, _) = measure("anyview", "model.safetensors", 4, 42, 70, true, RESIDENT);
    assert!(p_rays > p_norays, "the ray branch adds maps: {p_rays} <= {p_norays}");
    let (w16, _, _) = measure("anyview", "model_bf16.safetensors", 4, 42, 70, false, RESIDENT);
    assert!(w16 < w32, "bf16 weights keep two bytes: {w16} >= {w32}");
    // streamed blocks: fewer resident bytes, the same depth bit for bit
    let (ws, _, depth_s) = measure("anyview", "model.safetensors", 4, 42, 70, false, STREAMED);
    assert!(ws < w32, "streamed blocks are not resident: {ws} >= {w32}");
    assert_eq!(depth_s, depth, "streamed blocks give the resident model's depth");
}

#[test]
fn mono_and_nested_plans_are_the_measured_peak() {
    measure("mono", "model.safetensors", 2, 28, 42, false, RESIDENT);
    measure("nested", "model.safetensors", 3, 42, 56, false, RESIDENT);
    measure("nested", "model.safetensors", 3, 42, 56, false, STREAMED);
}

/// DA3-LARGE's dimensions (dim 1024, 16 heads, FFN 4096, exported layers of 2048, head
/// features 256 with levels of 256 / 512 / 1024 / 1024, the camera decoder) with 4 of its 24
/// blocks (alternating attention, QK-norm and RoPE from block 2) and random bf16 weights of sane
/// scale in the released key layout, generated here (seeded), not committed: three views of
/// 4 x 6 patches, so the reference view is chosen. Resident bytes and the pass's peak equal the
/// plan at the released widths, where the binding sizes and the size classes are the real ones.
#[test]
fn da3_large_dimensions_plan_is_the_measured_peak() {
    let Some(Da3Arch::Single(mut b)) = preset("da3-large") else {
        panic!("da3-large is a single network")
    };
    let bb = &mut b.backbone;
    (bb.depth, bb.alt_start, bb.qknorm_start, bb.rope_start) = (4, 2, 2, 2);
    bb.out_layers = vec![0, 1, 2, 3];
    let cfg = Da3Config {
        model_name: "da3-large".into(),
        arch: Da3Arch::Single(b),
    };
    let mut src = MemorySource::new("da3-large-4-blocks/model.safetensors");
    let mut seed = 0x2026_1221u32;
    for (key, shape) in expected(&cfg.arch) {
        let n: usize = shape.iter().product();
        let fan_in = if shape.len() > 1 {
            shape[1..].iter().product::<usize>()
        } else {
            1
        };
        let values: Vec<f32> = if key.contains("norm") && key.ends_with(".weight") {
            vec![1.0; n]
        } else {
            let scale = if shape.len() > 1 {
                1.0 / (fan_in as f32).sqrt()
            } else {
                0.02
            };
            (0..n)
                .map(|_| {
                    seed ^= seed << 13;
                    seed ^= seed >> 17;
                    seed ^= seed << 5;
                    ((seed as f32 / u32::MAX as f32) * 2.0 - 1.0) * scale
                })
                .collect()
        };
        let bytes = tc3r_dtype::from_f32(DType::BF16, &values).unwrap();
        src.insert(RawTensor {
            key,
            dtype: DType::BF16,
            shape,
            bytes: std::borrow::Cow::Owned(bytes),
        });
    }
    let (weights, peak, depth) = measure_source("da3-large, 4 blocks, bf16", &cfg, &src, 3, (56, 84), false, RESIDENT);
    assert!(
        weights > 100 << 20,
        "{weights} bytes of bf16 weights at DA3-LARGE's widths"
    );
    assert!(peak > 0);
    let (ws, ps, depth_s) = measure_source("da3-large, 4 blocks, bf16", &cfg, &src, 3, (56, 84), false, STREAMED);
    assert!(
        ws + ps < weights + peak,
        "streamed peak {ws} + {ps} not below resident {weights} + {peak}"
    );
    assert_eq!(depth_s, depth, "streamed blocks give the resident model's depth");
}
