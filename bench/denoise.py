"""Denoising: PSNR, SSIM and seconds per 512x512 slice for every method in one run, on real
CT slices with Gaussian noise added at two levels, and the effect on LH classification.

    .venv/bin/python bench/denoise.py [--quick]

Slices: the middle axial slice of ibsi_sts001 CT, totalsegmentator_ct and ct_gantry_tilt_ge
(none of them used in training the MLP). The clean slice is clipped to -1000..1000 HU; the
noisy one adds Gaussian noise of sd 25 or 50 HU. PSNR and SSIM (scikit-image metrics) use a
data range of 2000 HU. Seconds are scaled to a 512x512 slice (time x 512^2 / pixels). The
noise sd is given to every method (the same for all). BM3D (the `bm3d` package) is a
benchmark-only baseline when it installs. Prints one JSON record per (slice, level, method)
and per classification case, then writes docs/denoise_psnr_vs_seconds.png.
"""
import os
import sys
import time

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.dirname(ROOT))

from petct_fusion.addon.core import denoise, lh, lh_histogram, loaders, phantom  # noqa: E402
from petct_fusion.addon.core.records import emit  # noqa: E402

SHARED = os.path.join(os.path.dirname(ROOT), "shared", "data")
SLICES = {
    "ibsi_sts001": os.path.join(SHARED, "ibsi_sts001_petct_mr", "dicom", "CT", "image"),
    "totalsegmentator": os.path.join(SHARED, "totalsegmentator_ct", "example_ct_dicom"),
    "gantry_tilt_ge": os.path.join(SHARED, "ct_gantry_tilt_ge", "GE"),
}
LEVELS_HU = (25.0, 50.0)
RANGE_HU = 2000.0


def methods():
    out = list(denoise.METHODS)
    try:
        import bm3d  # noqa: F401
        out.append("bm3d")
    except ImportError:
        print("denoise: bm3d not installed, no BM3D baseline", file=sys.stderr)
    return out


def run_method(method, noisy, sd):
    if method == "bm3d":
        import bm3d
        return bm3d.bm3d(noisy, sigma_psd=sd)
    return denoise.denoise(noisy, settings=denoise.DenoiseSettings(method=method, noise_sd=sd))


def middle_slice(path):
    grid, _ = loaders.load_volume(path, "ct")
    v = grid.sanitized()
    return np.clip(v[:, :, v.shape[2] // 2].astype(np.float64), -1000.0, 1000.0)


def slice_records(all_methods):
    from skimage.metrics import peak_signal_noise_ratio, structural_similarity
    records = []
    for name, path in SLICES.items():
        if not os.path.exists(path):
            continue
        clean = middle_slice(path)
        scale = 512 * 512 / clean.size
        for sd in LEVELS_HU:
            noisy = clean + np.random.default_rng(7).normal(0, sd, clean.shape)
            for method in ["none"] + all_methods:
                t = time.perf_counter()
                out = noisy if method == "none" else run_method(method, noisy, sd)
                seconds = time.perf_counter() - t
                rec = {"bench": "denoise", "case": f"{name}, sd {sd:g} HU: {method}", "slice": name,
                       "shape": list(clean.shape), "noise_sd_hu": sd, "method": method,
                       "psnr_db": round(float(peak_signal_noise_ratio(clean, out, data_range=RANGE_HU)), 2),
                       "ssim": round(float(structural_similarity(clean, out, data_range=RANGE_HU)), 4),
                       "seconds_per_512x512": round(seconds * scale, 3)}
                emit(rec)
                records.append(rec)
    return records


def classification_records(all_methods):
    """LH pair accuracy (gradient criterion) of the nested-spheres phantom, noisy, then
    denoised by each method (noise sd given), against no denoising."""
    for noise in (10.0, 20.0):
        grid, truth, dist = phantom.nested_spheres(n=64, noise=noise, seed=1)
        for method in ["none"] + [m for m in all_methods if m != "bm3d"]:
            g = grid
            t = time.perf_counter()
            if method != "none":
                values = denoise.denoise(grid.values, grid.spacing_mm,
                                         denoise.DenoiseSettings(method=method, noise_sd=noise))
                g = type(grid)(values, grid.affine, grid.modality, grid.units)
            seconds = time.perf_counter() - t
            res = lh.classify(g, lh.LHSettings(method="gradient"))
            emit({"bench": "denoise_lh", "case": f"nested spheres, noise sd {noise:g}: {method}",
                  "noise_sd": noise, "method": method, "denoise_seconds": round(seconds, 2),
                  "pair_accuracy": round(lh_histogram.pair_accuracy(res, truth, dist), 4)})


def plot(records, path):
    try:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        print("denoise: matplotlib missing, no plot", file=sys.stderr)
        return
    fig, ax = plt.subplots(figsize=(7, 4.5), dpi=110)
    for sd, marker in zip(LEVELS_HU, ("o", "s")):
        rows = [r for r in records if r["noise_sd_hu"] == sd and r["method"] != "none"]
        for method in sorted({r["method"] for r in rows}):
            mine = [r for r in rows if r["method"] == method]
            x = np.median([r["seconds_per_512x512"] for r in mine])
            y = np.mean([r["psnr_db"] for r in mine])
            ax.plot(x, y, marker, color=f"C{sorted({r['method'] for r in rows}).index(method)}")
            ax.annotate(f"{method} ({sd:g} HU)", (x, y), fontsize=7, xytext=(3, 3), textcoords="offset points")
        base = np.mean([r["psnr_db"] for r in records if r["noise_sd_hu"] == sd and r["method"] == "none"])
        ax.axhline(base, color="grey", lw=0.8, ls=":" if sd == LEVELS_HU[0] else "--")
    ax.set_xscale("log")
    ax.set_xlabel("seconds per 512x512 slice (this machine, 2 cores)")
    ax.set_ylabel("PSNR (dB, mean over the 3 slices)")
    ax.set_title("Denoising real CT slices: PSNR against time (grey: noisy input)")
    fig.tight_layout()
    fig.savefig(path)


def main():
    all_methods = methods()
    records = slice_records(all_methods)
    if "--quick" not in sys.argv:
        classification_records(all_methods)
    plot(records, os.path.join(ROOT, "docs", "denoise_psnr_vs_seconds.png"))


if __name__ == "__main__":
    main()
