//! Op registry test (in the style of llama.cpp's test-backend-ops): every op of the
//! [`Backend`] trait runs on the wgpu backend and on the CPU reference with the same seeded
//! random inputs; the normalized error `max|a - b| / max(max|b|, 1e-6)` must stay within a
//! per-op tolerance.
//!
//! The cases of each op family are in the module named as the family's kernels and CPU
//! reference (`gemm.rs` beside `src/gpu/ops/gemm.rs`, `src/cpu/gemm.rs` and tc3r-shaders'
//! `gemm.wgsl`); `harness.rs` runs a case; this file holds the configurations the registry
//! runs on and the check that every op of the trait has a case.

mod attention;
mod channel;
mod conv2d;
mod copy;
mod elementwise;
mod embedding;
mod gemm;
mod harness;
mod norm;
mod patch;
mod resize;
mod rope;
mod upsample;

use std::collections::BTreeSet;

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use tc3r_gpu::cpu::CpuBackend;
use tc3r_gpu::gpu::{GpuBackend, GpuOptions, KernelFamily, Precision};
use tc3r_gpu::{Act, Backend, DType, Unary};

use gemm::linear;
use harness::{
    encode, gen, nerr, registry_cases, registry_references, run, split_references, split_registry_cases, Case, Op,
    FAMILIES,
};

/// The `Backend` methods that are not ops, so have no registry case: the backend's name and
/// identity, transfers, submission, and the memory accounting the planner reads.
const NOT_OPS: &[&str] = &[
    "name",
    "identity",
    "upload",
    "upload_raw",
    "upload_conv2d_weight",
    "download",
    "download_raw",
    "flush",
    "sync",
    "memory",
    "release_cached",
    "tensor_bytes",
    "conv2d_weight_numel",
    "attention_scratch_elems",
    "channel_rms_norm_scratch_elems",
    "max_binding_bytes",
];

/// The methods declared in `pub trait Backend { .. }` of `src/backend.rs`.
fn backend_methods() -> BTreeSet<String> {
    let src = include_str!("../../src/backend.rs");
    let start = src
        .find("\npub trait Backend {")
        .expect("src/backend.rs declares pub trait Backend");
    let body = &src[start..];
    let end = body.find("\n}\n").expect("the end of the Backend trait");
    body[..end]
        .lines()
        .filter_map(|l| l.trim_start().strip_prefix("fn "))
        .map(|l| l.split(['(', '<']).next().unwrap_or("").trim().to_string())
        .collect()
}

/// Every op of the `Backend` trait (every method but [`NOT_OPS`]) is called by a registry
/// case, and every case calls a method of the trait.
#[test]
fn every_backend_op_has_a_registry_case() {
    let methods = backend_methods();
    assert!(
        methods.len() > NOT_OPS.len(),
        "too few Backend methods found: {methods:?}"
    );
    for n in NOT_OPS {
        assert!(methods.contains(*n), "NOT_OPS names {n}, which is not a Backend method");
    }
    let ops: BTreeSet<String> = methods
        .iter()
        .filter(|m| !NOT_OPS.contains(&m.as_str()))
        .cloned()
        .collect();
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let covered: BTreeSet<String> = FAMILIES
        .iter()
        .flat_map(|f| (f.cases)(&mut rng))
        .map(|c| c.method().to_string())
        .collect();
    let missing: Vec<&String> = ops.difference(&covered).collect();
    assert!(missing.is_empty(), "Backend ops without a registry case: {missing:?}");
    let unknown: Vec<&String> = covered.difference(&ops).collect();
    assert!(unknown.is_empty(), "registry cases of no Backend op: {unknown:?}");
}

fn gpu() -> GpuBackend {
    GpuBackend::new(GpuOptions::default()).expect("a wgpu adapter (set TRACKCRAFT3R_ADAPTER to pick one)")
}

/// The device with a kernel family and precision forced.
fn forced(kernels: KernelFamily, precision: Precision) -> tc3r_gpu::Result<GpuBackend> {
    GpuBackend::new(GpuOptions {
        kernels,
        precision,
        ..Default::default()
    })
}

/// Every case on the device with its optional features (so the subgroup kernels where the
/// adapter has a fixed subgroup size, as lavapipe's 8).
#[test]
fn ops_registry() {
    let gpu = gpu();
    println!("features: {:?}", gpu.features());
    registry(&gpu, |_| true);
}

