"""Small numpy rasteriser for ``render_mode="rgb_array"`` (no plotting library needed)."""

from __future__ import annotations

import numpy as np

_BG = np.array([245, 245, 240], dtype=np.uint8)
_OBST = np.array([90, 90, 100], dtype=np.uint8)
_MARGIN = np.array([200, 200, 205], dtype=np.uint8)
_ROBOT = np.array([30, 110, 200], dtype=np.uint8)
_GOAL = np.array([40, 170, 70], dtype=np.uint8)
_BEAM = np.array([230, 120, 40], dtype=np.uint8)
_PATH = np.array([30, 60, 140], dtype=np.uint8)


class Canvas:
    """A ``size x size`` image of the world rectangle ``bounds`` (y up)."""

    def __init__(self, bounds, size: int = 400) -> None:
        xmin, xmax, ymin, ymax = bounds
        self.scale = (size - 1) / max(xmax - xmin, ymax - ymin)
        self.xmin, self.ymax = xmin, ymax
        self.w = int(round((xmax - xmin) * self.scale)) + 1
        self.h = int(round((ymax - ymin) * self.scale)) + 1
        self.img = np.empty((self.h, self.w, 3), dtype=np.uint8)
        self.img[:] = _BG
        self._py, self._px = np.mgrid[0 : self.h, 0 : self.w]

    def to_px(self, p) -> np.ndarray:
        p = np.asarray(p, dtype=float)
        return np.stack([(p[..., 0] - self.xmin) * self.scale,
                         (self.ymax - p[..., 1]) * self.scale], axis=-1)

    def disc(self, centre, radius: float, colour) -> None:
        c = self.to_px(centre)
        r = max(radius * self.scale, 1.0)
        self.img[(self._px - c[0]) ** 2 + (self._py - c[1]) ** 2 <= r * r] = colour

    def polyline(self, points, colour) -> None:
        pts = self.to_px(points)
        for a, b in zip(pts[:-1], pts[1:], strict=True):
            n = int(np.ceil(np.hypot(*(b - a)))) + 1
            t = np.linspace(0.0, 1.0, n)[:, None]
            q = np.round(a + t * (b - a)).astype(int)
            ok = (q[:, 0] >= 0) & (q[:, 0] < self.w) & (q[:, 1] >= 0) & (q[:, 1] < self.h)
            self.img[q[ok, 1], q[ok, 0]] = colour


def render_nav(scene, pose, ranges, beam_angles, path, size: int = 400) -> np.ndarray:
    """Obstacles (with their safety margin), goal, path, range beams and the robot."""
    cv = Canvas(scene.bounds, size)
    for cx, cy, r in scene.obstacles:
        cv.disc((cx, cy), r + scene.inflation, _MARGIN)
    for cx, cy, r in scene.obstacles:
        cv.disc((cx, cy), r, _OBST)
    cv.disc(scene.goal, scene.goal_tolerance, _GOAL)
    if len(path) > 1:
        cv.polyline(path, _PATH)
    for rng_, ang in zip(ranges, beam_angles, strict=True):
        end = pose[:2] + rng_ * np.array([np.cos(pose[2] + ang), np.sin(pose[2] + ang)])
        cv.polyline(np.array([pose[:2], end]), _BEAM)
    cv.disc(pose[:2], scene.robot_radius, _ROBOT)
    nose = pose[:2] + 2 * scene.robot_radius * np.array([np.cos(pose[2]), np.sin(pose[2])])
    cv.polyline(np.array([pose[:2], nose]), _PATH)
    return cv.img
