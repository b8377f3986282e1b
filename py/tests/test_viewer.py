"""The 3D viewer page in a real browser, and a quiet first run.

The built-in demo runs once, in a child Python without XDG_RUNTIME_DIR (as on a fresh
machine): its stderr must not carry the Vulkan driver's complaint about it. The demo's viewer
page is then opened in headless Chromium (Debian's package), driven over the DevTools
protocol on a pipe (no driver binary, no extra Python package): the test reads the page's
state through its script, moves the frame slider and checks that the points drawn move as
the tracks NPZ says, and that a screenshot shows the point cloud.

Without a Chromium the browser tests are skipped, unless TC3R_REQUIRE_BROWSER=1 (CI sets
it). TC3R_VIEWER_SCREENSHOT=path.png keeps the screenshot (docs/viewer.png comes from it).
"""

import base64
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
import zlib
from pathlib import Path

import numpy as np
import pytest

import trackcraft3r

BG = np.array([0x15, 0x17, 0x1C])


# --- the demo, run once like a newcomer's first run -----------------------------------------


@pytest.fixture(scope="module")
def demo_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("demo") / "d"
    env = {k: v for k, v in os.environ.items() if k != "XDG_RUNTIME_DIR"}
    code = "import sys, trackcraft3r; print(trackcraft3r.demo(sys.argv[1])['viewer'])"
    p = subprocess.run([sys.executable, "-c", code, str(out)], env=env, capture_output=True, text=True, timeout=900)
    assert p.returncode == 0, p.stderr
    return out, Path(p.stdout.strip().splitlines()[-1]), p.stderr


def test_first_run_without_a_runtime_dir_is_quiet(demo_run):
    _, _, stderr = demo_run
    assert "XDG_RUNTIME_DIR" not in stderr, stderr


def test_viewer_from_python_matches_the_demo_page(demo_run, tmp_path):
    out, page, _ = demo_run
    assert page == out / "viewer.html" and page.is_file()
    tracks = trackcraft3r.read_npz(out / "tracks.npz")
    # From the NPZ path, from the dict of arrays, as text or to a file: the same page.
    html = trackcraft3r.viewer(out / "tracks.npz", title="trackcraft3r demo: the built-in model on the built-in clip")
    assert html == page.read_text()
    written = trackcraft3r.viewer(tracks, tmp_path / "v.html", step=2)
    assert written == str(tmp_path / "v.html")
    meta = json.loads(_between((tmp_path / "v.html").read_text(), 'id="tc3r-meta">', "</script>"))
    assert meta["step"] == 2 and meta["n"] == 32 * 48
    with pytest.raises(ValueError, match="visibility"):
        trackcraft3r.viewer({**tracks, "visibility": tracks["visibility"][:2]})
    with pytest.raises(ValueError, match="step"):
        trackcraft3r.viewer(tracks, step=0)
    with pytest.raises(FileNotFoundError):
        trackcraft3r.viewer(tmp_path / "missing.npz")


def _between(s, a, b):
    i = s.index(a) + len(a)
    return s[i : s.index(b, i)]


# --- a DevTools-protocol client over --remote-debugging-pipe --------------------------------


def _chromium():
    for name in ("chromium", "chromium-browser", "google-chrome"):
        p = shutil.which(name)
        if p:
            return p
    return None


