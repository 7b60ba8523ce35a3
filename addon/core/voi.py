"""VOI measurements of a segment: SUVmax, SUVmean, SUVsd, SUVpeak, MTV, TLG, CT HU, volume.

Rules (shown to the user beside the numbers, RULES below):
- A voxel of an image belongs to the VOI when its centre falls in a mask voxel that is at
  least half inside (segments.INSIDE_FRACTION). When the mask shares the image's lattice
  that is the mask voxel itself; otherwise the mask voxel under the image voxel's centre
  (nearest neighbour: the mask is looked up, the image is never resampled).
- SUVpeak: the highest mean SUV in a 1.0 cm^3 sphere (radius 6.20 mm) centred on a VOI
  voxel (PERCIST 1.0, Wahl et al. 2009; QIBA FDG-PET profile). Each PET voxel weighs by
  the fraction of it inside the sphere (4^3 sub-samples); the sphere may reach past the
  VOI, not past the image.
- MTV: the VOI's voxels at or above a threshold, absolute (SUV 2.5 by default) and
  relative (41% of SUVmax by default); TLG = SUVmean of those voxels x MTV (ml).
- Standard deviations are of the population (divide by n).
"""
from __future__ import annotations

import numpy as np

from .grid import Grid
from .segments import INSIDE_FRACTION, Segment, centroid_mm, voxel_volume_ml

SUVPEAK_VOLUME_ML = 1.0
SUVPEAK_RADIUS_MM = (3.0 * SUVPEAK_VOLUME_ML * 1e3 / (4.0 * np.pi)) ** (1.0 / 3.0)
MTV_SUV_DEFAULT = 2.5
MTV_FRACTION_DEFAULT = 0.41
SUBSAMPLES = 4

RULES = ("VOI: image voxels whose centre lies in a mask voxel >= 50% inside; "
         "SUVpeak: max mean in a 1 cm3 sphere (r 6.20 mm) centred on a VOI voxel, partial-voxel weights; "
         "MTV: VOI voxels >= the threshold; TLG = SUVmean(MTV) x MTV; SD of the population")


def voi_mask(image: Grid, mask: Grid) -> np.ndarray:
    """Boolean VOI on the image's lattice (rule above): direct when the lattices agree,
    else the mask voxel under each image voxel centre."""
    inside = mask.values >= INSIDE_FRACTION
    shift = _lattice_shift(image, mask)
    out = np.zeros(image.shape, bool)
    if shift is not None:
        lo = np.maximum(shift, 0)
        hi = np.minimum(shift + np.array(mask.shape), image.shape)
        if np.all(hi > lo):
            src = inside[lo[0] - shift[0]:hi[0] - shift[0], lo[1] - shift[1]:hi[1] - shift[1],
                         lo[2] - shift[2]:hi[2] - shift[2]]
            out[lo[0]:hi[0], lo[1]:hi[1], lo[2]:hi[2]] = src
        return out
    # Image voxels within the mask's box (its corners grown by half a voxel), then a lookup.
    corners = image.world_to_index(mask.corners_world(0.5))
    lo = np.maximum(np.floor(corners.min(axis=0)).astype(int), 0)
    hi = np.minimum(np.ceil(corners.max(axis=0)).astype(int) + 1, image.shape)
    if np.any(hi <= lo):
        return out
    axes = [np.arange(a, b) for a, b in zip(lo, hi)]
    ijk = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    q = np.rint(mask.world_to_index(image.index_to_world(ijk))).astype(np.int64)
    ok = np.all((q >= 0) & (q < np.array(mask.shape)), axis=1)
    hit = np.zeros(len(ijk), bool)
    hit[ok] = inside[q[ok, 0], q[ok, 1], q[ok, 2]]
    out[tuple(ijk[hit].T)] = True
    return out


def _lattice_shift(image: Grid, mask: Grid):
    """The whole-voxel index offset of the mask in the image, when both share one lattice
    (same axes, origins a whole number of voxels apart); else None."""
    if not np.allclose(image.affine[:3, :3], mask.affine[:3, :3], rtol=1e-6, atol=1e-9):
        return None
    offset = np.linalg.solve(image.affine[:3, :3], mask.affine[:3, 3] - image.affine[:3, 3])
    rounded = np.rint(offset)
    if np.abs(offset - rounded).max() > 1e-3:
        return None
    return rounded.astype(int)


def sphere_kernel(grid: Grid, radius_mm: float = SUVPEAK_RADIUS_MM) -> tuple[np.ndarray, np.ndarray]:
    """Index offsets and weights (summing to 1) of a sphere on the grid's lattice, each voxel
    weighted by the fraction of it inside (SUBSAMPLES^3 points per voxel)."""
    axes_mm = grid.affine[:3, :3] * 1e3
    reach = np.ceil(radius_mm / np.linalg.norm(axes_mm, axis=0) + 1).astype(int)
    offsets = np.stack(np.meshgrid(*[np.arange(-r, r + 1) for r in reach], indexing="ij"), -1).reshape(-1, 3)
    sub = (np.arange(SUBSAMPLES) + 0.5) / SUBSAMPLES - 0.5
    subs = np.stack(np.meshgrid(sub, sub, sub, indexing="ij"), -1).reshape(-1, 3)
    points = (offsets[:, None, :] + subs[None, :, :]) @ axes_mm.T     # (offsets, subsamples, 3) mm
    weights = (np.linalg.norm(points, axis=-1) <= radius_mm).mean(axis=1)
    keep = weights > 0
    return offsets[keep], weights[keep] / weights[keep].sum()


