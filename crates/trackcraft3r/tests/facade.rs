//! The embedding API end to end on the golden tiny case: a host-owned device, in-memory
//! weights, sparse queries, projection, cancellation and concurrent calls.

use crate::common;

use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};

use common::{abs_err, expected, golden, host_device, nmse, rel_err, tiny};
use trackcraft3r::{CancelToken, Clip, Device, Error, TrackOptions, Tracker, Tracks};

fn clip() -> Clip {
    Clip::from_npz(golden().join("input.npz")).unwrap()
}

fn check_golden(t: &Tracks) {
    let tr = rel_err(&t.track_map, &expected("track_map"));
    let vis = abs_err(&t.visibility, &expected("visibility"));
    assert!(tr <= 1e-5, "track_map relative error {tr:e}");
    assert!(vis <= 1e-5, "visibility error {vis:e}");
    for name in ["track_map", "visibility"] {
        let got = if name == "track_map" {
            &t.track_map
        } else {
            &t.visibility
        };
        let e = nmse(got, &expected(name));
        assert!(e <= 1e-10, "{name}: NMSE {e:e}");
    }
}

/// The released dtype through the library: golden/tiny with every model tensor in bf16.
#[test]
fn bf16_checkpoint_matches_its_golden() {
    let g = golden().with_file_name("tiny_bf16");
    let tracker = Tracker::builder()
        .base(g.join("base_dit.safetensors"))
        .checkpoint(g.join("trackcraft3r.safetensors"))
        .null_context(g.join("null_context.safetensors"))
        .config(g.join("config.json"))
        .build()
        .unwrap();
    let t = tracker
        .track(&Clip::from_npz(g.join("input.npz")).unwrap(), &TrackOptions::default())
        .unwrap();
    let want = |n: &str| {
        let f = trackcraft3r::internals::weights::TensorFile::open(g.join("expected.safetensors")).unwrap();
        f.tensor(n).unwrap().to_f32_vec().unwrap()
    };
    let tr = rel_err(&t.track_map, &want("track_map"));
    let vis = abs_err(&t.visibility, &want("visibility"));
    assert!(tr <= 1e-5 && vis <= 1e-5, "track_map {tr:e}, visibility {vis:e}");
}

#[test]
fn tracker_and_values_are_send_and_sync() {
    fn send_sync<T: Send + Sync>() {}
    send_sync::<Tracker>();
    send_sync::<Clip>();
    send_sync::<Tracks>();
    send_sync::<TrackOptions>();
    send_sync::<CancelToken>();
    send_sync::<Error>();
    fn send<T: Send>() {}
    send::<Device>();
    send::<trackcraft3r::TrackerBuilder>();
}

/// The done-when check: the host creates its own wgpu device and the facade tracks on it.
#[test]
fn host_owned_device_matches_golden() {
    let (device, queue, info) = host_device(Tracker::required_limits());
    let tracker = tiny(Device::shared(device.clone(), queue.clone(), info.clone()))
        .build()
        .unwrap();
    let (name, _, _) = tracker.device_info();
    assert!(name.contains(&info.name), "{name} vs {}", info.name);
    let (d, _) = tracker.wgpu_device().expect("a GPU tracker exposes its device");
    assert_eq!(d, device, "the tracker runs on the host's device");
    let t = tracker.track(&clip(), &TrackOptions::default()).unwrap();
    check_golden(&t);
    assert_eq!(t.frame_indices, (0..t.frames).collect::<Vec<_>>());
    assert_eq!(t.runs, vec![vec![0, 1, 2, 3, 4]]);

    // Sparse queries on the official 4-pixel grid.
    let q = t.sample_grid(4).unwrap();
    let uv = expected("query_uv");
    assert_eq!(q.uv.len() * 2, uv.len());
    for (i, &(u, v)) in q.uv.iter().enumerate() {
        assert_eq!((u as f32, v as f32), (uv[2 * i], uv[2 * i + 1]));
    }
    let flat: Vec<f32> = q.points.iter().flatten().copied().collect();
    let e = rel_err(&flat, &expected("query_tracks"));
    assert!(e <= 1e-3, "query tracks {e:e}");
    let one = t.queries(&[(10, 20)]).unwrap();
    assert_eq!(one.points, t.query(10, 20).unwrap());
    assert_eq!(one.point(3, 0), Some(t.query(10, 20).unwrap()[3]));
    assert_eq!(one.point(5, 0), None);
    let hw = t.height * t.width;
    assert_eq!(one.visibility[2], t.visibility[2 * hw + 20 * t.width + 10]);

    // The reconstruction of frame 0 (where its depth was not clipped) projects back onto
    // its own pixels, and frame 1's reconstruction onto frame 1's pixels.
    let c = clip();
    let mut checked = 0;
    for f in [0, 1] {
        for (u, v) in t.sample_grid(7).unwrap().uv {
            let i = ((f * t.height + v) * t.width + u) * 3;
            let p = [t.recon_map[i], t.recon_map[i + 1], t.recon_map[i + 2]];
            let d = c.depth[(f * t.height + v) * t.width + u];
            let Some([pu, pv, z]) = t.project(p, f) else { continue };
            if !(d > 1e-3 && d < 80.0) {
                continue;
            }
            assert!(
                (pu - u as f64).abs() < 1e-2 && (pv - v as f64).abs() < 1e-2,
                "{f}: {u},{v} -> {pu},{pv}"
            );
            assert!((z - d as f64).abs() < 1e-3 * d as f64, "{f}: depth {z} vs {d}");
            checked += 1;
        }
    }
    assert!(checked > 100, "{checked} points checked");
}

