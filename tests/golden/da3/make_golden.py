"""Manifests of the released Depth Anything 3 presets and goldens of small random-weight
models, made with the `depth-anything-3` 0.1.1 package (see README.md beside this file).

    python make_golden.py manifests   # manifests/<preset>.json (models built on the meta device)
    python make_golden.py goldens     # anyview/, mono/, nested/
    python make_golden.py             # both

Deterministic: fixed seeds, f32 on the CPU, OpenCV's own resize (IPP off, as on every build
without Intel IPP; the IPP result is kept beside it). Nothing is downloaded.
"""

import json
import os
import sys

import numpy as np
import torch

import da3_env  # noqa: F401  (installs the import stand-ins)
import cv2
from PIL import Image
from safetensors import safe_open
from safetensors.numpy import save_file
from scipy.ndimage import zoom

import depth_anything_3.api as api
import depth_anything_3.model.dinov2.dinov2 as dinov2_mod
import depth_anything_3.model.dinov2.vision_transformer as vt
from depth_anything_3.cfg import load_config
from depth_anything_3.registry import MODEL_REGISTRY

HERE = os.path.dirname(os.path.abspath(__file__))
PRESETS = [
    "da3-small", "da3-base", "da3-large", "da3-giant",
    "da3metric-large", "da3mono-large", "da3nested-giant-large",
]


# ----------------------------------------------------------------------------------------
# architecture description (the "arch" object of manifests and golden config.json)
# ----------------------------------------------------------------------------------------

def arch_of_branch(net):
    vit = net.backbone.pretrained
    blk = vit.blocks[0]
    ffn = type(blk.mlp).__name__
    hidden = blk.mlp.fc1.out_features if ffn == "Mlp" else blk.mlp.w3.in_features
    b = {
        "embed_dim": vit.embed_dim, "depth": len(vit.blocks), "num_heads": vit.num_heads,
        "head_dim": vit.embed_dim // vit.num_heads,
        "ffn": "mlp_gelu" if ffn == "Mlp" else "swiglu", "ffn_hidden": hidden,
        "patch_size": vit.patch_size, "pos_embed_grid": int(round((vit.pos_embed.shape[1] - 1) ** 0.5)),
        "num_register_tokens": vit.num_register_tokens,
        "alt_start": vit.alt_start, "qknorm_start": vit.qknorm_start, "rope_start": vit.rope_start,
        "rope_freq": float(vit.rope.base_frequency) if vit.rope is not None else None,
        "out_layers": list(net.backbone.out_layers), "cat_token": bool(vit.cat_token),
        "camera_token": vit.alt_start != -1,
        "interpolate_offset": vit.interpolate_offset, "interpolate_antialias": bool(vit.interpolate_antialias),
        "block_norm_eps": blk.norm1.eps, "final_norm_eps": vit.norm.eps,
        "qk_norm_eps": next((b.attn.q_norm.eps for b in vit.blocks if hasattr(b.attn.q_norm, "eps")), None),
        "layerscale": hasattr(blk.ls1, "gamma"),
    }
    h = net.head
    kind = type(h).__name__
    head = {
        "type": "dualdpt" if kind == "DualDPT" else "dpt",
        "dim_in": h.projects[0].in_channels, "features": h.scratch.refinenet1.out_conv.out_channels,
        "out_channels": [p.out_channels for p in h.projects], "patch_size": h.patch_size,
        "pos_embed": bool(h.pos_embed), "activation": h.activation, "conf_activation": h.conf_activation,
        "norm": "layer" if isinstance(h.norm, torch.nn.LayerNorm) else "identity",
        "head_features_2": 32,
    }
    if kind == "DualDPT":
        head.update({"output_dim": h.scratch.output_conv2[2].out_channels, "aux_levels": h.aux_levels,
                     "aux_out1_conv_num": h.aux_out1_conv_num, "aux_output_dim": 7})
    else:
        head.update({"output_dim": h.out_dim, "use_sky_head": bool(h.use_sky_head),
                     "sky_activation": h.sky_activation})
    out = {"backbone": b, "head": head, "cam_dec": None, "cam_enc": None, "gs_head": None}
    if net.cam_dec is not None:
        out["cam_dec"] = {"dim_in": net.cam_dec.fc_t.in_features}
        ce = net.cam_enc
        out["cam_enc"] = {"dim_out": ce.token_norm.normalized_shape[0], "trunk_depth": len(ce.trunk),
                          "num_heads": ce.trunk[0].attn.num_heads, "dim_in": 9}
    if net.gs_head is not None:
        out["gs_head"] = {"dim_in": net.gs_head.projects[0].in_channels,
                          "features": net.gs_head.scratch.refinenet1.out_conv.out_channels,
                          "out_channels": [p.out_channels for p in net.gs_head.projects],
                          "output_dim": net.gs_adapter.d_in + 1}
    return out


