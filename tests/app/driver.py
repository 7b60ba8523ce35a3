"""Runs inside the real Blender application (blender-app): steps on timers, real redraws,
screenshots of the virtual screen, input through xdotool, and a JSON result for the test.

An app script (tests/app/scripts/*.py) imports this module, defines steps and calls
run(steps). Each step is a function; it may return a number of seconds to wait before
the next step (Blender keeps drawing and handling events meanwhile). Values a step puts
in RESULT go to $PETCT_APP_OUT/result.json; an exception ends the run with its traceback
recorded there. Blender then quits.
"""
import json
import os
import subprocess
import sys
import time
import traceback

import bpy

OUT = os.environ.get("PETCT_APP_OUT", os.getcwd())
RESULT = {"ok": False, "steps": [], "screenshots": {}}


def view3d():
    """(window, area, region, space) of the first 3D viewport."""
    for win in bpy.context.window_manager.windows:
        for area in win.screen.areas:
            if area.type == "VIEW_3D":
                region = next(r for r in area.regions if r.type == "WINDOW")
                return win, area, region, area.spaces.active
    raise RuntimeError("no 3D viewport")


def override():
    win, area, region, _space = view3d()
    return bpy.context.temp_override(window=win, area=area, region=region)


def redraw(iterations: int = 1, kind: str = "DRAW") -> float:
    """Real redraws of the viewport region (Blender's own benchmark); seconds each."""
    with override():
        t = time.perf_counter()
        bpy.ops.wm.redraw_timer(type=kind, iterations=iterations)
        return (time.perf_counter() - t) / iterations


def region_rect(region, win) -> list:
    """The region as (x, y, width, height) in screen pixels, y from the top."""
    return [region.x, win.height - region.y - region.height, region.width, region.height]


def screenshot(name: str, redraws: int = 1) -> str:
    """Redraw the window, then grab the whole virtual screen; records the viewport's
    rectangle with it."""
    if redraws:
        redraw(redraws, "DRAW_WIN_SWAP")
    path = os.path.join(OUT, f"{name}.png")
    subprocess.run(["screenshot", path], check=True)
    win, _area, region, _space = view3d()
    RESULT["screenshots"][name] = {"path": path, "viewport": region_rect(region, win),
                                   "window": [win.width, win.height]}
    return path


def xdotool(*args):
    subprocess.run(["xdotool", *map(str, args)], check=True)


def to_screen(region, win, x, y):
    """Region coordinates (from its bottom left) to screen coordinates (from the top left)."""
    return region.x + x, win.height - (region.y + y)


def study():
    return next(o for o in bpy.data.objects if o.type == "VOLUME" and o.petct.is_study)


def frame_study(obj=None):
    obj = obj or study()
    for o in bpy.context.view_layer.objects:
        o.select_set(False)
    bpy.context.view_layer.objects.active = obj
    obj.select_set(True)
    with override():
        bpy.ops.view3d.view_selected()


def plain_viewport(shading: str = "SOLID"):
    """A black background and no overlays: the viewport shows the study alone."""
    _win, _area, _region, space = view3d()
    space.shading.type = shading
    if shading == "SOLID":
        space.shading.background_type = "VIEWPORT"
        space.shading.background_color = (0.0, 0.0, 0.0)
    space.overlay.show_overlays = False
    space.show_gizmo = False
    space.show_region_toolbar = False
    space.show_region_ui = False
    space.show_region_header = False
    space.show_region_tool_header = False


def save_array(name: str, array) -> str:
    import numpy as np
    path = os.path.join(OUT, f"{name}.npy")
    np.save(path, np.asarray(array))
    return path


def finish(ok: bool):
    RESULT["ok"] = ok
    with open(os.path.join(OUT, "result.json"), "w") as f:
        json.dump(RESULT, f, indent=1, default=str)
    sys.stdout.flush()
    bpy.ops.wm.quit_blender()


class Again(float):
    """Returned by a step: run the same step again after this many seconds."""


def run(steps, first_delay: float = 2.0):
    """Run the steps one after another on timers, then quit."""
    queue = list(steps)

    def tick():
        if not queue:
            finish(True)
            return None
        step = queue.pop(0)
        try:
            t = time.perf_counter()
            delay = step()
            RESULT["steps"].append({"step": step.__name__, "seconds": round(time.perf_counter() - t, 3)})
            if isinstance(delay, Again):
                queue.insert(0, step)
        except Exception:
            RESULT["error"] = traceback.format_exc()
            print(RESULT["error"], file=sys.stderr)
            finish(False)
            return None
        return float(delay or 0.05)
    bpy.app.timers.register(tick, first_interval=first_delay)


RAMP_VALUES = [(i / 63) ** 2.2 for i in range(64)]   # even steps in display values


def preview_module():
    """The extension's addon.preview module, wherever the extension is installed."""
    return sys.modules[next(m for m in sys.modules if m.endswith("petct_fusion.addon.preview"))]


def calibrate_display(name: str = "calibration"):
    """Screenshot a ramp of known linear values drawn through the preview's own composite,
    so the test can decode screenshots to linear RGB (SPEC 7 compares linear values)
    whatever the display encoding of this viewport is (measured here: gamma 2.2, not the
    piecewise sRGB curve that PNG files use)."""
    import gpu
    import numpy as np
    mod = preview_module()
    n = len(RAMP_VALUES)
    px = np.ones((1, n, 4), np.float32)
    px[0, :, :3] = np.array(RAMP_VALUES, np.float32)[:, None]
    texture = gpu.types.GPUTexture((n, 1), format="RGBA32F", data=gpu.types.Buffer("FLOAT", px.size, px.ravel()))
    if hasattr(texture, "filter_mode"):
        texture.filter_mode(False)
    size = 16

    def draw():
        _win, _area, region, _space = view3d()
        gpu.state.viewport_set(0, 0, size * n, size)
        mod.composite(texture, size * n, size)
        gpu.state.viewport_set(0, 0, region.width, region.height)
    handle = bpy.types.SpaceView3D.draw_handler_add(draw, (), "WINDOW", "POST_PIXEL")
    try:
        screenshot(name, redraws=2)
    finally:
        bpy.types.SpaceView3D.draw_handler_remove(handle, "WINDOW")
    win, _area, region, _space = view3d()
    RESULT["calibration"] = {"values": RAMP_VALUES,
                             "points": [list(to_screen(region, win, size * i + size // 2, size // 2))
                                        for i in range(n)], "screenshot": name}