/// Weights given as bytes give the same model as the same files given as paths.
#[test]
fn bytes_and_paths_give_the_same_tracks() {
    let g = golden();
    let read = |n: &str| std::fs::read(g.join(n)).unwrap();
    let tracker = Tracker::builder()
        .base_bytes(read("base_dit.safetensors"))
        .checkpoint_bytes(read("trackcraft3r.safetensors"))
        .null_context_bytes(read("null_context.safetensors"))
        .config_json(String::from_utf8(read("config.json")).unwrap())
        .device(Device::Gpu(Default::default()))
        .build()
        .unwrap();
    let from_bytes = tracker.track(&clip(), &TrackOptions::default()).unwrap();
    check_golden(&from_bytes);
    let from_paths = tiny(Device::Gpu(Default::default()))
        .build()
        .unwrap()
        .track(&clip(), &TrackOptions::default())
        .unwrap();
    assert_eq!(from_bytes.track_map, from_paths.track_map);
    assert_eq!(from_bytes.visibility, from_paths.visibility);
}

/// Two threads track on one CPU tracker at once: the calls are serialized and agree.
#[test]
fn concurrent_calls_on_one_tracker_are_serialized() {
    let tracker = Arc::new(tiny(Device::Cpu).build().unwrap());
    let clip = Arc::new(clip());
    let running = Arc::new(AtomicUsize::new(0));
    let overlap = Arc::new(AtomicUsize::new(0));
    let handles: Vec<_> = (0..2)
        .map(|_| {
            let (tracker, clip, running, overlap) = (tracker.clone(), clip.clone(), running.clone(), overlap.clone());
            std::thread::spawn(move || {
                // The progress callback runs while the tracker's lock is held: it sees
                // whether the other thread's run is in flight at the same time.
                let r = running.clone();
                let opts = TrackOptions {
                    progress: Some(Arc::new(move |done, total| {
                        if done == 0 {
                            if r.fetch_add(1, Ordering::SeqCst) > 0 {
                                overlap.fetch_add(1, Ordering::SeqCst);
                            }
                        } else if done == total {
                            r.fetch_sub(1, Ordering::SeqCst);
                        }
                    })),
                    ..Default::default()
                };
                tracker.track(&clip, &opts).unwrap()
            })
        })
        .collect();
    let out: Vec<Tracks> = handles.into_iter().map(|h| h.join().unwrap()).collect();
    assert_eq!(overlap.load(Ordering::SeqCst), 0, "two runs were on the device at once");
    assert_eq!(out[0].track_map, out[1].track_map);
    assert_eq!(out[0].visibility, out[1].visibility);
    check_golden(&out[0]);
}

