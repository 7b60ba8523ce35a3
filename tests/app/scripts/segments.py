"""Segments in the application: the GTV's surface in the live viewport with the
fused preview (shown and hidden), the Segments and Measurements panel drawn with its
table, and the value probe: the modal operator started in the viewport, the mouse moved
there with xdotool, its reading in the header and in the window manager, Esc ends it."""
import json
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
import bpy  # noqa: E402
from bpy_extras import view3d_utils  # noqa: E402

import driver as d  # noqa: E402

S = {}


def _segmentation():
    return d.extension_module("addon.scene.segmentation")


def setup():
    obj = d.study()
    d.frame_study(obj)
    obj.select_set(False)
    d.plain_viewport("SOLID")
    counts = d.RESULT.setdefault("panel_draws", {})
    d.open_all_panels()
    bpy.types.PETCT_PT_segments.append(lambda self, context: counts.__setitem__("segments", counts.get("segments", 0) + 1))
    d.RESULT["segments"] = [{"name": i.name, "grid": i.grid, "mesh": i.mesh.name if i.mesh else None}
                            for i in obj.petct.segments]
    for item in obj.petct.segments:
        item.colour = (0.0, 1.0, 0.0)
    return 1.0


def warm_up():
    """The preview uploads its textures on its first draws: let it settle before a screenshot."""
    d.redraw(3, "DRAW_WIN_SWAP")
    return 1.5


def _hot_pixels(name) -> int:
    """PET uptake (red over blue) inside the viewport of screenshot `name`."""
    shot = d.RESULT["screenshots"][name]
    x, y, w, h = shot["viewport"]
    image = d.read_screen(shot["path"])[y:y + h, x:x + w]
    return int(((image[..., 0] - image[..., 2]) > 0.15).sum())


def _study_shot(name):
    """A screenshot with the fused study in it. CI once caught a frame without the preview
    (not seen here since): shoot again, at most twice, and record each try's hot pixels and
    the preview's last frame, so that a repeat says what the viewport drew."""
    tries = d.RESULT.setdefault("shot_tries", {})[name] = []
    for _attempt in range(3):
        d.screenshot(name, redraws=3)
        tries.append({"hot": _hot_pixels(name), "last_frame": d.preview_module().last_frame()})
        if tries[-1]["hot"] > 2000:
            break
        d.redraw(3, "DRAW_WIN_SWAP")


def surfaces():
    _study_shot("with_surface")
    dg = bpy.context.evaluated_depsgraph_get()
    counts = {}
    for item in d.study().petct.segments:
        ev = item.mesh.evaluated_get(dg)
        counts[item.name] = len(ev.to_mesh().vertices)
        ev.to_mesh_clear()
    d.RESULT["surface_vertices"] = counts
    for item in d.study().petct.segments:
        item.show = False
    return 0.5


def hidden():
    _study_shot("without_surface")
    for item in d.study().petct.segments:
        item.show = True
    return 0.3


def sidebar():
    _win, _area, _region, space = d.view3d()
    space.show_region_ui = True
    space.show_region_header = True
    return 0.8


