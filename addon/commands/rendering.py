"""Render: a still by any engine of the engine table (refused where this build cannot, or where
it shows nothing the reference shows), a frame of an animation, and the demo."""
from __future__ import annotations

import os
import sys
import time

import bpy
import numpy as np

from ..host import engines
from ..scene import render_settings, study
from ..core import PROG, imageio
from ..core import engines as engine_table
from ..core.errors import InputError
from ..core.modality import BY_KEY
from ..core.transfer import PROJECTIONS
from . import look as look_module
from .importing import import_study, open_blend, write_phantom_dicom
from .outputs import IMAGE_SUFFIXES, study_inputs, write_image
from ...nodes.material import sync_clip
from ..core.camera import AREA_SUPERSAMPLE, PIXELS
from ..core import safe_write

PREVIEW_QUALITIES = ("interactive", "full")


def render_image(scene, engine: str, size=None, samples=None, quality: str = "full", pixels: str = "point",
                 projection: str | None = None) -> tuple[np.ndarray, float]:
    """Render the scene's study with one engine; (linear RGB, seconds). `engine` may be
    "auto" (Cycles where this build renders volume grids, else EEVEE). `quality` is the
    preview's (interactive or full); the other engines ignore it. `pixels`: "point" (each
    pixel the ray through its centre) or "area" (the mean over the pixel's square: Cycles'
    one-pixel box filter, the others camera.AREA_SUPERSAMPLE^2 centres averaged): what a
    picture of an edge sharper than a pixel (an opaque spike's iso-surface) needs. The scene's
    settings are as they were afterwards (render_settings.kept)."""
    with render_settings.kept(scene):
        projection = projection or study.find_study(scene).petct.projection
        return render_frame(scene, engines.resolve(engine, projection)[0], size, samples, quality, pixels,
                            projection)


def render_frame(scene, engine: str, size=None, samples=None, quality: str = "full", pixels: str = "point",
                 projection: str | None = None, background=(0.0, 0.0, 0.0)) -> tuple[np.ndarray, float]:
    """render_image without putting the scene's settings back: the frames of an animation
    render inside one render_settings.kept, so that Cycles keeps its prepared scene from frame to
    frame (an assignment of a setting, even unchanged, makes it prepare the volumes again)."""
    record = engine_table.get(engine)
    obj = study.find_study(scene)
    projection = projection or obj.petct.projection     # None: the study's own
    engine_table.require_projection(engine, projection)
    if quality not in PREVIEW_QUALITIES:
        raise InputError(f"unknown preview quality {quality!r}; choose one of {', '.join(PREVIEW_QUALITIES)}")
    if pixels not in PIXELS:
        raise InputError(f"unknown pixels {pixels!r}; choose one of {', '.join(PIXELS)}")
    for key, style in obj.petct.to_params().styles.items():
        label = BY_KEY[key].label
        for warning in style.spike.warnings():
            print(f"{PROG}: warning: {label} {warning}", file=sys.stderr)
    t = time.perf_counter()
    full_size = tuple(size or render_settings.render_size(scene))
    n = AREA_SUPERSAMPLE if pixels == "area" and not record.pixels_by_filter else 1
    fine = (full_size[0] * n, full_size[1] * n)
    if engine == "reference":
        image = study.render_reference(scene, obj, size=fine, projection=projection, background=background)
    elif engine == "preview":
        from ..render import preview
        image, _ = preview.render_object(scene, obj, fine, quality, obj.petct.preview_bits, projection, background)
    else:
        study.ensure_vdb_convention(obj)
        sync_clip(obj)   # a cut set where no update reached the material (fcurves written by a script)
        image = render_settings.render(scene, engine, fine, samples, pixels)
        check_not_empty(scene, obj, engine, image)
    if n > 1:
        image = image.reshape(full_size[1], n, full_size[0], n, -1).mean(axis=(1, 3))
    return image, time.perf_counter() - t


def _patient_of(obj, folder: str | None, out: str, log) -> dict | None:
    """The source series' patient and study attributes for a DICOM output, only when asked
    (`--keep-patient DIR`, checked against the study's series), said to the user."""
    if folder is None:
        return None
    if not out.lower().endswith(".dcm"):
        raise InputError("--keep-patient is for a DICOM output (--out NAME.dcm)")
    from ..core.dicom_capture import patient_module
    hashes = {g.metadata.get("series_uid_hash") for g in study.study_grids(obj).values()} - {None, ""}
    patient = patient_module(folder, hashes)
    log("the DICOM image carries the source's patient and study attributes (--keep-patient): "
        "keep it where patient data belongs")
    return patient


