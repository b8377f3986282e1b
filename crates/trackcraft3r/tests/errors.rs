//! Every bad input to the public API returns a typed error and never panics.

use crate::common;

use common::{golden, host_device, tiny};
use trackcraft3r::internals::checkpoint::CheckpointError;
use trackcraft3r::internals::weights::WeightsError;
use trackcraft3r::{Clip, ClipError, Device, Error, Extrinsics, TrackOptions, Tracker};

const I4: [[f64; 4]; 4] = [[1., 0., 0., 0.], [0., 1., 0., 0.], [0., 0., 1., 0.], [0., 0., 0., 1.]];
const K: [f64; 4] = [40.0, 40.0, 16.0, 8.0];

/// A valid 2-frame 16x32 clip, built from parts that tests then break one at a time.
struct Parts {
    rgb: Vec<u8>,
    shape: [usize; 3],
    depth: Vec<f32>,
    k: [f64; 4],
    ext: Vec<[[f64; 4]; 4]>,
}

fn parts() -> Parts {
    let (t, h, w) = (2, 16, 32);
    Parts {
        rgb: vec![128; t * h * w * 3],
        shape: [t, h, w],
        depth: vec![2.0; t * h * w],
        k: K,
        ext: vec![I4; t],
    }
}

fn build(p: Parts) -> Result<Clip, Error> {
    Ok(Clip::new(
        p.rgb,
        p.shape,
        p.depth,
        p.k,
        p.ext,
        Extrinsics::WorldToCamera,
    )?)
}

fn input_err(r: Result<Clip, Error>, needle: &str) {
    match r {
        Err(Error::Clip(e)) => {
            let m = e.to_string();
            assert!(m.contains(needle), "`{m}` should mention `{needle}`")
        }
        other => panic!("expected Error::Clip about {needle}, got {other:?}"),
    }
}

#[test]
fn valid_parts_make_a_clip() {
    let c = build(parts()).unwrap();
    assert_eq!((c.frames, c.height, c.width), (2, 16, 32));
}

#[test]
fn wrong_rgb_buffer_size() {
    let mut p = parts();
    p.rgb.pop();
    input_err(build(p), "rgb holds");
}

#[test]
fn wrong_depth_buffer_size() {
    let mut p = parts();
    p.depth.truncate(16 * 32 + 5);
    input_err(build(p), "depth holds");
}

#[test]
fn zero_frames() {
    let p = Parts {
        rgb: vec![],
        shape: [0, 16, 32],
        depth: vec![],
        k: K,
        ext: vec![],
    };
    input_err(build(p), "empty clip");
}

#[test]
fn wrong_extrinsics_count() {
    let mut p = parts();
    p.ext.pop();
    input_err(build(p), "extrinsics for 2 frames");
}

#[test]
fn non_rigid_extrinsics() {
    let mut p = parts();
    p.ext[1][0][0] = 2.0; // a scale, not a rotation
    input_err(build(p), "not a rigid transform");
    let mut p = parts();
    p.ext[1][3] = [0.0, 0.0, 1.0, 1.0];
    input_err(build(p), "last row");
    let mut p = parts();
    p.ext[0][1][3] = f64::NAN;
    input_err(build(p), "non-finite");
    let mut p = parts();
    p.ext[1][2][2] = -1.0; // a reflection
    input_err(build(p), "not a rigid transform");
}

#[test]
fn bad_intrinsics() {
    for k in [
        [0.0, 40.0, 16.0, 8.0],
        [40.0, -1.0, 16.0, 8.0],
        [f64::NAN, 40.0, 16.0, 8.0],
    ] {
        let mut p = parts();
        p.k = k;
        input_err(build(p), "focal lengths");
    }
    let mut p = parts();
    p.k = [40.0, 40.0, 320.0, 8.0]; // intrinsics of a larger image
    input_err(build(p), "principal point");
}

