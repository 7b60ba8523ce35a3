"""The reference's projections on a real study (IBSI STS-001 PET/CT), timed side by side with
the composite render of the same camera in one run, as the image grows (the cost curve):
PET-only MIP, MinIP and mean along the patient's front-to-back axis (orthographic, the
anterior view), the fused CT+PET MIP, and the composite baseline. The step is the contract's
(a quarter of the smallest spacing of the grids sampled)."""
import os

import numpy as np

from petct_fusion.addon.core import loaders, reference
from petct_fusion.addon.core.camera import CameraModel
from petct_fusion.addon.core.presets import default_params
from petct_fusion.addon.core.records import emit, median_seconds

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
IBSI = os.path.join(os.path.dirname(ROOT), "shared", "data", "ibsi_sts001_petct_mr", "dicom")
SIZES = (32, 64, 128)


def anterior_camera(grids, size: int) -> CameraModel:
    """Orthographic, looking along +Y (posterior) through the study's box, square image."""
    corners = np.concatenate([g.corners_world() for g in grids])
    lo, hi = corners.min(axis=0), corners.max(axis=0)
    centre = (lo + hi) / 2
    pose = np.array([[1, 0, 0, centre[0]], [0, 0, -1, lo[1] - 0.1], [0, 1, 0, centre[2]], [0, 0, 0, 1]], float)
    scale = float(max(hi[0] - lo[0], hi[2] - lo[2])) * 1.05
    return CameraModel(pose, size, size, "ORTHO", ortho_scale=scale, clip_start=1e-3,
                       clip_end=float(hi[1] - lo[1]) + 0.2)


def main():
    ct, _ = loaders.load_volume(os.path.join(IBSI, "CT", "image"), "ct")
    pet, _ = loaders.load_volume(os.path.join(IBSI, "PET", "image"), "pet")
    grids = {"ct": ct, "pet": pet}
    for size in SIZES:
        cam = anterior_camera([ct, pet], size)
        base = default_params()
        t_composite, _ = median_seconds(lambda: reference.render(grids, base, cam), repeats=1)
        cases = [("pet mip", 1.0, "mip"), ("pet minip", 1.0, "minip"), ("pet mean", 1.0, "mean"),
                 ("fused mip", base.ratio, "mip")]
        for name, ratio, projection in cases:
            params = default_params()
            params.ratio, params.projection = ratio, projection
            seconds, image = median_seconds(lambda: reference.render(grids, params, cam), repeats=1)
            emit({"bench": "projections", "case": f"IBSI STS-001 {name}, anterior, {size}x{size}",
                  "size": size, "projection": projection, "seconds": round(seconds, 3),
                  "composite_seconds": round(t_composite, 3), "ratio_to_composite": round(seconds / t_composite, 3),
                  "finite": bool(np.isfinite(image).all())})


if __name__ == "__main__":
    main()