def check_not_empty(scene, obj, engine: str, image: np.ndarray):
    """An engine's image that is background everywhere while a coarse reference of the same
    view shows the study is an engine failure, not a picture: refuse it."""
    if float(np.abs(image).max()) > 1e-4:
        return
    small = study.render_reference(scene, obj, size=(32, 32), coarse=True)
    if float(small.max()) > 1e-3:
        raise InputError(f"the {engine} image is empty where the reference shows the study: this "
                         f"Blender's {engine} did not render the volume; use --engine preview or "
                         f"{'eevee' if engine == 'cycles' else 'cycles'}")


def render_file(blend: str, out: str, engine: str = engine_table.AUTO, size=None, samples=None,
                quality: str = "full", pixels: str = "point", log=print, projection: str | None = None,
                view: str | None = None, fit: str | None = None, look=None, slab_mm: float | None = None,
                slab_centre_mm=None, keep_patient: str | None = None) -> dict:
    safe_write.check_output(out, IMAGE_SUFFIXES, [blend])
    scene = open_blend(blend)
    obj = study.find_study(scene)
    safe_write.check_output(out, IMAGE_SUFFIXES, study_inputs(obj))
    if look is not None:
        look_module.apply(look, scene, obj)      # this run only: the .blend is not written
    size = look_module.view_camera(scene, view, fit, size)
    if slab_mm is not None:
        look_module.set_slab(scene, obj, slab_mm, slab_centre_mm)
    elif slab_centre_mm is not None:
        raise InputError("--slab-centre places a slab: give --slab MM too")
    projection = projection or study.find_study(scene).petct.projection
    engine, note = engines.resolve(engine, projection)
    if note:
        log(note)
    patient = _patient_of(obj, keep_patient, out, log)
    image, seconds = render_image(scene, engine, size, samples, quality, pixels, projection)
    label = PROJECTIONS[projection][0] if projection in PROJECTIONS else projection
    write_image(image, out, f"PET/CT Fusion {label}, {view or 'camera'} view, {engine}", patient)
    record = {"image": os.path.abspath(out), "engine": engine, "seconds": round(seconds, 3),
              "size": [image.shape[1], image.shape[0]], "pixels": pixels, "projection": projection}
    if engine == "preview":
        record["quality"] = quality
    return record


DEMO_ENGINES = ("cycles", "eevee", "preview")


def demo(out_dir: str = "out/demo", size=(256, 256), samples=64, ct_spacing_mm=(1.0, 1.0, 1.0),
         log=print, engine: str = engine_table.AUTO) -> dict:
    """Phantom -> DICOM -> import -> a render with `engine` and the reference -> RMSE record.
    The default engine is "auto": Cycles where this Blender renders volume grids, else EEVEE."""
    if engine not in engine_table.choices(only=DEMO_ENGINES):
        raise InputError(f"unknown demo engine {engine!r}; choose {', '.join(engine_table.choices(only=DEMO_ENGINES))}")
    engine, note = engines.resolve(engine)
    if note:
        log(note)
    if min(ct_spacing_mm) < DEMO_MIN_SPACING_MM:
        raise InputError(f"the demo phantom's CT spacing must be >= {DEMO_MIN_SPACING_MM} mm "
                         "(finer would need tens of GB)")
    t0 = time.perf_counter()
    out_dir = os.path.abspath(out_dir)
    ct_dir, pet_dir, _ = write_phantom_dicom(os.path.join(out_dir, "dicom"), ct_spacing_mm=ct_spacing_mm)
    blend = os.path.join(out_dir, "phantom.blend")
    imported = import_study(ct_dir, pet_dir, blend, log=log)
    scene = bpy.context.scene
    image, t_engine = render_image(scene, engine, size, samples)
    ref, t_ref = render_image(scene, "reference", size)
    files = {"blend": blend, engine: os.path.join(out_dir, f"fused_{engine}.png"),
             "reference": os.path.join(out_dir, "fused_reference.png")}
    write_image(image, files[engine])
    write_image(ref, files["reference"])
    stats = imageio.compare(image, ref)
    log(f"demo: images and study written to {out_dir} ({os.path.basename(files[engine])}, "
        "fused_reference.png, phantom.blend)")
    record = {"bench": "demo", "case": f"phantom fused, {engine} vs reference",
              "blender": bpy.app.version_string, "engine": engine, "size": list(size),
              "rmse": round(stats["rmse"], 5), "max_abs_error": round(stats["max_abs_error"], 4),
              "psnr_db": round(stats["psnr_db"], 2), f"{engine}_seconds": round(t_engine, 2),
              "reference_seconds": round(t_ref, 2), "total_seconds": round(time.perf_counter() - t0, 1),
              "ct_voxels": imported["grids"]["ct"], "pet_voxels": imported["grids"]["pet"], "files": files}
    if engine == "cycles":
        record["cycles_samples"] = samples
    return record


DEMO_MIN_SPACING_MM = 0.5
