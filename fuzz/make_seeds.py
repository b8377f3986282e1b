"""Regenerate the committed seed corpora in fuzz/corpus/<target>/ (small, structure-aware
seeds: the repo's own test files plus hand-made pickles, zips and headers).
EXR and PNG seeds come from `cargo test -p tc3r-fuzz --test replay -- --ignored write_image_seeds`.
Run from the repository root: python3 fuzz/make_seeds.py (needs numpy and torch)."""
import io, json, os, pickle, shutil, struct, zipfile
from collections import OrderedDict

import numpy as np
import torch

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
C = os.path.join(ROOT, "fuzz", "corpus")
DATA = os.path.join(ROOT, "crates", "tc3r-io", "tests", "data")
G = os.path.join(ROOT, "tests", "golden")


def put(target, name, data):
    d = os.path.join(C, target)
    os.makedirs(d, exist_ok=True)
    with open(os.path.join(d, name), "wb") as f:
        f.write(data)


def rd(p):
    with open(p, "rb") as f:
        return f.read()


def npy_bytes(a):
    b = io.BytesIO()
    np.save(b, a, allow_pickle=True)
    return b.getvalue()


# npy: the test files, plus a few dtypes and shapes
for f in sorted(os.listdir(DATA)):
    if f.endswith(".npy"):
        put("npy", f, rd(os.path.join(DATA, f)))
put("npy", "bool_3d.npy", npy_bytes(np.zeros((2, 1, 3), bool)))
put("npy", "u2_empty.npy", npy_bytes(np.zeros((0, 4), np.uint16)))
put("npy", "obj_bytes.npy", npy_bytes(np.array([b"ab", b"cde"], dtype=object)))

# npz: the test file, stored and deflated archives, an object array entry
put("npz", "deflated.npz", rd(os.path.join(DATA, "deflated.npz")))
for comp, name in [(np.savez, "stored.npz"), (np.savez_compressed, "compressed.npz")]:
    b = io.BytesIO()
    comp(b, depth=np.arange(6, dtype=np.float32).reshape(2, 3), k=np.array([1.0, 2.0, 3.0, 4.0]),
         jpegs=np.array([b"\xff\xd8", b"\xff\xd9"], dtype=object))
    put("npz", name, b.getvalue())

# pickle: object-array pickles, a torch data.pkl, hand-made shared references
for f in sorted(os.listdir(DATA)):
    if f.startswith("obj_"):
        b = rd(os.path.join(DATA, f))
        hl = struct.unpack("<H", b[8:10])[0] if b[6] == 1 else struct.unpack("<I", b[8:12])[0]
        start = 10 + hl if b[6] == 1 else 12 + hl
        put("pickle", f.replace(".npy", ".pkl"), b[start:])
z = zipfile.ZipFile(os.path.join(G, "t5", "t5_tiny_bf16.pth"))
put("pickle", "t5_data.pkl", z.read([n for n in z.namelist() if n.endswith("data.pkl")][0]))
shared = {"a": b"x" * 64}
for proto in (2, 4, 5):
    put("pickle", f"shared_p{proto}.pkl", pickle.dumps([shared, shared, (shared, 1, -2**70, 1.5, None, True)], protocol=proto))
put("pickle", "ordered.pkl", pickle.dumps(OrderedDict([("w", 1), ("b", "s")]), protocol=2))

# pth: the tiny T5 checkpoint and small hand-made state dicts (torch.save)
put("pth", "t5_tiny_bf16.pth", rd(os.path.join(G, "t5", "t5_tiny_bf16.pth")))
t = torch.arange(6, dtype=torch.bfloat16).reshape(2, 3)
for name, sd in [("contig.pth", {"w": t}), ("strided.pth", OrderedDict(w=t.t(), b=t[1, 1:])),
                 ("f16_f32.pth", {"h": torch.ones(3, dtype=torch.float16), "f": torch.zeros(2, 2)})]:
    b = io.BytesIO()
    torch.save(sd, b)
    put("pth", name, b.getvalue())
# the legacy (pre-zip) format, and a one-tensor OrderedDict (a single SETITEM)
b = io.BytesIO()
torch.save(OrderedDict(w=t.t(), h=torch.ones(3, dtype=torch.float16)), b, _use_new_zipfile_serialization=False)
put("pth", "legacy.pth", b.getvalue())
b = io.BytesIO()
torch.save(OrderedDict(w=t), b)
put("pth", "one_entry.pth", b.getvalue())

# safetensors
put("safetensors", "null_context.safetensors", rd(os.path.join(G, "tiny", "null_context.safetensors")))
put("safetensors", "t5_null_context.safetensors", rd(os.path.join(G, "t5", "t5_tiny_null_context.safetensors")))
hdr = json.dumps({"__metadata__": {"k": "v"}, "a": {"dtype": "BF16", "shape": [2], "data_offsets": [0, 4]},
                  "s": {"dtype": "F32", "shape": [], "data_offsets": [4, 8]}}).encode()
put("safetensors", "two.safetensors", struct.pack("<Q", len(hdr)) + hdr + bytes(8))


