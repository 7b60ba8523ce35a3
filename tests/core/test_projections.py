"""The projections of the numeric contract (docs/spec.md, section 6a) in the reference: MIP on
views along a grid axis equals numpy's max of real PET and of the phantom, with a clip;
MinIP and the mean on analytic volumes; fusion by the shares; share 0 is not sampled."""
import os

import numpy as np
import pytest

from conftest import shared_data_path
from petct_fusion.addon.core import reference
from petct_fusion.addon.core.camera import CameraModel
from petct_fusion.addon.core.clipping import Clip
from petct_fusion.addon.core.grid import Grid, scaled_affine
from petct_fusion.addon.core.transfer import FusionParams, ModalityStyle, SpikeTF

EXACT = 2e-7    # float32 values through a float64 LUT


class ColumnView:
    """An orthographic camera along index axis `axis` (toward +index) with one pixel per
    voxel column of the two other axes (their spacings equal: square pixels), and the
    arrangement of a per-column statistic as the image shows it."""

    def __init__(self, grid: Grid, axis: int):
        self.axis = axis
        self.u, self.v = [a for a in range(3) if a != axis]
        cols = grid.affine[:3, :3]
        s = float(np.linalg.norm(cols[:, self.u]))
        assert abs(np.linalg.norm(cols[:, self.v]) - s) < 1e-9 * s, "square pixels need equal spacings"
        x = cols[:, self.u] / s
        ray = cols[:, axis] / np.linalg.norm(cols[:, axis])
        z = -ray
        y = np.cross(z, x)
        self.v_up = float(np.dot(y, cols[:, self.v])) > 0      # image rows run against v
        depth = float(np.linalg.norm(cols[:, axis])) * grid.shape[axis]
        pose = np.eye(4)
        pose[:3, 0], pose[:3, 1], pose[:3, 2] = x, y, z
        pose[:3, 3] = grid.index_to_world((np.array(grid.shape, float) - 1) / 2) - ray * (depth + 0.1)
        nu, nv = grid.shape[self.u], grid.shape[self.v]
        self.camera = CameraModel(pose, nu, nv, "ORTHO", sensor_fit="HORIZONTAL", ortho_scale=nu * s,
                                  clip_start=1e-3, clip_end=2 * depth + 1.0)

    def image_of(self, values: np.ndarray, reduce) -> np.ndarray:
        stat = reduce(np.moveaxis(values, (self.u, self.v, self.axis), (0, 1, 2)), axis=2).T   # [v, u]
        return stat[::-1] if self.v_up else stat


def pet_only(lo: float, hi: float, projection: str) -> FusionParams:
    style = ModalityStyle(SpikeTF(1.0, 1.0, 1.0), "grayscale", lo, hi)
    return FusionParams({"pet": style}, ratio=1.0, projection=projection)


def grey(values, lo, hi):
    return (np.asarray(values, float) - lo) / (hi - lo)


def test_mip_along_the_long_axis_of_real_pet_is_numpys_max():
    from petct_fusion.addon.core import loaders
    folder = shared_data_path("ibsi_sts001_petct_mr", "dicom", "PET", "image")
    if not os.path.isdir(folder):
        pytest.skip("the IBSI study is not in ../shared/data")
    pet, _ = loaders.load_volume(folder, "pet")
    view = ColumnView(pet, axis=2)            # along the long axis: 4.69 mm square pixels in plane
    hi = float(pet.values.max())
    image = reference.render({"pet": pet}, pet_only(0.0, hi, "mip"), view.camera)
    np.testing.assert_allclose(image[..., 0], grey(view.image_of(pet.values, np.max), 0.0, hi), rtol=0, atol=EXACT)
    assert image[..., 0].max() == pytest.approx(1.0)      # the hottest voxel itself, not a sample beside it


