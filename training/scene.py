"""Procedural synthetic scenes with exact dense 3D ground-truth tracks (numpy only).

A scene: a textured back wall and floor (static), 2-3 textured rigid objects (spheres and
boxes) translating and rotating in front of them, and a pinhole camera moving slightly.
Every pixel is ray cast against the analytic shapes (nearest hit wins: an exact z-buffer).

World coordinates are frame-0 camera coordinates (OpenCV: x right, y down, z forward), so
extrinsics_w2c[0] is the identity and the runtime's output space equals world space.

Ground truth for every frame-0 pixel (u, v): the surface point it sees, moved with its
shape's rigid motion to frame t (static for wall/floor), in frame-0 camera coordinates,
and its visibility in frame t (inside the image and not hidden: its re-projected z agrees
with frame t's depth within 2%).

    python training/scene.py --seed 7 --out clip.npz --worldtrack clip_worldtrack.npz
"""
import argparse

import numpy as np

H, W, T = 64, 96, 8
FX = FY = 80.0
CX, CY = (W - 1) / 2.0, (H - 1) / 2.0
WALL_Z = 9.0
FLOOR_Y = 1.6


def rot(axis_angle):
    """Rodrigues: 3-vector axis*angle -> 3x3 rotation."""
    a = np.asarray(axis_angle, np.float64)
    th = np.linalg.norm(a)
    if th < 1e-12:
        return np.eye(3)
    k = a / th
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(th) * K + (1 - np.cos(th)) * K @ K


class Texture:
    """A smooth-plus-checker procedural colour field over 3D local coordinates."""

    def __init__(self, rng):
        self.c0 = rng.uniform(0.05, 0.95, 3)
        self.c1 = rng.uniform(0.05, 0.95, 3)
        self.freq = rng.uniform(2.0, 7.0)
        self.waves = rng.normal(0, 1, (4, 3)) * rng.uniform(1.5, 5.0)
        self.phase = rng.uniform(0, 2 * np.pi, 4)
        self.wave_col = rng.normal(0, 0.18, (4, 3))

    def __call__(self, p):  # p (N,3) -> (N,3) in [0,1]
        chk = (np.floor(p[:, 0] * self.freq) + np.floor(p[:, 1] * self.freq) + np.floor(p[:, 2] * self.freq)) % 2
        col = np.where(chk[:, None] > 0, self.c0, self.c1)
        col = col + np.sin(p @ self.waves.T + self.phase) @ self.wave_col
        return np.clip(col, 0, 1)


class Shape:
    """A rigid sphere or box: local geometry + per-frame pose (R_t, c_t) in world."""

    def __init__(self, rng, kind, t_frames):
        self.kind = kind
        self.tex = Texture(rng)
        depth = rng.uniform(3.0, 6.0)
        pos0 = np.array([rng.uniform(-0.45, 0.45) * depth * W / (2 * FX),
                         rng.uniform(-0.35, 0.35) * depth * H / (2 * FY), depth])
        if kind == "sphere":
            self.radius = rng.uniform(0.45, 0.85)
        else:
            self.half = rng.uniform(0.3, 0.7, 3)
        vel = rng.normal(0, 1, 3) * np.array([0.12, 0.08, 0.15])
        omega = rng.normal(0, 1, 3) * 0.12
        r0 = rot(rng.normal(0, 1, 3))
        self.R = [rot(omega * t) @ r0 for t in range(t_frames)]
        self.c = [pos0 + vel * t for t in range(t_frames)]

    def intersect(self, o, d, t):
        """Rays o (3,), d (N,3) world -> (lam (N,), local hit points (N,3)); lam=inf on miss."""
        R, c = self.R[t], self.c[t]
        ol = R.T @ (o - c)
        dl = d @ R  # R^T d per row
        n = len(d)
        lam = np.full(n, np.inf)
        if self.kind == "sphere":
            a = (dl * dl).sum(1)
            b = 2 * dl @ ol
            cc = ol @ ol - self.radius ** 2
            disc = b * b - 4 * a * cc
            ok = disc > 0
            s = np.sqrt(np.where(ok, disc, 0))
            l0 = (-b - s) / (2 * a)
            lam = np.where(ok & (l0 > 1e-4), l0, np.inf)
        else:
            with np.errstate(divide="ignore", invalid="ignore"):
                inv = 1.0 / np.where(np.abs(dl) < 1e-12, 1e-12, dl)
                t1 = (-self.half - ol) * inv
                t2 = (self.half - ol) * inv
            tmin = np.minimum(t1, t2).max(1)
            tmax = np.maximum(t1, t2).min(1)
            ok = (tmax >= tmin) & (tmin > 1e-4)
            lam = np.where(ok, tmin, np.inf)
        loc = ol + lam[:, None] * dl
        return lam, loc

    def to_world(self, loc, t):
        return loc @ self.R[t].T + self.c[t]


class Plane:
    """A static textured plane n.x = off (the back wall z = WALL_Z or the floor y = FLOOR_Y)."""

    def __init__(self, rng, axis, off):
        self.axis, self.off = axis, off
        self.tex = Texture(rng)
        self.tex.freq *= 0.6

    def intersect(self, o, d, t):
        with np.errstate(divide="ignore", invalid="ignore"):
            lam = (self.off - o[self.axis]) / d[:, self.axis]
        lam = np.where(np.isfinite(lam) & (lam > 1e-4), lam, np.inf)
        loc = o + np.where(np.isfinite(lam), lam, 0)[:, None] * d
        return lam, loc

    def to_world(self, loc, t):
        return loc