#[test]
fn no_valid_depth() {
    let mut p = parts();
    p.depth.iter_mut().for_each(|d| *d = f32::NAN);
    input_err(build(p), "no valid depth");
}

#[test]
fn unknown_extrinsics_convention() {
    assert!(matches!(
        "sideways".parse::<Extrinsics>(),
        Err(ClipError::Convention { .. })
    ));
    assert_eq!("c2w".parse::<Extrinsics>().unwrap(), Extrinsics::CameraToWorld);
}

#[test]
fn missing_input_file() {
    assert!(matches!(
        Clip::from_npz(golden().join("absent.npz")),
        Err(ClipError::Io(_))
    ));
}

#[test]
fn missing_weight_files() {
    let r = tiny(Device::Cpu).base(golden().join("absent.safetensors")).build();
    assert!(
        matches!(r, Err(Error::Weights(CheckpointError::Files(WeightsError::Io { .. })))),
        "{:?}",
        r.err()
    );
    let r = tiny(Device::Cpu)
        .null_context(golden().join("absent.safetensors"))
        .build();
    assert!(
        matches!(r, Err(Error::Weights(CheckpointError::Files(WeightsError::Io { .. })))),
        "{:?}",
        r.err()
    );
    let r = tiny(Device::Cpu).config(golden().join("absent.json")).build();
    assert!(matches!(r, Err(Error::Weights(_))), "{:?}", r.err());
}

#[test]
fn missing_builder_sources() {
    let r = Tracker::builder().device(Device::Cpu).build();
    match r {
        Err(Error::Input(m)) => assert!(m.contains("base"), "{m}"),
        other => panic!("{:?}", other.err()),
    }
    let g = golden();
    let r = Tracker::builder()
        .base(g.join("base_dit.safetensors"))
        .checkpoint(g.join("trackcraft3r.safetensors"))
        .device(Device::Cpu)
        .build();
    assert!(
        matches!(r, Err(Error::Input(ref m)) if m.contains("null context")),
        "{:?}",
        r.err()
    );
}

#[test]
fn truncated_or_garbage_weight_bytes() {
    let mut bytes = std::fs::read(golden().join("trackcraft3r.safetensors")).unwrap();
    bytes.truncate(bytes.len() / 2);
    let r = tiny(Device::Cpu).checkpoint_bytes(bytes).build();
    assert!(
        matches!(
            r,
            Err(Error::Weights(CheckpointError::Files(
                WeightsError::InvalidSafetensors { .. }
            )))
        ),
        "{:?}",
        r.err()
    );
    let r = tiny(Device::Cpu).base_bytes(b"not a safetensors file".to_vec()).build();
    assert!(matches!(r, Err(Error::Weights(_))), "{:?}", r.err());
    let r = tiny(Device::Cpu).config_json("{ not json").build();
    assert!(matches!(r, Err(Error::Weights(_))), "{:?}", r.err());
}

fn null_context_bytes(shape: &[usize]) -> Vec<u8> {
    let n: usize = shape.iter().product();
    let data: Vec<u8> = vec![0u8; n * 4];
    let view = safetensors::tensor::TensorView::new(safetensors::Dtype::F32, shape.to_vec(), &data).unwrap();
    safetensors::serialize([("null_context", view)], None).unwrap()
}

#[test]
fn wrong_null_context_shape() {
    // The tiny model's text_dim is 32.
    for shape in [vec![4, 7], vec![4, 2, 16], vec![0, 32]] {
        let r = tiny(Device::Cpu).null_context_bytes(null_context_bytes(&shape)).build();
        match r {
            Err(Error::Input(m)) => assert!(m.contains("null_context has shape"), "{m}"),
            other => panic!("{shape:?}: {:?}", other.err()),
        }
    }
    // A file without the tensor.
    let r = tiny(Device::Cpu)
        .null_context(golden().join("base_dit.safetensors"))
        .build();
    assert!(
        matches!(r, Err(Error::Input(ref m)) if m.contains("no `null_context`")),
        "{:?}",
        r.err()
    );
    // The right shape loads.
    tiny(Device::Cpu)
        .null_context_bytes(null_context_bytes(&[4, 32]))
        .build()
        .unwrap();
}