class Browser:
    """Headless Chromium with one page, driven through CDP on fds 3 (in) and 4 (out)."""

    def __init__(self, binary, width, height):
        self.profile = tempfile.mkdtemp(prefix="tc3r-chromium-")
        cmd_r, self._cmd_w = os.pipe()
        self._res_r, res_w = os.pipe()

        def child_fds():
            a, b = os.dup(cmd_r), os.dup(res_w)
            os.dup2(a, 3)
            os.dup2(b, 4)

        args = [
            binary,
            "--headless",
            "--remote-debugging-pipe",
            "--no-sandbox",
            "--no-first-run",
            "--no-default-browser-check",
            "--disable-extensions",
            "--disable-background-networking",
            "--mute-audio",
            "--hide-scrollbars",
            "--use-angle=swiftshader",
            "--enable-unsafe-swiftshader",
            f"--user-data-dir={self.profile}",
            f"--window-size={width},{height}",
            "about:blank",
        ]
        self.proc = subprocess.Popen(
            args, preexec_fn=child_fds, pass_fds=(3, 4), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
        )
        os.close(cmd_r)
        os.close(res_w)
        self._buf = b""
        self._id = 0
        target = self.call("Target.createTarget", url="about:blank")["targetId"]
        self.session = self.call("Target.attachToTarget", targetId=target, flatten=True)["sessionId"]
        self.call("Emulation.setDeviceMetricsOverride", width=width, height=height, deviceScaleFactor=1, mobile=False)
        self.call("Page.enable")

    def call(self, method, session=True, **params):
        self._id += 1
        msg = {"id": self._id, "method": method, "params": params}
        if session and getattr(self, "session", None):
            msg["sessionId"] = self.session
        os.write(self._cmd_w, json.dumps(msg).encode() + b"\0")
        deadline = time.time() + 60
        while True:
            while b"\0" not in self._buf:
                if time.time() > deadline:
                    raise TimeoutError(method)
                chunk = os.read(self._res_r, 1 << 16)
                if not chunk:
                    raise RuntimeError(f"chromium exited during {method}")
                self._buf += chunk
            raw, self._buf = self._buf.split(b"\0", 1)
            reply = json.loads(raw)
            if reply.get("id") == self._id:
                if "error" in reply:
                    raise RuntimeError(f"{method}: {reply['error']}")
                return reply.get("result", {})

    def js(self, expr):
        r = self.call("Runtime.evaluate", expression=expr, returnByValue=True, awaitPromise=True)
        if "exceptionDetails" in r:
            raise RuntimeError(f"{expr}: {r['exceptionDetails']}")
        return r["result"].get("value")

    def screenshot(self):
        return base64.b64decode(self.call("Page.captureScreenshot", format="png")["data"])

    def close(self):
        try:
            self.call("Browser.close", session=False)
            self.proc.wait(timeout=20)
        except Exception:
            self.proc.kill()
            self.proc.wait()
        os.close(self._cmd_w)
        os.close(self._res_r)
        shutil.rmtree(self.profile, ignore_errors=True)


def decode_png(data):
    """8-bit RGB/RGBA non-interlaced PNG -> (H, W, C) uint8."""
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    pos, idat = 8, b""
    while pos < len(data):
        n = int.from_bytes(data[pos : pos + 4], "big")
        kind, body = data[pos + 4 : pos + 8], data[pos + 8 : pos + 8 + n]
        if kind == b"IHDR":
            w, h = int.from_bytes(body[0:4], "big"), int.from_bytes(body[4:8], "big")
            depth, ctype, interlace = body[8], body[9], body[12]
            assert depth == 8 and ctype in (2, 6) and interlace == 0, (depth, ctype, interlace)
        elif kind == b"IDAT":
            idat += body
        pos += 12 + n
    c = 3 if ctype == 2 else 4
    raw = np.frombuffer(zlib.decompress(idat), np.uint8).reshape(h, 1 + w * c)
    out = np.zeros((h, w * c), np.int32)
    prev = np.zeros(w * c, np.int32)
    for y in range(h):
        f, line = raw[y, 0], raw[y, 1:].astype(np.int32)
        if f == 0:
            cur = line
        elif f == 2:
            cur = (line + prev) & 255
        elif f in (1, 3, 4):
            cur = np.zeros_like(line)
            for x in range(w * c):
                a = cur[x - c] if x >= c else 0
                b = prev[x]
                cc = prev[x - c] if x >= c else 0
                if f == 1:
                    pred = a
                elif f == 3:
                    pred = (a + b) // 2
                else:
                    p = a + b - cc
                    pa, pb, pc = abs(p - a), abs(p - b), abs(p - cc)
                    pred = a if pa <= pb and pa <= pc else (b if pb <= pc else cc)
                cur[x] = (line[x] + pred) & 255
        else:
            raise ValueError(f"PNG filter {f}")
        out[y] = cur
        prev = cur
    return out.reshape(h, w, c)[..., :3].astype(np.uint8)


@pytest.fixture(scope="module")
def browser():
    binary = _chromium()
    if binary is None:
        if os.environ.get("TC3R_REQUIRE_BROWSER") == "1":
            pytest.fail("no chromium on PATH (TC3R_REQUIRE_BROWSER=1): apt-get install chromium")
        pytest.skip("no chromium on PATH")
    b = Browser(binary, 1000, 640)
    yield b
    b.close()


def open_page(browser, page):
    browser.call("Page.navigate", url=page.resolve().as_uri())
    deadline = time.time() + 60
    while time.time() < deadline:
        s = browser.js("window.viewerState ? JSON.stringify(viewerState) : null")
        if s:
            s = json.loads(s)
            assert not s["error"], s["error"]
            if s["ready"]:
                return s
        time.sleep(0.1)
    raise TimeoutError("the viewer did not become ready")