def camera_poses(rng, t_frames):
    """World-to-camera (T,4,4), frame 0 the identity; small smooth translation + rotation."""
    v = rng.normal(0, 1, 3) * np.array([0.03, 0.02, 0.04])
    w = rng.normal(0, 1, 3) * 0.006
    out = []
    for t in range(t_frames):
        c2w = np.eye(4)
        c2w[:3, :3] = rot(w * t)
        c2w[:3, 3] = v * t
        out.append(np.linalg.inv(c2w))
    return np.stack(out)


def pixel_dirs():
    v, u = np.meshgrid(np.arange(H, dtype=np.float64), np.arange(W, dtype=np.float64), indexing="ij")
    return np.stack([(u - CX) / FX, (v - CY) / FY, np.ones_like(u)], -1).reshape(-1, 3)


def generate(seed, t_frames=T):
    rng = np.random.default_rng(seed)
    shapes = [Plane(rng, 2, WALL_Z), Plane(rng, 1, FLOOR_Y)]
    for _ in range(rng.integers(2, 4)):
        shapes.append(Shape(rng, "sphere" if rng.random() < 0.5 else "box", t_frames))
    w2c = camera_poses(rng, t_frames)
    dirs_cam = pixel_dirs()
    rgb = np.zeros((t_frames, H * W, 3))
    depth = np.zeros((t_frames, H * W))
    hit0 = None
    for t in range(t_frames):
        c2w = np.linalg.inv(w2c[t])
        o, d = c2w[:3, 3], dirs_cam @ c2w[:3, :3].T  # camera-z of d is 1: lam is z-depth
        best = np.full(H * W, np.inf)
        sid = np.full(H * W, -1)
        loc = np.zeros((H * W, 3))
        for i, s in enumerate(shapes):
            lam, lc = s.intersect(o, d, t)
            closer = lam < best
            best = np.where(closer, lam, best)
            sid = np.where(closer, i, sid)
            loc = np.where(closer[:, None], lc, loc)
        assert np.isfinite(best).all(), "every ray must hit the wall"
        shade = np.zeros((H * W, 3))
        for i, s in enumerate(shapes):
            m = sid == i
            if m.any():
                shade[m] = s.tex(loc[m])
        # a fixed light direction modulates brightness by depth a little (no normals needed)
        rgb[t] = shade * (1.0 - 0.25 * np.clip((best - 2.0) / 10.0, 0, 1))[:, None]
        depth[t] = best
        if t == 0:
            hit0 = (sid.copy(), loc.copy())
    sid0, loc0 = hit0
    gt = np.zeros((t_frames, H * W, 3))
    vis = np.zeros((t_frames, H * W), bool)
    for t in range(t_frames):
        for i, s in enumerate(shapes):
            m = sid0 == i
            if m.any():
                gt[t, m] = s.to_world(loc0[m], t)
        pc = gt[t] @ w2c[t][:3, :3].T + w2c[t][:3, 3]
        z = pc[:, 2]
        u = np.round(pc[:, 0] / z * FX + CX)
        v = np.round(pc[:, 1] / z * FY + CY)
        inside = (z > 1e-3) & (u >= 0) & (u <= W - 1) & (v >= 0) & (v <= H - 1)
        ui = np.clip(u, 0, W - 1).astype(int)
        vi = np.clip(v, 0, H - 1).astype(int)
        dz = depth[t].reshape(H, W)[vi, ui]
        vis[t] = inside & (z <= dz * 1.02)
    return {
        "rgb": np.round(rgb * 255).clip(0, 255).astype(np.uint8).reshape(t_frames, H, W, 3),
        "depth_map": depth.reshape(t_frames, H, W).astype(np.float32),
        "fx_fy_cx_cy": np.array([FX, FY, CX, CY], np.float64),
        "extrinsics_w2c": w2c.astype(np.float64),
        "gt_track_map": gt.reshape(t_frames, H, W, 3).astype(np.float32),
        "gt_visibility": vis.reshape(t_frames, H, W),
    }


def worldtrack(clip, stride=4):
    """The WorldTrack evaluation layout: frame-0 pixels on a grid, tracks in each frame's camera."""
    t_frames = clip["rgb"].shape[0]
    v, u = np.meshgrid(np.arange(0, H, stride), np.arange(0, W, stride), indexing="ij")
    v, u = v.reshape(-1), u.reshape(-1)
    world = clip["gt_track_map"][:, v, u].astype(np.float64)  # (T,N,3) frame-0 camera = world
    w2c = clip["extrinsics_w2c"]
    cam = np.einsum("tij,tnj->tni", w2c[:, :3, :3], world) + w2c[:, None, :3, 3]
    return {
        "rgb": clip["rgb"],
        "tracks_XYZ": cam.astype(np.float32),
        "visibility": clip["gt_visibility"][:, v, u],
        "fx_fy_cx_cy": clip["fx_fy_cx_cy"],
        "depth_map": clip["depth_map"],
        "extrinsics_w2c": w2c,
        "extrinsics_w2c_gt": w2c,
    }


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--frames", type=int, default=T)
    ap.add_argument("--out", required=True)
    ap.add_argument("--worldtrack")
    a = ap.parse_args()
    clip = generate(a.seed, a.frames)
    np.savez_compressed(a.out, **clip)
    if a.worldtrack:
        np.savez_compressed(a.worldtrack, **worldtrack(clip))


if __name__ == "__main__":
    main()