def arch_of(model):
    m = model.model
    if hasattr(m, "da3_metric"):
        return {"type": "nested", "anyview": arch_of_branch(m.da3), "metric": arch_of_branch(m.da3_metric)}
    return {"type": "single", **arch_of_branch(m)}


# ----------------------------------------------------------------------------------------
# manifests
# ----------------------------------------------------------------------------------------

def saved_names(model):
    """Names `save_pretrained` keeps: safetensors' `save_model` drops all but the
    lexicographically first name of tensors that share storage (found here by identity, as
    meta tensors have no storage)."""
    sd = model.state_dict(keep_vars=True)
    groups = {}
    for k, v in sd.items():
        groups.setdefault(id(v), []).append(k)
    keep, dropped = {}, {}
    for names in groups.values():
        names = sorted(names)
        keep[names[0]] = sd[names[0]]
        for n in names[1:]:
            dropped[n] = names[0]
    return keep, dropped


def build_meta(name):
    orig = torch.linspace
    torch.linspace = lambda *a, **k: orig(*a, **{**k, "device": "cpu"})
    try:
        with torch.device("meta"):
            return api.DepthAnything3(model_name=name)
    finally:
        torch.linspace = orig


DT = {torch.float32: "F32", torch.float16: "F16", torch.bfloat16: "BF16"}


def manifests():
    out_dir = os.path.join(HERE, "manifests")
    os.makedirs(out_dir, exist_ok=True)
    for name in PRESETS:
        model = build_meta(name)
        keep, dropped = saved_names(model)
        tensors = {k: {"dtype": DT[v.dtype], "shape": list(v.shape)} for k, v in sorted(keep.items())}
        doc = {
            "model_name": name,
            "config_json": {"model_name": name},
            "note": "tensors as DepthAnything3.save_pretrained writes them for a float32 model",
            "num_params": int(sum(np.prod(t["shape"]) for t in tensors.values())),
            "arch": arch_of(model),
            "shared_not_saved": dict(sorted(dropped.items())),
            "tensors": tensors,
        }
        with open(os.path.join(out_dir, f"{name}.json"), "w") as f:
            json.dump(doc, f, indent=1)
            f.write("\n")
        print(name, len(tensors), "tensors", doc["num_params"], "params", len(dropped), "shared")
    # the meta-device listing must equal what save_pretrained really writes: check the small one
    real = api.DepthAnything3(model_name="da3-small")
    tmp = os.path.join(HERE, ".tmp_small")
    real.save_pretrained(tmp)
    with safe_open(os.path.join(tmp, "model.safetensors"), "pt") as f:
        names = {k: list(f.get_slice(k).get_shape()) for k in f.keys()}
    cfg = json.load(open(os.path.join(tmp, "config.json")))
    man = json.load(open(os.path.join(out_dir, "da3-small.json")))
    assert names == {k: v["shape"] for k, v in man["tensors"].items()}, "manifest differs from save_pretrained"
    assert cfg == man["config_json"], cfg
    for fn in os.listdir(tmp):
        os.remove(os.path.join(tmp, fn))
    os.rmdir(tmp)
    print("da3-small manifest checked against a real save_pretrained")


