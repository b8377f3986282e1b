//! Synthetic cases: the model and clip builders of `tc3r_testkit`, plus writing a case in
//! the golden layout for the PyTorch reference and reading the golden clip.

use std::path::Path;

use anyhow::{Context, Result};
use tc3r_io::npy::{Array, ArrayData};
pub use tc3r_testkit::{build_model, clip, raw, SynthConfig, SynthModel};
use tc3r_track::Clip;
use tc3r_weights::RawTensor;

/// Write the case in the golden layout (for the PyTorch reference).
pub fn write_case(dir: &Path, m: &SynthModel, c: &Clip) -> Result<()> {
    use tc3r_weights::TensorSource;
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    for (src, name) in [(&m.base, "base_dit.safetensors"), (&m.ckpt, "trackcraft3r.safetensors")] {
        let ts: Vec<RawTensor<'_>> = src
            .index()
            .keys()
            .map(|k| src.raw(k))
            .collect::<tc3r_weights::Result<_>>()?;
        tc3r_weights::write_safetensors(&dir.join(name), &ts)?;
    }
    tc3r_weights::write_safetensors(
        &dir.join("null_context.safetensors"),
        &[raw("null_context", &[m.text_len, m.text_dim], &m.null_context)],
    )?;
    tc3r_io::atomic_write(&dir.join("config.json"), |f| {
        std::io::Write::write_all(f, m.config_json.as_bytes())
    })?;
    let (t, h, w) = (c.frames, c.height, c.width);
    let ext: Vec<f64> = c.w2c.iter().flat_map(|m| m.iter().flatten().copied()).collect();
    let rgb = Array::new(vec![t, h, w, 3], ArrayData::U8(c.rgb.clone()))?;
    let depth = Array::new(vec![t, h, w], ArrayData::F32(c.depth.clone()))?;
    let k = Array::new(vec![4], ArrayData::F64(c.intrinsics.to_vec()))?;
    let e = Array::new(vec![t, 4, 4], ArrayData::F64(ext))?;
    tc3r_io::npz::write_npz(
        dir.join("input.npz"),
        &[
            ("rgb", &rgb),
            ("depth_map", &depth),
            ("fx_fy_cx_cy", &k),
            ("extrinsics_w2c", &e),
        ],
        tc3r_io::npz::NpzCompression::Stored,
    )?;
    Ok(())
}

/// The golden clip from an input NPZ (rgb uint8, depth, intrinsics, w2c).
pub fn clip_from_npz(path: &Path) -> Result<Clip> {
    Clip::from_npz(path).with_context(|| format!("reading {}", path.display()))
}
