"""The value probe: HU and SUV along one viewing ray, with the reference renderer's sampling
(core/reference.py: trilinear, each grid in its own index space, the same TF and fusion).

Two points are reported: the first sample whose fused opacity exceeds PROBE_MIN_ALPHA
(the surface the user sees under the cursor) and the sample of highest SUV along the ray
(what a maximum-intensity projection would show there), each with both values, its
position in patient space (mm) and the segments it lies in.
"""
from __future__ import annotations

import numpy as np

from .reference import GridSampler, default_step_m, modality_alpha_colour
from .segments import INSIDE_FRACTION
from .transfer import FusionParams, fuse_shares

PROBE_MIN_ALPHA = 0.01     # fused opacity per unit distance: where the view turns visible
# What each modality's value is called in a probe record (its units: HU, SUVbw, the MR's own).
VALUE_NAMES = {"ct": "hu", "pet": "suv", "mr": "mr"}


def _segments_at(points_m: np.ndarray, masks: dict) -> list[list[str]]:
    """For each point, the names of the segments whose mask voxel there is >= half inside."""
    out = [[] for _ in range(len(points_m))]
    for name, mask in masks.items():
        q = np.rint(mask.world_to_index(points_m)).astype(np.int64)
        ok = np.all((q >= 0) & (q < np.array(mask.shape)), axis=1)
        hit = np.zeros(len(points_m), bool)
        hit[ok] = mask.values[q[ok, 0], q[ok, 1], q[ok, 2]] >= INSIDE_FRACTION
        for n in np.nonzero(hit)[0]:
            out[n].append(name)
    return out


def probe_ray(origin_m, direction, grids: dict, params: FusionParams, near: float = 0.0,
              far: float = np.inf, masks: dict | None = None, clip=None, step_m: float | None = None) -> dict:
    """HU, SUV (and the MR's value) at the first visible sample and at the SUV maximum along
    one ray (world metres; `grids` maps modality keys to grids, their affines in the same
    world). The first visible sample is found by the fused opacity every renderer draws:
    each modality's opacity weighted by its share (transfer.fuse_shares, with the MR's
    weight). Keys are absent where the ray misses."""
    styles = params.styles
    keyed = {key: (g, styles[key]) for key, g in grids.items() if g is not None and key in styles}
    if not keyed:
        raise ValueError("nothing to probe: no image grid")
    origin = np.asarray(origin_m, float).reshape(1, 3)
    d = np.asarray(direction, float).reshape(1, 3)
    d = d / np.linalg.norm(d)
    samplers = {key: GridSampler(g) for key, (g, _style) in keyed.items()}
    t0, t1 = np.inf, -np.inf
    for s in samplers.values():
        a, b = s.ray_interval(origin, d)
        t0, t1 = min(t0, float(a[0])), max(t1, float(b[0]))
    t0, t1 = max(t0, near), min(t1, far)
    if clip is not None:
        c0, c1 = clip.ray_interval(origin, d)
        t0, t1 = max(t0, float(c0[0])), min(t1, float(c1[0]))
    record = {"hit": False}
    if not t1 > t0:
        return record
    step = step_m or default_step_m([g for g, _ in keyed.values()])
    t = t0 + (np.arange(int(np.ceil((t1 - t0) / step))) + 0.5) * step
    t = t[t < t1]
    pts = origin + d * t[:, None]
    values, samples = {}, {}
    for key, (g, style) in keyed.items():
        v = samplers[key].sample(pts)
        inside = samplers[key].inside(pts)
        alpha, colour = modality_alpha_colour(v, g, style)
        values[key] = np.where(inside, v, np.nan)
        samples[key] = (np.where(inside, alpha, 0.0), colour)
    alpha_f, _ = fuse_shares(samples, params.shares())
    masks = masks or {}

    def point(n: int) -> dict:
        where = {"depth_m": round(float(t[n]), 5), "position_mm": [round(float(c), 2) for c in pts[n] * 1e3]}
        for key, v in values.items():
            where[VALUE_NAMES.get(key, key)] = round(float(v[n]), 4 if key == "pet" else 2)
        where["segments"] = _segments_at(pts[n:n + 1], masks)[0]
        return where
    visible = np.nonzero(alpha_f > PROBE_MIN_ALPHA)[0]
    if len(visible):
        record["hit"] = True
        record["first_visible"] = point(int(visible[0]))
    if "pet" in values and np.isfinite(values["pet"]).any():
        record["hit"] = True
        record["max_suv"] = point(int(np.nanargmax(values["pet"])))
    return record


def probe_pixel(camera, x: int, y: int, grids: dict, params, masks=None, clip=None) -> dict:
    """probe_ray through pixel (x, y) of the camera's image, y from the top row."""
    if not (0 <= x < camera.width and 0 <= y < camera.height):
        raise ValueError(f"pixel ({x}, {y}) is outside the {camera.width}x{camera.height} image")
    origins, dirs, near, far = camera.rays()
    n = y * camera.width + x
    return probe_ray(origins[n], dirs[n], grids, params, float(near[n]), float(far[n]), masks, clip)
