//! Array and media I/O: NPY/NPZ (with a restricted unpickler for object arrays), images, EXR, PLY, previews.
