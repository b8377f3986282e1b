//! Error paths and memory behaviour of the wgpu backend.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use tc3r_gpu::cpu::CpuBackend;
use tc3r_gpu::gpu::{GpuBackend, GpuOptions};
use tc3r_gpu::{Act, Backend, DType, Error, TensorLike};

fn gpu() -> GpuBackend {
    GpuBackend::new(GpuOptions::default()).expect("a wgpu adapter (set TRACKCRAFT3R_ADAPTER to pick one)")
}

fn rand_vec(rng: &mut ChaCha8Rng, n: usize) -> Vec<f32> {
    (0..n).map(|_| rng.gen_range(-1.0f32..=1.0)).collect()
}

#[test]
fn unknown_adapter_name_is_no_adapter() {
    let opts = GpuOptions {
        adapter: Some("no-such-adapter-xyz".into()),
        ..Default::default()
    };
    match GpuBackend::new(opts) {
        Err(Error::NoAdapter { detail }) => {
            println!("NoAdapter: {detail}");
            assert!(detail.contains("no-such-adapter-xyz"), "{detail}");
            assert!(detail.contains("adapters present"), "{detail}");
        }
        Err(e) => panic!("expected NoAdapter, got {e}"),
        Ok(_) => panic!("expected NoAdapter, got a backend"),
    }
}

#[test]
fn shape_mismatch_names_op_and_shapes() {
    let be = gpu();
    let x = be.upload(&[3, 5], &[0.0; 15]).unwrap();
    let w = be.upload(&[4, 6], &[0.0; 24]).unwrap();
    let e = be.linear(&x, &w, None, Act::None).unwrap_err();
    let msg = e.to_string();
    println!("{msg}");
    assert!(matches!(e, Error::Shape { op: "linear", .. }), "{msg}");
    assert!(msg.contains("[3, 5]") && msg.contains("[4, 6]"), "{msg}");

    let a = be.upload(&[2, 3], &[0.0; 6]).unwrap();
    let b = be.upload(&[3, 2], &[0.0; 6]).unwrap();
    let e = be.binary(&a, &b, tc3r_gpu::Binary::Add).unwrap_err();
    assert!(matches!(e, Error::Shape { op: "binary", .. }), "{e}");
    assert!(
        e.to_string().contains("[2, 3]") && e.to_string().contains("[3, 2]"),
        "{e}"
    );

    let q = be.upload(&[1, 4, 1, 8], &[0.0; 32]).unwrap();
    let k = be.upload(&[1, 4, 1, 6], &[0.0; 24]).unwrap();
    let e = be.attention(&q, &k, &k, 1.0).unwrap_err();
    assert!(matches!(e, Error::Shape { op: "attention", .. }), "{e}");

    let e = be.permute(&a, &[0, 0]).unwrap_err();
    assert!(matches!(e, Error::Shape { op: "permute", .. }), "{e}");
    let e = be.slice(&a, 1, 2, 5).unwrap_err();
    assert!(matches!(e, Error::Shape { op: "slice", .. }), "{e}");
    let e = be.reshape_check(&a);
    assert!(e.is_err());

    // f16 operands are refused where only f32 is accepted
    let h = be.upload_raw(&[2, 3], DType::F16, &[0u8; 12]).unwrap();
    let e = be.unary(&h, tc3r_gpu::Unary::Silu).unwrap_err();
    assert!(matches!(e, Error::DType { op: "unary", .. }), "{e}");
    // byte count must match the shape
    assert!(be.upload_raw(&[2, 3], DType::BF16, &[0u8; 10]).is_err());
}

#[test]
fn dtypes_a_backend_cannot_hold_are_typed_errors() {
    fn refuses<B: Backend>(be: &B) {
        for dt in [DType::I64, DType::U8, DType::Bool, DType::F64] {
            let bytes = vec![0u8; 6 * dt.size()];
            let e = be.upload_raw(&[2, 3], dt, &bytes).unwrap_err();
            assert!(
                matches!(e, Error::DType { op: "upload_raw", dtype, .. } if dtype == dt),
                "{}: {e}",
                be.name()
            );
            let w = vec![0u8; 9 * dt.size()];
            let e = be.upload_conv2d_weight(&[1, 1, 3, 3], dt, &w, 1);
            assert!(matches!(e, Err(Error::DType { .. })), "{}: {e:?}", be.name());
        }
    }
    refuses(&CpuBackend::new());
    refuses(&gpu());
}

