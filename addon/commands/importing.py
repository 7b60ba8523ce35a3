"""Import: a study's sources (CT, PET, MR, segmentations; a folder's series) read, checked for one
frame of reference and patient, and built into a scene with its VDB."""
from __future__ import annotations

import os
from dataclasses import dataclass

import bpy

from ..host import bundled, engines
from ..scene import render_settings, study
from ..core import dicom_write, loaders, phantom, volume_files
from ..core import engines as engine_table
from ..core.dicom_read import PATIENT_KEY
from ..core import locks, safe_write
from ..core.transfer import check_params
from ..core.errors import InputError
from ..core.modality import BY_KEY, IMAGES, KEYS, key_of_code
from ..core.segments import grid_name as segments_grid_name
from .outputs import check_study_outputs
from ..core import dicom_read, limits
from ..core import segments
from ..core.dicom_read import drive
from ..scene import segmentation
from ..core.slicing import study_box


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
    if not os.path.isdir(folder):
        raise InputError(f"not a folder: {limits.printable(folder)}")
    scan = dicom_read.scan_folder(folder, walk)
    scan.require_complete()
    dicom_read.require_series(scan)
    sources, notes = {}, [scan.summary()]
    for m in IMAGES:
        found = [s for s in scan.series if key_of_code(s.modality) == m.key]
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
    """_import_sources under the study's lock: one writer per study (core/locks)."""
    with locks.study_lock(out_blend):
        return _import_sources(sources=sources, out_blend=out_blend, log=log, allow_outside_data=allow_outside_data, seg_paths=seg_paths, fuse_anyway=fuse_anyway)


def _import_sources(sources: dict, out_blend: str, log=print, allow_outside_data: bool = False,
                   seg_paths=(), fuse_anyway: bool = False) -> dict:
    """Read the sources through import_steps and the segmentations (placed on the CT), write
    the VDB beside out_blend, build the study's own scene and save it. A bad file of any of
    them writes nothing."""
    bundled.ensure_bundled_modules("openvdb")
    out_blend, _ = check_study_outputs(out_blend, [s.path for s in sources.values()] + list(seg_paths))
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
        render_settings.configure(scene, engine, size=(256, 256), samples=64)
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
    (render_settings.sync)."""
    names = [segments_grid_name(n) for n in range(1, len(segs) + 1)]
    obj = study.create_study_object(grids, vdb_path, scene=scene, extra={n: s.mask for s, n in zip(segs, names)},
                                    warnings=warnings)
    segmentation.attach_segments(obj, list(segs), names)
    study.setup_camera(scene, *study_box(grids))
    render_settings.setup_world_and_colour(scene)
    render_settings.sync(scene)
    return obj


def open_blend(path: str):
    """Open a study's .blend (checked first: a truncated or foreign file is one line, not
    Blender's error) and check every study's values (transfer.check_params)."""
    if not os.path.isfile(path):
        raise InputError(f"no such .blend file: {path}")
    try:
        safe_write.check_blend(path)
    except (OSError, ValueError) as e:
        raise InputError(f"{limits.printable(path)} is not a readable .blend ({e})") from None
    with bundled.quiet_stdout():
        try:
            bpy.ops.wm.open_mainfile(filepath=os.path.abspath(path))
        except RuntimeError as e:
            raise InputError(f"Blender cannot open {limits.printable(path)}: "
                             f"{limits.printable(str(e).strip().splitlines()[-1], limit=200)}") from None
    scene = bpy.context.scene
    for obj in scene.objects:
        if study.is_study(obj):
            check_params(obj.petct.to_params(), f"the study {limits.printable(obj.name)}")
    return scene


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
