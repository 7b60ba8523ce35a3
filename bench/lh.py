"""LH classification: accuracy against noise on a phantom with known truth, and its speed.

Accuracy (nested spheres 0 / 100 / 200, blurred, Gaussian noise at several levels): the
fraction of voxels near an interface classified as boundary with (FL, FH) within 15 of the
true pair, for the conventional (gradient threshold) and the region-space criterion; the
spread of the boundary voxels' (FL, FH) around their true pair (the paper's claim: the
region criterion concentrates the clusters); and the proposal's assignment accuracy with
and without depth grouping. Speed: seconds and peak traced memory for a 256x256x161 volume
and the real CTs, with one 3x3x3 mean filter pass over the same volume timed in the same
run (goal: <= 20x that pass), for the numpy tracker (the reference) and the GPU's compute
shader (addon/render/lh_gpu.py; where this Python has bpy); and the whole-body case, a
512x512x300 torso CT (core/phantom.torso_phantom), on both. `--speed-only` skips accuracy;
`--no-numpy-whole-body` skips the reference's long run on the torso.
"""
import os
import sys
import tracemalloc

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.dirname(ROOT))

from petct_fusion.addon.core import filters, lh, lh_histogram, loaders, phantom  # noqa: E402
from petct_fusion.addon.core.records import emit, median_seconds  # noqa: E402

SHARED = os.path.join(os.path.dirname(ROOT), "shared", "data")
NOISE_LEVELS = (0.0, 2.0, 5.0, 10.0, 20.0)


def spread(result, truth, dist, band=1.5):
    """Median distance of boundary voxels' (FL, FH) from their true pair (value units)."""
    m = result.boundary & (dist <= band)
    if not m.any():
        return float("nan")
    d = np.hypot(result.fl[m] - truth[m][:, 0], result.fh[m] - truth[m][:, 1])   # dense, made once each
    return float(np.median(d))


def assignment_accuracy(result, truth, dist, depth, groups, band=1.5):
    """Proposed boundary regions (per depth group when groups > 1) against the truth: the
    fraction of near-interface voxels that land in a region whose centre lies within 25 of
    their true pair."""
    near = dist <= band
    hits = np.zeros(near.shape, bool)
    fl, fh = result.fl, result.fh          # the dense volumes, made once
    edges = np.quantile(depth, np.linspace(0, 1, groups + 1))
    edges[-1] += 1e-6
    for g in range(groups):
        sel = (depth >= edges[g]) & (depth < edges[g + 1])
        sub = lh.LHResult.from_dense(np.where(sel, fl, np.nan), np.where(sel, fh, np.nan),
                                     result.boundary & sel, result.settings, result.thresholds)
        regions = [r for r in lh_histogram.propose(_finite(sub)) if r.kind == "boundary"]
        for r in regions:
            centre = (np.mean(r.fl), np.mean(r.fh))
            inside = r.contains(fl, fh) & sel & result.boundary
            right = (np.abs(truth[..., 0] - centre[0]) < 25) & (np.abs(truth[..., 1] - centre[1]) < 25)
            hits |= inside & right
    return float((hits & near).sum() / near.sum())


def _finite(sub):
    """The group's voxels only (propose works on flat arrays)."""
    keep = np.isfinite(sub.fl)
    return lh.LHResult.from_dense(sub.fl[keep], sub.fh[keep], sub.boundary[keep], sub.settings, sub.thresholds)


def gpu_tracker():
    """The GPU tracker where this Python is Blender's (bpy), else None."""
    try:
        import bpy  # noqa: F401
    except ImportError:
        return None
    from petct_fusion.addon.render import lh_gpu
    return lh_gpu.tracker("auto")[0]


def trackers():
    gpu = gpu_tracker()
    return [("cpu", None)] + ([("gpu", gpu)] if gpu is not None else [])


