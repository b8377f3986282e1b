//! Tracking around the networks: preprocessing, pointmap normalization, the long-video driver and metrics.