# ----------------------------------------------------------------------------------------
# small models
# ----------------------------------------------------------------------------------------

def small_config(name, spec):
    """The preset's config with the dimensions of `spec` (a dict per branch)."""
    cfg = load_config(MODEL_REGISTRY[name])

    def branch(c, s):
        c.net.out_layers = s["out_layers"]
        c.net.alt_start = s["alt_start"]
        c.net.qknorm_start = s["alt_start"]
        c.net.rope_start = s["alt_start"]
        d = s["embed_dim"]
        dim_in = 2 * d if c.net.cat_token else d
        c.head.dim_in = dim_in
        c.head.features = s["features"]
        c.head.out_channels = s["out_channels"]
        if "cam_dec" in c:
            c.cam_dec.dim_in = dim_in
            c.cam_enc.dim_out = d
            c.cam_enc.trunk_depth = 1
            c.cam_enc.num_heads = 2
        if "gs_head" in c:
            c.gs_head.dim_in = dim_in
            c.gs_head.features = s["features"]
            c.gs_head.out_channels = s["out_channels"]
        return c

    if "anyview" in cfg:
        branch(cfg.anyview, spec["anyview"])
        branch(cfg.metric, spec["metric"])
    else:
        branch(cfg, spec)
    return cfg


def build_small(name, spec):
    """Build the package's model for preset `name` at the dimensions of `spec`."""
    sizes = []  # ViT sizes in construction order (nested: anyview first, then metric)
    for s in ([spec["anyview"], spec["metric"]] if "anyview" in spec else [spec]):
        sizes.append((s["embed_dim"], s["depth"], s["num_heads"]))
    it = iter(sizes)

    def vit(**kw):
        d, depth, heads = next(it)
        return vt.DinoVisionTransformer(embed_dim=d, depth=depth, num_heads=heads, mlp_ratio=4, **kw)

    saved = {k: getattr(dinov2_mod, k) for k in ("vit_small", "vit_base", "vit_large", "vit_giant2")}
    saved_load = api.load_config
    try:
        for k in saved:
            setattr(dinov2_mod, k, vit)
        api.load_config = lambda path: small_config(name, spec)
        model = api.DepthAnything3(model_name=name)
    finally:
        for k, v in saved.items():
            setattr(dinov2_mod, k, v)
        api.load_config = saved_load
    return model.eval()


def randomize(model, seed):
    """Every parameter random (the package's init leaves pos_embed and cls_token zero and
    LayerScale at 1), scaled so activations stay of order one."""
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for name, p in model.named_parameters():
            r = torch.randn(p.shape, generator=g)
            leaf = name.rsplit(".", 1)[-1]
            if name.endswith("fc_fov.0.bias"):
                p.copy_(1.0 + 0.1 * r)  # fields of view around 1 rad
            elif name.endswith("fc_fov.0.weight"):
                p.copy_(0.02 * r)
            elif leaf == "gamma":
                p.copy_(0.4 + 0.1 * r)
            elif leaf in ("cls_token", "camera_token", "pos_embed"):
                p.copy_(0.5 * r)
            elif p.ndim == 1 and leaf == "weight":  # norms
                p.copy_(1.0 + 0.1 * r)
            elif leaf == "bias":
                p.copy_(0.05 * r)
            else:
                conv_t = ".resize_layers.0." in name or ".resize_layers.1." in name
                fan_in = p.shape[0] if conv_t else p[0].numel()
                p.copy_(r / np.sqrt(fan_in))


