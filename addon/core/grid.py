"""A modality's voxel grid: values plus the index-to-world affine of SPEC.md section 1.

World space is DICOM patient space (LPS) in metres. The affine maps a voxel *centre*
index (i, j, k) to world, so the same matrix serves DICOM, the VDB transform, the
reference ray marcher and the GPU preview without half-voxel shifts.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .modality import BY_CODE

# By DICOM modality code, from the modality records (core/modality.py).
DEFAULT_EMPTY_BELOW = {code: m.empty_below for code, m in BY_CODE.items()}
DEFAULT_BACKGROUND = {code: m.background for code, m in BY_CODE.items()}


@dataclass
class Grid:
    """Voxel values indexed [i, j, k] and the 4x4 affine index -> world (metres)."""
    values: np.ndarray
    affine: np.ndarray
    modality: str                  # "CT" or "PT" (DICOM Modality)
    units: str                     # "HU", "SUVbw", "BQML"
    background: float = 0.0        # value of inactive voxels and of everything outside
    empty_below: float = -np.inf   # values below are empty space (opacity 0)
    metadata: dict = field(default_factory=dict)

    def __post_init__(self):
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
