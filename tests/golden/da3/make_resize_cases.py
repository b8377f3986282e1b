"""Test data for the OpenCV resize and the DA3 input processor in Rust (`cv_resize.rs`,
`da3_input.rs`): run `python make_resize_cases.py` here; deterministic (seeded numpy).

Writes `resize/cases.safetensors` and `resize/cases.json` (see README.md)."""

import json
import os

import cv2
import numpy as np
from safetensors.numpy import save_file

HERE = os.path.dirname(os.path.abspath(__file__))
OUT = os.path.join(HERE, "resize")


def image(rng, h, w, cn, kind):
    if kind == "noise":
        return rng.integers(0, 256, (h, w, cn), dtype=np.uint8)
    if kind == "binary":  # hard 0/255 edges: cubic overshoot saturates
        return (rng.integers(0, 2, (h, w, cn)) * 255).astype(np.uint8)
    # smooth gradient plus noise
    yy, xx = np.mgrid[0:h, 0:w]
    base = (yy * 255.0 / max(h - 1, 1) * 0.5 + xx * 255.0 / max(w - 1, 1) * 0.5)[:, :, None]
    return np.clip(base + rng.normal(0, 12, (h, w, cn)), 0, 255).astype(np.uint8)


def resize(src, h, w, interp, ipp):
    cv2.ipp.setUseIPP(ipp)
    out = cv2.resize(src, (w, h), interpolation=interp)
    cv2.ipp.setUseIPP(True)
    return out.reshape(h, w, src.shape[2])


def main():
    os.makedirs(OUT, exist_ok=True)
    rng = np.random.default_rng(20250125)
    tensors, meta = {}, {"opencv": cv2.__version__, "cases": [], "inputs": []}
    # (in_h, in_w, out_h, out_w, channels, kind)
    sizes = [
        # enlarging (INTER_CUBIC), non-integer ratios, one axis kept, mixed up/down
        (61, 93, 84, 126, 3, "noise"), (83, 126, 84, 126, 3, "noise"), (47, 71, 70, 98, 3, "smooth"),
        (50, 70, 97, 133, 3, "binary"), (7, 9, 30, 41, 3, "noise"), (13, 5, 40, 21, 3, "binary"),
        (1, 5, 3, 17, 3, "noise"), (5, 1, 17, 3, 3, "noise"), (1, 1, 4, 7, 3, "noise"),
        (2, 3, 5, 11, 3, "noise"), (3, 2, 11, 5, 3, "binary"), (40, 37, 52, 29, 3, "noise"),
        (9, 31, 23, 31, 3, "smooth"), (25, 17, 25, 60, 1, "noise"), (16, 11, 33, 24, 4, "noise"),
        (19, 23, 31, 30, 1, "binary"), (30, 45, 31, 46, 3, "noise"),
        # shrinking (INTER_AREA): integer 2x2, 3x3, 2x1, non-integer, one axis kept, to 1 pixel
        (64, 48, 32, 24, 3, "noise"), (63, 45, 21, 15, 3, "noise"), (40, 30, 40, 15, 3, "noise"),
        (40, 30, 20, 30, 3, "smooth"), (75, 101, 52, 70, 3, "noise"), (51, 70, 49, 70, 3, "noise"),
        (57, 91, 23, 37, 3, "binary"), (31, 29, 7, 5, 3, "noise"), (20, 30, 1, 1, 3, "noise"),
        (1, 40, 1, 9, 3, "noise"), (40, 1, 9, 1, 3, "noise"), (33, 50, 32, 49, 1, "noise"),
        (24, 36, 12, 18, 4, "noise"), (44, 66, 21, 31, 4, "smooth"), (27, 27, 9, 9, 1, "noise"),
        (36, 24, 12, 12, 3, "noise"),
    ]
    for i, (h, w, H, W, cn, kind) in enumerate(sizes):
        src = image(rng, h, w, cn, kind)
        key = f"c{i:02d}"
        tensors[f"{key}.src"] = src
        entry = {"key": key, "in": [h, w, cn], "out": [H, W], "kind": kind}
        if H > h or W > w:
            tensors[f"{key}.cubic"] = resize(src, H, W, cv2.INTER_CUBIC, False)
            tensors[f"{key}.cubic_ipp"] = resize(src, H, W, cv2.INTER_CUBIC, True)
        else:
            area = resize(src, H, W, cv2.INTER_AREA, True)
            assert (area == resize(src, H, W, cv2.INTER_AREA, False)).all()
            tensors[f"{key}.area"] = area
            # cubic when shrinking too (DA3 uses it when only one axis grows; test generality)
            tensors[f"{key}.cubic"] = resize(src, H, W, cv2.INTER_CUBIC, False)
        meta["cases"].append(entry)

    # The InputProcessor end to end: size choice, both resizes, ImageNet normalization.
    from da3_env import InputProcessor

    proc = InputProcessor()
    inputs = [
        (61, 93, 126, "upper_bound_resize"), (95, 131, 84, "upper_bound_resize"),
        (47, 71, 98, "upper_bound_resize"), (90, 60, 126, "upper_bound_resize"),
        (50, 50, 70, "upper_bound_resize"), (33, 140, 126, "upper_bound_resize"),
        (75, 50, 56, "lower_bound_resize"), (41, 63, 84, "upper_bound_crop"),
        (71, 103, 56, "lower_bound_crop"), (5, 3, 28, "upper_bound_resize"),
    ]
    for i, (h, w, res, method) in enumerate(inputs):
        src = image(rng, h, w, 3, "noise" if i % 2 else "smooth")
        key = f"ip{i:02d}"
        tensors[f"{key}.src"] = src
        for ipp in (False, True):
            cv2.ipp.setUseIPP(ipp)
            # the processor's own steps, to keep the resized uint8 image
            pil = proc._resize_image(proc._load_image(src), res, method)
            if method.endswith("resize"):
                pil = proc._make_divisible_by_resize(pil, proc.PATCH_SIZE)
            else:
                pil = proc._make_divisible_by_crop(pil, proc.PATCH_SIZE)
            tag = "_ipp" if ipp else ""
            tensors[f"{key}.resized{tag}"] = np.ascontiguousarray(np.asarray(pil), dtype=np.uint8)
            if i == 0 and not ipp:
                t, _, _ = proc([src], process_res=res, process_res_method=method, num_workers=1)
                tensors[f"{key}.normalized{tag}"] = t[0].numpy().astype(np.float32)
            cv2.ipp.setUseIPP(True)
        meta["inputs"].append({"key": key, "in": [h, w], "process_res": res, "method": method})
    save_file(tensors, os.path.join(OUT, "cases.safetensors"))
    with open(os.path.join(OUT, "cases.json"), "w") as f:
        json.dump(meta, f, indent=1)
        f.write("\n")


if __name__ == "__main__":
    main()