def frames(seed, n, h, w):
    """Smooth random colour fields with noise, as uint8 RGB (n, h, w, 3)."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:h, 0:w] / max(h, w)
    out = []
    for _ in range(n):
        img = np.zeros((h, w, 3))
        for c in range(3):
            a, b, ph = rng.normal(0, 6, 3)
            img[:, :, c] = 128 + 90 * np.sin(a * xx + b * yy + ph)
        out.append(np.clip(img + rng.normal(0, 10, img.shape), 0, 255).astype(np.uint8))
    return np.stack(out)


# ----------------------------------------------------------------------------------------
# stage capture
# ----------------------------------------------------------------------------------------

class Capture:
    """Forward hooks on one DepthAnything3Net, writing stages under `prefix`."""

    def __init__(self, net, prefix, store, head_stages):
        self.net, self.p, self.s, self.handles = net, prefix, store, []
        vit = net.backbone.pretrained
        S = [None]

        def put(key, t):
            self.s[self.p + key] = t.detach().float().cpu().numpy().copy()

        def pe_hook(m, i, o):
            S[0] = o.shape[0]
            put("backbone.patch_embed", o)

        self.handles.append(vit.patch_embed.register_forward_hook(pe_hook))
        orig_interp = vit.interpolate_pos_encoding

        def interp(x, w, h):
            r = orig_interp(x, w, h)
            put("backbone.pos_embed", r)
            return r

        vit.interpolate_pos_encoding = interp
        self.restore = [(vit, "interpolate_pos_encoding", orig_interp)]

        def pre0(m, args, kwargs):
            put("backbone.tokens", args[0].reshape(S[0], -1, args[0].shape[-1]))

        self.handles.append(vit.blocks[0].register_forward_pre_hook(pre0, with_kwargs=True))
        for i, blk in enumerate(vit.blocks):
            def hook(m, a, o, i=i):
                put(f"backbone.block{i}", o.reshape(S[0], -1, o.shape[-1]))
            self.handles.append(blk.register_forward_hook(hook))

        orig_fwd = net.backbone.forward

        def bb(x, **kw):
            feats, aux = orig_fwd(x, **kw)
            for layer, (tok, cam) in zip(net.backbone.out_layers, feats):
                put(f"backbone.layer{layer}.tokens", tok[0])
                put(f"backbone.layer{layer}.cam", cam[0])
            return feats, aux

        net.backbone.forward = bb
        self.restore.append((net.backbone, "forward", orig_fwd))
        orig_head = net.head.forward

        def head(feats, H, W, patch_start_idx, **kw):
            out = orig_head(feats, H, W, patch_start_idx, **kw)
            for k, v in out.items():
                put(f"head.{k}", v[0])
            return out

        net.head.forward = head
        self.restore.append((net.head, "forward", orig_head))
        if head_stages:
            for k, layer in enumerate(net.head.resize_layers):
                def rh(m, a, o, k=k):
                    put(f"head.resize{k}", o)
                self.handles.append(layer.register_forward_hook(rh))
        if net.cam_dec is not None:
            def ch(m, a, o):
                put("cam.pose_enc", o[0])
            self.handles.append(net.cam_dec.register_forward_hook(ch))

    def close(self):
        for h in self.handles:
            h.remove()
        for obj, attr, orig in self.restore:
            setattr(obj, attr, orig)


def ref_view_capture(store):
    orig = vt.select_reference_view

    def sel(x, strategy="saddle_balanced"):
        b = orig(x, strategy=strategy)
        store.append(int(b[0]))
        return b

    vt.select_reference_view = sel
    return lambda: setattr(vt, "select_reference_view", orig)


def view_order(S, b):
    return np.array([b] + [i for i in range(S) if i != b], dtype=np.int64)


# ----------------------------------------------------------------------------------------
# goldens
# ----------------------------------------------------------------------------------------

ANYVIEW = dict(embed_dim=24, depth=8, num_heads=2, alt_start=4, out_layers=[2, 5, 6, 7],
               features=8, out_channels=[4, 8, 16, 16])
MONO = dict(embed_dim=24, depth=5, num_heads=2, alt_start=-1, out_layers=[1, 2, 3, 4],
            features=8, out_channels=[4, 8, 16, 16])
NESTED = {
    "anyview": dict(embed_dim=24, depth=6, num_heads=2, alt_start=3, out_layers=[1, 3, 4, 5],
                    features=8, out_channels=[4, 8, 16, 16]),
    "metric": dict(embed_dim=24, depth=5, num_heads=2, alt_start=-1, out_layers=[1, 2, 3, 4],
                   features=8, out_channels=[4, 8, 16, 16]),
}
CASES = [
    # case, preset, spec, seed, views, frame h, w, process_res, bf16 copy
    ("anyview", "da3-small", ANYVIEW, 11, 4, 41, 63, 84, True),
    ("mono", "da3mono-large", MONO, 12, 2, 77, 101, 56, False),
    ("nested", "da3nested-giant-large", NESTED, 13, 3, 41, 63, 84, False),
]


def preprocess(imgs, process_res, ipp):
    """The InputProcessor's tensor (S, 3, H, W) and its resized uint8 frames (S, H, W, 3)."""
    proc = da3_env.InputProcessor()
    cv2.ipp.setUseIPP(ipp)
    try:
        t, _, _ = proc(list(imgs), process_res=process_res,
                       process_res_method="upper_bound_resize", num_workers=1)
        resized = []
        for im in imgs:
            pil = proc._resize_image(proc._load_image(im), process_res, "upper_bound_resize")
            resized.append(np.asarray(proc._make_divisible_by_resize(pil, proc.PATCH_SIZE)))
    finally:
        cv2.ipp.setUseIPP(True)
    resized = np.stack(resized).astype(np.uint8)
    # the tensor is exactly the ImageNet normalization of the resized frames
    again = torch.stack([proc._normalize_image(Image.fromarray(r)) for r in resized])
    assert torch.equal(again, t)
    return t, resized


