// Temporary: golden check on the CPU backend with a minimal loader (replaced by tc3r-weights).
use std::borrow::Cow;
use std::collections::HashMap;

use tc3r_gpu::cpu::CpuBackend;
use tc3r_gpu::DType;
use tc3r_model::{DitConfig, HostTensor, LoraPair, ModelSources, TrackModel, VaeConfig, WeightSource};
use tc3r_track::{track_clip, Clip, RunOptions};

struct Map(HashMap<String, (Vec<usize>, Vec<f32>)>, HashMap<String, (String, String)>);
impl WeightSource for Map {
    fn tensor(&self, key: &str) -> tc3r_model::Result<HostTensor<'_>> {
        let (s, d) = self.0.get(key).ok_or(tc3r_model::ModelError::MissingWeight { key: key.into() })?;
        Ok(HostTensor { dtype: DType::F32, shape: s.clone(), bytes: Cow::Owned(bytemuck_cast(d)) })
    }
    fn contains(&self, key: &str) -> bool { self.0.contains_key(key) }
    fn lora(&self, key: &str) -> tc3r_model::Result<Option<LoraPair<'_>>> {
        Ok(self.1.get(key).map(|(a, b)| LoraPair { a: self.tensor(a).unwrap(), b: self.tensor(b).unwrap(), scale: 1.0 }))
    }
}
fn clip_from(npz: &std::collections::BTreeMap<String, tc3r_io::npy::Array>) -> Clip {
    let rgb = &npz["rgb"];
    let (t, h, w) = (rgb.shape[0], rgb.shape[1], rgb.shape[2]);
    let k = npz["fx_fy_cx_cy"].to_f64().unwrap();
    let e = npz["extrinsics_w2c"].to_f64().unwrap();
    let w2c = (0..t).map(|i| { let mut m = [[0.0; 4]; 4]; for r in 0..4 { for c in 0..4 { m[r][c] = e[i * 16 + r * 4 + c]; } } m }).collect();
    let tc3r_io::npy::ArrayData::U8(px) = &rgb.data else { panic!() };
    Clip { rgb: px.clone(), depth: npz["depth_map"].to_f32().unwrap(), intrinsics: [k[0], k[1], k[2], k[3]], w2c, frames: t, height: h, width: w }
}
fn bytemuck_cast(d: &[f32]) -> Vec<u8> { d.iter().flat_map(|v| v.to_le_bytes()).collect() }
fn load(p: &str) -> HashMap<String, (Vec<usize>, Vec<f32>)> {
    let b = std::fs::read(p).unwrap();
    let st = safetensors::SafeTensors::deserialize(&b).unwrap();
    st.tensors().into_iter().map(|(k, v)| (k, (v.shape().to_vec(), v.data().chunks_exact(4).map(|c| f32::from_le_bytes([c[0],c[1],c[2],c[3]])).collect()))).collect()
}

#[test]
fn golden_tiny_cpu() {
    let g = concat!(env!("CARGO_MANIFEST_DIR"), "/../../tests/golden/tiny/");
    let base = load(&format!("{g}base_dit.safetensors"));
    let ck = load(&format!("{g}trackcraft3r.safetensors"));
    let mut dit = base.clone();
    let mut lora = HashMap::new();
    for (k, v) in &ck {
        if let Some(r) = k.strip_prefix("pipe.dit.") {
            if r.contains(".lora_A.") {
                let m = r.split(".lora_A.").next().unwrap();
                lora.insert(format!("{m}.weight"), (r.to_string(), r.replace(".lora_A.", ".lora_B.")));
            }
            dit.insert(r.to_string(), v.clone());
        }
    }
    let vae = |p: &str| Map(ck.iter().filter_map(|(k, v)| k.strip_prefix(p).map(|r| (r.to_string(), v.clone()))).collect(), HashMap::new());
    let (v0, v1, v2) = (vae("pipe.vae.model."), vae("pipe.vae_pj.model."), vae("pipe.vae_vis.model."));
    let dsrc = Map(dit, lora);
    let nc = load(&format!("{g}null_context.safetensors"));
    let (s, d) = &nc["null_context"];
    let nct = HostTensor { dtype: DType::F32, shape: s.clone(), bytes: Cow::Owned(bytemuck_cast(d)) };
    let be = CpuBackend::new();
    let dcfg = DitConfig { dim: 48, num_heads: 2, ffn_dim: 96, num_layers: 2, text_dim: 32, freq_dim: 16, in_dim: 32, out_dim: 32, eps: 1e-6 };
    let vcfg = VaeConfig { dim: 8, ..Default::default() };
    let m = TrackModel::load(&be, &ModelSources { dit: &dsrc, vae: &v0, vae_pj: &v1, vae_vis: &v2 }, &dcfg, &vcfg, 4.96875, &nct).unwrap();
    let npz = tc3r_io::npz::read_npz(format!("{g}input.npz")).unwrap();
    let _ = (&m, &npz);
    let exp = load(&format!("{g}expected.safetensors"));
    let clip = clip_from(&npz);
    let out = track_clip(&be, &m, &clip, &RunOptions { capture_stages: true, ..Default::default() }).unwrap();
    let mut stages = out.stages.clone();
    stages.insert("track_map".into(), (vec![], out.track_map.clone()));
    stages.insert("visibility".into(), (vec![], out.visibility.clone()));
    let mut bad = vec![];
    for (k, (_, got)) in &stages {
        let Some((_, want)) = exp.get(k) else { continue };
        let mx = want.iter().fold(0f32, |a, b| a.max(b.abs())).max(1e-12);
        let err = got.iter().zip(want).fold(0f32, |a, (x, y)| a.max((x - y).abs())) / mx;
        println!("{k:24} rel err {err:.2e} (len {} vs {})", got.len(), want.len());
        if err > 1e-3 || got.len() != want.len() { bad.push(k.clone()); }
    }
    assert!(bad.is_empty(), "{bad:?}");
}
