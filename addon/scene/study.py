"""Blender side of a study: VDB + Volume object + material + camera, and rendering.

Thin over the core: the core makes grids, VDB files, reference images and numbers;
this module puts them into a scene and drives Blender's engines.
"""
from __future__ import annotations

import json
import os
import re

import bpy
import numpy as np
from mathutils import Vector

from ..host import bundled
from ..core import reference, vdb
from ..core.camera import CameraModel
from ..core.errors import InputError
from ..core.grid import Grid
from ..core.modality import KEYS
from ..core.presets import study_params
from ..state import clip_of  # noqa: F401 - the study's cut, where callers look for it
from ...nodes.material import build_study_material
from ...nodes.viewport import sync_viewport_proxy
from ..core import clipping
from ..core.camera import framed
from ..core import safe_write

STUDY_NAME = "PET/CT Study"


def sample_offset_voxels() -> float:
    """Where this Blender samples voxel i, relative to index i (see core/vdb.py)."""
    return -0.5 if bpy.app.version < (5, 0, 0) else 0.0


def ensure_vdb_convention(obj):
    """Rewrite the study's VDB transforms if they were written for another Blender line."""
    bundled.ensure_bundled_modules("openvdb")
    path = bpy.path.abspath(obj.data.filepath)
    if not os.path.isfile(path):
        raise InputError(f"the study's VDB file is missing: {path}")
    if vdb.file_sample_offset(path) != sample_offset_voxels():
        vdb.rewrite_sample_offset(path, sample_offset_voxels())
        reload_volume(obj, obj.data.filepath)


_session_vdbs: set = set()   # every VDB path a Volume was pointed at in this session


def note_session_vdbs():
    """Record the VDB paths of the open file's volumes (after a file is opened)."""
    for v in bpy.data.volumes:
        if v.filepath:
            _session_vdbs.add(os.path.normcase(os.path.abspath(bpy.path.abspath(v.filepath))))


def read_this_session(vdb_path: str) -> bool:
    return os.path.normcase(os.path.abspath(vdb_path)) in _session_vdbs


def reload_volume(obj, vdb_path: str):
    """Point the study's Volume at vdb_path, load its grids and re-evaluate what depends
    on them. Grids added to a file need a path Blender has not read this session
    (fresh_vdb_path): it keeps a path's grid list for the session."""
    obj.data.filepath = vdb_path
    _session_vdbs.add(os.path.normcase(os.path.abspath(vdb_path)))
    obj.data.grids.load()
    # The objects reading the data, and the segment surfaces meshed from it: a new file
    # tags none of them by itself.
    for other in bpy.data.objects:
        if other.data == obj.data:
            other.update_tag()
    for item in obj.petct.segments:
        if item.mesh is not None:
            item.mesh.update_tag()


VERSION_SUFFIX = r"\.petct-v\d+"


def fresh_vdb_path(vdb_path: str) -> str:
    """Where a study's rewritten VDB goes when it replaces the file the study reads. Blender
    keeps the grid list of a path for the whole session (its volume file cache is keyed by
    path and never forgets one), so grids added to a file rewritten in place would stay
    invisible (a new mask would mesh as nothing) until Blender restarts: the new version is
    written beside it as <stem>.petct-v2.vdb, -v3, ... and the old one removed once the
    .blend no longer needs it (prune_vdb_versions)."""
    stem, ext = os.path.splitext(os.path.abspath(vdb_path))
    base = re.sub(VERSION_SUFFIX + "$", "", stem)
    used = {os.path.normcase(bpy.path.abspath(v.filepath)) for v in bpy.data.volumes if v.filepath}
    n = 2
    while os.path.exists(f"{base}.petct-v{n}{ext}") or os.path.normcase(f"{base}.petct-v{n}{ext}") in used:
        n += 1
    return f"{base}.petct-v{n}{ext}"