def official(depth, ext, ixt, h, w):
    """What TrackCraft3R's scripts/preprocess_da3.py writes from a prediction."""
    T, Hp, Wp = depth.shape
    if (Hp, Wp) != (h, w):
        d = np.stack([zoom(depth[t], (h / Hp, w / Wp), order=1) for t in range(T)]).astype(np.float32)
    else:
        d = depth.astype(np.float32)
    e = np.zeros((T, 4, 4), np.float32)
    e[:, :3, :] = ext
    e[:, 3, 3] = 1
    k = ixt.copy().astype(np.float32)
    sx, sy = w / Wp, h / Hp
    k[:, 0, 0] *= sx
    k[:, 1, 1] *= sy
    k[:, 0, 2] *= sx
    k[:, 1, 2] *= sy
    return d, e, k


def run_net(model, x, autocast=None):
    with torch.no_grad():
        if autocast is None:
            return model.model(x, None, None, [], False, False, "saddle_balanced")
        with torch.autocast(device_type="cpu", dtype=autocast):
            return model.model(x, None, None, [], False, False, "saddle_balanced")


def outputs(out, prefix, store):
    for k in ("depth", "depth_conf", "extrinsics", "intrinsics", "sky"):
        if k in out:
            store[prefix + k] = out[k][0].float().cpu().numpy().copy()


def pick_frames(model, seed, S, h, w, res):
    """Frames whose reference view is neither the first nor the last (so the reordering and
    its inverse are exercised): the first of seed, seed + 1000, ... that gives one."""
    if model.model.__class__.__name__ == "NestedDepthAnything3Net":
        net = model.model.da3
    else:
        net = model.model
    if net.backbone.alt_start == -1 or S < 3:
        return frames(seed, S, h, w)
    for k in range(50):
        imgs = frames(seed + 1000 * k, S, h, w)
        refs = []
        undo = ref_view_capture(refs)
        try:
            run_net(model, preprocess(imgs, res, ipp=False)[0][None].float())
        finally:
            undo()
        if 0 < refs[0] < S - 1:
            return imgs
    raise RuntimeError("no frames with a middle reference view")


