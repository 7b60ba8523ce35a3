"""The commands behind the CLI and the operators: demo, import, render.

Each takes plain arguments, raises InputError for what the user must fix, and returns
a dict that the CLI prints and the demo turns into its JSON record (SPEC 8).
"""
from __future__ import annotations

import os
import sys
import time
from dataclasses import dataclass

import bpy
import numpy as np

from . import bundled, engines, scene_render, study
from .core import dicom_write, imageio, loaders, phantom, volume_files
from .core import engines as engine_table
from .core.dicom_read import PATIENT_KEY
from .core.segments import grid_name as segments_grid_name
from .core import PROG
from .core.errors import InputError
from .core.modality import BY_KEY, IMAGES, KEYS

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


@dataclass
class Source:
    """Where one modality of a study comes from: a DICOM folder or file, a NIfTI, NRRD or
    TIFF file; the series (an id or its start) where a folder holds several; the voxel
    spacing of a TIFF stack (TIFF carries none); the folder's search when already made."""
    path: str
    series: str | None = None
    spacing_mm: tuple | None = None
    scan: object = None


def sources_of(ct=None, pet=None, mr=None, ct_series=None, pet_series=None, mr_series=None,
               ct_spacing_mm=None, pet_spacing_mm=None, mr_spacing_mm=None) -> dict:
    """{modality key: Source} from per-modality arguments (the CLI's flags); None are left out."""
    given = {"ct": (ct, ct_series, ct_spacing_mm), "pet": (pet, pet_series, pet_spacing_mm),
             "mr": (mr, mr_series, mr_spacing_mm)}
    return {k: Source(path, series, spacing) for k, (path, series, spacing) in given.items() if path}


def folder_sources(folder: str, walk=None) -> tuple[dict, list, list]:
    """What an import of a whole folder takes: each image modality's series with the most
    slices, the segmentation objects drawn on one of them, and one line each on what was
    found and skipped. The folder is searched once, within the walk's limits."""
    from .core import dicom_read, limits
    if not os.path.isdir(folder):
        raise InputError(f"not a folder: {limits.printable(folder)}")
    scan = dicom_read.scan_folder(folder, walk)
    scan.require_complete()
    dicom_read.require_series(scan)
    sources, notes = {}, [scan.summary()]
    for m in IMAGES:
        found = [s for s in scan.series if s.modality == m.code]
        if found:
            chosen = max(found, key=lambda s: len(s.paths))
            sources[m.key] = Source(folder, chosen.uid_hash, scan=scan)
    if "ct" not in sources:
        raise InputError(f"no CT series in {limits.printable(folder)} ({scan.summary()})")
    taken = {s.series for s in sources.values()}
    segs = []
    for path, kind, ref in scan.segmentations:
        if not ref or ref in taken:
            segs.append(path)
        else:
            notes.append(f"{kind} {limits.printable(os.path.relpath(path, folder))} is drawn on a series "
                         "not imported: left out")
    return sources, segs, notes


def import_steps(sources: dict, allow_outside_data: bool = False, fuse_anyway: bool = False):
    """The one import path (CLI and operator): read each modality of `sources` ({key:
    Source}, CT first) as a generator that yields the fraction done and returns (grids,
    notes, warnings); nothing is written, so stopping it (the operator's Esc) leaves
    everything as it was. A PET or MR that is not in the CT's frame of reference, or of
    another patient, is refused unless `fuse_anyway` (then it becomes one of the study's
    warnings, shown for as long as the study exists). allow_outside_data lets a detached
    NRRD read data outside its header's folder."""
    bundled.ensure_bundled_modules("openvdb")
    keys = [k for k in KEYS if k in sources]
    if "ct" not in keys:
        raise InputError("a study needs a CT")
    if any(volume_files.is_tiff_source(sources[k].path) for k in keys):
        bundled.ensure_bundled_modules("OpenImageIO")
    grids, notes, warnings = [], [], []
    for n, key in enumerate(keys):
        src = sources[key]
        grid, more = yield from _scaled(loaders.load_volume_steps(src.path, key, src.series, src.spacing_mm,
                                                                  allow_outside_data, src.scan),
                                        n / len(keys), 1.0 / len(keys))
        notes += more
        if grids:
            problem = frame_mismatch(grids[0], grid, BY_KEY[key].label)
            if problem and not fuse_anyway:
                raise InputError(f"{problem}; refused, so that no study is fused with another: tick "
                                 "Fuse Anyway (--fuse-anyway) to fuse them as their headers place them")
            if problem:
                warnings.append(f"{problem}: fused anyway, as their headers place them")
            elif not grid.metadata.get("frame_of_reference_hash"):
                notes.append(f"{BY_KEY[key].label}: its file carries no frame of reference: it is placed "
                             "by its own header, unchecked against the CT's")
        grids.append(grid)
    return grids, notes, warnings


