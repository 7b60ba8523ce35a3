"""The reference ray marcher: geometry, convergence and hard cases (SPEC 1-7)."""
import numpy as np
import pytest

from conftest import front_ortho_camera
from petct_fusion.addon.core import phantom, reference
from petct_fusion.addon.core.camera import CameraModel
from petct_fusion.addon.core.grid import Grid, scaled_affine
from petct_fusion.addon.core.imageio import compare
from petct_fusion.addon.core.presets import default_params
from petct_fusion.addon.core.transfer import FusionParams, ModalityStyle, SpikeTF


def oblique_camera(width=40, height=32, inside=False):
    """Perspective camera from anterior-superior-left (or at the phantom centre)."""
    from math import cos, sin, radians
    if inside:
        loc = np.array([0.0, -0.02, 0.0])
    else:
        el, az = radians(30), radians(-20)
        loc = 0.55 * np.array([sin(az) * cos(el), -cos(az) * cos(el), sin(el)])
    forward = -loc / np.linalg.norm(loc) if not inside else np.array([0.0, 1.0, 0.0])
    right = np.cross(forward, [0, 0, 1.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, forward)
    m = np.eye(4)
    m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = right, up, -forward, loc
    return CameraModel(m, width, height, "PERSP", lens_mm=35.0, clip_start=0.001, clip_end=5.0)


def test_camera_rays_follow_blender_conventions():
    cam = CameraModel(np.eye(4), 4, 2, "PERSP", lens_mm=50, sensor_width_mm=36)
    o, d, near, far = cam.rays()
    assert d.shape == (8, 3) and np.allclose(np.linalg.norm(d, axis=1), 1)
    assert np.all(d[:, 2] < 0)  # looking down local -Z
    # Top-left pixel centre: the width fits the 36 mm sensor, the height gets 36 * 2/4 mm.
    expect = np.array([-0.375 * 36 / 50, 0.25 * 18 / 50, -1.0])
    np.testing.assert_allclose(d[0], expect / np.linalg.norm(expect))
    assert near[0] == pytest.approx(0.1 * np.linalg.norm(expect))
    ortho = CameraModel(np.eye(4), 4, 2, "ORTHO", ortho_scale=2.0)
    o, d, _, _ = ortho.rays()
    np.testing.assert_allclose(o[0], [-0.75, 0.25, 0])
    np.testing.assert_allclose(d, np.tile([0, 0, -1.0], (8, 1)))


def test_single_voxel_blob_renders_where_its_affine_puts_it():
    vals = np.zeros((5, 5, 5), np.float32)
    vals[2, 2, 2] = 10.0
    pet = Grid(vals, scaled_affine((4, 4, 4), (0.0, 0.0, -14.0)), "pet", "SUVbw", 0.0, 0.05)
    p = default_params()
    p.ratio = 1.0
    p.styles["pet"] = ModalityStyle(SpikeTF(10, 10, 0, 0, 0.5), "grayscale", 0, 10)
    img = reference.render({"pet": pet}, p, front_ortho_camera(48, 48, 0.048))
    w = img.sum(-1)
    ys, xs = np.mgrid[0:48, 0:48]
    cx, cy = (xs * w).sum() / w.sum(), (ys * w).sum() / w.sum()
    # Voxel (2,2,2) sits at x = +8 mm, z = -6 mm: right of centre and below it.
    assert cx == pytest.approx((0.5 + 8 / 48) * 48 - 0.5, abs=0.05)
    assert cy == pytest.approx((0.5 + 6 / 48) * 48 - 0.5, abs=0.05)


def test_halving_the_default_step_changes_the_image_little(small_phantom):
    cam = oblique_camera()
    p = default_params()
    grids = [small_phantom.ct, small_phantom.pet]
    step = reference.default_step_m(grids)
    assert step == pytest.approx(0.25 * 3e-3)
    a = reference.render(small_phantom.grids(), p, cam)
    b = reference.render(small_phantom.grids(), p, cam, step_m=step / 2)
    assert a.max() > 0.1, "the phantom should be visible"
    assert compare(a, b)["rmse"] < 1e-3


@pytest.mark.parametrize("case", ["pet_partly_outside_ct", "anisotropic", "camera_inside"])
def test_hard_cases_are_finite(case):
    kw = {"ct_spacing_mm": (3, 3, 3), "pet_spacing_mm": (6, 6, 6)}
    if case == "pet_partly_outside_ct":
        kw["pet_offset_mm"] = (120.0, 0.0, 60.0)
    if case == "anisotropic":
        kw["ct_spacing_mm"] = (2.0, 3.0, 7.0)
    ph = phantom.make_phantom(**kw)
    img = reference.render(ph.grids(), default_params(), oblique_camera(inside=case == "camera_inside"))
    assert np.isfinite(img).all()
    assert img.max() > 0.01


def test_pet_outside_ct_contributes_only_within_its_own_grid():
    ct = Grid(np.full((4, 4, 4), 500.0), scaled_affine((10, 10, 10), (-15, -15, -15)), "ct", "HU", -1000, -975)
    pet = Grid(np.full((4, 4, 4), 5.0), scaled_affine((10, 10, 10), (100, -15, -15)), "pet", "SUVbw", 0, 0.05)
    p = FusionParams({"ct": ModalityStyle(SpikeTF(500, 100, 100, 0, 0.5)),
                      "pet": ModalityStyle(SpikeTF(5, 1, 1, 0, 0.5), "hot", 0, 5)}, ratio=0.5)
    img = reference.render({"ct": ct, "pet": pet}, p, front_ortho_camera(60, 20, 0.3))
    cols = img.sum(axis=(0, 2))
    x_mm = ((np.arange(60) + 0.5) / 60 - 0.5) * 300
    assert cols[(x_mm > 40) & (x_mm < 75)].max() == 0  # the gap between the grids is empty
    assert cols[np.abs(x_mm) < 10].min() > 0 and cols[np.abs(x_mm - 115) < 10].min() > 0


def test_nan_and_extreme_voxels_stay_finite():
    v = np.full((6, 6, 6), 100.0, np.float32)
    v[1, 1, 1], v[2, 2, 2], v[3, 3, 3] = np.nan, np.inf, -np.inf
    v[4, 4, 4], v[0, 0, 0] = 32767, -32768
    ct = Grid(v, scaled_affine((5, 5, 5), (-12.5, -12.5, -12.5)), "ct", "HU", -1000, -975)
    p = FusionParams({"ct": ModalityStyle(SpikeTF(100, 0, 0, 0.2, 1.0)), "pet": ModalityStyle(SpikeTF(1, 1, 1))}, ratio=0)
    img = reference.render({"ct": ct}, p, front_ortho_camera(16, 16, 0.05))
    assert np.isfinite(img).all() and img.max() > 0


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf, None])
def test_sanitized_replaces_only_non_finite_values_and_copies_only_then(bad):
    v = np.arange(24, dtype=np.float32).reshape(2, 3, 4)
    if bad is not None:
        v[1, 2, 3] = bad
    g = Grid(v, scaled_affine((1, 1, 1)), "ct", "HU", -1000, -975)
    s = g.sanitized()
    assert np.isfinite(s).all() and (s is v) == (bad is None)
    expected = np.arange(24, dtype=np.float32).reshape(2, 3, 4)
    if bad is not None:
        expected[1, 2, 3] = -1000
        assert not np.isfinite(v[1, 2, 3])          # the grid's own values untouched
    assert np.array_equal(s, expected)
    assert Grid(np.zeros((0, 2, 2), np.float32), scaled_affine((1, 1, 1)), "ct", "HU").sanitized().size == 0


