"""Empty-space skipping for the preview: the value range of each brick of voxels.

A fragment whose brick cannot reach the transfer function's nonzero range (for every
modality) is discarded before any filtered 3D texture fetch, the fragment's dominant cost
on a software rasteriser and a large one on real GPUs. The ranges are per brick of
BRICK_VOXELS^3 voxels, widened by the neighbouring bricks, so that every voxel a trilinear
sample near the brick can read is inside the range (conservative: never a wrong discard).
"""
from __future__ import annotations

import numpy as np

BRICK_VOXELS = 8


def brick_ranges(values: np.ndarray, brick: int = BRICK_VOXELS) -> np.ndarray:
    """(bx, by, bz, 2) float32: min and max of each brick and its 26 neighbours."""
    v = np.asarray(values, np.float32)
    lo, hi = v, v
    # One axis at a time, each pass over data `brick` times smaller than the one before (a
    # reduction over three strided axes at once, with an edge-padded copy first, took 1.4-2.4 s
    # of a 512x512x300 CT's texture upload).
    for axis in range(3):
        lo = _block_reduce(lo, axis, brick, np.minimum)
        hi = _block_reduce(hi, axis, brick, np.maximum)
    return np.stack([_dilate(lo, np.minimum), _dilate(hi, np.maximum)], axis=-1).astype(np.float32)


def _block_reduce(a: np.ndarray, axis: int, brick: int, op) -> np.ndarray:
    """op over blocks of `brick` along one axis; the last block holds what is left (the
    values an edge-padded block would hold)."""
    a = np.moveaxis(a, axis, 0)
    full = a.shape[0] // brick * brick
    parts = []
    if full:
        parts.append(op.reduce(a[:full].reshape(full // brick, brick, *a.shape[1:]), axis=1))
    if full < a.shape[0]:
        parts.append(op.reduce(a[full:], axis=0, keepdims=True))
    return np.moveaxis(np.concatenate(parts, axis=0) if len(parts) > 1 else parts[0], 0, axis)


def _dilate(a: np.ndarray, op) -> np.ndarray:
    """op over each cell's 3x3x3 neighbourhood (edges: the cells that exist)."""
    out = a.copy()
    for axis in range(3):
        src = out.copy()
        n = src.shape[axis]
        if n < 2:
            continue
        lower = [slice(None)] * 3
        upper = [slice(None)] * 3
        lower[axis], upper[axis] = slice(0, n - 1), slice(1, n)
        out[tuple(upper)] = op(out[tuple(upper)], src[tuple(lower)])
        out[tuple(lower)] = op(out[tuple(lower)], src[tuple(upper)])
    return out


def may_show(ranges: np.ndarray, centre: float, left: float, right: float, alpha_min: float,
             alpha_max: float, empty_below: float) -> np.ndarray:
    """Where a spike TF (SPEC 2) can be nonzero for a value in each brick's range: the
    test the shader makes per fragment, here for tests and statistics."""
    lo, hi = ranges[..., 0], ranges[..., 1]
    visible = hi >= empty_below
    if alpha_min > 0:
        return visible
    if alpha_max <= 0:
        return np.zeros(lo.shape, bool)
    return visible & (hi >= centre - max(left, 0.0)) & (lo <= centre + max(right, 0.0))


def visible_box(grid, ranges: np.ndarray, style, brick: int = BRICK_VOXELS):
    """World box (metres, axis-aligned) around the bricks where the modality's spike can
    show, or None when it can show nowhere. An LH-classified style (regions) shows where
    its FL/FH say, so its whole grid counts."""
    if style.regions:
        show = np.ones(ranges.shape[:3], bool)
    else:
        s = style.spike
        show = may_show(ranges, s.centre, s.left_width, s.right_width, s.alpha_min, s.alpha_max,
                        grid.empty_below)
    if not show.any():
        return None
    idx = np.argwhere(show)
    lo_vox = np.maximum(idx.min(axis=0) * brick - 1, 0)
    hi_vox = np.minimum((idx.max(axis=0) + 1) * brick, np.array(grid.shape) - 1)
    corners = np.array([[x, y, z] for x in (lo_vox[0], hi_vox[0]) for y in (lo_vox[1], hi_vox[1])
                        for z in (lo_vox[2], hi_vox[2])], float)
    world = grid.index_to_world(corners)
    return world.min(axis=0), world.max(axis=0)