#[test]
fn odd_model_resolution_and_bad_runs() {
    let tracker = tiny(Device::Cpu).build().unwrap();
    let clip = Clip::from_npz(golden().join("input.npz")).unwrap();
    for (h, w) in [(60, 96), (64, 0), (64, 100)] {
        let opts = TrackOptions {
            height: Some(h),
            width: Some(w),
            ..Default::default()
        };
        let r = tracker.track(&clip, &opts);
        assert!(
            matches!(r, Err(Error::Input(ref m)) if m.contains("multiples of 16")),
            "{:?}",
            r.err()
        );
    }
    for runs in [vec![vec![1, 2]], vec![vec![0, 1, 2]], vec![vec![0, 9]]] {
        let opts = TrackOptions {
            runs: Some(runs.clone()),
            ..Default::default()
        };
        let r = tracker.track(&clip, &opts);
        assert!(matches!(r, Err(Error::Input(_))), "{runs:?}: {:?}", r.err());
    }
    let opts = TrackOptions {
        interleave_stride: Some(0),
        ..Default::default()
    };
    assert!(matches!(tracker.track(&clip, &opts), Err(Error::Input(_))));
}

#[test]
fn memory_budget_too_small_fails_before_tracking() {
    let tracker = tiny(Device::Cpu).build().unwrap();
    let clip = Clip::from_npz(golden().join("input.npz")).unwrap();
    let opts = TrackOptions {
        max_memory: Some(1 << 10),
        ..Default::default()
    };
    match tracker.track(&clip, &opts) {
        Err(Error::Track(e @ tc3r_track::TrackError::Memory { .. })) => {
            let m = e.to_string();
            assert!(m.contains("budget of 0 MiB") && m.contains("1 frame per pass"), "{m}");
        }
        r => panic!("expected a memory error, got {:?}", r.err()),
    }
}

#[test]
fn bad_queries_and_projections() {
    let tracker = tiny(Device::Cpu).build().unwrap();
    let clip = Clip::from_npz(golden().join("input.npz")).unwrap();
    let t = tracker.track(&clip, &TrackOptions::default()).unwrap();
    assert!(t.query(96, 0).is_none());
    assert!(t.query(0, 64).is_none());
    assert!(matches!(t.queries(&[(0, 0), (96, 3)]), Err(Error::Input(ref m)) if m.contains("(u 96, v 3)")));
    assert!(matches!(t.sample_grid(0), Err(Error::Input(_))));
    assert_eq!(t.sample_grid(1000).unwrap().uv, vec![(0, 0)]);
    assert!(t.project([0.0, 0.0, 1.0], t.frames).is_none());
    assert!(t.project([0.0, 0.0, -1.0], 0).is_none());
}

#[test]
fn shared_device_with_too_low_limits_names_them() {
    let (device, queue, info) = host_device(wgpu::Limits {
        max_storage_buffers_per_shader_stage: 4,
        ..wgpu::Limits::downlevel_defaults()
    });
    let r = tiny(Device::shared(device, queue, info)).build();
    match r {
        Err(e @ Error::Backend(_)) => {
            let m = e.to_string();
            assert!(m.contains("max_storage_buffers_per_shader_stage 4 < 6"), "{m}");
            assert!(m.contains("required_limits"), "{m}");
        }
        other => panic!("{:?}", other.err()),
    }
}

#[test]
fn no_matching_adapter() {
    let r = tiny(Device::Gpu(trackcraft3r::internals::gpu::gpu::GpuOptions {
        adapter: Some("no such adapter 7f3a".into()),
        ..Default::default()
    }))
    .build();
    assert!(matches!(r, Err(Error::Backend(_))), "{:?}", r.err());
}
