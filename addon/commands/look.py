"""The study's look from the command line: shipped presets, lookup tables, windows, the fusion,
the MR's share, the projection and a named view. `render` and `animate` take them for one run
(the .blend is not written); `look FILE.blend ... [--out FILE.blend]` writes them into the
study (a verified save). Everything is checked before anything changes: a bad name or value is
one line and the study stays as it was."""
from __future__ import annotations

import math
import os
import shutil
from dataclasses import dataclass, field

import bpy

from ..core import presets, safe_write
from ..host import bundled
from ..core import locks
from ..core.errors import InputError
from ..core.limits import printable
from ..core.modality import BY_KEY, KEYS
from ..core import slicing
from ..core.slicing import VIEWS
from ..core.transfer import LUTS, PROJECTIONS
from ..core import vdb
from ..scene import study
from .importing import open_blend
from .outputs import check_study_outputs, study_inputs
from ..scene import render_settings


@dataclass
class Look:
    presets: list = field(default_factory=list)    # (modality key, shipped preset name)
    luts: list = field(default_factory=list)       # (modality key, LUT name)
    windows: list = field(default_factory=list)    # (modality key, low, high) in the modality's units
    fusion_ratio: float | None = None
    mr_weight: float | None = None
    projection: str | None = None
    view: str | None = None                        # a named view (core/slicing.VIEWS); `look` only

    def is_empty(self) -> bool:
        return not (self.presets or self.luts or self.windows or self.view) and all(
            v is None for v in (self.fusion_ratio, self.mr_weight, self.projection))


def _modality(obj, key: str, flag: str) -> str:
    if key not in KEYS:
        raise InputError(f"{flag}: {printable(key)} is no modality; choose one of {', '.join(KEYS)}")
    if not obj.petct.has(key):
        raise InputError(f"{flag}: the study has no {BY_KEY[key].label} grid")
    return key


def _share(value, flag: str) -> float:
    if value is not None and not (math.isfinite(value) and 0.0 <= value <= 1.0):
        raise InputError(f"{flag} must be between 0 and 1, got {value:g}")
    return value


def check(look: Look, obj):
    """Raise InputError for the first override the study cannot take (nothing is changed)."""
    for key, name in look.presets:
        _modality(obj, key, "--preset")
        shipped = presets.SHIPPED.get(key, {})
        if name not in shipped:
            known = ", ".join(shipped) or "none are shipped"
            raise InputError(f"--preset: no {BY_KEY[key].label} preset named {printable(name)} ({known})")
    for key, name in look.luts:
        _modality(obj, key, "--lut")
        if name not in LUTS:
            raise InputError(f"--lut: unknown lookup table {printable(name)}; choose one of {', '.join(LUTS)}")
    for key, low, high in look.windows:
        _modality(obj, key, "--window")
        if not (math.isfinite(low) and math.isfinite(high) and low < high):
            raise InputError(f"--window {key}: LOW must be below HIGH, both finite (in {BY_KEY[key].units}); "
                             f"got {low:g} {high:g}")
    _share(look.fusion_ratio, "--fusion-ratio")
    _share(look.mr_weight, "--mr-weight")
    if look.mr_weight is not None:
        _modality(obj, "mr", "--mr-weight")
    if look.projection is not None and look.projection not in PROJECTIONS:
        raise InputError(f"--projection: choose one of {', '.join(PROJECTIONS)}")
    if look.view is not None and look.view not in ("camera", *VIEWS):
        raise InputError(f"--view: choose one of camera, {', '.join(VIEWS)}")


def apply(look: Look, scene, obj):
    """check, then set the study's properties (presets first, then the LUTs and windows over
    them) and, for a named view, the scene camera."""
    check(look, obj)
    p = obj.petct
    for key, name in look.presets:
        getattr(p, key).set_style(presets.preset(name)[1])
    for key, name in look.luts:
        getattr(p, key).lut = name
    for key, low, high in look.windows:
        getattr(p, key).window_lo, getattr(p, key).window_hi = low, high
    if look.fusion_ratio is not None:
        p.fusion_ratio = look.fusion_ratio
    if look.mr_weight is not None:
        p.mr_weight = look.mr_weight
    if look.projection is not None:
        p.projection = look.projection
    if look.view not in (None, "camera"):
        view_camera(scene, look.view, None, None)
    obj.update_tag()


def look_file(blend: str, look: Look, out_blend: str | None = None) -> dict:
    """_look_file under the study's lock: one writer per study (core/locks)."""
    with locks.study_lock(out_blend or blend):
        return _look_file(blend=blend, look=look, out_blend=out_blend)


