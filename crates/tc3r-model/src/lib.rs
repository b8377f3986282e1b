//! The TrackCraft3R networks on the backend trait: per-frame Wan VAE, Wan2.1 DiT with dual latents, T5 null context.