trait ReshapeCheck {
    fn reshape_check(&self, t: &tc3r_gpu::gpu::GpuTensor) -> tc3r_gpu::Result<()>;
}

impl ReshapeCheck for GpuBackend {
    fn reshape_check(&self, t: &tc3r_gpu::gpu::GpuTensor) -> tc3r_gpu::Result<()> {
        t.reshape(&[7]).map(|_| ())
    }
}

#[test]
fn oversized_buffer_is_too_large() {
    let be = gpu();
    let limit = be.max_tensor_bytes();
    println!(
        "largest buffer {limit} bytes, binding window {} bytes",
        be.max_binding_bytes()
    );
    let n = (limit / 4 + 1) as usize;
    match be.upload(&[n], &[]) {
        Err(Error::TooLarge {
            op, bytes, limit: l, ..
        }) => {
            assert_eq!(op, "upload");
            assert!(bytes > l);
        }
        other => panic!("expected TooLarge, got {other:?}"),
    }
    match be.timestep_embedding(0.0, 2 * n.div_ceil(2)) {
        Err(Error::TooLarge {
            op: "timestep_embedding",
            ..
        }) => {}
        other => panic!("expected TooLarge, got {other:?}"),
    }
    // an op whose output alone exceeds the limit: [n/16 + 1, 16] = x [.., 1] * w [16, 1]
    let x = be.upload(&[4, 1], &[1.0; 4]).unwrap().reshape(&[4, 1]).unwrap();
    let w = be.upload(&[16, 1], &[1.0; 16]).unwrap();
    assert!(be.linear(&x, &w, None, Act::None).is_ok());
    assert!(be.memory().0 < limit);
}

/// A weight must fit one binding window (ops split only their activations): under a small
/// window a linear layer whose weight exceeds it fails with a typed error naming the op and
/// the weight's shape, while one whose activations exceed it splits and succeeds.
#[test]
fn weight_beyond_the_binding_window_is_too_large() {
    let be = gpu().with_binding_limit(4096);
    let x = be.upload(&[4, 64], &[0.5; 256]).unwrap();
    let w = be.upload(&[32, 64], &[0.25; 2048]).unwrap();
    match be.linear(&x, &w, None, Act::None) {
        Err(Error::TooLarge {
            op: "linear", shape, ..
        }) => assert_eq!(shape, vec![32, 64]),
        other => panic!("expected TooLarge for the weight, got {other:?}"),
    }
    let x = be.upload(&[200, 8], &[0.5; 1600]).unwrap();
    let w = be.upload(&[16, 8], &[0.25; 128]).unwrap();
    let y = be.download(&be.linear(&x, &w, None, Act::None).unwrap()).unwrap();
    assert!(y.iter().all(|&v| v == 1.0), "split linear result");
}

/// The profiler counts every dispatch under its op and kernel, changes no result, and stops
/// when its times are taken.
#[test]
fn profile_counts_dispatches_per_kernel() {
    let be = gpu();
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let x = be.upload(&[37, 48], &rand_vec(&mut rng, 37 * 48)).unwrap();
    let w = be.upload(&[29, 48], &rand_vec(&mut rng, 29 * 48)).unwrap();
    let q = be.upload(&[1, 20, 2, 8], &rand_vec(&mut rng, 320)).unwrap();
    let plain = be.download(&be.linear(&x, &w, None, Act::Gelu).unwrap()).unwrap();
    assert!(be.take_profile().unwrap().is_empty(), "no profile before start_profile");

    be.start_profile().unwrap();
    let y1 = be.linear(&x, &w, None, Act::Gelu).unwrap();
    let _y2 = be.linear(&x, &w, None, Act::None).unwrap();
    let _a = be.attention(&q, &q, &q, 0.35).unwrap();
    let profiled = be.download(&y1).unwrap();
    let detailed = be.take_profile().unwrap();
    println!("{detailed:#?}");
    // The two linear calls differ in their activation constant: one entry each in the
    // detailed profile, one summed entry per kernel.
    let linears: Vec<_> = detailed.iter().filter(|k| k.op == "linear").collect();
    assert_eq!(linears.len(), 2, "{linears:?}");
    assert!(
        linears.iter().all(|k| k.detail.contains("k=48")),
        "the shape in the detail: {linears:?}"
    );
    assert_ne!(linears[0].detail, linears[1].detail);
    let times = tc3r_gpu::gpu::KernelTime::per_kernel(&detailed);
    assert_eq!(plain, profiled, "profiling changed a result");
    let linear = times.iter().find(|k| k.op == "linear").expect("a linear entry");
    assert_eq!(linear.calls, 2);
    assert!(linear.kernel.starts_with("gemm.wgsl+"), "{}", linear.kernel);
    let attn = times.iter().find(|k| k.op == "attention").expect("an attention entry");
    assert_eq!(attn.calls, 1);
    assert_eq!(times.len(), 2, "only the dispatched kernels: {times:?}");
    assert!(times.iter().all(|k| k.seconds > 0.0));
    assert!(times.windows(2).all(|p| p[0].seconds >= p[1].seconds), "longest first");

    // Stopped: later dispatches are not recorded.
    let _y3 = be.linear(&x, &w, None, Act::None).unwrap();
    be.sync().unwrap();
    assert!(be.take_profile().unwrap().is_empty());
}

