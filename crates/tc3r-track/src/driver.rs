//! The long-video driver (docs/model.md §9): interleaved clips that all start with frame 0,
//! run one after another on the same model, merged by averaging frames seen more than once.

use tc3r_gpu::Backend;
use tc3r_model::TrackModel;

use crate::clip::Clip;
use crate::pipeline::{track_valid_clip, ClipTracks, RunOptions};
use crate::{Result, TrackError};

/// Frame lists of the `stride` interleaved clips over a video of `len` frames: clip 0 takes
/// 0, s, 2s, ...; clip o (1 <= o < s) takes 0, o, o+s, o+2s, ...
pub fn interleaved_runs(len: usize, stride: usize) -> Vec<Vec<usize>> {
    let stride = stride.max(1);
    let mut runs: Vec<Vec<usize>> = (0..stride.min(len.max(1)))
        .map(|o| {
            let start = if o == 0 { stride } else { o };
            std::iter::once(0).chain((start..len).step_by(stride)).collect()
        })
        .collect();
    // A clip of frame 0 alone (stride >= len) adds nothing when other clips exist.
    if runs.len() > 1 {
        runs.retain(|r| r.len() > 1);
    }
    runs
}

/// The stride that keeps every clip within `clip_frames` frames (frame 0 included).
pub fn auto_stride(len: usize, clip_frames: usize) -> usize {
    if len <= clip_frames || clip_frames < 2 {
        return 1;
    }
    (len - 1).div_ceil(clip_frames - 1)
}

/// Progress of a long run: (clip index, clip count).
pub type Progress<'a> = &'a mut dyn FnMut(usize, usize);

/// Track a whole video through `runs` (frame lists, each starting with 0) and merge.
pub fn track_video<B: Backend>(
    be: &B,
    model: &TrackModel<B>,
    video: &Clip,
    runs: &[Vec<usize>],
    opts: &RunOptions,
    mut progress: Option<Progress<'_>>,
) -> Result<ClipTracks> {
    video.validate()?;
    let (t, h, w) = (video.frames, video.height, video.width);
    let hw = h * w;
    let mut seen = vec![0u32; t];
    for r in runs {
        if r.first() != Some(&0) || r.iter().any(|&f| f >= t) {
            return Err(TrackError::Input(format!(
                "clip frames {r:?} must start with 0 and stay below {t}"
            )));
        }
        for &f in r {
            seen[f] += 1;
        }
    }
    if let Some(f) = seen.iter().position(|&c| c == 0) {
        return Err(TrackError::Input(format!("frame {f} is in no clip")));
    }
    let mut track = vec![0f32; t * hw * 3];
    let mut vis = vec![0f32; t * hw];
    let mut recon = vec![0f32; t * hw * 3];
    for (i, r) in runs.iter().enumerate() {
        if let Some(p) = progress.as_deref_mut() {
            p(i, runs.len());
        }
        if opts.is_cancelled() {
            return Err(TrackError::Cancelled);
        }
        let out = track_valid_clip(be, model, &video.select(r), opts)?;
        for (j, &f) in r.iter().enumerate() {
            let inv = 1.0 / seen[f] as f32;
            for k in 0..hw * 3 {
                track[f * hw * 3 + k] += out.track_map[j * hw * 3 + k] * inv;
            }
            for k in 0..hw {
                vis[f * hw + k] += out.visibility[j * hw + k] * inv;
            }
            recon[f * hw * 3..(f + 1) * hw * 3].copy_from_slice(&out.recon_map[j * hw * 3..(j + 1) * hw * 3]);
        }
    }
    if let Some(p) = progress {
        p(runs.len(), runs.len());
    }
    Ok(ClipTracks {
        track_map: track,
        visibility: vis,
        recon_map: recon,
        frames: t,
        height: h,
        width: w,
        stages: Default::default(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn runs_cover_every_frame_once_but_zero() {
        assert_eq!(interleaved_runs(9, 2), vec![vec![0, 2, 4, 6, 8], vec![0, 1, 3, 5, 7]]);
        assert_eq!(interleaved_runs(1, 3), vec![vec![0]]);
        assert_eq!(interleaved_runs(3, 5), vec![vec![0, 1], vec![0, 2]]);
        for (len, s) in [(12, 1), (23, 2), (100, 9), (7, 7)] {
            let runs = interleaved_runs(len, s);
            let mut seen = vec![0; len];
            for r in &runs {
                assert_eq!(r[0], 0);
                for &f in r {
                    seen[f] += 1;
                }
            }
            assert!(seen[1..].iter().all(|&c| c == 1), "{len} {s} {runs:?}");
        }
        assert_eq!(auto_stride(12, 12), 1);
        assert_eq!(auto_stride(23, 12), 2);
        assert_eq!(auto_stride(24, 12), 3);
    }
}
