"""Blender's engines on a scene with studies: their settings from the data, kept in step for
Blender's own renders (F12, Ctrl+F12), the extension's renders without a trace in the scene,
and the refusal of a Cycles that renders no volume grids wherever a render starts.

- **From the data** (`volume_settings`): EEVEE's volume grid (depth samples one per smallest
  voxel over the studies' depth range, froxel tiles from a budget, the range itself) and
  Cycles' volume step; `sync` writes them into the scene whenever the studies, the camera, a
  cut or the resolution change (a depsgraph handler), so that F12 renders what `render
  --engine eevee` renders. A scene's *PET/CT Render Settings* switch (on by default) turns
  that off.
- **The extension's renders** change engine, size, samples, pixel filter, file format and
  output path for the time they run: `kept(scene)` puts every setting of the scene's render,
  image, EEVEE, Cycles, colour management and frame range back afterwards, whatever the
  outcome.
- **Cycles without NanoVDB** (Debian's build renders every grid black): a render handler
  reports it as an error in Blender's reports (status bar, Info log, popup) for F12, Ctrl+F12
  and bpy.ops.render.render alike.
"""
from __future__ import annotations

import contextlib
import os
import tempfile

import bpy
import numpy as np
from mathutils import Vector

from ..host import bundled, engines, reports
from ..core import engines as table
from ..core.clipping import object_box
from .study import clip_of
from ..core.slicing import LH_PLANES_FACTOR

EEVEE_MAX_DEPTH_SAMPLES = 256     # Blender's hard limit for volumetric_samples
EEVEE_FROXEL_BUDGET = 1 << 24     # froxels (pixels / tile^2 x depth samples) EEVEE may allocate
CYCLES_VOLUME = {"volume_step_rate": 0.25, "volume_max_steps": 4096, "volume_bounces": 0}


# ------------------------------------------------------------------ assigning without updates

def assign(owner, attr: str, value):
    """Set a property only where it differs from `value` (floats as stored, in float32):
    any assignment, even of the value already there, tags the scene for an update, and
    Cycles then evaluates its volume octree again (11 s of a 12 s frame of the IBSI study
    that persistent data would otherwise keep, measured)."""
    current = getattr(owner, attr)
    if isinstance(value, (tuple, list)):
        same = len(current) == len(value) and all(_close(a, b) for a, b in zip(current, value))
    elif isinstance(value, float):
        same = _close(current, value)
    else:
        same = current == value
    if not same:
        setattr(owner, attr, value)


def _close(a, b) -> bool:
    return abs(float(a) - float(b)) <= 1e-6 * max(1.0, abs(float(b)))


# ------------------------------------------------------------------ settings from the data

def studies_of(scene) -> list:
    """The scene's study objects that render (visible to renders)."""
    return [o for o in scene.objects if o.type == "VOLUME" and o.petct.is_study and not o.hide_render]


def eevee_volume_settings(width, height, depth_range_m, min_spacing_mm):
    """EEVEE's volume grid chosen from the data and the view, no finer than either needs:
    depth samples one per smallest voxel along the study's depth range (at most 256, spread
    linearly over that range only), froxel tiles as small as the budget allows."""
    depth_voxels = depth_range_m / (min_spacing_mm * 1e-3)
    samples = int(min(EEVEE_MAX_DEPTH_SAMPLES, max(16, np.ceil(depth_voxels))))
    for tile in (1, 2, 4, 8, 16):
        if np.ceil(width / tile) * np.ceil(height / tile) * samples <= EEVEE_FROXEL_BUDGET:
            break
    return {"volumetric_tile_size": str(tile), "volumetric_samples": samples,
            "volumetric_sample_distribution": 0.0}


def camera_depth_range(scene, studies, depsgraph=None):
    """Near and far camera depths (m) of the studies' voxel-centre boxes (from their index
    maps: the same before and after the VDB is loaded; the part a cut keeps), within the
    camera's clip range, with the matrices `depsgraph` evaluated (by default the view layer's,
    updated first; a depsgraph handler passes its own: the objects' own matrices are not
    evaluated yet there, nor in a load handler)."""
    if depsgraph is None:
        bpy.context.view_layer.update()
        depsgraph = bpy.context.evaluated_depsgraph_get()
    cam = scene.camera.evaluated_get(depsgraph)
    near_all, far_all = [], []
    for obj in studies:
        box = object_box(obj.petct.index_maps())
        if box is None:
            continue
        clip = clip_of(obj)
        if clip is not None:   # only the kept part needs depth samples (a thin cut needs many)
            box = (np.maximum(box[0], clip.box_lo), np.minimum(box[1], clip.box_hi))
        to_cam = cam.matrix_world.inverted() @ obj.evaluated_get(depsgraph).matrix_world
        depths = [-(to_cam @ Vector((x, y, z))).z for x in (box[0][0], box[1][0])
                  for y in (box[0][1], box[1][1]) for z in (box[0][2], box[1][2])]
        near_all.append(min(depths))
        far_all.append(max(depths))
    if not near_all:
        return cam.data.clip_start, cam.data.clip_end
    near = max(cam.data.clip_start, min(near_all))
    far = min(cam.data.clip_end, max(far_all))
    return near, max(far, near + 1e-4)


