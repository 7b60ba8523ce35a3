"""A study's Projection in the application: the live viewport draws its MIP as the offscreen
preview does (and differently from its composite), the Fusion sub-panel draws the setting and
its note, and F12 with EEVEE of a study set to MIP reaches Blender's report log as an error
(EEVEE composites only)."""
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
import bpy  # noqa: E402

import driver as d  # noqa: E402

REDRAWS = 3
S = {}


def setup():
    d.open_all_panels()
    d.plain_viewport("SOLID")
    obj = d.study()
    obj.petct.preview_quality = "FULL"
    obj.petct.fusion_ratio = 1.0              # the PET alone: the MIP a reader opens
    d.frame_study(obj)
    obj.select_set(False)
    counts = d.RESULT.setdefault("panel_draws", {})
    bpy.types.PETCT_PT_fusion.append(lambda self, context: counts.__setitem__(
        context.active_object.petct.projection if context.active_object else "none",
        counts.get(context.active_object.petct.projection if context.active_object else "none", 0) + 1))
    bpy.context.view_layer.objects.active = obj
    bpy.context.scene.render.engine = d.extension_module("addon.host.engines").blender_id("eevee")
    return 1.0


def calibrate():
    d.calibrate_display()
    return 0.5


def composite():
    d.preview_case("composite", REDRAWS)
    d.study().petct.projection = "mip"
    return 0.5


def mip():
    d.preview_case("mip", REDRAWS)
    d.RESULT["params_projection"] = d.study().petct.to_params().projection
    return 0.3


def f12():
    scene = bpy.context.scene
    scene.render.resolution_x, scene.render.resolution_y = 64, 48
    scene.render.resolution_percentage = 100
    scene.eevee.taa_render_samples = 1
    S["log_before"] = len(d.report_log())
    win, _area, region, _space = d.view3d()
    d.xdotool("mousemove", *d.to_screen(region, win, 300, 300))
    return 0.4


def press_f12():
    d.press("F12")
    return 4.0


def after_f12():
    d.status_bar_shot("f12_projection_status")
    d.close_render_window()
    return 0.5


def reports():
    d.RESULT["f12_reports"] = d.report_log()[S["log_before"]:]
    d.study().petct.projection = "composite"
    return 0.3


d.run([setup, calibrate, composite, mip, *d.SIDEBAR_STEPS, f12, press_f12, after_f12, reports])