/// The kernels that have a subgroup variant, again with no optional features: the portable
/// entry points, which are what a device without subgroups runs. The two entry files of a
/// kernel differ only in how one operand is loaded (`gemm_entry.wgsl` / `gemm_subgroup.wgsl`,
/// and the same for conv2d and attention), so this runs the first case of each way of loading
/// it ([`portable_key`]); the other variants of those kernels (the other operands' dtypes, bias,
/// activation, output dtype, split keys) are code the entries share, which `ops_registry` runs
/// on every case. On lavapipe each new variant is seconds of LLVM compile on a fresh machine:
/// all 79 cases compiled 58 of them.
#[test]
fn ops_registry_portable() {
    let gpu = GpuBackend::new(GpuOptions {
        no_optional_features: true,
        ..Default::default()
    })
    .expect("a wgpu adapter");
    assert_eq!(gpu.features().subgroup_size, None);
    let seen = std::cell::RefCell::new(BTreeSet::new());
    registry(&gpu, |c| portable_key(c).is_some_and(|k| seen.borrow_mut().insert(k)));
    let keys = seen.into_inner();
    println!("portable entries: {} ways of loading, {keys:?}", keys.len());
    for op in ["linear", "lora_merge", "conv2d", "attention"] {
        assert!(keys.iter().any(|k| k.starts_with(op)), "no portable case of {op}");
    }
}

/// What a case's kernel loads through its entry file's function, for the kernels that have a
/// portable and a subgroup entry (None for the other ops): GEMM's rows of A (`a_rows`: the
/// linear layer's input and the LoRA merge's factors) by dtype, vec4 loads (K % 4) and a ragged
/// last tile of rows (M % 8); conv2d's weights (`taps9` for a prepared 3x3 weight, `w8`
/// otherwise) by dtype, layout and stride; attention's query rows (`q_rows`) by dtype, vec4
/// loads (d % 4) and a ragged last tile (Nq % 16).
fn portable_key(c: &Case) -> Option<String> {
    let dims = |i: usize| &c.inputs[i].shape;
    let dt = |i: usize| c.inputs[i].dtype;
    match c.op.name() {
        "linear" => {
            let x = dims(0);
            let (k, m) = (x[x.len() - 1], x[..x.len() - 1].iter().product::<usize>());
            Some(format!("linear a {:?} k4 {} m8 {}", dt(0), k % 4 == 0, m % 8 == 0))
        }
        "lora_merge" => Some(format!(
            "lora_merge {:?} {:?} rank4 {} rows8 {}",
            dt(1),
            dt(2),
            dims(1)[1] % 4 == 0,
            dims(1)[0] % 8 == 0
        )),
        "conv2d" => {
            let stride = match c.op {
                Op::Conv2d { stride, .. } => stride,
                _ => unreachable!("a conv2d case of another op"),
            };
            Some(format!(
                "conv2d w {:?} prepared {} kernel {:?} stride {stride}",
                dt(1),
                c.prepared,
                &dims(1)[2..]
            ))
        }
        "attention" => {
            let q = dims(0);
            Some(format!(
                "attention q {:?} d4 {} nq16 {}",
                dt(0),
                q[3] % 4 == 0,
                q[1] % 16 == 0
            ))
        }
        _ => None,
    }
}

/// The GPU kernel family forced on this device (lavapipe in CI, whose own family is the CPU
/// one): its GEMM (linear layers, LoRA merges) and attention through workgroup-memory tiles,
/// and every other op, against the CPU reference.
#[test]
fn ops_registry_gpu_family() {
    let gpu = forced(KernelFamily::Gpu, Precision::Auto).expect("a wgpu adapter");
    assert_eq!(gpu.kernel_family(), KernelFamily::Gpu);
    registry(&gpu, |_| true);
}