#[test]
fn pool_reuses_freed_buffers() {
    let be = gpu();
    let x = be.upload(&[1000], &[1.0; 1000]).unwrap();
    let (cur0, _) = be.memory();
    for _ in 0..10 {
        let y = be.unary(&x, tc3r_gpu::Unary::Silu).unwrap();
        drop(y);
    }
    let y = be.unary(&x, tc3r_gpu::Unary::Sigmoid).unwrap();
    let (cur, peak) = be.memory();
    assert!(
        cur <= 2 * cur0 && peak <= 2 * cur0 + 64,
        "current {cur} peak {peak} base {cur0}"
    );
    let v = be.download(&y).unwrap();
    assert!((v[0] - 1.0 / (1.0 + (-1.0f32).exp())).abs() < 1e-6);
    // upload into a recycled buffer must not overtake recorded reads of its previous tenant
    let a = be.upload(&[256], &[2.0; 256]).unwrap();
    let b = be.unary(&a, tc3r_gpu::Unary::Sigmoid).unwrap();
    drop(a);
    let c = be.upload(&[256], &[-5.0; 256]).unwrap();
    let vb = be.download(&b).unwrap();
    let vc = be.download(&c).unwrap();
    assert!((vb[0] - 1.0 / (1.0 + (-2.0f32).exp())).abs() < 1e-6, "{}", vb[0]);
    assert_eq!(vc[0], -5.0);
}

#[test]
fn attention_4096_tokens_head_dim_128() {
    let (n, d) = (4096usize, 128usize);
    let mut rng = ChaCha8Rng::seed_from_u64(4096);
    let q = rand_vec(&mut rng, n * d);
    let k = rand_vec(&mut rng, n * d);
    let v = rand_vec(&mut rng, n * d);
    let shape = [1, n, 1, d];
    let scale = 1.0 / (d as f32).sqrt();

    let be = gpu();
    let t0 = std::time::Instant::now();
    let (qg, kg, vg) = (
        be.upload(&shape, &q).unwrap(),
        be.upload(&shape, &k).unwrap(),
        be.upload(&shape, &v).unwrap(),
    );
    let og = be.attention(&qg, &kg, &vg, scale).unwrap();
    let g = be.download(&og).unwrap();
    let tg = t0.elapsed();
    let (_, peak) = be.memory();

    // The reference on 64 of the query rows (row 65 i, so every position in a block of 64, the
    // first and the last row among them), over all the keys: a row's output depends only on
    // that row and every key, so these check the same sums as all 4096 at 1/64 of the
    // reference's cost.
    let rows: Vec<usize> = (0..64).map(|i| 65 * i).collect();
    let pick = |x: &[f32]| -> Vec<f32> { rows.iter().flat_map(|&r| x[r * d..(r + 1) * d].to_vec()).collect() };
    let cpu = CpuBackend::new();
    let t1 = std::time::Instant::now();
    let (qc, kc, vc) = (
        cpu.upload(&[1, rows.len(), 1, d], &pick(&q)).unwrap(),
        cpu.upload(&shape, &k).unwrap(),
        cpu.upload(&shape, &v).unwrap(),
    );
    let r = cpu.download(&cpu.attention(&qc, &kc, &vc, scale).unwrap()).unwrap();
    let tc = t1.elapsed();

    let g = pick(&g);
    let maxb = r.iter().fold(0.0f32, |m, x| m.max(x.abs()));
    let err = g.iter().zip(&r).fold(0.0f32, |m, (a, b)| m.max((a - b).abs())) / maxb.max(1e-6);
    let scores = (n * n * 4) as u64;
    println!("attention N={n} d={d}: err {err:.2e} on {} rows, gpu {tg:?}, cpu {tc:?} (those rows), gpu peak {peak} bytes (an N x N buffer is {scores})", rows.len());
    assert!(err < 1e-4, "normalized error {err}");
    // q, k, v and the output (2 MiB each) and nothing of the N x N scores
    assert!(
        peak <= 5 * (n * d * 4) as u64 && peak < scores / 4,
        "peak {peak} bytes is not far below {scores}"
    );
}

