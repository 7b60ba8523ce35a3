"""The cutaway (box clip and clip plane): one definition for every renderer.

A clip is defined in the study's own frame (object space: the VDB's millimetres, before
the object transform), so that it follows the patient when the study is moved or turned:
- the **box** keeps the part of the study's box (the box of every grid's voxel centres)
  between `clip_min` and `clip_max`, fractions of each object axis (ends may be given in
  either order);
- the **plane** (when on) keeps the side behind its normal: points p with n . p <= d,
  where n is the unit normal in object space and d = n . centre + offset * half, `half`
  being half the box's extent along n (offset -1 .. 1 sweeps the plane across the box).

Inside is kept, edges included. The cut lies where the definition says, at any position:
a voxel cut by the plane is cut at the plane, not at a voxel boundary. The reference ray
marcher clips each ray's interval analytically; the preview and the node material test
each sample (the same inequalities), so they agree to within the sampling step.
A clip that keeps nothing gives an empty (background) image, not an error.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

NO_CLIP_MIN, NO_CLIP_MAX = (0.0, 0.0, 0.0), (1.0, 1.0, 1.0)


@dataclass(frozen=True)
class Clip:
    object_to_world: np.ndarray       # 4x4: world = M @ object
    box_lo: np.ndarray                # kept box, object space
    box_hi: np.ndarray
    plane: np.ndarray | None = None   # (nx, ny, nz, d) in object space, n unit; None: no plane

    @property
    def world_to_object(self) -> np.ndarray:
        return np.linalg.inv(self.object_to_world)

    def keep_object(self, points) -> np.ndarray:
        """Which object-space points (..., 3) the clip keeps."""
        p = np.asarray(points, float)
        keep = np.all((p >= self.box_lo) & (p <= self.box_hi), axis=-1)
        if self.plane is not None:
            keep &= p @ self.plane[:3] <= self.plane[3]
        return keep

    def keep_world(self, points) -> np.ndarray:
        p = np.asarray(points, float)
        m = self.world_to_object
        return self.keep_object(p @ m[:3, :3].T + m[:3, 3])

    def world_box(self) -> tuple[np.ndarray, np.ndarray]:
        """The world axis-aligned box around the kept box (what slicing must cover)."""
        lo, hi = self.box_lo, self.box_hi
        corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
        world = corners @ self.object_to_world[:3, :3].T + self.object_to_world[:3, 3]
        return world.min(axis=0), world.max(axis=0)

    def ray_interval(self, origins, dirs) -> tuple[np.ndarray, np.ndarray]:
        """Per world ray o + t d, the interval [t0, t1] of t it keeps (t0 > t1: none).
        The map to object space is affine, so t is the same parameter there."""
        m = self.world_to_object
        o = np.asarray(origins, float) @ m[:3, :3].T + m[:3, 3]
        d = np.asarray(dirs, float) @ m[:3, :3].T
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = 1.0 / d
            a = (self.box_lo - o) * inv
            b = (self.box_hi - o) * inv
        lo_t, hi_t = np.minimum(a, b), np.maximum(a, b)
        # A ray parallel to a slab: inside it for every t, or for none.
        parallel = d == 0
        inside = (o >= self.box_lo) & (o <= self.box_hi)
        lo_t = np.where(parallel, np.where(inside, -np.inf, np.inf), lo_t)
        hi_t = np.where(parallel, np.where(inside, np.inf, -np.inf), hi_t)
        t0, t1 = lo_t.max(axis=1), hi_t.min(axis=1)
        if self.plane is not None:
            n, dist = self.plane[:3], self.plane[3]
            along = d @ n
            start = o @ n - dist            # > 0: the origin is on the cut side
            with np.errstate(divide="ignore", invalid="ignore"):
                t_hit = -start / along
            t0 = np.where(along < 0, np.maximum(t0, t_hit), t0)
            t1 = np.where(along > 0, np.minimum(t1, t_hit), t1)
            cut = (along == 0) & (start > 0)
            t0 = np.where(cut, np.inf, t0)
        return t0, t1


def object_box(index_maps) -> tuple[np.ndarray, np.ndarray] | None:
    """The box of the grids' voxel centres in object space, from each grid's object ->
    index map ({"rows", "offset", "size"}: index = rows @ p + offset): the box the clip
    fractions refer to, in every renderer."""
    import itertools
    corners = []
    for m in index_maps.values():
        rows = np.array([list(r) for r in m["rows"]], float)
        offset, size = np.array(list(m["offset"]), float), np.array(list(m["size"]), float)
        to_object = np.linalg.inv(rows)
        for idx in itertools.product(*[(0.0, n - 1.0) for n in size]):
            corners.append(to_object @ (np.array(idx) - offset))
    if not corners:
        return None
    corners = np.array(corners)
    return corners.min(axis=0), corners.max(axis=0)


def clip_box(lo, hi, clip_min=NO_CLIP_MIN, clip_max=NO_CLIP_MAX) -> tuple[np.ndarray, np.ndarray]:
    """The part of the box [lo, hi] kept by a box clip given as fractions of each axis
    (clamped to 0..1; the ends in either order)."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    cmin = np.clip(np.asarray(clip_min, float), 0.0, 1.0)
    cmax = np.clip(np.asarray(clip_max, float), 0.0, 1.0)
    size = hi - lo
    return lo + size * np.minimum(cmin, cmax), lo + size * np.maximum(cmin, cmax)


def study_clip(study_lo, study_hi, object_to_world, clip_min=NO_CLIP_MIN, clip_max=NO_CLIP_MAX,
               use_plane: bool = False, normal=(0.0, 0.0, 1.0), offset: float = 0.0) -> Clip | None:
    """The Clip of a study's settings (the panel's properties), given its box in object
    space; None when nothing is clipped (every renderer then skips the tests)."""
    lo, hi = np.asarray(study_lo, float), np.asarray(study_hi, float)
    box_lo, box_hi = clip_box(lo, hi, clip_min, clip_max)
    size = hi - lo
    plane = None
    n = np.asarray(normal, float)
    if use_plane and np.linalg.norm(n) > 0:
        n = n / np.linalg.norm(n)
        centre = (lo + hi) / 2
        half = 0.5 * float(np.abs(size) @ np.abs(n))
        plane = np.array([*n, float(n @ centre) + float(offset) * half])
    if np.allclose(box_lo, lo) and np.allclose(box_hi, hi) and plane is None:
        return None
    return Clip(np.asarray(object_to_world, float), box_lo, box_hi, plane)