/// f16 precision (the GPU family's tiled GEMM, convolution and attention with f16 operands and
/// f32 accumulation), forced on this device: every case against the CPU reference, within
/// [`F16_TOL`] for the ops it rounds and the usual tolerance for the rest. Where the device
/// lacks SHADER_F16, asking for f16 must fail with an error instead.
#[test]
fn ops_registry_f16_precision() {
    let be = match forced(KernelFamily::Gpu, Precision::F16) {
        Ok(be) => be,
        Err(e) => {
            let plain = gpu();
            assert!(!plain.features().shader_f16, "f16 refused on a device that has it: {e}");
            println!("no SHADER_F16 here, f16 refused: {e}");
            return;
        }
    };
    assert_eq!(be.precision(), Precision::F16);
    registry_tol(&be, |_| true, |c| if f16_op(c) { c.tol.max(F16_TOL) } else { c.tol });
}

/// The split paths at f16 precision: windows change which rows and keys a dispatch sees, not
/// the rounding.
#[test]
fn ops_registry_split_f16_precision() {
    let make = || forced(KernelFamily::Gpu, Precision::F16);
    if make().is_err() {
        return; // no SHADER_F16 (ops_registry_f16_precision checks the refusal)
    }
    split_registry_tol(
        || make().expect("a wgpu adapter with SHADER_F16"),
        |c| if f16_op(c) { c.tol.max(F16_TOL) } else { c.tol },
    );
}

/// The GPU family's tiled kernels are created without wgpu's bounds checks (trusted: every
/// index is guarded or proven in range); created with them, every registry case of their ops
/// gives the same bits, the edge shapes (odd sizes, partial tiles, split windows) included.
#[test]
fn trusted_kernels_equal_checked() {
    let make = |checked_shaders| {
        GpuBackend::new(GpuOptions {
            kernels: KernelFamily::Gpu,
            precision: Precision::F32,
            checked_shaders,
            ..Default::default()
        })
        .expect("a wgpu adapter")
    };
    let (trusted, checked) = (make(false), make(true));
    let mut n = 0;
    for (c, data) in registry_cases(SEED) {
        if !matches!(c.op.name(), "linear" | "lora_merge" | "conv2d" | "attention") {
            continue;
        }
        let (t, k) = (run(&trusted, &c, &data).unwrap(), run(&checked, &c, &data).unwrap());
        let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert!(
            bits(&t) == bits(&k),
            "{} {:?}: trusted and checked kernels differ",
            c.op.name(),
            c.op
        );
        n += 1;
    }
    assert!(n >= 20, "only {n} cases of the tiled ops");
}

/// The GPU family's two GEMM tilings (64 x 64, and 128 x 128 where there are enough tiles)
/// and the CPU family's register tiles all sum each output as one FMA chain in K order: a
/// linear layer gives the same bits on each (f32 math, f32 or bf16 weights), the large tiles'
/// edges included. K a multiple of 8 takes the CPU family's vector path (16 x 4 tiles with
/// subgroups), ragged rows and columns included; other K its scalar path.
#[test]
fn gemm_tilings_give_the_same_bits() {
    let make = |kernels| forced(kernels, Precision::F32).expect("a wgpu adapter");
    let (cpu_f, gpu_f) = (make(KernelFamily::Cpu), make(KernelFamily::Gpu));
    let mut rng = ChaCha8Rng::seed_from_u64(0x6e33);
    for (m, k, n, large, wdt) in [
        (2047usize, 37usize, 2049usize, true, DType::F32),
        (300, 45, 70, false, DType::F32),
        (2047, 64, 2049, true, DType::F32),
        (301, 64, 70, false, DType::F32),
        (45, 72, 131, false, DType::BF16),
        (301, 64, 70, false, DType::F16),
    ] {
        let c = linear(&[m], k, n, wdt, true, Act::Gelu);
        let data: Vec<Vec<u8>> = c.inputs.iter().map(|inp| gen(&mut rng, inp)).collect();
        gpu_f.start_profile().unwrap();
        let g = run(&gpu_f, &c, &data).unwrap();
        let kernels: Vec<String> = gpu_f.take_profile().unwrap().into_iter().map(|k| k.kernel).collect();
        let want = if large { ":gemm_tiled128" } else { ":gemm_tiled" };
        assert!(
            kernels.iter().any(|k| k.ends_with(want)),
            "{m}x{n}: no {want} in {kernels:?}"
        );
        cpu_f.start_profile().unwrap();
        let r = run(&cpu_f, &c, &data).unwrap();
        let tall = cpu_f
            .take_profile()
            .unwrap()
            .iter()
            .any(|t| t.detail.contains("TALL=1"));
        let vector = k % if wdt == DType::F32 { 4 } else { 8 } == 0;
        assert_eq!(
            tall,
            vector && cpu_f.features().subgroup_size.is_some(),
            "{m}x{k} * {k}x{n}: the CPU family's 16 x 4 tiles"
        );
        let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert!(
            bits(&g) == bits(&r),
            "{m}x{k} * {k}x{n} ({wdt:?} weights): the GPU family's GEMM differs from the CPU family's"
        );
    }
}