def _look_file(blend: str, look: Look, out_blend: str | None = None) -> dict:
    """Write the look into the study: in place, or as a new .blend with its own copy of the
    study's VDB beside it (a study never points into another study's folder)."""
    if look.is_empty():
        raise InputError("look: give at least one of --preset, --lut, --window, --fusion-ratio, --mr-weight, "
                         "--projection, --view")
    bundled.ensure_bundled_modules("openvdb")
    scene = open_blend(blend)
    obj = study.find_study(scene)
    in_place = out_blend is None or safe_write.same_file(out_blend, blend)
    out_blend, vdb_out = check_study_outputs(out_blend or blend, [os.path.abspath(blend), *study_inputs(obj)],
                                             in_place)
    check(look, obj)
    if not in_place:
        source = os.path.abspath(bpy.path.abspath(obj.data.filepath))
        with safe_write.replacing(vdb_out, _check_vdb, "study's VDB") as tmp:
            shutil.copyfile(source, tmp)
        obj.data.filepath = vdb_out
    apply(look, scene, obj)
    study.save_blend(out_blend)
    p = obj.petct
    return {"blend": out_blend, "projection": p.projection, "fusion_ratio": round(p.fusion_ratio, 6),
            **{key: {"lut": getattr(p, key).lut, "window": [getattr(p, key).window_lo, getattr(p, key).window_hi]}
               for key in p.styled_keys()}}


def view_camera(scene, view: str | None, fit: str | None, size):
    """Set the scene camera (this run only: the .blend is not saved) to a named orthographic
    view (core/slicing.VIEWS) framing the study, or with `fit` one pixel per voxel of that
    modality's grid; returns the size to render at."""
    if fit is not None and size is not None:
        raise InputError("--size is refused with --fit: the size is the grid's, one pixel per voxel")
    if view in (None, "camera"):
        if fit is not None:
            raise InputError("--fit frames a named view: give --view anterior, posterior, left, right, superior "
                             "or inferior")
        return size
    obj = study.find_study(scene)
    if fit is not None:
        cam = slicing.fit_camera(study.require_grid(study.study_grids(obj), fit), view)
    else:
        lo, hi = study.world_box([obj])
        cam = slicing.orthogonal_camera(lo, hi, view, *(size or render_settings.render_size(scene)))
    study.set_camera_model(scene, cam)
    return (cam.width, cam.height)


def set_slab(scene, obj, thickness_mm: float, centre_mm=None):
    """Keep only a slab `thickness_mm` thick across the view, its middle at `centre_mm` (patient
    mm, LPS; default the study's centre), for this run: the box clip along the study's axis that
    the camera looks along, intersected with the cut already set. The camera (after --view) must
    look along one of the study's axes."""
    import numpy as np
    from ..core.clipping import object_box
    if not (math.isfinite(thickness_mm) and thickness_mm > 0):
        raise InputError(f"--slab must be a positive thickness in mm, got {thickness_mm:g}")
    box = object_box(obj.petct.index_maps())
    if box is None:
        raise InputError("the study has no image grid to cut a slab from")
    lo, hi = box
    to_object = np.linalg.inv(np.array(obj.matrix_world))
    forward = to_object[:3, :3] @ -np.array(scene.camera.matrix_world)[:3, 2]
    forward = forward / np.linalg.norm(forward)
    axis = int(np.argmax(np.abs(forward)))
    if abs(forward[axis]) < 1.0 - 1e-6:
        raise InputError("--slab needs a view along the study's axes: give --view anterior, posterior, left, "
                         "right, superior or inferior")
    centre = (lo + hi) / 2 if centre_mm is None else np.asarray(centre_mm, float)
    if centre.shape != (3,) or not np.isfinite(centre).all():
        raise InputError("--slab-centre takes three finite coordinates in mm")
    size = hi[axis] - lo[axis]
    if size <= 0:
        raise InputError("the study is one voxel thick along the view: there is no slab to cut")
    a = (centre[axis] - thickness_mm / 2 - lo[axis]) / size
    b = (centre[axis] + thickness_mm / 2 - lo[axis]) / size
    if b < 0.0 or a > 1.0:
        raise InputError(f"the slab at {centre[axis]:g} mm lies outside the study along the view "
                         f"({lo[axis]:g} to {hi[axis]:g} mm)")
    p = obj.petct
    clip_min, clip_max = list(p.clip_min), list(p.clip_max)
    clip_min[axis], clip_max[axis] = max(clip_min[axis], max(a, 0.0)), min(clip_max[axis], min(b, 1.0))
    p.clip_min, p.clip_max = clip_min, clip_max


def _check_vdb(path: str):
    if not vdb.is_project_vdb(path):
        raise ValueError("the copied VDB is not the study's")
