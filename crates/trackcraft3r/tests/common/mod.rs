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
