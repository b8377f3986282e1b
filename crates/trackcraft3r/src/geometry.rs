//! Depth and cameras from the frames themselves: Depth Anything 3 on the same runtime as the
//! tracker (docs/da3.md), giving what TrackCraft3R's official `scripts/preprocess_da3.py`
//! writes and the clip its `scripts/build_user_npz.py` builds from it.
//!
//! ```
//! use trackcraft3r::geometry::Geometry;
//! use trackcraft3r::Device;
//! # fn main() -> Result<(), Box<dyn std::error::Error>> {
//! let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../tests/golden/da3/anyview");
//! // A folder as the Hub publishes a DA3 model: config.json + model.safetensors.
//! let geometry = Geometry::builder().da3(&dir).device(Device::Cpu).process_res(84).build()?;
//! let (rgb, frames, height, width) = trackcraft3r::geometry::read_frames(&dir.join("frames"))?;
//! let out = geometry.estimate(&rgb, frames, height, width)?;
//! assert_eq!((out.frames, out.height, out.width), (4, 41, 63)); // the original resolution
//! assert_eq!(out.depth.len(), 4 * 41 * 63);
//! let clip = out.to_clip(rgb)?; // as build_user_npz.py: frame 0 is the world
//! assert_eq!(clip.frames, 4);
//! # Ok(()) }
//! ```
//!
//! [`Geometry::estimate`] runs all frames as one any-view forward (as the official script
//! does: one set of views, one reference view, cameras in one world), so memory grows with the
//! number of frames. With a memory budget ([`GeometryBuilder::memory_budget`]) the planner
//! ([`tc3r_model::da3::plan`], exact to the byte on the wgpu backend) decides whether all frames
//! fit one pass; when they do not, the frames run as overlapping chunks of the most views that
//! fit, each aligned to the frames before it by a Sim(3) fitted on the overlap
//! ([`tc3r_track::da3_chunks`]). [`GeometryBuilder::chunk_views`] asks for chunks of a given
//! size.

use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::time::{Duration, Instant};

use tc3r_gpu::cpu::CpuBackend;
use tc3r_gpu::gpu::GpuBackend;
use tc3r_gpu::Backend;
use tc3r_model::da3::plan::{self as da3_plan, Da3Plan, PassShape};
use tc3r_model::da3::{Da3, Da3Config, Da3Error, Da3Input, Da3Output};
use tc3r_model::WeightsMode;
use tc3r_track::da3_chunks::{self, ChunkError};
use tc3r_track::da3_geometry::{self, Da3Geometry};
use tc3r_track::da3_input::{CubicFlavor, DEFAULT_PROCESS_RES};
use tc3r_weights::{Index, TensorFile};

use crate::{Clip, ClipError, Device, SharedDevice};

pub use tc3r_track::da3_geometry::GeometryError as PrepareError;

