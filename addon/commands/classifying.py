"""Classify and denoise: LH classification and the denoisers over a study's grids, their results
stored in the study's VDB."""
from __future__ import annotations

import os
import time

import bpy
import numpy as np

from ..scene import study
from ..core import imageio
from ..core import locks
from ..core.errors import InputError
from .importing import open_blend
from .outputs import check_study_outputs, study_inputs
from ..core import safe_write
from ..render import lh_gpu
from ..core.lh import METHODS
from ..core import lh, lh_histogram
from ...nodes.material import build_study_material
from ..core import vdb
from ..core import denoise


def classify_study(blend: str, out_blend: str | None = None, method: str = "region",
                   modality: str = "ct", groups: int = 1, progress=None, device: str = "auto") -> dict:
    """_classify_study under the study's lock: one writer per study (core/locks)."""
    with locks.study_lock(out_blend or blend):
        return _classify_study(blend=blend, out_blend=out_blend, method=method, modality=modality, groups=groups, progress=progress, device=device)


def _classify_study(blend: str, out_blend: str | None = None, method: str = "region",
                   modality: str = "ct", groups: int = 1, progress=None, device: str = "auto") -> dict:
    """LH-classify one modality of the study in `blend` and save it as `out_blend` (default:
    in place); see classify_object. The input's own VDB is never changed when out differs."""
    scene = open_blend(blend)
    obj = study.find_study(scene)
    in_place = out_blend is None or safe_write.same_file(out_blend, blend)
    inputs = [os.path.abspath(blend), *study_inputs(obj)]
    out_blend, vdb_out = check_study_outputs(out_blend or blend, inputs, in_place)
    image_path = safe_write.check_sibling(f"{os.path.splitext(out_blend)[0]}_lh_{modality}.png",
                                          safe_write.is_own_png, "LH histogram image", inputs)
    record = classify_object(obj, method, modality, groups, vdb_out, image_path, progress, device)
    study.save_blend(out_blend)
    return {"blend": out_blend, **record}


def classify_object(obj, method: str, modality: str, groups: int, vdb_out: str, image_path: str,
                    progress=None, device: str = "auto") -> dict:
    """Classify one modality of a study object and apply the result (classify_grids, then
    apply_classification); see those. Nothing changes on failure or cancel."""
    grid = lh_input_grid(study.study_grids(obj), method, modality)
    tracker, _ = lh_gpu.tracker(device)
    computed = classify_grids(grid, method, groups, progress, tracker)
    return apply_classification(obj, modality, method, computed, vdb_out, image_path)


def lh_source_grid(grids: dict, modality: str):
    """What classification reads: the denoised grid when the study has one
    (denoising comes before classification), else the modality's own."""
    return grids.get(modality + DENOISED_SUFFIX, grids[modality])


def lh_input_grid(grids: dict, method: str, modality: str):
    """The grid LH classification reads (lh_source_grid), after checking the request."""
    if method not in METHODS:
        raise InputError(f"unknown LH method {method!r}; choose one of {', '.join(METHODS)}")
    study.require_grid(grids, modality)
    return lh_source_grid(grids, modality)


def classify_grids(grid, method: str, groups: int = 1, progress=None, tracker=None):
    """The bpy-free part (safe in a worker thread; a GPU tracker hands its work to the main
    thread): FL/FH, the proposal and the histogram. The result records where it tracked."""
    result = lh.classify(grid, lh.LHSettings(method=method), progress, tracker)
    regions = lh_histogram.propose(result)
    groups = max(1, groups)   # a depth volume (the size of the CT) only where it groups
    hist = lh_histogram.histogram(result, bins=256, depth=lh_histogram.depth_mm(grid) if groups > 1 else None, groups=groups)
    return result, regions, hist


def apply_classification(obj, modality: str, method: str, computed, vdb_out: str, image_path: str) -> dict:
    """FL and FH become grids `<modality>_fl` / `<modality>_fh` written with every stored
    grid to vdb_out (temporary name, then rename; the original grids are kept), the log LH
    histogram with the proposed regions goes to image_path, and the proposal (a 2D TF the
    user can edit) becomes the study's LH regions, switched on. Files first, then the
    scene: a failed write changes nothing."""
    import json

    result, regions, hist = computed
    src = vdb.read_vdb(bpy.path.abspath(obj.data.filepath), [modality])[modality]
    new = {f"{modality}_{suffix}": type(src)(values, src.affine, src.modality, src.units, src.background,
                                             src.empty_below, {"lh_method": method, "lh_of": modality})
           for suffix, values in (("fl", result.fl), ("fh", result.fh))}
    imageio_write_histogram(hist, regions, image_path)
    vdb_out = study.add_grids(obj, new, vdb_out)
    obj.petct.lh_record = json.dumps({"modality": modality, "method": method,
                                  "thresholds": result.thresholds, "tracked_on": result.tracked_on,
                                  "regions": [r.__dict__ for r in regions]})
    set_lh_regions(obj, modality, regions)
    build_study_material(obj)
    return {"vdb": vdb_out, "histogram": image_path, "method": method,
            "modality": modality, "boundary_fraction": round(float(result.boundary.mean()), 4),
            "tracked_on": result.tracked_on,
            "regions": [{"kind": r.kind, "fl": [round(v, 2) for v in r.fl], "fh": [round(v, 2) for v in r.fh],
                         "voxels": r.voxels} for r in regions]}