def render_size(scene) -> tuple[int, int]:
    """The image size a render of the scene gives (resolution times its percentage)."""
    r = scene.render
    return (max(1, r.resolution_x * r.resolution_percentage // 100),
            max(1, r.resolution_y * r.resolution_percentage // 100))


def volume_settings(scene, depsgraph=None) -> dict:
    """{"eevee": {...}, "cycles": {...}}: the volume settings the scene's studies need from
    its camera and resolution (empty when it has no study or no camera); see
    camera_depth_range for `depsgraph`."""
    studies = studies_of(scene)
    if not studies or scene.camera is None:
        return {}
    near, far = camera_depth_range(scene, studies, depsgraph)
    spacing_mm = min(o.petct.min_spacing_mm / (LH_PLANES_FACTOR if o.petct.lh_active() else 1.0)
                     for o in studies)   # LH regions need finer depth sampling
    eevee = eevee_volume_settings(*render_size(scene), far - near, spacing_mm)
    eevee.update(use_volume_custom_range=True, volumetric_start=near, volumetric_end=far,
                 use_volumetric_shadows=False)   # SPEC 6: no lighting
    return {"eevee": eevee, "cycles": dict(CYCLES_VOLUME)}


def apply_volume_settings(scene, settings: dict):
    for engine, values in settings.items():
        owner = getattr(scene, engine, None)
        for key, value in values.items():
            if owner is not None and hasattr(owner, key):
                assign(owner, key, value)


def sync(scene, depsgraph=None):
    """The scene's volume settings from its studies, for Blender's own renders (F12)."""
    if not getattr(scene, "petct_render_from_data", True):
        return
    apply_volume_settings(scene, volume_settings(scene, depsgraph))


# ------------------------------------------------------------------ the extension's renders

def setup_world_and_colour(scene):
    """Black background and the Standard view transform: values compare as SPEC 7 says."""
    world = bpy.data.worlds.get("PETCT World") or bpy.data.worlds.new("PETCT World")
    assign(world, "color", (0.0, 0.0, 0.0))
    if world.node_tree is not None:
        bg = world.node_tree.nodes.get("Background")
        if bg is not None:
            assign(bg.inputs["Color"], "default_value", (0.0, 0.0, 0.0, 1.0))
            assign(bg.inputs["Strength"], "default_value", 0.0)
    assign(scene, "world", world)
    view = scene.view_settings
    for attr, value in (("view_transform", "Standard"), ("look", "None"), ("exposure", 0.0), ("gamma", 1.0)):
        assign(view, attr, value)
    assign(scene.display_settings, "display_device", "sRGB")
    assign(scene.render, "film_transparent", False)


def configure(scene, engine: str, size=None, samples=None, pixels: str = "point"):
    """The scene set for one of the extension's renders with a Blender engine."""
    r = scene.render
    assign(r, "engine", engines.blender_id(engine))
    if size:
        assign(r, "resolution_x", int(size[0]))
        assign(r, "resolution_y", int(size[1]))
    for attr, value in (("resolution_percentage", 100), ("pixel_aspect_x", 1.0), ("pixel_aspect_y", 1.0)):
        assign(r, attr, value)
    if engine == "cycles":
        c = scene.cycles
        # Point samples at pixel centres, as the reference takes them: a Gaussian of the
        # smallest width (Blender gives a box filter the width of a pixel whatever its width
        # setting says), or the pixel's area: the box.
        area = pixels == "area"
        settings = {"device": "CPU", "samples": int(samples or 64), "use_adaptive_sampling": False,
                    "use_denoising": False, "pixel_filter_type": "BOX" if area else "GAUSSIAN",
                    "filter_width": 1.0 if area else 0.01, "seed": 0, **CYCLES_VOLUME}
        for attr, value in settings.items():
            if hasattr(c, attr):
                assign(c, attr, value)
    elif engine == "eevee":
        assign(scene.eevee, "taa_render_samples", int(samples or 1))
        apply_volume_settings(scene, {"eevee": volume_settings(scene)["eevee"]})


def render(scene, engine: str, size=None, samples=None, pixels: str = "point") -> np.ndarray:
    """Render with Blender's engine; linear RGB (h, w, 3), row 0 on top. The scene's settings
    are as they were afterwards only inside kept() (animations keep them for all frames)."""
    engines.require(engine)
    setup_world_and_colour(scene)
    configure(scene, engine, size, samples, pixels)
    assign(scene.render.image_settings, "file_format", "OPEN_EXR")
    assign(scene.render.image_settings, "color_depth", "32")
    with tempfile.TemporaryDirectory(prefix="petct_render_") as tmp:
        scene.render.filepath = os.path.join(tmp, "frame.exr")
        with bundled.quiet_stdout():
            bpy.ops.render.render(write_still=True, scene=scene.name)
        return bundled.read_image_linear(scene.render.filepath)


# ------------------------------------------------------------------ leaving the scene as it was

def _settings_structs(scene) -> dict:
    """The structs an extension's render may change, by name."""
    r = scene.render
    structs = {"render": r, "image_settings": r.image_settings, "view_settings": scene.view_settings,
               "display_settings": scene.display_settings, "eevee": scene.eevee,
               "image_view_settings": r.image_settings.view_settings}
    for name, owner in (("ffmpeg", r), ("cycles", scene)):
        if getattr(owner, name, None) is not None:
            structs[name] = getattr(owner, name)
    return structs


SCENE_VALUES = ("frame_start", "frame_end", "frame_current", "frame_step", "camera", "world")
_VALUE_TYPES = {"BOOLEAN", "INT", "FLOAT", "STRING", "ENUM"}


def _values(struct) -> dict:
    """The struct's writable values (arrays as tuples, enum flags as sets)."""
    out = {}
    for prop in struct.bl_rna.properties:
        if prop.is_readonly or prop.type not in _VALUE_TYPES or prop.identifier == "rna_type":
            continue
        try:
            value = getattr(struct, prop.identifier)
        except (AttributeError, RuntimeError):
            continue
        if not isinstance(value, (set, str)) and hasattr(value, "__len__"):
            value = tuple(value)
        out[prop.identifier] = value
    return out


def snapshot(scene) -> dict:
    """Every value of the scene's render, image, EEVEE, Cycles, colour management settings
    and its frame range, camera and world (what kept() restores; tests compare them)."""
    state = {name: _values(struct) for name, struct in _settings_structs(scene).items()}
    state["scene"] = {k: getattr(scene, k) for k in SCENE_VALUES}
    return state


def restore(scene, state: dict):
    """Put back what snapshot() saw, changing only what differs (an assignment of the value
    already there would still make Cycles prepare its volumes again). Enum items can depend on
    other settings (a colour depth on the file format): what fails is tried once more."""
    structs = _settings_structs(scene)
    retry = []
    for _pass in range(2):
        for name, values in state.items():
            owner = scene if name == "scene" else structs.get(name)
            if owner is None:
                continue
            for key, value in values.items():
                if _pass and (name, key) not in retry:
                    continue
                try:
                    current = getattr(owner, key)
                    if isinstance(value, tuple):
                        current = tuple(current)
                    if current != value:
                        setattr(owner, key, value)
                except (AttributeError, TypeError, ValueError, RuntimeError):
                    if not _pass:
                        retry.append((name, key))


@contextlib.contextmanager
def kept(scene):
    """The scene's settings as they were once the block ends, whatever the outcome."""
    state = snapshot(scene)
    try:
        yield
    finally:
        restore(scene, state)


# ------------------------------------------------------------------ handlers

_syncing = [False]


@bpy.app.handlers.persistent
def _after_depsgraph_update(scene, depsgraph=None):
    """Keep the volume settings of Blender's own renders in step with the studies, camera,
    cuts and resolution (assign() writes only what changed, so this settles at once)."""
    if _syncing[0] or not studies_of(scene):
        return
    _syncing[0] = True
    try:
        sync(scene, depsgraph)
    except Exception:   # noqa: BLE001 - never break Blender's update loop; F12 then as it was
        pass
    finally:
        _syncing[0] = False


@bpy.app.handlers.persistent
def _on_render_init(scene, *_args):
    """Runs in the render thread (F12, Ctrl+F12) or the caller's (bpy.ops.render.render): a
    Cycles render of a study on a build whose Cycles renders no volume grids is an error the
    user must see (reports.post hands it to the main loop)."""
    engine = engines.of_scene(scene) if scene is not None else None
    if engine is None or not studies_of(scene):
        return
    projected = [o for o in studies_of(scene) if o.petct.projection != "composite"]
    if projected:
        label = table.get(engine).label
        reports.post("ERROR", f"{label} composites along the ray: its render shows {projected[0].name} composited, "
                              f"not as its {projected[0].petct.projection} projection (drawn by the viewport's preview "
                              "and Render Reference); set Projection to Composite for this engine")
    if engine == "cycles" and engines.known_to_render_volumes("cycles") is False:
        reports.post("ERROR", f"{engines.NO_VOLUMES}; {engines.NO_VOLUMES_FIX}")


def warn_if_cycles_renders_no_volumes(scene):
    """A WARNING in Blender's reports when the scene would render its studies with a Cycles
    that renders no volume grids (probed first where not known yet)."""
    if bpy.app.background or scene is None or scene.render.engine != "CYCLES" or not studies_of(scene):
        return      # the CLI refuses such a render itself, with the same reason

    def warn(renders: bool):
        if not renders:
            reports.post("WARNING", f"{engines.NO_VOLUMES}; {engines.NO_VOLUMES_FIX}")
    engines.probe_later("cycles", then=warn)


HANDLERS = (("depsgraph_update_post", _after_depsgraph_update), ("render_init", _on_render_init))


def register():
    for kind, fn in HANDLERS:
        if fn not in getattr(bpy.app.handlers, kind):
            getattr(bpy.app.handlers, kind).append(fn)


def unregister():
    for kind, fn in HANDLERS:
        if fn in getattr(bpy.app.handlers, kind):
            getattr(bpy.app.handlers, kind).remove(fn)
