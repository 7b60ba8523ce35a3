"""LH classification at whole-body scale, in the core (bpy-free): slabs give the same
result as one pass, the chunked histogram is numpy's, the reused-buffer filters are the
plain formulas, the torso phantom, and GPU work handed from a worker to the main thread."""
import threading
import time

import numpy as np
import pytest

from petct_fusion.addon.core import filters, jobs, lh, lh_histogram, phantom
from petct_fusion.addon.core.grid import Grid


def _padded_correlation(a, kernel, axis):
    """The textbook form: pad by the edge, then a weighted sum of shifted copies."""
    r = len(kernel) // 2
    pad = [(0, 0)] * a.ndim
    pad[axis] = (r, r)
    p = np.pad(a.astype(np.float64), pad, mode="edge")
    n = a.shape[axis]
    out = np.zeros(a.shape)
    for k, w in enumerate(kernel):
        out += w * np.take(p, np.arange(k, k + n), axis=axis)
    return out


@pytest.mark.parametrize("shape", [(1, 5, 7), (3, 1, 2), (2, 2, 2), (9, 4, 3), (12, 10, 8)])
def test_shift_sum_is_the_edge_replicated_correlation(shape):
    rng = np.random.default_rng(1)
    a = rng.normal(size=shape).astype(np.float32)
    g, dg = filters.gaussian_kernels(1.3)
    ws = filters.Workspace()
    for axis in range(3):
        # a kernel longer than the axis, and one neither symmetric nor antisymmetric (tap by tap)
        for kernel in (g, dg, np.ones(11) / 11, np.array([0.2, 0.5, 0.1, -0.3, 0.05])):
            want = _padded_correlation(a, kernel, axis)
            np.testing.assert_allclose(filters.shift_sum(a, kernel, axis), want, atol=1e-5)
            out, scratch = ws.array("o", shape), ws.array("s", shape)
            np.testing.assert_allclose(filters.shift_sum(a, kernel, axis, out, scratch), want, atol=1e-5)


def test_reused_work_volumes_give_the_same_filters():
    rng = np.random.default_rng(2)
    ws = filters.Workspace()
    for shape in [(20, 16, 12), (8, 9, 10), (20, 16, 12)]:    # a buffer grows, then is reused
        v = rng.normal(size=shape).astype(np.float32)
        np.testing.assert_array_equal(filters.gradient_mm(v, (0.8, 0.8, 2.0), 1.0, ws),
                                      filters.gradient_mm(v, (0.8, 0.8, 2.0), 1.0))
        m_ws, d_ws = filters.region_deviation(v, 1, ws)
        m, d = filters.region_deviation(v, 1)
        np.testing.assert_array_equal(m_ws, m)
        np.testing.assert_array_equal(d_ws, d)
        # eq. 3-4 by their definition
        p = np.pad(v, 1, mode="edge")
        nb = np.stack([p[i:i + shape[0], j:j + shape[1], k:k + shape[2]]
                       for i in range(3) for j in range(3) for k in range(3)])
        np.testing.assert_allclose(m, nb.mean(axis=0), atol=1e-5)
        np.testing.assert_allclose(d, np.abs(nb - nb.mean(axis=0)).mean(axis=0), atol=1e-5)


@pytest.mark.parametrize("method", ["region", "gradient"])
def test_slabs_give_the_result_of_one_pass(method):
    """Thin slabs (many windows, tracks crossing slab ends) against the whole volume at once."""
    grid = phantom.torso_phantom((48, 40, 60), spacing_mm=(8.0, 8.0, 1.0), noise_hu=10.0)
    s = lh.LHSettings(method=method)
    whole = lh.classify(grid, s)
    plan = lh.SlabPlan.make(grid.shape, grid.spacing_mm, s, 48 * 40)
    assert plan.count >= 2 and plan.reach < grid.shape[2]
    slabs = lh.classify(grid, s, slab_voxels=48 * 40)
    np.testing.assert_array_equal(slabs.boundary, whole.boundary)
    assert whole.boundary.mean() > 0.01
    np.testing.assert_allclose(slabs.fl, whole.fl, atol=1e-3)
    np.testing.assert_allclose(slabs.fh, whole.fh, atol=1e-3)
    assert slabs.thresholds == whole.thresholds and slabs.tracked_on == "cpu"
    np.testing.assert_array_equal(grid.values, phantom.torso_phantom((48, 40, 60), (8.0, 8.0, 1.0), 10.0).values)


