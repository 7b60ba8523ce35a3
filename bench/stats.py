"""VOI measurements against SimpleITK's LabelStatisticsImageFilter on the same
voxels, timed side by side in one run: the IBSI GTV (PET and CT, from their NIfTI images
and masks), and spheres of growing radius in a synthetic PET (the cost curve as the VOI
grows). `ours_seconds` is the whole record (SUVpeak, MTV, TLG included); `ours_basic_seconds`
the statistics SimpleITK computes too (max, mean, sd, count; SimpleITK timed on images built
beforehand, ours including the mask lookup); RTSTRUCT rasterisation timed
on the GTV's contours. Needs SimpleITK (requirements/latest.txt)."""
import os
import time

import numpy as np

from petct_fusion.addon.core import segments, volume_files, voi
from petct_fusion.addon.core.grid import Grid, scaled_affine
from petct_fusion.addon.core.records import emit, median_seconds

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
IBSI = os.path.join(os.path.dirname(ROOT), "shared", "data", "ibsi_sts001_petct_mr")


def sitk_images(values: np.ndarray, mask: np.ndarray, spacing_mm):
    """SimpleITK images of arrays indexed [i, j, k] (it takes [k, j, i]); not timed."""
    import SimpleITK as sitk
    img = sitk.GetImageFromArray(np.ascontiguousarray(values.transpose(2, 1, 0)).astype(np.float64))
    lab = sitk.GetImageFromArray(np.ascontiguousarray(mask.transpose(2, 1, 0)).astype(np.uint8))
    for im in (img, lab):
        im.SetSpacing(tuple(float(s) for s in spacing_mm))
    return img, lab


def sitk_stats(img, lab):
    import SimpleITK as sitk
    f = sitk.LabelStatisticsImageFilter()
    f.Execute(img, lab)
    return {"max": f.GetMaximum(1), "mean": f.GetMean(1), "count": f.GetCount(1)}


def basic(values: np.ndarray, voi_mask: np.ndarray):
    v = values[voi_mask].astype(np.float64)
    return {"max": float(v.max()), "mean": float(v.mean()), "sd": float(v.std()), "count": int(v.size)}


def compare(case: str, image: Grid, seg: segments.Segment, kind: str):
    pet, ct = (image, None) if kind == "PET" else (None, image)
    t_ours, record = median_seconds(lambda: voi.measure(seg, pet, ct), repeats=3)
    values = image.sanitized()

    def ours_basic():
        return basic(values, voi.voi_mask(image, seg.mask))
    t_basic, mine = median_seconds(ours_basic, repeats=3)
    mask_on_image = voi.voi_mask(image, seg.mask)
    images = sitk_images(values, mask_on_image, image.spacing_mm)
    t_sitk, theirs = median_seconds(lambda: sitk_stats(*images), repeats=3)
    emit({"bench": "stats", "case": case, "voxels": int(mask_on_image.sum()),
          "ours_seconds": round(t_ours, 5), "ours_basic_seconds": round(t_basic, 5),
          "simpleitk_seconds": round(t_sitk, 5), "ratio_basic_vs_simpleitk": round(t_basic / t_sitk, 3),
          "ratio_full_vs_simpleitk": round(t_ours / t_sitk, 3),
          "max_abs_diff_max": abs(mine["max"] - theirs["max"]), "max_abs_diff_mean": abs(mine["mean"] - theirs["mean"]),
          "count_equal": mine["count"] == theirs["count"],
          "suv_peak": round(record.get("suv_peak", float("nan")), 4)})


def ibsi():
    nifti = os.path.join(IBSI, "nifti")
    for kind, name in (("PET", "PET"), ("CT", "CT")):
        image, _ = volume_files.load_nifti(os.path.join(nifti, f"{name}_image.nii.gz"), "pet" if kind == "PET" else "ct")
        (seg,), _ = segments.load_segmentation(os.path.join(nifti, f"{name}_mask.nii.gz"), image)
        compare(f"IBSI sts001 GTV on the {kind} (NIfTI image and mask)", image, seg, kind)
    from petct_fusion.addon.core import loaders
    ct, _ = loaders.load_volume(os.path.join(IBSI, "dicom", "CT", "image"), "ct")
    rs = os.path.join(IBSI, "dicom", "CT", "mask", "RS.dcm")
    t, _ = median_seconds(lambda: segments.load_segmentation(rs, ct), repeats=3)
    t_nii, _ = median_seconds(lambda: segments.load_segmentation(os.path.join(IBSI, "nifti", "CT_mask.nii.gz"), ct),
                              repeats=3)
    emit({"bench": "stats", "case": "IBSI sts001 GTV: RTSTRUCT rasterised on the CT (32 contours) vs its NIfTI mask read",
          "seconds": round(t, 4), "nifti_seconds": round(t_nii, 4), "ratio": round(t / t_nii, 3)})


def spheres():
    """A hot sphere of radius r in a 2 mm PET, the VOI the sphere: the cost as it grows."""
    rng = np.random.default_rng(1)
    for radius_mm in (10, 20, 40, 80):
        n = int(2 * radius_mm / 2) + 20
        axis = (np.arange(n) - n / 2 + 0.5) * 2.0
        x, y, z = np.meshgrid(axis, axis, axis, indexing="ij")
        inside = x ** 2 + y ** 2 + z ** 2 <= radius_mm ** 2
        values = (1.0 + 5.0 * inside + rng.normal(0, 0.3, inside.shape)).astype(np.float32)
        pet = Grid(values, scaled_affine((2.0, 2.0, 2.0)), "pet", "SUVbw", 0.0, 0.05)
        seg = segments.Segment("ball", segments.mask_grid(inside, pet.affine, "ball", (1, 0, 0), "label map", 1),
                               (1, 0, 0), "label map", 1)
        compare(f"sphere r {radius_mm} mm in a 2 mm PET", pet, seg, "PET")


def main():
    t = time.perf_counter()
    if os.path.isdir(IBSI):
        ibsi()
    spheres()
    emit({"bench": "stats", "case": "total", "seconds": round(time.perf_counter() - t, 2)})


if __name__ == "__main__":
    main()