def test_mip_and_minip_of_the_phantom_from_the_front_with_a_clip(small_phantom):
    pet = small_phantom.pet
    values = pet.values
    lo, hi = float(values.min()), float(values.max())
    view = ColumnView(pet, axis=1)            # anterior view: rays from the front (-Y) to the back
    mip = reference.render({"pet": pet}, pet_only(lo, hi, "mip"), view.camera)
    np.testing.assert_allclose(mip[..., 0], grey(view.image_of(values, np.max), lo, hi), rtol=0, atol=EXACT)
    minip = reference.render({"pet": pet}, pet_only(lo, hi, "minip"), view.camera)
    np.testing.assert_allclose(minip[..., 0], grey(view.image_of(values, np.min), lo, hi), rtol=0, atol=EXACT)
    # The clip keeps the front half, up to and including the middle voxel plane.
    mid = (pet.shape[1] - 1) // 2
    y_mid = float(pet.index_to_world([0, mid, 0])[1])
    clip = Clip(np.eye(4), np.array([-10.0, -10.0, -10.0]), np.array([10.0, y_mid, 10.0]))
    clipped = reference.render({"pet": pet}, pet_only(lo, hi, "mip"), view.camera, clip=clip)
    np.testing.assert_allclose(clipped[..., 0], grey(view.image_of(values[:, :mid + 1], np.max), lo, hi),
                               rtol=0, atol=EXACT)


def _ramp(n=9, spacing_mm=2.0):
    """Values 10 + 3 j along j (the anterior view's ray axis), the same in every column."""
    j = np.arange(n, dtype=np.float32)
    values = np.broadcast_to(10.0 + 3.0 * j[None, :, None], (n, n, n)).copy()
    origin = -(n - 1) / 2 * spacing_mm
    return Grid(values, scaled_affine((spacing_mm,) * 3, (origin,) * 3), "pet", "SUVbw", 0.0, 0.05)


def test_minip_and_mean_of_a_ramp_are_its_first_value_and_its_midpoint():
    grid = _ramp()
    view = ColumnView(grid, axis=1)
    lo, hi = 0.0, 100.0
    minip = reference.render({"pet": grid}, pet_only(lo, hi, "minip"), view.camera)
    mean = reference.render({"pet": grid}, pet_only(lo, hi, "mean"), view.camera)
    np.testing.assert_allclose(minip[..., 0], 0.10, rtol=0, atol=1e-12)
    # Samples equally spaced from the first voxel centre to the last, ends included: the mean
    # of a linear ramp over them is its midpoint, 10 + 3 * 4 = 22.
    np.testing.assert_allclose(mean[..., 0], 0.22, rtol=0, atol=1e-12)


def test_a_fused_mip_is_the_share_weighted_sum_and_share_zero_is_not_sampled():
    pet = _ramp()
    ct = Grid(np.full(pet.shape, 500.0, np.float32), pet.affine, "ct", "HU", -1000.0, -975.0)
    view = ColumnView(pet, axis=1)
    styles = {"ct": ModalityStyle(SpikeTF(0.0, 1.0, 1.0), "grayscale", 0.0, 1000.0),
              "pet": ModalityStyle(SpikeTF(1.0, 1.0, 1.0), "hot", 0.0, 40.0)}
    fused = reference.render({"ct": ct, "pet": pet}, FusionParams(styles, ratio=0.7, projection="mip"), view.camera,
                             background=(0.0, 0.0, 1.0))
    from petct_fusion.addon.core.transfer import lut_colour
    expect = 0.3 * lut_colour(500.0, "grayscale", 0.0, 1000.0) + 0.7 * lut_colour(34.0, "hot", 0.0, 40.0)
    np.testing.assert_allclose(fused.reshape(-1, 3), np.broadcast_to(expect, (fused[..., 0].size, 3)), atol=1e-12)
    # With the CT's share 0 its grid is not sampled, whatever lies in it.
    ct.values[:] = np.float32(1e6)
    pet_alone = reference.render({"ct": ct, "pet": pet}, FusionParams(styles, ratio=1.0, projection="mip"),
                                 view.camera)
    np.testing.assert_allclose(pet_alone.reshape(-1, 3)[0], lut_colour(34.0, "hot", 0.0, 40.0), atol=1e-12)


def test_a_ray_that_misses_every_grid_shows_the_background():
    grid = _ramp()
    view = ColumnView(grid, axis=1)
    view.camera.ortho_scale *= 3                      # the grid fills the middle third
    image = reference.render({"pet": grid}, pet_only(0.0, 100.0, "mip"), view.camera, background=(0.2, 0.4, 0.6))
    np.testing.assert_allclose(image[0, 0], (0.2, 0.4, 0.6))
    assert image[image.shape[0] // 2, image.shape[1] // 2, 0] == pytest.approx(0.34)


def test_an_unknown_projection_is_refused():
    grid = _ramp()
    with pytest.raises(ValueError, match="unknown projection"):
        reference.render({"pet": grid}, pet_only(0.0, 1.0, "maximum"), ColumnView(grid, axis=1).camera)
