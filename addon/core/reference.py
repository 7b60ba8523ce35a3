"""Reference ray marcher: the ground truth of SPEC.md sections 1-6.

Each grid is sampled in its own index space with trilinear interpolation; outside the
grid (and in inactive voxels) a grid holds its background value, exactly as OpenVDB and
Blender sample it. Samples are fused per SPEC 5 and composited front to back with the
opacity corrected for the step (SPEC 4, 6). Vectorized over all pixels: one numpy pass
per step along the rays.
"""
from __future__ import annotations

import numpy as np

from .camera import CameraModel
from .grid import Grid
from .transfer import (PROJECTIONS, FusionParams, ModalityStyle, extinction_per_m, fuse_shares, lut_colour,
                       region_alpha_colour, spike_alpha)

TRANSMITTANCE_CUTOFF = 1e-6  # rays this opaque are finished (error <= 1e-6 of the background)
# A grid's extent: its voxel centres' box grown by this many voxels on every side (SPEC 1:
# outside it the modality contributes nothing). Within the extent, samples near the edge
# interpolate toward the background, as OpenVDB does. The node groups use the same number.
EXTENT_PAD_VOXELS = 0.0


def extent_unit_box(index_map) -> tuple[np.ndarray, np.ndarray, float]:
    """A grid's extent as a unit box, for the node groups' In Grid mask: (centre, rows,
    limit) such that a point p of object space lies within the extent exactly where
    max |rows @ (p - centre)| < limit. From the grid's object -> index map ({"rows",
    "offset", "size"}: index = rows @ p + offset): centre is the extent's centre, the rows
    are scaled to half-extents. A grid without extent along an axis holds no point (limit 0)."""
    rows = np.array([list(r) for r in index_map["rows"]], float)
    offset = np.array(list(index_map["offset"]), float)
    size = np.array(list(index_map["size"]), float)
    centre_index = (size - 1.0) / 2.0
    half = centre_index + EXTENT_PAD_VOXELS
    scaled = rows / np.where(half > 0, half, 1.0)[:, None]
    return np.linalg.solve(rows, centre_index - offset), scaled, 0.0 if (half <= 0).any() else 1.0


class GridSampler:
    """Trilinear sampler of one grid in its own index space, background outside."""

    def __init__(self, grid: Grid):
        self.grid = grid
        # One layer of background around the grid makes "outside" a plain clamp.
        self.padded = np.pad(grid.sanitized(), 1, constant_values=grid.background)
        self.inv = np.linalg.inv(grid.affine)

    def index_of(self, points_m: np.ndarray) -> np.ndarray:
        return points_m @ self.inv[:3, :3].T + self.inv[:3, 3]

    def inside(self, points_m: np.ndarray) -> np.ndarray:
        """True where points lie within the grid's extent (EXTENT_PAD_VOXELS around the centres)."""
        q = self.index_of(points_m)
        hi = np.array(self.grid.shape, float) - 1.0 + EXTENT_PAD_VOXELS
        return np.all((q >= -EXTENT_PAD_VOXELS) & (q <= hi), axis=1)

    def sample(self, points_m: np.ndarray) -> np.ndarray:
        q = self.index_of(points_m) + 1.0  # index in the padded array
        shape = np.array(self.padded.shape)
        q = np.clip(q, 0.0, shape - 1.0)
        i0 = np.minimum(np.floor(q).astype(np.int64), shape - 2)
        f = q - i0
        p = self.padded
        out = np.zeros(len(q), dtype=np.float64)
        for dx in (0, 1):
            wx = f[:, 0] if dx else 1.0 - f[:, 0]
            for dy in (0, 1):
                wy = f[:, 1] if dy else 1.0 - f[:, 1]
                for dz in (0, 1):
                    wz = f[:, 2] if dz else 1.0 - f[:, 2]
                    out += wx * wy * wz * p[i0[:, 0] + dx, i0[:, 1] + dy, i0[:, 2] + dz]
        return out

    def ray_interval(self, origins, dirs, pad_voxels: float = EXTENT_PAD_VOXELS):
        """Per-ray [t0, t1] where the ray is within the grid's extent (grown by pad_voxels)."""
        o = self.index_of(origins)
        d = dirs @ self.inv[:3, :3].T
        lo = np.full(3, -pad_voxels)
        hi = np.array(self.grid.shape, float) - 1.0 + pad_voxels
        with np.errstate(divide="ignore", invalid="ignore"):
            ta = (lo - o) / d
            tb = (hi - o) / d
        t_small = np.where(np.isnan(ta), -np.inf, np.minimum(ta, tb))
        t_large = np.where(np.isnan(tb), np.inf, np.maximum(ta, tb))
        # Rays parallel to a slab: inside it for all t, or never.
        parallel = d == 0
        inside = (o >= lo) & (o <= hi)
        t_small = np.where(parallel, np.where(inside, -np.inf, np.inf), t_small)
        t_large = np.where(parallel, np.where(inside, np.inf, -np.inf), t_large)
        return t_small.max(axis=1), t_large.min(axis=1)


