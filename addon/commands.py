"""The commands behind the CLI and the operators: demo, import, render.

Each takes plain arguments, raises InputError for what the user must fix, and returns
a dict that the CLI prints and the demo turns into its JSON record (SPEC 8).
"""
from __future__ import annotations

import os
import sys
import time

import bpy
import numpy as np

from . import bundled, study
from .core import dicom_write, imageio, loaders, phantom, volume_files
from .core.segments import grid_name as segments_grid_name
from .cli import PROG
from .core.errors import InputError
from .core.modality import BY_KEY

ENGINES = ("cycles", "eevee", "reference", "preview")
PREVIEW_QUALITIES = ("interactive", "full")


def clear_scene():
    """An empty scene: no objects and no orphan data from the startup file."""
    scene = bpy.context.scene
    for obj in list(bpy.data.objects):
        bpy.data.objects.remove(obj, do_unlink=True)
    for coll in (bpy.data.meshes, bpy.data.lights, bpy.data.cameras, bpy.data.materials,
                 bpy.data.volumes):
        for item in list(coll):
            if item.users == 0:
                coll.remove(item)
    return scene


def import_steps(ct_path: str, pet_path: str | None = None, ct_series: str | None = None,
                 pet_series: str | None = None, ct_spacing_mm=None, pet_spacing_mm=None,
                 allow_outside_data: bool = False, mr_path: str | None = None, mr_series: str | None = None,
                 mr_spacing_mm=None):
    """The one import path (CLI and operator): read CT (and PET, and MR) as a generator
    that yields the fraction done and returns (grids, notes); nothing is written, so
    stopping it (the operator's Esc) leaves everything as it was. The spacings are for TIFF
    stacks; allow_outside_data lets a detached NRRD read data outside its header's folder."""
    bundled.ensure_bundled_modules("openvdb")
    sources = [s for s in (("ct", ct_path, ct_series, ct_spacing_mm), ("pet", pet_path, pet_series, pet_spacing_mm),
                           ("mr", mr_path, mr_series, mr_spacing_mm)) if s[1]]
    if any(volume_files.is_tiff_source(path) for _key, path, _s, _sp in sources):
        bundled.ensure_bundled_modules("OpenImageIO")
    grids, notes = [], []
    for n, (key, path, series, spacing) in enumerate(sources):
        grid, more = yield from _scaled(loaders.load_volume_steps(path, key, series, spacing, allow_outside_data),
                                        n / len(sources), 1.0 / len(sources))
        notes += more
        if grids and grid.metadata.get("frame_of_reference_hash") != grids[0].metadata.get("frame_of_reference_hash"):
            label = BY_KEY[key].label
            notes.append(f"warning: CT and {label} have different FrameOfReferenceUIDs; "
                         "they are placed by their own headers - align by the object transform if needed")
        grids.append(grid)
    return grids, notes


def _scaled(steps, offset: float, scale: float):
    """A sub-generator's fractions mapped to [offset, offset + scale]; returns its value."""
    while True:
        try:
            fraction = next(steps)
        except StopIteration as done:
            return done.value
        yield offset + scale * fraction


def import_study(ct_path: str, pet_path: str | None, out_blend: str, log=print,
                 ct_series: str | None = None, pet_series: str | None = None,
                 ct_spacing_mm=None, pet_spacing_mm=None, allow_outside_data: bool = False,
                 seg_paths=(), mr_path: str | None = None, mr_series: str | None = None,
                 mr_spacing_mm=None) -> dict:
    """Read CT (and PET, and MR) through import_steps and the segmentations (placed on the CT),
    write the VDB beside out_blend, build the study's own scene and save it. A bad file
    of any of them writes nothing."""
    bundled.ensure_bundled_modules("openvdb")
    out_blend, _ = check_study_outputs(out_blend, [p for p in (ct_path, pet_path, mr_path, *seg_paths) if p])
    from .core import segments
    from .core.dicom_read import drive
    grids, notes = drive(import_steps(ct_path, pet_path, ct_series, pet_series, ct_spacing_mm, pet_spacing_mm,
                                      allow_outside_data, mr_path, mr_series, mr_spacing_mm))
    segs = []
    for path in seg_paths:
        found, more = segments.load_segmentation(path, grids[0], allow_outside_data)
        segs += found
        notes += more
    for line in notes:
        log(line)
    obj = build_study(grids, out_blend, segs)
    record = {"blend": os.path.abspath(out_blend), "vdb": bpy.path.abspath(obj.data.filepath),
              "grids": {g.modality: list(g.shape) for g in grids}, "object": obj.name}
    if segs:
        record["segments"] = [{"name": i.name, "grid": i.grid, "volume_ml": round(i.volume_ml, 3)}
                              for i in obj.petct.segments]
    return record