def frame_mismatch(ct, other, label: str) -> str | None:
    """Why `other` (PET or MR) cannot be fused with the CT as their headers place them, or
    None: another patient, or another frame of reference (a scan from another session)."""
    a, b = ct.metadata.get(PATIENT_KEY), other.metadata.get(PATIENT_KEY)
    if a and b and a != b:
        return f"the {label} is of another patient than the CT (PatientID or PatientName differ)"
    a, b = ct.metadata.get("frame_of_reference_hash"), other.metadata.get("frame_of_reference_hash")
    if a and b and a != b:
        return (f"the {label} is not in the CT's frame of reference (their FrameOfReferenceUIDs differ: "
                "scanned in another session, it needs registration)")
    return None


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
                 mr_spacing_mm=None, fuse_anyway: bool = False) -> dict:
    """import_sources with the sources given modality by modality."""
    sources = sources_of(ct_path, pet_path, mr_path, ct_series, pet_series, mr_series,
                         ct_spacing_mm, pet_spacing_mm, mr_spacing_mm)
    return import_sources(sources, out_blend, log, allow_outside_data, seg_paths, fuse_anyway)


def import_folder(folder: str, out_blend: str, log=print, allow_outside_data: bool = False,
                  fuse_anyway: bool = False) -> dict:
    """A whole folder: its CT, PET and MR and their segmentations (folder_sources)."""
    sources, segs, notes = folder_sources(folder)
    for line in notes:
        log(line)
    return import_sources(sources, out_blend, log, allow_outside_data, segs, fuse_anyway)


def import_sources(sources: dict, out_blend: str, log=print, allow_outside_data: bool = False,
                   seg_paths=(), fuse_anyway: bool = False) -> dict:
    """Read the sources through import_steps and the segmentations (placed on the CT), write
    the VDB beside out_blend, build the study's own scene and save it. A bad file of any of
    them writes nothing."""
    bundled.ensure_bundled_modules("openvdb")
    out_blend, _ = check_study_outputs(out_blend, [s.path for s in sources.values()] + list(seg_paths))
    from .core import segments
    from .core.dicom_read import drive
    grids, notes, warnings = drive(import_steps(sources, allow_outside_data, fuse_anyway))
    segs = []
    for path in seg_paths:
        found, more = segments.load_segmentation(path, grids[0], allow_outside_data)
        segs += found
        notes += more
    for line in notes:
        log(line)
    for line in warnings:
        log(f"warning: {line}")
    obj = build_study(grids, out_blend, segs, warnings)
    record = {"blend": os.path.abspath(out_blend), "vdb": bpy.path.abspath(obj.data.filepath),
              "grids": {g.modality: list(g.shape) for g in grids}, "object": obj.name}
    if warnings:
        record["warnings"] = warnings
    if segs:
        record["segments"] = [{"name": i.name, "grid": i.grid, "volume_ml": round(i.volume_ml, 3)}
                              for i in obj.petct.segments]
    return record


def build_study(grids, out_blend: str, segs=(), warnings=()):
    """A new scene with the grids (and segments) as a study object, its camera and render
    settings, saved as out_blend with the VDB beside it; on failure nothing half-written
    stays behind."""
    vdb_path = study.vdb_path_for(out_blend)
    new_files = [p for p in (vdb_path, os.path.abspath(out_blend)) if not os.path.exists(p)]
    try:
        scene = clear_scene()
        obj = add_study(scene, grids, vdb_path, segs, warnings)
        engine, _note = engines.resolve(engine_table.AUTO)   # F12 in this Blender shows the study
        scene_render.configure(scene, engine, size=(256, 256), samples=64)
        study.save_blend(out_blend)
    except BaseException:
        for p in new_files:
            if os.path.exists(p):
                os.remove(p)
        raise
    return obj