def test_viewer_in_headless_chromium(demo_run, browser):
    out, page, _ = demo_run
    npz = trackcraft3r.read_npz(out / "tracks.npz")
    tm, vis = npz["track_map"], npz["visibility"]
    T, H, W, _ = tm.shape

    s = open_page(browser, page)
    assert s["webgl"] in ("webgl2", "webgl")
    assert (s["frames"], s["height"], s["width"]) == (T, H, W)
    assert s["totalPixels"] == H * W
    g = s["grid"]
    assert g["step"] == 1 and s["pointsEmbedded"] == H * W  # the 64 x 96 demo fits whole
    assert s["playing"], "the page starts playing"
    assert s["pointsDrawn"] == H * W  # occluded points are dimmed, not hidden, by default
    text = browser.js("document.getElementById('stats').textContent")
    assert f"{H * W:,}" in text, text

    # Pause with the button, then move the slider as a user would.
    browser.js("document.getElementById('play').click()")
    assert browser.js("viewerState.playing") is False

    def slide(t):
        browser.js(
            f"(function(){{var e=document.getElementById('frame'); e.value='{t}';"
            "e.dispatchEvent(new Event('input', {bubbles: true})); })()"
        )
        assert browser.js("viewerState.frame") == t

    # The points that move most between frame 0 and the last frame, and a spread of others.
    motion = np.linalg.norm(tm[-1] - tm[0], axis=-1)
    order = np.argsort(motion.ravel())[::-1]
    picks = [divmod(int(i), W) for i in order[:12]] + [(v, u) for v in (5, 31, 60) for u in (3, 47, 90)]
    uvs = [[u, v] for v, u in picks]
    meta = json.loads(_between(page.read_text(), 'id="tc3r-meta">', "</script>"))
    tol = np.array(meta["scale"]) * 0.5 + 1e-6

    drawn = {}
    for t in (0, T // 2, T - 1):
        slide(t)
        pts = browser.js(f"JSON.stringify(viewerPoints({json.dumps(uvs)}))")
        pts = json.loads(pts)
        for (u, v), p in zip(uvs, pts):
            assert p is not None and p["frame"] == t
            want = tm[t, v, u]
            assert np.all(np.abs(np.array(p["position"]) - want) <= tol), (u, v, t, p["position"], want)
            assert abs(p["visibility"] - vis[t, v, u]) < 0.005
            assert p["drawn"]
        drawn[t] = pts
        # With occluded points hidden, exactly the visible ones are drawn.
        browser.js("(function(){var e=document.getElementById('occ'); e.value='hide'; e.dispatchEvent(new Event('change'));})()")
        assert browser.js("viewerState.pointsDrawn") == int((vis[t] >= 0.5).sum())
        browser.js("(function(){var e=document.getElementById('occ'); e.value='dim'; e.dispatchEvent(new Event('change'));})()")
        assert browser.js("viewerState.pointsDrawn") == H * W

    # On screen, the moving points moved and the motion agrees with the tracks: the drawn
    # 3D displacement equals the NPZ displacement (to the quantization).
    for k, (u, v) in enumerate(uvs[:12]):
        d3 = np.array(drawn[T - 1][k]["position"]) - np.array(drawn[0][k]["position"])
        assert np.all(np.abs(d3 - (tm[-1, v, u] - tm[0, v, u])) <= 2 * tol)
        a, b = drawn[0][k]["screen"], drawn[T - 1][k]["screen"]
        if motion[v, u] > 0.02 * np.linalg.norm(tm[0, v, u]):
            assert np.hypot(b[0] - a[0], b[1] - a[1]) > 0.5, (u, v, a, b)

    # Subsampling and the controls' effect on the state.
    browser.js("(function(){var e=document.getElementById('sub'); e.value='2'; e.dispatchEvent(new Event('change'));})()")
    assert browser.js("viewerState.pointsDrawn") == ((H + 1) // 2) * ((W + 1) // 2)
    browser.js("(function(){var e=document.getElementById('sub'); e.value='1'; e.dispatchEvent(new Event('change'));})()")

    # A screenshot at the last frame shows the point cloud: many pixels that are not the
    # background, in many colours.
    slide(T - 1)
    png = browser.screenshot()
    keep = os.environ.get("TC3R_VIEWER_SCREENSHOT")
    if keep:
        Path(keep).write_bytes(png)
    img = decode_png(png)
    assert img.shape[:2] == (640, 1000)
    # The overlay boxes are drawn over the canvas; look at the middle of the picture.
    mid = img[120:520, 100:900].astype(np.int32)
    non_bg = np.abs(mid - BG).sum(-1) > 40
    assert non_bg.mean() > 0.10, f"only {non_bg.mean():.1%} of the view is not background"
    assert mid[non_bg].std(0).mean() > 15, "the drawn pixels have one colour"
    assert browser.js("viewerState.error") is None