def panel():
    win, _area, ui = d.region_of("VIEW_3D", "UI")
    ui.active_panel_category = "PET/CT"
    with d.override():
        d.RESULT["measure"] = sorted(bpy.ops.petct.measure_segments())
    d.RESULT["record"] = json.loads(d.study().petct.segments[0].measurements or "{}")
    d.xdotool("mousemove", *d.to_screen(ui, win, ui.width // 2, ui.height // 2))
    return 0.5


def scroll():
    d.xdotool("click", "--repeat", "60", "--delay", "10", "5")
    return 1.0


def panel_shot():
    d.screenshot("panel", redraws=2)
    return 0.2


def probe_start():
    win, _area, region, _space = d.view3d()
    S["centre"] = d.to_screen(region, win, region.width // 2, region.height // 2)
    d.xdotool("mousemove", S["centre"][0] - 40, S["centre"][1])
    with d.override():
        d.RESULT["probe_invoke"] = sorted(bpy.ops.petct.probe("INVOKE_DEFAULT"))
    return 0.5


def probe_move():
    d.RESULT["probe_modal"] = "PETCT_OT_probe" in d.modal_operators()
    d.xdotool("mousemove", *S["centre"])
    return 1.0


def probe_read():
    reading = json.loads(bpy.context.window_manager.petct_probe or "{}")
    d.RESULT["probe"] = reading
    # The same ray from the region coordinates the operator saw, probed again here.
    _win, _area, region, _space = d.view3d()
    co = reading.get("region_xy", [region.width // 2, region.height // 2])
    origin = view3d_utils.region_2d_to_origin_3d(region, region.data, co)
    direction = view3d_utils.region_2d_to_vector_3d(region, region.data, co)
    d.RESULT["probe_again"] = _segmentation().ProbeScene(d.study()).ray(tuple(origin), tuple(direction))
    d.RESULT["region_size"] = [region.width, region.height]
    d.screenshot("probe_header", redraws=2)
    d.xdotool("key", "Escape")
    return 1.0


def probe_end():
    d.RESULT["probe_after_escape"] = "PETCT_OT_probe" in d.modal_operators()
    return 0.2


# ---------------------------------------------------------------- the clip box's handles

def _surface_vertices():
    item = d.study().petct.segments[0]
    evaluated = item.mesh.evaluated_get(bpy.context.evaluated_depsgraph_get())
    return len(evaluated.data.vertices)


def handles_shown():
    """The viewport's gizmos on and the study active and selected: its six clip handles."""
    _win, _area, region, space = d.view3d()
    space.show_gizmo = True
    obj = d.study()
    bpy.context.view_layer.objects.active = obj
    obj.select_set(True)
    d.RESULT["handles"] = {"clip_max_before": list(obj.petct.clip_max), "vertices_before": _surface_vertices()}
    return 0.5


def _grab(name, start_world, direction, extent):
    """The mouse on an arrow (a little way along it from its start, where it is drawn)."""
    win, _area, region, space = d.view3d()
    rv3d = space.region_3d
    a = view3d_utils.location_3d_to_region_2d(region, rv3d, tuple(start_world))
    b = view3d_utils.location_3d_to_region_2d(region, rv3d, tuple(start_world + direction * 0.05 * extent))
    along = (b - a).normalized()
    start = a + along * 25
    S["drag"] = {"start": d.to_screen(region, win, start.x, start.y), "along": (along.x, -along.y), "step": 0}
    d.screenshot(name, redraws=2)
    d.xdotool("mousemove", *S["drag"]["start"])
    return 0.4


def handle_grab():
    """The mouse on the +x face's arrow, then pressed; the drag follows in steps, as a hand moves."""
    clip_gizmo = d.extension_module("addon.ui.clip_gizmo")
    obj = d.study()
    _axis, _side, base, direction, extent = clip_gizmo._frame(obj, 0, "max")
    return _grab("handles", base + direction * obj.petct.clip_max[0] * extent, direction, extent)


def plane_on():
    """The clip plane switched on (the box back to whole): its arrow shows."""
    p = d.study().petct
    p.clip_max = (1.0, 1.0, 1.0)
    p.use_clip_plane = True
    p.clip_plane_normal = (0.0, 0.0, 1.0)
    p.clip_plane_offset = 0.5
    d.RESULT["plane"] = {"offset_before": p.clip_plane_offset}
    return 0.5


def plane_grab():
    clip_gizmo = d.extension_module("addon.ui.clip_gizmo")
    obj = d.study()
    base, direction, half = clip_gizmo.plane_frame(obj)
    return _grab("plane_handle", base + direction * (obj.petct.clip_plane_offset + 1.0) * half, direction, half)


def plane_dropped():
    p = d.study().petct
    d.RESULT["plane"]["offset_after"] = p.clip_plane_offset
    d.screenshot("plane_dragged", redraws=3)
    p.use_clip_plane = False
    return 0.2


def handle_drag():
    drag = S["drag"]
    step = drag["step"]
    drag["step"] += 1
    if step == 0:
        d.xdotool("mousedown", "1")
        return d.Again(0.2)
    if step <= 8:   # 8 moves of 15 px back along the arrow: the face moves into the study
        x = int(drag["start"][0] - drag["along"][0] * 15 * step)
        y = int(drag["start"][1] - drag["along"][1] * 15 * step)
        d.xdotool("mousemove", x, y)
        return d.Again(0.15)
    d.xdotool("mouseup", "1")
    return 0.8


def handle_dropped():
    obj = d.study()
    bpy.context.view_layer.update()
    d.RESULT["handles"].update(clip_max_after=list(obj.petct.clip_max), vertices_after=_surface_vertices())
    d.screenshot("handles_dragged", redraws=3)
    return 0.2


d.run([setup, warm_up, surfaces, hidden, sidebar, panel, scroll, panel_shot, probe_start, probe_move, probe_read,
       probe_end, handles_shown, handle_grab, handle_drag, handle_dropped, plane_on, plane_grab, handle_drag,
       plane_dropped])