#[test]
fn cancel_token_stops_between_clips_and_inside_the_model() {
    let tracker = tiny(Device::Gpu(Default::default())).build().unwrap();
    let clip = clip();
    let token = CancelToken::new();
    let copy = token.clone();
    token.cancel();
    assert!(copy.is_cancelled());
    let opts = TrackOptions {
        cancel: Some(copy.clone()),
        ..Default::default()
    };
    assert!(matches!(tracker.track(&clip, &opts), Err(Error::Cancelled)));

    // Cancel from the progress callback after the first of two clips started.
    copy.reset();
    let calls = Arc::new(Mutex::new(Vec::new()));
    let (c, k) = (calls.clone(), copy.clone());
    let opts = TrackOptions {
        interleave_stride: Some(2),
        cancel: Some(copy.clone()),
        progress: Some(Arc::new(move |done, total| {
            c.lock().unwrap().push((done, total));
            if done == 1 {
                k.cancel();
            }
        })),
        ..Default::default()
    };
    assert!(matches!(tracker.track(&clip, &opts), Err(Error::Cancelled)));
    assert_eq!(*calls.lock().unwrap(), vec![(0, 2), (1, 2)]);

    // The same tracker still tracks after a cancelled run.
    copy.reset();
    let t = tracker
        .track(
            &clip,
            &TrackOptions {
                cancel: Some(copy),
                ..Default::default()
            },
        )
        .unwrap();
    check_golden(&t);
}

/// The model's cancel check runs before each encoder, each DiT block and each decoder.
#[test]
fn model_checks_cancel_between_stages_and_blocks() {
    use trackcraft3r::internals::checkpoint::{Config, Weights};
    use trackcraft3r::internals::gpu::cpu::CpuBackend;
    use trackcraft3r::internals::gpu::{Backend, TensorLike};
    use trackcraft3r::internals::model::{read_null_context, ModelError, TrackModel};

    let g = golden();
    let cfg = Config::from_file(g.join("config.json")).unwrap();
    let w = Weights::open(
        g.join("base_dit.safetensors"),
        g.join("trackcraft3r.safetensors"),
        Some(&cfg),
    )
    .unwrap();
    let nc = read_null_context(&g.join("null_context.safetensors")).unwrap();
    let be = CpuBackend::new();
    let model = TrackModel::from_weights(&be, &w, &nc).unwrap();
    let (t, h, wd) = (2, 32, 32);
    let x: Vec<f32> = (0..t * 3 * h * wd).map(|i| ((i % 97) as f32 / 48.5) - 1.0).collect();
    let rgb = be.upload(&[t, 3, h, wd], &x).unwrap();
    let pts = be.upload(&[t, 3, h, wd], &x).unwrap();
    let layers = w.config().dit.num_layers;

    let count = AtomicUsize::new(0);
    let never = || {
        count.fetch_add(1, Ordering::SeqCst);
        false
    };
    let full = model.forward_cancellable(&be, &rgb, &pts, 0, None, &never).unwrap();
    assert_eq!(
        count.load(Ordering::SeqCst),
        2 + layers + 2,
        "encoders, blocks, decoders"
    );
    let plain = model.forward(&be, &rgb, &pts, 0, None).unwrap();
    assert_eq!(be.download(&full.delta).unwrap(), be.download(&plain.delta).unwrap());
    assert_eq!(full.visibility.shape(), plain.visibility.shape());

    // Cancelled just before the second DiT block.
    let count = AtomicUsize::new(0);
    let at_block_1 = || count.fetch_add(1, Ordering::SeqCst) + 1 == 4;
    let r = model.forward_cancellable(&be, &rgb, &pts, 0, None, &at_block_1);
    assert!(matches!(r, Err(ModelError::Cancelled)), "{:?}", r.err());
    assert_eq!(count.load(Ordering::SeqCst), 4);
}

