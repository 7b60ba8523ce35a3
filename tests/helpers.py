"""Helpers the test modules share (one place: no test module imports another): real-series
copies and header edits for the broken-input corpus, and the shading hard cases' study."""
import glob
import os
import shutil

import numpy as np

from conftest import shared_data_path
from petct_fusion.addon.core.grid import Grid, scaled_affine


def ct_files():
    return sorted(glob.glob(os.path.join(shared_data_path("ibsi_sts001_petct_mr", "dicom", "CT", "image"), "*")))


N_SLICES = 8


def copy_series(dst, n=N_SLICES):
    os.makedirs(dst, exist_ok=True)
    out = []
    for f in ct_files()[:n]:
        target = os.path.join(dst, os.path.basename(f))
        shutil.copy(f, target)
        out.append(target)
    return out


def edit(path, **changes):
    import pydicom
    ds = pydicom.dcmread(path)
    for key, value in changes.items():
        if value is None:
            if key in ds:
                delattr(ds, key)
        else:
            setattr(ds, key, value)
    ds.save_as(path)


SIZE = (24, 24)
# RMSE against the reference, as measured here plus a margin (SPEC 7's 0.02 for Cycles is tested
# at 128 px on the phantom and the IBSI study). Measured: EEVEE <= 0.03 in every case; Cycles
# <= 0.021 (the opaque spikes 0.0095 and 0.0025: they were 0.032 and 0.051 while Cycles drew
# each pixel's area and the reference its centre; see render_settings.configure).
BOUND = {"cycles": 0.03, "eevee": 0.03, "preview": 0.03}


def study_grids(extremes=False, non_finite=False):
    n = 16
    i, j, k = np.meshgrid(*[np.arange(n)] * 3, indexing="ij")
    hu = (-1000 + 2000 * i / (n - 1)).astype(np.float32)  # a ramp from air to bone along x
    hu[(i - 8) ** 2 + (j - 8) ** 2 + (k - 8) ** 2 < 16] = 300.0
    if extremes:
        hu[2:4, :, :] = -32768.0
        hu[12:14, :, :] = 32767.0
    if non_finite:
        hu[5, 5, 5], hu[6, 6, 6], hu[7, 7, 7] = np.nan, np.inf, -np.inf
    ct = Grid(hu, scaled_affine((4, 4, 4), (-30, -30, -30)), "ct", "HU", -1000.0, -975.0)
    m = 8
    a, b, c = np.meshgrid(*[np.arange(m)] * 3, indexing="ij")
    suv = (10 * np.exp(-((a - 3.5) ** 2 + (b - 3.5) ** 2 + (c - 3.5) ** 2) / 6)).astype(np.float32)
    # PET 8 mm voxels, shifted +40 mm in x: a third of it lies outside the CT.
    pet = Grid(suv, scaled_affine((8, 8, 8), (40 - 28, -28, -28)), "pet", "SUVbw", 0.0, 0.05)
    return ct, pet


CASES = {
    "left_width_0": lambda p: setattr(p.ct, "left_width", 0.0),
    "right_width_0": lambda p: setattr(p.ct, "right_width", 0.0),
    "both_widths_0": lambda p: (setattr(p.ct, "left_width", 0.0), setattr(p.ct, "right_width", 0.0)),
    "a_max_below_a_min": lambda p: (setattr(p.ct, "alpha_min", 0.08), setattr(p.ct, "alpha_max", 0.01)),
    "a_max_1": lambda p: setattr(p.ct, "alpha_max", 1.0),
    "ratio_0": lambda p: setattr(p, "fusion_ratio", 0.0),
    "ratio_1": lambda p: setattr(p, "fusion_ratio", 1.0),
    "unit_distance_0.01mm": lambda p: setattr(p, "unit_distance_mm", 0.01),
    "unit_distance_100mm": lambda p: setattr(p, "unit_distance_mm", 100.0),
    "non_finite_voxels": None,
    "int16_extremes": None,
    "pet_partly_outside_ct": lambda p: None,
}


def thin_spike_case(n=32, size=96):
    """A CT ball whose spike is thinner than the value step between planes (pre-integration's case)."""
    from petct_fusion.addon.core.grid import Grid, scaled_affine
    from petct_fusion.addon.core.presets import default_params
    i, j, k = np.meshgrid(*[np.arange(n)] * 3, indexing="ij")
    r = np.sqrt((i - 15.5) ** 2 + (j - 15.5) ** 2 + (k - 15.5) ** 2)
    hu = (-1000 + 100 * (16 - r)).astype(np.float32)
    ct = Grid(hu, scaled_affine((2, 2, 2), (-31, -31, -31)), "ct", "HU", -1000.0, -2000.0)
    p = default_params()
    p.ratio = 0.0
    p.styles["ct"].spike.centre, p.styles["ct"].spike.left_width, p.styles["ct"].spike.right_width, p.styles["ct"].spike.alpha_max = 0.0, 3.0, 3.0, 0.5
    p.styles["ct"].window_lo, p.styles["ct"].window_hi = -1000, 600
    from conftest import front_ortho_camera
    return ct, p, front_ortho_camera(size, size, 0.08, 0.3)


class ColumnView:
    """slicing.fit_camera's view of a grid (one pixel per voxel column) and the arrangement of
    a per-column statistic as the image shows it."""

    def __init__(self, grid: Grid, view: str):
        from petct_fusion.addon.core import slicing
        self.camera = slicing.fit_camera(grid, view)
        forward, up = slicing.view_axes(view)
        right = np.cross(forward, up)
        unit = grid.affine[:3, :3] / np.linalg.norm(grid.affine[:3, :3], axis=0)
        along = lambda d: int(np.argmax(np.abs(unit.T @ d)))      # noqa: E731
        self.u, self.v, self.axis = along(right), along(up), along(forward)
        self.u_flip = float(unit[:, self.u] @ right) < 0           # image columns run against u
        self.v_up = float(unit[:, self.v] @ up) > 0                # image rows (top first) run against v

    def image_of(self, values: np.ndarray, reduce) -> np.ndarray:
        stat = reduce(np.moveaxis(values, (self.u, self.v, self.axis), (0, 1, 2)), axis=2).T   # [v, u]
        stat = stat[::-1] if self.v_up else stat
        return stat[:, ::-1] if self.u_flip else stat