def set_lh_regions(obj, modality: str, regions, enabled: bool = True):
    """The proposal as the study's editable LH regions (core.lh_histogram.Region -> property items)."""
    props = obj.petct
    props.lh_modality = modality
    props.lh_regions.clear()
    for r in regions:
        item = props.lh_regions.add()
        item.kind = r.kind
        item.fl_lo, item.fl_hi = r.fl
        item.fh_lo, item.fh_hi = r.fh
        item.colour = r.colour
        item.opacity = r.opacity
        item.voxels = int(min(r.voxels, 2 ** 31 - 1))
    props.lh_enabled = enabled and bool(regions)


DENOISED_SUFFIX = "_denoised"


def denoise_study(blend: str, out_blend: str | None = None, method: str = "mlp", modality: str = "ct",
                  noise_sd: float | None = None, progress=None) -> dict:
    """_denoise_study under the study's lock: one writer per study (core/locks)."""
    with locks.study_lock(out_blend or blend):
        return _denoise_study(blend=blend, out_blend=out_blend, method=method, modality=modality, noise_sd=noise_sd, progress=progress)


def _denoise_study(blend: str, out_blend: str | None = None, method: str = "mlp", modality: str = "ct",
                  noise_sd: float | None = None, progress=None) -> dict:
    """Add `<modality>_denoised` to the study in `blend`, saved as `out_blend` (default: in
    place); the original grid stays. See denoise_object."""
    scene = open_blend(blend)
    obj = study.find_study(scene)
    in_place = out_blend is None or safe_write.same_file(out_blend, blend)
    out_blend, vdb_out = check_study_outputs(out_blend or blend, [os.path.abspath(blend), *study_inputs(obj)],
                                             in_place)
    record = denoise_object(obj, method, modality, noise_sd, vdb_out, progress)
    study.save_blend(out_blend)
    return {"blend": out_blend, **record}


def denoise_grid(grid, method: str, noise_sd: float | None = None, progress=None):
    """The bpy-free part (safe in a worker thread): the denoised values and the noise sd used."""
    if method not in denoise.METHODS:
        raise InputError(f"unknown denoising method {method!r}; choose one of {', '.join(denoise.METHODS)}")
    sd = noise_sd if noise_sd is not None else denoise.estimate_noise_sd(grid.sanitized())
    settings = denoise.DenoiseSettings(method=method, noise_sd=sd)
    try:
        values = denoise.denoise(grid.values, grid.spacing_mm, settings, progress)
    except ValueError as e:   # scikit-image missing, bad settings: the user's to fix
        raise InputError(str(e)) from e
    return values, sd


def denoise_object(obj, method: str, modality: str, noise_sd, vdb_out: str, progress=None) -> dict:
    """Denoise one modality of a study object and add it as a grid (apply_denoised)."""
    grid = study.require_grid(study.study_grids(obj), modality)
    t = time.perf_counter()
    values, sd = denoise_grid(grid, method, noise_sd, progress)
    return apply_denoised(obj, modality, method, values, sd, vdb_out, time.perf_counter() - t)


def apply_denoised(obj, modality: str, method: str, values, noise_sd: float, vdb_out: str,
                   seconds: float = 0.0) -> dict:
    """Every stored grid plus `<modality>_denoised` (replacing an older one) to vdb_out,
    temporary name then rename; the study object then reads the new file."""
    src = vdb.read_vdb(bpy.path.abspath(obj.data.filepath), [modality])[modality]
    name = modality + DENOISED_SUFFIX
    vdb_out = study.add_grids(obj, {name: type(src)(values, src.affine, src.modality, src.units, src.background, src.empty_below,
                                    {"denoised_by": method, "noise_sd": float(noise_sd), "denoised_of": modality})},
              vdb_out)
    return {"vdb": vdb_out, "grid": name, "method": method, "modality": modality,
            "noise_sd": round(float(noise_sd), 4), "seconds": round(seconds, 2)}


def imageio_write_histogram(hist, regions, path: str):
    """The log LH histogram (FL right, FH up) with each proposed region's outline in its colour."""
    img = np.repeat(lh_histogram.log_image(hist)[..., None], 3, axis=2)
    bins = img.shape[0]
    lo, hi = float(hist.edges[0]), float(hist.edges[-1])

    def px(v):
        return int(np.clip((v - lo) / (hi - lo) * (bins - 1), 0, bins - 1))
    for r in regions:
        c0, c1 = px(r.fl[0]), px(r.fl[1])
        r0, r1 = bins - 1 - px(r.fh[1]), bins - 1 - px(r.fh[0])
        colour = np.array(r.colour)
        img[r0:r1 + 1, [c0, c1]] = colour
        img[[r0, r1], c0:c1 + 1] = colour
    imageio.write_png(img, path)