def golden(case, preset, spec, seed, S, h, w, res, bf16):
    d = os.path.join(HERE, case)
    os.makedirs(os.path.join(d, "frames"), exist_ok=True)
    torch.manual_seed(seed)
    model = build_small(preset, spec)
    randomize(model, seed)
    model.save_pretrained(d)
    os.remove(os.path.join(d, "README.md"))  # the Hub model card, not needed
    with open(os.path.join(d, "config.json")) as f:
        assert json.load(f) == {"model_name": preset}
    cfg = {"model_name": preset, "arch": arch_of(model)}
    with open(os.path.join(d, "config.json"), "w") as f:
        json.dump(cfg, f, indent=1)
        f.write("\n")

    imgs = pick_frames(model, seed, S, h, w, res)
    for i, im in enumerate(imgs):
        Image.fromarray(im).save(os.path.join(d, "frames", f"{i:03d}.png"))
    x, resized = preprocess(imgs, res, ipp=False)
    x = x[None].float()
    _, resized_ipp = preprocess(imgs, res, ipp=True)
    E = {"input.frames": imgs, "input.resized": resized, "input.resized_ipp": resized_ipp}
    nets = [("anyview.", model.model.da3), ("metric.", model.model.da3_metric)] \
        if case == "nested" else [("", model.model)]
    caps = [Capture(n, p, E, head_stages=(case == "anyview")) for p, n in nets]
    refs = []
    undo = ref_view_capture(refs)
    extra = {}
    if case in ("nested", "mono"):
        extra = nested_trace(model.model, E)
    out = run_net(model, x)
    undo()
    for c in caps:
        c.close()
    if extra:
        extra["restore"]()
    if refs:
        E["backbone.ref_view" if case != "nested" else "anyview.backbone.ref_view"] = np.array(refs[:1], np.int64)
        E["backbone.view_order" if case != "nested" else "anyview.backbone.view_order"] = view_order(S, refs[0])
    outputs(out, "out.", E)
    for k in ("depth", "depth_conf"):
        if f"head.{k}" in E and np.array_equal(E[f"head.{k}"], E[f"out.{k}"]):
            del E[f"head.{k}"]  # the any-view output is the head's, unchanged
    if "extrinsics" in out:
        dep, ext, ixt = official(E["out.depth"], E["out.extrinsics"], E["out.intrinsics"], h, w)
        E["official.depth"], E["official.extrinsics"], E["official.intrinsics"] = dep, ext, ixt
    for name, dt in (("f16", torch.float16), ("bf16", torch.bfloat16)):
        r = []
        undo = ref_view_capture(r)
        o = run_net(model, x, dt)
        undo()
        if r:
            E[f"autocast_{name}.ref_view"] = np.array(r[:1], np.int64)
        for k in ("depth", "extrinsics", "intrinsics"):
            if k in o:
                E[f"autocast_{name}.{k}"] = o[k][0].float().cpu().numpy().copy()
    # the package's own forward (autocast as DepthAnything3.forward chooses on this machine)
    with torch.no_grad():
        o = model.forward(x, export_feat_layers=[])
    assert torch.allclose(o["depth"][0].float(), torch.from_numpy(E["autocast_f16.depth"]), rtol=0, atol=0) \
        or torch.allclose(o["depth"][0].float(), torch.from_numpy(E["autocast_bf16.depth"]), rtol=0, atol=0)
    save_file({k: np.ascontiguousarray(v) for k, v in E.items()}, os.path.join(d, "expected.safetensors"))
    report = {k: list(v.shape) for k, v in E.items()}

    if bf16:
        mb = build_small(preset, spec)
        mb.load_state_dict(model.state_dict())
        mb = mb.to(torch.bfloat16)
        tmp = os.path.join(d, "bf16")
        mb.save_pretrained(tmp)
        os.replace(os.path.join(tmp, "model.safetensors"), os.path.join(d, "model_bf16.safetensors"))
        for fn in os.listdir(tmp):
            os.remove(os.path.join(tmp, fn))
        os.rmdir(tmp)
        mf = build_small(preset, spec)
        mf.load_state_dict({k: v.float() for k, v in mb.state_dict().items()})
        Eb = {}
        caps = [Capture(mf.model, "", Eb, head_stages=False)]
        ob = run_net(mf, x)
        caps[0].close()
        outputs(ob, "out.", Eb)
        Eb = {k: v for k, v in Eb.items() if k.startswith("out.") or ".layer" in k}
        save_file({k: np.ascontiguousarray(v) for k, v in Eb.items()},
                  os.path.join(d, "expected_bf16.safetensors"))
    diffs = {}
    for name in ("f16", "bf16"):
        for k in ("depth", "extrinsics", "intrinsics"):
            if f"out.{k}" in E:
                a, b = E[f"autocast_{name}.{k}"], E[f"out.{k}"]
                diffs[f"{name}.{k}"] = float(np.max(np.abs(a - b)) / np.max(np.abs(b)))
    print(case, "refs", refs, "input", tuple(x.shape), "autocast max rel diff", diffs)
    return report, diffs