/// The CPU family's attention narrows its output chunk to 64 columns where dv fits (NARROW in
/// attention.wgsl, DA3's heads of 64). An output column depends on its own column of v only, so
/// the first 64 columns over v with 64 columns (narrow chunks) must be the bits of the same
/// columns over v widened to 72 (the 128-column chunk), across query and key tile edges.
#[test]
fn attention_narrow_chunks_give_the_same_bits() {
    let be = forced(KernelFamily::Cpu, Precision::F32).expect("a wgpu adapter");
    let mut rng = ChaCha8Rng::seed_from_u64(0x64);
    let mut r = |n: usize| -> Vec<f32> { (0..n).map(|_| rand::Rng::gen_range(&mut rng, -1.0f32..1.0)).collect() };
    for (nq, nk, h, d) in [(37usize, 29usize, 2usize, 64usize), (70, 130, 1, 45)] {
        let (q, k) = (r(nq * h * d), r(nk * h * d));
        let wide = r(nk * h * 72);
        let narrow: Vec<f32> = wide.chunks(72).flat_map(|row| row[..64].to_vec()).collect();
        let qt = be.upload(&[1, nq, h, d], &q).unwrap();
        let kt = be.upload(&[1, nk, h, d], &k).unwrap();
        let vn = be.upload(&[1, nk, h, 64], &narrow).unwrap();
        let vw = be.upload(&[1, nk, h, 72], &wide).unwrap();
        be.start_profile().unwrap();
        let on = be.download(&be.attention(&qt, &kt, &vn, 0.125).unwrap()).unwrap();
        let prof = be.take_profile().unwrap();
        assert!(
            prof.iter().any(|t| t.detail.contains("NARROW=1")),
            "no narrow chunks in {prof:?}"
        );
        be.start_profile().unwrap();
        let ow = be.download(&be.attention(&qt, &kt, &vw, 0.125).unwrap()).unwrap();
        let prof = be.take_profile().unwrap();
        assert!(
            !prof.iter().any(|t| t.detail.contains("NARROW=1")),
            "narrow chunks for dv 72 in {prof:?}"
        );
        let ow64: Vec<u32> = ow
            .chunks(72)
            .flat_map(|row| row[..64].iter().map(|x| x.to_bits()))
            .collect();
        let on: Vec<u32> = on.iter().map(|x| x.to_bits()).collect();
        assert!(
            on == ow64,
            "nq {nq}, nk {nk}, h {h}, d {d}: narrow chunks differ from the wide ones"
        );
    }
}

/// Precision follows the family and the device unless an option or TRACKCRAFT3R_PRECISION
/// names one; f16 where it cannot run is an error.
#[test]
fn precision_by_family_and_device() {
    use wgpu::DeviceType::{Cpu, DiscreteGpu, IntegratedGpu};
    let (gpu_f, cpu_f) = (KernelFamily::Gpu, KernelFamily::Cpu);
    if std::env::var_os(tc3r_gpu::gpu::PRECISION_ENV).is_none() {
        for t in [DiscreteGpu, IntegratedGpu] {
            assert_eq!(Precision::Auto.resolve(gpu_f, t, true).unwrap(), Precision::F16);
            assert_eq!(Precision::Auto.resolve(gpu_f, t, false).unwrap(), Precision::F32);
            assert_eq!(Precision::Auto.resolve(cpu_f, t, true).unwrap(), Precision::F32);
        }
        // A CPU device's f16 is no faster: f32 there even with the GPU family forced.
        assert_eq!(Precision::Auto.resolve(gpu_f, Cpu, true).unwrap(), Precision::F32);
    }
    assert_eq!(
        Precision::F32.resolve(gpu_f, DiscreteGpu, true).unwrap(),
        Precision::F32
    );
    assert_eq!(Precision::F16.resolve(gpu_f, Cpu, true).unwrap(), Precision::F16);
    assert!(Precision::F16.resolve(gpu_f, DiscreteGpu, false).is_err());
    assert!(Precision::F16.resolve(cpu_f, DiscreteGpu, true).is_err());
    assert_eq!("F16".parse::<Precision>().unwrap(), Precision::F16);
    assert!("bf16".parse::<Precision>().is_err());
}