def test_chunked_histogram_is_numpys(monkeypatch):
    rng = np.random.default_rng(3)
    monkeypatch.setattr(lh, "CHUNK", 777)
    on_edges = rng.choice(np.linspace(-3, 7, 41), 5000).astype(np.float32)   # values exactly on edges
    for fl in (rng.normal(size=5000).astype(np.float32), on_edges):
        fh = fl + np.abs(rng.normal(size=fl.size)).astype(np.float32)
        lo, hi = float(fl.min()), float(fh.max())
        for bins in (7, 40, 96, 256):
            for edges in (np.linspace(lo, hi, bins + 1), np.linspace(lo + 0.5, hi - 0.5, bins + 1)):
                want, _, _ = np.histogram2d(fl, fh, bins=[edges, edges])
                np.testing.assert_array_equal(lh.counts_2d(fl, fh, edges), want)
                mask = fl > 0
                want, _, _ = np.histogram2d(fl[mask], fh[mask], bins=[edges, edges])
                np.testing.assert_array_equal(lh.counts_2d(fl, fh, edges, mask), want)


def test_depth_is_the_distance_along_the_view():
    grid = phantom.torso_phantom((6, 5, 4), spacing_mm=(2.0, 3.0, 4.0), noise_hu=0.0)
    d = lh_histogram.depth_mm(grid, (0.0, 1.0, 0.0))
    assert d.dtype == np.float32 and d.shape == grid.shape
    np.testing.assert_allclose(d[0, :, 0], np.arange(5) * 3.0)
    np.testing.assert_allclose(lh_histogram.depth_mm(grid, (1.0, 1.0, 0.0))[:, 0, 0], np.arange(6) * 2.0 / np.sqrt(2), rtol=1e-6)


def test_torso_phantom_has_the_tissues_of_a_whole_body_ct():
    grid = phantom.torso_phantom((128, 128, 60), noise_hu=0.0)
    assert grid.shape == (128, 128, 60) and grid.units == "HU"
    np.testing.assert_allclose(grid.spacing_mm, (500 / 128, 500 / 128, 2.0))
    values = set(np.unique(grid.values).tolist())
    assert {phantom.TORSO_HU[t] for t in ("air", "fat", "soft", "lung", "liver", "bone", "marrow")} <= values
    assert (grid.values[:, :, -1] == phantom.TORSO_HU["lung"]).any()      # lungs above
    assert not (grid.values[:, :, 0] == phantom.TORSO_HU["lung"]).any()   # pelvis below
    noisy = phantom.torso_phantom((32, 32, 8), noise_hu=15.0)
    assert filters.estimate_noise_sd(noisy.values) == pytest.approx(15.0, rel=0.15)


def test_a_worker_hands_gpu_work_to_the_main_thread():
    seen = {}

    def work(progress):
        seen["worker"] = threading.current_thread() is threading.main_thread()
        value = jobs.on_main_thread(lambda: threading.current_thread() is threading.main_thread())
        with pytest.raises(ZeroDivisionError):
            jobs.on_main_thread(lambda: 1 / 0)       # errors come back to the worker
        return value

    job = jobs.Job(work).start()
    deadline = time.time() + 10
    while not job.done and time.time() < deadline:   # what the operator's timer does
        jobs.run_main_thread_calls()
        time.sleep(0.01)
    assert job.done and job.error is None
    assert job.result is True and seen["worker"] is False
    assert jobs.on_main_thread(lambda: 42) == 42     # on the main thread: at once


