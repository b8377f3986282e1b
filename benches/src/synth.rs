//! Synthetic cases: the model and clip builders of `tc3r_track::synth`, plus writing a case in
//! the golden layout for the PyTorch reference and reading the golden clip.

use std::path::Path;

use anyhow::{Context, Result};
use tc3r_io::npy::{Array, ArrayData};
use tc3r_track::preprocess::Clip;
pub use tc3r_track::synth::{build_model, clip, raw, SynthConfig, SynthModel};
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
    let a = tc3r_io::npz::read_npz(path).with_context(|| format!("reading {}", path.display()))?;
    let get = |k: &str| a.get(k).with_context(|| format!("{}: no `{k}`", path.display()));
    let rgb = get("rgb")?;
    let (t, h, w) = (rgb.shape[0], rgb.shape[1], rgb.shape[2]);
    let k = get("fx_fy_cx_cy")?.to_f64()?;
    let e = get("extrinsics_w2c")?.to_f64()?;
    let ArrayData::U8(px) = &rgb.data else {
        anyhow::bail!("{}: rgb must be uint8", path.display());
    };
    let w2c = (0..t)
        .map(|i| {
            let mut m = [[0.0; 4]; 4];
            for (r, row) in m.iter_mut().enumerate() {
                for (c, x) in row.iter_mut().enumerate() {
                    *x = e[i * 16 + r * 4 + c];
                }
            }
            m
        })
        .collect();
    Ok(Clip {
        rgb: px.clone(),
        depth: get("depth_map")?.to_f32()?,
        intrinsics: [k[0], k[1], k[2], k[3]],
        w2c,
        frames: t,
        height: h,
        width: w,
    })
}
