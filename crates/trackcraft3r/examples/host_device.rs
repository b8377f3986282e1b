//! Track the golden tiny clip on a wgpu device that this program (the "host") creates
//! itself, the way a renderer would share its device with the tracker.
//!
//! ```text
//! cargo run -p trackcraft3r --example host_device
//! ```
//!
//! Prints the adapter, the largest error against `tests/golden/tiny/expected.safetensors`
//! and exits with status 1 when it is above the golden tolerance (1e-3).

use std::path::Path;
use std::process::ExitCode;

use trackcraft3r::internals::weights::TensorFile;
use trackcraft3r::{Clip, Device, TrackOptions, Tracker};

fn main() -> Result<ExitCode, Box<dyn std::error::Error>> {
    let golden = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../tests/golden/tiny");

    // The host's own device: any adapter, created with at least the tracker's limits.
    let instance = wgpu::Instance::new(wgpu::InstanceDescriptor::new_without_display_handle());
    let adapter = pollster::block_on(instance.request_adapter(&wgpu::RequestAdapterOptions::default()))?;
    let info = adapter.get_info();
    let (device, queue) = pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
        label: Some("host"),
        required_limits: Tracker::required_limits(),
        ..Default::default()
    }))?;
    println!(
        "host device: {} ({:?}, {:?})",
        info.name, info.device_type, info.backend
    );

    // The tracker runs on clones of the host's handles; the host keeps its own.
    let tracker = Tracker::builder()
        .base(golden.join("base_dit.safetensors"))
        .checkpoint(golden.join("trackcraft3r.safetensors"))
        .null_context(golden.join("null_context.safetensors"))
        .config(golden.join("config.json"))
        .device(Device::shared(device.clone(), queue.clone(), info))
        .build()?;
    let clip = Clip::from_npz(golden.join("input.npz"))?;
    let tracks = tracker.track(&clip, &TrackOptions::default())?;

    let expected = TensorFile::open(golden.join("expected.safetensors"))?;
    let want_tracks = expected.tensor("track_map")?.to_f32_vec()?;
    let want_vis = expected.tensor("visibility")?.to_f32_vec()?;
    let max_abs = |a: &[f32], b: &[f32]| a.iter().zip(b).fold(0f32, |m, (x, y)| m.max((x - y).abs()));
    let scale = want_tracks.iter().fold(0f32, |m, x| m.max(x.abs()));
    let track_err = max_abs(&tracks.track_map, &want_tracks) / scale;
    let vis_err = max_abs(&tracks.visibility, &want_vis);

    // The host's device is still usable after tracking.
    let probe = device.create_buffer(&wgpu::BufferDescriptor {
        label: Some("host buffer"),
        size: 256,
        usage: wgpu::BufferUsages::STORAGE,
        mapped_at_creation: false,
    });
    queue.submit([]);
    drop(probe);

    println!(
        "tracked {} frames of {}x{} in {:.2}s (load {:.2}s); track_map max relative error {track_err:.2e}, visibility max abs error {vis_err:.2e}",
        tracks.frames,
        tracks.height,
        tracks.width,
        tracks.elapsed.as_secs_f64(),
        tracker.load_time().as_secs_f64()
    );
    if tracks.track_map.len() != want_tracks.len() || !(track_err <= 1e-3 && vis_err <= 1e-3) {
        eprintln!("error above the golden tolerance 1e-3");
        return Ok(ExitCode::FAILURE);
    }
    Ok(ExitCode::SUCCESS)
}