def prune_vdb_versions(blend_path: str):
    """After a save: the study VDBs beside the .blend that are ours, named after it
    (<stem>.vdb, <stem>.petct-vN.vdb) and read by no volume of this file any more are removed
    (older versions left by fresh_vdb_path)."""
    if not blend_path:
        return
    folder = os.path.dirname(os.path.abspath(blend_path))
    stem = os.path.splitext(os.path.basename(blend_path))[0]
    pattern = re.compile(re.escape(stem) + f"({VERSION_SUFFIX})?" + r"\.vdb")
    used = {os.path.normcase(os.path.abspath(bpy.path.abspath(v.filepath))) for v in bpy.data.volumes if v.filepath}
    for name in os.listdir(folder):
        path = os.path.join(folder, name)
        if pattern.fullmatch(name) and os.path.normcase(path) not in used and vdb.is_project_vdb(path):
            os.remove(path)


def is_study(obj) -> bool:
    """Whether obj is a PET/CT study object (the operators' poll)."""
    return obj is not None and obj.type == "VOLUME" and obj.petct.is_study


def find_study(scene=None):
    scene = scene or bpy.context.scene
    for obj in scene.objects:
        if obj.type == "VOLUME" and obj.petct.is_study:
            return obj
    raise InputError("no PET/CT study object in this scene")


def create_study_object(grids: list[Grid], vdb_path: str, name: str = STUDY_NAME, scene=None,
                        extra: dict | None = None, warnings=()):
    """Write grids (and `extra`, more grids by name: a new study's segment masks) to
    vdb_path in one file and load them as one Volume object (linked to `scene`, the current
    one by default) with the fused material."""
    bundled.ensure_bundled_modules("openvdb")
    params = study_params(grids)
    styles = params.styles
    for g in grids:  # the grid's display window travels in its metadata (scanner's, else ours)
        style = styles[g.modality]
        g.metadata.setdefault("window_lo", style.window_lo)
        g.metadata.setdefault("window_hi", style.window_hi)
    extra = extra or {}
    vdb.write_vdb(vdb_path, [*grids, *extra.values()], sample_offset_voxels(),
                  [g.modality for g in grids] + list(extra))
    vol = bpy.data.volumes.new(name)
    vol.filepath = vdb_path
    _session_vdbs.add(os.path.normcase(os.path.abspath(vdb_path)))
    obj = bpy.data.objects.new(name, vol)
    obj.scale = (1.0 / vdb.VDB_UNITS_PER_M,) * 3  # grids are in mm, the world in metres
    vol.render.space = "WORLD"  # extinction and emission per metre (SPEC 6), not per mm
    (scene or bpy.context.scene).collection.objects.link(obj)
    vol.grids.load()
    props = obj.petct
    props.is_study = True
    props.set_index_maps({g.modality: index_map(g) for g in grids})
    props.set_params(params)
    for g in grids:
        mod = getattr(props, g.modality)
        mod.empty_below = float(max(g.empty_below, -1e30))
        mod.units = g.units
    props.min_spacing_mm = float(min(g.spacing_mm.min() for g in grids))
    props.warning = "; ".join(warnings)
    build_study_material(obj)
    sync_viewport_display(obj)
    return obj


def migrate_id_properties(obj):
    """Studies saved before the state moved into PETCT_StudyProps kept it in ID properties:
    carry it over once (then the property group is the only place it lives)."""
    props = obj.petct
    old = obj.get("petct_index_from_object")
    if old is not None:
        props.set_index_maps(old.to_dict() if hasattr(old, "to_dict") else dict(old))
        del obj["petct_index_from_object"]
    if props.index_maps_json:   # the manifest as JSON, before it was typed
        try:
            props.set_index_maps(json.loads(props.index_maps_json))
        except (ValueError, KeyError, TypeError):
            pass   # unreadable: the study's box stays unknown, as it was
        props.index_maps_json = ""
    if "petct_lh" in obj:
        props.lh_record = str(obj["petct_lh"])
        del obj["petct_lh"]
    if "petct_lh_image" in obj:
        props.lh_image = bpy.data.images.get(str(obj["petct_lh_image"]))
        del obj["petct_lh_image"]


def vdb_path_for(blend_path: str) -> str:
    """A study's VDB cache: beside its .blend, named after it (study.blend -> study.vdb)."""
    stem, _ = os.path.splitext(os.path.abspath(blend_path))
    return stem + ".vdb"


