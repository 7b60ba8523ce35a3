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