def suv_peak(suv: np.ndarray, voi: np.ndarray, pet: Grid) -> tuple[float, np.ndarray]:
    """SUVpeak (rule above) and the index of the sphere's centre. Voxels of the sphere past
    the image's edge are left out and the rest renormalised. The sphere means over the VOI's
    box come from one FFT convolution (cost ~ the box's voxels, whatever the sphere holds),
    the image and its inside-indicator convolved alike for the renormalisation."""
    offsets, weights = sphere_kernel(pet)
    reach = np.abs(offsets).max(axis=0)
    centres = np.argwhere(voi)
    lo, hi = centres.min(axis=0) - reach, centres.max(axis=0) + reach + 1
    shape = tuple(int(n) for n in hi - lo)
    values = np.zeros(shape)
    inside = np.zeros(shape)
    src = tuple(slice(max(a, 0), min(b, n)) for a, b, n in zip(lo, hi, suv.shape))
    dst = tuple(slice(s.start - a, s.stop - a) for s, a in zip(src, lo))
    values[dst] = suv[src]
    inside[dst] = 1.0
    kernel = np.zeros(shape)
    kernel[tuple((-offsets % shape).T)] = weights     # correlation: the kernel mirrored
    axes = tuple(range(len(shape)))   # numpy 2 asks for the axes where the shape is given
    k_hat = np.fft.rfftn(kernel, shape, axes)
    total = np.fft.irfftn(np.fft.rfftn(values, shape, axes) * k_hat, shape, axes)
    weight_in = np.fft.irfftn(np.fft.rfftn(inside, shape, axes) * k_hat, shape, axes)
    local = centres - lo
    means = total[tuple(local.T)] / weight_in[tuple(local.T)]
    best = int(np.argmax(means))
    return float(means[best]), centres[best]


def _population(values: np.ndarray) -> dict:
    return {"mean": float(values.mean()), "sd": float(values.std()), "min": float(values.min()),
            "max": float(values.max())}


def measure(segment: Segment, pet: Grid | None, ct: Grid | None, mtv_suv: float = MTV_SUV_DEFAULT,
            mtv_fraction: float = MTV_FRACTION_DEFAULT) -> dict:
    """The segment's measurements as a flat record (units in the keys)."""
    mask = segment.mask
    record = {"segment": segment.name, "source": segment.source, "label": segment.label,
              "volume_ml": round(segment.volume_ml, 4), "mask_voxels": segment.voxels,
              "centroid_mm": [round(float(c), 2) for c in centroid_mm(mask)]}
    if pet is not None:
        record.update(_pet_measures(segment, pet, mtv_suv, mtv_fraction))
    if ct is not None:
        voi = voi_mask(ct, mask)
        if voi.any():
            hu = _population(ct.sanitized()[voi].astype(np.float64))
            record.update({"hu_mean": hu["mean"], "hu_sd": hu["sd"], "hu_min": hu["min"], "hu_max": hu["max"],
                           "ct_voxels": int(voi.sum())})
    return record


def _pet_measures(segment: Segment, pet: Grid, mtv_suv: float, mtv_fraction: float) -> dict:
    voi = voi_mask(pet, segment.mask)
    if not voi.any():
        return {"pet_voxels": 0, "pet_note": "the segment covers no PET voxel centre"}
    suv_all = pet.sanitized()
    suv = suv_all[voi].astype(np.float64)
    stats = _population(suv)
    peak, peak_ijk = suv_peak(suv_all, voi, pet)
    voxel_ml = voxel_volume_ml(pet)
    out = {"pet_units": pet.units, "pet_voxels": int(voi.sum()), "pet_volume_ml": float(voi.sum() * voxel_ml),
           "suv_max": stats["max"], "suv_mean": stats["mean"], "suv_sd": stats["sd"], "suv_min": stats["min"],
           "suv_peak": peak, "suv_peak_centre_mm": [round(float(c), 2) for c in pet.index_to_world(peak_ijk) * 1e3]}
    for key, threshold in (("abs", mtv_suv), ("rel", mtv_fraction * stats["max"])):
        hot = suv >= threshold
        mtv_ml = float(hot.sum() * voxel_ml)
        mean_hot = float(suv[hot].mean()) if hot.any() else 0.0
        out[f"mtv_{key}_threshold_suv"] = float(threshold)
        out[f"mtv_{key}_ml"] = mtv_ml
        out[f"tlg_{key}"] = mean_hot * mtv_ml
    out["mtv_rule"] = f"SUV >= {mtv_suv:g} (abs); >= {mtv_fraction * 100:g}% of SUVmax (rel)"
    return out


def rounded(record: dict, digits: int = 4) -> dict:
    """A record with floats rounded for display and files (the computation keeps doubles)."""
    return {k: (round(v, digits) if isinstance(v, float) else v) for k, v in record.items()}
