"""A modality's voxel grid: values plus the index-to-world affine of SPEC.md section 1.

World space is DICOM patient space (LPS) in metres. The affine maps a voxel *centre*
index (i, j, k) to world, so the same matrix serves DICOM, the VDB transform, the
reference ray marcher and the GPU preview without half-voxel shifts.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .modality import BY_KEY

# By modality key, from the modality records (core/modality.py).
DEFAULT_EMPTY_BELOW = {key: m.empty_below for key, m in BY_KEY.items()}
DEFAULT_BACKGROUND = {key: m.background for key, m in BY_KEY.items()}


@dataclass
class Grid:
    """Voxel values indexed [i, j, k] and the 4x4 affine index -> world (metres)."""
    values: np.ndarray
    affine: np.ndarray
    modality: str                  # its key: "ct", "pet", "mr", "seg" (core/modality.py)
    units: str                     # "HU", "SUVbw", "BQML"
    background: float = 0.0        # value of inactive voxels and of everything outside
    empty_below: float = -np.inf   # values below are empty space (opacity 0)
    metadata: dict = field(default_factory=dict)

    def __post_init__(self):
        if self.modality != self.modality.lower():   # a DICOM code ("PT") where a key ("pet") belongs
            raise ValueError(f"grid modality {self.modality!r} is not a modality key (core/modality.py)")
        self.values = np.asarray(self.values, dtype=np.float32)
        self.affine = np.asarray(self.affine, dtype=np.float64)
        if self.values.ndim != 3:
            raise ValueError(f"{self.modality} grid must be 3D, got shape {self.values.shape}")
        if self.affine.shape != (4, 4):
            raise ValueError("affine must be 4x4")
        if abs(np.linalg.det(self.affine[:3, :3])) < 1e-18:
            raise ValueError(f"{self.modality} grid affine is singular")

    @property
    def shape(self) -> tuple[int, int, int]:
        return tuple(int(n) for n in self.values.shape)

    @property
    def spacing_mm(self) -> np.ndarray:
        """Length of each index axis in world, in millimetres."""
        return np.linalg.norm(self.affine[:3, :3], axis=0) * 1e3

    def world_to_index(self, points_m: np.ndarray) -> np.ndarray:
        inv = np.linalg.inv(self.affine)
        return points_m @ inv[:3, :3].T + inv[:3, 3]

    def index_to_world(self, ijk: np.ndarray) -> np.ndarray:
        return np.asarray(ijk, float) @ self.affine[:3, :3].T + self.affine[:3, 3]

    def corners_world(self, pad_voxels: float = 0.0) -> np.ndarray:
        """The 8 corners of the voxel-centre box, grown by pad_voxels on each side."""
        lo = -pad_voxels
        hi = np.array(self.shape) - 1 + pad_voxels
        c = np.array([[x, y, z] for x in (lo, hi[0]) for y in (lo, hi[1]) for z in (lo, hi[2])])
        return self.index_to_world(c)

    def sanitized(self) -> np.ndarray:
        """Values with NaN/inf replaced by the background: they count as outside (SPEC 2)."""
        v = self.values
        if not v.size or (np.isfinite(v.min()) and np.isfinite(v.max())):
            return v   # two reductions, no boolean volume: the common case costs no memory
        bad = ~np.isfinite(v)
        if bad.any():
            v = v.copy()
            v[bad] = self.background
        return v


def affine_from_axes(origin_mm, row_dir, col_dir, slice_step_mm, spacing_rc_mm) -> np.ndarray:
    """Affine (metres) from DICOM-style geometry.

    origin_mm: ImagePositionPatient of the first slice (centre of voxel 0,0,0).
    row_dir / col_dir: the two ImageOrientationPatient cosines (along a row = i, down a column = j).
    slice_step_mm: world vector from one slice to the next (k).
    spacing_rc_mm: PixelSpacing (row spacing, column spacing) as DICOM orders it.
    """
    a = np.eye(4)
    a[:3, 0] = np.asarray(row_dir, float) * spacing_rc_mm[1] * 1e-3
    a[:3, 1] = np.asarray(col_dir, float) * spacing_rc_mm[0] * 1e-3
    a[:3, 2] = np.asarray(slice_step_mm, float) * 1e-3
    a[:3, 3] = np.asarray(origin_mm, float) * 1e-3
    return a


def scaled_affine(spacing_mm, origin_mm=(0.0, 0.0, 0.0)) -> np.ndarray:
    """Axis-aligned affine (metres) for a grid with the given spacing and first-voxel centre."""
    a = np.diag([*(np.asarray(spacing_mm, float) * 1e-3), 1.0])
    a[:3, 3] = np.asarray(origin_mm, float) * 1e-3
    return a


def slab_single_slices(grid: Grid) -> tuple[Grid, bool]:
    """A grid one voxel thick along an axis has no extent there (the extent is the box of
    voxel centres, SPEC 1 as the renderers implement it): make it a slab one voxel thick,
    two copies of the slice half a voxel either side of it. Returns (grid, changed)."""
    changed = False
    for axis in range(3):
        if grid.values.shape[axis] != 1:
            continue
        values = np.concatenate([grid.values, grid.values], axis=axis)
        affine = grid.affine.copy()
        affine[:3, 3] -= 0.5 * affine[:3, axis]
        grid = Grid(values, affine, grid.modality, grid.units, grid.background, grid.empty_below,
                    dict(grid.metadata))
        changed = True
    return grid, changed


# ---------------------------------------------------------------- reduction for GPU textures

MAX_3D_TEXELS = 2048                 # the 3D texture size OpenGL 4.5 guarantees on every axis
TEXTURE_BUDGET_BYTES = 1 << 30       # per modality texture (a quarter of a 4 GB GPU)


def texture_factors(shape, bytes_per_voxel: int, max_texels: int | None = None,
                    budget_bytes: int | None = None) -> tuple[int, int, int]:
    """Integer block sizes per axis that bring a volume within the texture size limit and the
    memory budget (default MAX_3D_TEXELS, TEXTURE_BUDGET_BYTES): (1, 1, 1) when it fits.
    Axes with the most texels are reduced first, so the reduced voxels stay as near cubic
    as the lattice allows."""
    max_texels = max_texels or MAX_3D_TEXELS
    budget_bytes = budget_bytes or TEXTURE_BUDGET_BYTES
    factors = [max(1, -(-int(n) // max_texels)) for n in shape]

    def reduced():
        return [-(-int(n) // f) for n, f in zip(shape, factors)]
    while int(np.prod(reduced())) * bytes_per_voxel > budget_bytes:
        sizes = reduced()
        axis = int(np.argmax(sizes))
        if sizes[axis] <= 1:
            break
        factors[axis] += 1
    return tuple(factors)


def block_mean(grid: Grid, factors) -> Grid:
    """The grid on a coarser lattice: each voxel the mean of a block of factors[a] voxels per
    axis (the last block of an axis padded by its edge voxel), centred where the block's
    voxel centres are. NaN and inf count as the background (SPEC 2), as everywhere."""
    f = tuple(int(x) for x in factors)
    if f == (1, 1, 1):
        return grid
    v = grid.sanitized()
    pad = [(0, (-n) % k) for n, k in zip(v.shape, f)]
    if any(p[1] for p in pad):
        v = np.pad(v, pad, mode="edge")
    shape = tuple(n // k for n, k in zip(v.shape, f))
    means = v.reshape(shape[0], f[0], shape[1], f[1], shape[2], f[2]).mean(axis=(1, 3, 5), dtype=np.float64)
    scale = np.eye(4)
    scale[:3, :3] = np.diag(f)
    scale[:3, 3] = (np.array(f) - 1) / 2.0    # reduced index 0 sits at the first block's centre
    meta = {**grid.metadata, "reduced_by": list(f), "full_shape": list(grid.shape)}
    return Grid(means.astype(np.float32), grid.affine @ scale, grid.modality, grid.units, grid.background,
                grid.empty_below, meta)


def empty_volume(shape, dtype=np.float32) -> np.ndarray:
    """np.empty for a volume that is written once, slice by slice, without numpy's
    MADV_HUGEPAGE advice: where the kernel compacts memory for huge pages on the first touch
    (transparent_hugepage defrag "madvise", common on Linux), filling a fresh 315 MB volume
    took 3-4x as long here as with plain pages (most of the gap to SimpleITK's reader, whose
    buffers get no such advice)."""
    multiarray = getattr(getattr(np, "_core", None), "multiarray", None) or getattr(np.core, "multiarray", None)
    advise = getattr(multiarray, "_set_madvise_hugepage", None)
    if advise is None:
        return np.empty(shape, dtype)
    before = advise(False)
    try:
        return np.empty(shape, dtype)
    finally:
        advise(before)


def transpose_into(dest: np.ndarray, source: np.ndarray):
    """dest[a, b, c] = source[c, b, a], one plane of the middle axis at a time. Reversing the
    axes makes the fastest axis of one the slowest of the other, so one copy of the whole
    fetches a cache line per value; a plane's 2D transposition keeps its source lines in
    cache. 512x512x300 texture staging: 2.7 s as one copy, 0.50 s in 32x32 tiles, 0.30 s by
    planes; a block of 32 CT slices into the volume, 0.46 s and 0.34 s per 288 slices."""
    for b in range(dest.shape[1]):
        dest[:, b, :] = source[:, b, :].T