def accuracy_records():
    for noise in NOISE_LEVELS:
        grid, truth, dist = phantom.nested_spheres(n=64, noise=noise, seed=1)
        depth = lh_histogram.depth_mm(grid)
        for (device, tracker), method in [(t, m) for t in trackers() for m in ("gradient", "region")]:
            res = lh.classify(grid, lh.LHSettings(method=method), tracker=tracker)
            rec = {"bench": "lh", "case": f"nested spheres, noise sd {noise}: {method} ({device})",
                   "noise_sd": noise, "method": method, "tracked_on": res.tracked_on,
                   "pair_accuracy": round(lh_histogram.pair_accuracy(res, truth, dist), 4),
                   "median_pair_error": round(spread(res, truth, dist), 2),
                   "boundary_fraction": round(float(res.boundary.mean()), 4),
                   "assignment_accuracy": round(assignment_accuracy(res, truth, dist, depth, 1), 4),
                   "assignment_accuracy_depth_groups_3": round(
                       assignment_accuracy(res, truth, dist, depth, 3), 4),
                   "thresholds": {k: round(v, 3) for k, v in res.thresholds.items()}}
            emit(rec)


def timed(label, grid, methods=("gradient", "region"), devices=None):
    values = grid.sanitized()
    t_mean, _ = median_seconds(lambda: filters.box_mean(values, 1), repeats=3)
    try:   # a well-kept library's 3x3x3 mean as a second baseline (scipy: tests and benchmarks only)
        from scipy import ndimage
        t_scipy, _ = median_seconds(lambda: ndimage.uniform_filter(values, size=3, mode="nearest"), repeats=3)
    except ImportError:
        t_scipy = None
    results = {}
    for (device, tracker), method in [(t, m) for t in trackers() for m in methods]:
        if devices and device not in devices:
            continue
        tracemalloc.start()
        t, res = median_seconds(lambda: lh.classify(grid, lh.LHSettings(method=method), tracker=tracker),
                                repeats=1)
        _, peak = tracemalloc.get_traced_memory()
        tracemalloc.stop()
        extra = {}
        if (method, "cpu") in results and device == "gpu":   # the reference in the same run
            ref_t, ref = results[(method, "cpu")]
            d = np.maximum(np.abs(res.fl - ref.fl), np.abs(res.fh - ref.fh))[ref.boundary]
            extra = {"numpy_seconds": round(ref_t, 2), "speedup_vs_numpy": round(ref_t / t, 2),
                     "same_boundary": bool(np.array_equal(res.boundary, ref.boundary)),
                     "fraction_differing_over_1": round(float((d > 1).mean()), 6) if d.size else 0.0,
                     "p99_difference": round(float(np.quantile(d, 0.99)), 5) if d.size else 0.0}
        results[(method, device)] = (t, res)
        emit({"bench": "lh", "case": f"{label}: {method} ({device})", "shape": list(grid.shape), "method": method,
              "tracked_on": res.tracked_on, **extra,
              "seconds": round(t, 2), "mean_filter_3x3x3_seconds": round(t_mean, 3),
              "ratio_to_mean_filter": round(t / t_mean, 1),
              "scipy_uniform_filter_seconds": None if t_scipy is None else round(t_scipy, 3),
              "ratio_to_scipy_uniform_filter": None if t_scipy is None else round(t / t_scipy, 1),
              "peak_traced_mb": round(peak / 2 ** 20, 1),
              "volume_mb": round(values.nbytes / 2 ** 20, 1),
              "boundary_fraction": round(float(res.boundary.mean()), 4)})


def main():
    if "--speed-only" not in sys.argv:
        accuracy_records()
    grid, _, _ = phantom.nested_spheres(shape=(256, 256, 161), noise=5.0)
    timed("nested spheres 256x256x161", grid)
    ibsi = os.path.join(SHARED, "ibsi_sts001_petct_mr", "dicom", "CT", "image")
    if os.path.isdir(ibsi):
        timed("ibsi_sts001 CT", loaders.load_volume(ibsi, "ct")[0])
    head = os.path.join(SHARED, "vtk_headsq_ct", "headsq", "quarter.nhdr")
    if os.path.isfile(head):
        timed("vtk_headsq CT", loaders.load_volume(head, "ct")[0])
    torso = phantom.torso_phantom((512, 512, 300))
    devices = ("gpu",) if "--no-numpy-whole-body" in sys.argv else None
    timed("torso CT 512x512x300 (whole-body)", torso, methods=("region",), devices=devices)


if __name__ == "__main__":
    main()