def build_study(grids, out_blend: str, segs=()):
    """A new scene with the grids (and segments) as a study object, its camera and render
    settings, saved as out_blend with the VDB beside it; on failure nothing half-written
    stays behind."""
    vdb_path = study.vdb_path_for(out_blend)
    new_files = [p for p in (vdb_path, os.path.abspath(out_blend)) if not os.path.exists(p)]
    try:
        from . import segmentation
        scene = clear_scene()
        names = [segments_grid_name(n) for n in range(1, len(segs) + 1)]
        obj = add_study(scene, grids, vdb_path, {n: s.mask for s, n in zip(segs, names)})
        segmentation.attach_segments(obj, list(segs), names)
        study.configure_render(scene, "cycles", size=(256, 256), samples=64)
        study.save_blend(out_blend)
    except BaseException:
        for p in new_files:
            if os.path.exists(p):
                os.remove(p)
        raise
    return obj


def add_study(scene, grids, vdb_path: str, masks: dict | None = None):
    """The grids (and a new study's segment masks by grid name) as a study object in
    `scene` (the CLI's new scene, or the user's scene for the operator), with a camera
    framing it when the scene has none, a black world and the Standard view (the look is
    defined in linear values, SPEC 7)."""
    obj = study.create_study_object(grids, vdb_path, scene=scene, extra=masks)
    if scene.camera is None:
        from .core.slicing import study_box
        lo, hi = study_box(grids)
        study.setup_camera(scene, lo, hi)
    study.setup_world_and_colour(scene)
    return obj


def open_blend(path: str):
    if not os.path.isfile(path):
        raise InputError(f"no such .blend file: {path}")
    with bundled.quiet_stdout():
        bpy.ops.wm.open_mainfile(filepath=os.path.abspath(path))
    return bpy.context.scene


def render_image(scene, engine: str, size=None, samples=None,
                 quality: str = "full", pixels: str = "point") -> tuple[np.ndarray, float]:
    """Render the scene's study with one engine; (linear RGB, seconds). `quality` is the
    preview's (interactive or full); the other engines ignore it. `pixels`: "point" (each
    pixel the ray through its centre) or "area" (the mean over the pixel's square: Cycles'
    one-pixel box filter, the others camera.AREA_SUPERSAMPLE^2 centres averaged): what a
    picture of an edge sharper than a pixel (an opaque spike's iso-surface) needs."""
    from ..nodes.material import sync_clip
    from .core.camera import AREA_SUPERSAMPLE, PIXELS
    if engine not in ENGINES:
        raise InputError(f"unknown engine {engine!r}; choose one of {', '.join(ENGINES)}")
    if quality not in PREVIEW_QUALITIES:
        raise InputError(f"unknown preview quality {quality!r}; choose one of {', '.join(PREVIEW_QUALITIES)}")
    if pixels not in PIXELS:
        raise InputError(f"unknown pixels {pixels!r}; choose one of {', '.join(PIXELS)}")
    obj = study.find_study(scene)
    for key, style in obj.petct.to_params().styles().items():
        label = BY_KEY[key].label
        for warning in style.spike.warnings():
            print(f"{PROG}: warning: {label} {warning}", file=sys.stderr)
    t = time.perf_counter()
    full_size = tuple(size or (scene.render.resolution_x, scene.render.resolution_y))
    n = AREA_SUPERSAMPLE if pixels == "area" and engine != "cycles" else 1
    fine = (full_size[0] * n, full_size[1] * n)
    if engine == "reference":
        image = study.render_reference(scene, obj, size=fine)
    elif engine == "preview":
        from . import preview
        image, _ = preview.render_object(scene, obj, fine, quality, obj.petct.preview_bits)
    else:
        study.ensure_vdb_convention(obj)
        sync_clip(obj)   # a cut set where no update reached the material (fcurves written by a script)
        image = study.render_engine(scene, engine, fine, samples, pixels)
        if n > 1:   # the scene keeps the size asked for, not its sub-pixels'
            study.assign(scene.render, "resolution_x", full_size[0])
            study.assign(scene.render, "resolution_y", full_size[1])
        check_not_empty(scene, obj, engine, image)
    if n > 1:
        image = image.reshape(full_size[1], n, full_size[0], n, -1).mean(axis=(1, 3))
    return image, time.perf_counter() - t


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


