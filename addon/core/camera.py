"""Camera rays with Blender's conventions (sensor fit, shift, ortho scale, clip range).

The Blender layer fills a CameraModel from a camera object; the reference ray marcher
and the tests only see this model. Pixel (0, 0) is the top-left pixel centre.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# A pixel's value: the ray through its centre, or the mean over its square (an engine that
# takes point samples averages AREA_SUPERSAMPLE x AREA_SUPERSAMPLE centres of sub-pixels).
PIXELS = ("point", "area")
AREA_SUPERSAMPLE = 4


@dataclass
class CameraModel:
    matrix_world: np.ndarray          # 4x4, camera looks along its local -Z, up is +Y
    width: int
    height: int
    kind: str = "PERSP"               # "PERSP" or "ORTHO"
    lens_mm: float = 50.0
    sensor_width_mm: float = 36.0
    sensor_height_mm: float = 24.0
    sensor_fit: str = "AUTO"          # "AUTO", "HORIZONTAL", "VERTICAL"
    ortho_scale: float = 1.0
    shift_x: float = 0.0
    shift_y: float = 0.0
    clip_start: float = 0.1
    clip_end: float = 100.0

    def _half_extent(self, size: float) -> tuple[float, float]:
        """Half width and half height of the image plane, for a fitted size `size`."""
        fit = self.sensor_fit
        if fit == "AUTO":
            fit = "HORIZONTAL" if self.width >= self.height else "VERTICAL"
        aspect = self.height / self.width
        if fit == "HORIZONTAL":
            return size / 2, size / 2 * aspect
        return size / 2 / aspect, size / 2

    def rays(self):
        """Origins (N, 3), unit directions (N, 3), and per-ray [t_near, t_far] along them."""
        w, h = self.width, self.height
        m = np.asarray(self.matrix_world, float)
        rot = m[:3, :3] / np.linalg.norm(m[:3, :3], axis=0)
        loc = m[:3, 3]
        px = (np.arange(w) + 0.5) / w - 0.5
        py = 0.5 - (np.arange(h) + 0.5) / h
        u, v = np.meshgrid(px, py)
        if self.kind == "ORTHO":
            hw, hh = self._half_extent(self.ortho_scale)
            big = 2 * max(hw, hh)
            x = u * 2 * hw + self.shift_x * big
            y = v * 2 * hh + self.shift_y * big
            local = np.stack([x.ravel(), y.ravel(), np.zeros(x.size)], axis=1)
            origins = local @ rot.T + loc
            dirs = np.tile(-rot[:, 2], (x.size, 1))
            near = np.full(x.size, self.clip_start)
            far = np.full(x.size, self.clip_end)
            return origins, dirs, near, far
        fitted = self.sensor_width_mm if self._fit_is_width() else self.sensor_height_mm
        hw, hh = self._half_extent(fitted / self.lens_mm)
        big = 2 * max(hw, hh)
        x = u * 2 * hw + self.shift_x * big
        y = v * 2 * hh + self.shift_y * big
        local = np.stack([x.ravel(), y.ravel(), -np.ones(x.size)], axis=1)
        norm = np.linalg.norm(local, axis=1)
        dirs = (local / norm[:, None]) @ rot.T
        origins = np.tile(loc, (x.size, 1))
        # Blender's clip distances are depths along the view axis, not ray lengths.
        return origins, dirs, self.clip_start * norm, self.clip_end * norm

    def _fit_is_width(self) -> bool:
        if self.sensor_fit == "AUTO":
            return True  # AUTO applies sensor_width to the larger image dimension
        return self.sensor_fit == "HORIZONTAL"


def framed(rotation: np.ndarray, lo, hi, width: int, height: int, lens_mm: float = 50.0,
           sensor_width_mm: float = 36.0, sensor_height_mm: float = 24.0, sensor_fit: str = "AUTO",
           kind: str = "PERSP", margin: float = 1.05) -> dict:
    """Where a camera with this orientation (3x3, looking along its -Z) stands to frame the
    box [lo, hi] (metres) exactly: its location, its clip range (the box's bounding sphere
    seen from there, so an object of the scene's that encloses the study lies outside it and
    cannot hide it, and a turn about the centre keeps the study inside it) and, for an
    orthographic camera, its scale."""
    rot = np.asarray(rotation, float)
    rot = rot / np.linalg.norm(rot, axis=0)
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    centre = (lo + hi) / 2
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    local = (corners - centre) @ rot          # x right, y up, z toward the camera
    radius = float(np.linalg.norm(hi - lo)) / 2 * margin
    model = CameraModel(np.eye(4), width, height, kind, lens_mm, sensor_width_mm, sensor_height_mm,
                        sensor_fit)
    out = {}
    if kind == "ORTHO":
        half_w, half_h = model._half_extent(1.0)     # image half-extents per unit of scale
        scale = margin * max(np.abs(local[:, 0]).max() / half_w, np.abs(local[:, 1]).max() / half_h)
        distance = radius + 0.01
        out["ortho_scale"] = float(scale)
    else:
        fitted = sensor_width_mm if model._fit_is_width() else sensor_height_mm
        tan_w, tan_h = model._half_extent(fitted / lens_mm)   # half-extents at unit distance
        need = local[:, 2] + np.maximum(np.abs(local[:, 0]) / tan_w, np.abs(local[:, 1]) / tan_h) * margin
        distance = float(need.max())
    out["location"] = centre + rot[:, 2] * distance
    out["clip_start"] = float(max(1e-4, distance - radius))
    out["clip_end"] = float(distance + radius)
    return out