def new_vdb_path(blend_path: str = "") -> str:
    """The VDB for a study added to an open file: vdb_path_for the .blend (study_2.vdb and
    on when taken by a volume of this file or by a file on disk); an unsaved file's
    studies go to Blender's temporary folder until it is saved (see relocate_vdbs)."""
    base = vdb_path_for(blend_path) if blend_path else os.path.join(bpy.app.tempdir, "petct_study.vdb")
    used = {os.path.normcase(bpy.path.abspath(v.filepath)) for v in bpy.data.volumes if v.filepath}
    stem, ext = os.path.splitext(base)
    candidate, n = base, 1
    while os.path.normcase(candidate) in used or os.path.exists(candidate):
        n += 1
        candidate = f"{stem}_{n}{ext}"
    return candidate


def relocate_vdbs(blend_path: str):
    """Before a save: studies whose VDB sits in Blender's temporary folder (imported into an
    unsaved file) get it beside the .blend, or it would vanish when Blender quits."""
    import shutil
    temp = os.path.normcase(os.path.abspath(bpy.app.tempdir)) if bpy.app.tempdir else None
    if not temp or not blend_path:
        return
    for obj in bpy.data.objects:
        if not is_study(obj):
            continue
        path = os.path.abspath(bpy.path.abspath(obj.data.filepath))
        if os.path.normcase(path).startswith(temp) and os.path.isfile(path):
            target = new_vdb_path(blend_path)
            shutil.copy2(path, target)
            obj.data.filepath = target


def sync_viewport_display(obj):
    """With the preview on, the viewport shows the study through the preview only: the
    viewport proxy (nodes/viewport.py) stands in for the volume there, displayed as its
    bounds; with it off, Blender's own display. Final renders do not depend on this."""
    if obj is not None and getattr(obj, "petct", None) is not None and obj.petct.is_study:
        on = obj.petct.preview_enabled
        sync_viewport_proxy(obj, on)
        wanted = "BOUNDS" if on else "TEXTURED"
        if obj.display_type != wanted:
            obj.display_type = wanted


def index_map(grid: Grid) -> dict:
    """The grid's object-space (mm) -> voxel index map, for the material's In Grid mask."""
    inv = np.linalg.inv(np.diag([vdb.VDB_UNITS_PER_M] * 3 + [1.0]) @ grid.affine)
    return {"rows": inv[:3, :3].tolist(), "offset": inv[:3, 3].tolist(), "size": [float(n) for n in grid.shape]}


def setup_camera(scene, lo, hi, elevation_deg=35.0, azimuth_deg=-25.0, lens_mm=50.0):
    """A perspective camera from anterior-superior that frames the study box."""
    centre = Vector(((lo + hi) / 2).tolist())
    radius = float(np.linalg.norm(hi - lo)) / 2
    cam_data = bpy.data.cameras.get("PETCT Camera") or bpy.data.cameras.new("PETCT Camera")
    cam_data.lens = lens_mm
    cam_data.sensor_fit = "AUTO"
    half_fov = np.arctan(cam_data.sensor_width / 2 / lens_mm)
    dist = radius / np.sin(half_fov) * 1.02
    el, az = np.deg2rad(elevation_deg), np.deg2rad(azimuth_deg)
    # Anterior is -Y in LPS: the camera stands in front of the patient, above.
    direction = Vector((np.sin(az) * np.cos(el), -np.cos(az) * np.cos(el), np.sin(el)))
    cam = scene.objects.get("PETCT Camera")
    if cam is None:
        cam = bpy.data.objects.new("PETCT Camera", cam_data)
        scene.collection.objects.link(cam)
    cam.location = centre + direction * dist
    cam.rotation_mode = "QUATERNION"
    cam.rotation_quaternion = (centre - cam.location).to_track_quat("-Z", "Y")
    cam_data.clip_start = max(1e-4, dist - radius * 1.5)
    cam_data.clip_end = dist + radius * 1.5
    scene.camera = cam
    return cam


def studies_box(scene):
    """World box (metres) around the voxel-centre boxes of the scene's studies, or None."""
    return world_box([o for o in scene.objects if is_study(o)])