IMAGE_SUFFIXES = (".png", ".npy")


def write_image(image: np.ndarray, path: str):
    """PNG (8-bit sRGB) or NPY (linear floats) by the name's suffix, verified and renamed
    into place (core/safe_write.py)."""
    from .core import safe_write
    if path.lower().endswith(".npy"):
        with safe_write.replacing(path, safe_write.check_npy, "image") as tmp:
            with open(tmp, "wb") as f:
                np.save(f, np.asarray(image, np.float32))
                f.flush()
                os.fsync(f.fileno())
    else:
        imageio.write_png(image, path)


def study_inputs(obj) -> list[str]:
    """The files a study reads (its VDB): no command may write over them, but in place."""
    return [bpy.path.abspath(obj.data.filepath)] if obj.data.filepath else []


def check_study_outputs(out_blend: str, inputs=(), in_place: bool = False) -> tuple[str, str]:
    """A study's .blend and its sibling VDB: the .blend name must end in .blend and be no
    input; the VDB beside it may replace only a VDB this project wrote (and, but in place,
    no input)."""
    from .core import safe_write, vdb
    out_blend = safe_write.check_output(out_blend, (".blend",), () if in_place else inputs)
    vdb_path = study.vdb_path_for(out_blend)
    safe_write.check_sibling(vdb_path, vdb.is_project_vdb, "study's VDB", () if in_place else inputs)
    return out_blend, vdb_path


def render_file(blend: str, out: str, engine: str = "cycles", size=None, samples=None,
                quality: str = "full", pixels: str = "point") -> dict:
    from .core import safe_write
    safe_write.check_output(out, IMAGE_SUFFIXES, [blend])
    scene = open_blend(blend)
    safe_write.check_output(out, IMAGE_SUFFIXES, study_inputs(study.find_study(scene)))
    image, seconds = render_image(scene, engine, size, samples, quality, pixels)
    write_image(image, out)
    record = {"image": os.path.abspath(out), "engine": engine, "seconds": round(seconds, 3),
              "size": [image.shape[1], image.shape[0]], "pixels": pixels}
    if engine == "preview":
        record["quality"] = quality
    return record


def write_phantom_dicom(folder: str, **phantom_kw) -> tuple[str, str, phantom.Phantom]:
    ph = phantom.make_phantom(**phantom_kw)
    info = dicom_write.StudyInfo.new()
    ct_dir, pet_dir = os.path.join(folder, "ct"), os.path.join(folder, "pet")
    for d in (ct_dir, pet_dir):   # an earlier demo's series; anything else there is left alone
        if os.path.isdir(d):
            for f in os.listdir(d):
                if dicom_write.SERIES_FILE.fullmatch(f):
                    os.remove(os.path.join(d, f))
    dicom_write.write_ct_series(ph.ct, ct_dir, info)
    dicom_write.write_pet_series(ph.pet, pet_dir, info)
    return ct_dir, pet_dir, ph


def demo(out_dir: str = "out/demo", size=(256, 256), samples=64, ct_spacing_mm=(1.0, 1.0, 1.0),
         log=print, engine: str = "cycles") -> dict:
    """Phantom -> DICOM -> import -> a render with `engine` and the reference -> RMSE record."""
    if engine not in ("cycles", "eevee", "preview"):
        raise InputError(f"unknown demo engine {engine!r}; choose cycles, eevee or preview")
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
              "ct_voxels": imported["grids"]["CT"], "pet_voxels": imported["grids"]["PT"], "files": files}
    if engine == "cycles":
        record["cycles_samples"] = samples
    return record


DEMO_MIN_SPACING_MM = 0.5


def classify_study(blend: str, out_blend: str | None = None, method: str = "region",
                   modality: str = "ct", groups: int = 1, progress=None, device: str = "auto") -> dict:
    """LH-classify one modality of the study in `blend` and save it as `out_blend` (default:
    in place); see classify_object. The input's own VDB is never changed when out differs."""
    from .core import safe_write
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
    from . import lh_gpu
    grid = lh_input_grid(study.study_grids(obj), method, modality)
    tracker, _ = lh_gpu.tracker(device)
    computed = classify_grids(grid, method, groups, progress, tracker)
    return apply_classification(obj, modality, method, computed, vdb_out, image_path)


def lh_source_grid(grids: dict, modality: str):
    """What classification reads: the denoised grid when the study has one (issue 7:
    denoising comes before classification), else the modality's own."""
    return grids.get(modality + DENOISED_SUFFIX, grids[modality])


