"""View-aligned slicing for the real-time preview (bpy-free geometry and quality rules).

The preview draws planes perpendicular to the view direction, intersected with the
study's box, back to front. Each fragment samples every modality in its own index
space and composites with the opacity corrected for the distance between planes
along its own ray (SPEC 4): for an orthographic camera that distance is the plane
spacing, for a perspective one it is spacing / cos(angle to the view axis).

Everything here is numpy; the Blender layer (addon/render/preview.py) only uploads the
polygons and uniforms this module computes.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .camera import CameraModel
from .clipping import Clip
from .grid import Grid

# The 12 edges of a box, as pairs of corner indices (corner bit 0 = x, 1 = y, 2 = z).
_BOX_EDGES = np.array([(a, b) for a in range(8) for b in range(8)
                       if a < b and bin(a ^ b).count("1") == 1])


@dataclass(frozen=True)
class Quality:
    """How finely the preview samples: planes per voxel along the view, a cap on the
    plane count, the fraction of the viewport's resolution it renders at, and optionally
    a budget of fragments per frame (planes x pixels the study covers), so that a view
    filled by the study (zoomed in) gets fewer planes instead of a lower frame rate.

    In the viewport a quality also has a time budget (`budget_s`): `fit_to_time` lowers
    the planes per voxel, then the resolution, down to the given floors, until the
    fragments the frame needs fit the budget at the measured fragment rate. Offscreen
    renders (tests, `render --engine preview`) use the quality as it is."""
    name: str
    planes_per_voxel: float
    max_planes: int
    resolution_scale: float
    max_fragments: int | None = None
    budget_s: float | None = None
    min_planes_per_voxel: float = 0.25
    min_resolution_scale: float = 0.125


QUALITIES = {
    # While the view or a parameter changes: a plane every two voxels (at most 96), a
    # quarter of the viewport's resolution. On this project's CPU OpenGL (llvmpipe) that
    # is the setting that keeps 500x500 at >= 25 fps; bench/preview reports its RMSE.
    # In the viewport: at most 25 ms of fragments a frame.
    "interactive": Quality("interactive", 0.5, 96, 0.25, max_fragments=900_000, budget_s=0.025,
                           min_planes_per_voxel=0.25, min_resolution_scale=0.125),
    # Still: a plane per smallest voxel spacing, full resolution (RMSE against
    # the reference 0.001-0.003 in bench/preview; four planes per voxel halve it again).
    # In the viewport: at most 0.6 s of fragments, never below half a plane per voxel at
    # half resolution (on a real GPU the budget never binds).
    "full": Quality("full", 1.0, 1024, 1.0, budget_s=0.6, min_planes_per_voxel=0.5,
                    min_resolution_scale=0.5),
}

# Seconds per fragment assumed before the first frame is timed: Mesa llvmpipe on two cores
# with this shader (measured: 12-17 ns); a real GPU is timed faster at once.
DEFAULT_SECONDS_PER_FRAGMENT = 15e-9


def fit_to_time(q: "Quality", pixels_full: float, planes_full: float,
                seconds_per_fragment: float) -> "Quality":
    """The quality with its planes per voxel and resolution lowered until the frame fits
    q.budget_s. pixels_full: pixels the study covers at the viewport's full resolution;
    planes_full: planes at q.planes_per_voxel (after the plane cap). Planes go first (down
    to q.min_planes_per_voxel), then resolution (to q.min_resolution_scale), then planes
    again, never below 8 planes. Without a budget, q as it is."""
    from dataclasses import replace
    if not q.budget_s or pixels_full <= 0 or planes_full <= 0:
        return q
    budget = q.budget_s / max(seconds_per_fragment, 1e-15)

    def fragments(scale, ppv):
        return pixels_full * scale * scale * max(8.0, planes_full * ppv / q.planes_per_voxel)
    scale, ppv = q.resolution_scale, q.planes_per_voxel
    if fragments(scale, ppv) > budget:
        ppv = max(q.min_planes_per_voxel, min(ppv, ppv * budget / fragments(scale, ppv)))
    if fragments(scale, ppv) > budget:
        scale = max(q.min_resolution_scale, min(scale, scale * (budget / fragments(scale, ppv)) ** 0.5))
    if fragments(scale, ppv) > budget:
        ppv = max(8.0 * q.planes_per_voxel / planes_full, ppv * budget / fragments(scale, ppv))
    if (scale, ppv) == (q.resolution_scale, q.planes_per_voxel):
        return q
    return replace(q, name=f"{q.name} (fitted)", planes_per_voxel=ppv, resolution_scale=scale,
                   max_fragments=None, budget_s=None)


class FragmentRate:
    """Seconds per fragment of the last frames (an exponential mean), for fit_to_time."""

    def __init__(self, seconds_per_fragment: float = DEFAULT_SECONDS_PER_FRAGMENT, weight: float = 0.3):
        self.seconds_per_fragment = seconds_per_fragment
        self.weight = weight

    def add(self, seconds: float, fragments: float):
        if fragments > 1e4 and seconds > 0:   # tiny frames time the overhead, not fragments
            self.seconds_per_fragment += self.weight * (seconds / fragments - self.seconds_per_fragment)


def planes_per_step(step_s: float, pixels: float, seconds_per_fragment: float) -> int:
    """Planes a refinement step of about step_s draws over `pixels` covered pixels at the
    measured fragment rate: at least one, so a refinement always ends."""
    return max(1, int(step_s / max(seconds_per_fragment * max(pixels, 1.0), 1e-15)))


# LH regions select FL/FH intervals; FL and FH jump by the whole contrast from one voxel to
# the next (an inner voxel's FL is its value, its boundary neighbour's is the lower
# material's), so a region's membership changes within a voxel and needs more samples than
# a spike over smooth values. Measured on the 4 mm phantom against the reference (48x48):
# RMSE 0.060 / 0.042 / 0.025 / 0.019 at 1 / 2 / 4 / 8 planes per voxel.
LH_PLANES_FACTOR = 4


def lh_quality(q: "Quality") -> "Quality":
    """The quality for drawing LH regions: LH_PLANES_FACTOR times the planes (and cap)."""
    from dataclasses import replace
    return replace(q, name=f"{q.name}+lh", planes_per_voxel=q.planes_per_voxel * LH_PLANES_FACTOR,
                   max_planes=q.max_planes * LH_PLANES_FACTOR,
                   min_planes_per_voxel=q.min_planes_per_voxel * LH_PLANES_FACTOR)


def quality(name_or_quality) -> Quality:
    if isinstance(name_or_quality, Quality):
        return name_or_quality
    try:
        return QUALITIES[name_or_quality]
    except KeyError:
        raise ValueError(f"unknown preview quality {name_or_quality!r}; "
                         f"choose one of {', '.join(QUALITIES)}") from None


def study_box(grids: list[Grid]) -> tuple[np.ndarray, np.ndarray]:
    """World-space axis-aligned box (metres) around every grid's voxel-centre box:
    outside it no modality contributes (SPEC 1), so no plane needs to go there."""
    corners = np.concatenate([g.corners_world() for g in grids])
    return corners.min(axis=0), corners.max(axis=0)


MIN_PLANES = 8   # planes through any box, however thin along the view


def plane_spacing_m(grids: list[Grid], view_dir, q: Quality, depth_range_m: float) -> float:
    """Distance between planes: the smallest voxel spacing of any grid over the planes per
    voxel (as the reference's step is a quarter of it, SPEC 7), whatever the view's
    direction, and no closer than the plane cap allows. Spacing the planes by the voxel
    footprint along the view instead (the slice spacing, for a view along the slices of an
    anisotropic CT) sampled such a view about once per slice: planes nearly parallel to the
    slices then alias with them into hard bands (IBSI CT, 3.27 mm slices, 0.98 mm pixels,
    within 5 degrees of axial at 96x72: RMSE 0.0052-0.0056 against 0.0008-0.0010 now;
    views along the other axes unchanged). `view_dir` is kept for callers; it no longer
    changes the spacing."""
    smallest = min(float(np.linalg.norm(g.affine[:3, :3], axis=0).min()) for g in grids)
    spacing = smallest / q.planes_per_voxel
    # A box thinner than a few voxels along the view (a thin cut) still gets MIN_PLANES.
    spacing = min(spacing, depth_range_m / MIN_PLANES) if depth_range_m > 0 else spacing
    return max(spacing, depth_range_m / q.max_planes)


def plane_depths(lo, hi, cam_pos, view_dir, spacing_m, near_m=0.0, far_m=np.inf):
    """Depths (along the view axis, from the camera) of the planes through the box, far to
    near. Planes sit at the midpoints of spacing_m-thick slabs, so a ray sees the same
    midpoint samples the reference ray marcher takes at that step."""
    corners = _box_corners(lo, hi)
    depth = (corners - np.asarray(cam_pos, float)) @ np.asarray(view_dir, float)
    d0, d1 = max(float(depth.min()), near_m), min(float(depth.max()), far_m)
    if not d1 > d0 or not spacing_m > 0:
        return np.zeros(0)
    n = int(np.ceil((d1 - d0) / spacing_m - 1e-9))  # no sliver plane from rounding
    return (d0 + (np.arange(n) + 0.5) * spacing_m)[::-1]


def _box_corners(lo, hi) -> np.ndarray:
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    bits = (np.arange(8)[:, None] >> np.arange(3)) & 1
    return np.where(bits, hi, lo)


def _plane_hits(lo, hi, cam_pos, view_dir, depths):
    """Edge crossings of every plane, ordered by angle around the plane's centre:
    points (planes, 12, 3) with the crossings first, and the count per plane."""
    corners = _box_corners(lo, hi)
    n = np.asarray(view_dir, float)
    heights = (corners - np.asarray(cam_pos, float)) @ n          # depth of each corner
    a, b = corners[_BOX_EDGES[:, 0]], corners[_BOX_EDGES[:, 1]]
    ha, hb = heights[_BOX_EDGES[:, 0]], heights[_BOX_EDGES[:, 1]]
    depths = np.asarray(depths, float)[:, None]                  # (planes, 1)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (depths - ha) / (hb - ha)                             # (planes, edges)
        hit = (t >= 0) & (t <= 1) & np.isfinite(t)
        points = a[None] + np.where(hit, t, 0.0)[..., None] * (b - a)[None]
    # An in-plane basis orders each polygon's vertices by angle around its centre.
    u = np.cross(n, [0.0, 0.0, 1.0] if abs(n[2]) < 0.9 else [1.0, 0.0, 0.0])
    u /= np.linalg.norm(u)
    v = np.cross(n, u)
    count = hit.sum(axis=1)
    centre = (points * hit[..., None]).sum(axis=1) / np.maximum(count, 1)[:, None]
    rel = points - centre[:, None]
    angle = np.where(hit, np.arctan2(rel @ v, rel @ u), np.inf)   # misses sort last
    order = np.argsort(angle, axis=1)
    return np.take_along_axis(points, order[..., None], axis=1), count


def plane_polygons(lo, hi, cam_pos, view_dir, depths) -> list[np.ndarray]:
    """Each plane (depth along view_dir from cam_pos) cut by the box: a convex polygon of
    3 to 6 world-space vertices in order, or none."""
    points, count = _plane_hits(lo, hi, cam_pos, view_dir, depths)
    polygons = []
    for p, c in zip(points, count):
        p = _unique_rows(p[:c]) if c >= 3 else np.zeros((0, 3))
        polygons.append(p if len(p) >= 3 else np.zeros((0, 3)))
    return polygons


def _unique_rows(p: np.ndarray, tol: float = 1e-9) -> np.ndarray:
    """Drop repeated vertices (a plane through a corner hits three edges there)."""
    keep = []
    for row in p:
        if not any(np.all(np.abs(row - q) <= tol) for q in keep):
            keep.append(row)
    return np.array(keep)


def plane_triangles(lo, hi, cam_pos, view_dir, depths) -> np.ndarray:
    """Triangle fans of every plane's polygon in drawing order, (3 * triangles, 3) float32,
    with no Python loop over planes (a frame's planes are rebuilt whenever the view moves).
    A plane through a corner repeats a vertex: its zero-area triangles draw nothing."""
    return _plane_fans(lo, hi, cam_pos, view_dir, depths)[0]


def _plane_fans(lo, hi, cam_pos, view_dir, depths) -> tuple[np.ndarray, np.ndarray]:
    """plane_triangles and, per plane, the index of its first vertex (planes + 1 entries:
    plane p is vertices starts[p]:starts[p + 1]), so a frame can be drawn a few planes at a time."""
    points, count = _plane_hits(lo, hi, cam_pos, view_dir, depths)
    fan = np.arange(1, 11)                                         # triangle (0, i, i + 1)
    valid = fan[None, :] + 1 < count[:, None]                      # (planes, 10)
    k, col = np.nonzero(valid)                                     # plane-major: back to front
    i = fan[col]
    tris = np.stack([points[k, 0], points[k, i], points[k, i + 1]], axis=1)
    starts = 3 * np.searchsorted(k, np.arange(len(count) + 1))
    return tris.reshape(-1, 3).astype(np.float32), starts


def view_matrix(camera: CameraModel) -> np.ndarray:
    """World to camera (view) space: the inverse of the camera's unscaled world matrix."""
    m = np.asarray(camera.matrix_world, float).copy()
    m[:3, :3] /= np.linalg.norm(m[:3, :3], axis=0)
    return np.linalg.inv(m)


def projection_matrix(camera: CameraModel) -> np.ndarray:
    """OpenGL clip-space projection with Blender's sensor fit, shift and clip range:
    the matrix Blender's own `calc_matrix_camera` gives (a test checks it)."""
    near, far = camera.clip_start, camera.clip_end
    if camera.kind == "ORTHO":
        hw, hh = camera._half_extent(camera.ortho_scale)
        big = 2 * max(hw, hh)
        l, r = -hw + camera.shift_x * big, hw + camera.shift_x * big
        b, t = -hh + camera.shift_y * big, hh + camera.shift_y * big
        m = np.zeros((4, 4))
        m[0, 0], m[1, 1], m[2, 2] = 2 / (r - l), 2 / (t - b), -2 / (far - near)
        m[0, 3], m[1, 3], m[2, 3] = -(r + l) / (r - l), -(t + b) / (t - b), -(far + near) / (far - near)
        m[3, 3] = 1.0
        return m
    fitted = camera.sensor_width_mm if camera._fit_is_width() else camera.sensor_height_mm
    hw, hh = camera._half_extent(fitted / camera.lens_mm)    # at unit distance
    big = 2 * max(hw, hh)
    l, r = (-hw + camera.shift_x * big) * near, (hw + camera.shift_x * big) * near
    b, t = (-hh + camera.shift_y * big) * near, (hh + camera.shift_y * big) * near
    m = np.zeros((4, 4))
    m[0, 0], m[1, 1] = 2 * near / (r - l), 2 * near / (t - b)
    m[0, 2], m[1, 2] = (r + l) / (r - l), (t + b) / (t - b)
    m[2, 2], m[2, 3] = -(far + near) / (far - near), -2 * far * near / (far - near)
    m[3, 2] = -1.0
    return m


# Orthogonal views (SPEC 1 axes, LPS): the axis each slab is thin along and the direction
# the camera looks, radiological convention (axial from the feet, coronal from the front,
# sagittal from the patient's left).
# The views a reader names: where the camera looks (forward) and which way is up, in world
# (LPS: +X the patient's left, +Y posterior, +Z superior). Radiological: in the anterior view the
# patient's right is on the image's left and superior at the top; the inferior view is the
# axial convention (from the feet, anterior up), the left view the sagittal one (anterior left).
VIEWS = {
    "anterior": (np.array([0.0, 1.0, 0.0]), np.array([0.0, 0.0, 1.0])),
    "posterior": (np.array([0.0, -1.0, 0.0]), np.array([0.0, 0.0, 1.0])),
    "left": (np.array([-1.0, 0.0, 0.0]), np.array([0.0, 0.0, 1.0])),
    "right": (np.array([1.0, 0.0, 0.0]), np.array([0.0, 0.0, 1.0])),
    "superior": (np.array([0.0, 0.0, -1.0]), np.array([0.0, -1.0, 0.0])),
    "inferior": (np.array([0.0, 0.0, 1.0]), np.array([0.0, -1.0, 0.0])),
}
# The panel's slabs: (the axis the slab is thin along, forward, up) of their views.
ORTHO_VIEWS = {"axial": (2, *VIEWS["inferior"]), "coronal": (1, *VIEWS["anterior"]),
               "sagittal": (0, *VIEWS["left"])}


def view_axes(view: str) -> tuple[np.ndarray, np.ndarray]:
    """(forward, up) of a named view (VIEWS or the slabs' ORTHO_VIEWS)."""
    if view in VIEWS:
        return VIEWS[view]
    if view in ORTHO_VIEWS:
        return ORTHO_VIEWS[view][1:]
    raise ValueError(f"unknown view {view!r}; choose one of {', '.join((*VIEWS, *ORTHO_VIEWS))}")


def slab_clip(view: str, centre: float = 0.5, thickness: float = 0.05):
    """Box clip (fractions per axis) keeping a slab through the study for an orthogonal view."""
    if view not in ORTHO_VIEWS:
        raise ValueError(f"unknown view {view!r}; choose one of {', '.join(ORTHO_VIEWS)}")
    axis = ORTHO_VIEWS[view][0]
    lo, hi = np.zeros(3), np.ones(3)
    half = max(float(thickness), 0.0) / 2
    lo[axis], hi[axis] = np.clip(centre - half, 0, 1), np.clip(centre + half, 0, 1)
    return tuple(lo), tuple(hi)


def orthogonal_camera(lo, hi, view: str, width: int, height: int, margin: float = 1.05) -> CameraModel:
    """An orthographic camera framing the box for a named view (VIEWS, ORTHO_VIEWS)."""
    forward, up = view_axes(view)
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    centre, size = (lo + hi) / 2, hi - lo
    right = np.cross(forward, up)
    extent_w, extent_h = abs(size @ right), abs(size @ up)
    depth = abs(size @ forward)
    aspect = width / height
    scale = margin * max(extent_w, extent_h * aspect) if aspect >= 1 else margin * max(extent_w / aspect, extent_h)
    position = centre - forward * (depth / 2 + 0.1)
    m = np.eye(4)
    m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = right, up, -forward, position
    return CameraModel(m, width, height, "ORTHO", ortho_scale=float(scale), clip_start=0.01,
                       clip_end=float(depth + 0.2))


def fit_camera(grid, view: str) -> CameraModel:
    """The orthographic camera of a named view that frames the grid's voxel centres exactly: one
    pixel per voxel, each pixel's ray through a voxel-centre column (the size comes from the
    grid). The grid's axes must lie along the view's and its voxels be square across it."""
    from .errors import InputError
    forward, up = view_axes(view)
    right = np.cross(forward, up)
    cols = grid.affine[:3, :3]
    spacing = np.linalg.norm(cols, axis=0)
    unit = cols / spacing

    def along(direction) -> int:
        axis = int(np.argmax(np.abs(unit.T @ direction)))
        if abs(float(unit[:, axis] @ direction)) < 1.0 - 1e-6:
            raise InputError(f"--fit needs the grid's axes along the {view} view's; this {grid.modality} grid "
                             "is oblique to it: use --size")
        return axis
    u, v, w = along(right), along(up), along(forward)
    if abs(spacing[u] - spacing[v]) > 1e-6 * spacing[u]:
        raise InputError(f"--fit {grid.modality} gives one pixel per voxel only for square voxels across the "
                         f"view: {spacing[u] * 1e3:.4g} x {spacing[v] * 1e3:.4g} mm in the {view} view; choose "
                         "a view along another axis, or --size")
    width, height = grid.shape[u], grid.shape[v]
    depth = float(spacing[w]) * (grid.shape[w] - 1)
    centre = grid.index_to_world((np.array(grid.shape, float) - 1) / 2)
    m = np.eye(4)
    m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = right, up, -forward, centre - forward * (depth / 2 + 0.1)
    return CameraModel(m, width, height, "ORTHO", sensor_fit="HORIZONTAL", ortho_scale=float(width * spacing[u]),
                       clip_start=0.01, clip_end=depth + 0.2)


@dataclass
class SlicePlan:
    """What one preview frame draws: triangles (world metres), plane spacing and count, and
    where each plane's vertices start (plane p: triangles[plane_starts[p]:plane_starts[p + 1]],
    back to front)."""
    triangles: np.ndarray
    spacing_m: float
    planes: int
    box_lo: np.ndarray
    box_hi: np.ndarray
    plane_starts: np.ndarray | None = None

    def vertices_of(self, first: int, stop: int) -> np.ndarray:
        """The triangles of planes first..stop-1 (drawn in this order, a frame drawn in
        parts blends as the whole frame does)."""
        if self.plane_starts is None:
            return self.triangles if (first, stop) == (0, self.planes) else self.triangles[:0]
        return self.triangles[self.plane_starts[first]:self.plane_starts[min(stop, self.planes)]]


def covered_pixels(lo, hi, view_projection, width: int, height: int) -> float:
    """Pixels the box covers on screen (the bounding rectangle of its projected corners,
    clipped to the image): an upper bound, enough to budget fragments."""
    corners = np.c_[_box_corners(lo, hi), np.ones(8)]
    clip = corners @ np.asarray(view_projection, float).T
    w = clip[:, 3]
    if np.any(w <= 1e-9):          # the camera is inside or beside the box: all of it
        return float(width * height)
    ndc = clip[:, :2] / w[:, None]
    x0, y0 = np.clip(ndc.min(axis=0), -1, 1)
    x1, y1 = np.clip(ndc.max(axis=0), -1, 1)
    return float((x1 - x0) / 2 * width * (y1 - y0) / 2 * height)


def frame_box(grids: list[Grid], clip: Clip | None = None, visible=None):
    """The box the planes fill: the study box, cut to the world box around what the clip
    keeps (core/clipping) and to the box where the transfer functions can show anything
    (`visible`, from core/bricks), where given."""
    lo, hi = study_box(grids)
    for box in (clip.world_box() if clip is not None else None, visible):
        if box is not None:
            lo, hi = np.maximum(lo, box[0]), np.minimum(hi, box[1])
    return lo, hi


def frame_cost(grids: list[Grid], cam_pos, view_dir, view_projection, q, width: int, height: int,
               clip: Clip | None = None, visible=None) -> tuple[float, float]:
    """(pixels the frame's box covers at width x height, planes at quality q): what
    fit_to_time needs to choose a quality before the target is sized."""
    q = quality(q)
    lo, hi = frame_box(grids, clip, visible)
    if not np.all(hi > lo):
        return 0.0, 0.0
    view_dir = np.asarray(view_dir, float) / np.linalg.norm(view_dir)
    depth = (_box_corners(lo, hi) - np.asarray(cam_pos, float)) @ view_dir
    depth_range = float(depth.max() - depth.min())
    spacing = plane_spacing_m(grids, view_dir, q, depth_range)
    return covered_pixels(lo, hi, view_projection, width, height), depth_range / spacing


def plan(grids: list[Grid], cam_pos, view_dir, near_m: float, far_m: float, q="full",
         clip: Clip | None = None, spacing_m: float | None = None,
         pixels: float | None = None, visible=None) -> SlicePlan:
    """The planes for one frame: box (frame_box), spacing from the data and view, polygons.
    near_m and far_m are the clip depths along the view axis (Blender's clip range);
    `pixels` (covered by the box, at the quality's resolution) applies its fragment budget."""
    q = quality(q)
    lo, hi = frame_box(grids, clip, visible)
    cam_pos, view_dir = np.asarray(cam_pos, float), np.asarray(view_dir, float)
    view_dir = view_dir / np.linalg.norm(view_dir)
    if not np.all(hi > lo):
        return SlicePlan(np.zeros((0, 3), np.float32), float(spacing_m or 0.0), 0, lo, hi)
    depth = (_box_corners(lo, hi) - cam_pos) @ view_dir
    if spacing_m is None:
        depth_range = float(depth.max() - depth.min())
        spacing_m = plane_spacing_m(grids, view_dir, q, depth_range)
        if q.max_fragments and pixels:
            budget_planes = max(8, int(q.max_fragments / max(pixels, 1.0)))
            spacing_m = max(spacing_m, depth_range / budget_planes)
    depths = plane_depths(lo, hi, cam_pos, view_dir, spacing_m, near_m, far_m)
    tris, starts = _plane_fans(lo, hi, cam_pos, view_dir, depths)
    return SlicePlan(tris, float(spacing_m), len(depths), lo, hi, starts)