def world_box(studies):
    """World box (metres) around the studies' voxel-centre boxes (their objects' transforms
    included, from their index maps: no VDB read), or None."""
    corners = []
    for obj in studies:
        box = clipping.object_box(obj.petct.index_maps())
        if box is None:
            continue
        m = np.array(obj.matrix_world)
        corners += [(m @ np.array([x, y, z, 1.0]))[:3] for x in (box[0][0], box[1][0])
                    for y in (box[0][1], box[1][1]) for z in (box[0][2], box[1][2])]
    if not corners:
        return None
    corners = np.array(corners)
    return corners.min(axis=0), corners.max(axis=0)


def frame_camera(scene, cam_obj=None):
    """Move the camera (the scene's by default), keeping its direction, so that the scene's
    studies fill its frame, with a clip range around them only (core/camera.framed)."""
    cam_obj = cam_obj or scene.camera
    if cam_obj is None or cam_obj.type != "CAMERA":
        raise InputError("the scene has no camera to frame the study with")
    box = studies_box(scene)
    if box is None:
        raise InputError("no PET/CT study in this scene")
    c = cam_obj.data
    width, height = (max(1, scene.render.resolution_x), max(1, scene.render.resolution_y))
    rotation = np.array(cam_obj.matrix_world)[:3, :3]
    f = framed(rotation, *box, width, height, c.lens, c.sensor_width, c.sensor_height, c.sensor_fit,
               "ORTHO" if c.type == "ORTHO" else "PERSP")
    cam_obj.location = Vector(f["location"].tolist()) if cam_obj.parent is None else \
        cam_obj.parent.matrix_world.inverted() @ Vector(f["location"].tolist())
    c.clip_start, c.clip_end = f["clip_start"], f["clip_end"]
    if "ortho_scale" in f:
        c.ortho_scale = f["ortho_scale"]
    return cam_obj


def camera_model(scene, cam_obj=None, size=None) -> CameraModel:
    cam_obj = cam_obj or scene.camera
    if cam_obj is None:
        raise InputError("the scene has no camera")
    c = cam_obj.data
    r = scene.render
    w = int(size[0]) if size else r.resolution_x * r.resolution_percentage // 100
    h = int(size[1]) if size else r.resolution_y * r.resolution_percentage // 100
    return CameraModel(np.array(cam_obj.matrix_world), w, h, c.type if c.type == "ORTHO" else "PERSP",
                       c.lens, c.sensor_width, c.sensor_height, c.sensor_fit, c.ortho_scale,
                       c.shift_x, c.shift_y, c.clip_start, c.clip_end)


def set_camera_model(scene, cam: CameraModel):
    """The scene camera made the camera model (the inverse of camera_model): its matrix, kind,
    scale, fit, range and shift."""
    if scene.camera is None:
        raise InputError("the scene has no camera")
    from mathutils import Matrix
    c = scene.camera.data
    c.type = cam.kind
    c.lens, c.sensor_width, c.sensor_height, c.sensor_fit = cam.lens_mm, cam.sensor_width_mm, cam.sensor_height_mm, \
        cam.sensor_fit
    c.ortho_scale, c.shift_x, c.shift_y = cam.ortho_scale, cam.shift_x, cam.shift_y
    c.clip_start, c.clip_end = cam.clip_start, cam.clip_end
    scene.camera.matrix_world = Matrix(np.asarray(cam.matrix_world, float).tolist())


def study_grids(obj) -> dict[str, Grid]:
    """The grids as Blender loads them: read back from the object's VDB file."""
    bundled.ensure_bundled_modules("openvdb")
    path = bpy.path.abspath(obj.data.filepath)
    if not os.path.isfile(path):
        raise InputError(f"the study's VDB file is missing: {path}")
    grids = vdb.read_vdb(path)
    # World = object matrix (the user's alignment and the mm -> m scale) @ grid in mm.
    to_world = np.array(obj.matrix_world) @ np.diag([vdb.VDB_UNITS_PER_M] * 3 + [1.0])
    for g in grids.values():
        g.affine = to_world @ g.affine
    return grids


def require_grid(grids: dict, modality: str):
    """The study's grid of that modality, or a clear error naming the ones it has."""
    if modality not in grids:
        raise InputError(f"the study has no {modality} grid (it has {', '.join(sorted(grids))})")
    return grids[modality]