@pytest.mark.parametrize("kind", ["axial", "flipped_and_permuted", "sheared"])
def test_the_extent_as_a_unit_box_is_the_samplers_extent(kind):
    """The node groups' In Grid mask tests max |rows @ (p - centre)| < 1
    (reference.extent_unit_box): the same extent as the reference's sampler, for any affine
    (a gantry tilt's shear included), except within round-off of its faces."""
    rng = np.random.default_rng(5)
    linear = {"axial": np.diag([0.7, 0.7, 2.0]),
              "flipped_and_permuted": np.array([[0, -0.7, 0], [0.9, 0, 0], [0, 0, -3.0]]),
              "sheared": np.array([[0.7, 0, 0], [0, 0.7, 0.4], [0, 0, 2.0]])}[kind]
    affine = np.eye(4)
    affine[:3, :3], affine[:3, 3] = linear, (-30.0, 12.0, 5.0)
    grid = Grid(np.zeros((20, 30, 9), np.float32), affine, "ct", "HU", -1000.0, -975.0)
    inv = np.linalg.inv(affine)
    index_map = {"rows": inv[:3, :3].tolist(), "offset": inv[:3, 3].tolist(), "size": [20.0, 30.0, 9.0]}
    centre, rows, limit = reference.extent_unit_box(index_map)
    # Points over and around the extent, in index space first so that both sides are hit.
    index = rng.uniform(-0.5, 1.5, (20000, 3)) * np.array([20, 30, 9])
    points = index @ linear.T + affine[:3, 3]
    unit = np.abs((points - centre) @ rows.T).max(axis=1)
    sampler = reference.GridSampler(grid)
    near_face = np.abs(unit - limit) < 1e-9
    assert limit == 1.0 and 0.05 < (unit < limit).mean() < 0.5
    np.testing.assert_array_equal((unit < limit)[~near_face], sampler.inside(points)[~near_face])


def test_a_grid_without_extent_along_an_axis_holds_no_point():
    index_map = {"rows": np.eye(3).tolist(), "offset": [0.0, 0.0, 0.0], "size": [4.0, 4.0, 1.0]}
    assert reference.extent_unit_box(index_map)[2] == 0.0