def lh_input_grid(grids: dict, method: str, modality: str):
    """The grid LH classification reads (lh_source_grid), after checking the request."""
    from .core.lh import METHODS
    if method not in METHODS:
        raise InputError(f"unknown LH method {method!r}; choose one of {', '.join(METHODS)}")
    require_grid(grids, modality)
    return lh_source_grid(grids, modality)


def require_grid(grids: dict, modality: str):
    """The study's grid of that modality, or a clear error naming the ones it has."""
    if modality not in grids:
        raise InputError(f"the study has no {modality} grid (it has {', '.join(sorted(grids))})")
    return grids[modality]


def classify_grids(grid, method: str, groups: int = 1, progress=None, tracker=None):
    """The bpy-free part (safe in a worker thread; a GPU tracker hands its work to the main
    thread): FL/FH, the proposal and the histogram. The result records where it tracked."""
    from .core import lh
    result = lh.classify(grid, lh.LHSettings(method=method), progress, tracker)
    regions = lh.propose(result)
    groups = max(1, groups)   # a depth volume (the size of the CT) only where it groups
    hist = lh.histogram(result, bins=256, depth=lh.depth_mm(grid) if groups > 1 else None, groups=groups)
    return result, regions, hist


def apply_classification(obj, modality: str, method: str, computed, vdb_out: str, image_path: str) -> dict:
    """FL and FH become grids `<modality>_fl` / `<modality>_fh` written with every stored
    grid to vdb_out (temporary name, then rename; the original grids are kept), the log LH
    histogram with the proposed regions goes to image_path, and the proposal (a 2D TF the
    user can edit) becomes the study's LH regions, switched on. Files first, then the
    scene: a failed write changes nothing."""
    import json
    from .core import vdb
    from ..nodes.material import build_study_material
    result, regions, hist = computed
    src = vdb.read_vdb(bpy.path.abspath(obj.data.filepath), [modality])[modality]
    new = {f"{modality}_{suffix}": type(src)(values, src.affine, src.modality, src.units, src.background,
                                             src.empty_below, {"lh_method": method, "lh_of": modality})
           for suffix, values in (("fl", result.fl), ("fh", result.fh))}
    imageio_write_histogram(hist, regions, image_path)
    vdb_out = add_grids(obj, new, vdb_out)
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


def add_grids(obj, new: dict, vdb_out: str, drop=()):
    """The one path that adds grids to a study (denoised, FL/FH, segment masks): every grid
    it stores, less `drop`, plus `new` (replacing grids of the same name), written to
    vdb_out (temporary name, then rename); then the object reads the new file. A failed
    write changes nothing."""
    from .core import safe_write, vdb
    current = bpy.path.abspath(obj.data.filepath)
    stored = {k: g for k, g in vdb.read_vdb(current).items() if k not in drop}
    stored.update(new)
    if safe_write.same_file(vdb_out, current) or study.read_this_session(vdb_out):
        vdb_out = study.fresh_vdb_path(vdb_out)
    vdb.write_vdb(vdb_out, list(stored.values()), study.sample_offset_voxels(), list(stored))
    study.reload_volume(obj, vdb_out)
    return vdb_out


def set_lh_regions(obj, modality: str, regions, enabled: bool = True):
    """The proposal as the study's editable LH regions (core.lh.Region -> property items)."""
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


def segment_study(blend: str, add_paths, out_blend: str | None = None, allow_outside_data: bool = False,
                  log=print, shapes=()) -> dict:
    """Add the segmentations at add_paths (RTSTRUCT, SEG, NIfTI/NRRD label maps) and the
    placed VOIs in `shapes` (("sphere", (x, y, z, r)) or ("box", (x0, y0, z0, x1, y1, z1)),
    patient mm) to the study in `blend`, saved as out_blend (default: in place); see
    segmentation.add_segments."""
    from . import segmentation
    from .core import safe_write
    bundled.ensure_bundled_modules("openvdb")
    scene = open_blend(blend)
    obj = study.find_study(scene)
    in_place = out_blend is None or safe_write.same_file(out_blend, blend)
    inputs = [os.path.abspath(blend), *study_inputs(obj), *map(os.path.abspath, add_paths)]
    out_blend, vdb_out = check_study_outputs(out_blend or blend, inputs, in_place)
    segs, notes = segmentation.read_segments(obj, "ct", allow_outside_data, add_paths)
    segs += [segmentation.placed_voi(obj, kind, values, f"{kind} {n + 1}") for n, (kind, values) in enumerate(shapes)]
    for line in notes:
        log(line)
    names = segmentation.add_segments(obj, segs, vdb_out)
    study.save_blend(out_blend)
    return {"blend": out_blend, "vdb": vdb_out,
            "segments": [{"name": s.name, "grid": n, "source": s.source, "voxels": s.voxels,
                          "volume_ml": round(s.volume_ml, 3)} for s, n in zip(segs, names)]}