def modality_alpha_colour(values: np.ndarray, grid: Grid, style: ModalityStyle):
    """Spike opacity and LUT colour of samples; empty space and non-finite values get 0."""
    alpha = spike_alpha(values, style.spike)
    alpha = np.where(np.isfinite(values) & (values >= grid.empty_below), alpha, 0.0)
    return alpha, lut_colour(values, style.lut, style.window_lo, style.window_hi)


def default_step_m(grids: list[Grid]) -> float:
    """SPEC 7: a quarter of the smallest voxel spacing of any grid."""
    return 0.25 * min(float(g.spacing_mm.min()) for g in grids) * 1e-3


def _checked_step(step_m, grids) -> float:
    """The step along the rays: the caller's, else SPEC 7's for these grids."""
    step = step_m or default_step_m(grids)
    if not step > 0:
        raise ValueError("ray-marching step must be > 0")
    return step


def _cut(t0, t1, near, far, clip, origins, dirs):
    """Each ray's interval cut to the camera's near and far and to what the clip keeps."""
    t0, t1 = np.maximum(t0, near), np.minimum(t1, far)
    if clip is not None:
        c0, c1 = clip.ray_interval(origins, dirs)
        t0, t1 = np.maximum(t0, c0), np.minimum(t1, c1)
    return t0, t1


def render(grids: dict, params: FusionParams, camera: CameraModel, step_m: float | None = None,
           background=(0.0, 0.0, 0.0), lh: dict | None = None, clip=None, progress=None) -> np.ndarray:
    """Render the fused study; returns linear RGB, shape (height, width, 3), row 0 on top.
    `grids` maps a modality key to its grid (None or a key without a style: not drawn); each
    is fused by its share (transfer.fusion_shares). `lh` maps a modality key to its (FL, FH)
    grids: where that modality's style has LH regions, they give its opacity and colour
    (region_alpha_colour). `clip` (core/clipping.Clip) cuts each ray's interval to what the
    cutaway keeps, exactly. progress(fraction) is told before each step along the rays (it
    may raise to cancel)."""
    if params.projection != "composite":
        return render_projection(grids, params, camera, step_m, background, clip, progress)
    styles = params.styles
    keyed = [(key, g, styles[key]) for key, g in grids.items() if g is not None and key in styles]
    if not keyed:
        raise ValueError("nothing to render: no image grid")
    step = _checked_step(step_m, [g for _key, g, _style in keyed])
    origins, dirs, near, far = camera.rays()
    samplers = [GridSampler(g) for _key, g, _style in keyed]
    lh_samplers = {key: tuple(GridSampler(x) for x in (lh or {})[key])
                   for key, _g, style in keyed if style.regions and key in (lh or {})}
    t0 = np.full(len(origins), np.inf)
    t1 = np.full(len(origins), -np.inf)
    for s in samplers:
        a, b = s.ray_interval(origins, dirs)
        t0, t1 = np.minimum(t0, a), np.maximum(t1, b)
    t0, t1 = _cut(t0, t1, near, far, clip, origins, dirs)

    radiance = np.zeros((len(origins), 3))
    transmittance = np.ones(len(origins))
    live = np.nonzero(t1 > t0)[0]
    n_steps = int(np.ceil(np.max(t1[live] - t0[live]) / step)) if len(live) else 0
    for k in range(n_steps):
        if progress is not None:
            progress(k / n_steps)
        t = t0[live] + (k + 0.5) * step
        inside = t < t1[live]
        live, t = live[inside], t[inside]
        if not len(live):
            break
        pts = origins[live] + dirs[live] * t[:, None]
        per_mod = {}
        for sampler, (key, g, style) in zip(samplers, keyed):
            if key in lh_samplers:
                fl_s, fh_s = lh_samplers[key]
                alpha, colour = region_alpha_colour(fl_s.sample(pts), fh_s.sample(pts), style.regions)
            else:
                alpha, colour = modality_alpha_colour(sampler.sample(pts), g, style)
            per_mod[key] = (np.where(sampler.inside(pts), alpha, 0.0), colour)
        alpha_f, colour = fuse_shares(per_mod, params.shares())
        sigma = extinction_per_m(alpha_f, params.unit_distance_mm)
        alpha_d = -np.expm1(-sigma * step)
        radiance[live] += (transmittance[live] * alpha_d)[:, None] * colour
        transmittance[live] *= 1.0 - alpha_d
        keep = transmittance[live] > TRANSMITTANCE_CUTOFF
        live = live[keep]
    radiance += transmittance[:, None] * np.asarray(background, float)
    return radiance.reshape(camera.height, camera.width, 3)


