"""A study saved by another Blender line, opened in the application: the load handler
keeps or rebuilds its material and drivers, says so once when it rebuilds, and the live
viewport shows the fused preview as an offscreen render of the same view does."""
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
import bpy  # noqa: E402
import numpy as np  # noqa: E402

import driver as d  # noqa: E402

mod = d.preview_module()


def setup():
    obj = d.study()
    mat = obj.data.materials[0]
    anim = mat.node_tree.animation_data
    d.RESULT["drivers"] = len(anim.drivers) if anim else 0
    d.RESULT["material_version"] = mat.get("petct_version")
    d.RESULT["file_version"] = list(bpy.data.version)
    d.RESULT["modifiers"] = [m.name for m in obj.modifiers]
    d.plain_viewport("SOLID")
    obj.petct.preview_quality = "FULL"
    d.frame_study(obj)
    return 1.0


def calibrate():
    d.calibrate_display()


def shots():
    composite = mod.viewport.composite   # where the draw handler looks it up
    mod.viewport.composite = lambda *args, **kw: None
    try:
        d.screenshot("background", redraws=4)
    finally:
        mod.viewport.composite = composite
    d.screenshot("viewport", redraws=4)
    _win, _area, region, space = d.view3d()
    rv3d = space.region_3d
    obj = d.study()
    view = mod.View(np.array(rv3d.view_matrix), np.array(rv3d.window_matrix), space.clip_start,
                    space.clip_end, not rv3d.is_perspective)
    target = mod.Target(region.width, region.height, "RGBA32F")
    try:
        target.draw(mod.study_textures(obj), obj.petct.to_params(), view, "full", **mod._draw_options(obj))
        px = mod.buffer_array(target.offscreen.texture_color.read()).reshape(region.height, region.width, 4)[::-1]
    finally:
        target.free()
    d.RESULT["offscreen"] = d.save_array("offscreen", px)


d.run([setup, calibrate, shots])