STATS_SUFFIXES = (".json", ".csv")


def stats_file(blend: str, out: str | None = None, names=None, mtv_suv: float | None = None,
               mtv_percent: float | None = None) -> dict:
    """VOI measurements of the study's segments (core/voi.py), written to out (.json: the
    records; .csv: one row per segment) when given, and returned."""
    from . import segmentation
    from .core import safe_write
    if out:
        safe_write.check_output(out, STATS_SUFFIXES, [blend])
    scene = open_blend(blend)
    obj = study.find_study(scene)
    if not len(obj.petct.segments):
        raise InputError("the study has no segments: add some with `segment FILE.blend --add PATH`")
    if mtv_suv is not None:
        obj.petct.mtv_suv = mtv_suv
    if mtv_percent is not None:
        obj.petct.mtv_percent = mtv_percent
    records = segmentation.measure(obj, names)
    if out:
        write_stats(records, out)
    return {"blend": os.path.abspath(blend), "segments": records, **({"out": os.path.abspath(out)} if out else {})}


def write_stats(records: list[dict], path: str):
    """The records as JSON or CSV (by the suffix), verified and renamed into place."""
    import csv
    import io
    from .core import safe_write
    if path.lower().endswith(".json"):
        safe_write.write_json(path, {"segments": records})
        return
    columns = list(dict.fromkeys(k for r in records for k in r))
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, columns, lineterminator="\n")
    writer.writeheader()
    for r in records:
        writer.writerow({k: (" ".join(map(str, v)) if isinstance(v, list) else v) for k, v in r.items()})
    safe_write.write_bytes(path, buffer.getvalue().encode("utf-8"), "CSV")


def probe_file(blend: str, x: int, y: int, size=None) -> dict:
    """HU and SUV under pixel (x, y) (from the top left) of the study's camera image at
    `size` (default: the scene's resolution); see core/probe.py."""
    from . import segmentation
    scene = open_blend(blend)
    obj = study.find_study(scene)
    bpy.context.view_layer.update()
    camera = study.camera_model(scene, size=size)
    record = segmentation.ProbeScene(obj).pixel(camera, int(x), int(y))
    return {"blend": os.path.abspath(blend), "pixel": [int(x), int(y)], "size": [camera.width, camera.height],
            **record}


DENOISED_SUFFIX = "_denoised"


def denoise_study(blend: str, out_blend: str | None = None, method: str = "mlp", modality: str = "ct",
                  noise_sd: float | None = None, progress=None) -> dict:
    """Add `<modality>_denoised` to the study in `blend`, saved as `out_blend` (default: in
    place); the original grid stays. See denoise_object."""
    from .core import safe_write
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
    from .core import denoise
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
    grid = require_grid(study.study_grids(obj), modality)
    t = time.perf_counter()
    values, sd = denoise_grid(grid, method, noise_sd, progress)
    return apply_denoised(obj, modality, method, values, sd, vdb_out, time.perf_counter() - t)


def apply_denoised(obj, modality: str, method: str, values, noise_sd: float, vdb_out: str,
                   seconds: float = 0.0) -> dict:
    """Every stored grid plus `<modality>_denoised` (replacing an older one) to vdb_out,
    temporary name then rename; the study object then reads the new file."""
    from .core import vdb
    src = vdb.read_vdb(bpy.path.abspath(obj.data.filepath), [modality])[modality]
    name = modality + DENOISED_SUFFIX
    vdb_out = add_grids(obj, {name: type(src)(values, src.affine, src.modality, src.units, src.background, src.empty_below,
                                    {"denoised_by": method, "noise_sd": float(noise_sd), "denoised_of": modality})},
              vdb_out)
    return {"vdb": vdb_out, "grid": name, "method": method, "modality": modality,
            "noise_sd": round(float(noise_sd), 4), "seconds": round(seconds, 2)}


def imageio_write_histogram(hist, regions, path: str):
    """The log LH histogram (FL right, FH up) with each proposed region's outline in its colour."""
    from .core import lh
    img = np.repeat(lh.log_image(hist)[..., None], 3, axis=2)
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
