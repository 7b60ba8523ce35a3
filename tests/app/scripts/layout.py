"""Every label of the sidebar's panels and of the import browser, at the default window and
sidebar width: none may be cut (tests/app/layout_model.py measures them with Blender's font).
The study has CT, PET, MR and measured segments, so that every sub-panel draws."""
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
import bpy  # noqa: E402

import driver as d  # noqa: E402
import layout_model as lm  # noqa: E402

STUDY_DIR = (sys.argv[sys.argv.index("--") + 1:] + [""])[0] if "--" in sys.argv else ""
S = {}


def setup():
    _win, _area, _region, space = d.view3d()
    space.show_region_ui = True
    obj = d.study()
    bpy.context.view_layer.objects.active = obj
    with d.override():
        bpy.ops.petct.measure_segments()
    return 1.0


def tab():
    win, _area, ui = d.region_of("VIEW_3D", "UI")
    ui.active_panel_category = "PET/CT"
    return 1.0


def panels():
    panel_module = d.extension_module("addon.ui.panel")
    win, area, ui = d.region_of("VIEW_3D", "UI")
    d.screenshot("sidebar", redraws=2)
    width = ui.width - 1.6 * lm.unit()
    found, drawn = {}, []
    with bpy.context.temp_override(window=win, area=area, region=ui):
        context = bpy.context
        for cls in panel_module.PANEL_CLASSES:
            if not issubclass(cls, bpy.types.Panel) or (hasattr(cls, "poll") and not cls.poll(context)):
                continue
            depth = 0 if not getattr(cls, "bl_parent_id", "") else 1
            cut = lm.cut_texts(lm.panel_layout(cls, context), width - depth * 0.5 * lm.unit())
            drawn.append(cls.bl_idname)
            if cut:
                found[cls.bl_idname] = cut
    d.RESULT["sidebar"] = {"width": ui.width, "drawn": drawn, "cut": found}
    return 0.3


def open_browser():
    with d.override():
        bpy.ops.petct.import_study("INVOKE_DEFAULT")
    return 1.5


def browser():
    for win in bpy.context.window_manager.windows:
        for area in win.screen.areas:
            if area.type == "FILE_BROWSER":
                area.spaces.active.params.directory = STUDY_DIR.encode()
                S["browser"] = (win, area)
    return 1.5


def browser_labels():
    win, area = S["browser"]
    d.window_shot("import_browser")
    props = next(r for r in area.regions if r.type == "TOOL_PROPS")
    op = area.spaces.active.active_operator
    root = lm.Node("column")

    class Holder:
        layout = root

        def __getattr__(self, name):
            return getattr(op, name)
    with bpy.context.temp_override(window=win, area=area, region=props):
        type(op).draw(Holder(), bpy.context)
    width = props.width - 1.6 * lm.unit()
    d.RESULT["browser"] = {"width": props.width, "cut": lm.cut_texts(root, width)}
    d.xdotool("key", "Escape")
    return 0.5


d.run([setup, tab, panels, open_browser, browser, browser_labels])
