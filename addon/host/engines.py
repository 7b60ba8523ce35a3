"""The engine table (core/engines.py) in this Blender: identifiers, whether this build's Cycles
renders volume grids at all (probed once a session), "auto", and the refusal."""
from __future__ import annotations

import os
import tempfile

import bpy
import numpy as np

from . import bundled, reports
from ..core import engines as table
from ..core.errors import InputError

_renders_volumes: dict = {}    # engine name -> bool, once probed this session

NO_VOLUMES = ("Cycles in this Blender build renders no volume grids (Linux distributions' builds may "
              "lack NanoVDB, which Cycles needs): the PET/CT study renders black")
NO_VOLUMES_FIX = "switch the render engine to EEVEE (PET/CT panel: Use EEVEE), or use an official build from blender.org"


def blender_id(name: str) -> str:
    """Blender's identifier of one of its engines (EEVEE's changed name across 4.2-5.x)."""
    if name == "cycles":
        return "CYCLES"
    items = {e.identifier for e in bpy.types.RenderSettings.bl_rna.properties["engine"].enum_items}
    for ident in ("BLENDER_EEVEE_NEXT", "BLENDER_EEVEE"):
        if ident in items:
            return ident
    raise InputError(f"engine {name!r} not available in this Blender")


def of_scene(scene) -> str | None:
    """The table's name of the scene's render engine (None for another engine)."""
    engine = scene.render.engine
    if engine == "CYCLES":
        return "cycles"
    return "eevee" if engine.startswith("BLENDER_EEVEE") else None


def renders_volumes(name: str) -> bool:
    """Whether this Blender's engine shows a VDB volume at all, found once per session by
    rendering a tiny emitting grid (8x8 pixels, 1 sample) in a scene of its own. Measured:
    Debian's Blender 5.2 builds Cycles without NanoVDB, and its Cycles renders every
    volume grid as empty space (black) without a word."""
    if not table.get(name).needs_volume_grids:
        return True
    if name not in _renders_volumes:
        _renders_volumes[name] = _probe_volume_render(name)
    return _renders_volumes[name]


def known_to_render_volumes(name: str) -> bool | None:
    """renders_volumes if already probed this session, else None (the panel never probes:
    drawing must not render; see probe_later)."""
    if not table.get(name).needs_volume_grids:
        return True
    return _renders_volumes.get(name)


def probe_later(name: str = "cycles", then=None):
    """Probe on a timer (from the main loop: not from a draw, a handler or the render
    thread), then redraw the viewports and call then(result)."""
    if name in _renders_volumes:
        if then is not None:
            then(_renders_volumes[name])
        return
    if then is not None:
        _waiting["then"].append(then)
    if _waiting["scheduled"]:
        return
    _waiting["scheduled"] = True

    def run():
        callbacks, _waiting["then"], _waiting["scheduled"] = _waiting["then"], [], False
        try:
            result = renders_volumes(name)
        except InputError:          # no openvdb: the panel already says so
            return None
        reports.redraw_views()
        for fn in callbacks:
            fn(result)
        return None
    bpy.app.timers.register(run, first_interval=0.1)


_waiting = {"scheduled": False, "then": []}    # a probe waiting for its timer, and who waits for it


def resolve(name: str, projection: str = "composite") -> tuple[str, str | None]:
    """(the engine to render with, a note naming the choice when `name` was "auto"); a
    projection that Blender's engines cannot draw goes to the first engine that can."""
    if name != table.AUTO:
        table.require_projection(name, projection)
        return name, None
    if projection != "composite":
        table.require_projection(table.REFERENCE.name, projection)   # a known projection
        candidate = table.drawing(projection)[0]
        return candidate, f"engine auto: {candidate} (the {projection} projection)"
    for candidate in table.AUTO_ORDER:
        if renders_volumes(candidate):
            note = None if candidate == table.AUTO_ORDER[0] else \
                f"engine auto: {candidate} (this Blender's Cycles renders no volume grids)"
            return candidate, note or f"engine auto: {candidate}"
    return table.AUTO_ORDER[-1], None


def require(name: str):
    """Refuse, with one line saying why and what to use, an engine this build cannot render
    volumes with (Cycles probed; EEVEE's first render compiles shaders for seconds, so EEVEE
    is checked by its result instead: commands.check_not_empty)."""
    if not renders_volumes(name):
        raise InputError("cycles in this Blender build renders no volume grids (Linux distributions' "
                         "builds may lack NanoVDB, which Cycles needs); render with --engine eevee or "
                         "preview, or use an official build from blender.org")


def _probe_volume_render(name: str) -> bool:
    bundled.ensure_bundled_modules("openvdb")
    import openvdb
    scene = bpy.data.scenes.new("petct_volume_probe")
    made = []
    try:
        with tempfile.TemporaryDirectory(prefix="petct_probe_") as tmp:
            grid = openvdb.FloatGrid(0.0)
            grid.copyFromArray(np.ones((4, 4, 4), np.float32), ijk=(0, 0, 0))
            grid.name = "density"
            grid.transform = openvdb.createLinearTransform(voxelSize=0.25)
            path = os.path.join(tmp, "probe.vdb")
            openvdb.write(path, grids=[grid])
            del grid
            vol = bpy.data.volumes.new("petct_volume_probe")
            vol.filepath = path
            mat = bpy.data.materials.new("petct_volume_probe")
            nt = mat.node_tree if mat.node_tree is not None else (setattr(mat, "use_nodes", True) or mat.node_tree)
            nt.nodes.clear()
            attr = nt.nodes.new("ShaderNodeAttribute")
            attr.attribute_name = "density"
            emit = nt.nodes.new("ShaderNodeEmission")
            out = nt.nodes.new("ShaderNodeOutputMaterial")
            nt.links.new(attr.outputs["Fac"], emit.inputs["Strength"])
            nt.links.new(emit.outputs[0], out.inputs["Volume"])
            vol.materials.append(mat)
            obj = bpy.data.objects.new("petct_volume_probe", vol)
            cam = bpy.data.objects.new("petct_volume_probe_cam", bpy.data.cameras.new("petct_volume_probe_cam"))
            made += [obj, cam, vol, mat, cam.data]
            scene.collection.objects.link(obj)
            scene.collection.objects.link(cam)
            cam.data.type, cam.data.ortho_scale = "ORTHO", 1.0
            cam.location, cam.rotation_euler = (0.5, -3.0, 0.5), (np.pi / 2, 0.0, 0.0)
            scene.camera = cam
            if scene.world is not None:
                scene.world = None
            scene.render.engine = blender_id(name)
            scene.render.resolution_x = scene.render.resolution_y = 8
            if name == "cycles":
                scene.cycles.device, scene.cycles.samples = "CPU", 1
            else:
                scene.eevee.taa_render_samples = 1
            settings = scene.render.image_settings
            settings.file_format, settings.color_depth = "OPEN_EXR", "32"
            scene.render.filepath = os.path.join(tmp, "probe.exr")
            with bundled.quiet_stdout():
                bpy.ops.render.render(write_still=True, scene=scene.name)
            image = bundled.read_image_linear(scene.render.filepath)
        return float(image.max()) > 0.1
    finally:
        bpy.data.scenes.remove(scene)
        for datablock in made:
            collection = {bpy.types.Object: bpy.data.objects, bpy.types.Volume: bpy.data.volumes,
                          bpy.types.Material: bpy.data.materials, bpy.types.Camera: bpy.data.cameras}
            for kind, coll in collection.items():
                if isinstance(datablock, kind) and datablock.name in coll:
                    coll.remove(datablock)
