//! The tracking settings of `config.json`: how a clip is prepared for the model and split
//! into model clips (everything in the file but the network sizes, LoRA and timestep, which
//! the checkpoint loader reads from the same file).

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::preprocess::PreprocessConfig;
use crate::resize::ResizeMode;
use crate::{Result, TrackError};

/// The tracking settings of `config.json`, each with the official default when absent.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct Settings {
    /// Depths beyond this are clipped before the pointmap is built (80).
    pub diag_max_depth: f64,
    /// Lower inlier percentile of the pointmap normalization (2).
    pub percentile_lo: f64,
    /// Upper inlier percentile of the pointmap normalization (98).
    pub percentile_hi: f64,
    /// How frames at another resolution are fitted to the model resolution (stretch).
    pub resize_mode: ResizeMode,
    /// Model height in pixels (480).
    pub height: usize,
    /// Model width in pixels (832).
    pub width: usize,
    /// Interleave stride s for long videos; 0 = choose from the clip length.
    pub interleave_stride: usize,
    /// Explicit model-clip frame lists for long videos.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub runs: Option<Vec<Vec<usize>>>,
}

impl Default for Settings {
    fn default() -> Self {
        let p = PreprocessConfig::default();
        Settings {
            diag_max_depth: p.max_depth,
            percentile_lo: p.percentile_lo,
            percentile_hi: p.percentile_hi,
            resize_mode: ResizeMode::Stretch,
            height: 480,
            width: 832,
            interleave_stride: 0,
            runs: None,
        }
    }
}

impl Settings {
    /// The settings of a `config.json` text (`origin` names it in errors); the keys the
    /// checkpoint loader reads (`dit`, `vae`, `lora`, `timestep`) are left to it.
    pub fn from_json_str(text: &str, origin: &Path) -> Result<Settings> {
        serde_json::from_str(text).map_err(|e| TrackError::Input(format!("{}: {e}", origin.display())))
    }

    /// The settings of the `config.json` at `path`.
    pub fn from_file(path: impl AsRef<Path>) -> Result<Settings> {
        let path = path.as_ref();
        let text =
            std::fs::read_to_string(path).map_err(|e| TrackError::Input(format!("reading {}: {e}", path.display())))?;
        Self::from_json_str(&text, path)
    }

    /// The preprocessing constants these settings give.
    pub fn preprocess(&self) -> PreprocessConfig {
        PreprocessConfig {
            max_depth: self.diag_max_depth,
            percentile_lo: self.percentile_lo,
            percentile_hi: self.percentile_hi,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_the_official_ones_and_the_network_keys_are_left_alone() {
        let s = Settings::from_json_str(r#"{"dit": {"dim": 64}, "timestep": 3.0}"#, Path::new("c.json")).unwrap();
        assert_eq!(s, Settings::default());
        assert_eq!((s.height, s.width, s.resize_mode), (480, 832, ResizeMode::Stretch));
        assert_eq!(s.preprocess(), PreprocessConfig::default());
    }

    #[test]
    fn reads_every_setting_and_names_the_file_in_errors() {
        let text = r#"{"diag_max_depth": 20.0, "percentile_lo": 1.0, "percentile_hi": 99.0, "resize_mode": "pad",
            "height": 64, "width": 96, "interleave_stride": 2, "runs": [[0, 2], [0, 1]]}"#;
        let s = Settings::from_json_str(text, Path::new("c.json")).unwrap();
        assert_eq!((s.diag_max_depth, s.percentile_lo, s.percentile_hi), (20.0, 1.0, 99.0));
        assert_eq!(
            (s.resize_mode, s.height, s.width, s.interleave_stride),
            (ResizeMode::Pad, 64, 96, 2)
        );
        assert_eq!(s.runs, Some(vec![vec![0, 2], vec![0, 1]]));
        let back: Settings = serde_json::from_str(&serde_json::to_string(&s).unwrap()).unwrap();
        assert_eq!(back, s);
        let e = Settings::from_json_str(r#"{"resize_mode": "crop"}"#, Path::new("bad/config.json")).unwrap_err();
        assert!(
            e.to_string().contains("bad/config.json") && e.to_string().contains("crop"),
            "{e}"
        );
    }
}