/// The family follows the device type unless an option or TRACKCRAFT3R_KERNELS names one.
#[test]
fn kernel_family_by_device_type_and_option() {
    use wgpu::DeviceType;
    if std::env::var_os(tc3r_gpu::gpu::KERNELS_ENV).is_none() {
        assert_eq!(KernelFamily::Auto.resolve(DeviceType::Cpu).unwrap(), KernelFamily::Cpu);
        for t in [
            DeviceType::DiscreteGpu,
            DeviceType::IntegratedGpu,
            DeviceType::VirtualGpu,
        ] {
            assert_eq!(KernelFamily::Auto.resolve(t).unwrap(), KernelFamily::Gpu);
        }
    }
    assert_eq!(
        KernelFamily::Cpu.resolve(DeviceType::DiscreteGpu).unwrap(),
        KernelFamily::Cpu
    );
    assert_eq!(KernelFamily::Gpu.resolve(DeviceType::Cpu).unwrap(), KernelFamily::Gpu);
}

/// Each family dispatches its own kernels for the ops it owns (so a family whose kernel
/// silently fell back to the other's would fail here, not only run slower).
#[test]
fn each_family_dispatches_its_kernels() {
    // Kernel names are `shader:entry` (`shader (f16):entry` for the f16 variants); the
    // families' entry points differ.
    let f16 = gpu().features().shader_f16;
    for (family, precision, gemm, attention, conv) in [
        (KernelFamily::Cpu, Precision::F32, ":gemm", ":attention", ":conv2d"),
        (
            KernelFamily::Gpu,
            Precision::F32,
            ":gemm_tiled",
            ":attention_tiled",
            ":conv2d_tiled",
        ),
        (
            KernelFamily::Gpu,
            Precision::F16,
            " (f16):gemm_tiled",
            " (f16):attention_tiled",
            " (f16):conv2d_tiled",
        ),
    ] {
        if precision == Precision::F16 && !f16 {
            continue;
        }
        let be = forced(family, precision).expect("a wgpu adapter");
        let x = be.upload(&[1, 40, 2, 32], &vec![0.5; 40 * 64]).unwrap();
        let w = be.upload(&[16, 32], &vec![0.25; 16 * 32]).unwrap();
        be.start_profile().unwrap();
        let y = be
            .linear(
                &tc3r_gpu::TensorLike::reshape(&x, &[80, 32]).unwrap(),
                &w,
                None,
                Act::None,
            )
            .unwrap();
        let o = be.attention(&x, &x, &x, 0.2).unwrap();
        // A 1x1 conv of ones over 40 channels of 0.5 sums to 20 at every pixel.
        let cw = be.upload(&[3, 40, 1, 1], &[1.0; 120]).unwrap();
        let c = be
            .conv2d(
                &tc3r_gpu::TensorLike::reshape(&x, &[1, 40, 8, 8]).unwrap(),
                &cw,
                None,
                1,
                [0; 4],
            )
            .unwrap();
        assert!(be.download(&c).unwrap().iter().all(|&e| (e - 20.0).abs() < 1e-4));
        // Every key equal: the output is v's row, whichever kernel ran.
        assert!(be.download(&o).unwrap().iter().all(|&e| (e - 0.5).abs() < 1e-6));
        assert!(be.download(&y).unwrap().iter().all(|&e| (e - 4.0).abs() < 1e-5));
        let kernels: Vec<String> = be.take_profile().unwrap().into_iter().map(|k| k.kernel).collect();
        for want in [gemm, attention, conv] {
            assert!(
                kernels.iter().any(|k| k.ends_with(want)),
                "{family:?} family, {precision:?}: no {want} among the dispatched kernels {kernels:?}"
            );
        }
    }
}

