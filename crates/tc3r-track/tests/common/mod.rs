//! Helpers shared by the tc3r-track integration tests that load a model and track a clip.

use tc3r_gpu::Backend;
use tc3r_model::checkpoint::Weights;
use tc3r_model::{CacheOutcome, LoadOptions, MergeCache, TrackModel, WeightsMode};
use tc3r_track::{track_clip, Clip, RunOptions};
use tc3r_weights::RawTensor;

/// Load `w` on `be` with its blocks as `mode` says (merged, or from `cache` when it holds this
/// model) and track `clip`: the tracks, the visibility, the bytes the loaded model keeps on the
/// device, and what became of the cache. Prints how long the load and the track took (shown
/// with `--nocapture`, or when the test fails).
pub fn load_and_track<B: Backend>(
    be: &B,
    w: &Weights,
    null: &RawTensor<'_>,
    mode: WeightsMode,
    cache: Option<MergeCache>,
    clip: &Clip,
) -> (Vec<f32>, Vec<f32>, u64, CacheOutcome) {
    let live0 = be.memory().0;
    let t0 = std::time::Instant::now();
    let opts = LoadOptions {
        cache,
        ..LoadOptions::new(null, mode)
    };
    let (model, outcome) = TrackModel::from_weights_with(be, w, &opts, &|_, _| {}).expect("the model loads");
    let resident = be.memory().0 - live0;
    let t1 = std::time::Instant::now();
    let out = track_clip(be, &model, clip, &RunOptions::default()).unwrap();
    println!(
        "{} ({mode}, {outcome:?}): load {:.1} s, track {:.1} s",
        be.name(),
        (t1 - t0).as_secs_f64(),
        t1.elapsed().as_secs_f64()
    );
    (out.track_map, out.visibility, resident, outcome)
}
