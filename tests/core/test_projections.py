"""The projections of the numeric contract (docs/spec.md, section 6a) in the reference: MIP on
views along a grid axis equals numpy's max of real PET and of the phantom, with a clip;
MinIP and the mean on analytic volumes; fusion by the shares; share 0 is not sampled."""
import os

import numpy as np
import pytest

from conftest import shared_data_path
from helpers import ColumnView
from petct_fusion.addon.core import reference, slicing
from petct_fusion.addon.core.clipping import Clip
from petct_fusion.addon.core.grid import Grid, scaled_affine
from petct_fusion.addon.core.transfer import FusionParams, ModalityStyle, SpikeTF

EXACT = 2e-7    # float32 values through a float64 LUT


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
    view = ColumnView(pet, "superior")         # along the long axis: 4.69 mm square pixels in plane
    hi = float(pet.values.max())
    image = reference.render({"pet": pet}, pet_only(0.0, hi, "mip"), view.camera)
    np.testing.assert_allclose(image[..., 0], grey(view.image_of(pet.values, np.max), 0.0, hi), rtol=0, atol=EXACT)
    assert image[..., 0].max() == pytest.approx(1.0)      # the hottest voxel itself, not a sample beside it


def test_mip_and_minip_of_the_phantom_from_the_front_with_a_clip(small_phantom):
    pet = small_phantom.pet
    values = pet.values
    lo, hi = float(values.min()), float(values.max())
    view = ColumnView(pet, "anterior")        # rays from the front (-Y) to the back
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
    view = ColumnView(grid, "anterior")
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
    view = ColumnView(pet, "anterior")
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
    view = ColumnView(grid, "anterior")
    view.camera.ortho_scale *= 3                      # the grid fills the middle third
    image = reference.render({"pet": grid}, pet_only(0.0, 100.0, "mip"), view.camera, background=(0.2, 0.4, 0.6))
    np.testing.assert_allclose(image[0, 0], (0.2, 0.4, 0.6))
    assert image[image.shape[0] // 2, image.shape[1] // 2, 0] == pytest.approx(0.34)


def test_an_unknown_projection_is_refused():
    grid = _ramp()
    with pytest.raises(ValueError, match="unknown projection"):
        reference.render({"pet": grid}, pet_only(0.0, 1.0, "maximum"), ColumnView(grid, "anterior").camera)


def test_fit_refuses_voxels_that_are_not_square_across_the_view():
    from petct_fusion.addon.core import loaders
    from petct_fusion.addon.core.errors import InputError
    folder = shared_data_path("ibsi_sts001_petct_mr", "dicom", "PET", "image")
    if not os.path.isdir(folder):
        pytest.skip("the IBSI study is not in ../shared/data")
    pet, _ = loaders.load_volume(folder, "pet")
    with pytest.raises(InputError, match="4.688 x 3.27 mm in the anterior view"):
        slicing.fit_camera(pet, "anterior")


# Where a marker near one face of the patient lands in each named view (row 0 on top):
# radiological, the patient's right on the image's left in the anterior view, superior up.
MARKERS = {"left": (0, +1), "anterior": (1, -1), "superior": (2, +1)}   # world axis, side
LANDS = {
    "anterior": {"left": "right", "superior": "top"},
    "posterior": {"left": "left", "superior": "top"},
    "left": {"anterior": "left", "superior": "top"},
    "right": {"anterior": "right", "superior": "top"},
    "superior": {"left": "left", "anterior": "top"},
    "inferior": {"left": "right", "anterior": "top"},
}


@pytest.mark.parametrize("view", sorted(LANDS))
def test_every_named_view_puts_the_patient_where_a_reader_expects(view):
    n, spacing_mm = 16, 2.0
    lo_mm = -(n - 1) / 2 * spacing_mm
    for marker, where in LANDS[view].items():
        axis, side = MARKERS[marker]
        values = np.zeros((n, n, n), np.float32)
        index = [slice(6, 10)] * 3
        index[axis] = slice(n - 3, n) if side > 0 else slice(0, 3)
        values[tuple(index)] = 10.0
        grid = Grid(values, scaled_affine((spacing_mm,) * 3, (lo_mm,) * 3), "pet", "SUVbw", 0.0, 0.05)
        cam = slicing.orthogonal_camera(*[np.array(c) for c in (grid.corners_world().min(0), grid.corners_world().max(0))],
                                        view, 32, 32)
        image = reference.render({"pet": grid}, pet_only(0.0, 10.0, "mip"), cam)[..., 0]
        rows, cols = np.nonzero(image > 0.5)
        centre = {"right": cols.mean() > 16, "left": cols.mean() < 15, "top": rows.mean() < 15}
        assert len(rows) and centre[where], (view, marker, where, rows.mean(), cols.mean())