def lh_grids(grids: dict) -> dict:
    """Modality key -> (FL, FH) grids, for each modality the study has classified."""
    return {k: (grids[f"{k}_fl"], grids[f"{k}_fh"]) for k in KEYS
            if f"{k}_fl" in grids and f"{k}_fh" in grids}


def render_reference(scene, obj, size=None, step_m=None, coarse=False, projection: str | None = None,
                     background=(0.0, 0.0, 0.0)) -> np.ndarray:
    """The reference ray marcher from the scene camera; `coarse` marches at a voxel per
    step (a quick look, not SPEC 7's quarter voxel)."""
    return reference_job(scene, obj, size, step_m, coarse, projection, background)()


def reference_job(scene, obj, size=None, step_m=None, coarse=False, projection: str | None = None,
                  background=(0.0, 0.0, 0.0)):
    """The reference render of the study from the scene camera as work(progress=None): what
    it needs of Blender is read here (on the main thread), the work touches no bpy (a worker
    thread may run it; progress(fraction) may raise to cancel it)."""
    bpy.context.view_layer.update()  # object and camera matrices as the engines see them
    grids = study_grids(obj)
    cam = camera_model(scene, size=size)
    if coarse:
        step_m = 4.0 * reference.default_step_m([g for k, g in grids.items() if k in KEYS])
    lh = {k: pair for k, pair in lh_grids(grids).items() if k in grids}
    images = {k: g for k, g in grids.items() if k in KEYS}
    params, clip = obj.petct.to_params(), clip_of(obj)
    params.projection = projection or params.projection    # None: the study's own

    def work(progress=None):
        return reference.render(images, params, cam, step_m, background, lh=lh, clip=clip, progress=progress)
    return work


def save_blend(path: str):
    """Save with paths relative to the .blend (the VDB cache travels with it)."""
    path = os.path.abspath(path)
    os.makedirs(os.path.dirname(path), exist_ok=True)
    folder = os.path.dirname(path)
    for vol in bpy.data.volumes:
        if vol.filepath and not vol.filepath.startswith("//"):
            vol.filepath = "//" + os.path.relpath(bpy.path.abspath(vol.filepath), folder).replace(os.sep, "/")
    # Saved under a temporary name in the same folder (so relative paths hold), checked,
    # then renamed: a full disk never replaces a good study with a truncated one.
    with safe_write.replacing(path, safe_write.check_blend, ".blend") as tmp:
        with bundled.quiet_stdout():  # one save: no .blend1 backup beside a new study
            try:
                result = bpy.ops.wm.save_as_mainfile(filepath=tmp, check_existing=False, relative_remap=False)
            except RuntimeError as e:
                raise OSError(str(e).strip().splitlines()[-1]) from None
        if "FINISHED" not in result:
            raise OSError("Blender did not save the file")
    # Volumes evaluated while their new relative path had no .blend to be relative to
    # (an unsaved scene) hold "file not found" until told again: read them anew, now
    # that the path resolves.
    for vol in bpy.data.volumes:
        if vol.filepath.startswith("//"):
            vol.filepath = vol.filepath
    for obj in bpy.data.objects:
        if obj.type == "VOLUME":
            obj.update_tag()
    prune_vdb_versions(path)


def add_grids(obj, new: dict, vdb_out: str, drop=()):
    """The one path that adds grids to a study (denoised, FL/FH, segment masks): every grid
    it stores, less `drop`, plus `new` (replacing grids of the same name), written to
    vdb_out (temporary name, then rename); then the object reads the new file. A failed
    write changes nothing."""
    from ..core import safe_write, vdb
    current = bpy.path.abspath(obj.data.filepath)
    stored = {k: g for k, g in vdb.read_vdb(current).items() if k not in drop}
    stored.update(new)
    if safe_write.same_file(vdb_out, current) or read_this_session(vdb_out):
        vdb_out = fresh_vdb_path(vdb_out)
    vdb.write_vdb(vdb_out, list(stored.values()), sample_offset_voxels(), list(stored))
    reload_volume(obj, vdb_out)
    return vdb_out