/// Errors of loading DA3 and estimating geometry; each names the file, key or frame.
#[derive(Debug, thiserror::Error)]
pub enum GeometryError {
    /// Finding the DA3 model (a Hub reference through the Hugging Face cache, a download,
    /// offline mode).
    #[error("finding the DA3 model: {0}")]
    Model(#[source] Box<crate::Error>),
    /// The model folder lacks a file of the Hub's layout.
    #[error("{}: not a DA3 model folder: {} is missing (expected config.json + model.safetensors, as the Hub publishes them)", .dir.display(), .missing.display())]
    MissingFile {
        /// The folder given.
        dir: PathBuf,
        /// The file that is not there.
        missing: PathBuf,
    },
    /// `process_res` 0.
    #[error("process_res must be positive (DA3's default is 504)")]
    ProcessRes,
    /// config.json, the tensor check, the network input or the forward pass.
    #[error(transparent)]
    Da3(#[from] Da3Error),
    /// Frames through the input processor, or the prediction into the official arrays.
    #[error(transparent)]
    Prepare(#[from] PrepareError),
    /// Reading frames, or building the tracker's clip from the geometry.
    #[error(transparent)]
    Clip(#[from] ClipError),
    /// The compute backend (adapter, device, limits).
    #[error(transparent)]
    Backend(#[from] tc3r_gpu::Error),
    /// Chunks that cannot be made or aligned.
    #[error(transparent)]
    Chunks(#[from] ChunkError),
    /// The memory budget is below what the weights or the smallest pass need.
    #[error("DA3 {model}: a memory budget of {budget} bytes is below the {needed} bytes {what} needs (planned)")]
    Budget {
        /// The preset.
        model: String,
        /// The budget given.
        budget: u64,
        /// The planned bytes of the smallest use.
        needed: u64,
        /// What needs them (the weights, a pass of 2 views at a size).
        what: String,
    },
    /// An earlier call panicked while holding the model.
    #[error("the geometry model is unusable: an earlier estimate panicked; build a new one")]
    Poisoned,
}

/// Builder of a [`Geometry`]: the DA3 model, the device, the processing resolution.
pub struct GeometryBuilder {
    reference: Option<PathBuf>,
    device: Device,
    process_res: usize,
    cubic: CubicFlavor,
    offline: bool,
    download_progress: Option<Box<dyn tc3r_hub::Progress + Send>>,
    budget: Option<u64>,
    chunk: Option<(usize, Option<usize>)>,
    weights: Option<WeightsMode>,
}

impl Default for GeometryBuilder {
    fn default() -> Self {
        GeometryBuilder {
            reference: None,
            device: Device::default(),
            process_res: DEFAULT_PROCESS_RES,
            cubic: CubicFlavor::OpenCv,
            offline: false,
            download_progress: None,
            budget: None,
            chunk: None,
            weights: None,
        }
    }
}

impl GeometryBuilder {
    /// The DA3 model: a folder holding `config.json` (`{"model_name": "da3-large"}` etc., any
    /// released preset, the nested DA3NESTED-GIANT-LARGE included) + `model.safetensors` (f32,
    /// bf16 or f16) as the Hub publishes them, or a Hub reference `org/name[@revision]` found
    /// in the Hugging Face cache or downloaded into it ([`crate::models`]). Default: the
    /// official preprocessing's [`crate::models::DA3_REPO`].
    pub fn da3(mut self, reference: impl AsRef<Path>) -> Self {
        self.reference = Some(reference.as_ref().into());
        self
    }
    /// Find a Hub model in the cache only (also `HF_HUB_OFFLINE=1`): a missing file is an
    /// error naming the download command, not a download.
    pub fn offline(mut self, offline: bool) -> Self {
        self.offline = offline;
        self
    }
    /// Report downloads to `progress`.
    pub fn download_progress(mut self, progress: Box<dyn tc3r_hub::Progress + Send>) -> Self {
        self.download_progress = Some(progress);
        self
    }
    /// Where to run (default: a GPU through wgpu; [`Device::Cpu`] is the naive reference).
    pub fn device(mut self, d: Device) -> Self {
        self.device = d;
        self
    }
    /// The processing resolution (the longest side DA3 sees; default 504, as
    /// `preprocess_da3.py`'s `--process_res`).
    pub fn process_res(mut self, n: usize) -> Self {
        self.process_res = n;
        self
    }
    /// Reproduce OpenCV's `INTER_CUBIC` through Intel IPP (the x86-64 wheels' default, a close
    /// model) instead of OpenCV's own code (bit-exact; ARM and Apple builds). Only frames that
    /// DA3 enlarges are affected.
    pub fn ipp_cubic(mut self, ipp: bool) -> Self {
        self.cubic = if ipp { CubicFlavor::Ipp } else { CubicFlavor::OpenCv };
        self
    }

    /// A device-memory budget in bytes (weights included): the weights are checked against it
    /// before they are uploaded, and [`Geometry::estimate`] runs the frames as one pass when its
    /// planned peak fits, else as overlapping chunks of the most views that fit (an error
    /// naming the smallest pass when not even two views fit).
    pub fn memory_budget(mut self, bytes: u64) -> Self {
        self.budget = Some(bytes);
        self
    }
    /// Keep the backbone blocks on the device ([`WeightsMode::Resident`]) or in host memory,
    /// each uploaded when it runs and dropped after ([`WeightsMode::Streamed`]: the device holds
    /// at most two blocks). Default: resident, unless a budget is set and the resident weights
    /// leave less than a 2-view pass at the largest processing size (a square of
    /// `process_res`); then streamed.
    pub fn weights(mut self, mode: WeightsMode) -> Self {
        self.weights = Some(mode);
        self
    }
    /// Run videos of more than `views` frames as chunks of `views` (at least 2) overlapping by
    /// `overlap` frames (default: a quarter of the chunk, at least 1), whatever the budget.
    pub fn chunk_views(mut self, views: usize, overlap: Option<usize>) -> Self {
        self.chunk = Some((views, overlap));
        self
    }

    /// Find the model, check the folder and the tensors against the preset, upload the weights.
    pub fn build(mut self) -> Result<Geometry, GeometryError> {
        if self.process_res == 0 {
            return Err(GeometryError::ProcessRes);
        }
        let reference = self.reference.take().map_or_else(
            || crate::models::DA3_REPO.to_string(),
            |p| p.to_string_lossy().into_owned(),
        );
        let progress = self
            .download_progress
            .take()
            .unwrap_or_else(|| Box::new(tc3r_hub::NoProgress));
        let model = |e: crate::Error| GeometryError::Model(Box::new(e));
        let dir = crate::models::Resolver::from_env(self.offline, progress)
            .and_then(|mut r| r.da3_dir(&reference))
            .map_err(model)?;
        for f in ["config.json", "model.safetensors"] {
            if !dir.join(f).is_file() {
                return Err(GeometryError::MissingFile {
                    dir: dir.clone(),
                    missing: dir.join(f),
                });
            }
        }
        if let Some((views, overlap)) = self.chunk {
            let o = overlap.unwrap_or_else(|| da3_chunks::default_overlap(views));
            da3_chunks::chunk_ranges(views + 1, views, o)?;
        }
        let start = Instant::now();
        let (cfg_path, weights) = tc3r_model::da3::config::model_files(&dir);
        let config = Da3Config::from_file(&cfg_path)?;
        let file = TensorFile::open(&weights).map_err(Da3Error::from)?;
        let index = file.index().clone();
        let choice = ModeChoice {
            config: &config,
            index: &index,
            budget: self.budget,
            explicit: self.weights,
            process_res: self.process_res,
        };
        let (engine, mode) = match self.device {
            Device::Cpu => {
                let be = CpuBackend::new();
                let mode = choice.mode(&be)?;
                let m = Da3::from_tensor_source_with(&be, &config, &file, mode)?;
                (Engine::Cpu(be, Box::new(m)), mode)
            }
            Device::Gpu(o) => {
                let be = GpuBackend::new(o)?;
                let mode = choice.mode(&be)?;
                let m = Da3::from_tensor_source_with(&be, &config, &file, mode)?;
                (Engine::Gpu(Box::new(be), Box::new(m)), mode)
            }
            Device::Shared(s) => {
                let SharedDevice { device, queue, info } = *s;
                let be = GpuBackend::from_device(device, queue, info)?;
                let mode = choice.mode(&be)?;
                let m = Da3::from_tensor_source_with(&be, &config, &file, mode)?;
                (Engine::Gpu(Box::new(be), Box::new(m)), mode)
            }
        };
        drop(file);
        Ok(Geometry {
            engine: Mutex::new(engine),
            config,
            index,
            dir,
            process_res: self.process_res,
            cubic: self.cubic,
            budget: self.budget,
            chunk: self.chunk,
            mode,
            load_time: start.elapsed(),
        })
    }
}

/// How the blocks are kept ([`GeometryBuilder::weights`]), checked against the budget before
/// any weight uploads.
struct ModeChoice<'a> {
    config: &'a Da3Config,
    index: &'a Index,
    budget: Option<u64>,
    explicit: Option<WeightsMode>,
    process_res: usize,
}

impl ModeChoice<'_> {
    fn mode<B: Backend>(&self, be: &B) -> Result<WeightsMode, GeometryError> {
        let dtype_of = |k: &str| self.index.get(k).map_or(tc3r_weights::DType::F32, |t| t.dtype);
        let arch = &self.config.arch;
        let mode = match (self.explicit, self.budget) {
            (Some(m), _) => m,
            (None, None) => WeightsMode::Resident,
            (None, Some(b)) => {
                let side = self.process_res;
                let p = tc3r_track::da3_input::plan(side, side, side, Default::default())
                    .map_err(|source| PrepareError::Frame { frame: 0, source })?;
                da3_plan::mode_for_budget::<B>(arch, &dtype_of, b, (p.h, p.w), be.max_binding_bytes())
            }
        };
        if let Some(b) = self.budget {
            let needed = da3_plan::weight_bytes::<B>(arch, &dtype_of, mode);
            if needed > b {
                return Err(GeometryError::Budget {
                    model: self.config.model_name.clone(),
                    budget: b,
                    needed,
                    what: format!("its weights ({mode} blocks)"),
                });
            }
        }
        Ok(mode)
    }
}

enum Engine {
    Gpu(Box<GpuBackend>, Box<Da3<GpuBackend>>),
    Cpu(CpuBackend, Box<Da3<CpuBackend>>),
}

impl Engine {
    fn forward(&self, input: &Da3Input) -> Result<(Da3Output, u64), Da3Error> {
        Ok(match self {
            Engine::Gpu(be, m) => (m.forward(&**be, input)?, be.memory().1),
            Engine::Cpu(be, m) => (m.forward(be, input)?, be.memory().1),
        })
    }
    fn device_name(&self) -> String {
        match self {
            Engine::Gpu(be, _) => be.name(),
            Engine::Cpu(be, _) => be.name(),
        }
    }
    /// The plan of one pass of `views` views of `h x w` on this engine's backend.
    fn plan(&self, cfg: &Da3Config, index: &Index, mode: WeightsMode, views: usize, (h, w): (usize, usize)) -> Da3Plan {
        let dtype_of = |k: &str| index.get(k).map_or(tc3r_weights::DType::F32, |t| t.dtype);
        let pass = |max_binding| PassShape {
            views,
            height: h,
            width: w,
            rays: false,
            ref_view: None,
            max_binding,
        };
        match self {
            Engine::Gpu(be, _) => {
                da3_plan::plan::<GpuBackend>(&cfg.arch, &dtype_of, &pass(be.max_binding_bytes()), mode)
            }
            Engine::Cpu(be, _) => {
                da3_plan::plan::<CpuBackend>(&cfg.arch, &dtype_of, &pass(be.max_binding_bytes()), mode)
            }
        }
    }
}

/// A loaded DA3 model: frames in, depth and cameras at the frames' resolution out.
pub struct Geometry {
    engine: Mutex<Engine>,
    config: Da3Config,
    /// The weights file's tensor index (dtypes for the plan).
    index: Index,
    dir: PathBuf,
    process_res: usize,
    cubic: CubicFlavor,
    budget: Option<u64>,
    chunk: Option<(usize, Option<usize>)>,
    mode: WeightsMode,
    load_time: Duration,
}

/// How [`Geometry::estimate`] runs `frames` frames: one pass, or chunks.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct PassPlan {
    /// The frame windows, each one forward pass (one window: all frames at once).
    pub chunks: Vec<std::ops::Range<usize>>,
    /// The plan of the largest pass (weights and its activations), bytes.
    pub plan: Da3Plan,
}

/// Depth, cameras and confidence at the original resolution, as `preprocess_da3.py` writes
/// them (`depth.npy`, `extrinsics.npy`, `intrinsics.npy`; plus `conf.npy`).
#[derive(Clone, Debug)]
pub struct GeometryOutput {
    /// Frames T.
    pub frames: usize,
    /// The frames' height H.
    pub height: usize,
    /// The frames' width W.
    pub width: usize,
    /// The size DA3 ran at (H', W'; multiples of 14).
    pub process_size: (usize, usize),
    /// (T, H, W) z-depth, resized from the processing size as `scipy.ndimage.zoom(order=1)`
    /// does. The nested model's is metric; the any-view models' has an arbitrary scale.
    pub depth: Vec<f32>,
    /// (T, 4, 4) world-to-camera extrinsics (OpenCV axes), not normalized to frame 0.
    pub extrinsics_w2c: Vec<[[f32; 4]; 4]>,
    /// (T, 3, 3) intrinsics at (H, W).
    pub intrinsics: Vec<[[f32; 3]; 3]>,
    /// (T, H, W) DA3's depth confidence (any-view and nested models), resized like the depth.
    pub confidence: Option<Vec<f32>>,
    /// The chosen reference view (3 or more frames).
    pub ref_view: Option<usize>,
    /// Wall time of [`Geometry::estimate`].
    pub elapsed: Duration,
    /// Peak device memory of the backend so far (weights included), bytes.
    pub peak_memory: u64,
    /// The frame windows run as passes (one: all frames at once) and the largest pass's plan
    /// (its [`Da3Plan::peak`] is what [`GeometryOutput::peak_memory`] measured, on the wgpu
    /// backend).
    pub passes: PassPlan,
}

impl GeometryOutput {
    fn from_parts(
        g: Da3Geometry,
        ref_view: Option<usize>,
        elapsed: Duration,
        peak_memory: u64,
        passes: PassPlan,
    ) -> Self {
        GeometryOutput {
            frames: g.frames,
            height: g.height,
            width: g.width,
            process_size: g.process_size,
            depth: g.depth,
            extrinsics_w2c: g.extrinsics_w2c,
            intrinsics: g.intrinsics,
            confidence: g.confidence,
            ref_view,
            elapsed,
            peak_memory,
            passes,
        }
    }

    fn as_geometry(&self) -> Da3Geometry {
        Da3Geometry {
            frames: self.frames,
            height: self.height,
            width: self.width,
            process_size: self.process_size,
            depth: self.depth.clone(),
            confidence: self.confidence.clone(),
            extrinsics_w2c: self.extrinsics_w2c.clone(),
            intrinsics: self.intrinsics.clone(),
        }
    }

    /// The tracker's clip of these frames (T, H, W, 3 at the geometry's resolution), as the
    /// official `build_user_npz.py` builds its NPZ: `fx_fy_cx_cy` from frame 0's intrinsics,
    /// the extrinsics normalized to frame 0 (`w2c_t · w2c_0⁻¹`, stored as f32), the z-depth as
    /// is. The frames stay exact (the script stores them as JPEG, quality 95).
    pub fn to_clip(&self, rgb: Vec<u8>) -> Result<Clip, ClipError> {
        da3_geometry::user_clip(rgb, &self.as_geometry())
    }

    /// The arrays by file name, as `preprocess_da3.py` names them (all f32): `depth.npy`
    /// (T, H, W), `extrinsics.npy` (T, 4, 4), `intrinsics.npy` (T, 3, 3), and `conf.npy`
    /// (T, H, W) when the model gives a confidence.
    pub fn arrays(&self) -> Vec<(&'static str, tc3r_io::Array)> {
        use tc3r_io::npy::{Array, ArrayData};
        let (t, h, w) = (self.frames, self.height, self.width);
        let arr =
            |shape: Vec<usize>, v: Vec<f32>| Array::new(shape, ArrayData::F32(v)).expect("sizes match by construction");
        let mut out = vec![
            ("depth.npy", arr(vec![t, h, w], self.depth.clone())),
            (
                "extrinsics.npy",
                arr(
                    vec![t, 4, 4],
                    self.extrinsics_w2c.iter().flatten().flatten().copied().collect(),
                ),
            ),
            (
                "intrinsics.npy",
                arr(
                    vec![t, 3, 3],
                    self.intrinsics.iter().flatten().flatten().copied().collect(),
                ),
            ),
        ];
        if let Some(c) = &self.confidence {
            out.push(("conf.npy", arr(vec![t, h, w], c.clone())));
        }
        out
    }

    /// Write [`GeometryOutput::arrays`] into the folder `dir`, atomically: filled under a
    /// temporary name next to it and renamed into place (an existing folder is replaced).
    /// Returns the files written.
    pub fn save(&self, dir: &Path) -> Result<Vec<PathBuf>, crate::Error> {
        let arrays = self.arrays();
        crate::export::write_dir_atomic(dir, |tmp| {
            for (name, a) in &arrays {
                tc3r_io::write_npy(tmp.join(name), a)?;
            }
            Ok(())
        })?;
        Ok(arrays.iter().map(|(n, _)| dir.join(n)).collect())
    }
}

impl std::fmt::Debug for Geometry {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Geometry")
            .field("model", &self.config.model_name)
            .field("dir", &self.dir)
            .field("process_res", &self.process_res)
            .finish_non_exhaustive()
    }
}

impl Geometry {
    /// Start building (see [`GeometryBuilder`]).
    pub fn builder() -> GeometryBuilder {
        GeometryBuilder::default()
    }

    /// The preset named by `config.json` (`da3-large`, `da3nested-giant-large`, ...).
    pub fn model_name(&self) -> &str {
        &self.config.model_name
    }

    /// The model folder.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// The processing resolution.
    pub fn process_res(&self) -> usize {
        self.process_res
    }

    /// How the backbone blocks are kept ([`GeometryBuilder::weights`]).
    pub fn weights_mode(&self) -> WeightsMode {
        self.mode
    }

    /// How long [`GeometryBuilder::build`] took.
    pub fn load_time(&self) -> Duration {
        self.load_time
    }

    /// The device the model runs on, in words.
    pub fn device_name(&self) -> String {
        self.engine
            .lock()
            .map(|e| e.device_name())
            .unwrap_or_else(|_| "poisoned".into())
    }

    /// The size DA3 processes frames of `height x width` at.
    pub fn process_size(&self, height: usize, width: usize) -> Result<(usize, usize), GeometryError> {
        let p = tc3r_track::da3_input::plan(height, width, self.process_res, Default::default())
            .map_err(|source| PrepareError::Frame { frame: 0, source })?;
        Ok((p.h, p.w))
    }

    /// The memory plan of one pass over `views` frames of `height x width` (at their
    /// processing size): the weights and the pass's peak above them.
    pub fn plan(&self, views: usize, height: usize, width: usize) -> Result<Da3Plan, GeometryError> {
        let size = self.process_size(height, width)?;
        let engine = self.engine.lock().map_err(|_| GeometryError::Poisoned)?;
        Ok(engine.plan(&self.config, &self.index, self.mode, views, size))
    }

    /// How [`Geometry::estimate`] runs `frames` frames of `height x width`: all at once, unless
    /// chunks were asked for ([`GeometryBuilder::chunk_views`]) or the planned peak exceeds the
    /// budget; then chunks of the most views whose plan fits it.
    pub fn passes(&self, frames: usize, height: usize, width: usize) -> Result<PassPlan, GeometryError> {
        if frames == 0 {
            return Err(PrepareError::NoFrames.into());
        }
        let size = self.process_size(height, width)?;
        let engine = self.engine.lock().map_err(|_| GeometryError::Poisoned)?;
        let plan = |v: usize| engine.plan(&self.config, &self.index, self.mode, v, size);
        let (views, overlap) = match (self.chunk, self.budget) {
            (Some((v, o)), _) => (v, o),
            (None, None) => (frames, None),
            (None, Some(b)) => match da3_chunks::views_within(frames, b, |v| plan(v).peak()) {
                Some(v) => (v, None),
                None => {
                    return Err(GeometryError::Budget {
                        model: self.config.model_name.clone(),
                        budget: b,
                        needed: plan(2.min(frames)).peak(),
                        what: format!("a pass of {} views at {}x{}", 2.min(frames), size.1, size.0),
                    })
                }
            },
        };
        let chunks = if views >= frames {
            std::iter::once(0..frames).collect()
        } else {
            let o = overlap.unwrap_or_else(|| da3_chunks::default_overlap(views));
            da3_chunks::chunk_ranges(frames, views, o)?
        };
        let largest = chunks.iter().map(|r| r.len()).max().unwrap_or(frames);
        Ok(PassPlan {
            plan: plan(largest),
            chunks,
        })
    }

    /// Depth, cameras and confidence of `frames` frames (T, H, W, 3) RGB uint8 at the frames'
    /// resolution (see [`GeometryOutput`]): one any-view forward over all frames, or chunks of
    /// them aligned into one world ([`Geometry::passes`]). Fails, naming the model, for
    /// DA3MONO / DA3METRIC, which predict no cameras.
    pub fn estimate(
        &self,
        rgb: &[u8],
        frames: usize,
        height: usize,
        width: usize,
    ) -> Result<GeometryOutput, GeometryError> {
        let start = Instant::now();
        let passes = self.passes(frames, height, width)?;
        let per = 3 * height * width;
        if rgb.len() != frames * per {
            return Err(PrepareError::Shape {
                name: "rgb",
                len: rgb.len(),
                expected: frames * per,
                shape: vec![frames, height, width, 3],
            }
            .into());
        }
        let engine = self.engine.lock().map_err(|_| GeometryError::Poisoned)?;
        let mut parts = Vec::with_capacity(passes.chunks.len());
        let mut peak = 0;
        for r in &passes.chunks {
            let input = da3_geometry::prepare_views(
                &rgb[r.start * per..r.end * per],
                r.len(),
                height,
                width,
                self.process_res,
                self.cubic,
            )?;
            let (out, p) = engine.forward(&input)?;
            peak = peak.max(p);
            parts.push((r.clone(), out));
        }
        drop(engine);
        let out = if parts.len() == 1 {
            parts.pop().map(|(_, o)| o).expect("one pass")
        } else {
            if parts.iter().any(|(_, o)| o.cameras.is_none()) {
                return Err(PrepareError::NoCameras {
                    model: self.model_name().into(),
                }
                .into());
            }
            da3_chunks::merge(parts, frames)?.0
        };
        let g = da3_geometry::official_outputs(&out, self.model_name(), height, width)?;
        Ok(GeometryOutput::from_parts(
            g,
            out.ref_view,
            start.elapsed(),
            peak,
            passes,
        ))
    }
}

/// The frames of a folder of PNG/JPEG images (sorted by name, numbers compared as numbers),
/// a video (every frame, in display order) or a clip NPZ (`rgb` or `images_jpeg_bytes`):
/// (rgb, T, H, W).
pub fn read_frames(path: &Path) -> Result<(Vec<u8>, usize, usize, usize), ClipError> {
    da3_geometry::read_frames(path)
}

/// [`read_frames`], the frames chosen by `select`: a video's by its decoder (frame rate,
/// start, stride, count), a folder's or NPZ's by start, stride and count (a frame rate is an
/// error there: only a video has one).
pub fn read_frames_with(
    path: &Path,
    select: &tc3r_io::video::VideoOptions,
) -> Result<(Vec<u8>, usize, usize, usize), ClipError> {
    da3_geometry::read_frames_with(path, select)
}