def add_study(scene, grids, vdb_path: str, segs=(), warnings=()):
    """The grids (and their segments: masks beside the images in one VDB, a surface each) as
    a study object in `scene` (the CLI's new scene, or the user's scene for the operator),
    with a study camera framing it made the scene's camera (the user's own cameras stay as
    they are), a black world and the Standard view (the look is defined in linear values,
    SPEC 7), and the render settings of Blender's own engines from its data
    (scene_render.sync)."""
    from . import segmentation
    from .core.slicing import study_box
    names = [segments_grid_name(n) for n in range(1, len(segs) + 1)]
    obj = study.create_study_object(grids, vdb_path, scene=scene, extra={n: s.mask for s, n in zip(segs, names)},
                                    warnings=warnings)
    segmentation.attach_segments(obj, list(segs), names)
    study.setup_camera(scene, *study_box(grids))
    scene_render.setup_world_and_colour(scene)
    scene_render.sync(scene)
    return obj


def open_blend(path: str):
    if not os.path.isfile(path):
        raise InputError(f"no such .blend file: {path}")
    with bundled.quiet_stdout():
        bpy.ops.wm.open_mainfile(filepath=os.path.abspath(path))
    return bpy.context.scene


def render_image(scene, engine: str, size=None, samples=None,
                 quality: str = "full", pixels: str = "point") -> tuple[np.ndarray, float]:
    """Render the scene's study with one engine; (linear RGB, seconds). `engine` may be
    "auto" (Cycles where this build renders volume grids, else EEVEE). `quality` is the
    preview's (interactive or full); the other engines ignore it. `pixels`: "point" (each
    pixel the ray through its centre) or "area" (the mean over the pixel's square: Cycles'
    one-pixel box filter, the others camera.AREA_SUPERSAMPLE^2 centres averaged): what a
    picture of an edge sharper than a pixel (an opaque spike's iso-surface) needs. The scene's
    settings are as they were afterwards (scene_render.kept)."""
    with scene_render.kept(scene):
        return render_frame(scene, engines.resolve(engine)[0], size, samples, quality, pixels)


def render_frame(scene, engine: str, size=None, samples=None,
                 quality: str = "full", pixels: str = "point") -> tuple[np.ndarray, float]:
    """render_image without putting the scene's settings back: the frames of an animation
    render inside one scene_render.kept, so that Cycles keeps its prepared scene from frame to
    frame (an assignment of a setting, even unchanged, makes it prepare the volumes again)."""
    from ..nodes.material import sync_clip
    from .core.camera import AREA_SUPERSAMPLE, PIXELS
    record = engine_table.get(engine)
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
    full_size = tuple(size or scene_render.render_size(scene))
    n = AREA_SUPERSAMPLE if pixels == "area" and not record.pixels_by_filter else 1
    fine = (full_size[0] * n, full_size[1] * n)
    if engine == "reference":
        image = study.render_reference(scene, obj, size=fine)
    elif engine == "preview":
        from . import preview
        image, _ = preview.render_object(scene, obj, fine, quality, obj.petct.preview_bits)
    else:
        study.ensure_vdb_convention(obj)
        sync_clip(obj)   # a cut set where no update reached the material (fcurves written by a script)
        image = scene_render.render(scene, engine, fine, samples, pixels)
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


def render_file(blend: str, out: str, engine: str = engine_table.AUTO, size=None, samples=None,
                quality: str = "full", pixels: str = "point", log=print) -> dict:
    from .core import safe_write
    safe_write.check_output(out, IMAGE_SUFFIXES, [blend])
    scene = open_blend(blend)
    safe_write.check_output(out, IMAGE_SUFFIXES, study_inputs(study.find_study(scene)))
    engine, note = engines.resolve(engine)
    if note:
        log(note)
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
    """What classification reads: the denoised grid when the study has one
    (denoising comes before classification), else the modality's own."""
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
    vdb_out = study.add_grids(obj, {name: type(src)(values, src.affine, src.modality, src.units, src.background, src.empty_below,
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
