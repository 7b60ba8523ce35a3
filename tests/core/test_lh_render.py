"""The LH 2D transfer function (regions over FL, FH) in the core: its math, the reference
renderer with FL/FH grids, cancel, and depth groups that separate overlapping boundaries."""
import numpy as np

from conftest import front_ortho_camera
from petct_fusion.addon.core import lh, lh_histogram, phantom, reference
from petct_fusion.addon.core.grid import Grid, scaled_affine
from petct_fusion.addon.core.jobs import Cancelled, Job
from petct_fusion.addon.core.transfer import (MAX_LH_REGIONS, FusionParams, LHRegionTF, ModalityStyle,
                                              SpikeTF, region_alpha_colour)


def test_region_tf_takes_the_largest_opacity_and_the_weighted_colour():
    red = LHRegionTF(0, 10, 50, 60, (1.0, 0.0, 0.0), 0.2)
    blue = LHRegionTF(5, 20, 40, 60, (0.0, 0.0, 1.0), 0.6)
    fl = np.array([0.0, 7.0, 15.0, 30.0, np.nan, 10.0])
    fh = np.array([55.0, 55.0, 45.0, 55.0, 55.0, 60.0])
    alpha, colour = region_alpha_colour(fl, fh, [red, blue])
    np.testing.assert_allclose(alpha, [0.2, 0.6, 0.6, 0.0, 0.0, 0.6])
    np.testing.assert_allclose(colour[0], [1, 0, 0])
    np.testing.assert_allclose(colour[1], [0.25, 0, 0.75])   # (0.2 red + 0.6 blue) / 0.8
    np.testing.assert_allclose(colour[3], [0, 0, 0])          # outside every region
    np.testing.assert_allclose(colour[4], [0, 0, 0])          # NaN FL: nothing
    np.testing.assert_allclose(colour[5], [0.25, 0, 0.75])    # edges belong to both


def test_region_tf_clamps_opacity_and_ignores_slots_beyond_the_gpu_limit():
    over = LHRegionTF(0, 1, 0, 1, (1, 1, 1), 7.0)
    assert region_alpha_colour([0.5], [0.5], [over])[0][0] == 1.0
    far = [LHRegionTF(100, 101, 100, 101, (1, 1, 1), 0.5)] * MAX_LH_REGIONS
    assert region_alpha_colour([0.5], [0.5], far + [over])[0][0] == 0.0
    assert region_alpha_colour([0.5], [0.5], [])[0][0] == 0.0


def test_regions_survive_the_params_round_trip():
    style = ModalityStyle(SpikeTF(0, 1, 1), regions=(LHRegionTF(1, 2, 3, 4, (0.1, 0.2, 0.3), 0.4),))
    p = FusionParams({"ct": style, "pet": ModalityStyle(SpikeTF(0, 1, 1))})
    assert FusionParams.from_dict(p.to_dict()) == p


def _shell_study():
    grid, truth, dist = phantom.nested_spheres(n=24, blur_vox=1.0, spacing_mm=(4.0, 4.0, 4.0))
    grid.affine = scaled_affine((4.0,) * 3, origin_mm=-(np.array(grid.shape) - 1) / 2 * 4.0)
    return grid, lh.classify(grid, lh.LHSettings(method="gradient"))


def test_reference_renders_the_regions_from_the_fl_fh_grids():
    grid, res = _shell_study()
    fl = Grid(res.fl, grid.affine, "ct", "HU")
    fh = Grid(res.fh, grid.affine, "ct", "HU")
    outer = LHRegionTF(-20, 30, 70, 130, (1.0, 0.2, 0.1), 0.5)   # the 0 -> 100 boundary
    spike = SpikeTF(100, 20, 20, 0.0, 0.5)
    cam = front_ortho_camera(24, 24, 0.11)
    plain = FusionParams({"ct": ModalityStyle(spike, window_lo=0, window_hi=200), "pet": ModalityStyle(spike)}, 0.0)
    with_regions = FusionParams({"ct": ModalityStyle(spike, window_lo=0, window_hi=200, regions=(outer,)),
                                 "pet": ModalityStyle(spike)}, 0.0)
    lh_grids = {"ct": (fl, fh)}
    a = reference.render({"ct": grid}, plain, cam)
    b = reference.render({"ct": grid}, with_regions, cam, lh=lh_grids)
    assert np.isfinite(b).all() and b.max() > 0.2
    # Only the region's colour reaches the image (red over green over blue).
    lit = b.sum(axis=2) > 0.05
    assert np.all(b[lit][:, 0] >= b[lit][:, 1]) and np.all(b[lit][:, 1] >= b[lit][:, 2] - 1e-9)
    assert not np.allclose(a, b)
    # Regions without FL/FH grids fall back to the spike: the same image as without them.
    np.testing.assert_allclose(reference.render({"ct": grid}, with_regions, cam), a)


def test_cancel_stops_classification_at_its_next_report():
    grid, _, _ = phantom.nested_spheres(n=32, noise=5.0)
    job = Job(lambda progress: lh.classify(grid, progress=progress))
    job.cancel()           # before it starts: the first report raises
    job.start()
    assert job.wait(60) and isinstance(job.error, Cancelled) and job.result is None
    done = Job(lambda progress: lh.classify(grid, progress=progress)).start()
    assert done.wait(120) and done.error is None and done.fraction == 1.0
    assert done.result.boundary.any()


def test_depth_groups_separate_boundaries_that_overlap_in_lh_space():
    """Two equal spheres (100 in 0) one behind the other along the view: in one LH histogram
    their boundaries fall in the same cluster; grouped by depth, each group holds one."""
    shape = (24, 48, 24)
    i, j, k = np.meshgrid(*[np.arange(n, dtype=np.float32) for n in shape], indexing="ij")
    v = np.zeros(shape, np.float32)
    for cy in (12.0, 36.0):
        v = np.where(np.sqrt((i - 11.5) ** 2 + (j - cy) ** 2 + (k - 11.5) ** 2) < 7, 100.0, v)
    from petct_fusion.addon.core.filters import gaussian_kernels, shift_sum
    g, _ = gaussian_kernels(1.0)
    for axis in range(3):
        v = shift_sum(v, g, axis)
    grid = Grid(v.astype(np.float32), scaled_affine((1.0, 1.0, 1.0)), "ct", "HU")
    res = lh.classify(grid, lh.LHSettings(method="gradient"))
    depth = lh_histogram.depth_mm(grid, (0, 1, 0))   # front view: j is depth
    one = lh_histogram.histogram(res, bins=32, depth=depth, groups=1, include_inner=False)
    two = lh_histogram.histogram(res, bins=32, depth=depth, groups=2, include_inner=False)
    cluster = np.unravel_index(np.argmax(one.counts[0]), one.counts[0].shape)
    front_back = two.counts[:, cluster[0], cluster[1]]
    assert front_back.sum() == one.counts[0][cluster]
    assert min(front_back) > 0.4 * front_back.sum()       # each sphere in its own group
    b = res.boundary
    assert np.all(depth[b & (j < 24)] < two.depth_edges_mm[1] + 1.0)