/// `memory_budget` without a weights mode or activation storage: the first of resident/f32,
/// streamed/f32, resident/f16, streamed/f16 that fits (tracks within their bounds), and a
/// typed memory error naming the smallest peak, before anything is loaded, when none fits.
#[test]
fn a_memory_budget_chooses_streamed_weights_only_when_needed() {
    use trackcraft3r::internals::{checkpoint, gpu, model, track};
    use trackcraft3r::{Activations, WeightsMode};
    type G = gpu::gpu::GpuBackend;
    let g = golden();
    let cfg = checkpoint::Config::from_file(g.join("config.json")).unwrap();
    let w = checkpoint::Weights::open(
        g.join("base_dit.safetensors"),
        g.join("trackcraft3r.safetensors"),
        Some(&cfg),
    )
    .unwrap();
    let text_len = model::read_null_context(&g.join("null_context.safetensors"))
        .unwrap()
        .shape[0];
    let (dc, vc) = (&w.config().dit, &w.config().vae);
    // The smallest peak of each choice: 12 frames (the check's clip length) at the config's
    // 64 x 96, one frame per VAE pass (no tensor of this model nears a binding limit).
    let peak = |(mode, act): (WeightsMode, Activations)| {
        let plan = model::model::weight_bytes::<G>(dc, vc, gpu::DType::F32, text_len, mode).with_activations(act);
        track::pipeline::memory_estimate_for::<G>(
            &track::pipeline::PlanInput::new(dc, vc, 12, 64, 96, u64::MAX),
            plan,
            1,
        )
        .peak
    };
    let candidates = track::pipeline::budget_candidates(None, None);
    assert_eq!(candidates.len(), 4);
    let peaks: Vec<u64> = candidates.iter().map(|&c| peak(c)).collect();
    let (resident, streamed) = (peaks[0], peaks[1]);
    assert!(streamed < resident, "streamed {streamed} vs resident {resident}");
    let smallest = *peaks.iter().min().unwrap();
    assert_eq!(
        smallest, peaks[3],
        "streamed weights with f16 activations have the smallest peak"
    );
    // f16 activations never raise a peak; here (576 DiT tokens) the VAE stage sets it, so
    // they do not lower it either, and the budget loop below must then prefer f32.
    assert!(peaks[2] <= resident && peaks[3] <= streamed, "{peaks:?}");
    // Each candidate's own peak as the budget: the first candidate that fits it is chosen.
    for &budget in &peaks {
        let want = candidates[peaks.iter().position(|&p| p <= budget).unwrap()];
        let t = tiny(Device::default()).memory_budget(budget).build().unwrap();
        assert_eq!((t.weights_mode(), t.activations()), want, "budget {budget}");
    }
    let f16 = tiny(Device::default()).activations(Activations::F16).build().unwrap();
    assert_eq!(
        (f16.weights_mode(), f16.activations()),
        (WeightsMode::Resident, Activations::F16)
    );
    let t = f16.track(&clip(), &TrackOptions::default()).unwrap();
    let (tr, vis) = (
        rel_err(&t.track_map, &expected("track_map")),
        abs_err(&t.visibility, &expected("visibility")),
    );
    assert!(
        tr <= 3e-4 && vis <= 3e-4,
        "f16 activations: tracks {tr:e}, visibility {vis:e}"
    );
    // Asked for explicitly, without a budget.
    let asked = tiny(Device::default()).weights(WeightsMode::Streamed).build().unwrap();
    assert_eq!(
        (asked.weights_mode(), asked.activations()),
        (WeightsMode::Streamed, Activations::F32)
    );

    match tiny(Device::default()).memory_budget(smallest - 1).build() {
        Err(Error::Track(track::TrackError::Memory { needed, budget, detail })) => {
            assert_eq!((needed, budget), (smallest, smallest - 1));
            assert!(detail.contains("streamed weights, f16 activations"), "{detail}");
        }
        Err(e) => panic!("expected a memory error, got {e}"),
        Ok(_) => panic!("a budget below the smallest peak was accepted"),
    }
    // Resident asked for explicitly under a budget below its smallest peak (with f16
    // activations): refused too, naming that peak.
    match tiny(Device::default())
        .weights(WeightsMode::Resident)
        .memory_budget(peaks[2] - 1)
        .build()
    {
        Err(Error::Track(track::TrackError::Memory { needed, .. })) => assert_eq!(needed, peaks[2]),
        Err(e) => panic!("expected a memory error, got {e}"),
        Ok(_) => panic!("resident weights accepted under a budget they exceed"),
    }
}
