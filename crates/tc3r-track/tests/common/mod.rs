//! Helpers shared by the tc3r-track integration tests that load a model and track a clip.

use tc3r_gpu::Backend;
use tc3r_model::checkpoint::Weights;
use tc3r_model::{CacheOutcome, LoadOptions, MergeCache, TrackModel, WeightsMode};
use tc3r_track::{track_clip, Clip, RunOptions};
use tc3r_weights::RawTensor;

/// Load `w` on `be` with its blocks as `mode` says (merged, or from `cache` when it holds this
/// model) and track `clip`: the tracks, the visibility, the bytes the loaded model keeps on the
/// device, and what became of the cache.
pub fn load_and_track<B: Backend>(
    be: &B,
    w: &Weights,
    null: &RawTensor<'_>,
    mode: WeightsMode,
    cache: Option<MergeCache>,
    clip: &Clip,
) -> (Vec<f32>, Vec<f32>, u64, CacheOutcome) {
    let live0 = be.memory().0;
    let opts = LoadOptions {
        cache,
        ..LoadOptions::new(null, mode)
    };
    let (model, outcome) = TrackModel::from_weights_with(be, w, &opts, &|_, _| {}).expect("the model loads");
    let resident = be.memory().0 - live0;
    let out = track_clip(be, &model, clip, &RunOptions::default()).unwrap();
    (out.track_map, out.visibility, resident, outcome)
}