def test_texture_factors_fit_the_limit_and_the_budget():
    from petct_fusion.addon.core.grid import texture_factors
    assert texture_factors((512, 512, 300), 2) == (1, 1, 1)
    assert texture_factors((512, 512, 2500), 2, max_texels=2048, budget_bytes=1 << 40) == (1, 1, 2)
    f = texture_factors((512, 512, 1200), 2, budget_bytes=256 << 20)
    reduced = [-(-n // k) for n, k in zip((512, 512, 1200), f)]
    assert np.prod(reduced) * 2 <= 256 << 20 and max(f) <= 3
    assert reduced[2] <= 1200 // 2   # the longest axis goes first


def test_block_mean_keeps_positions_and_means():
    from petct_fusion.addon.core.grid import Grid, block_mean, scaled_affine
    i, j, k = np.meshgrid(np.arange(9.0), np.arange(6.0), np.arange(10.0), indexing="ij")
    grid = Grid((2 * i + 3 * j - k).astype(np.float32), scaled_affine((1.0, 2.0, 3.0), (5.0, 6.0, 7.0)), "ct", "HU")
    small = block_mean(grid, (3, 2, 4))          # k: 10 slices -> 3 blocks, the last one padded
    assert small.shape == (3, 3, 3) and small.metadata["reduced_by"] == [3, 2, 4]
    centre_index = np.array([1.0, 0.5, 1.5])      # block (0, 0, 0): voxels 0-2, 0-1, 0-3
    np.testing.assert_allclose(small.affine @ [0, 0, 0, 1], grid.affine @ [*centre_index, 1])
    # A linear field's block mean is its value at the block centre (away from the padding).
    np.testing.assert_allclose(small.values[:, :, :2], (2 * (3 * np.arange(3) + 1))[:, None, None]
                               + (3 * (2 * np.arange(3) + 0.5))[None, :, None]
                               - (4 * np.arange(2) + 1.5)[None, None, :], atol=1e-5)
    assert block_mean(grid, (1, 1, 1)) is grid


@pytest.mark.parametrize("groups", [2, 3, 5])
def test_depth_groups_hold_every_voxel_once(groups):
    grid, _, _ = phantom.nested_spheres(n=24, noise=3.0, seed=2)
    res = lh.classify(grid, lh.LHSettings(method="gradient"))
    depth = lh_histogram.depth_mm(grid, (0.0, 1.0, 0.0))
    for inner in (True, False):
        one = lh_histogram.histogram(res, bins=16, depth=depth, groups=1, include_inner=inner)
        split = lh_histogram.histogram(res, bins=16, depth=depth, groups=groups, include_inner=inner)
        np.testing.assert_array_equal(split.counts.sum(axis=0), one.counts[0])
        assert one.counts.sum() == (res.fl.size if inner else res.boundary.sum())


@pytest.mark.parametrize("chunk", [1 << 21, 999])
def test_boundary_pairs_only_give_what_the_dense_volumes_give(monkeypatch, chunk):
    """The result stores the boundary voxels' pairs only (inner voxels are their value):
    its dense FL/FH, histograms (all voxels, boundary only, by depth) and the proposal's
    ranges and voxel counts are those of the dense volumes, computed the plain way."""
    monkeypatch.setattr(lh, "CHUNK", chunk)
    grid = phantom.torso_phantom((40, 36, 50), spacing_mm=(8.0, 8.0, 2.0), noise_hu=10.0)
    res = lh.classify(grid, lh.LHSettings(method="region"), slab_voxels=40 * 36 * 7)
    fl, fh, b = res.fl, res.fh, res.boundary
    assert 0.01 < b.mean() < 0.9 and res.index.dtype == np.int32
    assert np.array_equal(fl[~b], grid.values[~b]) and np.array_equal(fh[~b], grid.values[~b])
    assert np.array_equal(np.sort(res.index), np.flatnonzero(b)) and (fl[b] <= fh[b]).all()
    assert res.values is grid.values or np.array_equal(res.values, grid.values)   # the input, unchanged
    dense = lh.LHResult.from_dense(fl, fh, b, res.settings, res.thresholds)
    depth = lh_histogram.depth_mm(grid)
    for inner in (True, False):
        lo, hi = (min(fl.min(), fh.min()), max(fl.max(), fh.max())) if inner else (fl[b].min(), fh[b].max())
        for groups in (1, 3):
            h = lh_histogram.histogram(res, bins=32, depth=depth if groups > 1 else None, groups=groups, include_inner=inner)
            assert (h.edges[0], h.edges[-1]) == (lo, hi)
            m = np.ones(b.shape, bool) if inner else b
            want, _, _ = np.histogram2d(fl[m], fh[m], bins=[h.edges, h.edges])
            np.testing.assert_array_equal(h.counts.sum(axis=0), want)
            np.testing.assert_array_equal(
                lh_histogram.histogram(dense, bins=32, depth=depth if groups > 1 else None, groups=groups,
                             include_inner=inner).counts, h.counts)
    for r in lh_histogram.propose(res):
        a, c = r.fl
        if r.kind == "material":   # FL = FH in the interval (the ends padded by a bin)
            count = int(((fl == fh) & (fl >= a) & (fl <= c)).sum())
        else:
            (e, f) = r.fh
            count = int((b & (fl >= a) & (fl <= c) & (fh >= e) & (fh <= f)).sum())
        assert r.voxels == count, r


def test_a_non_contiguous_grid_is_copied_once_and_a_contiguous_one_not_at_all():
    grid = phantom.torso_phantom((20, 18, 24), spacing_mm=(8.0, 8.0, 2.0), noise_hu=10.0)
    res = lh.classify(grid, lh.LHSettings(method="region"))
    assert res.values is grid.values                      # read in place, not copied
    flipped = Grid(grid.values[::-1], grid.affine, "ct", "HU")
    res_flipped = lh.classify(flipped, lh.LHSettings(method="region"))
    assert res_flipped.values.flags.c_contiguous and np.array_equal(res_flipped.values, flipped.values)
    copied = lh.classify(Grid(np.ascontiguousarray(flipped.values), grid.affine, "ct", "HU"), lh.LHSettings(method="region"))
    np.testing.assert_array_equal(res_flipped.boundary, copied.boundary)
    np.testing.assert_array_equal(res_flipped.fl, copied.fl)


class _CopyingTracker(lh.NumpyTracker):
    """The reference tracker on its own copy of each window, like the GPU's texture: it
    releases the window at once, and the next window's filters may then overwrite it."""
    copies_field = True

    def __init__(self, release_early=True):
        self.release_early, self.calls = release_early, 0

    def __call__(self, field, boundary, z0, spacing_mm, epsilon, settings, progress=None, released=None, origin=0):
        own = field.copy()
        self.calls += 1
        if self.release_early:
            released()
            time.sleep(0.01)          # let the next window's filters move into the buffer
        return super().__call__(own, boundary, z0, spacing_mm, epsilon, settings, progress)


@pytest.mark.parametrize("method", ["region", "gradient"])
@pytest.mark.parametrize("release_early", [True, False])
def test_one_window_buffer_gives_the_two_buffer_result(method, release_early, monkeypatch):
    """Slabs of 10 slices with a reach of 10: the window grows after the first slab and
    shrinks at the end, and its overlap moves within one buffer (row groups of 7: many
    groups, both directions). FL/FH equal the two-buffer reference to the bit; a tracker
    that releases only when it is done (the classification's own release) too."""
    monkeypatch.setattr(lh, "MOVE_ROWS", 7)
    grid = phantom.torso_phantom((30, 26, 44), spacing_mm=(8.0, 8.0, 4.0), noise_hu=10.0)
    s = lh.LHSettings(method=method)
    plan = lh.SlabPlan.make(grid.shape, grid.spacing_mm, s, 30 * 26 * 5)
    sizes = [hi - lo for lo, hi in (plan.window(n, 44) for n in range(plan.count))]
    assert plan.count >= 5 and sizes[0] < max(sizes) and sizes[-1] < max(sizes)
    reference = lh.classify(grid, s, slab_voxels=30 * 26 * 5)
    tracker = _CopyingTracker(release_early)
    single = lh.classify(grid, s, tracker=tracker, slab_voxels=30 * 26 * 5)
    assert tracker.calls == plan.count
    np.testing.assert_array_equal(single.boundary, reference.boundary)
    np.testing.assert_array_equal(single.fl, reference.fl)
    np.testing.assert_array_equal(single.fh, reference.fh)


def test_a_failing_tracker_releases_its_window_and_fails_the_classification():
    class Failing(_CopyingTracker):
        def __call__(self, *a, **k):
            raise RuntimeError("the GPU went away")
    grid = phantom.torso_phantom((20, 18, 40), spacing_mm=(8.0, 8.0, 4.0), noise_hu=10.0)
    with pytest.raises(RuntimeError, match="went away"):   # and no hang: the next window's filters go on
        lh.classify(grid, lh.LHSettings(), tracker=Failing(), slab_voxels=20 * 18 * 4)


@pytest.mark.parametrize("method", ["region", "gradient"])
def test_filter_pieces_do_not_change_the_result(method, monkeypatch):
    """The filters (gradient, region criterion, |gradient|) run on pieces of PIECE_SLICES
    slices with their kernels' reach beyond: any piece size gives the same bits, pieces of
    one slice and pieces larger than the slab alike."""
    grid = phantom.torso_phantom((30, 26, 44), spacing_mm=(8.0, 8.0, 2.0), noise_hu=10.0)
    s = lh.LHSettings(method=method)
    results = []
    for piece in (1, 3, 1000):
        monkeypatch.setattr(lh, "PIECE_SLICES", piece)
        results.append(lh.classify(grid, s, slab_voxels=30 * 26 * 12))
    for other in results[1:]:
        np.testing.assert_array_equal(other.boundary, results[0].boundary)
        np.testing.assert_array_equal(other.fl, results[0].fl)
        np.testing.assert_array_equal(other.fh, results[0].fh)