fn host_device(limits: wgpu::Limits) -> Option<(wgpu::Device, wgpu::Queue, wgpu::AdapterInfo)> {
    let instance = wgpu::Instance::new(wgpu::InstanceDescriptor {
        backends: wgpu::Backends::VULKAN,
        ..wgpu::InstanceDescriptor::new_without_display_handle()
    });
    let adapter = pollster::block_on(instance.request_adapter(&wgpu::RequestAdapterOptions::default())).ok()?;
    let info = adapter.get_info();
    let (device, queue) = pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
        required_limits: limits,
        ..Default::default()
    }))
    .ok()?;
    Some((device, queue, info))
}

#[test]
fn from_device_checks_limits_and_shares_the_device() {
    // a device with WebGPU-downlevel limits lacks what the kernels need
    let (device, queue, info) = host_device(wgpu::Limits::downlevel_defaults()).expect("host device");
    match GpuBackend::from_device(device, queue, info) {
        Err(Error::Device(msg)) => {
            println!("{msg}");
            assert!(msg.contains("max_storage_buffers_per_shader_stage"), "{msg}");
        }
        Err(e) => panic!("expected Error::Device, got {e}"),
        Ok(_) => panic!("expected Error::Device for a downlevel device"),
    }
    // with the advertised requirements it works
    let (device, queue, info) = host_device(GpuBackend::required_limits()).expect("host device");
    let be = GpuBackend::from_device(device, queue, info).expect("shared device");
    let x = be.upload(&[2, 2], &[1.0, 2.0, 3.0, 4.0]).unwrap();
    let y = be.binary(&x, &x, tc3r_gpu::Binary::Mul).unwrap();
    assert_eq!(be.download(&y).unwrap(), vec![1.0, 4.0, 9.0, 16.0]);
}

/// rope2d and resize_bilinear refuse what does not fit them with errors naming the op, on the
/// wgpu backend and the CPU reference alike.
#[test]
fn rope2d_and_resize_refuse_bad_operands() {
    fn check<B: Backend>(be: &B) {
        let x = be.upload(&[3, 2, 8], &[0.0; 48]).unwrap();
        let pos = be.upload(&[3, 2], &[0.0; 6]).unwrap();
        assert!(be.rope2d(&x, &pos, 100.0).is_ok());
        let bad_pos = be.upload(&[3, 3], &[0.0; 9]).unwrap();
        let e = be.rope2d(&x, &bad_pos, 100.0).unwrap_err();
        assert!(matches!(e, Error::Shape { op: "rope2d", .. }), "{e}");
        assert!(e.to_string().contains("[3, 3]"), "{e}");
        let x6 = be.upload(&[3, 1, 6], &[0.0; 18]).unwrap();
        let e = be.rope2d(&x6, &pos, 100.0).unwrap_err();
        assert!(matches!(e, Error::Shape { op: "rope2d", .. }), "{e}");
        let e = be.rope2d(&x, &pos, 0.0).unwrap_err();
        assert!(matches!(e, Error::Invalid { op: "rope2d", .. }), "{e}");
        let h = be.upload_raw(&[3, 2, 8], DType::F16, &[0u8; 96]).unwrap();
        assert!(matches!(
            be.rope2d(&h, &pos, 100.0),
            Err(Error::DType { op: "rope2d", .. })
        ));

        let img = be.upload(&[1, 2, 3, 4], &[0.0; 24]).unwrap();
        assert_eq!(be.resize_bilinear(&img, 5, 7).unwrap().shape(), [1, 2, 5, 7]);
        let e = be.resize_bilinear(&img, 0, 7).unwrap_err();
        assert!(
            matches!(
                e,
                Error::Shape {
                    op: "resize_bilinear",
                    ..
                }
            ),
            "{e}"
        );
        let e = be.resize_bilinear(&x, 4, 4).unwrap_err();
        assert!(
            matches!(
                e,
                Error::Shape {
                    op: "resize_bilinear",
                    ..
                }
            ),
            "{e}"
        );
    }
    check(&gpu());
    check(&CpuBackend::new());
}
