"""docs/demo_preview.png: frames 0, 3 and 7 of the demo's preview.gif side by side, enlarged.

    trackcraft3r demo --output /tmp/d
    python training/preview_strip.py /tmp/d/preview.gif docs/demo_preview.png   # needs Pillow
"""
import argparse

from PIL import Image, ImageSequence


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("gif")
    ap.add_argument("png")
    ap.add_argument("--frames", default="0,3,7")
    ap.add_argument("--scale", type=int, default=9)
    ap.add_argument("--gap", type=int, default=8)
    a = ap.parse_args()
    frames = [f.convert("RGB") for f in ImageSequence.Iterator(Image.open(a.gif))]
    pick = [frames[int(i)] for i in a.frames.split(",")]
    w, h = pick[0].size
    big = [f.resize((w * a.scale, h * a.scale), Image.NEAREST) for f in pick]
    out = Image.new("RGB", (len(big) * w * a.scale + (len(big) - 1) * a.gap, h * a.scale), "white")
    for i, f in enumerate(big):
        out.paste(f, (i * (w * a.scale + a.gap), 0))
    out.save(a.png, optimize=True)
    print("wrote", a.png, out.size)


if __name__ == "__main__":
    main()
