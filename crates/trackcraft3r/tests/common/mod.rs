//! Shared helpers of the facade tests: the golden tiny case and a host-owned wgpu device.

#![allow(dead_code)]

use std::path::PathBuf;

use trackcraft3r::internals::weights::TensorFile;
use trackcraft3r::{Device, Tracker, TrackerBuilder};

pub fn golden() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../tests/golden/tiny")
}

/// The tiny model's three files and config, on `device`.
pub fn tiny(device: Device) -> TrackerBuilder {
    let g = golden();
    Tracker::builder()
        .base(g.join("base_dit.safetensors"))
        .checkpoint(g.join("trackcraft3r.safetensors"))
        .null_context(g.join("null_context.safetensors"))
        .config(g.join("config.json"))
        .device(device)
}

pub fn expected(name: &str) -> Vec<f32> {
    let f = TensorFile::open(golden().join("expected.safetensors")).unwrap();
    f.tensor(name).unwrap().to_f32_vec().unwrap()
}

/// max|a-b| / max|b|.
pub fn rel_err(got: &[f32], want: &[f32]) -> f32 {
    assert_eq!(got.len(), want.len());
    let scale = want.iter().fold(0f32, |m, x| m.max(x.abs()));
    abs_err(got, want) / scale
}

/// Normalized mean squared error `sum((a-b)^2) / sum(b^2)`: every element counts, the small
/// ones included (the golden bound is the square of the 1e-5 relative bound).
pub fn nmse(got: &[f32], want: &[f32]) -> f64 {
    assert_eq!(got.len(), want.len());
    let (n, d) = got.iter().zip(want).fold((0f64, 0f64), |(n, d), (&x, &y)| {
        let e = (x - y) as f64;
        (n + e * e, d + y as f64 * y as f64)
    });
    n / d.max(1e-300)
}

/// max|a-b|.
pub fn abs_err(got: &[f32], want: &[f32]) -> f32 {
    assert_eq!(got.len(), want.len());
    got.iter().zip(want).fold(0f32, |m, (x, y)| m.max((x - y).abs()))
}

/// A device the test (as the host application) creates itself, with `limits`.
pub fn host_device(limits: wgpu::Limits) -> (wgpu::Device, wgpu::Queue, wgpu::AdapterInfo) {
    let instance = wgpu::Instance::new(wgpu::InstanceDescriptor::new_without_display_handle());
    let adapter = pollster::block_on(instance.request_adapter(&wgpu::RequestAdapterOptions::default()))
        .expect("a wgpu adapter (lavapipe in CI)");
    let info = adapter.get_info();
    let (device, queue) = pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
        label: Some("test host"),
        required_limits: limits,
        ..Default::default()
    }))
    .expect("a device");
    (device, queue, info)
}
