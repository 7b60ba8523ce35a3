"""LH classification on a phantom with known truth, and its hard cases (bpy-free)."""
import numpy as np
import pytest

from petct_fusion.addon.core import filters, lh, lh_histogram, phantom
from petct_fusion.addon.core.grid import Grid, scaled_affine


nested_spheres = phantom.nested_spheres
accuracy = lh_histogram.pair_accuracy


@pytest.mark.parametrize("method", ["gradient", "region"])
def test_noise_free_boundaries_find_their_materials(method):
    grid, truth, dist = nested_spheres()
    res = lh.classify(grid, lh.LHSettings(method=method))
    assert accuracy(res, truth, dist) > 0.9
    far = dist > 5
    assert res.boundary[far].mean() < 0.01              # plateaus are inner voxels
    assert np.all(res.fl <= res.fh)


def test_gradient_is_in_value_per_mm_and_respects_anisotropy():
    n = 24
    ramp = np.broadcast_to(np.arange(n, dtype=np.float32)[None, None, :] * 10.0, (n, n, n)).copy()
    g = filters.gradient_mm(ramp, (1.0, 1.0, 2.5), sigma_mm=2.0)
    core = (slice(6, -6),) * 3
    assert np.allclose(g[2][core], 10.0 / 2.5, rtol=1e-4)  # 10 per voxel over 2.5 mm
    assert np.allclose(g[0][core], 0.0, atol=1e-4) and np.allclose(g[1][core], 0.0, atol=1e-4)


def test_region_statistics_follow_equations_3_and_4():
    v = np.zeros((5, 5, 5), np.float32)
    v[2, 2, 2] = 27.0
    m, dev = filters.region_deviation(v, radius=1)
    assert m[2, 2, 2] == pytest.approx(1.0)
    assert dev[2, 2, 2] == pytest.approx((26 * 1.0 + 26.0) / 27)


@pytest.mark.parametrize("case", ["constant", "single_slice", "plateaus", "leaving", "anisotropic", "nan"])
def test_hard_cases_are_finite(case):
    rng = np.random.default_rng(1)
    spacing = (1.0, 1.0, 1.0)
    if case == "constant":
        v = np.full((8, 8, 8), 40.0, np.float32)
    elif case == "single_slice":
        v = rng.normal(0, 1, (16, 16, 1)).astype(np.float32) * 50
    elif case == "plateaus":
        v = np.zeros((16, 16, 16), np.float32)
        v[:, :, 8:] = 100.0
    elif case == "leaving":  # a ramp: every track runs to the volume's edge
        v = np.broadcast_to(np.arange(12, dtype=np.float32) * 20, (12, 12, 12)).copy()
    elif case == "anisotropic":
        v, _, _ = nested_spheres(n=24)
        v = v.values
        spacing = (0.7, 0.7, 5.0)
    else:
        v = rng.normal(0, 10, (10, 10, 10)).astype(np.float32)
        v[3, 3, 3], v[4, 4, 4] = np.nan, np.inf
    grid = Grid(v, scaled_affine(spacing), "ct", "HU", background=0.0)
    res = lh.classify(grid)
    for a in (res.fl, res.fh):
        assert np.isfinite(a).all()
    assert np.all(res.fl <= res.fh)
    if case == "constant":
        assert not res.boundary.any() and np.all(res.fl == 40.0)
    if case == "leaving":
        b = res.boundary
        assert b.any() and res.fh[b].max() <= 220.0 + 1e-3 and res.fl[b].min() >= -1e-3
    hist = lh_histogram.histogram(res, bins=16, depth=lh_histogram.depth_mm(grid), groups=3)
    assert np.isfinite(lh_histogram.log_image(hist)).all()
    assert isinstance(lh_histogram.propose(res), list)


def test_proposal_finds_the_materials_and_both_boundaries():
    grid, truth, dist = nested_spheres(noise=2.0)
    res = lh.classify(grid)
    regions = lh_histogram.propose(res)
    materials = [r for r in regions if r.kind == "material"]
    boundaries = [r for r in regions if r.kind == "boundary"]
    for value in (0.0, 100.0, 200.0):
        assert any(r.fl[0] - 10 <= value <= r.fl[1] + 10 for r in materials), value
    for pair in ((0.0, 100.0), (100.0, 200.0)):
        assert any(r.contains(*pair) or
                   (abs(np.mean(r.fl) - pair[0]) < 20 and abs(np.mean(r.fh) - pair[1]) < 20)
                   for r in boundaries), pair


def test_depth_grows_along_the_view():
    grid = Grid(np.zeros((4, 5, 6), np.float32), scaled_affine((2.0, 3.0, 4.0)), "ct", "HU")
    d = lh_histogram.depth_mm(grid, (0, 1, 0))
    assert d[0, 0, 0] == 0 and d[0, 4, 0] == pytest.approx(12.0)
    assert np.allclose(d[:, 2, :], 6.0)