fn registry(gpu: &GpuBackend, keep: impl Fn(&Case) -> bool) {
    registry_tol(gpu, keep, |c| c.tol);
}

/// The stated error bound of f16 precision (`Precision::F16`): the largest error, relative to
/// the reference's largest magnitude, of a linear layer, convolution or attention whose
/// operands are rounded to f16 and accumulated in f32 (measured at most 3.5e-4 over the
/// registry's and the split registry's cases on lavapipe).
const F16_TOL: f32 = 2e-3;

/// The ops whose operands f16 precision rounds (the LoRA merge keeps f32).
fn f16_op(c: &Case) -> bool {
    matches!(c.op.name(), "linear" | "conv2d" | "attention")
}

/// The registry with each case's tolerance from `tol`.
fn registry_tol(gpu: &GpuBackend, keep: impl Fn(&Case) -> bool, tol: impl Fn(&Case) -> f32) {
    let cases = registry_cases(SEED);
    let refs = registry_references();
    println!(
        "registry: {} cases on {} vs cpu (seed {SEED:#x})",
        cases.len(),
        gpu.name()
    );
    let mut failed = Vec::new();
    for (i, (c, data)) in cases.iter().enumerate() {
        if !keep(c) {
            continue;
        }
        let shapes: Vec<String> = c
            .inputs
            .iter()
            .map(|i| {
                format!(
                    "{:?}{}",
                    i.shape,
                    if i.dtype == DType::F32 {
                        String::new()
                    } else {
                        format!(":{:?}", i.dtype)
                    }
                )
            })
            .collect();
        let t0 = std::time::Instant::now();
        let g = run(gpu, c, data);
        let tg = t0.elapsed();
        let r = &refs[i];
        let (status, err) = match (&g, r) {
            (Ok(g), Ok(r)) => {
                let e = nerr(g, r);
                (if e <= tol(c) { "ok" } else { "FAIL" }, e)
            }
            _ => ("ERROR", f32::INFINITY),
        };
        println!(
            "[{i:3}] {:<20} {:<8} {:?} {:<58} err {err:9.2e} tol {:.0e} gpu {:6.1} ms  {status}",
            c.op.name(),
            c.label,
            c.op,
            shapes.join(" "),
            tol(c),
            tg.as_secs_f64() * 1e3
        );
        if let Err(e) = &g {
            println!("      gpu error: {e}");
        }
        if let Err(e) = r {
            println!("      cpu error: {e}");
        }
        if status != "ok" {
            failed.push(i);
        }
    }
    assert!(failed.is_empty(), "failing cases: {failed:?}");
}

/// A weight blocked at upload reads back as given, and is refused where its layout does not fit
/// (another stride, a reshape, any other op) with a typed error.
#[test]
fn blocked_conv_weight_round_trip_and_misuse() {
    let be = gpu();
    let (o, c) = (11, 5);
    let vals: Vec<f32> = (0..o * c * 9).map(|i| i as f32 * 0.25 - 7.0).collect();
    for dt in [DType::F32, DType::F16, DType::BF16] {
        let bytes = encode(dt, &vals);
        let w = be.upload_conv2d_weight(&[o, c, 3, 3], dt, &bytes, 1).unwrap();
        assert!(w.is_conv3x3_blocked());
        assert_eq!(
            be.download(&w).unwrap(),
            tc3r_dtype::to_f32_vec(dt, &bytes).unwrap(),
            "{dt:?}"
        );
        // Blocked for 3x3 at stride 1 or 2: the same layout serves both, any other stride is
        // refused.
        let x = be.upload(&[1, c, 4, 4], &vec![1.0; c * 16]).unwrap();
        assert!(be.conv2d(&x, &w, None, 2, [0, 1, 0, 1]).is_ok());
        assert!(matches!(
            be.conv2d(&x, &w, None, 3, [0, 1, 0, 1]),
            Err(tc3r_gpu::Error::Invalid { op: "conv2d", .. })
        ));
        assert!(matches!(
            tc3r_gpu::TensorLike::reshape(&w, &[o, c * 9]),
            Err(tc3r_gpu::Error::Invalid { .. })
        ));
        let w2 = be
            .upload_conv2d_weight(&[9, 1, 3, 3], DType::F32, &encode(DType::F32, &[0.5; 81]), 1)
            .unwrap();
        assert!(matches!(
            be.unary(&w2, Unary::Silu),
            Err(tc3r_gpu::Error::Invalid { .. })
        ));
    }
    // Stride 2 is blocked too; other strides and kernels are stored as given.
    let w = be
        .upload_conv2d_weight(&[4, 2, 3, 3], DType::F32, &encode(DType::F32, &[0.5; 72]), 2)
        .unwrap();
    assert!(w.is_conv3x3_blocked());
    let w = be
        .upload_conv2d_weight(&[4, 2, 3, 3], DType::F32, &encode(DType::F32, &[0.5; 72]), 3)
        .unwrap();
    assert!(!w.is_conv3x3_blocked());
    let cpu = CpuBackend::new();
    let w = cpu
        .upload_conv2d_weight(&[4, 2, 3, 3], DType::F32, &encode(DType::F32, &[0.5; 72]), 1)
        .unwrap();
    assert_eq!(cpu.download(&w).unwrap(), vec![0.5; 72]);
}