def nested_trace(net, E):
    """Record the nested model's alignment steps (wrapping its methods)."""
    from depth_anything_3.utils import alignment as al
    import depth_anything_3.model.da3 as da3m

    saved = {k: getattr(da3m, k) for k in ("apply_metric_scaling", "least_squares_scale_scalar",
                                          "compute_alignment_mask", "set_sky_regions_to_max_depth")}

    def scaling(depth, ixt, scale_factor=300.0):
        r = al.apply_metric_scaling(depth, ixt, scale_factor)
        E["nested.metric_depth_scaled"] = r[0].numpy().copy()
        return r

    def mask(conf, non_sky, depth, metric, median):
        r = al.compute_alignment_mask(conf, non_sky, depth, metric, median)
        E["nested.non_sky_mask"] = non_sky[0].numpy().astype(np.uint8)
        E["nested.median_conf"] = np.array(float(median), np.float32)
        E["nested.align_mask"] = r[0].numpy().astype(np.uint8)
        return r

    def lsq(a, b, eps=1e-12):
        r = al.least_squares_scale_scalar(a, b, eps)
        E["nested.scale_factor"] = np.array(float(r), np.float32)
        return r

    def sky(depth, conf, non_sky, max_depth=200.0):
        if conf is not None:  # the nested step (the metric branch's own call has no conf)
            E["nested.sky_depth"] = np.array(float(max_depth), np.float32)
        else:
            E["metric.mono_sky_depth" if "nested.median_conf" in E or "anyview.backbone.tokens" in E else "out.sky_depth"] = np.array(float(max_depth), np.float32)
        return al.set_sky_regions_to_max_depth(depth, conf, non_sky, max_depth)

    da3m.apply_metric_scaling, da3m.compute_alignment_mask = scaling, mask
    da3m.least_squares_scale_scalar, da3m.set_sky_regions_to_max_depth = lsq, sky

    def restore():
        for k, v in saved.items():
            setattr(da3m, k, v)

    return {"restore": restore}


def goldens():
    summary = {}
    for c in CASES:
        summary[c[0]] = golden(*c)
    with open(os.path.join(HERE, "goldens_summary.json"), "w") as f:
        json.dump({k: {"tensors": v[0], "autocast_max_rel_diff": v[1]} for k, v in summary.items()}, f, indent=1)
        f.write("\n")


if __name__ == "__main__":
    what = sys.argv[1:] or ["manifests", "goldens"]
    torch.set_num_threads(1)
    if "manifests" in what:
        manifests()
    if "goldens" in what:
        goldens()