# Tolerances of the projections' sample rule: float round-off must not drop the samples that
# lie on a grid's first or last voxel centre, nor a ray that runs along a face (a camera whose
# matrix went through Blender's float32 is off by ~1e-6 of its distance: 1e-5 of a 10 mm voxel).
# A sample that far outside blends in the background by that weight (<= 1e-3 of a value).
ON_EDGE_VOXELS = 1e-3
ON_EXIT_STEPS = 1e-3
PROJECTED = {"mip": (np.maximum, -np.inf), "minip": (np.minimum, np.inf), "mean": (np.add, 0.0)}


def render_projection(grids: dict, params: FusionParams, camera: CameraModel, step_m: float | None = None,
                      background=(0.0, 0.0, 0.0), clip=None, progress=None) -> np.ndarray:
    """The projections of the numeric contract: along each ray, samples at t0 + k * step
    (k = 0, 1, ... while within t1) over the interval where the ray is inside a sampled
    modality's extent and the clip; each modality's projected value is the max / min / mean of
    its own samples (those inside its extent), shown through its window and LUT without
    opacity, and the pixel is the share-weighted sum of the modalities the ray sampled plus
    the background times the shares of those it did not. A modality with share 0 is not
    sampled. LH regions define opacity only: a projection shows values."""
    if params.projection not in PROJECTED:
        raise ValueError(f"unknown projection {params.projection!r}; choose one of {', '.join(PROJECTIONS)}")
    reduce, start = PROJECTED[params.projection]
    shares = params.shares()
    keyed = [(key, g, params.styles[key]) for key, g in grids.items()
             if g is not None and key in params.styles and shares.get(key, 0.0) > 0.0]
    if not keyed:
        raise ValueError("nothing to project: no image grid with a share of the fusion above 0")
    step = _checked_step(step_m, [g for _key, g, _style in keyed])
    origins, dirs, near, far = camera.rays()
    samplers = [GridSampler(g) for _key, g, _style in keyed]
    t0, t1 = np.full(len(origins), np.inf), np.full(len(origins), -np.inf)
    for sampler in samplers:
        a, b = sampler.ray_interval(origins, dirs)
        grazing = a > b    # missed by round-off along a face? then the face's tolerance decides
        pa, pb = sampler.ray_interval(origins[grazing], dirs[grazing], ON_EDGE_VOXELS)
        a[grazing], b[grazing] = pa, pb
        hit = a <= b
        t0, t1 = np.where(hit, np.minimum(t0, a), t0), np.where(hit, np.maximum(t1, b), t1)
    t0, t1 = _cut(t0, t1, near, far, clip, origins, dirs)
    projected = [np.full(len(origins), start) for _ in keyed]
    counts = [np.zeros(len(origins), np.int64) for _ in keyed]
    live = np.nonzero(t1 >= t0)[0]
    n_steps = int(np.floor(np.max(t1[live] - t0[live]) / step + ON_EXIT_STEPS)) + 1 if len(live) else 0
    for k in range(n_steps):
        if progress is not None:
            progress(k / n_steps)
        t = t0[live] + k * step
        within = t <= t1[live] + ON_EXIT_STEPS * step
        live, t = live[within], t[within]
        if not len(live):
            break
        pts = origins[live] + dirs[live] * t[:, None]
        for sampler, acc, count in zip(samplers, projected, counts):
            q = sampler.index_of(pts)
            hi = np.array(sampler.grid.shape, float) - 1.0
            inside = np.all((q >= -ON_EDGE_VOXELS) & (q <= hi + ON_EDGE_VOXELS), axis=1)
            values = sampler.sample(pts[inside])
            rays = live[inside]
            acc[rays] = reduce(acc[rays], values)
            count[rays] += 1
    image = np.zeros((len(origins), 3))
    covered = np.zeros(len(origins))
    for (key, _g, style), acc, count in zip(keyed, projected, counts):
        seen = count > 0
        value = acc[seen] / count[seen] if params.projection == "mean" else acc[seen]
        image[seen] += shares[key] * lut_colour(value, style.lut, style.window_lo, style.window_hi)
        covered[seen] += shares[key]
    image += (1.0 - covered)[:, None] * np.asarray(background, float)
    return image.reshape(camera.height, camera.width, 3)