/// Binding window of the split-path registry: small enough that every case's activations
/// exceed it (its weights still fit). Each family's split cases are in its module
/// (`split_cases`: cases whose activations exceed this window).
const SPLIT_WINDOW: u64 = 8192;

/// The seeds of the registry's and the split registry's inputs.
const SEED: u64 = 0x7c3a_2025;
const SPLIT_SEED: u64 = 0x5b11_7000;

/// The split paths: under a binding window of [`SPLIT_WINDOW`] bytes every case runs in
/// more dispatches than without it (counted by the profiler), matches the CPU reference
/// within its tolerance, and matches the unsplit run (bit for bit where the split keeps the
/// summation order).
#[test]
fn ops_registry_split() {
    split_registry(gpu);
}

/// The split paths of the GPU kernel family, forced on this device: its tiled GEMM and
/// attention under the same windows and checks.
#[test]
fn ops_registry_split_gpu_family() {
    split_registry(|| {
        let be = forced(KernelFamily::Gpu, Precision::Auto).expect("a wgpu adapter");
        assert_eq!(be.kernel_family(), KernelFamily::Gpu);
        be
    });
}

fn split_registry(make: impl Fn() -> GpuBackend) {
    split_registry_tol(make, |c| c.tol);
}

fn split_registry_tol(make: impl Fn() -> GpuBackend, tol: impl Fn(&Case) -> f32) {
    let whole = make();
    let split = make().with_binding_limit(SPLIT_WINDOW);
    assert_eq!(split.max_binding_bytes(), SPLIT_WINDOW);
    let refs = split_references();
    let mut failed = Vec::new();
    let calls = |be: &GpuBackend, c: &Case, data: &[Vec<u8>]| {
        be.start_profile().unwrap();
        let r = run(be, c, data).map_err(|e| e.to_string());
        let n: u64 = be.take_profile().unwrap().iter().map(|k| k.calls).sum();
        (r, n)
    };
    for (i, (c, exact, data)) in split_registry_cases(SPLIT_SEED).iter().enumerate() {
        let (u, nu) = calls(&whole, c, data);
        let (s, ns) = calls(&split, c, data);
        let r = &refs[i];
        let (status, err, diff) = match (&u, &s, r) {
            (Ok(u), Ok(s), Ok(r)) => {
                let e = nerr(s, r);
                let d = nerr(s, u);
                let ok = e <= tol(c) && ns > nu && (!exact || s == u);
                (if ok { "ok" } else { "FAIL" }, e, d)
            }
            _ => ("ERROR", f32::INFINITY, f32::INFINITY),
        };
        let shapes: Vec<String> = c.inputs.iter().map(|i| format!("{:?}", i.shape)).collect();
        println!(
            "[{i:3}] {:<20} {:<46} err {err:9.2e} tol {:.0e} vs unsplit {diff:9.2e}{} dispatches {nu} -> {ns}  {status}",
            c.op.name(),
            shapes.join(" "),
            tol(c),
            if *exact { " (exact)" } else { "" },
        );
        for e in [&u, &s, r].into_iter().filter_map(|x| x.as_ref().err()) {
            println!("      error: {e}");
        }
        if status != "ok" {
            failed.push(i);
        }
    }
    assert!(failed.is_empty(), "failing split cases: {failed:?}");
}