# plan: config \0 base header \0 checkpoint header (the harness adds zeroed data)
def header(p):
    b = rd(p)
    n = struct.unpack("<Q", b[:8])[0]
    return b[8:8 + n].rstrip(b" ")


base = header(os.path.join(G, "tiny", "base_dit.safetensors"))
ckpt = header(os.path.join(G, "tiny", "trackcraft3r.safetensors"))
cfg = rd(os.path.join(G, "tiny", "config.json"))
put("plan", "tiny.bin", cfg + b"\0" + base + b"\0" + ckpt)
# the checkpoint's DiT and LoRA tensors only (no VAEs), re-packed: small, plan fails late
ck = json.loads(ckpt)
dit, off = {}, 0
for k, v in ck.items():
    if k.startswith("pipe.dit."):
        n = v["data_offsets"][1] - v["data_offsets"][0]
        dit[k] = dict(v, data_offsets=[off, off + n])
        off += n
put("plan", "diffusers_dit_only.bin", b"\0" + header(os.path.join(G, "tiny", "base_dit_diffusers.safetensors"))
    + b"\0" + json.dumps(dit, separators=(",", ":")).encode())

# json: configs, a manifest excerpt, intrinsics in each accepted form
put("json", "config.json", cfg)
put("json", "t5_config.json", rd(os.path.join(G, "t5", "t5_tiny_config.json")))
put("json", "config_long.json", rd(os.path.join(G, "tiny_long", "config.json")))
put("json", "manifest.json", json.dumps({"notes": "x", "model.safetensors": {
    "a.weight": [2, 3], "b": {"dtype": "F16", "shape": [4]}}}).encode())
put("json", "intr_fx.json", b'{"fx": 500.0, "fy": 500, "cx": 320, "cy": 240, "width": 640, "height": 480}')
put("json", "intr_k.json", b'{"K": [[500, 0, 320], [0, 500, 240], [0, 0, 1]]}')
put("json", "intr_matrix.json", b'[[1.5e2, 0, 3], [0, 1, 2], [0, 0, 1]]')

# hub: resolve answers' headers (LFS redirect, small file, error), a revision listing, a ref,
# and lines of Content-Range values, redirect targets and references
COMMIT = "c0ffee0000000000000000000000000000c0ffee"
SHA = "a948904f2f0f479b8f8197694b30184b0d2ed1c1cd2a1ec0fb85d299a192a447"
put("hub", "head_lfs.txt", (f"X-Repo-Commit: {COMMIT}\r\nX-Linked-Etag: \"{SHA}\"\r\nX-Linked-Size: 5000\r\n"
                            f"ETag: W/\"3f68cd45302c7b4b532d933e71d9e6e54b1c7d5e\"\r\n"
                            "Location: https://cdn-lfs.example/repos/ab/cd?X-Amz-Signature=1\r\n").encode())
put("hub", "head_small.txt", (f"x-repo-commit: {COMMIT}\r\netag: \"3f68cd45302c7b4b532d933e71d9e6e54b1c7d5e\"\r\n"
                              "content-length: 12\r\n").encode())
put("hub", "head_error.txt", f"X-Error-Code: EntryNotFound\r\nX-Error-Message: Entry not found\r\nX-Repo-Commit: {COMMIT}\r\n".encode())
put("hub", "listing.json", json.dumps({"id": "org/name", "sha": COMMIT, "siblings": [
    {"rfilename": "config.json"}, {"rfilename": "sub/model.safetensors", "size": 5000,
                                   "lfs": {"sha256": SHA, "size": 5000, "pointerSize": 134}}]}).encode())
put("hub", "ref", (COMMIT + "\n").encode())
put("hub", "lines.txt", b"bytes 0-99/100\nbytes */100\nbytes 5-9/*\n/org/name/resolve/main/x\n//cdn/x\n"
    b"https://[::1]:8080/p?q\nrelative/path\norg/name@refs/pr/1:sub/f.bin\nWan-AI/Wan2.1-T2V-1.3B\n")

# da3: config.json \0 model header (the harness adds zeroed data): the golden models with
# their explicit arch, a preset name over a small model's header, and a config alone
D3 = os.path.join(G, "da3")
for case in ("anyview", "mono", "nested"):
    put("da3", case + ".bin", rd(os.path.join(D3, case, "config.json")) + b"\0"
        + header(os.path.join(D3, case, "model.safetensors")))
put("da3", "preset_small_header.bin", b'{"model_name": "da3-small"}\0' + header(os.path.join(D3, "mono", "model.safetensors")))
put("da3", "unknown_model.bin", b'{"model_name": "da3-medium"}\0{}')
put("json", "da3_config.json", rd(os.path.join(D3, "nested", "config.json")))

# mp4: the video fixtures of crates/tc3r-io/tests/data/video (made by its make_fixtures.sh):
# H.264 with B-frames, a rotated H.264 file, HEVC, and an audio-only MP4.
for name in ["bframes.mp4", "rotated90.mp4", "hevc.mp4", "audio_only.m4a"]:
    with open(os.path.join(ROOT, "crates", "tc3r-io", "tests", "data", "video", name), "rb") as f:
        put("mp4", name, f.read())
