//! The embeddable trackcraft3r library: load a model, track a clip, get tracks.
