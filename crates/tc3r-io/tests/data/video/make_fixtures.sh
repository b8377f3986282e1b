#!/usr/bin/env bash
# Regenerates the small video fixtures of tests/video.rs with ffmpeg (libx264, libx265,
# libvpx-vp9, aac); bt709.mp4 signals the BT.709 matrix in its SPS. The frames are
# synthetic, written by the Python below: frame i of
# `quadrants` has red, green, blue and white quadrants (so a rotation is visible), frame i
# of `ramp` is a gradient whose brightness grows with i (so the order is visible).
set -euo pipefail
cd "$(dirname "$0")"
frames() { # kind width height count -> raw rgb24 on stdout
  python3 - "$@" <<'PY'
import sys
kind, w, h, n = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4])
out = sys.stdout.buffer
for i in range(n):
    row = bytearray()
    for y in range(h):
        for x in range(w):
            if kind == "quadrants":
                top, left = y < h // 2, x < w // 2
                px = (220, 30, 30) if top and left else (30, 200, 30) if top else (30, 30, 220) if left else (235, 235, 235)
            else:
                base = 20 + 12 * i
                px = (min(255, base + x), min(255, base + y), min(255, base + (x + y) // 2))
            row += bytes(px)
    out.write(bytes(row))
PY
}
raw="-f rawvideo -pix_fmt rgb24 -framerate 10"
ff="ffmpeg -hide_banner -loglevel error -y"
frames quadrants 48 32 4 | $ff $raw -s 48x32 -i - -c:v libx264 -pix_fmt yuv420p rotated90.mp4
# A 90-degree clockwise display matrix in the track header (what phones write when held
# upright; ffmpeg 5.1 has no option for it): a=0 b=1 c=-1 d=0, translated by the height.
python3 - rotated90.mp4 32 <<'PY'
import struct, sys
path, height = sys.argv[1], int(sys.argv[2])
b = bytearray(open(path, "rb").read())
i = b.index(b"tkhd") + 4
version = b[i]
m = i + 4 + (32 if version == 1 else 20) + 8 + 8
b[m:m + 36] = struct.pack(">9i", 0, 1 << 16, 0, -(1 << 16), 0, 0, height << 16, 0, 1 << 30)
open(path, "wb").write(bytes(b))
PY
frames ramp 64 48 16 | $ff $raw -s 64x48 -i - -c:v libx264 -pix_fmt yuv420p -profile:v high -bf 3 -g 16 -x264-params b-pyramid=normal bframes.mp4
frames quadrants 64 48 4 | $ff $raw -s 64x48 -i - -c:v libx264 -pix_fmt yuv420p -colorspace bt709 -color_primaries bt709 -color_trc bt709 bt709.mp4
frames ramp 64 48 4 | $ff $raw -s 64x48 -i - -c:v libx265 -pix_fmt yuv420p -tag:v hvc1 -x265-params log-level=error hevc.mp4
frames ramp 64 48 4 | $ff $raw -s 64x48 -i - -c:v libvpx-vp9 -pix_fmt yuv420p vp9.webm
$ff -f lavfi -i "sine=frequency=440:duration=0.1" -c:a aac audio_only.m4a
ls -l
